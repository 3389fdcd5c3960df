"""The momentum residual (16) in sampled form: the numpy reference of the compiled monitor.

    r(t) = Kr ( p(t) - p(0) - int_0^t (G u + S^T qd - K q - D qd + r) dtau )

obeys rdot = Kr (tau_F - r) (17). Over a sample interval of length dt with the torque held,
the momentum mismatch ``m = (p1 - p0) - G u dt - int (S^T qd - K q - D qd)`` and
``r1 = a r0 + (1 - a) m / dt``, ``a = exp(-Kr dt)``, are exact for a constant tau_F. In the
integral, S^T qd goes by the trapezoid; since q and qd are both measured, the damping term
is exact, ``int D qd = D (q1 - q0)``, and the stiffness term goes by Hermite's cubic rule
``int q = dt (q0 + q1)/2 + dt^2 (qd0 - qd1)/12`` (fourth order), which the 90 rad/s mode
needs at a 1 ms sensor period. :func:`flexarm_gym.engine.residual_update` is the compiled
implementation the monitors use; the tests hold it to this one.
"""

from __future__ import annotations

import numpy as np

from flexarm_gym.model import FlexarmModel


def residual_update_reference(
    model: FlexarmModel,
    q: np.ndarray,
    qd: np.ndarray,
    u_commanded: np.ndarray,
    dt: float,
    gain: float,
    residual: np.ndarray,
) -> np.ndarray:
    """Residual after the samples ``q``, ``qd`` (k+1, 2+n), sample 0 the previous one.

    Args:
        model: The monitor's nominal model.
        q: Measured configurations, (k+1, 2+n).
        qd: Measured velocities, (k+1, 2+n).
        u_commanded: Commanded torque held over each interval (N m), (k, 2).
        dt: Sample period (s).
        gain: Kr (1/s).
        residual: The complete residual at sample 0, (2+n,).

    Returns:
        The complete residual at each new sample, (k, 2+n).
    """
    p = model.generalized_momentum(q, qd)
    beta = model.momentum_coriolis_term(q, qd)
    a = np.exp(-gain * dt)
    generalized_u = np.asarray(u_commanded, dtype=float) @ model.G.T
    r = np.asarray(residual, dtype=float).copy()
    out = np.empty((len(q) - 1, model.nq))
    for j in range(len(q) - 1):
        q_integral = 0.5 * dt * (q[j] + q[j + 1]) + dt * dt / 12.0 * (qd[j] - qd[j + 1])
        linear = q_integral @ model.K.T + (q[j + 1] - q[j]) @ model.D.T
        mismatch = (p[j + 1] - p[j]) - generalized_u[j] * dt - 0.5 * dt * (beta[j] + beta[j + 1])
        r = a * r + (1.0 - a) * (mismatch + linear) / dt
        out[j] = r
    return out
