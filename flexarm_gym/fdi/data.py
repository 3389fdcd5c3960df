"""Labelled episodes for the fault-detection benchmark, generated on the vector env.

:func:`generate` runs a batch of Flexarm-v0 episodes on
:class:`flexarm_gym.envs.vector_env.FlexarmVectorEnv` under the paper's PD (:func:`flexarm_gym.sim.
control.pd_action` on the observation, as a real controller acts on its readings) and keeps,
as plain arrays (:class:`LabelledData`, saved and loaded as ``.npz``):

* what a detector may read: the sensor readings of every 1 ms sample (``outputs``, the
  motor-rate readings ``rates``, and the measured full state ``q``, ``qd`` where the setting
  measures it), the commanded torque and the time of every control step;
* the ground truth, never handed to a detector: per step, which labels hold
  (:data:`flexarm_gym.fdi.labels.LABELS`), from the env's infos only (``fault_active``,
  ``contact_active``, ``sensor_fault_active``); per episode, the first event's label (the
  first step whose info shows one) and its onset (the scenario's start time, exact where the
  info's is rounded to the control period), and the scenario as JSON.

:func:`event_scenarios` draws the one-event scenarios of a split (:class:`EventRanges`: the
training ranges, or the out-of-distribution ones), and :func:`split_seeds` gives the splits
disjoint seeds. :func:`run_detector` replays a data set through a detector step by step,
batched over its episodes.

Sample layout: sample 0 of an episode is its reset reading and control step j covers samples
``j * K .. (j + 1) * K`` (K = ``action_repeat``), so a step's :class:`~flexarm_gym.fdi.
interface.Readings` is a slice (:meth:`LabelledData.readings`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from gymnasium.vector import AutoresetMode

from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.interface import Readings
from flexarm_gym.scenario import SENSORS, ActuatorFault, Contact, Scenario, SensorFault
from flexarm_gym.sim.control import PAPER_KD, PAPER_KP, pd_action

__all__ = [
    "OOD_RANGES",
    "SPLITS",
    "TRAINING_RANGES",
    "DetectorTrace",
    "EventRanges",
    "LabelledData",
    "event_scenarios",
    "generate",
    "run_detector",
    "split_seeds",
]

#: The splits of a benchmark setting, in seed order: their seeds never overlap.
SPLITS = ("train", "validation", "test", "ood")
#: Seeds of split k are ``base + k * SPLIT_SEED_STRIDE + i``.
SPLIT_SEED_STRIDE = 1_000_000
#: The event groups of a split, in episode order.
EVENT_GROUPS = ("fault_free", "actuator", "sensor", "contact")


@dataclass(frozen=True)
class EventRanges:
    """Where the events of a split are drawn from (one event per faulty episode).

    Ranges are ``(low, high)``, drawn uniformly.

    Attributes:
        onset: Onset time of the event (s).
        effectiveness: Delivered fraction of a loss-of-effectiveness fault.
        bias: Magnitude of an actuator bias (N m), random sign.
        force: Peak contact force magnitude (N), random direction.
        contact_duration: How long a contact lasts (s).
        contact_position: Contact point as a fraction of the link's length.
        sensor_bias: Magnitude of a sensor bias (rad or rad/s), random sign.
        reference: The env's ``reference`` argument (None: the paper's trajectory).
    """

    onset: tuple[float, float] = (2.0, 7.0)
    effectiveness: tuple[float, float] = (0.1, 0.5)
    bias: tuple[float, float] = (0.3, 1.0)
    force: tuple[float, float] = (1.0, 3.0)
    contact_duration: tuple[float, float] = (0.5, 2.0)
    contact_position: tuple[float, float] = (0.5, 1.0)
    sensor_bias: tuple[float, float] = (0.01, 0.05)
    reference: Any = None

    def __post_init__(self) -> None:
        for name in ("onset", "effectiveness", "bias", "force", "contact_duration",
                     "contact_position", "sensor_bias"):  # fmt: skip
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
                raise ValueError(f"EventRanges.{name} must be finite 0 <= low <= high, got "
                                 f"{getattr(self, name)!r}")  # fmt: skip


#: The training (and validation and test) ranges: the paper's sizes and larger.
TRAINING_RANGES = EventRanges()
#: Out of distribution: later onsets, smaller faults, forces and sensor biases, and a faster,
#: wider reference than the paper's trajectory (the training splits run on).
OOD_RANGES = EventRanges(
    onset=(7.5, 8.5),
    effectiveness=(0.6, 0.8),
    bias=(0.1, 0.3),
    force=(0.5, 1.0),
    contact_duration=(0.3, 0.5),
    contact_position=(0.2, 0.5),
    sensor_bias=(0.003, 0.01),
    reference={"kind": "sinusoid", "amplitude": (1.0, 2.5), "frequency": (0.15, 0.12)},
)


def split_seeds(split: str, n: int, base: int = 0) -> list[int]:
    """The ``n`` episode seeds of ``split`` (disjoint from every other split's).

    Raises:
        ValueError: If ``split`` is not one of :data:`SPLITS` or ``n`` exceeds the stride.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if not 0 <= n <= SPLIT_SEED_STRIDE:
        raise ValueError(f"a split holds 0..{SPLIT_SEED_STRIDE} episodes, got {n!r}")
    start = base + SPLITS.index(split) * SPLIT_SEED_STRIDE
    return list(range(start, start + n))


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def event_scenarios(
    seeds: Sequence[int],
    ranges: EventRanges = TRAINING_RANGES,
    link_lengths: tuple[float, float] = (0.3, 0.7),
) -> list[Scenario]:
    """One scenario per seed: the groups of :data:`EVENT_GROUPS` in turn, one event each.

    Episode i is of group ``EVENT_GROUPS[i % 4]``: fault-free, an actuator fault (either
    motor; a loss of effectiveness or a bias, permanent), a sensor bias (any of the five
    sensors, permanent) or a contact (either link), drawn from ``ranges`` with the seed.
    """
    out = []
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng([int(seed), 24])
        group = EVENT_GROUPS[i % len(EVENT_GROUPS)]
        onset = _uniform(rng, ranges.onset)
        name = f"{group}_{seed}"
        if group == "fault_free":
            out.append(Scenario(name=name))
        elif group == "actuator":
            joint = int(rng.integers(1, 3))
            if rng.random() < 0.5:
                effectiveness = _uniform(rng, ranges.effectiveness)
                fault = ActuatorFault(joint=joint, start=onset, effectiveness=effectiveness)
            else:
                bias = _sign(rng) * _uniform(rng, ranges.bias)
                fault = ActuatorFault(joint=joint, start=onset, kind="bias", bias=bias)
            out.append(Scenario(faults=(fault,), name=name))
        elif group == "sensor":
            sensor = SENSORS[int(rng.integers(len(SENSORS)))]
            bias = _sign(rng) * _uniform(rng, ranges.sensor_bias)
            fault = SensorFault(sensor=sensor, start=onset, kind="bias", bias=bias)
            out.append(Scenario(sensor_faults=(fault,), name=name))
        else:
            link = int(rng.integers(1, 3))
            angle = rng.uniform(0.0, 2 * np.pi)
            magnitude = _uniform(rng, ranges.force)
            contact = Contact(
                link=link,
                position=_uniform(rng, ranges.contact_position) * link_lengths[link - 1],
                start=onset,
                end=onset + _uniform(rng, ranges.contact_duration),
                force=(magnitude * math.cos(angle), magnitude * math.sin(angle)),
            )
            out.append(Scenario(contacts=(contact,), name=name))
    return out


def _first_onset(scenario: Scenario) -> float:
    onset = scenario.onset_time()
    return math.inf if onset is None else float(onset)


@dataclass
class LabelledData:
    """Labelled episodes as arrays (E episodes, S control steps of K samples each).

    Attributes:
        outputs: (E, 1 + S K, 3) encoder and tip readings of every sample.
        q: (E, 1 + S K, nq) the measured configuration, or None (outputs-only setting).
        qd: (E, 1 + S K, nq) the measured velocities, or None.
        u: (E, S, 2) commanded torque of every step (N m).
        t: (E, S) time at each step's end (s).
        active: (E, S, len(LABELS)) bool, the labels that hold at each step's end (info).
        length: (E,) the steps each episode ran (S unless it terminated sooner).
        event_label: (E,) int, the first event's label (0: fault-free), from the infos.
        onset: (E,) float, its onset time (s; inf: fault-free).
        scenario: (E,) str, each scenario's JSON.
        seed: (E,) int, each episode's seed.
        meta: What was run: ``env_kwargs``, ``sim_dt``, ``action_repeat``, ``duration``,
            ``model`` (the nominal model's dict, or None for the default), ``split``.
        rates: (E, 1 + S K, 2) motor-rate readings of every sample (rad/s), or None (a file
            saved before they were recorded).
    """

    outputs: np.ndarray
    q: np.ndarray | None
    qd: np.ndarray | None
    u: np.ndarray
    t: np.ndarray
    active: np.ndarray
    length: np.ndarray
    event_label: np.ndarray
    onset: np.ndarray
    scenario: np.ndarray
    seed: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    rates: np.ndarray | None = None

    @property
    def n_episodes(self) -> int:
        """E."""
        return int(self.u.shape[0])

    @property
    def n_steps(self) -> int:
        """S."""
        return int(self.u.shape[1])

    @property
    def samples_per_step(self) -> int:
        """K."""
        return int(self.meta["action_repeat"])

    @property
    def labels(self) -> np.ndarray:
        """(E, S) int: per step the code of the first event's label while it holds, else 0."""
        held = np.take_along_axis(self.active, self.event_label[:, None, None], axis=2)[..., 0]
        return np.where(held & (self.event_label[:, None] > 0), self.event_label[:, None], 0)

    def readings(self, step: int, rows: slice | np.ndarray = slice(None)) -> Readings:
        """The :class:`~flexarm_gym.fdi.interface.Readings` of control step ``step`` (0-based)."""
        k = self.samples_per_step
        window = slice(step * k, (step + 1) * k + 1)
        n = len(self.u[rows])
        return Readings(
            self.outputs[rows, window],
            None if self.q is None else self.q[rows, window],
            None if self.qd is None else self.qd[rows, window],
            np.full(n, k, dtype=np.int64),
            np.full(n, step * k, dtype=np.int64),
            None if self.rates is None else self.rates[rows, window],
        )

    def reset_readings(self, rows: slice | np.ndarray = slice(None)) -> Readings:
        """The reset reading of each episode (one row)."""
        n = len(self.u[rows])
        return Readings(
            self.outputs[rows, :1],
            None if self.q is None else self.q[rows, :1],
            None if self.qd is None else self.qd[rows, :1],
            np.zeros(n, dtype=np.int64),
            np.zeros(n, dtype=np.int64),
            None if self.rates is None else self.rates[rows, :1],
        )

    def subset(self, rows: np.ndarray) -> LabelledData:
        """The episodes ``rows`` (an index array or mask) as a data set of their own."""

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[rows]

        return LabelledData(
            take(self.outputs), take(self.q), take(self.qd), take(self.u), take(self.t),
            take(self.active), take(self.length), take(self.event_label), take(self.onset),
            take(self.scenario), take(self.seed), dict(self.meta), take(self.rates),
        )  # fmt: skip

    def save(self, path: Path | str) -> None:
        """Write the arrays to ``path`` (``.npz``, numpy's format; ``meta`` as JSON)."""
        arrays = {
            name: getattr(self, name)
            for name in (
                "outputs",
                "q",
                "qd",
                "u",
                "t",
                "active",
                "length",
                "event_label",
                "onset",
                "scenario",
                "seed",
                "rates",
            )  # fmt: skip
            if getattr(self, name) is not None
        }
        arrays["scenario"] = arrays["scenario"].astype(str)
        with open(path, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(self.meta)), **arrays)

    @classmethod
    def load(cls, path: Path | str) -> LabelledData:
        """Read what :meth:`save` wrote."""
        with np.load(path, allow_pickle=False) as z:
            get = {name: (z[name] if name in z.files else None) for name in z.files}
            return cls(
                get["outputs"], get.get("q"), get.get("qd"), get["u"], get["t"], get["active"],
                get["length"], get["event_label"], get["onset"], get["scenario"], get["seed"],
                json.loads(str(z["meta"])), get.get("rates"),
            )  # fmt: skip


def generate(
    scenarios: Sequence[Scenario],
    seeds: Sequence[int],
    env_kwargs: Mapping[str, Any] | None = None,
    duration: float = 10.0,
    batch: int = 64,
    split: str = "",
) -> LabelledData:
    """Run one episode per scenario on the vector env under the paper's PD; keep the arrays.

    Args:
        scenarios: The episodes' scenarios.
        seeds: Their reset seeds (as many).
        env_kwargs: Flexarm-v0 arguments (the setting's sensing, ``model_error``,
            ``reference``, ...); ``duration`` and ``scenario`` are this function's.
        duration: Episode length (s), a whole number of control periods.
        batch: Envs stepped side by side.
        split: The split's name, recorded in ``meta``.

    Returns:
        The labelled data; the full state is kept where the observation is the full state
        (``observation_mode="full_state"``, the default).

    Raises:
        ValueError: If the counts differ, or an argument is refused by the env.
    """
    scenarios, seeds = list(scenarios), [int(s) for s in seeds]
    if len(scenarios) != len(seeds) or not scenarios:
        raise ValueError(f"{len(scenarios)} scenarios for {len(seeds)} seeds (need as many, >0)")
    kwargs = dict(env_kwargs or {})
    for reserved in ("duration", "scenario", "num_envs"):
        if reserved in kwargs:
            raise ValueError(f"env_kwargs may not set {reserved!r}: generate() sets it")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch must be an int >= 1, got {batch!r}")
    parts = [
        _generate_batch(scenarios[a : a + batch], seeds[a : a + batch], kwargs, duration)
        for a in range(0, len(scenarios), batch)
    ]
    first = parts[0]

    def cat(name: str) -> np.ndarray | None:
        values = [getattr(p, name) for p in parts]
        return None if values[0] is None else np.concatenate(values)

    meta = {**first.meta, "split": split}
    return LabelledData(
        cat("outputs"), cat("q"), cat("qd"), cat("u"), cat("t"), cat("active"), cat("length"),
        cat("event_label"), cat("onset"), cat("scenario"), cat("seed"), meta, cat("rates"),
    )  # fmt: skip


def _generate_batch(
    scenarios: list[Scenario], seeds: list[int], kwargs: dict[str, Any], duration: float
) -> LabelledData:
    n = len(scenarios)
    env = FlexarmVectorEnv(
        num_envs=n,
        scenario=scenarios,
        duration=duration,
        autoreset_mode=AutoresetMode.DISABLED,
        **kwargs,
    )
    settings = env.settings
    k = settings.action_repeat
    steps = settings.max_substeps // k
    if steps * k != settings.max_substeps:
        raise ValueError(
            f"duration {duration!r} s is not a whole number of control periods "
            f"({k * settings.sim_dt} s)"
        )
    full_state = settings.observation_mode == "full_state"
    nq = env.model.nq
    samples = 1 + steps * k
    outputs = np.zeros((n, samples, 3))
    rates = np.zeros((n, samples, 2))
    q = np.zeros((n, samples, nq)) if full_state else None
    qd = np.zeros((n, samples, nq)) if full_state else None
    u = np.zeros((n, steps, 2))
    t = np.zeros((n, steps))
    active = np.zeros((n, steps, len(L.LABELS)), dtype=bool)
    length = np.full(n, steps, dtype=np.int64)
    obs, _ = env.reset(seed=seeds)
    outputs[:, 0] = env.last_readings[:, 0]
    rates[:, 0] = env.last_rate_readings[:, 0]
    if full_state:
        mq, mqd = env.last_measured_state
        q[:, 0], qd[:, 0] = mq[:, 0], mqd[:, 0]
    limit = env.torque_limit
    kp, kd = np.asarray(PAPER_KP), np.asarray(PAPER_KD)
    running = np.ones(n, dtype=bool)
    for j in range(steps):
        action = pd_action(obs[:, :4], kp, kd, limit)
        obs, _, terminated, truncated, info = env.step(action)
        window = slice(j * k + 1, (j + 1) * k + 1)
        outputs[:, window] = env.last_readings[:, 1 : k + 1]
        rates[:, window] = env.last_rate_readings[:, 1 : k + 1]
        if full_state:
            mq, mqd = env.last_measured_state
            q[:, window], qd[:, window] = mq[:, 1 : k + 1], mqd[:, 1 : k + 1]
        u[:, j] = info["u_commanded"]
        t[:, j] = info["time"]
        active[:, j] = L.active_labels(
            info["fault_active"], info["contact_active"], info["sensor_fault_active"]
        )
        if terminated.any() and j + 1 < steps:
            # A diverged episode stops being recorded (its length says where); the env is
            # reset only so that the others can go on (autoreset is disabled), and again
            # whenever that restart terminates too.
            length[running & terminated] = j + 1
            running &= ~terminated
            obs, _ = env.reset(options={"reset_mask": terminated})
        elif j + 1 < steps and truncated[running].any():
            raise RuntimeError("an episode was truncated before its duration")  # a bug
    env.close()
    first_active = active[..., 1:].any(axis=2)
    has_event = first_active.any(axis=1)
    first_step = np.argmax(first_active, axis=1)
    event_label = np.where(
        has_event, np.argmax(active[np.arange(n), first_step, 1:], axis=1) + 1, 0
    ).astype(np.int64)
    onset = np.array([_first_onset(s) for s in scenarios])
    model = kwargs.get("model")
    meta = {
        "env_kwargs": _jsonable(kwargs),
        "sim_dt": settings.sim_dt,
        "action_repeat": k,
        "duration": float(duration),
        "model": None if model is None else _model_dict(model),
        "full_state": full_state,
    }
    return LabelledData(
        outputs, q, qd, u, t, active, length, event_label, onset,
        np.array([s.to_json() for s in scenarios]), np.array(seeds, dtype=np.int64), meta,
        rates,
    )  # fmt: skip


def _model_dict(model: Any) -> dict[str, Any]:
    return model if isinstance(model, dict) else model.to_dict()


def _jsonable(value: Any) -> Any:
    """``value`` with tuples as lists and objects with ``to_dict`` as their dicts."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "to_dict"):
        return _jsonable(value.to_dict())
    if isinstance(value, np.generic):
        return value.item()
    return value


class DetectorTrace(NamedTuple):
    """What a detector answered at every step of a data set's episodes.

    Attributes:
        alarm: (E, S) bool.
        label: (E, S) int.
        score: (E, S) float.
        alarm_time: (E, S) float (s): the detector's alarm time, the step's time if it gave
            none.
    """

    alarm: np.ndarray
    label: np.ndarray
    score: np.ndarray
    alarm_time: np.ndarray


def run_detector(detector: Any, data: LabelledData) -> DetectorTrace:
    """Replay ``data`` through a fitted ``detector``, all episodes side by side.

    The detector is reset with the episodes' first readings, then updated every control
    step with the step's readings, commanded torque and time. Past a terminated episode's
    end its row holds what the env did after the reset that let the others go on: the
    detector is still fed it (the batch stays whole), and those steps are scored as nothing.

    Raises:
        ValueError: If the detector returns arrays of the wrong shape or non-finite scores.
    """
    e, s = data.n_episodes, data.n_steps
    alarm = np.zeros((e, s), dtype=bool)
    label = np.zeros((e, s), dtype=np.int64)
    score = np.zeros((e, s))
    alarm_time = np.zeros((e, s))
    reset = getattr(detector, "reset", None)
    if reset is not None:
        reset(e, data.reset_readings())
    name = getattr(detector, "name", type(detector).__name__)
    for j in range(s):
        out = detector.update(data.readings(j), data.u[:, j], data.t[:, j])
        a, lab, sc = (np.asarray(x) for x in out[:3])
        if a.shape != (e,) or lab.shape != (e,) or sc.shape != (e,):
            raise ValueError(
                f"detector {name!r} returned alarm, label, score of shapes {a.shape}, "
                f"{lab.shape}, {sc.shape}; expected ({e},) each"
            )
        if not np.isfinite(sc).all():
            raise ValueError(f"detector {name!r} returned a non-finite score at step {j}")
        alarm[:, j], label[:, j], score[:, j] = a, lab, sc
        at = out[3] if len(out) > 3 else None
        alarm_time[:, j] = data.t[:, j] if at is None else at
    if label.min() < 0 or label.max() >= len(L.LABELS):
        raise ValueError(f"detector {name!r} returned labels outside 0..{len(L.LABELS) - 1}")
    past = np.arange(s)[None, :] >= data.length[:, None]
    alarm[past], label[past], score[past] = False, 0, 0.0
    return DetectorTrace(alarm, label, score, alarm_time)
