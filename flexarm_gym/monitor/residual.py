"""The momentum residual (16) in sampled form: the numpy reference of the compiled monitor.

    r(t) = Kr ( p(t) - p(0) - int_0^t (G u + S^T qd - K q - D qd + r) dtau )

obeys rdot = Kr (tau_F - r) (17). Over a sample interval of length dt with the torque held,
the momentum mismatch ``m = (p1 - p0) - G u dt - int (S^T qd - K q - D qd)`` and
``r1 = a r0 + (1 - a) m / dt``, ``a = exp(-Kr dt)``, are exact for a constant tau_F. In the
integral, S^T qd goes by the trapezoid; since q and qd are both measured, the damping term
is exact, ``int D qd = D (q1 - q0)``, and the stiffness term goes by Hermite's cubic rule
``int q = dt (q0 + q1)/2 + dt^2 (qd0 - qd1)/12`` (fourth order), which the 90 rad/s mode
needs at a 1 ms sensor period. With a nominal joint friction (the monitor's ``friction``) its
generalized force ``-G tau_f(G^T qd)`` joins the torque, by the trapezoid; with a nominal
actuator lag the held torque is the lag's output (:func:`lagged_torque`), not the command.
:func:`flexarm_gym.monitor.core.monitor_step` is the compiled
implementation the monitors use; the tests hold it to this one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.dynamics.plant_realism import JointFriction
from flexarm_gym.monitor.sensor_check import SENSOR_LABEL_MEANINGS
from flexarm_gym.validation import number_entries, positive_number, real_number

#: Labels of the paper's isolation rule, from which joint residuals exceed the threshold.
ISOLATION_LABELS = {
    "none": "no residual above threshold",
    "joint_1": "actuator fault at joint 1, or a collision on link 1",
    "joint_2": "actuator fault at joint 2 (a collision on link 2 normally raises r1 too)",
    "joints_1_2": "actuator faults at both joints, or a collision on link 2",
}

#: The isolation labels indexed by ``exceeds_1 + 2 exceeds_2`` (batched use: fancy indexing).
ISOLATION_BY_CODE = np.array(["none", "joint_1", "joint_2", "joints_1_2"], dtype=object)

#: Labels of the diagnosis from the complete residual over all 2 + n coordinates.
DIAGNOSIS_LABELS = {
    "none": "no residual above threshold",
    "joint_1": "only the theta1 row: actuator fault at joint 1 or collision on link 1 "
    "(these two look alike in every row)",
    "motor_2": "actuator fault at joint 2 (modal rows = phi'(0) times r2)",
    "joint_1+motor_2": "actuator faults at both joints (or motor 2 and a link-1 collision)",
    "forearm_contact": "contact on the forearm (modal rows follow phi_i(s)); see contact_estimate",
}
# The sensor check's labels (flexarm_gym.monitor.sensor_check) join them, after these (codes of
# recorded datasets index this order).
DIAGNOSIS_LABELS.update(SENSOR_LABEL_MEANINGS)

#: The numeric codes of the labels, the one mapping every numeric info and record uses (the
#: vector env's infos, the comparison's episode metrics, the recorded datasets): a label's
#: code is its index in ``ISOLATION_BY_CODE`` (``exceeds_1 + 2 exceeds_2``) or in
#: ``DIAGNOSIS_BY_CODE`` (the order of :data:`DIAGNOSIS_LABELS`).
ISOLATION_CODES: dict[str, int] = {str(label): code for code, label in enumerate(ISOLATION_BY_CODE)}
DIAGNOSIS_BY_CODE: tuple[str, ...] = tuple(DIAGNOSIS_LABELS)
DIAGNOSIS_CODES: dict[str, int] = {label: code for code, label in enumerate(DIAGNOSIS_BY_CODE)}


def residual_update_reference(
    model: FlexarmModel,
    q: np.ndarray,
    qd: np.ndarray,
    u_commanded: np.ndarray,
    dt: float,
    gain: float,
    residual: np.ndarray,
    friction: JointFriction | None = None,
) -> np.ndarray:
    """Residual after the samples ``q``, ``qd`` (k+1, 2+n), sample 0 the previous one.

    Args:
        model: The monitor's nominal model.
        q: Measured configurations, (k+1, 2+n).
        qd: Measured velocities, (k+1, 2+n).
        u_commanded: Torque held over each interval (N m), (k, 2): the command, or with a
            nominal lag its output (:func:`lagged_torque`).
        dt: Sample period (s).
        gain: Kr (1/s).
        residual: The complete residual at sample 0, (2+n,).
        friction: The nominal joint friction, or None.

    Returns:
        The complete residual at each new sample, (k, 2+n).
    """
    p = model.generalized_momentum(q, qd)
    beta = model.momentum_coriolis_term(q, qd)
    a = np.exp(-gain * dt)
    generalized_u = np.asarray(u_commanded, dtype=float) @ model.G.T
    if friction is None:
        friction_force = np.zeros_like(p)
    else:
        friction_force = friction.generalized_force(model.G, qd)
    r = np.asarray(residual, dtype=float).copy()
    out = np.empty((len(q) - 1, model.nq))
    for j in range(len(q) - 1):
        q_integral = 0.5 * dt * (q[j] + q[j + 1]) + dt * dt / 12.0 * (qd[j] - qd[j + 1])
        linear = q_integral @ model.K.T + (q[j + 1] - q[j]) @ model.D.T
        mismatch = (p[j + 1] - p[j]) - generalized_u[j] * dt - 0.5 * dt * (beta[j] + beta[j + 1])
        mismatch -= 0.5 * dt * (friction_force[j] + friction_force[j + 1])
        r = a * r + (1.0 - a) * (mismatch + linear) / dt
        out[j] = r
    return out


def lagged_torque(
    u_commanded: np.ndarray, lag: np.ndarray, start: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The torque a first-order lag applies over each interval, and its state after them.

    The plant's discrete lag (:mod:`flexarm_gym.dynamics.plant_realism`): over interval j the
    motor gives the state x_j at its start, then ``x_{j+1} = a x_j + (1 - a) u_j``.

    Args:
        u_commanded: The command held over each interval (k, 2) (N m).
        lag: The coefficients a = exp(-omega_a dt) (2,).
        start: x_0 (2,).

    Returns:
        ``(applied, end)``: the torques (k, 2) and x_k (2,).
    """
    u = np.asarray(u_commanded, dtype=float)
    a = np.asarray(lag, dtype=float)
    x = np.asarray(start, dtype=float).copy()
    applied = np.empty_like(u)
    for j in range(len(u)):
        applied[j] = x
        x = a * x + (1.0 - a) * u[j]
    return applied, x


def joints_raised(kind: str, index: int) -> tuple[int, ...]:
    """The joints (1-based) whose residuals the paper's rule says an event raises.

    A motor-j fault raises r_j only; a contact on link 1 raises r_1; a contact on link 2
    (the forearm) raises r_1 and r_2.

    Args:
        kind: ``"fault"`` or ``"contact"``.
        index: The faulty joint, or the link in contact (1 or 2).

    Raises:
        ValueError: For another kind or index.
    """
    if index not in (1, 2) or kind not in ("fault", "contact"):
        raise ValueError(f"no event {kind!r} on {index!r}: kind is fault or contact, index 1 or 2")
    if kind == "fault" or index == 1:
        return (index,)
    return (1, 2)


def joint_thresholds(value: Any) -> np.ndarray:
    """Per-joint thresholds (2,) from one number for both joints or two (N m), all > 0.

    Raises:
        ValueError: If ``value`` is not one or two positive finite numbers (strings and bools
            refused, not converted); the message names it.
    """
    return number_entries("threshold", value, 2, what="one or two positive finite numbers")


#: Largest forearm contact search grid: 1e5 points (a 7 um step on the 0.7 m forearm) is far
#: finer than the location is observable, and keeps the grid's arrays at a few MB.
MAX_CONTACT_GRID_POINTS = 100_000

#: Smallest min_contact_position (m): nearer the joint the contact signature underflows.
MIN_CONTACT_POSITION = 1e-6


class FaultIsolator:
    """Isolation (the paper's rule) and diagnosis (complete residual) from a residual.

    Shared by :class:`flexarm_gym.wrappers.ResidualMonitor` and the vector env's batched monitor.

    Args:
        model: The monitor's nominal model (for phi'(0), the mode shapes and the Jacobian).
        threshold: r_th (N m), one for both joints or one per joint (2,).
        contact_grid_step: Arc-length step of the forearm contact search (m).
        min_contact_position: Contacts closer than this to joint 2 (m) are not told from a
            motor-2 fault: there the contact's signature tends to the fault's.
        contact_misfit_ratio: A forearm contact is diagnosed when its fit's relative misfit is
            below this fraction of the motor-2 fault's.
    """

    def __init__(
        self,
        model: FlexarmModel,
        threshold: float | np.ndarray,
        contact_grid_step: float = 0.002,
        min_contact_position: float = 0.05,
        contact_misfit_ratio: float = 0.5,
    ) -> None:
        self.model = model
        self.thresholds = joint_thresholds(threshold)
        step = positive_number("contact_grid_step", contact_grid_step)
        s_min = real_number("min_contact_position", min_contact_position)
        # Not 0: at the joint a contact's signature (s, phi(s)) vanishes and fits nothing.
        if not (MIN_CONTACT_POSITION <= s_min < model.l2):
            raise ValueError(
                f"min_contact_position must lie in [{MIN_CONTACT_POSITION}, {model.l2}) m, "
                f"got {min_contact_position!r}"
            )
        points = (model.l2 - s_min) / step + 1
        if points > MAX_CONTACT_GRID_POINTS:
            raise ValueError(
                f"contact_grid_step={contact_grid_step!r} m makes a contact search grid of "
                f"{points:.3g} points; at most {MAX_CONTACT_GRID_POINTS} "
                f"(a step of at least {(model.l2 - s_min) / (MAX_CONTACT_GRID_POINTS - 1):.3g} m)"
            )
        ratio = real_number("contact_misfit_ratio", contact_misfit_ratio)
        if not (0.0 < ratio <= 1.0):
            raise ValueError(
                f"contact_misfit_ratio must lie in (0, 1], got {contact_misfit_ratio!r}"
            )
        self.contact_misfit_ratio = ratio
        # Candidate forearm contact points and the signature (s, phi(s)) of a force normal to
        # the forearm on the rows (theta2, delta): a contact's J^T F up to the small w F_parallel.
        self._s_grid = np.linspace(
            s_min, model.l2, max(2, int(round((model.l2 - s_min) / step)) + 1)
        )
        signatures = np.concatenate(
            [self._s_grid[:, None], model.mode_shapes(self._s_grid)], axis=1
        )
        self._contact_dirs = signatures / np.linalg.norm(signatures, axis=1, keepdims=True)
        g2 = model.G[1:, 1]
        self._motor2_dir = g2 / np.linalg.norm(g2)

    @staticmethod
    def isolate(exceeds: np.ndarray) -> str:
        """The paper's isolation rule for per-joint threshold exceedances (2,) bool."""
        return ISOLATION_BY_CODE[int(exceeds[0]) + 2 * int(exceeds[1])]

    def diagnose(
        self,
        residual_full: np.ndarray,
        q: np.ndarray,
        thresholds: np.ndarray | None = None,
    ) -> tuple[str, dict[str, Any] | None]:
        """Diagnosis from the complete residual at configuration ``q`` (measured).

        The rows (theta2, delta) of a motor-2 fault are proportional to (1, phi'(0)); those of
        a forearm contact at s, to (s, phi(s)) times the force normal to the forearm. The best
        fit over s (least misfit) locates the contact; the force then comes from all rows.

        Args:
            residual_full: The complete residual (2+n,) (N m).
            q: The configuration (2+n,).
            thresholds: The joint thresholds now (2,), for a time-varying threshold; default
                the isolator's. The modal rows are held to the forearm's (joint 2's).

        Returns:
            The label (one of :data:`DIAGNOSIS_LABELS`) and the contact estimate or None.
        """
        r = np.asarray(residual_full, dtype=float)
        th1, th2 = self.thresholds if thresholds is None else thresholds
        if abs(r[0]) < th1 and abs(r[1]) < th2:
            return "none", None
        v = r[1:]
        if np.max(np.abs(v)) < th2:
            return "joint_1", None
        norm = np.linalg.norm(v)
        fault_misfit = _misfit(v, self._motor2_dir, norm)
        contact_misfits = np.sqrt(np.maximum(0.0, 1.0 - (self._contact_dirs @ v / norm) ** 2))
        best = int(np.argmin(contact_misfits))
        if contact_misfits[best] < self.contact_misfit_ratio * fault_misfit:
            s_hat = float(self._s_grid[best])
            J = self.model.jacobian(q, 2, s_hat)
            force, *_ = np.linalg.lstsq(J.T, r, rcond=None)
            estimate = {"link": 2, "position": s_hat, "force": force}
            return "forearm_contact", estimate
        if abs(r[0]) >= th1:
            return "joint_1+motor_2", None
        return "motor_2", None


def _misfit(v: np.ndarray, direction: np.ndarray, norm: float) -> float:
    """Relative distance of v from the line spanned by a unit ``direction``."""
    cos = float(direction @ v) / norm
    return float(np.sqrt(max(0.0, 1.0 - cos * cos)))
