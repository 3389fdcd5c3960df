"""Which sensor is faulty: consistency residuals of the Flexarm's sensors, for N envs.

A sensor fault fools the momentum residual: an encoder bias changes the measured state, the
residual fires and the paper's rule blames a motor. What an actuator fault or a contact can
never do is break the redundancy of the arm's sensors, and that is what this check watches,
per sensor, next to the residual (:class:`flexarm_gym.monitor.core.MonitorCore` runs both):

* with ``state_source="measured"`` (the full state), the **kinematic residual**: each
  position reading's rate of change against the velocity readings. Over a sample interval
  ``rho = (q1 - q0) / dt - (qd0 + qd1) / 2`` (the trapezoid rule: zero up to ``dt^2 q'''/12``
  whatever the forces, faults or model), read through the sensor rows of the output map,
  ``sigma = C_pos rho`` (theta_c1, theta_c2, y_tip): a fault of one sensor shows in its own
  row only (:func:`flexarm_gym.sim.measurement.measured_state_map`). It needs no model, so model
  error and actuator faults leave it alone; a contact only through its force's jump.
* with ``state_source="observer"`` (no velocity readings), each reading's rate of change
  against the filter's rate estimate *before* the sample's update (the update spreads a
  reading's jump over every estimate);
* in both, a reading that repeats exactly for :data:`FREEZE_SAMPLES` samples while its rate
  says it moved by :data:`FREEZE_MOTION` is frozen (readings do not repeat exactly while the
  arm moves, unless quantized coarser than that).

Each is low-passed (``s <- a s + (1 - a) sigma``, ``a = exp(-g dt)``, ``g`` =
:data:`CHECK_GAIN`, whatever the residual's gain: a jump is an impulse, which a short window
sees best against white reading noise) and latched the first time ``|s|`` reaches its
threshold: the sensor is then named in the monitor's ``diagnosis`` (``sensor_theta_1``, ...)
until the episode ends, since a bias that stopped showing in a rate of change is still there.

Encoder or velocity reading (full state): both break the same kinematic row. An encoder
fault (bias, dropout, noise burst, freeze) makes the position reading jump, or stop exactly,
within ``evidence_window`` of the detection; a velocity-reading fault moves the rate, not the
position. So the label is the encoder with that evidence and the velocity reading without
it. An encoder drift (no jump) is therefore named as the velocity reading: the two are
indistinguishable from the kinematics alone.

**The motor-rate check** (:class:`RateCheck`), where the readings hold the motor-rate
sensors (:attr:`flexarm_gym.fdi.interface.Readings.rates`) but not the full state: each
encoder's change over a sample against its rate reading's trapezoid,
``rho = (y1 - y0) - dt (w0 + w1) / 2`` (rad), the analytical redundancy of an encoder and a
tachometer on the same motor. Like the kinematic residual it needs no model (no friction,
lag, model error or contact moves it: both sensors read the same motion), but it compares
two readings, not a reading and an estimate, so a slow low-pass (:data:`RATE_CHECK_GAIN`)
averages the encoders' noise down far enough to see a rate bias. A rate bias b holds the
low-passed ``rho / dt`` at -b; an encoder bias b is a jump, ``|rho| = b`` in one sample (the
evidence that names the encoder), which the low-pass answers with ``g b``. Its thresholds
and jump levels are calibrated on fault-free data (the benchmark's
:class:`~flexarm_gym.fdi.adapters.CompensatedMonitorDetector` does it on its validation split).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.sim.task import output_matrix
from flexarm_gym.validation import positive_int

#: Diagnosis labels of the sensor check, by code (the index in this tuple).
SENSOR_DIAGNOSIS_LABELS: tuple[str, ...] = (
    "sensor_theta_1",
    "sensor_theta_2",
    "sensor_y_tip",
    "sensor_theta_1_rate",
    "sensor_theta_2_rate",
)

#: What each sensor label says.
SENSOR_LABEL_MEANINGS = {
    "sensor_theta_1": "fault of the motor-1 encoder (theta_c1 reading)",
    "sensor_theta_2": "fault of the motor-2 encoder (theta_c2 reading)",
    "sensor_y_tip": "fault of the tip-deflection sensor (y_tip reading)",
    "sensor_theta_1_rate": "fault of the motor-1 velocity reading (or a slow encoder-1 drift)",
    "sensor_theta_2_rate": "fault of the motor-2 velocity reading (or a slow encoder-2 drift)",
}

#: Default threshold on the low-passed kinematic residual (rad/s): a 0.005 rad jump gives
#: about 0.48 at Kr = 100 /s, fault-free motion (actuator faults and contacts included) stays
#: below 1e-3 with the measured state, noise-free.
DEFAULT_KINEMATIC_THRESHOLD = 0.01

#: The low-pass gain of the check (1/s). The signal of a jump b is about g b, the low-passed
#: noise of readings of std m about m sqrt(g / dt): the larger g the better a jump stands
#: out, up to the sample rate; 100 /s is the paper's residual gain.
CHECK_GAIN = 100.0

#: Smallest default threshold with the observer (rad/s): the readings against the filter's
#: rate estimates, which lag the motion under an actuator fault or a contact (up to about
#: 0.14 rad/s on the suite, noise-free); a 0.005 rad jump still gives about 0.48.
DEFAULT_OBSERVER_THRESHOLD = 0.3

#: With the observer the default threshold is also at least this many stds of what the
#: sensor noise the filter assumes gives the low-passed check.
OBSERVER_NOISE_MARGIN = 6.0

#: A per-sample kinematic residual this large (rad/s: a 1 mrad step within 1 ms) is a jump
#: of the position reading: evidence that the encoder, not the velocity reading, is faulty.
JUMP_LEVEL = 1.0

#: A reading that repeats exactly for this many samples while the rate says it should have
#: moved by at least :data:`FREEZE_MOTION` (rad) is frozen. Readings do not repeat exactly
#: while the arm moves, unless quantized coarser than that motion.
FREEZE_SAMPLES = 10
FREEZE_MOTION = 2e-4

# Layout of a row of the per-env state: low-passed residuals (3), latched code (-1: none),
# detection time, per position sensor the time of the last encoder evidence (3), the
# length of its current run of repeated readings (3) and the motion its rate gave then (3).
_S, _CODE, _TIME, _EVIDENCE, _REPEATS, _MOTION, _SIZE = 0, 3, 4, 5, 8, 11, 14

#: Floats of the check's per-env state (a row of :attr:`SensorCheck.state`).
CHECK_STATE_SIZE = _SIZE

# Layout of the check's constants (SensorCheck.params): dt, a, threshold, jump, window,
# rate_labels (1.0 or 0.0), then the maps of positions and rates to the sensors (2, 3, nq).
_P_MAPS = 6


@nb.njit(cache=True)
def check_env(params, p0, Q, V, e, k, substep0, row):
    """The kinematic check over the ``k`` new samples of env ``e`` (in place on ``row``).

    The one implementation, run by :func:`_kinematic_step` (a standalone check) and inside
    the monitor's compiled step (:mod:`flexarm_gym.monitor.core`, the check's constants in its
    parameters from ``p0`` on, its state in columns of the monitor's state: no extra array
    arguments, whose unboxing is most of a single env's cost). Sensor r's position is
    ``C[0, r] . Q[e, j]`` and its rate ``C[1, r] . V[e, j]`` (the first ``Q.shape[2]``
    columns of ``C[0]`` are read), with ``C`` the maps in ``params`` (layout:
    :attr:`SensorCheck.params`); ``row`` is the env's state (:data:`CHECK_STATE_SIZE`).
    """
    dt, a, threshold = params[p0], params[p0 + 1], params[p0 + 2]
    jump, window = params[p0 + 3], params[p0 + 4]
    rate_labels = params[p0 + 5] != 0.0
    nq = V.shape[2]
    C = params[p0 + _P_MAPS : p0 + _P_MAPS + 6 * nq].reshape((2, 3, nq))
    for j in range(k):
        t = (substep0 + j + 1) * dt
        for r in range(3):
            dpos = 0.0
            for i in range(Q.shape[2]):
                dpos += C[0, r, i] * (Q[e, j + 1, i] - Q[e, j, i])
            rate = 0.0
            for i in range(nq):
                if rate_labels:
                    rate += C[1, r, i] * 0.5 * (V[e, j, i] + V[e, j + 1, i])
                else:
                    # The filter's rate before this sample's update: the update spreads
                    # a reading's jump over every rate estimate.
                    rate += C[1, r, i] * V[e, j, i]
            sigma = dpos / dt - rate
            # A jump, or a position reading that stopped (to round-off) while its rate
            # did not.
            stopped = abs(rate) > 1e-4 and abs(dpos) <= 1e-6 * abs(rate) * dt
            if abs(sigma) >= jump or stopped:
                row[_EVIDENCE + r] = t
            if abs(dpos) <= 1e-12:
                row[_REPEATS + r] += 1.0
                row[_MOTION + r] += abs(rate) * dt
            else:
                row[_REPEATS + r] = 0.0
                row[_MOTION + r] = 0.0
            frozen = row[_REPEATS + r] >= FREEZE_SAMPLES and row[_MOTION + r] >= FREEZE_MOTION
            s = a * row[_S + r] + (1.0 - a) * sigma
            row[_S + r] = s
            if row[_CODE] < 0.0 and frozen:
                row[_CODE] = r  # the position reading itself stopped
                row[_TIME] = t
            if row[_CODE] < 0.0 and abs(s) >= threshold:
                code = r
                if rate_labels and r < 2 and not t - row[_EVIDENCE + r] <= window:
                    code = 3 + r  # no position jump: the velocity reading
                row[_CODE] = code
                row[_TIME] = t


@nb.njit(cache=True)
def _kinematic_step(Q, V, n_substeps, substep0, params, state):
    """The kinematic check over one step's samples of every env (in place on ``state``)."""
    for e in range(Q.shape[0]):
        check_env(params, 0, Q, V, e, n_substeps[e], substep0[e], state[e])


class SensorCheck:
    """The sensor consistency check of N envs (see the module docstring).

    Args:
        model: The monitor's model (its output map; the kinematic check needs nothing else).
        dt: The sample period (s).
        gain: The low-pass gain (1/s), default :data:`CHECK_GAIN`.
        state_source: ``"measured"`` (the measured state's kinematics) or ``"observer"``
            (the readings against the filter's rates).
        threshold: On the low-passed kinematic residual (rad/s); None for the default:
            :data:`DEFAULT_KINEMATIC_THRESHOLD` with the measured state; with the observer
            :data:`DEFAULT_OBSERVER_THRESHOLD` or :data:`OBSERVER_NOISE_MARGIN` stds of the
            check's noise under the filter's assumed sensor noise, whichever is larger.
        measurement_std: The filter's sensor stds (3,) (rad), with the observer.
        n_envs: N.
        evidence_window: How long before a detection an encoder jump still names the
            encoder (s); default 5 / gain.
        state: Where to keep the per-env state, an (N, :data:`CHECK_STATE_SIZE`) float
            array (e.g. columns of the monitor's state, which runs the check inside its own
            compiled step); default a new one.

    Attributes:
        params: The check's constants, what :func:`check_env` reads: dt, a, threshold,
            jump level, evidence window, 1.0 with velocity readings (0.0 with the
            observer), then the maps of positions and rates to the sensors (2, 3, nq)
            raveled.
        state: (N, :data:`CHECK_STATE_SIZE`) the per-env state.
    """

    def __init__(
        self,
        model: FlexarmModel,
        dt: float,
        state_source: str,
        threshold: float | None,
        n_envs: int,
        measurement_std: np.ndarray | None = None,
        gain: float = CHECK_GAIN,
        evidence_window: float | None = None,
        state: np.ndarray | None = None,
    ) -> None:
        self.observer = state_source == "observer"
        self.dt = float(dt)
        self.gain = float(gain)
        self._a = a = math.exp(-self.gain * self.dt)
        if threshold is None and self.observer:
            # White reading noise of std m gives (y1 - y0) / dt a std sqrt(2) m / dt, and the
            # low-pass multiplies a white sequence's std by sqrt((1 - a) / (1 + a)).
            m = 0.0 if measurement_std is None else float(np.max(measurement_std))
            floor = math.sqrt(2.0) * m / self.dt * math.sqrt((1.0 - a) / (1.0 + a))
            threshold = max(DEFAULT_OBSERVER_THRESHOLD, OBSERVER_NOISE_MARGIN * floor)
        elif threshold is None:
            threshold = DEFAULT_KINEMATIC_THRESHOLD
        self.threshold = float(threshold)
        self.window = 5.0 / self.gain if evidence_window is None else float(evidence_window)
        nq = model.nq
        C_pos = output_matrix(model)[[0, 1, 4], :nq]
        # The kernel's maps of positions and rates to the sensors: with the observer the
        # readings themselves (identity, zero-padded to nq columns) against the rates.
        maps = np.zeros((2, 3, nq))
        maps[0] = C_pos
        if self.observer:
            maps[0] = 0.0
            maps[0, :, :3] = np.eye(3)
        maps[1] = C_pos
        head = [self.dt, a, self.threshold, JUMP_LEVEL, self.window, 0.0 if self.observer else 1.0]
        self.params = np.concatenate([head, maps.ravel()])
        self.params.setflags(write=False)
        n = int(n_envs)
        if state is None:
            state = np.zeros((n, _SIZE))
        elif state.shape != (n, _SIZE) or state.dtype != np.float64:
            raise ValueError(
                f"state must be a float64 array of shape {(n, _SIZE)}, got {state.shape} "
                f"{state.dtype}"
            )
        self.state = state
        self.reset(np.ones(n, dtype=bool))

    def reset(self, mask: np.ndarray) -> None:
        """Start over in the envs of ``mask`` (nothing latched)."""
        self.state[mask] = 0.0
        self.state[mask, _CODE] = -1.0
        self.state[mask, _TIME] = math.inf
        self.state[mask, _EVIDENCE:_REPEATS] = -math.inf

    def update(
        self,
        samples_q: np.ndarray,
        samples_qd: np.ndarray,
        outputs: np.ndarray,
        estimate_qd: np.ndarray | None,
        n_substeps: np.ndarray,
        first_substep: np.ndarray,
    ) -> None:
        """Run the check over one step (the arguments of :meth:`MonitorCore.update`).

        Args:
            samples_q: (N, K+1, nq) measured configurations (with the measured state).
            samples_qd: (N, K+1, nq) measured velocities (with the measured state).
            outputs: (N, K+1, 3) the readings (with the observer).
            estimate_qd: (N, K+1, nq) the filter's velocity estimates at the samples (with
                the observer), else None.
            n_substeps: (N,) int64: the new samples of each env.
            first_substep: (N,) int64: the substep index of each env's row 0.
        """
        if self.observer:
            # The readings against the filter's rate estimates (no velocity readings).
            _kinematic_step(outputs, estimate_qd, n_substeps, first_substep, self.params,
                            self.state)  # fmt: skip
        else:
            _kinematic_step(samples_q, samples_qd, n_substeps, first_substep, self.params,
                            self.state)  # fmt: skip

    @property
    def residual(self) -> np.ndarray:
        """(N, 3) the low-passed check of theta_c1, theta_c2, y_tip (a copy)."""
        return self.state[:, _S:_CODE].copy()

    @property
    def detection_time(self) -> np.ndarray:
        """(N,) when a sensor was first named (s), inf until then (a copy)."""
        return self.state[:, _TIME].copy()

    @property
    def codes(self) -> np.ndarray:
        """(N,) int64: each env's label's index in :data:`SENSOR_DIAGNOSIS_LABELS`, or -1.

        -1 while no sensor is named (a copy).
        """
        return self.state[:, _CODE].astype(np.int64)

    def label(self, index: int) -> str | None:
        """The sensor label of env ``index``, or None while no sensor is named."""
        code = int(self.state[index, _CODE])
        return None if code < 0 else SENSOR_DIAGNOSIS_LABELS[code]

    def labels(self) -> np.ndarray:
        """(N,) object array: each env's sensor label, or None."""
        out = np.full(self.state.shape[0], None, dtype=object)
        for i in np.flatnonzero(self.state[:, _CODE] >= 0.0):
            out[i] = SENSOR_DIAGNOSIS_LABELS[int(self.state[i, _CODE])]
        return out


#: The motor-rate check's low-pass gain (1/s). The low-passed ``rho / dt`` of white encoder
#: noise of std m has a std of about ``g m`` (a difference of noise, low-passed, is mostly the
#: last sample's), and a rate bias b shows at its full size after ``1 / g``: at 1 /s a
#: 0.01 rad/s bias stands ten stds above 1e-3 rad encoder noise within about a second.
RATE_CHECK_GAIN = 1.0

#: How long (s) after an encoder jump a crossing of the rate check names the encoder: the
#: jump's answer ``g b`` is immediate, so a short window, in which fault-free noise seldom
#: reaches the calibrated jump level.
RATE_EVIDENCE_WINDOW = 0.05


#: The smallest threshold (rad/s) and jump level (rad) a calibration gives the rate check.
#: Without noise (setting ``ideal``) the fault-free check holds only the trapezoid rule's
#: error, which a force step (a contact, an actuator fault) raises by orders of magnitude
#: without any sensor fault: floors far below every sensor bias the benchmark draws
#: (3e-3 rad or rad/s and more) and near a 16-bit encoder's step keep it a sensor check.
RATE_THRESHOLD_FLOOR = 1e-3
JUMP_LEVEL_FLOOR = 1e-4


class _LatchedFinding:
    """The first sensor a check names in each of N envs, and when: latched until a reset.

    The part the rate and tip checks share: the codes of :data:`SENSOR_DIAGNOSIS_LABELS`
    (-1: none yet) and the times (inf: none yet).
    """

    def __init__(self, owner: str, n_envs: int) -> None:
        n = positive_int(f"{owner}'s n_envs", n_envs)
        self._code = np.full(n, -1, dtype=np.int64)
        self._time = np.full(n, math.inf)

    @property
    def n_envs(self) -> int:
        """N."""
        return self._code.shape[0]

    def _unlatch(self, mask: np.ndarray) -> None:
        self._code[mask] = -1
        self._time[mask] = math.inf

    @property
    def codes(self) -> np.ndarray:
        """(N,) int64: each env's named sensor (of :data:`SENSOR_DIAGNOSIS_LABELS`), or -1."""
        return self._code.copy()

    @property
    def detection_time(self) -> np.ndarray:
        """(N,) when a sensor was first named (s), inf until then (a copy)."""
        return self._time.copy()


class RateCheck(_LatchedFinding):
    """Each motor encoder against its rate reading, for N envs (the module docstring).

    Latches the first crossing per env: the encoder (code 0 or 1 of
    :data:`SENSOR_DIAGNOSIS_LABELS`) if its reading jumped by at least its jump level within
    ``evidence_window`` before, else the rate reading (code 3 or 4).

    Args:
        dt: The sample period (s).
        n_envs: N.
        thresholds: On ``|low-passed rho / dt|`` per motor (2,) (rad/s); inf: never crosses
            (as when calibrating).
        jump_levels: On ``|rho|`` per motor (2,) (rad): an encoder jump.
        gain: The low-pass gain (1/s), default :data:`RATE_CHECK_GAIN`.
        evidence_window: See above (s), default :data:`RATE_EVIDENCE_WINDOW`.

    Raises:
        ValueError: For a threshold or jump level that is not positive (inf allowed), a
            non-positive gain, dt or window, or n_envs < 1.
    """

    def __init__(
        self,
        dt: float,
        n_envs: int,
        thresholds: tuple[float, float] | np.ndarray = (math.inf, math.inf),
        jump_levels: tuple[float, float] | np.ndarray = (math.inf, math.inf),
        gain: float = RATE_CHECK_GAIN,
        evidence_window: float = RATE_EVIDENCE_WINDOW,
    ) -> None:
        for name, value in (("dt", dt), ("gain", gain), ("evidence_window", evidence_window)):
            if isinstance(value, bool) or not (math.isfinite(float(value)) and value > 0):
                raise ValueError(f"RateCheck's {name} must be a positive number, got {value!r}")
        for name, value in (("thresholds", thresholds), ("jump_levels", jump_levels)):
            arr = np.asarray(value, dtype=float)
            if arr.shape != (2,) or np.isnan(arr).any() or (arr <= 0).any():
                raise ValueError(f"RateCheck's {name} must be 2 positive numbers, got {value!r}")
        super().__init__("RateCheck", n_envs)
        self.dt = float(dt)
        self.gain = float(gain)
        self._a = math.exp(-self.gain * self.dt)
        self.thresholds = np.asarray(thresholds, dtype=float).copy()
        self.jump_levels = np.asarray(jump_levels, dtype=float).copy()
        self.window = float(evidence_window)
        n = self.n_envs
        self.state = np.zeros((n, 2))
        self._evidence = np.full((n, 2), -math.inf)
        #: (N, 2) the step's largest ``|low-passed rho / dt|`` and ``|rho|`` per motor.
        self.step_peak = np.zeros((n, 2))
        self.step_jump = np.zeros((n, 2))

    def reset(self, mask: np.ndarray) -> None:
        """Start over in the envs of ``mask`` (nothing latched)."""
        self.state[mask] = 0.0
        self._evidence[mask] = -math.inf
        self._unlatch(mask)
        self.step_peak[mask] = 0.0
        self.step_jump[mask] = 0.0

    def update(
        self,
        outputs: np.ndarray,
        rates: np.ndarray,
        n_samples: np.ndarray,
        first_sample: np.ndarray,
    ) -> None:
        """Run the check over one step's samples.

        Args:
            outputs: (N, K+1, 3) the readings (theta_c1, theta_c2, y_tip).
            rates: (N, K+1, 2) the motor-rate readings.
            n_samples: (N,) int: the new samples of each env (0: not stepped).
            first_sample: (N,) int: the sample index of each env's row 0.
        """
        y = np.asarray(outputs, dtype=float)[:, :, :2]
        w = np.asarray(rates, dtype=float)
        n_new = np.asarray(n_samples)
        first = np.asarray(first_sample)
        self.step_peak[:] = 0.0
        self.step_jump[:] = 0.0
        a, dt = self._a, self.dt
        for j in range(y.shape[1] - 1):
            valid = j < n_new
            if not valid.any():
                break
            rho = (y[:, j + 1] - y[:, j]) - 0.5 * dt * (w[:, j] + w[:, j + 1])
            rho = np.where(valid[:, None], rho, 0.0)
            t = (first + j + 1) * dt
            s = np.where(valid[:, None], a * self.state + (1.0 - a) * rho / dt, self.state)
            self.state = s
            jump = np.abs(rho)
            self.step_jump = np.maximum(self.step_jump, jump)
            self.step_peak = np.maximum(self.step_peak, np.abs(s))
            jumped = jump >= self.jump_levels
            self._evidence = np.where(jumped, t[:, None], self._evidence)
            crossed = (np.abs(s) >= self.thresholds) & (self._code < 0)[:, None] & valid[:, None]
            for e in np.flatnonzero(crossed.any(axis=1)):
                # The motor whose check is the further above its threshold.
                r = int(np.argmax(np.abs(s[e]) / self.thresholds))
                encoder = t[e] - self._evidence[e, r] <= self.window
                self._code[e] = r if encoder else 3 + r
                self._time[e] = t[e]


class TipJumpCheck(_LatchedFinding):
    """The tip sensor's reading against the filter's tip-rate estimate: a jump, for N envs.

    The tip sensor has no second sensor to check it against; the observer's estimate is
    the only redundancy. Over a sample, ``rho = (y1 - y0) - dt c . qd_est`` (rad; ``c`` the
    y_tip row of the output map, ``qd_est`` the filter's rates before the sample's update,
    as :func:`check_env` reads them): the reading's change that the estimated motion does
    not explain. A bias b is a jump, ``|rho| = b`` in one sample, which the monitor's
    low-passed check sees only as ``(1 - a) b / dt``, while fault-free noise of std m keeps
    each sample's ``|rho|`` near ``sqrt(2) m``: the unfiltered sample is the better test of
    a jump. The first sample at or above ``level`` names the tip sensor (code 2 of
    :data:`SENSOR_DIAGNOSIS_LABELS`), latched.

    Args:
        model: The monitor's nominal model (its output map).
        dt: The sample period (s).
        n_envs: N.
        level: On ``|rho|`` (rad); inf: never (as when calibrating).

    Raises:
        ValueError: For a level that is not positive, or n_envs < 1.
    """

    def __init__(self, model: FlexarmModel, dt: float, n_envs: int, level: float = math.inf):
        if isinstance(level, bool) or not float(level) > 0:
            raise ValueError(f"TipJumpCheck's level must be a positive number, got {level!r}")
        super().__init__("TipJumpCheck", n_envs)
        self.dt = float(dt)
        self.level = float(level)
        self._tip = output_matrix(model)[4, : model.nq].copy()
        #: (N,) the step's largest ``|rho|``.
        self.step_jump = np.zeros(self.n_envs)

    def reset(self, mask: np.ndarray) -> None:
        """Start over in the envs of ``mask`` (nothing latched)."""
        self._unlatch(mask)
        self.step_jump[mask] = 0.0

    def update(
        self,
        outputs: np.ndarray,
        estimate_qd: np.ndarray,
        n_samples: np.ndarray,
        first_sample: np.ndarray,
    ) -> None:
        """Run the check over one step's samples.

        Args:
            outputs: (N, K+1, 3) the readings (theta_c1, theta_c2, y_tip).
            estimate_qd: (N, K+1, nq) the filter's rate estimates at the samples.
            n_samples: (N,) int: the new samples of each env (0: not stepped).
            first_sample: (N,) int: the sample index of each env's row 0.
        """
        y = np.asarray(outputs, dtype=float)[:, :, 2]
        tip_rate = np.asarray(estimate_qd, dtype=float) @ self._tip
        n_new = np.asarray(n_samples)
        first = np.asarray(first_sample)
        self.step_jump[:] = 0.0
        for j in range(y.shape[1] - 1):
            valid = j < n_new
            if not valid.any():
                break
            rho = np.where(valid, np.abs(y[:, j + 1] - y[:, j] - self.dt * tip_rate[:, j]), 0.0)
            self.step_jump = np.maximum(self.step_jump, rho)
            fired = (rho >= self.level) & (self._code < 0)
            self._code[fired] = 2
            self._time[fired] = ((first + j + 1) * self.dt)[fired]
