"""The measurement model of both Flexarm envs: sensor noise, quantization, plant-model error.

One implementation, batched over N envs, used by :class:`flexarm_gym.envs.flexarm_env.FlexarmEnv` (a
batch of one) and :class:`flexarm_gym.envs.vector_env.FlexarmVectorEnv`, so that N single envs and
the vector env draw and read the same numbers:

* :class:`MeasurementModel`: the validated options (``sensor_noise``, ``quantization``,
  ``model_error``) and the observation mode they act in;
* :meth:`MeasurementModel.read`: the readings (theta_c1, theta_c2, y_tip) of every sensor
  sample of a step, noisy and quantized, and the observation's noise;
* :meth:`MeasurementModel.read_rates`: the motor-rate readings (theta_c1 rate, theta_c2
  rate) of every sample, noisy (:func:`rate_outputs` their true values);
* :meth:`MeasurementModel.draw_plant`: a plant drawn around the nominal model;
* :class:`SensorFaultRuntime` and :func:`apply_sensor_faults`: a scenario's sensor faults
  (:class:`flexarm_gym.scenario.SensorFault`) on the readings of every sample, and the
  measured state they make (what the full-state observation and a monitor fed with the full
  state see).

Every draw comes from the env's own generator or from a child generator spawned from it at
reset (see the env docstring), so env i of the vector env reset with seed s + i draws what a
single env reset with that seed draws.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.scenario import SENSORS, SensorFault
from flexarm_gym.sim.task import OBSERVATION_MODES, output_matrix
from flexarm_gym.validation import nonnegative_number, relative_std_spec

#: The lumped constants of :class:`FlexarmModel` that ``model_error`` perturbs (the lengths
#: l1, l2 are geometry the contacts and the drawing rely on, and stay nominal).
MODEL_ERROR_PARAMETERS = ("J1t", "J2t", "h3", "h", "omega", "zeta", "phi0p", "phil")

#: Largest relative std of ``model_error``: with the draws clipped to +-3 std, every factor
#: 1 + eps stays positive, so no constant changes sign (omega, J1t, J2t must stay > 0).
MAX_MODEL_ERROR = 1.0 / 3.0

#: Rows of the 5 measurements (theta_c1, theta_c2, rate1, rate2, y_tip) that the per-sample
#: sensors read: theta_c1, theta_c2, y_tip.
READING_ROWS = [0, 1, 4]


def noise_spec(spec: dict[str, float] | None) -> np.ndarray | None:
    """Per-measurement noise std in the order (theta_c1, theta_c2, rate1, rate2, y_tip)."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ValueError(f"sensor_noise must be None or a dict, got {spec!r}")
    unknown = set(spec) - {"theta_c", "theta_c_rate", "y_tip"}
    if unknown:
        raise ValueError(
            f"unknown sensor_noise keys {sorted(unknown)}; known: theta_c, theta_c_rate, y_tip"
        )
    std = np.zeros(5)
    for key, sl in (("theta_c", slice(0, 2)), ("theta_c_rate", slice(2, 4)), ("y_tip", 4)):
        if key in spec:
            std[sl] = nonnegative_number(f"sensor_noise[{key!r}]", spec[key])
    return std


#: Finest quantization step (rad) accepted: far below any encoder's, and readings up to the
#: observation bound divided by it stay finite.
MIN_QUANTIZATION = 1e-12


def quantization_spec(spec: dict[str, float] | None) -> np.ndarray | None:
    """Resolutions (theta_c, y_tip) of the sensors, or None."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ValueError(f"quantization must be None or a dict, got {spec!r}")
    unknown = set(spec) - {"theta_c", "y_tip"}
    if unknown:
        raise ValueError(f"unknown quantization keys {sorted(unknown)}; known: theta_c, y_tip")
    out = []
    for key in ("theta_c", "y_tip"):
        step = nonnegative_number(f"quantization[{key!r}]", spec.get(key, 0.0))
        # A finer step is no sensor's, and reading / step would overflow to inf.
        if 0.0 < step < MIN_QUANTIZATION:
            raise ValueError(
                f"quantization[{key!r}] must be 0 (off) or at least {MIN_QUANTIZATION} rad, "
                f"got {step!r}"
            )
        out.append(step)
    return np.array(out)


def model_error_spec(spec: float | dict[str, float] | None) -> dict[str, float] | None:
    """Relative std per lumped constant (every name of MODEL_ERROR_PARAMETERS), or None."""
    return relative_std_spec(
        "model_error", spec, MODEL_ERROR_PARAMETERS, MAX_MODEL_ERROR,
        "a relative std; +-3 std must keep every factor 1 + eps positive",
    )  # fmt: skip


def quantize(readings: np.ndarray, resolution: np.ndarray) -> np.ndarray:
    """Readings rounded to the nearest multiple of their resolution (0: not rounded)."""
    step = np.where(resolution > 0, resolution, 1.0)
    return np.where(resolution > 0, np.round(readings / step) * step, readings)


def spawn(rng: np.random.Generator) -> np.random.Generator:
    """An independent child generator of ``rng`` that draws nothing from it."""
    try:
        return rng.spawn(1)[0]
    except TypeError:
        # A generator made without a SeedSequence cannot spawn; a jumped copy of its bit
        # generator is as independent, and jumped() leaves rng's state alone too.
        return np.random.Generator(rng.bit_generator.jumped())


def scaled(nominal: float | tuple[float, ...], eps: np.ndarray) -> float | tuple[float, ...]:
    """A lumped constant times 1 + eps, in the form FlexarmModel stores it."""
    value = np.asarray(nominal, dtype=float) * (1.0 + eps)
    return float(value) if value.ndim == 0 else tuple(float(x) for x in value)


def sensor_map(plant: FlexarmModel) -> np.ndarray:
    """Rows theta_c1, theta_c2, y_tip of the output map (7)-(8), on q only: (3, nq)."""
    return np.ascontiguousarray(output_matrix(plant)[READING_ROWS, : plant.nq])


def sensor_outputs(
    maps: np.ndarray, samples_q: np.ndarray, counts: np.ndarray | None = None
) -> np.ndarray:
    """Noise-free outputs (theta_c1, theta_c2, y_tip) of samples (N, S, nq): (N, S, 3).

    ``maps`` (P, 3, nq) is one :func:`sensor_map` for every env (P = 1) or one per env
    (P = N). With ``counts`` (N,), only the first ``counts[e]`` samples of env e are read,
    the rows after them are NaN. Compiled, with a fixed summation order, so an env's outputs
    do not depend on how many envs are in the batch (a matrix product may sum in another
    order).
    """
    n_env, n_samples = samples_q.shape[:2]
    if counts is None:
        counts = np.full(n_env, n_samples, dtype=np.int64)
    out = np.empty((n_env, n_samples, 3))
    _sensor_outputs(maps, samples_q, counts, out)
    return out


def rate_outputs(
    maps: np.ndarray, samples_qd: np.ndarray, counts: np.ndarray | None = None
) -> np.ndarray:
    """Noise-free motor-rate outputs (theta_c1 rate, theta_c2 rate) of samples: (N, S, 2).

    The output map (7) is linear, so the rates are the encoder rows of the same
    :func:`sensor_map` applied to the velocities (``maps`` as in :func:`sensor_outputs`).
    """
    return sensor_outputs(maps, samples_qd, counts)[..., :2]


@nb.njit(cache=True)
def _sensor_outputs(maps, samples_q, counts, out):
    n_env, n_samples, nq = samples_q.shape
    shared = maps.shape[0] == 1
    for e in range(n_env):
        p = 0 if shared else e
        for j in range(n_samples):
            for k in range(3):
                if j >= counts[e]:
                    out[e, j, k] = np.nan
                    continue
                acc = 0.0
                for i in range(nq):
                    acc += maps[p, k, i] * samples_q[e, j, i]
                out[e, j, k] = acc


@dataclass(frozen=True)
class MeasurementModel:
    """The validated measurement options of a Flexarm env (see the env docstring).

    Attributes:
        observation_mode: ``"full_state"`` or ``"outputs"``.
        sensor_noise: Noise std (5,) of (theta_c1, theta_c2, rate1, rate2, y_tip), or None.
        quantization: Resolutions (theta_c, y_tip), or None.
        model_error: ``{name: relative std}`` over :data:`MODEL_ERROR_PARAMETERS`, or None.
    """

    observation_mode: str
    sensor_noise: np.ndarray | None
    quantization: np.ndarray | None
    model_error: dict[str, float] | None

    @classmethod
    def from_specs(
        cls,
        observation_mode: str = "full_state",
        sensor_noise: Any = None,
        quantization: Any = None,
        model_error: Any = None,
    ) -> MeasurementModel:
        """Validate the env arguments; ValueError naming the bad value."""
        if observation_mode not in OBSERVATION_MODES:
            raise ValueError(
                f"observation_mode must be one of {OBSERVATION_MODES}, got {observation_mode!r}"
            )
        return cls(
            observation_mode,
            noise_spec(sensor_noise),
            quantization_spec(quantization),
            model_error_spec(model_error),
        )

    @property
    def measuring(self) -> bool:
        """Whether readings differ from the true outputs (noise or quantization set)."""
        return self.sensor_noise is not None or self.quantization is not None

    @property
    def sample_std(self) -> np.ndarray:
        """Noise std (3,) of the per-sample readings theta_c1, theta_c2, y_tip."""
        if self.sensor_noise is None:
            return np.zeros(3)
        return self.sensor_noise[READING_ROWS]

    @property
    def rate_std(self) -> np.ndarray:
        """Noise std (2,) of the motor-rate readings."""
        if self.sensor_noise is None:
            return np.zeros(2)
        return self.sensor_noise[RATE_ROWS]

    @property
    def resolution(self) -> np.ndarray | None:
        """Resolutions (3,) of the readings theta_c1, theta_c2, y_tip, or None."""
        return None if self.quantization is None else self.quantization[[0, 0, 1]]

    # ------------------------------------------------------------------ plant

    def draw_model_error(
        self, nominal: FlexarmModel, rng: np.random.Generator
    ) -> dict[str, np.ndarray] | None:
        """Relative errors eps of every lumped constant (0-d or (n,) arrays), or None.

        Drawn from ``rng`` in the fixed order of :data:`MODEL_ERROR_PARAMETERS` (a seed gives
        the same plant); a constant with std 0 draws nothing, so it changes no other draw.
        """
        if self.model_error is None:
            return None
        errors = {}
        for name in MODEL_ERROR_PARAMETERS:
            shape = np.shape(getattr(nominal, name))
            std = self.model_error[name]
            if std > 0:
                eps = np.clip(rng.normal(0.0, std, shape), -3 * std, 3 * std)
            else:
                eps = np.zeros(shape)
            errors[name] = eps
        return errors

    @staticmethod
    def plant(nominal: FlexarmModel, errors: dict[str, np.ndarray]) -> FlexarmModel:
        """The plant ``nominal * (1 + eps)`` of drawn errors."""
        return dataclasses.replace(
            nominal,
            **{name: scaled(getattr(nominal, name), eps) for name, eps in errors.items()},
            check_definite=False,  # a drawn plant may be indefinite: its episode terminates
        )

    # ------------------------------------------------------------------ readings

    def read(
        self,
        outputs: np.ndarray,
        counts: np.ndarray,
        rngs: list[np.random.Generator],
        sample_rngs: list[np.random.Generator | None],
        previous: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The readings of M envs' noise-free outputs, and the observation's noise.

        Args:
            outputs: Noise-free outputs (M, S, 3) (:func:`sensor_outputs`); env e has
                ``counts[e]`` valid samples, the others are padding.
            counts: Valid samples per env (M,), at least 1.
            rngs: The envs' generators: the observation's draw of 5 normals per env in
                ``"outputs"`` mode (the draw the task makes without per-sample noise).
            sample_rngs: The envs' child generators (spawned at reset): the other readings.
            previous: The envs' last readings (M, 3) when sample 0 is the previous step's
                last sample (it keeps that reading, so an observer sees one reading per
                sample time); None at a reset (sample 0 is a fresh reading).

        Returns:
            ``readings`` (M, S, 3) (padding rows as given), and the observation noise (M, 5)
            in ``"outputs"`` mode, None in ``"full_state"`` mode (the observation stays
            noise-free). The last reading of each env takes its noise from the observation's
            draw, and the observation's theta_c and y_tip noise is then what turns the true
            outputs into the last reading (quantized, or the previous one without a new
            sample).
        """
        m = outputs.shape[0]
        readings = outputs.copy()
        start = 0 if previous is None else 1
        if previous is not None:
            readings[:, 0] = previous
        fresh = counts - start
        draw = None
        if self.observation_mode == "outputs":
            draw = np.zeros((m, 5))
            if self.sensor_noise is not None and m > 0:
                draw[:] = np.stack([rng.normal(0.0, 1.0, 5) for rng in rngs]) * self.sensor_noise
        if self.sensor_noise is not None:
            std = self.sample_std
            # The last reading takes the observation's draw; the others the child generator's.
            from_child = fresh - 1 if draw is not None else fresh
            for e in np.flatnonzero(from_child > 0):
                k = int(from_child[e])
                readings[e, start : start + k] += sample_rngs[e].normal(0.0, 1.0, (k, 3)) * std
        last = counts - 1
        rows = np.arange(m)
        has_fresh = fresh > 0
        if draw is not None:
            take = rows[has_fresh]
            readings[take, last[take]] += draw[take][:, READING_ROWS]
        resolution = self.resolution
        if resolution is not None:
            readings[:, start:] = quantize(readings[:, start:], resolution)
        if draw is not None:
            # The observation reads exactly the last reading: with rounding (or no new sample
            # in the step) that is not the drawn noise, so use what turns truth into reading.
            fix = rows if resolution is not None else rows[~has_fresh]
            if len(fix):
                draw[np.ix_(fix, READING_ROWS)] = readings[fix, last[fix]] - outputs[fix, last[fix]]
        return readings, draw

    def read_rates(
        self,
        true_rates: np.ndarray,
        counts: np.ndarray,
        rate_rngs: list[np.random.Generator | None],
        obs_noise: np.ndarray | None,
        previous: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The motor-rate readings of M envs' samples, and the noise drawn for them.

        The rate sensors are sampled with the encoders. The last sample's noise is the
        observation's draw in ``"outputs"`` mode (``obs_noise``: the rate the controller
        reads is the last reading); the other new samples, and every new sample in
        ``"full_state"`` mode, draw from the env's rate generator (spawned at reset from the
        readings' child, so no other draw moves). Rates are not quantized (the quantization
        options are the encoders' and the tip sensor's).

        Args:
            true_rates: (M, S, 2) noise-free rates (:func:`rate_outputs`).
            counts: Valid samples per env (M,), at least 1.
            rate_rngs: The envs' rate generators (None where no rate noise is drawn).
            obs_noise: The observation's noise (M, 5) in ``"outputs"`` mode, or None.
            previous: The envs' last rate readings (M, 2) when sample 0 is the previous
                step's last sample; None at a reset.

        Returns:
            ``readings`` (M, S, 2), and ``drawn`` (M, S, 2): the noise from the rate
            generators alone (what :func:`apply_sensor_faults` adds where faults act).
        """
        drawn = np.zeros_like(true_rates)
        start = 0 if previous is None else 1
        fresh = counts - start
        std = self.rate_std
        if std.any():
            from_child = fresh - 1 if obs_noise is not None else fresh
            for e in np.flatnonzero(from_child > 0):
                k = int(from_child[e])
                drawn[e, start : start + k] = rate_rngs[e].normal(0.0, 1.0, (k, 2)) * std
        readings = true_rates + drawn
        if obs_noise is not None:
            take = np.flatnonzero(fresh > 0)
            readings[take, counts[take] - 1] += obs_noise[take][:, RATE_ROWS]
        if previous is not None:
            readings[:, 0] = previous
        return readings, drawn


# ---------------------------------------------------------------------- sensor faults


def _splitmix(x: int) -> int:
    """splitmix64 of a 64-bit integer: a counter-based random number (one per sample)."""
    x = (x + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return x ^ (x >> 31)


def sample_uniform(seed: int, substep: int, stream: int = 0) -> float:
    """A uniform draw in (0, 1) that depends only on (seed, sample index, stream).

    Counter-based, so a sensor fault's random samples do not depend on how the steps group
    the samples, nor on any env generator: the single and the vector env, and a replay of
    the episode, read the same ones.
    """
    x = _splitmix((seed * 0x632BE59BD9B4E019 + 4 * substep + stream) & 0xFFFFFFFFFFFFFFFF)
    return ((x >> 11) + 0.5) / 2.0**53


def sample_normal(seed: int, substep: int) -> float:
    """A standard normal draw from (seed, sample index) (Box-Muller on two uniforms)."""
    u1 = sample_uniform(seed, substep, 1)
    u2 = sample_uniform(seed, substep, 2)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


#: Columns of the 5 measurements (theta_c1, theta_c2, rate1, rate2, y_tip) that the
#: per-sample readings (theta_c1, theta_c2, y_tip) hold, and those of the two rates.
RATE_ROWS = [2, 3]


def measured_state_map(C: np.ndarray, measured_modes: int | None = None) -> np.ndarray:
    """How a change of the readings (theta_c1, theta_c2, y_tip) moves the measured q: (nq, 3).

    The full state is what the encoders and the tip sensor (with the strain gauges) give:
    a change b of theta_c1 moves theta_1 by b, one of theta_c2 moves theta_2 by b, and one of
    y_tip moves the modal coordinates by ``b c / |c|^2`` (c the y_tip row of the output map,
    the least change that reads b more) and theta_2 by ``-phi'(0) . that`` (theta_c2 reads
    the same). The columns are a right inverse of the sensor rows: ``C_pos @ map = I``.

    Args:
        C: The output map (5, 2 nq) of :func:`flexarm_gym.sim.task.output_matrix`.
        measured_modes: The modes the measured state has (None: all of the map's): for a
            plant with more modes than the nominal model, the y_tip change moves only the
            first ``measured_modes`` (the least change of the nominal model's coordinates,
            what a pipeline that estimates those reads), the others keep their true values.
    """
    nq = C.shape[1] // 2
    end = nq if measured_modes is None else 2 + measured_modes
    out = np.zeros((nq, 3))
    out[0, 0] = 1.0
    out[1, 1] = 1.0
    c = C[4, 2:end]
    d = c / float(c @ c)
    out[2:end, 2] = d
    out[1, 2] = -float(C[1, 2:end] @ d)
    return out


class SensorFaultRuntime:
    """The sensor faults of one env's episode, with the memory freeze and dropout need.

    Call :meth:`apply` with the samples in time order (each once) and :meth:`reset` when the
    episode restarts (a new runtime per scenario).

    Args:
        faults: The scenario's sensor faults (composed in list order on a sensor).
    """

    def __init__(self, faults: tuple[SensorFault, ...]) -> None:
        self.faults = tuple(faults)
        self.reset()

    def reset(self) -> None:
        """Forget the held readings (start of an episode)."""
        n = len(self.faults)
        # Per fault: the reading it received at the previous sample (what a freeze holds
        # from its onset), the latched frozen value, and the previous output (a dropout's).
        self._previous_in: list[float | None] = [None] * n
        self._latched: list[float | None] = [None] * n
        self._previous_out: list[float | None] = [None] * n
        self.active = np.zeros(len(SENSORS), dtype=bool)

    def apply(self, substeps: np.ndarray, dt: float, readings: np.ndarray) -> np.ndarray:
        """The faulty readings (K, 5) of readings (K, 5) at the samples ``substeps`` (K,).

        Sets :attr:`active` (5,) bool: the sensors with a fault acting at the last sample.
        """
        out = np.array(readings, dtype=float, copy=True)
        active = np.zeros(len(SENSORS), dtype=bool)
        for j, substep in enumerate(substeps):
            t = int(substep) * dt
            active[:] = False
            for i, f in enumerate(self.faults):
                k = f.index
                y = float(out[j, k])
                received = y
                if f.in_window(t):
                    active[k] = True
                    y = self._faulty(i, f, t, int(substep), y)
                self._previous_in[i] = received
                self._previous_out[i] = y
                out[j, k] = y
        self.active = active
        return out

    def _faulty(self, i: int, f: SensorFault, t: float, substep: int, y: float) -> float:
        kind = f.kind
        if kind == "bias":
            return y + f.bias
        if kind == "drift":
            extra = f.rate * (t - f.start)
            if f.bias != 0.0:
                cap = abs(f.bias)
                extra = min(max(extra, -cap), cap)
            return y + extra
        if kind == "freeze":
            if self._latched[i] is None:
                before = self._previous_in[i]
                self._latched[i] = y if before is None else before
            return self._latched[i]
        if kind == "dropout":
            previous = self._previous_out[i]
            if previous is None:
                return y
            if f.dropout_rate >= 1.0 or sample_uniform(f.seed, substep) < f.dropout_rate:
                return previous
            return y
        if kind == "noise_burst":
            return y + f.std * sample_normal(f.seed, substep)
        raise AssertionError(kind)  # pragma: no cover - kinds are validated


@dataclass
class FaultyReadings:
    """One env's step under sensor faults (see :func:`apply_sensor_faults`).

    Attributes:
        readings: Per-sample readings (theta_c1, theta_c2, y_tip) (K, 3), faulty.
        rates: Per-sample motor-rate readings (theta_c1 rate, theta_c2 rate) (K, 2), faulty.
        q, qd: The measured state at the samples (K, nq): the true state moved by the
            faults' change of the readings.
        last: The 5 measurements of the last sample, faulty (5,).
        delta: The faults' change of the 5 measurements at the last sample (5,).
        active: Sensors with a fault acting at the last sample (5,) bool.
    """

    readings: np.ndarray
    rates: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    last: np.ndarray
    delta: np.ndarray
    active: np.ndarray


def apply_sensor_faults(
    runtime: SensorFaultRuntime,
    C: np.ndarray,
    first_substep: int,
    dt: float,
    q: np.ndarray,
    qd: np.ndarray,
    readings: np.ndarray,
    obs_noise: np.ndarray | None,
    previous: FaultyReadings | None,
    measured_modes: int | None = None,
    rate_noise: np.ndarray | None = None,
) -> FaultyReadings:
    """Apply an env's sensor faults to one step's samples: the one place both envs call.

    The faults act on what the sensors deliver (after noise and quantization). The readings
    of the rates are the true rates of the samples, plus the observation's rate noise at the
    last one and ``rate_noise`` at the others (:meth:`MeasurementModel.read_rates`). The
    measured state is the true state moved by the faults' change of the readings
    (:func:`measured_state_map` for the positions, the motor rates directly); the sensor
    noise itself stays out of it, as without faults.

    Args:
        runtime: The env's sensor fault runtime.
        C: The env's (plant's) output map (5, 2 nq).
        first_substep: The substep index of sample 0.
        dt: The sample period (s).
        q: The true configurations at the samples (K, nq).
        qd: The true velocities at the samples (K, nq).
        readings: The readings (K, 3) without the faults (noisy, quantized); row 0 is
            replaced by the previous step's faulty reading when ``previous`` is given.
        obs_noise: The observation's noise (5,) in ``"outputs"`` mode, or None.
        previous: The previous step's result (sample 0 repeats its last sample), or None at
            a reset (sample 0 is new).
        measured_modes: The nominal model's modes, when the plant has more
            (:func:`measured_state_map`); None: all of the plant's.
        rate_noise: The rate readings' noise (K, 2) besides the observation's
            (:meth:`MeasurementModel.read_rates`' ``drawn``), or None (none).
    """
    nq = q.shape[1]
    count = q.shape[0]
    start = 0 if previous is None else 1
    pre = np.empty((count, 5))
    pre[:, READING_ROWS] = readings
    pre[:, RATE_ROWS] = qd @ C[RATE_ROWS, nq:].T
    if obs_noise is not None:
        pre[-1, RATE_ROWS] += obs_noise[RATE_ROWS]
    if rate_noise is not None:
        pre[:, RATE_ROWS] += rate_noise
    faulty = pre.copy()
    substeps = first_substep + np.arange(start, count)
    faulty[start:] = runtime.apply(substeps, dt, pre[start:])
    delta = faulty - pre
    if previous is not None:
        faulty[0] = previous.last
        delta[0] = previous.delta
    q_meas = q + delta[:, READING_ROWS] @ measured_state_map(C, measured_modes).T
    qd_meas = qd.copy()
    qd_meas[:, 0:2] += delta[:, RATE_ROWS]
    return FaultyReadings(
        readings=np.ascontiguousarray(faulty[:, READING_ROWS]),
        rates=np.ascontiguousarray(faulty[:, RATE_ROWS]),
        q=q_meas,
        qd=qd_meas,
        last=faulty[-1].copy(),
        delta=delta[-1].copy(),
        active=runtime.active.copy(),
    )


@dataclass(frozen=True)
class StepSamples:
    """Sensor samples of the last step, one per physics substep boundary.

    ``time`` has k + 1 entries for a step of k substeps: the first sample is the state at the
    start of the step (the last sample of the previous step), the last the state at its end.

    Attributes:
        first_substep: Index of the physics substep at sample 0 (its time is
            ``first_substep * sim_dt``).
        time: Sample times (s), (k+1,).
        q: Measured generalized coordinates, (k+1, 2+n): the true ones, moved by the
            scenario's sensor faults when one acts (see ``sensor_faults`` in
            :class:`~flexarm_gym.FlexarmEnv`); a monitor fed with the full state reads these.
        qd: Measured generalized velocities, (k+1, 2+n), likewise.
        u_commanded: Commanded motor torque held over each substep (N m), (k, 2).
        outputs: What the Flexarm's sensors read at each sample: theta_c1, theta_c2 (motor
            encoders, rad) and y_tip (tip sensor, rad), (k+1, 3), for observers. With the
            env's ``sensor_noise`` and ``quantization`` these are the noisy, quantized
            readings (one reading per sample time: sample 0 repeats the previous step's last
            reading), and with the scenario's sensor faults, the faulty readings; the noise
            stays out of ``q`` and ``qd``.
        rates: What the motor-rate sensors read at each sample (theta_c1 rate, theta_c2
            rate, rad/s), (k+1, 2): noisy (``sensor_noise``'s ``theta_c_rate``) and faulty
            likewise; the last one is the rate in the ``"outputs"`` observation.
    """

    first_substep: int
    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    u_commanded: np.ndarray
    outputs: np.ndarray
    rates: np.ndarray
