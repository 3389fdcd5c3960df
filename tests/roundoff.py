"""Round-off bounds for the tests that compare two computations of the same numbers.

A compiled kernel against the numpy reference, a closed form against a LAPACK solve, a batch
against single calls: the two differ by rounding alone, and a test can only ask for what
floating point guarantees for both. The bounds are the standard worst-case ones (Higham,
*Accuracy and Stability of Numerical Algorithms*, 2nd ed., SIAM 2002), in terms of the unit
round-off ``U`` (half the machine epsilon):

* ``n`` roundings in a row give a relative error of at most ``gamma(n) = n U / (1 - n U)``
  (Lemma 3.1); a sum or dot product of ``n`` terms, in any order, is off by at most
  ``gamma(n) * sum |terms|`` (eqs. (3.4)-(3.5)). Two evaluations that each obey that differ by
  at most twice it (:func:`gap`).
* A backward-stable solve of an ``n x n`` system (LU, Cholesky, Cramer's rule for 2 x 2) is
  off by at most about ``gamma(3 n) cond(A)`` relative, in norm (Thms 7.2 and 9.4, growth
  factor of order one: the mass matrix and the filters' S are symmetric positive definite).
* numpy's float64 ``sin``, ``cos``, ``exp``, ``sinh``, ``cosh`` are within 1 ulp (its accuracy
  tests, ``numpy/_core/tests/data/umath-validation-set-*.csv``, hold them to that, as glibc
  does): a relative error of ``2 U``, two roundings each.

No bound here is taken from what one numpy, scipy or BLAS build happens to give.
"""

from __future__ import annotations

import numpy as np

#: Unit round-off of float64 (round to nearest: |fl(x) - x| <= U |x|).
U = float(np.finfo(np.float64).eps) / 2

#: Roundings of one float64 sin, cos or exp (1 ulp: 2 U relative).
ELEMENTARY = 2


def gamma(n: float, u: float = U) -> float:
    """Higham's gamma_n = n u / (1 - n u): the relative error of n successive roundings."""
    return n * u / (1.0 - n * u)


def gap(n: float, magnitude: float | np.ndarray, u: float = U) -> float | np.ndarray:
    """Largest difference of two evaluations of the same expression, ordered differently.

    Each rounds ``n`` times along its longest chain of operations and sums terms whose
    absolute values add up to ``magnitude``, so each is within ``gamma(n) * magnitude`` of the
    exact value.
    """
    return 2.0 * gamma(n, u) * magnitude


def solve_gap(n: int, cond: float | np.ndarray) -> float | np.ndarray:
    """Largest relative (norm) difference of two backward-stable solves of one n x n system."""
    return 2.0 * gamma(3 * n) * cond


# ---------------------------------------------------------------- the Flexarm model's outputs
#
# Sums of |terms| that bound the round-off of FlexarmModel's outputs, per state (leading axes
# of q): every entry of M is a sum of at most J1t + J2t + 2 |h3| + 2 |H| + |E| (+ |h_i|) in
# size, every entry of dM/dq of 2 |h3| + 2 |H| + 2 |h_i| + 2 |N delta|_i, and S = sum_k
# Gamma_k qd_k and c = S qd have Christoffel symbols of at most 3/2 |dM|.


def mass_magnitude(model, q):
    """Bound of sum |terms| of every entry of M(q)."""
    d = np.abs(np.asarray(q, dtype=float)[..., 2:])
    h = np.abs(np.array(model.h))
    extra = np.einsum("...i,ij,...j->...", d, np.abs(model.deflection_mass), d)
    return model.J1t + model.J2t + 2 * abs(model.h3) + 2 * d @ h + h.max() + extra


def christoffel_magnitude(model, q):
    """Bound of sum |terms| of every Christoffel symbol Gamma_ijk(q)."""
    d = np.abs(np.asarray(q, dtype=float)[..., 2:])
    h = np.abs(np.array(model.h))
    nd = (d @ np.abs(model.deflection_mass)).max(axis=-1)
    return 1.5 * (2 * abs(model.h3) + 2 * d @ h + 2 * h.max() + 2 * nd)


def coriolis_magnitude(model, q, qd):
    """Bound of sum |terms| of every entry of c(q, qd) = S(q, qd) qd."""
    return christoffel_magnitude(model, q) * np.abs(qd).sum(axis=-1) ** 2


def force_magnitude(model, q, u, loads=()):
    """Bound of sum |terms| of every entry of the generalized force G u + sum J^T F."""
    q = np.asarray(q, dtype=float)
    out = np.abs(np.asarray(u, dtype=float)) @ np.abs(model.G.T)
    for link, s, force in loads:
        jac = np.abs(model.jacobian(q, link, s))
        out = out + np.einsum("...ki,k->...i", jac, np.abs(np.asarray(force, dtype=float)))
    return out.max(axis=-1)


def acceleration_gap(model, q, qd, tau, extra: int = 0, tau_magnitude=None):
    """Bound of |qdd_1 - qdd_2| (largest entry) of two evaluations of the forward dynamics.

    Two implementations of qdd = M^-1 (tau - c - K q - D qd) from the same q, qd and tau
    (..., nq): each rounds M (sums of nq terms, sin and cos, a few products: nq + 8 roundings)
    and the right-hand side (the Coriolis double sum: nq^2 + 12, the generalized force's
    terms included, whose size ``tau_magnitude`` (:func:`force_magnitude`) defaults to
    |tau|), and solves with M; the solve (:func:`solve_gap`) and the inverse of M (inf-norm)
    carry those errors into qdd. ``extra`` roundings are added to each count (e.g. a series
    for the stages' cos and sin).
    """
    q, qd, tau = (np.asarray(x, dtype=float) for x in (q, qd, tau))
    nq = model.nq
    M = model.mass_matrix(q)
    qdd = np.abs(model.forward_dynamics(q, qd, tau)).max(axis=-1)
    if tau_magnitude is None:
        tau_magnitude = np.abs(tau).max(axis=-1)
    rhs = (
        tau_magnitude
        + coriolis_magnitude(model, q, qd)
        + np.abs(q) @ np.abs(model.K).max(axis=0)
        + np.abs(qd) @ np.abs(model.D).max(axis=0)
    )
    inverse_norm = np.abs(np.linalg.inv(M)).sum(axis=-1).max(axis=-1)
    mass = gap(nq + 8 + extra, mass_magnitude(model, q))
    return solve_gap(nq, np.linalg.cond(M, np.inf)) * qdd + inverse_norm * (
        nq * mass * qdd + gap(nq * nq + 12 + extra, rhs)
    )


def rk4_gap(
    n_steps: int, dt: float, q: float, v: float, a: float, accel: float, omega: float
) -> tuple[float, float]:
    """How far two implementations of the same RK4 step map drift apart by round-off alone.

    Args:
        n_steps: Steps taken, each of ``dt`` (s).
        q, v, a: The largest |q|, |qd| and |qdd| along the run.
        accel: The largest :func:`acceleration_gap` along the run.
        omega: The stiffest mode's angular frequency (rad/s).

    Returns:
        ``(q_gap, v_gap)``: bounds on the difference of q and of qd after the run.

    Per step each implementation rounds the update ``x + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` about
    8 times and its accelerations are off by ``accel / 2``, so one step is off by
    ``dq = gamma(8) (q + dt v) + dt^2 accel / 2`` and ``dv = gamma(8) (v + dt a) +
    dt accel / 2``. Over the horizon T = n dt the errors add up at most linearly: a q error
    feeds the rates by at most ``omega min(1, omega T)`` (the modes are lightly damped
    oscillators), a rate error the angles by at most T. Two implementations: twice that.
    """
    horizon = n_steps * dt
    dq = gamma(8) * (q + dt * v) + dt * dt * accel / 2
    dv = gamma(8) * (v + dt * a) + dt * accel / 2
    q_gap = 2.0 * n_steps * (dq + horizon * dv)
    v_gap = 2.0 * n_steps * (dv + omega * min(1.0, omega * horizon) * dq)
    return q_gap, v_gap


def residual_gaps(model, q, qd, u, dt, gain, r0, reference, start=0.0):
    """Bounds (k,) of two implementations' momentum residual after each of k samples.

    Args:
        model: The monitor's model.
        q, qd: The samples (k+1, nq), sample 0 the previous one.
        u: The commanded torque over each interval (k, 2).
        dt, gain: The sample period (s) and Kr (1/s).
        r0: The residual at sample 0 (nq,); ``reference`` the residual after each sample
            (k, nq) (one implementation's); ``start`` the bound at sample 0.

    Per sample both evaluate r <- a r + (1 - a) (mismatch + linear) / dt, a = exp(-Kr dt),
    from p = M qd, beta = S^T qd and the torque's, K's and D's terms: their round-off (nq^2 + 16
    roundings of their sizes, divided by dt) enters through 1 - a and decays with a; the
    update rounds a r, (1 - a) times the term and their sum, and a = exp(-Kr dt) is off by
    ELEMENTARY + 1 roundings (exp and the product Kr dt) times |r|.
    """
    nq = model.nq
    a = np.exp(-gain * dt)
    p_size = mass_magnitude(model, q) * np.abs(qd).sum(axis=-1)
    beta_size = coriolis_magnitude(model, q, qd)
    torque = (np.abs(u) @ np.abs(model.G.T)).max(axis=-1) * dt
    stiff, damp = np.abs(model.K).max(), np.abs(model.D).max()
    previous = np.abs(np.asarray(r0, dtype=float)).max()
    gaps = np.empty(len(q) - 1)
    bound = start
    for j in range(len(q) - 1):
        q_mid = 0.5 * dt * (np.abs(q[j]) + np.abs(q[j + 1])) + dt * dt / 12 * (
            np.abs(qd[j]) + np.abs(qd[j + 1])
        )
        size = (
            p_size[j] + p_size[j + 1] + torque[j] + 0.5 * dt * (beta_size[j] + beta_size[j + 1])
            + stiff * q_mid.max() + damp * np.abs(q[j + 1] - q[j]).max()
        )  # fmt: skip
        now = np.abs(reference[j]).max()
        bound = (
            a * bound + (1 - a) * gap(nq * nq + 16, size) / dt + gap(3 + ELEMENTARY, previous + now)
        )
        gaps[j] = bound
        previous = now
    return gaps


def assert_within(actual, expected, bound, err_msg: str = "") -> None:
    """``assert_allclose(actual, expected, rtol=0, atol=bound)`` for a bound that is an array.

    ``bound`` broadcasts against the arrays (a bound per entry, row or env); NaNs in the same
    places are equal, and so are equal infinities (as assert_allclose has them).
    """
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    same = (actual == expected) | (np.isnan(actual) & np.isnan(expected))  # infinities too
    with np.errstate(invalid="ignore"):
        excess = np.where(same, -np.inf, np.abs(actual - expected) - bound)
    bad = ~(excess <= 0.0)
    if bad.any():
        where = np.unravel_index(int(np.argmax(np.where(bad, np.inf, excess))), bad.shape)
        raise AssertionError(
            f"{err_msg} {int(bad.sum())} of {bad.size} entries beyond the round-off bound; "
            f"at {where}: actual {actual[where]!r}, expected {expected[where]!r}, "
            f"bound {np.broadcast_to(bound, bad.shape)[where]!r}"
        )
