"""The fault monitor of N Flexarm envs: settings, per-env state and one compiled sample loop.

One implementation of everything :class:`flexarm_gym.wrappers.ResidualMonitor` (N = 1) and
the vector env (``FlexarmVectorEnv(monitor={...})``) report, so the two cannot disagree:

* :class:`MonitorSettings`: every option, validated once (frozen).
* :class:`MonitorCore`: the state of N envs (arrays with a leading env axis, reset per env by
  mask) and :meth:`MonitorCore.update`, one call of the compiled :func:`monitor_step` per env
  step, which runs for each 1 ms sensor sample of the step and each env:

  1. with ``state_source="observer"``, the disturbance-augmented extended Kalman filter of
     :class:`flexarm_gym.monitor.observer.FlexarmEKF` (prediction by the compiled RK4 of the
     monitor's model with ``u + d`` held, the Jacobian by central differences of that map,
     the covariance prediction, the 3x3 update in Joseph form, symmetrization and the
     non-finite check), on the sensor readings (theta_c1, theta_c2, y_tip);
  2. the momentum residual of :mod:`flexarm_gym.monitor.residual` (sampled form) from the measured
     or estimated state;
  3. with ``uncertainty``, the residuals of the perturbed models (their constants stacked
     after the nominal ones) whose differences from the nominal one give sigma(t)
     (:mod:`flexarm_gym.monitor.uncertainty`) and the step's thresholds;
  4. blanking, the step's peak |r| and the detection times;
  5. the sensor check (:func:`flexarm_gym.monitor.sensor_check.check_env`: which sensor is
     faulty) on the measured samples, or with the observer on the readings against the
     filter's rates.

  Isolation, diagnosis and contact localization
  (:class:`flexarm_gym.monitor.residual.FaultIsolator`) are applied on top, in
  :meth:`MonitorCore.infos` (batched) and :meth:`MonitorCore.info` (one env, what the single wrapper
  reports).

:class:`flexarm_gym.monitor.observer.FlexarmEKF` stays the numpy reference of the compiled filter
(``tests/test_monitor_core.py`` holds the two together to 1e-9), and
:func:`flexarm_gym.monitor.residual.residual_update_reference` that of the residual.

The envs are independent: over many envs the sample loop runs on numba's threads
(``numba.prange``), with each env's arithmetic in a fixed order, so the results are the same
bit for bit whatever ``numba.set_num_threads`` says.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexarm_gym.dynamics import kernels
from flexarm_gym.dynamics.kernels import (
    _JD1,
    _JD2,
    _friction_torque,
    _integrate,
    _momentum_rows,
    lag_update,
    model_views,
    pack_models,
)
from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.dynamics.plant_realism import JointFriction, lag_coefficient
from flexarm_gym.monitor.identification import FaultIdentifier, IdentificationSettings
from flexarm_gym.monitor.observer import FlexarmEKF
from flexarm_gym.monitor.residual import (
    DIAGNOSIS_CODES,
    ISOLATION_BY_CODE,
    FaultIsolator,
    joint_thresholds,
)
from flexarm_gym.monitor.sensor_check import (
    _CODE,
    _S,
    _TIME,
    CHECK_STATE_SIZE,
    SENSOR_DIAGNOSIS_LABELS,
    SensorCheck,
    check_env,
)
from flexarm_gym.monitor.uncertainty import perturbed_models, uncertainty_spec
from flexarm_gym.validation import (
    MAX_EPISODE_SUBSTEPS,
    choice,
    instance_of,
    number_in_range,
    positive_number,
)

__all__ = [
    "MONITOR_OPTIONS",
    "OBSERVATION_OPTIONS",
    "STATE_SOURCES",
    "EstimateView",
    "MonitorCore",
    "MonitorSettings",
    "SensitivityView",
    "monitor_step",
]

#: Where the monitor takes (q, qd) from: the measured full state (the paper's assumption),
#: or a FlexarmEKF fed with the encoder and tip-sensor readings of every sample.
STATE_SOURCES = ("measured", "observer")

#: Bound of the residual entries the monitor appends to the observation (N m): the
#: observation space's, so that a diverging residual stays inside it.
OBSERVATION_LIMIT = 1e3
#: What the monitor may append to the env's observation.
OBSERVATION_OPTIONS = (
    None,
    "residual",
    "residual_full",
    "residual_identification",
    "fault_estimate",
)
#: The observation options that append the fault identification's estimates.
_IDENTIFICATION_OBSERVATIONS = ("residual_identification", "fault_estimate")

#: Largest ``uncertainty_scale``: a factor on sigma(t), a standard deviation (3 is the
#: 99.7 % band); a band of 100 sigma would hide any fault, and a larger factor only
#: brings the threshold closer to overflowing.
MAX_UNCERTAINTY_SCALE = 100.0

#: Largest ``sensor_threshold`` (rad/s, on the low-passed kinematic residual): twenty times
#: the 50 rad/s joint rate that ends an episode, so a larger threshold can never be crossed.
MAX_SENSOR_THRESHOLD = 1e3

#: The monitor's options and their defaults (the arguments of
#: ``flexarm_gym.wrappers.ResidualMonitor``).
MONITOR_OPTIONS: dict[str, Any] = {
    "gain": 100.0,
    "threshold": 0.01,
    "model": None,
    "observation": None,
    "contact_grid_step": 0.002,
    "min_contact_position": 0.05,
    "contact_misfit_ratio": 0.5,
    "state_source": "measured",
    "observer": None,
    "blanking": 0.0,
    "uncertainty": None,
    "uncertainty_scale": 3.0,
    "sensor_threshold": None,
    "identification": None,
    "friction": None,
    "actuator_bandwidth": None,
}

#: residual_exceeds of each isolation code (bit 0: joint 1, bit 1: joint 2), copied per step.
_EXCEEDS_BY_CODE = np.array([[False, False], [True, False], [False, True], [True, True]])
_EXCEEDS_BY_CODE.setflags(write=False)
# The same rows as arrays of their own (copying one costs half of indexing and copying),
# and the isolation labels as a tuple (the same str objects), for MonitorCore.info.
_EXCEEDS_ROWS = tuple(row.copy() for row in _EXCEEDS_BY_CODE)
_ISOLATION_LABELS = tuple(ISOLATION_BY_CODE)

# Codes of MonitorCore.status.
_OK, _DIVERGED = 0, 1
# Arming tolerance of the blanking window (a step ending at the window's end arms).
_ARM_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class MonitorSettings:
    """The validated options of a monitor (see :class:`flexarm_gym.wrappers.ResidualMonitor`).

    Build it with :meth:`create`, which checks every option and raises a ValueError naming
    the bad one; the fields are then consistent and final.

    Attributes:
        gain: Kr (1/s).
        threshold: The threshold as given (one number or two).
        thresholds: Per joint (2,) (N m), the constant part of the threshold.
        model: The monitor's nominal model.
        observation: None, ``"residual"`` or ``"residual_full"``.
        state_source: ``"measured"`` or ``"observer"``.
        observer: The FlexarmEKF arguments with ``state_source="observer"`` (the defaults
            merged in), else None.
        blanking: Start-up window (s).
        uncertainty: Relative std per uncertain constant, or None.
        uncertainty_scale: The factor on sigma.
        dt: The sensor sample period (s), the env's ``sim_dt``.
        isolator: The isolation and diagnosis rules on the monitor's model.
        ekf: The FlexarmEKF holding the filter's constants (never stepped), or None.
        sensitivity_labels: The perturbed constants behind sigma, e.g. ``"J1t"``, ``"h[0]"``.
        sensor_threshold: The sensor check's threshold
            (:class:`flexarm_gym.monitor.sensor_check.SensorCheck`), None for its default.
        identification: The fault identification's options
            (:class:`flexarm_gym.monitor.identification.IdentificationSettings`), or None (off).
        friction: The nominal joint friction the residual's momentum balance subtracts
            (:class:`flexarm_gym.dynamics.plant_realism.JointFriction`, the plant's law,
            evaluated at the monitor's measured or estimated joint rates), or None (off).
        actuator_bandwidth: The nominal actuator's first-order lag omega_a per joint (2,)
            (rad/s) the commanded torque goes through before the filter and the residual use
            it (the plant's exact discrete lag), or None (the commanded torque is applied).
        lag: Its coefficients a = exp(-omega_a dt) (2,), or None.
    """

    gain: float
    threshold: Any
    thresholds: np.ndarray
    model: FlexarmModel
    observation: str | None
    state_source: str
    observer: dict[str, Any] | None
    blanking: float
    uncertainty: dict[str, float] | None
    uncertainty_scale: float
    dt: float
    isolator: FaultIsolator
    ekf: FlexarmEKF | None
    sensitivity_labels: tuple[str, ...]
    sensor_threshold: float | None
    identification: IdentificationSettings | None
    friction: JointFriction | None
    actuator_bandwidth: np.ndarray | None
    lag: np.ndarray | None
    _models: tuple[FlexarmModel, ...] = field(repr=False)

    @classmethod
    def create(
        cls,
        env_model: FlexarmModel,
        dt: float,
        options: Mapping[str, Any] | None = None,
        observer_defaults: Mapping[str, Any] | None = None,
    ) -> MonitorSettings:
        """Validate the monitor ``options`` for an env with ``env_model`` sampled every ``dt``.

        Args:
            env_model: The env's (nominal) model: the default monitor model, and the number
                of modes the monitor's model must have.
            dt: The env's sensor sample period ``sim_dt`` (s).
            options: Any of :data:`MONITOR_OPTIONS` (the others keep their defaults).
            observer_defaults: FlexarmEKF arguments under the given ``observer`` ones
                (default ``{"disturbance": True}``, the monitor's filter).

        Raises:
            ValueError: For an unknown option or a bad value; the message names it.
        """
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"monitor must be a bool or a dict, got {options!r}")
        given = dict(options or {})
        unknown = set(given) - set(MONITOR_OPTIONS)
        if unknown:
            raise ValueError(
                f"unknown monitor options {sorted(unknown)}; known: {sorted(MONITOR_OPTIONS)}"
            )
        o = {**MONITOR_OPTIONS, **given}
        model = instance_of("model", env_model if o["model"] is None else o["model"], FlexarmModel)
        if model.nq != env_model.nq:
            raise ValueError(
                f"the monitor's model has {model.n_modes} modes, the env's {env_model.n_modes}"
            )
        gain = positive_number("gain", o["gain"])
        thresholds = joint_thresholds(o["threshold"])
        thresholds.setflags(write=False)
        dt = positive_number("dt", dt)
        # A window longer than the longest episode (MAX_EPISODE_SUBSTEPS substeps of dt)
        # would never arm: the monitor would never detect.
        blanking = number_in_range("blanking", o["blanking"], 0.0, MAX_EPISODE_SUBSTEPS * dt)
        scale = number_in_range(
            "uncertainty_scale", o["uncertainty_scale"], 0.0, MAX_UNCERTAINTY_SCALE
        )
        stds = uncertainty_spec(o["uncertainty"])
        observation = choice("observation", o["observation"], OBSERVATION_OPTIONS)
        isolator = FaultIsolator(
            model,
            thresholds,
            contact_grid_step=o["contact_grid_step"],
            min_contact_position=o["min_contact_position"],
            contact_misfit_ratio=o["contact_misfit_ratio"],
        )
        source = choice("state_source", o["state_source"], STATE_SOURCES)
        observer = o["observer"]
        ekf = None
        if source == "observer":
            if not isinstance(observer, dict | None):
                raise ValueError(
                    f"observer must be None or a dict of FlexarmEKF arguments, got {observer!r}"
                )
            defaults = {"disturbance": True} if observer_defaults is None else observer_defaults
            observer = {**defaults, **(observer or {})}
            # The observer knows what the monitor knows: its nominal model.
            ekf = FlexarmEKF(model, dt=dt, **observer)
        elif observer is not None:
            raise ValueError("observer settings need state_source='observer'")
        sensor_threshold = o["sensor_threshold"]
        if sensor_threshold is not None:
            sensor_threshold = positive_number("sensor_threshold", sensor_threshold)
            if sensor_threshold > MAX_SENSOR_THRESHOLD:
                raise ValueError(
                    "sensor_threshold must be a positive number at most "
                    f"{MAX_SENSOR_THRESHOLD:g} rad/s (MAX_SENSOR_THRESHOLD), "
                    f"got {o['sensor_threshold']!r}"
                )
        identification = IdentificationSettings.create(o["identification"], thresholds)
        if observation in _IDENTIFICATION_OBSERVATIONS and identification is None:
            raise ValueError(
                f"observation={observation!r} appends the fault identification's "
                "estimates: it needs identification=True (or a dict of its options), got "
                f"identification={o['identification']!r}"
            )
        # What the monitor knows of the plant's realism (flexarm_gym.dynamics.plant_realism):
        # the same law and the same discrete lag as the plant's, with nominal constants.
        friction = JointFriction.from_spec("friction", o["friction"])
        bandwidth = lag = None
        if o["actuator_bandwidth"] is not None:
            lag = lag_coefficient("actuator_bandwidth", o["actuator_bandwidth"], dt)
            bandwidth = -np.log(lag) / dt
            lag.setflags(write=False)
            bandwidth.setflags(write=False)
        moved = perturbed_models(model, stds) if stds is not None else []
        return cls(
            gain=gain,
            threshold=o["threshold"],
            thresholds=thresholds,
            model=model,
            observation=observation,
            state_source=source,
            observer=observer,
            blanking=blanking,
            uncertainty=stds,
            uncertainty_scale=scale,
            dt=dt,
            isolator=isolator,
            ekf=ekf,
            sensitivity_labels=tuple(label for label, _ in moved),
            sensor_threshold=sensor_threshold,
            identification=identification,
            friction=friction,
            actuator_bandwidth=bandwidth,
            lag=lag,
            _models=(model, *(m for _, m in moved)),
        )

    @property
    def observation_size(self) -> int:
        """How many entries the monitor appends to the env's observation."""
        if self.observation is None:
            return 0
        sizes = {"residual": 2, "residual_identification": 6, "fault_estimate": 4}
        return sizes.get(self.observation, self.model.nq)


# ---------------------------------------------------------------------------- compiled loop
#
# Few arguments on purpose: numba unboxes every array argument of every call (about 0.07 us
# each), which is most of a single env's monitor step (scripts/kernel_args_benchmark.py: one
# flat array is the cheapest container, a NamedTuple of arrays the dearest). So the kernel
# takes the models as one stacked array, the filter's constants as one, the float constants
# (the sensor check's included) in the parameters, the on/off switches and sizes as one int
# array, its scratch as one array, and the per-env state (the sensor check's included) as one
# (N, S) array: a row's fields are named by StateLayout (the one definition of where each
# lives), which the kernels, the Python side's views (MonitorCore.R, .Z, ...) and the vector
# env's info record (flexarm_gym.envs.fused_step.write_info_rows) all read.


class StateLayout(NamedTuple):
    """The fields of a row of the monitor's per-env state: the column each starts at.

    Attributes:
        residual: R, the complete residual of each model (M, nq), row 0 the nominal one.
        threshold: The thresholds applied to the last step's samples (2).
        sigma: Their sigma(t) parts (2); threshold to sigma are ``reported`` (4).
        peak: The largest |r_i| over the last step's samples (2).
        detection: The joints' detection times (2), inf until then.
        first_detection: The first detection time (1).
        armed: 1.0 past the blanking window, else 0.0 (1).
        status: _OK, or _DIVERGED once the filter diverged (1).
        q_last: The (measured or estimated) configuration of the last sample (nq).
        innovation: The filter's last innovation (3).
        z: The filter's state (nz).
        p: The filter's covariance (nz, nz).
        lag: The nominal actuator lag's state, the torque applied at the next sample's start
            (2; zeros without ``actuator_bandwidth``).
        sensor: The sensor check's state
            (:data:`flexarm_gym.monitor.sensor_check.CHECK_STATE_SIZE`).
        sensor_residual, sensor_code, sensor_time: Its low-passed residuals (3), the code of
            the sensor it named (-1: none) and its detection time (1 each), inside ``sensor``.
        size: The row's length.
    """

    residual: int
    threshold: int
    sigma: int
    peak: int
    detection: int
    first_detection: int
    armed: int
    status: int
    q_last: int
    innovation: int
    z: int
    p: int
    lag: int
    sensor: int
    sensor_residual: int
    sensor_code: int
    sensor_time: int
    size: int


@register_jitable
def state_layout(n_models: int, nq: int, nz: int) -> StateLayout:
    """The :class:`StateLayout` of M models, nq coordinates and an nz-state filter (0: none)."""
    residual = 0
    threshold = n_models * nq
    sigma = threshold + 2
    peak = sigma + 2
    detection = peak + 2
    first_detection = detection + 2
    armed = first_detection + 1
    status = armed + 1
    q_last = status + 1
    innovation = q_last + nq
    z = innovation + 3
    p = z + nz
    lag = p + nz * nz
    sensor = lag + 2
    size = sensor + CHECK_STATE_SIZE
    return StateLayout(
        residual,
        threshold,
        sigma,
        peak,
        detection,
        first_detection,
        armed,
        status,
        q_last,
        innovation,
        z,
        p,
        lag,
        sensor,
        sensor + _S,
        sensor + _CODE,
        sensor + _TIME,
        size,
    )


# The monitor's switches and sizes (int64: see monitor_step), its float params (the base
# thresholds of the two joints from _P_BASE on), and where the sensor check's constants
# start in them (after the monitor's own). The nominal friction (10: b, F_c, F_s, v_s, eps
# of each joint, JointFriction.packed) and lag coefficients (2) follow the sensor check's
# constants, from params[switches[_S_REALISM]] on.
_S_OBSERVER, _S_DISTURBANCE, _S_SIGMA, _S_NZ, _S_NQ, _S_FRICTION, _S_LAG, _S_REALISM = range(8)
_R_LAG = 10
_P_DT, _P_GAIN, _P_SCALE, _P_BLANKING, _P_JACOBIAN_STEP, _P_BASE = range(6)
_CHECK_PARAMS = _P_BASE + 2


@register_jitable
def monitor_layout(models, switches, nq):
    """The :class:`StateLayout` of a monitor's kernel arrays (its models and switches)."""
    return state_layout(models.shape[0], nq, switches[_S_NZ])


class ResidualWork(NamedTuple):
    """Where the residual loop's scratch of N envs and K+1 samples starts (flat, floats).

    Attributes:
        p, beta: The momenta M qd and the terms S^T qd of every model's samples
            (M, N (K+1), nq) each.
        abs_r: |r| of the nominal joint residuals at each new sample (N, K+1, 2).
        size: The scratch's length.
    """

    p: int
    beta: int
    abs_r: int
    size: int


@register_jitable
def residual_work_layout(n_models, n_env, n_rows, nq):
    """The :class:`ResidualWork` of M models, N envs, K+1 samples and nq coordinates."""
    block = n_models * n_env * n_rows * nq
    return ResidualWork(0, block, 2 * block, 2 * block + n_env * n_rows * 2)


class FilterScratch(NamedTuple):
    """Where each array of one env's scratch of the filter's update starts (flat, floats).

    Attributes:
        Xq, Xv, Xu: The nominal and the 2 nz perturbed states and inputs of the prediction
            (1 + 2 nz rows of nq, nq and 2).
        work: The RK4's scratch (5, nq).
        F, T, Pp, A: The Jacobian, a product, the predicted covariance, I - K H (nz, nz).
        K, HP, S: The gain (nz, 3), H P (3, nz), the innovation covariance (3, 3).
        eps, zn, inn: The difference steps (nz), the new state (nz), the innovation (3).
        size: The scratch's length.
    """

    Xq: int
    Xv: int
    Xu: int
    work: int
    F: int
    T: int
    Pp: int
    A: int
    K: int
    HP: int
    S: int
    eps: int
    zn: int
    inn: int
    size: int


@register_jitable
def filter_scratch_layout(nq, nz):
    """The :class:`FilterScratch` of nq coordinates and an nz-state filter."""
    rows = 1 + 2 * nz
    Xq = 0
    Xv = Xq + rows * nq
    Xu = Xv + rows * nq
    work = Xu + rows * 2
    F = work + 5 * nq
    T = F + nz * nz
    Pp = T + nz * nz
    A = Pp + nz * nz
    K = A + nz * nz
    HP = K + nz * 3
    S = HP + 3 * nz
    eps = S + 9
    zn = eps + nz
    inn = zn + nz
    return FilterScratch(Xq, Xv, Xu, work, F, T, Pp, A, K, HP, S, eps, zn, inn, inn + 3)


@register_jitable
def filter_scratch_views(w, nq, nz):
    """One env's filter scratch ``w`` as its arrays (:class:`FilterScratch`'s order)."""
    rows = 1 + 2 * nz
    at = filter_scratch_layout(nq, nz)
    return (
        w[at.Xq : at.Xq + rows * nq].reshape((rows, nq)),
        w[at.Xv : at.Xv + rows * nq].reshape((rows, nq)),
        w[at.Xu : at.Xu + rows * 2].reshape((rows, 2)),
        w[at.work : at.work + 5 * nq].reshape((5, nq)),
        w[at.F : at.F + nz * nz].reshape((nz, nz)),
        w[at.T : at.T + nz * nz].reshape((nz, nz)),
        w[at.Pp : at.Pp + nz * nz].reshape((nz, nz)),
        w[at.A : at.A + nz * nz].reshape((nz, nz)),
        w[at.K : at.K + nz * 3].reshape((nz, 3)),
        w[at.HP : at.HP + 3 * nz].reshape((3, nz)),
        w[at.S : at.S + 9].reshape((3, 3)),
        w[at.eps : at.eps + nz],
        w[at.zn : at.zn + nz],
        w[at.inn : at.inn + 3],
    )


class FilterWork(NamedTuple):
    """Where the filter's work arrays of N envs start in its flat work buffer (floats).

    Attributes:
        est_q, est_qd: The estimated configurations and velocities at the samples
            (N, K+1, nq) each, what the residual loop then reads.
        scratch: Each env's scratch of the update (N, :class:`FilterScratch` size).
        size: The buffer's length.
    """

    est_q: int
    est_qd: int
    scratch: int
    size: int


@register_jitable
def filter_work_layout(n_envs, n_rows, nq, nz):
    """The :class:`FilterWork` of N envs, K+1 samples, nq coordinates and nz states."""
    block = n_envs * n_rows * nq
    scratch = 2 * block
    return FilterWork(0, block, scratch, scratch + n_envs * filter_scratch_layout(nq, nz).size)


@register_jitable
def filter_work_views(work, n_envs, n_rows, nq, nz):
    """``(est_q, est_qd, scratch)``: the filter's work buffer as its arrays."""
    at = filter_work_layout(n_envs, n_rows, nq, nz)
    block = n_envs * n_rows * nq
    return (
        work[at.est_q : at.est_q + block].reshape((n_envs, n_rows, nq)),
        work[at.est_qd : at.est_qd + block].reshape((n_envs, n_rows, nq)),
        work[at.scratch : at.size].reshape((n_envs, filter_scratch_layout(nq, nz).size)),
    )


@register_jitable
def ekf_views(ekf_consts, nz):
    """The filter's ``(H, R, Q)``, (3, nz), (3, 3) and (nz, nz), as views of its constants."""
    return (
        ekf_consts[0 : 3 * nz].reshape((3, nz)),
        ekf_consts[3 * nz : 3 * nz + 9].reshape((3, 3)),
        ekf_consts[3 * nz + 9 : 3 * nz + 9 + nz * nz].reshape((nz, nz)),
    )


@register_jitable
def lag_sample(has_lag, a0, a1, x0, x1, u0, u1):
    """The torques applied over one sample and the nominal lag's next state.

    With ``has_lag``, the monitor's nominal actuator (the plant's discrete lag,
    :func:`~flexarm_gym.dynamics.kernels.lag_update`, coefficients ``a0``, ``a1``) gives over
    the sample its state at the sample's start, ``(x0, x1)``, and moves on under the
    commanded ``(u0, u1)``; without, the commanded torque is applied and the state is kept.
    What the filter and the residual loop both take.

    Returns:
        ``(v0, v1, x0, x1)``: the applied torques, then the lag's state after the sample.
    """
    if has_lag:
        return x0, x1, lag_update(a0, x0, u0), lag_update(a1, x1, u1)
    return u0, u1, x0, x1


@register_jitable
def _mat_mul(A, B, out):
    """``out = A @ B``, each entry summed over the inner index in order from 0.0.

    The filter's products on its small matrices (a transpose is passed as a view, ``F.T``):
    loops, not ``@``, so that every entry is the same sum in the same order on any build.
    """
    for a in range(A.shape[0]):
        for b in range(B.shape[1]):
            acc = 0.0
            for c in range(A.shape[1]):
                acc += A[a, c] * B[c, b]
            out[a, b] = acc


@nb.njit(cache=True)
def _ekf_sample(model, ekf, z, P, u0, u1, y, innovation, w, loads):
    """One step of FlexarmEKF.step on (z, P) in place; False (nothing changed) if non-finite.

    ``model`` is the monitor's nominal model (:func:`flexarm_gym.dynamics.kernels.model_views`),
    ``ekf`` the filter's ``(H, R, Q, jacobian_step, dt, disturbance)``, ``w`` one env's
    scratch (:func:`filter_scratch_views`), ``loads`` the RK4's (empty) contact slots.
    """
    Nm = model[5]
    H, Rm, Qm, jac_step, dt, disturbance = ekf
    Xq, Xv, Xu, work, F, T, Pp, A, K, HP, S, eps, zn, inn = w
    nz = z.shape[0]
    nq = Nm.shape[1] + 2
    nx = 2 * nq
    rows = 1 + 2 * nz

    # ---- prediction and its Jacobian (FlexarmEKF.predict_with_jacobian): the nominal state
    # and the 2 nz perturbed ones through one batched RK4 of the monitor's model, u + d held.
    for i in range(nz):
        eps[i] = jac_step * (1.0 + abs(z[i]))
    for r in range(rows):
        for i in range(nq):
            Xq[r, i] = z[i]
            Xv[r, i] = z[nq + i]
        if disturbance:
            Xu[r, 0] = z[nx]
            Xu[r, 1] = z[nx + 1]
        else:
            Xu[r, 0] = 0.0
            Xu[r, 1] = 0.0
    for i in range(nz):
        up = z[i] + eps[i]
        down = z[i] - eps[i]
        if i < nq:
            Xq[1 + i, i] = up
            Xq[1 + nz + i, i] = down
        elif i < nx:
            Xv[1 + i, i - nq] = up
            Xv[1 + nz + i, i - nq] = down
        else:
            Xu[1 + i, i - nx] = up
            Xu[1 + nz + i, i - nx] = down
    for r in range(rows):
        if disturbance:
            Xu[r, 0] = u0 + Xu[r, 0]
            Xu[r, 1] = u1 + Xu[r, 1]
        else:
            Xu[r, 0] = u0
            Xu[r, 1] = u1
    _integrate(model, (Xq, Xv, Xu), loads, dt, work, True, False)
    for i in range(nz):
        two_eps = 2.0 * eps[i]
        for a in range(nq):
            F[a, i] = (Xq[1 + i, a] - Xq[1 + nz + i, a]) / two_eps
            F[nq + a, i] = (Xv[1 + i, a] - Xv[1 + nz + i, a]) / two_eps
    for a in range(nx, nz):
        # d's rows: the random walk's identity, exactly (not rounded differences).
        for i in range(nz):
            F[a, i] = 0.0
        F[a, a] = 1.0
    # z_pred into zn (d is kept).
    for i in range(nq):
        zn[i] = Xq[0, i]
        zn[nq + i] = Xv[0, i]
    for i in range(nx, nz):
        zn[i] = z[i]

    # ---- covariance prediction P_pred = F P F^T + Q
    _mat_mul(F, P, T)
    _mat_mul(T, F.T, Pp)
    for a in range(nz):
        for b in range(nz):
            Pp[a, b] += Qm[a, b]

    # ---- update: S = H P H^T + R, K = P H^T S^-1 (Cholesky solve of the SPD 3x3 S)
    _mat_mul(H, Pp, HP)
    _mat_mul(HP, H.T, S)
    for r in range(3):
        for s in range(3):
            S[r, s] += Rm[r, s]
    l00 = math.sqrt(S[0, 0])
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    l11 = math.sqrt(S[1, 1] - l10 * l10)
    l21 = (S[2, 1] - l20 * l10) / l11
    l22 = math.sqrt(S[2, 2] - l20 * l20 - l21 * l21)
    for b in range(nz):
        y0 = HP[0, b] / l00
        y1 = (HP[1, b] - l10 * y0) / l11
        y2 = (HP[2, b] - l20 * y0 - l21 * y1) / l22
        x2 = y2 / l22
        x1 = (y1 - l21 * x2) / l11
        x0 = (y0 - l10 * x1 - l20 * x2) / l00
        K[b, 0] = x0
        K[b, 1] = x1
        K[b, 2] = x2
    for r in range(3):
        acc = 0.0
        for c in range(nz):
            acc += H[r, c] * zn[c]
        inn[r] = y[r] - acc
    for b in range(nz):
        zn[b] = zn[b] + (K[b, 0] * inn[0] + K[b, 1] * inn[1] + K[b, 2] * inn[2])
    # Joseph form: P = (I - K H) P_pred (I - K H)^T + K R K^T, then symmetrized. The
    # scratch is reused once free: HP (after the gain) holds (K R)^T, Pp (after its last
    # use) K R K^T, F the unsymmetrized P.
    _mat_mul(K, H, A)
    for a in range(nz):
        for b in range(nz):
            A[a, b] = (1.0 if a == b else 0.0) - A[a, b]
    _mat_mul(A, Pp, T)
    KR = HP.T
    _mat_mul(K, Rm, KR)
    _mat_mul(KR, K.T, Pp)
    _mat_mul(T, A.T, F)
    for a in range(nz):
        for b in range(nz):
            F[a, b] += Pp[a, b]
    finite = True
    for a in range(nz):
        if not math.isfinite(zn[a]):
            finite = False
        for b in range(nz):
            if not math.isfinite(F[a, b]):
                finite = False
    if not finite:
        return False
    for a in range(nz):
        z[a] = zn[a]
        for b in range(nz):
            P[a, b] = 0.5 * (F[a, b] + F[b, a])
    for r in range(3):
        innovation[r] = inn[r]
    return True


@nb.njit(cache=True)
def _filter_env(e, monitor, inputs, state, est_q, est_qd, scratch, loads):
    """The filter over env ``e``'s samples: its estimates into est_q[e], est_qd[e].

    ``monitor`` is ``(models, ekf_consts, params, switches)``, ``inputs`` ``(outputs,
    n_substeps, substep0, u_commanded)`` (see :func:`monitor_step`).
    """
    models, ekf_consts, params, switches = monitor
    outputs, n_substeps, _, u_commanded = inputs
    dt = params[_P_DT]
    jac_step = params[_P_JACOBIAN_STEP]
    disturbance = switches[_S_DISTURBANCE] != 0
    nz = switches[_S_NZ]
    nq = est_q.shape[2]
    n = nq - 2
    layout = monitor_layout(models, switches, nq)
    st = state[e]
    k = n_substeps[e]
    if k == 0 or st[layout.status] != _OK:
        return
    z = st[layout.z : layout.z + nz]
    P = st[layout.p : layout.p + nz * nz].reshape((nz, nz))
    H, Rm, Qm = ekf_views(ekf_consts, nz)
    ekf = (H, Rm, Qm, jac_step, dt, disturbance)
    model = model_views(models, 0, n)
    w = filter_scratch_views(scratch[e], nq, nz)
    u0 = u_commanded[e, 0]
    u1 = u_commanded[e, 1]
    # With the nominal lag, the torque applied over sample j is the lag's state at its start
    # (the plant's discrete lag); the residual loop after the filter advances the stored one.
    has_lag = switches[_S_LAG] != 0
    lag_at = switches[_S_REALISM] + _R_LAG
    a0 = params[lag_at]
    a1 = params[lag_at + 1]
    x0 = st[layout.lag]
    x1 = st[layout.lag + 1]
    for i in range(nq):
        est_q[e, 0, i] = z[i]
        est_qd[e, 0, i] = z[nq + i]
    for j in range(k):
        innovation = st[layout.innovation : layout.innovation + 3]
        v0, v1, x0, x1 = lag_sample(has_lag, a0, a1, x0, x1, u0, u1)
        ok = _ekf_sample(model, ekf, z, P, v0, v1, outputs[e, j + 1], innovation, w, loads)
        if not ok:
            st[layout.status] = _DIVERGED
            return
        for i in range(nq):
            est_q[e, j + 1, i] = z[i]
            est_qd[e, j + 1, i] = z[nq + i]


@nb.njit(cache=True)
def _empty_loads(rows, n):
    """Contact slot arrays with no slot, for the filter's RK4 calls."""
    return (
        np.zeros((rows, 0), dtype=np.int64),
        np.zeros((rows, 0)),
        np.zeros((rows, 0, n)),
        np.zeros((rows, 0, 2)),
    )


@nb.njit(cache=True)
def _estimate_rows(a, b, monitor, inputs, state, work):
    """The filter and the sensor check of the envs ``a`` .. ``b - 1``.

    ``monitor`` is ``(models, ekf_consts, params, switches)``, ``inputs`` ``(outputs,
    n_substeps, substep0, u_commanded)`` (see :func:`monitor_step`). Per env, the filter
    over its samples (estimates into the work buffer's est_q, est_qd:
    :func:`filter_work_views`), then the sensor check on its rate estimates (the readings
    against the rates before each sample's update,
    :func:`flexarm_gym.monitor.sensor_check.check_env`), as it would after the filter of
    all envs.
    """
    models, _, params, switches = monitor
    outputs, n_substeps, substep0, _ = inputs
    n_envs, n_rows = outputs.shape[0], outputs.shape[1]
    nq = switches[_S_NQ]
    nz = switches[_S_NZ]
    est_q, est_qd, scratch = filter_work_views(work, n_envs, n_rows, nq, nz)
    loads = _empty_loads(1 + 2 * nz, nq - 2)
    layout = monitor_layout(models, switches, nq)
    for e in range(a, b):
        _filter_env(e, monitor, inputs, state, est_q, est_qd, scratch, loads)
        sensor_row = state[e, layout.sensor : layout.size]
        check_env(params, _CHECK_PARAMS, outputs, est_qd, e, n_substeps[e], substep0[e], sensor_row)


@nb.njit(cache=True, parallel=True)
def _estimate_chunks(n_envs, chunk, monitor, inputs, state, work):
    """:func:`_estimate_rows` in chunks of ``chunk`` envs over numba's threads.

    Its arguments by name, not ``*args``: a parallel loop takes tuples of arrays as
    arguments of its own, but not nested in a star-args tuple.
    """
    for c in nb.prange((n_envs + chunk - 1) // chunk):
        _estimate_rows(c * chunk, min(n_envs, (c + 1) * chunk), monitor, inputs, state, work)


# One function, not a row wrapper around a separate body: numba compiled the body on its
# own and again, linked in, in the wrapper (and inlining it at numba's level cost more).
@nb.njit(cache=True)
def residual_rows(
    a, b, models, params, switches, realism, Q_all, V_all, n_all, substep0_all, u_all, state_all
):
    """The measured-state monitor of the envs ``a`` .. ``b - 1``: residual and sensor check.

    What :func:`monitor_step` runs after the filter (if any), and what a caller that runs a
    step's compiled work in one call per chunk of envs (:mod:`flexarm_gym.envs.fused_step`)
    runs for the monitor without observer (see :attr:`MonitorCore.kernel_arrays`). Each env's
    numbers do not depend on the row range.

    The residuals, thresholds, peak, detections and arming of these envs. The momenta of
    every model are computed first for all their samples in one pass each (one set of array
    views per model, not per env), then each env's update indexes them. With the measured
    state (no filter) the sensor check runs here too, on the same samples
    (:func:`flexarm_gym.monitor.sensor_check.check_env`; with the observer, after the
    filter). The scratch is placed by :func:`residual_work_layout`.

    ``realism`` is None when the monitor's model has neither a nominal joint friction nor a
    nominal actuator lag (numba then prunes their code before typing it: ``realism is not
    None`` on an argument of type none), else the array that holds their constants from
    ``switches[_S_REALISM]`` on (:attr:`MonitorCore.kernel_arrays`: the params).
    """
    Q = Q_all[a:b]
    V = V_all[a:b]
    n_substeps = n_all[a:b]
    substep0 = substep0_all[a:b]
    u_commanded = u_all[a:b]
    state = state_all[a:b]
    work = np.empty(residual_work_layout(models.shape[0], b - a, Q.shape[1], Q.shape[2]).size)
    dt = params[_P_DT]
    gain = params[_P_GAIN]
    scale = params[_P_SCALE]
    blanking = params[_P_BLANKING]
    base0 = params[_P_BASE]
    base1 = params[_P_BASE + 1]
    use_sigma = switches[_S_SIGMA] != 0
    measured = switches[_S_OBSERVER] == 0
    has_friction = switches[_S_FRICTION] != 0
    has_lag = switches[_S_LAG] != 0
    friction_at = switches[_S_REALISM]
    a_lag0 = params[friction_at + _R_LAG]
    a_lag1 = params[friction_at + _R_LAG + 1]
    n_env, n_rows, nq = Q.shape
    n = nq - 2
    n_models = models.shape[0]
    layout = state_layout(n_models, nq, switches[_S_NZ])
    o_r = layout.residual
    o_peak = layout.peak
    o_armed = layout.armed
    at = residual_work_layout(n_models, n_env, n_rows, nq)
    p_work = work[at.p : at.beta].reshape((n_models, n_env * n_rows, nq))
    b_work = work[at.beta : at.abs_r].reshape((n_models, n_env * n_rows, nq))
    absr = work[at.abs_r : at.size].reshape((n_env, n_rows, 2))
    flat_q = Q.reshape(n_env * n_rows, nq)
    flat_qd = V.reshape(n_env * n_rows, nq)
    any_armed = False
    for e in range(n_env):
        if state[e, o_armed] != 0.0:
            any_armed = True
    models_needed = n_models if (use_sigma and any_armed) else 1
    # Each model's joint damping, then its modes' stiffness, damping and input slopes
    # (copied once per call, not viewed per env).
    coef = np.empty((models_needed, 2 + 3 * n))
    for m in range(models_needed):
        sc, h, stiffness, damping, phi0p, Nm, _ = model_views(models, m, n)
        _momentum_rows(sc, h, Nm, flat_q, flat_qd, b_work[m], p_work[m])
        coef[m, 0] = sc[_JD1]
        coef[m, 1] = sc[_JD2]
        for kk in range(n):
            coef[m, 2 + kk] = stiffness[kk]
            coef[m, 2 + n + kk] = damping[kk]
            coef[m, 2 + 2 * n + kk] = phi0p[kk]
    # The sampled filter of the residual (monitor.residual): r <- decay r + rate m.
    decay = math.exp(-gain * dt)
    rate = (1.0 - decay) / dt
    for e in range(n_env):
        k = n_substeps[e]
        if measured:
            sensor_row = state[e, layout.sensor : layout.size]
            check_env(params, _CHECK_PARAMS, Q, V, e, k, substep0[e], sensor_row)
        if k == 0:
            # No new sample (an env that ended inside a two-rate loop's policy step while the
            # others run on): it keeps its state, its peak too, so its info stays its last
            # step's, as a single env's.
            continue
        state[e, o_peak] = 0.0
        state[e, o_peak + 1] = 0.0
        if state[e, layout.status] != _OK:
            continue
        armed = state[e, o_armed] != 0.0
        u0 = u_commanded[e, 0]
        u1 = u_commanded[e, 1]
        lag_start0 = state[e, layout.lag]
        lag_start1 = state[e, layout.lag + 1]
        x0 = lag_start0
        x1 = lag_start1
        for i in range(nq):
            state[e, layout.q_last + i] = Q[e, k, i]
        models_run = n_models if (use_sigma and armed) else 1
        for m in range(models_run):
            jd1 = coef[m, 0]
            jd2 = coef[m, 1]
            o = o_r + m * nq
            x0 = lag_start0
            x1 = lag_start1
            for j in range(k):
                r0 = e * n_rows + j
                r1 = r0 + 1
                v0 = u0
                v1 = u1
                if realism is not None:
                    v0, v1, x0, x1 = lag_sample(has_lag, a_lag0, a_lag1, x0, x1, u0, u1)
                    if has_friction:
                        # The plant's law at the joint rates (joint 2: the rate motor 2
                        # works at, G[:, 1] . qd), subtracted from the torque by the
                        # trapezoid: what the residual then sees is the torque neither input
                        # nor friction explains.
                        rate_a = flat_qd[r0, 1]
                        rate_b = flat_qd[r1, 1]
                        for kk in range(n):
                            rate_a += coef[m, 2 + 2 * n + kk] * flat_qd[r0, 2 + kk]
                            rate_b += coef[m, 2 + 2 * n + kk] * flat_qd[r1, 2 + kk]
                        v0 -= 0.5 * (
                            _friction_torque(realism, friction_at, flat_qd[r0, 0])
                            + _friction_torque(realism, friction_at, flat_qd[r1, 0])
                        )
                        v1 -= 0.5 * (
                            _friction_torque(realism, friction_at + 5, rate_a)
                            + _friction_torque(realism, friction_at + 5, rate_b)
                        )
                m0 = (p_work[m, r1, 0] - p_work[m, r0, 0]) - v0 * dt
                m0 -= 0.5 * dt * (b_work[m, r1, 0] + b_work[m, r0, 0])
                m0 += jd1 * (flat_q[r1, 0] - flat_q[r0, 0])
                state[e, o] = decay * state[e, o] + rate * m0
                m1 = (p_work[m, r1, 1] - p_work[m, r0, 1]) - v1 * dt
                m1 -= 0.5 * dt * (b_work[m, r1, 1] + b_work[m, r0, 1])
                m1 += jd2 * (flat_q[r1, 1] - flat_q[r0, 1])
                state[e, o + 1] = decay * state[e, o + 1] + rate * m1
                for kk in range(n):
                    i = 2 + kk
                    q_integral = 0.5 * dt * (flat_q[r0, i] + flat_q[r1, i])
                    q_integral += dt * dt / 12.0 * (flat_qd[r0, i] - flat_qd[r1, i])
                    mi = (p_work[m, r1, i] - p_work[m, r0, i]) - coef[m, 2 + 2 * n + kk] * v1 * dt
                    mi -= 0.5 * dt * (b_work[m, r1, i] + b_work[m, r0, i])
                    mi += coef[m, 2 + kk] * q_integral + coef[m, 2 + n + kk] * (
                        flat_q[r1, i] - flat_q[r0, i]
                    )
                    state[e, o + i] = decay * state[e, o + i] + rate * mi
                if m == 0:
                    absr[e, j, 0] = abs(state[e, o])
                    absr[e, j, 1] = abs(state[e, o + 1])
        if has_lag:
            state[e, layout.lag] = x0
            state[e, layout.lag + 1] = x1

        # The step's thresholds: inf while blanked, base + scale sigma after (sigma at the
        # step's end, from its samples, applied to all of them: the decision is taken then).
        sigma0 = 0.0
        sigma1 = 0.0
        if armed:
            if models_run > 1:
                s0 = 0.0
                s1 = 0.0
                for m in range(1, models_run):
                    d0 = state[e, o_r + m * nq] - state[e, o_r]
                    d1 = state[e, o_r + m * nq + 1] - state[e, o_r + 1]
                    s0 += d0 * d0
                    s1 += d1 * d1
                sigma0 = math.sqrt(s0)
                sigma1 = math.sqrt(s1)
            th0 = base0 + scale * sigma0
            th1 = base1 + scale * sigma1
        else:
            th0 = math.inf
            th1 = math.inf
        state[e, layout.threshold] = th0
        state[e, layout.threshold + 1] = th1
        state[e, layout.sigma] = sigma0
        state[e, layout.sigma + 1] = sigma1

        # The step's peak |r| and the detection times (sensor resolution).
        for j in range(k):
            t = (substep0[e] + j + 1) * dt
            for i in range(2):
                magnitude = absr[e, j, i]
                if magnitude > state[e, o_peak + i]:
                    state[e, o_peak + i] = magnitude
                detection = layout.detection + i
                if magnitude >= (th0 if i == 0 else th1) and state[e, detection] == math.inf:
                    state[e, detection] = t
                    if state[e, layout.first_detection] == math.inf:
                        state[e, layout.first_detection] = t

        # Arming at the end of the blanking window: the residuals restart from zero here.
        if not armed and (substep0[e] + k) * dt >= blanking - _ARM_TOL:
            state[e, o_armed] = 1.0
            for i in range(n_models * nq):
                state[e, o_r + i] = 0.0


@nb.njit(cache=True, parallel=True)
def _residual_chunks(n_envs, chunk, *args):
    """:func:`residual_rows` in chunks of ``chunk`` envs over numba's threads."""
    for c in nb.prange((n_envs + chunk - 1) // chunk):
        residual_rows(c * chunk, min(n_envs, (c + 1) * chunk), *args)


#: The filter's work per env relative to the engine's step (for
#: :func:`flexarm_gym.dynamics.kernels.run_rows`: it goes over the threads from 32 envs on;
#: the residual loop, with ~1000 times less arithmetic per sample, from 256).
_FILTER_COST = 8


def monitor_step(
    models: np.ndarray,
    ekf_consts: np.ndarray,
    params: np.ndarray,
    switches: np.ndarray,
    samples_q: np.ndarray,
    samples_qd: np.ndarray,
    outputs: np.ndarray | None,
    n_substeps: np.ndarray,
    substep0: np.ndarray,
    u_commanded: np.ndarray,
    state: np.ndarray,
    work: np.ndarray,
    estimates: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    realism: np.ndarray | None,
) -> None:
    """Advance the monitor of N envs over the sensor samples of one step, in place.

    Per env (independent of the others) and sample: the filter's update (with the observer),
    then the residual of every model, the step's
    thresholds, peak, detections and the arming, in that fixed order, so the numbers do not
    depend on the number of threads. The sensor check
    (:func:`flexarm_gym.monitor.sensor_check.check_env`) runs in the same compiled call, on the
    measured samples or after the filter on its rates. An env with no new sample keeps its
    state, its peak included; an env whose filter diverged (status 1) is skipped from then
    on. Both loops run through :func:`flexarm_gym.dynamics.kernels.run_rows` (over numba's
    threads in chunks from enough envs on). Arrays are float64 (int64 where said) and
    C-contiguous. Few arrays on purpose: numba
    unboxes each array argument of every call (~0.07 us each), most of a single env's cost.

    Args:
        models: (M, row_size(n)) the monitor's models stacked
            (:func:`flexarm_gym.dynamics.kernels.pack_models`), row
            0 the nominal one, rows 1.. the perturbed ones of sigma(t).
        ekf_consts: The filter's H (3, nz), R (3, 3) and Q (nz, nz), raveled and joined.
        params: (dt, gain, uncertainty_scale, blanking, jacobian_step, base threshold 1,
            base threshold 2), then the sensor check's constants
            (:attr:`flexarm_gym.monitor.sensor_check.SensorCheck.params`), then the nominal
            friction (10, :meth:`~flexarm_gym.dynamics.plant_realism.JointFriction.packed`)
            and lag coefficients (2).
        switches: int64 (observer on, disturbance state on, sigma on (1 or 0 each), nz, nq,
            friction on, lag on, where the friction starts in ``params``).
        samples_q: (N, K+1, nq) configurations, row 0 the state before the step.
        samples_qd: (N, K+1, nq) velocities.
        outputs: (N, K+1, 3) the sensor readings (theta_c1, theta_c2, y_tip) at the samples
            (read by the observer only: None without it).
        n_substeps: int64 (N,): the new samples of each env.
        substep0: int64 (N,): the substep index of each env's row 0.
        u_commanded: (N, 2) the torque held over the step (N m).
        state: (N, S) the per-env state, updated (its fields: :func:`state_layout`), the
            sensor check's included.
        work: The filter's work buffer (placed by :func:`filter_work_layout` of the readings'
            rows: the estimates (N, K'+1, nq) twice and each env's scratch); unused without
            the filter.
        estimates: Its ``(est_q, est_qd)`` views (:func:`filter_work_views`), when the
            caller keeps them (placing them in Python costs microseconds a step).
        realism: ``params`` when the friction or the lag is on, else None (what the
            residual loop compiles for: without either, their code is left out).
    """
    n_envs = samples_q.shape[0]
    if switches[_S_OBSERVER]:
        kernels.run_rows(
            _estimate_rows,
            _estimate_chunks,
            n_envs,
            (models, ekf_consts, params, switches),
            (outputs, n_substeps, substep0, u_commanded),
            state,
            work,
            cost=_FILTER_COST,
        )
        if estimates is None:
            # The estimates at the readings' samples (what _estimate_rows placed them by).
            nq, nz = switches[_S_NQ], switches[_S_NZ]
            estimates = filter_work_views(work, n_envs, outputs.shape[1], nq, nz)[:2]
        samples_q, samples_qd = estimates
    kernels.run_rows(
        residual_rows,
        _residual_chunks,
        n_envs,
        models,
        params,
        switches,
        realism,
        samples_q,
        samples_qd,
        n_substeps,
        substep0,
        u_commanded,
        state,
    )


# ---------------------------------------------------------------------------- state of N envs


class SensitivityView:
    """sigma(t)'s parts for one env of a :class:`MonitorCore`, read live (copies).

    What :class:`flexarm_gym.wrappers.ResidualMonitor` calls its ``envelope``.

    Args:
        core: The monitor core (with ``uncertainty``).
        index: The env.

    Attributes:
        labels: The perturbed constants, e.g. ``"J1t"``, ``"h[0]"``.
    """

    def __init__(self, core: MonitorCore, index: int) -> None:
        self._core = core
        self._index = index
        self.labels = list(core.settings.sensitivity_labels)

    @property
    def sensitivity(self) -> np.ndarray:
        """Per constant, the joint rows of its sensitivity s_k (len(labels), 2) (N m) now.

        The perturbed model's residual minus the nominal one.
        """
        R = self._core.R[self._index]
        return R[1:, :2] - R[0, :2]

    @property
    def sigma(self) -> np.ndarray:
        """sqrt(sum_k s_k^2) (2,) (N m) now."""
        return np.sqrt(np.sum(self.sensitivity**2, axis=0))


class EstimateView:
    """The filter of one env of a :class:`MonitorCore`, read as a FlexarmEKF is (copies).

    Args:
        core: The monitor core (with ``state_source="observer"``).
        index: The env.
    """

    def __init__(self, core: MonitorCore, index: int) -> None:
        self._core = core
        self._index = index
        ekf = core.settings.ekf
        self.nq, self.nx, self.nz = ekf.nq, ekf.nx, ekf.nz
        self.disturbance = ekf.disturbance

    @property
    def state(self) -> np.ndarray:
        """The filter state (q, qd) or (q, qd, d) (nz,)."""
        return self._core.Z[self._index].copy()

    @property
    def x(self) -> np.ndarray:
        """The motion estimate (q, qd) (2(2+n),)."""
        return self._core.Z[self._index, : self.nx].copy()

    @property
    def q(self) -> np.ndarray:
        """The estimated configuration (2+n,)."""
        return self._core.Z[self._index, : self.nq].copy()

    @property
    def qd(self) -> np.ndarray:
        """The estimated velocity (2+n,)."""
        return self._core.Z[self._index, self.nq : self.nx].copy()

    @property
    def d(self) -> np.ndarray:
        """The joint-torque disturbance estimate (N m) (2,); zeros without ``disturbance``."""
        return self._core.Z[self._index, self.nx :].copy() if self.disturbance else np.zeros(2)

    @property
    def covariance(self) -> np.ndarray:
        """The covariance of the estimation error (nz, nz)."""
        return self._core.P[self._index].copy()

    @property
    def last_innovation(self) -> np.ndarray:
        """Reading minus prediction at the last sample (3,) (rad)."""
        return self._core.innovation[self._index].copy()


class MonitorCore:
    """The monitor of N envs: its state (leading env axis) and its per-step update.

    Args:
        settings: The validated options.
        n_envs: N.

    Attributes:
        R: (N, M, nq): the complete residual of each env (row 0) and, with ``uncertainty``,
            those of the perturbed models (rows 1..).
        Z, P, innovation: The filter's state, covariance and last innovation per env (nz = 0
            without the observer).
        armed: (N,) bool: past the blanking window.
        reported: (N, 4): the thresholds applied to the last step's samples and their sigma.
        joint_detection, first_detection: (N, 2) and (N,): detection times, inf until then.
        step_peak: (N, 2): the largest |r_i| over the last step's samples.
        q_last: (N, nq): the (measured or estimated) configuration of the last sample.
        lag_state: (N, 2): the nominal actuator lag's state (with ``actuator_bandwidth``).
    """

    def __init__(self, settings: MonitorSettings, n_envs: int) -> None:
        self.settings = s = settings
        self.n_envs = n = int(n_envs)
        self._models = pack_models(list(s._models))
        nq = s.model.nq
        self.nq = nq
        ekf = s.ekf
        self.nz = nz = 0 if ekf is None else ekf.nz
        if ekf is not None:
            consts = [ekf.H, ekf.R, ekf.Q]
            jacobian_step, disturbance = ekf.jacobian_step, ekf.disturbance
        else:
            consts = [np.zeros(9)]
            jacobian_step, disturbance = 1e-6, False
        self._ekf_consts = np.ascontiguousarray(np.concatenate([np.ravel(c) for c in consts]))
        #: Where each field of a row of :attr:`state` is (:class:`StateLayout`).
        self.layout = layout = state_layout(self._models.shape[0], nq, nz)
        #: The per-env state, (N, S), in the kernel's layout; the attributes below view it.
        self.state = np.zeros((n, layout.size))
        #: The sensor check (which sensor is faulty), :mod:`flexarm_gym.monitor.sensor_check`:
        #: its state is columns of :attr:`state`, and :func:`monitor_step` runs it.
        self.sensor_check = SensorCheck(
            s.model, s.dt, s.state_source, s.sensor_threshold, n,
            None if ekf is None else ekf.measurement_std,
            state=self.state[:, layout.sensor : layout.size],
        )  # fmt: skip
        self._bind_views()
        # The kernel's constants: the monitor's (see monitor_step), then the sensor check's,
        # and its switches.
        monitor_params = [s.dt, s.gain, s.uncertainty_scale, s.blanking, jacobian_step]
        # The nominal plant realism after them (zeros where off: the switches say so).
        realism = np.zeros(_R_LAG + 2)
        if s.friction is not None:
            realism[:_R_LAG] = s.friction.packed().reshape(_R_LAG)
        if s.lag is not None:
            realism[_R_LAG:] = s.lag
        params = [monitor_params, s.thresholds, self.sensor_check.params]
        realism_at = sum(len(p) for p in params)
        self._params = np.concatenate([*params, realism])
        switches = [ekf is not None, disturbance, s.uncertainty is not None, nz, nq,
                    s.friction is not None, s.lag is not None, realism_at]  # fmt: skip
        self._switches = np.array(switches, dtype=np.int64)
        # What residual_rows reads the nominal realism from: None without any (see there).
        self._realism = self._params if s.friction is not None or s.lag is not None else None
        # What info() (one env) copies in one go, the record of a step: the complete residual,
        # thresholds, sigma, peak, detection times, first detection time, armed, status, then
        # the sensor check's residuals (3), code and time.
        self._info_columns = np.r_[
            layout.residual : layout.residual + nq,
            layout.threshold : layout.q_last,
            layout.sensor_residual : layout.sensor_residual + 3,
            layout.sensor_code,
            layout.sensor_time,
        ]
        # Where each field is in that record (the residual first).
        at = {int(column): i for i, column in enumerate(self._info_columns)}
        self._info_at = tuple(
            at[getattr(layout, field)]
            for field in (
                "threshold",
                "sigma",
                "peak",
                "detection",
                "first_detection",
                "status",
                "sensor_residual",
                "sensor_code",
                "sensor_time",
            )
        )
        self._work = np.zeros(0)
        self._estimates: tuple[np.ndarray, np.ndarray] | None = None
        self._views_by_rows: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        #: The fault estimators (:class:`flexarm_gym.monitor.identification.FaultIdentifier`), or
        #: None.
        self.identifier = (
            None if s.identification is None else FaultIdentifier(s.identification, n, s.dt, s.gain)
        )
        self._rows = -1
        # Scratch of update_from_samples (a one-env step), allocated once: it runs every step.
        self._one_count = np.zeros(1, dtype=np.int64)
        self._one_first = np.zeros(1, dtype=np.int64)
        self._at_reset = np.array(
            [math.inf, math.inf, 0.0, 0.0] if s.blanking > 0.0 else [*s.thresholds, 0.0, 0.0]
        )
        self.reset(np.ones(n, dtype=bool), np.zeros((n, nq)), np.zeros((n, 3)))

    def _bind_views(self) -> None:
        """Make the field attributes (R, Z, ..., the sensor check's state) views of state."""
        n, nq, nz, st, at = self.n_envs, self.nq, self.nz, self.state, self.layout
        m = self._models.shape[0]
        self.R = st[:, at.residual : at.threshold].reshape(n, m, nq)
        self.reported = st[:, at.threshold : at.peak]
        self.step_peak = st[:, at.peak : at.detection]
        self.joint_detection = st[:, at.detection : at.first_detection]
        self.first_detection = st[:, at.first_detection]
        self._armed = st[:, at.armed]
        self._status = st[:, at.status]
        self.q_last = st[:, at.q_last : at.innovation]
        self.innovation = st[:, at.innovation : at.z]
        self.Z = st[:, at.z : at.p]
        self.P = st[:, at.p : at.lag].reshape(n, nz, nz)
        self.lag_state = st[:, at.lag : at.sensor]
        self.sensor_check.state = st[:, at.sensor : at.size]

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Pickling and deep copies bring views back as arrays of their own: view again (the
        # filter's work buffer and its estimate views are scratch: placed anew at the next
        # update).
        self.__dict__.update(state)
        self._bind_views()
        self._rows = -1
        self._work = np.zeros(0)

    @property
    def needs_readings(self) -> bool:
        """Whether :meth:`update` reads the sensor readings (the observer does; else None)."""
        return self.nz > 0

    @property
    def estimates(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The filter's ``(q, qd)`` at the last step's samples, (N, K+1, nq) each, or None.

        Views of the filter's work buffer (valid until the next :meth:`update`): what the
        residual read in place of the measured samples. None without the observer.
        """
        return self._estimates if self.nz else None

    @property
    def armed(self) -> np.ndarray:
        """(N,) bool: past the blanking window (a copy)."""
        return self._armed != 0.0

    @property
    def diverged(self) -> np.ndarray:
        """(N,) bool: where the filter diverged this episode (a copy; all False without it)."""
        return self._status != _OK

    @property
    def status(self) -> np.ndarray:
        """(N,) int: 0, or 1 where the filter diverged (a copy)."""
        return self._status.astype(np.int64)

    # ------------------------------------------------------------------ state

    def reset(self, mask: np.ndarray, q: np.ndarray, outputs: np.ndarray) -> None:
        """Start a new episode in the envs of ``mask``.

        Args:
            mask: (N,) bool, the envs that start over.
            q: (N, nq) their measured configuration now (the rows of ``mask`` are read).
            outputs: (N, 3) their first sensor reading (theta_c1, theta_c2, y_tip): the
                filter starts where a Flexarm episode starts, at rest with the forearm
                straight, the joint angles read from the encoders
                (:func:`flexarm_gym.monitor.observer.start_at_rest`).
        """
        self.R[mask] = 0.0
        self.joint_detection[mask] = np.inf
        self.first_detection[mask] = np.inf
        self.step_peak[mask] = 0.0
        self._armed[mask] = 1.0 if self.settings.blanking == 0.0 else 0.0
        self.reported[mask] = self._at_reset
        self._status[mask] = _OK
        # The nominal lag starts where the plant's does (flexarm_gym.sim.engine): at rest.
        self.lag_state[mask] = 0.0
        self.sensor_check.reset(mask)
        if self.identifier is not None:
            self.identifier.reset(mask)
        if self.nz:
            self.Z[mask] = 0.0
            self.Z[mask, :2] = outputs[mask, :2]
            self.P[mask] = self.settings.ekf.initial_covariance
            self.innovation[mask] = 0.0
            self.q_last[mask] = self.Z[mask, : self.nq]
        else:
            self.q_last[mask] = q[mask]

    def update_from_samples(self, samples: Any) -> None:
        """Run a one-env core over a single env's step (its ``last_samples``).

        What the gymnasium wrappers do after every step: the env's
        :class:`~flexarm_gym.sim.measurement.StepSamples` as a batch of one for :meth:`update`; a
        step with no new sample (none after the episode's end) changes nothing.
        """
        k = len(samples.time) - 1
        if k == 0:
            return
        self._one_count[0] = k
        self._one_first[0] = samples.first_substep
        self.update(
            samples.q[None],
            samples.qd[None],
            samples.outputs[None],
            self._one_count,
            self._one_first,
            np.ascontiguousarray(samples.u_commanded[:1]),
        )

    def update_from_env(self, env: Any) -> None:
        """Run a one-env core over the last step of the Flexarm env ``env`` (unwrapped).

        What the gymnasium wrappers do after every step: the same as
        :meth:`update_from_samples` on ``env.last_samples``, from the env's own buffers
        (``env.sample_batch``) when it has them, without building the samples.
        """
        batch = getattr(env, "sample_batch", None)
        if batch is None:
            self.update_from_samples(env.last_samples)
            return
        samples_q, samples_qd, outputs, n_substeps, first, u_commanded = batch(self.nz > 0)
        if n_substeps.item(0) == 0:
            return
        self.update(samples_q, samples_qd, outputs, n_substeps, first, u_commanded)

    def update(
        self,
        samples_q: np.ndarray,
        samples_qd: np.ndarray,
        outputs: np.ndarray | None,
        n_substeps: np.ndarray,
        first_substep: np.ndarray,
        u_commanded: np.ndarray,
    ) -> None:
        """Run the monitor over one step's sensor samples (see :func:`monitor_step`).

        Args:
            samples_q: (N, K+1, nq) measured configurations, row 0 the step's start.
            samples_qd: (N, K+1, nq) measured velocities.
            outputs: (N, K+1, 3) the sensor readings at the same samples (None will do
                without the observer: see :attr:`needs_readings`).
            n_substeps: (N,) int64: the new samples of each env (0: not stepped).
            first_substep: (N,) int64: the substep index of each env's row 0.
            u_commanded: (N, 2): the torque commanded over the step (N m).

        An env whose filter diverges (a non-finite estimate: the state left the model's
        range, e.g. a motor running away behind a frozen encoder) is marked in
        :attr:`diverged` and skipped until its reset; the others go on. The envs end its
        episode (terminated, ``info["observer_diverged"]``), so one env cannot stop a batch.
        """
        # The filter's estimates have a row per reading (as many as the samples', or fewer
        # when the env hands its buffers over: sample_batch), the work buffer is placed so.
        # The buffer is sized for the most rows seen (a layout of fewer rows is its prefix),
        # and the views of each row count are kept: the count may change from step to step.
        rows = samples_q.shape[1] if outputs is None else outputs.shape[1]
        if rows != self._rows:
            n, nq = self.n_envs, self.nq
            if filter_work_layout(n, rows, nq, self.nz).size > self._work.size:
                self._work = np.zeros(filter_work_layout(n, rows, nq, self.nz).size)
                self._views_by_rows = {}
            views = self._views_by_rows.get(rows)
            if views is None:
                views = filter_work_views(self._work, n, rows, nq, self.nz)[:2]
                self._views_by_rows[rows] = views
            self._estimates = views
            self._rows = rows
        monitor_step(
            self._models,
            self._ekf_consts,
            self._params,
            self._switches,
            samples_q,
            samples_qd,
            outputs,
            n_substeps,
            first_substep,
            u_commanded,
            self.state,
            self._work,
            self._estimates,
            realism=self._realism,
        )
        if self.identifier is not None:
            self.identifier.update(
                self.R, u_commanded, n_substeps, first_substep, self.joint_detection
            )
        if self.nz:
            self._mark_non_finite_diverged()

    def _mark_non_finite_diverged(self) -> None:
        """Mark diverged every env whose estimate, residual or fault estimate is not finite.

        The filter's own check catches a non-finite filter state; an estimate that is finite
        but huge (a noise burst of hundreds of rad on a joint sensor) can still overflow the
        momenta, so the residual turns inf and the identification's estimates inf or NaN
        while the filter reads as healthy. Such an env's numbers mean nothing from then on:
        it ends its episode as a diverged filter does (``observer_diverged``), in the single
        wrapper and the vector env alike (both read :attr:`diverged`).
        """
        finite = np.isfinite(self.R).all(axis=(1, 2)) & np.isfinite(self.Z).all(axis=1)
        if self.identifier is not None:
            finite &= np.isfinite(self.identifier.state).all(axis=(1, 2))
        if not finite.all():
            self._status[~finite] = _DIVERGED

    @property
    def fusable(self) -> bool:
        """Whether :func:`residual_rows` computes this monitor's update (no observer).

        Then a caller may run the update inside its own compiled call, chunk by chunk
        (:mod:`flexarm_gym.envs.fused_step`), with :attr:`kernel_arrays`, and
        :meth:`after_fused_update` after it.
        """
        return self.nz == 0

    @property
    def kernel_arrays(self) -> tuple[np.ndarray | None, ...]:
        """What a caller's compiled step takes of the monitor (five arrays, or None).

        The models, the params, the switches, the realism (None, or the params: see
        :func:`residual_rows`) and the per-env state.

        What :func:`residual_rows` takes besides the samples (in its order: the models, the
        params, the switches and the realism before them, the per-env state, the sensor
        check's included, after them), and what the vector env's info record is written from
        (:func:`flexarm_gym.envs.fused_step.write_info_rows`: the state's fields are placed
        by :func:`state_layout` of the models' count and the switches' nz). The arrays
        themselves, not copies: a call updates the core's state in place.
        """
        return self._models, self._params, self._switches, self._realism, self.state

    def after_fused_update(
        self, u_commanded: np.ndarray, n_substeps: np.ndarray, first_substep: np.ndarray
    ) -> None:
        """What :meth:`update` does after its compiled loops (the fault identification)."""
        if self.identifier is not None:
            self.identifier.update(
                self.R, u_commanded, n_substeps, first_substep, self.joint_detection
            )

    # ------------------------------------------------------------------ outputs

    def observation(self, rows: np.ndarray | slice | None = None) -> np.ndarray | None:
        """What the monitor appends to the observation of the envs ``rows`` (clipped), or None.

        Args:
            rows: The envs (default: all).
        """
        kind = self.settings.observation
        if kind is None:
            return None
        R = self.R[:, 0] if rows is None else self.R[rows, 0]
        if kind in _IDENTIFICATION_OBSERVATIONS:
            # The identified effectiveness and added torque per joint (1 and 0 until a
            # joint's detection): what the fault does, not only how large it is; after
            # r_theta for "residual_identification".
            estimate = self.identifier.effectiveness_bias(slice(None) if rows is None else rows)
            extra = (
                estimate
                if kind == "fault_estimate"
                else np.concatenate([R[..., :2], estimate], axis=-1)
            )
        else:
            extra = R[..., :2] if kind == "residual" else R
        return np.clip(extra, -OBSERVATION_LIMIT, OBSERVATION_LIMIT)

    def isolation_codes(self) -> np.ndarray:
        """Each env's isolation code now, (N,) int: bit 0 |r_1| above its threshold, bit 1 |r_2|.

        The code of ``info["isolation"]`` (:data:`flexarm_gym.monitor.residual.ISOLATION_BY_CODE`),
        from the residual and the thresholds in force, without building the infos.
        """
        exceeds = np.abs(self.R[:, 0, :2]) >= self.reported[:, :2]
        return exceeds[:, 0] + 2 * exceeds[:, 1]

    def joint_residual(
        self, rows: np.ndarray | slice | None = None, gated: bool = False
    ) -> np.ndarray:
        """The joint residual r_theta (N m) of the envs ``rows`` now, clipped as observed.

        What a compensating two-rate loop feeds back (:class:`flexarm_gym.sim.control.TwoRateLoop`),
        whatever the monitor appends to the observation: a fresh (n, 2) array.

        Args:
            rows: The envs (default: all).
            gated: Zero the joints whose actuator the fault identification reads as stuck or
                lost (:meth:`flexarm_gym.monitor.identification.FaultIdentifier.unactuated`):
                feeding their residual back cannot move them, and only winds the command up, which
                jolts the joint when the motor recovers.

        Raises:
            ValueError: If ``gated`` and the monitor runs no fault identification.
        """
        R = self.R[:, 0, :2] if rows is None else self.R[rows, 0, :2]
        r = np.clip(R, -OBSERVATION_LIMIT, OBSERVATION_LIMIT)
        if gated:
            if self.identifier is None:
                raise ValueError(
                    "a gated joint residual needs the monitor's fault identification "
                    "(identification=True)"
                )
            r[self.identifier.unactuated(slice(None) if rows is None else rows)] = 0.0
        return r

    def info(self, index: int = 0, out: dict[str, Any] | None = None) -> dict[str, Any]:
        """The monitor's info keys for env ``index`` (what :class:`ResidualMonitor` reports).

        Args:
            index: The env.
            out: A dict to add the keys to (the env's info), returned; default a new one.
        """
        nq = self.nq
        th, sg, pk, det, first, status, s_res, s_code, s_time = self._info_at
        # One fresh copy of the step's record (_info_columns); the array keys view it
        # (never changed afterwards), the scalar ones are Python numbers: this runs every
        # step, and numpy costs ~0.1-0.3 us a call on 2-vectors.
        record = self.state[index][self._info_columns]  # (the 2-D index is 4x slower)
        values = record.tolist()
        r0, r1, th0, th1 = values[0], values[1], values[th], values[th + 1]
        e0, e1 = abs(r0) >= th0, abs(r1) >= th1
        if e0 or e1:
            diagnosis, estimate = self.settings.isolator.diagnose(
                record[:nq], self.q_last[index], record[th : th + 2]
            )
        else:
            diagnosis, estimate = "none", None
        sensor_code = int(values[s_code])
        if sensor_code >= 0:
            diagnosis = _with_sensor_label(diagnosis, SENSOR_DIAGNOSIS_LABELS[sensor_code])
        code = e0 + 2 * e1
        info = {} if out is None else out
        info["residual"] = record[:2]
        info["residual_full"] = record[:nq]
        info["detected"] = e0 or e1
        info["residual_exceeds"] = _EXCEEDS_ROWS[code].copy()
        info["isolation"] = _ISOLATION_LABELS[code]
        info["first_detection_time"] = values[first]
        info["joint_detection_times"] = record[det : det + 2]
        info["diagnosis"] = diagnosis
        info["contact_estimate"] = estimate
        info["threshold"] = record[th : th + 2]
        info["residual_uncertainty"] = record[sg : sg + 2]
        info["residual_peak"] = record[pk : pk + 2]
        info["sensor_residual"] = record[s_res : s_res + 3]
        info["sensor_detection_time"] = values[s_time]
        info["sensor_label_code"] = sensor_code
        info["observer_diverged"] = values[status] != _OK
        if self.identifier is not None:
            info["fault_estimate"] = self.identifier.estimates(index)
        return info

    def infos(self, info: dict[str, Any]) -> dict[str, Any]:
        """The monitor's info keys for all envs, batched, of numeric dtypes only.

        The vector env's form of what :meth:`info` reports for one env, as arrays with the env
        axis first, so that gymnasium's vector wrappers (``NumpyToTorch``) take them: the
        labels as their codes and the contact estimate as arrays.

        * ``isolation``: (N,) int64, the code of the paper's label
          (:data:`flexarm_gym.monitor.residual.ISOLATION_CODES`: 0 ``none``, 1 ``joint_1``,
          2 ``joint_2``, 3 ``joints_1_2``).
        * ``diagnosis``: (N,) int64, the code of the diagnosis
          (:data:`flexarm_gym.monitor.residual.DIAGNOSIS_CODES`; 0 ``none``).
        * ``contact_estimate``: a dict of ``valid`` (N,) bool (a forearm contact located),
          ``link`` (N,) int64 (0 where none), ``position`` (N,) (m) and ``force`` (N, 2) (N),
          NaN where none.
        * ``fault_estimate`` (with identification): a dict of (N, 2) arrays, ``kind`` the int64
          code of the single env's name
          (:data:`flexarm_gym.monitor.identification.FAULT_ESTIMATE_CODES`; 0 ``none``).

        Args:
            info: The step's info holding this step's fresh views of the monitor's record
                (the vector env's info record, :func:`flexarm_gym.envs.fused_step.info_float_keys`:
                ``residual_full``, ``threshold``, ``residual_uncertainty``, ``residual_peak``,
                ``joint_detection_times``, ``first_detection_time``, ``sensor_residual``,
                ``sensor_detection_time``; and ``residual_exceeds``, ``detected``,
                ``observer_diverged``); the keys computed from them are added to it.

        Returns:
            ``info``.
        """
        n = self.n_envs
        R = info["residual_full"]
        exceeds = info["residual_exceeds"]
        isolation = exceeds[:, 0] + 2 * exceeds[:, 1].astype(np.int64)
        diagnosis = np.zeros(n, dtype=np.int64)  # "none"
        valid = np.zeros(n, dtype=bool)
        link = np.zeros(n, dtype=np.int64)
        position = np.full(n, np.nan)
        force = np.full((n, 2), np.nan)
        thresholds = info["threshold"]
        for i in np.flatnonzero(info["detected"]):
            label, estimate = self.settings.isolator.diagnose(R[i], self.q_last[i], thresholds[i])
            diagnosis[i] = DIAGNOSIS_CODES[label]
            if estimate is not None:
                valid[i] = True
                link[i] = estimate["link"]
                position[i] = estimate["position"]
                force[i] = estimate["force"][:2]
        codes = self.sensor_check.codes
        for i in np.flatnonzero(codes >= 0):
            # The sensor label replaces the residual's, as in info() (_with_sensor_label).
            diagnosis[i] = DIAGNOSIS_CODES[SENSOR_DIAGNOSIS_LABELS[codes[i]]]
        info["residual"] = R[:, :2]
        info["isolation"] = isolation
        info["diagnosis"] = diagnosis
        info["contact_estimate"] = {
            "valid": valid,
            "link": link,
            "position": position,
            "force": force,
        }
        info["sensor_label_code"] = codes
        if self.identifier is not None:
            info["fault_estimate"] = self.identifier.estimates(codes=True)
        return info


def _with_sensor_label(diagnosis: str, sensor_label: str | None) -> str:
    """The diagnosis once the sensor check named a sensor: that sensor's label.

    A sensor fault explains what the residual shows (the measured state is wrong), so the
    sensor label replaces the residual's label; ``isolation`` keeps the paper's rule.
    """
    return diagnosis if sensor_label is None else sensor_label
