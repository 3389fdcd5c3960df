"""Online identification of an actuator fault from the momentum residual (beyond the paper).

The paper's monitor says which joint; this module says how and how much. The joint rows of
the momentum residual obey, sample by sample (:mod:`flexarm_gym.monitor.residual`, sampled form),

    r[j+1] = a r[j] + (1 - a) (u_delivered[j] - u_commanded[j]),   a = exp(-Kr dt),

so r is a known linear filter of the torque the motor fails to deliver. With the actuator
model ``u_delivered = e u + b + c tau`` (``tau`` the time since the estimate started), which
covers the kinds of :class:`flexarm_gym.scenario.ActuatorFault` (loss of effectiveness e,
bias b, stuck: e = 0 and b the locked torque, total loss: e = b = 0, drift: c the rate), the
residual from the start time ``t0`` on is *exactly* linear in (e - 1, b, c):

    r(t) - a^((t - t0)/dt) r(t0) = (e - 1) F[u](t) + b F[1](t) + c F[tau](t),

with F the residual's own filter started from zero at ``t0`` (the first term is the free
response of the residual at ``t0``, whatever fault built it up). So no lag has to be modelled:
per joint, a recursive least squares with exponential forgetting on these filtered regressors
gives (e, b, c), exact in the noise-free case as soon as the command has moved.

Each joint's estimator starts at the end of the step in which that joint's residual first
crossed its threshold (``joint_detection_times``, what the paper's isolation reads) and runs
while the episode lasts; before, the estimate is the healthy actuator (kind ``"none"``,
effectiveness 1, bias 0, confidence 0). Every estimate is finite and has one dtype per key.

The kind is read from the estimate (``tol`` the effectiveness tolerance, ``b_tol`` the bias
tolerance, by default the joint's detection threshold: the smallest torque the monitor sees):

* ``"stuck"`` / ``"total_loss"``: |e| < tol (the delivered torque does not follow the
  command), with |b| >= b_tol / below it;
* ``"effectiveness"``: |e - 1| >= tol;
* ``"drift"``: e ~ 1 and |c| * memory >= b_tol (the added torque moves by the threshold
  within one memory);
* ``"bias"``: e ~ 1, no drift, |b| >= b_tol;
* ``"none"``: e ~ 1 and b ~ 0 (not detected, or the fault has gone);
* ``"unknown"``: one of the fault kinds above, but the confidence is below
  ``min_confidence`` (too little data yet, or a disturbance the model does not explain).

A contact on link 1 acts on the joint-1 residual exactly as a motor-1 fault does (the paper's
isolation cannot tell them apart either), and over one memory its torque is close to affine
in the slowly varying command, so it reads as a fault of motor 1 (on case 4: effectiveness
about 0.85 during the contact); the monitor's ``diagnosis`` stays the place that tells
forearm contacts.

``confidence`` is the forgetting-weighted adjusted R^2 of the fit: the fraction of the
residual's recent energy (after the free response) that the fault model explains, corrected
for the three fitted parameters, in [0, 1].

The update is one compiled call per env step over all N envs and both joints
(:func:`identify_step`); :class:`FaultIdentifier` holds the state, as
:class:`flexarm_gym.monitor.core.MonitorCore` (which calls it) does for the residual.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from flexarm_gym.validation import nonnegative_number, positive_number, real_array

__all__ = [
    "FAULT_ESTIMATE_CODES",
    "FAULT_ESTIMATE_KINDS",
    "IDENTIFICATION_OPTIONS",
    "FaultIdentifier",
    "IdentificationSettings",
    "identify_step",
    "rls_update",
]

#: The kinds ``info["fault_estimate"]["kind"]`` reports, in the order of their codes.
FAULT_ESTIMATE_KINDS: tuple[str, ...] = (
    "none",
    "effectiveness",
    "bias",
    "stuck",
    "total_loss",
    "drift",
    "unknown",
)
#: The code of each kind: the vector env's ``info["fault_estimate"]["kind"]`` is an int64
#: array of these (numeric, so that gymnasium's vector wrappers take it); the single env's is
#: the names. ``FAULT_ESTIMATE_KINDS[code]`` names a code.
FAULT_ESTIMATE_CODES: dict[str, int] = {
    kind: code for code, kind in enumerate(FAULT_ESTIMATE_KINDS)
}
# Python strs in an object array, as the isolation labels are: one dtype, equal to itself,
# and what gymnasium's data_equivalence compares (it cannot take numpy str arrays).
_KIND_BY_CODE = np.array(FAULT_ESTIMATE_KINDS, dtype=object)
_NONE, _EFFECTIVENESS, _BIAS, _STUCK, _TOTAL_LOSS, _DRIFT, _UNKNOWN = range(7)

#: The options of the monitor's ``identification`` dict and their defaults.
IDENTIFICATION_OPTIONS: dict[str, Any] = {
    "memory": 0.5,
    "effectiveness_tolerance": 0.05,
    "bias_tolerance": None,
    "min_confidence": 0.9,
    "initial_covariance": 1e6,
    "drift": True,
}

# Fields of a per-(env, joint) state row.
_ACTIVE, _T0, _Z = 0, 1, 2
_PHI = 3  # 3: F[u], F[1], F[tau]
_THETA = 6  # 3: e - 1, b, c
_P = 9  # 3 x 3
_V, _E, _COUNT, _KIND, _TAU = 18, 19, 20, 21, 22
# What info reports, side by side so that one copy takes it: effectiveness, bias now, drift
# rate, confidence.
_OUT = 23
_SIZE = 27
_NP = 3  # parameters

# Layout of the estimators' constants (FaultIdentifier._params, identify_step's ``params``):
# the sample period, the residual's pole a = exp(-Kr dt), the per-sample forgetting, the
# initial covariance, the effectiveness tolerance, the two joints' bias tolerances, the
# memory (s), the minimum confidence and the drift switch (1.0 or 0.0).
_P_DT, _P_POLE, _P_FORGETTING, _P_COVARIANCE, _P_EFF_TOL, _P_BIAS_TOL = range(6)
_P_MEMORY, _P_MIN_CONFIDENCE, _P_DRIFT, _P_SIZE = range(_P_BIAS_TOL + 2, _P_BIAS_TOL + 6)


@dataclass(frozen=True)
class IdentificationSettings:
    """The validated options of the fault identification (the monitor's ``identification``).

    Attributes:
        memory: Time constant of the forgetting (s): data ``memory`` old weigh 1/e.
        effectiveness_tolerance: |e - 1| (and |e|) below this count as 1 (as 0).
        bias_tolerance: Per joint (2,) (N m): |b| below this counts as no bias; by default
            the joint's detection threshold.
        min_confidence: Below this confidence the kind is ``"unknown"``.
        initial_covariance: The RLS's initial covariance (times the identity): the prior
            std of (e - 1, b, c) squared, large for a nearly uninformative start. It is
            also the bound of the covariance's trace per parameter: the forgetting pauses
            while the data do not excite some direction (no wind-up).
        drift: Fit the drift rate c (else c = 0: two parameters, less variance, no
            ``"drift"`` kind).
    """

    memory: float
    effectiveness_tolerance: float
    bias_tolerance: np.ndarray
    min_confidence: float
    initial_covariance: float
    drift: bool

    @classmethod
    def create(cls, option: Any, thresholds: np.ndarray) -> IdentificationSettings | None:
        """Validate the monitor's ``identification`` option (None/False: off).

        Args:
            option: None, a bool, or a dict of :data:`IDENTIFICATION_OPTIONS`.
            thresholds: The monitor's per-joint base thresholds (2,) (N m), the default
                bias tolerance.

        Raises:
            ValueError: For a bad option; the message names it.
        """
        if option is None or option is False:
            return None
        if option is True:
            option = {}
        if not isinstance(option, Mapping):
            raise ValueError(f"identification must be None, a bool or a dict, got {option!r}")
        unknown = set(option) - set(IDENTIFICATION_OPTIONS)
        if unknown:
            raise ValueError(
                f"unknown identification options {sorted(unknown)}; "
                f"known: {sorted(IDENTIFICATION_OPTIONS)}"
            )
        o = {**IDENTIFICATION_OPTIONS, **option}
        memory = positive_number("identification['memory']", o["memory"])
        tol = positive_number(
            "identification['effectiveness_tolerance']", o["effectiveness_tolerance"]
        )
        if tol >= 0.5:
            raise ValueError(
                "identification['effectiveness_tolerance'] must be below 0.5 (1 and 0 must be "
                f"told apart), got {o['effectiveness_tolerance']!r}"
            )
        if o["bias_tolerance"] is None:
            bias_tol = np.array(thresholds, dtype=float)
        else:
            raw = o["bias_tolerance"]
            shape = () if np.ndim(raw) == 0 else (2,)
            bias_tol = np.broadcast_to(
                real_array("identification['bias_tolerance']", raw, shape), (2,)
            ).copy()
            if not np.all(bias_tol >= 0.0):
                raise ValueError(f"identification['bias_tolerance'] must be >= 0, got {raw!r}")
        bias_tol.setflags(write=False)
        confidence = nonnegative_number("identification['min_confidence']", o["min_confidence"])
        if confidence > 1.0:
            raise ValueError(
                f"identification['min_confidence'] must be in [0, 1], got {o['min_confidence']!r}"
            )
        p0 = positive_number("identification['initial_covariance']", o["initial_covariance"])
        if not isinstance(o["drift"], bool | np.bool_):
            raise ValueError(f"identification['drift'] must be a bool, got {o['drift']!r}")
        return cls(memory, tol, bias_tol, confidence, p0, bool(o["drift"]))


# ---------------------------------------------------------------------------- compiled update


@nb.njit(cache=True, inline="always")
def rls_update(theta, P, phi, y, forgetting, work, trace_bound=math.inf):
    """One step of recursive least squares with forgetting, in place.

    Minimizes sum_k forgetting-weight_k (y_k - phi_k . theta)^2 (plus the decaying prior):
    ``P <- P / forgetting`` then the standard gain and covariance update (symmetrized). The
    division is skipped when it would take the trace of P above ``trace_bound`` (bounded
    covariance: without excitation in some direction, P would grow without limit).

    Args:
        theta: (p,) the estimate.
        P: (p, p) its covariance (unscaled).
        phi: (p,) the regressor.
        y: The measurement.
        forgetting: The weight of the data so far, in (0, 1].
        work: (p,) scratch.
        trace_bound: The bound on trace(P).

    Returns:
        (a priori error, a posteriori error) of this measurement.
    """
    p = theta.shape[0]
    trace = 0.0
    for i in range(p):
        trace += P[i, i]
    if trace <= forgetting * trace_bound:
        for i in range(p):
            for j in range(p):
                P[i, j] /= forgetting
    denom = 1.0
    for i in range(p):
        acc = 0.0
        for j in range(p):
            acc += P[i, j] * phi[j]
        work[i] = acc  # P phi
        denom += phi[i] * acc
    prior = y
    for i in range(p):
        prior -= phi[i] * theta[i]
    for i in range(p):
        theta[i] += work[i] / denom * prior
    for i in range(p):
        for j in range(p):
            P[i, j] -= work[i] * work[j] / denom
    for i in range(p):
        for j in range(i + 1, p):
            s = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s
            P[j, i] = s
    posterior = y
    for i in range(p):
        posterior -= phi[i] * theta[i]
    return prior, posterior


@nb.njit(cache=True)
def identify_step(params, state, R, u_commanded, n_substeps, substep0, detection):
    """Advance the fault estimators of N envs and both joints over one env step, in place.

    Args:
        params: The estimators' constants, placed by this module's ``_P_*`` names (dt,
            residual pole a = exp(-Kr dt), per-sample forgetting, initial covariance,
            effectiveness tolerance, bias tolerance 1, 2, memory, min confidence, drift on).
        state: (N, 2, S) the estimators' state (layout: this module's field constants).
        R: (N, M, nq) the monitor's residuals after the step (row 0 the nominal one).
        u_commanded: (N, 2) the torque held over the step (N m).
        n_substeps: (N,) int64: the step's samples per env (0: not stepped).
        substep0: (N,) int64: the substep index of each env's first sample.
        detection: (N, 2) the joints' first detection times (inf until detected).
    """
    dt = params[_P_DT]
    a = params[_P_POLE]
    lam = params[_P_FORGETTING]
    p0 = params[_P_COVARIANCE]
    tol = params[_P_EFF_TOL]
    memory = params[_P_MEMORY]
    min_conf = params[_P_MIN_CONFIDENCE]
    drift = params[_P_DRIFT] != 0.0
    n_fit = 3 if drift else 2
    work = np.empty(_NP)
    phi = np.empty(_NP)
    for e in range(state.shape[0]):
        k = n_substeps[e]
        if k == 0:
            continue
        t_end = (substep0[e] + k) * dt
        for i in range(2):
            st = state[e, i]
            if st[_ACTIVE] == 0.0:
                if detection[e, i] == math.inf:
                    continue
                # Start at the end of the detection step: the residual's free response from
                # here is known, the regressors' filters start from zero.
                st[_ACTIVE] = 1.0
                st[_T0] = t_end
                st[_Z] = R[e, 0, i]
                for f in range(_NP):
                    st[_PHI + f] = 0.0
                    st[_THETA + f] = 0.0
                    for g in range(_NP):
                        # Without drift, c's row of P stays 0: c is never updated.
                        st[_P + f * _NP + g] = p0 if f == g and f < n_fit else 0.0
                st[_V] = 0.0
                st[_E] = 0.0
                st[_COUNT] = 0.0
                st[_KIND] = _UNKNOWN
                continue
            u = u_commanded[e, i]
            t0 = st[_T0]
            for j in range(k):
                tau = (substep0[e] + j) * dt - t0
                st[_PHI] = a * st[_PHI] + (1.0 - a) * u
                st[_PHI + 1] = a * st[_PHI + 1] + (1.0 - a)
                if drift:
                    st[_PHI + 2] = a * st[_PHI + 2] + (1.0 - a) * tau
                st[_Z] *= a
            y = R[e, 0, i] - st[_Z]
            for f in range(_NP):
                phi[f] = st[_PHI + f]
            forgetting = lam**k
            theta = st[_THETA : _THETA + _NP]
            P = st[_P : _P + _NP * _NP].reshape((_NP, _NP))
            prior, posterior = rls_update(theta, P, phi, y, forgetting, work, n_fit * p0)
            st[_V] = forgetting * st[_V] + prior * posterior
            st[_E] = forgetting * st[_E] + y * y
            st[_COUNT] = forgetting * st[_COUNT] + 1.0
            # The forgetting-weighted adjusted R^2.
            count = st[_COUNT]
            confidence = 0.0
            if count > n_fit + 1.0 and st[_E] > 0.0:
                unexplained = max(st[_V], 0.0) / st[_E]
                confidence = 1.0 - unexplained * (count - 1.0) / (count - n_fit - 1.0)
                confidence = min(max(confidence, 0.0), 1.0)
            eff = 1.0 + theta[0]
            tau_now = t_end - t0
            st[_TAU] = tau_now
            bias = theta[1] + theta[2] * tau_now
            st[_OUT] = eff
            st[_OUT + 1] = bias
            st[_OUT + 2] = theta[2]
            st[_OUT + 3] = confidence
            b_tol = params[_P_BIAS_TOL + i]
            if abs(eff) < tol:
                kind = _STUCK if abs(bias) >= b_tol else _TOTAL_LOSS
            elif abs(eff - 1.0) >= tol:
                kind = _EFFECTIVENESS
            elif abs(theta[2]) * memory >= b_tol:
                kind = _DRIFT
            elif abs(bias) >= b_tol:
                kind = _BIAS
            else:
                kind = _NONE
            # A fault kind needs a fit that explains the residual; the healthy actuator does
            # not (after a fault or a contact ends there is nothing left to explain).
            if kind != _NONE and confidence < min_conf:
                kind = _UNKNOWN
            st[_KIND] = kind


# ---------------------------------------------------------------------------- state of N envs


class FaultIdentifier:
    """The fault estimators of N envs (both joints each): state and per-step update.

    Args:
        settings: The validated options.
        n_envs: N.
        dt: The sensor sample period (s).
        gain: The residual's gain Kr (1/s).
    """

    def __init__(self, settings: IdentificationSettings, n_envs: int, dt: float, gain: float):
        self.settings = s = settings
        self.n_envs = int(n_envs)
        self._params = params = np.zeros(_P_SIZE)
        params[_P_DT] = dt
        params[_P_POLE] = math.exp(-gain * dt)
        params[_P_FORGETTING] = math.exp(-dt / s.memory)
        params[_P_COVARIANCE] = s.initial_covariance
        params[_P_EFF_TOL] = s.effectiveness_tolerance
        params[_P_BIAS_TOL : _P_BIAS_TOL + 2] = s.bias_tolerance
        params[_P_MEMORY] = s.memory
        params[_P_MIN_CONFIDENCE] = s.min_confidence
        params[_P_DRIFT] = float(s.drift)
        #: (N, 2, S) per env and joint: the estimator's state.
        self.state = np.zeros((self.n_envs, 2, _SIZE))
        self.reset(np.ones(self.n_envs, dtype=bool))

    def reset(self, mask: np.ndarray) -> None:
        """Forget the estimates of the envs of ``mask`` (an episode starts)."""
        self.state[mask] = 0.0
        self.state[mask, :, _OUT] = 1.0  # the healthy actuator

    def update(
        self,
        R: np.ndarray,
        u_commanded: np.ndarray,
        n_substeps: np.ndarray,
        first_substep: np.ndarray,
        detection: np.ndarray,
    ) -> None:
        """Advance every estimator over one env step (see :func:`identify_step`)."""
        identify_step(self._params, self.state, R, u_commanded, n_substeps, first_substep,
                      detection)  # fmt: skip

    def effectiveness_bias(self, rows: Any = slice(None)) -> np.ndarray:
        """The identified effectiveness and added torque now (N m) of the envs ``rows``.

        (..., 4): both joints' effectiveness, then both joints' added torque (1 and 0 before a
        joint's detection), what :meth:`estimates` reports, without building the dict.
        """
        out = self.state[rows][..., _OUT : _OUT + 2]
        return np.concatenate([out[..., 0], out[..., 1]], axis=-1)

    def unactuated(self, rows: Any = slice(None)) -> np.ndarray:
        """Whether each joint's actuator reads as stuck or lost now, (..., 2) bool.

        The kinds ``"stuck"`` and ``"total_loss"`` of :meth:`estimates`: the delivered
        torque does not follow the command.
        """
        kind = self.state[rows][..., _KIND]
        return (kind == _STUCK) | (kind == _TOTAL_LOSS)

    def estimates(self, rows: Any = slice(None), codes: bool = False) -> dict[str, np.ndarray]:
        """The estimates of the envs ``rows`` (an index: (2,) each; a slice: (n, 2) each).

        Args:
            rows: The envs.
            codes: Report ``kind`` as int64 codes (:data:`FAULT_ESTIMATE_CODES`, what the
                vector env's infos carry) instead of the names (what the single env's do).

        Returns:
            ``kind`` (a name, or its code), ``effectiveness``, ``bias`` (the added torque now,
            b + c tau, N m), ``drift_rate`` (c, N m/s) and ``confidence``; before a joint's
            detection the healthy actuator: ``"none"`` (code 0), 1, 0, 0, 0.
        """
        st = self.state[rows]
        # One copy holds the four numbers; the keys view it (this runs every step).
        out = st[..., _OUT : _OUT + 4].copy()
        kind = st[..., _KIND].astype(np.int64 if codes else np.intp)
        return {
            "kind": kind if codes else _KIND_BY_CODE[kind],
            "effectiveness": out[..., 0],
            "bias": out[..., 1],
            "drift_rate": out[..., 2],
            "confidence": out[..., 3],
        }
