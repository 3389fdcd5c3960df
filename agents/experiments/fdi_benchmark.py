"""The fault-detection benchmark: settings, detectors, data, scores, leaderboard and figures.

``flexarm-fdi-benchmark`` (:mod:`flexarm_gym.scripts.fdi_benchmark`) is :func:`run_benchmark`
with its arguments from the command line. For every setting of :data:`SETTINGS` it generates
the labelled splits on the vector env (:mod:`flexarm_gym.fdi.data`: train, validation and
test on disjoint seeds; the ``ood`` setting's test split from
:data:`flexarm_gym.fdi.data.OOD_RANGES`), fits every detector on the training split, replays
the test split through it (:func:`flexarm_gym.fdi.data.run_detector`) and scores it
(:func:`flexarm_gym.fdi.protocol.summarize`). A detector whose ``fit`` takes a
``validation`` split gets it (the learned ones set their alarm threshold on it). A learned
detector (:data:`LEARNED_DETECTORS`, the ``fdi`` extra) is trained and scored once per
training seed, and its row pools the seeds: the bootstrap resamples (scenario, seed) pairs.
A detector that needs the measured full state is scored only where the setting measures it
(``ideal``). The episodes (a job per split) and the rows (a job per setting and detector)
run through the project's job runner (:func:`flexarm_gym.agents.experiments.rollout.run_jobs`:
local processes or Ray); with a ``store``, every finished row is kept there for a resumed
run. Each job times its phases (data, training, scoring) where it runs.

A setting is a named recipe of env arguments (and the ranges its events are drawn from):
``realistic`` is noise, quantization, 5 % parameter error, joint friction, an actuator lag
and a 4-mode plant under the 2-mode nominal model (the plant-realism options of issue 24
item 1); ``ood`` trains on that plant without its friction and tests on it with
(:attr:`BenchmarkSetting.train_env`). A stored row is reused only for the same package code
(:func:`_job_fingerprint`).
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_gym.agents.experiments.calibration_study import (
    NOISY_OBSERVER,
    NOISY_OBSERVER_THRESHOLDS,
)
from flexarm_gym.agents.experiments.evaluation import _code_digest
from flexarm_gym.agents.experiments.rollout import job_result_path, run_jobs
from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.adapters import CompensatedMonitorDetector, MonitorDetector
from flexarm_gym.fdi.data import (
    OOD_RANGES,
    TRAINING_RANGES,
    DetectorTrace,
    EventRanges,
    LabelledData,
    event_scenarios,
    generate,
    run_detector,
    split_seeds,
)
from flexarm_gym.fdi.interface import load_detector
from flexarm_gym.fdi.protocol import roc_curve, step_scores, summarize

__all__ = [
    "DETECTORS",
    "LEARNED_DETECTORS",
    "PHASES",
    "QUICK",
    "SETTINGS",
    "SIZES",
    "TARGETS",
    "BenchmarkSetting",
    "Sizes",
    "builtin_detector",
    "leaderboard_markdown",
    "make_detector",
    "result_json",
    "run_benchmark",
    "target_figures",
    "targets_markdown",
    "timings_line",
]

#: Encoder and tip-sensor resolutions of the realistic setting (rad): a 16-bit encoder and a
#: tip sensor of 0.1 mrad.
REALISTIC_QUANTIZATION = {"theta_c": 2 * math.pi / 2**16, "y_tip": 1e-4}

#: The smallest delay the delay figure shows (ms): its log axis' floor.
DELAY_FLOOR_MS = 0.1


@dataclass(frozen=True)
class BenchmarkSetting:
    """A named recipe: the env arguments of its episodes and the ranges of its test events.

    Attributes:
        name: The leaderboard's name.
        env: Flexarm-v0 arguments of every split (sensing, model error, ...).
        test_ranges: Where the test split's events are drawn from (the training ones, or
            out of distribution); train and validation always use the training ranges.
        test_split: The seed block of the test split (``"test"`` or ``"ood"``).
        description: One line for the leaderboard.
        train_env: The env arguments of the train and validation splits where they differ
            from the test split's (``env``), e.g. a plant without the test's friction; None:
            ``env`` for every split.
    """

    name: str
    env: Mapping[str, Any]
    test_ranges: EventRanges
    test_split: str
    description: str
    train_env: Mapping[str, Any] | None = None

    def split_env(self, split: str) -> Mapping[str, Any]:
        """The env arguments of ``split`` (``"train"``, ``"validation"`` or ``"test"``)."""
        if split == "test" or self.train_env is None:
            return self.env
        return self.train_env


_REALISTIC_ENV = {
    **NOISY_OBSERVER.env_kwargs(),
    "model_error": 0.05,
    "quantization": REALISTIC_QUANTIZATION,
    # The example friction (N m s/rad, N m per joint) and a 50 Hz torque lag (rad/s).
    # Its smooth sign is 0.02 rad/s wide, not the default 0.01: the 4-mode plant's motor-2
    # hub is lighter (1.4e-3 kg m^2), and the settings refuse the narrower one for RK4 at 1 ms.
    "joint_friction": {
        "viscous": (0.05, 0.05),
        "coulomb": (0.05, 0.05),
        "smoothing_velocity": 0.02,
    },
    "actuator_bandwidth": 2 * math.pi * 50.0,
    # The true forearm has 4 modes, the detectors' nominal model the published 2.
    "plant_modes": 4,
}
# The realistic plant without its joint friction: what ood's training splits run on.
_REALISTIC_WITHOUT_FRICTION = {k: v for k, v in _REALISTIC_ENV.items() if k != "joint_friction"}

#: The benchmark's settings (issue 24): the paper's sensing, what exists of a realistic one,
#: and the out-of-distribution test on it.
SETTINGS: dict[str, BenchmarkSetting] = {
    "ideal": BenchmarkSetting(
        "ideal", {}, TRAINING_RANGES, "test",
        "the paper's: full state measured, noise-free, exact model",
    ),
    "realistic": BenchmarkSetting(
        "realistic", _REALISTIC_ENV, TRAINING_RANGES, "test",
        "encoders and tip sensor only, 1e-3 rad noise, 16-bit encoders, 5 % parameter error, "
        "joint friction 0.05 N m s/rad + 0.05 N m, 50 Hz actuator lag, a 4-mode plant",
    ),
    "ood": BenchmarkSetting(
        "ood", _REALISTIC_ENV, OOD_RANGES, "ood",
        "the realistic sensing; training and validation on the realistic plant without its "
        "joint friction, the test on the realistic plant (friction on), its events smaller, "
        "later and on a faster, wider reference than training's",
        train_env=_REALISTIC_WITHOUT_FRICTION,
    ),
}  # fmt: skip

_OBSERVER_MONITOR = {
    **NOISY_OBSERVER.monitor_kwargs(),
    "gain": NOISY_OBSERVER.gain,
    "threshold": NOISY_OBSERVER_THRESHOLDS,
}
# Its options without the thresholds, which the compensated monitor calibrates itself.
_COMPENSATED_MONITOR = {k: v for k, v in _OBSERVER_MONITOR.items() if k != "threshold"}

#: The built-in detectors: the monitor's adapters (:class:`flexarm_gym.fdi.MonitorDetector`).
DETECTORS: dict[str, Callable[[], Any]] = {
    # The paper's monitor: full state, gain 100, fixed threshold 0.01 N m, its isolation rule.
    "paper_monitor": lambda: MonitorDetector(
        {"gain": 100.0, "threshold": 0.01}, labels="isolation", name="paper_monitor"
    ),
    # The same residual with the complete residual's diagnosis and the sensor check.
    "paper_monitor_diagnosis": lambda: MonitorDetector(
        {"gain": 100.0, "threshold": 0.01}, labels="diagnosis", name="paper_monitor_diagnosis"
    ),
    # The measured-output study's: EKF on the outputs, base + 3 sigma(t), the sensor check.
    "observer_monitor": lambda: MonitorDetector(
        _OBSERVER_MONITOR, labels="diagnosis", name="observer_monitor"
    ),
    # The same with the fault identification choosing the motor.
    "observer_identification": lambda: MonitorDetector(
        _OBSERVER_MONITOR, labels="identification", name="observer_identification"
    ),
    # The observer monitor with the nominal actuator lag and the joint friction identified
    # on the training split in its model, its bases the Gumbel tail of the validation
    # split's fault-free excess; the paper's rule on r1, r2 over the 50 ms after the
    # detection, and the sensor check (the observer-fed modal rows carry the filter's
    # errors: the diagnosis, which fits them, reads motor-2 faults as forearm contacts).
    "observer_compensated": lambda: CompensatedMonitorDetector(
        _COMPENSATED_MONITOR,
        labels="joints",
        name="observer_compensated",
        diagnosis_window=0.05,
    ),  # fmt: skip
}


def _learned(kind: str) -> Callable[[int], Any]:
    """A factory of the learned detector ``kind`` for a training seed (the ``fdi`` extra)."""

    def build(seed: int = 0) -> Any:
        # Imported here: the learned detectors need the fdi extra, the rest of the benchmark
        # does not (a missing module is the one-line message of the console script).
        from flexarm_gym.agents.detectors import learned

        if kind == "pyod_iforest":
            return learned.PyODDetector("iforest", seed=seed, name=kind)
        if kind == "cnn_classifier":
            return learned.WindowClassifier(seed=seed, name=kind)
        return learned.HybridClassifier(_OBSERVER_MONITOR, seed=seed, name=kind)

    return build


#: The learned baselines (:mod:`flexarm_gym.agents.detectors.learned`, the ``fdi`` extra):
#: factories of a training seed; each is trained and scored once per seed of
#: :attr:`Sizes.training_seeds`.
LEARNED_DETECTORS: dict[str, Callable[[int], Any]] = {
    # Isolation Forest on window summaries of the readings and commands, fault-free only.
    "pyod_iforest": _learned("pyod_iforest"),
    # A 1-D CNN on windows of readings and commands, trained on the labels.
    "cnn_classifier": _learned("cnn_classifier"),
    # The same CNN on the observer monitor's residual, sigma(t) and innovation.
    "hybrid_classifier": _learned("hybrid_classifier"),
}
DETECTORS.update(LEARNED_DETECTORS)


@dataclass(frozen=True)
class Sizes:
    """How many episodes each split holds (multiples of the 4 event groups) and how long.

    Attributes:
        train: Training episodes.
        validation: Validation episodes.
        test: Test episodes.
        duration: Episode length (s).
        replications: Bootstrap replications of the intervals.
        training_seeds: Training seeds of each learned detector (its scores pool them).
    """

    train: int
    validation: int
    test: int
    duration: float
    replications: int
    training_seeds: int = 3


#: The default run's sizes, and ``--quick``'s (for CI).
SIZES = Sizes(train=32, validation=16, test=64, duration=10.0, replications=1000)
QUICK = Sizes(train=4, validation=4, test=8, duration=10.0, replications=100, training_seeds=1)


def builtin_detector(name: str, seed: int = 0) -> Any:
    """A fresh built-in detector (:data:`DETECTORS`); ``seed`` trains a learned one.

    Raises:
        ValueError: If ``name`` is not one of them.
        ModuleNotFoundError: For a learned one without the ``fdi`` extra.
    """
    if name not in DETECTORS:
        raise ValueError(f"unknown detector {name!r}; built in: {sorted(DETECTORS)}")
    return LEARNED_DETECTORS[name](seed) if name in LEARNED_DETECTORS else DETECTORS[name]()


def make_detector(spec: str, seed: int = 0) -> Any:
    """A built-in detector by name, or a user's by import path ``module:Class``.

    Raises:
        ValueError: For an unknown name or a bad import path.
    """
    return load_detector(spec) if ":" in spec else builtin_detector(spec, seed)


def _fit(detector: Any, train: LabelledData, validation: LabelledData) -> Any:
    """Fit ``detector`` on ``train`` (and ``validation`` where its ``fit`` takes one)."""
    fit = getattr(detector, "fit", None)
    if fit is None:
        return detector
    try:
        takes_validation = "validation" in inspect.signature(fit).parameters
    except (TypeError, ValueError):  # a builtin or C-implemented fit
        takes_validation = False
    fitted = fit(train, validation=validation) if takes_validation else fit(train)
    return fitted or detector


def _stack(parts: Sequence[tuple[LabelledData, DetectorTrace]]) -> tuple[LabelledData, Any]:
    """One data set and trace of the (data, trace) pairs of several training seeds.

    The same test episodes once per seed: the protocol's bootstrap, which resamples episodes
    within their event class, then resamples (scenario, training seed) pairs.
    """
    if len(parts) == 1:
        return parts[0]
    datas = [d for d, _ in parts]

    def cat(name: str) -> np.ndarray | None:
        values = [getattr(d, name) for d in datas]
        return None if values[0] is None else np.concatenate(values)

    data = LabelledData(
        cat("outputs"), cat("q"), cat("qd"), cat("u"), cat("t"), cat("active"), cat("length"),
        cat("event_label"), cat("onset"), cat("scenario"), cat("seed"), dict(datas[0].meta),
        cat("rates"),
    )  # fmt: skip
    trace = DetectorTrace(*(np.concatenate([getattr(t, f) for _, t in parts])
                            for f in DetectorTrace._fields))  # fmt: skip
    return data, trace


#: The per-seed figures a row of a learned detector keeps (its spread over training seeds).
_PER_SEED_KEYS = ("false_alarm_rate", "detection_rate", "median_time_to_detect", "f1_actuator",
                  "f1_sensor", "f1_contact", "auroc")  # fmt: skip


class _Clock:
    """Wall and CPU seconds spent per phase (``data``, ``training``, ``scoring``, ...), summed.

    The CPU time is that of the process which runs the phase (every thread of it): a job
    times itself in the worker that runs it and hands its times back with its result, so
    the sums are the same on any backend and any number of workers.
    """

    def __init__(self) -> None:
        self.times: dict[str, list[float]] = {}

    @contextlib.contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        """Time the block as ``phase``."""
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.add({phase: (time.perf_counter() - wall, time.process_time() - cpu)})

    def add(self, times: Mapping[str, Sequence[float]]) -> None:
        """Add a job's ``{phase: (wall, cpu)}``."""
        for phase, (wall, cpu) in times.items():
            spent = self.times.setdefault(phase, [0.0, 0.0])
            spent[0] += wall
            spent[1] += cpu


@dataclass(frozen=True)
class _SplitJob:
    """A job of the data phase: the labelled episodes of one split of a setting."""

    env: Mapping[str, Any]
    ranges: EventRanges
    seed_block: str
    n: int
    duration: float
    seed: int

    def key(self) -> str:
        """Equal for the jobs that generate the same episodes (a split two settings share)."""
        return json.dumps(
            [_plain(dict(self.env)), _plain(self.ranges.__dict__), self.seed_block, self.n,
             self.duration, self.seed],
            sort_keys=True, default=str,
        )  # fmt: skip


def _split_job(setting: BenchmarkSetting, split: str, n: int, sizes: Sizes, seed: int) -> _SplitJob:
    """The data job of ``split`` (``"train"``, ``"validation"`` or ``"test"``) of a setting."""
    ranges = setting.test_ranges if split == "test" else TRAINING_RANGES
    seed_block = setting.test_split if split == "test" else split
    env = dict(setting.split_env(split))
    if ranges.reference is not None:
        env["reference"] = ranges.reference
    return _SplitJob(env, ranges, seed_block, n, sizes.duration, seed)


def _generate_split(job: _SplitJob) -> tuple[LabelledData, dict[str, list[float]]]:
    """Worker entry of the data phase: the split's episodes, and the phase's times."""
    clock = _Clock()
    with clock("data"):
        seeds = split_seeds(job.seed_block, job.n, job.seed)
        data = generate(event_scenarios(seeds, job.ranges), seeds, dict(job.env), job.duration,
                        split=job.seed_block)  # fmt: skip
    return data, clock.times


@contextlib.contextmanager
def _minari_folder(folder: Path):
    """Minari's datasets folder (``MINARI_DATASETS_PATH``) set to ``folder`` for a while."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(folder)
    try:
        yield
    finally:
        if before is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _save_minari(data: Mapping[str, LabelledData], setting: str, folder: Path) -> None:
    """Each split of ``data`` as the Minari dataset ``flexarm-fdi/<setting>-<split>-v0``."""
    # Imported here: Minari is an extra the rest of the benchmark does not need.
    import warnings

    from flexarm_gym.agents.experiments.datasets import labelled_data_dataset

    folder.mkdir(parents=True, exist_ok=True)
    with _minari_folder(folder), warnings.catch_warnings():
        # Minari warns that these datasets have no env spec and no author email: they are
        # arrays of readings, not recordings of an env's observation space.
        warnings.filterwarnings("ignore", category=UserWarning, module="minari")
        for split, d in data.items():
            labelled_data_dataset(d, f"flexarm-fdi/{_slug(setting)}-{split}-v0")


def _slug(text: str) -> str:
    """``text`` as a file name's stem (letters, digits, ``_``, ``-`` and ``.`` kept)."""
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in text)


def _job_fingerprint(setting: BenchmarkSetting, spec: str, sizes: Sizes, seed: int) -> str:
    """What a stored score depends on: a resumed run reuses it only where this is the same.

    The package's code is part of it (the digest of the core's, the wrappers' and the
    agents' sources the comparison's job keys use): any edit of it reruns every job.
    """
    train_env = None if setting.train_env is None else _plain(dict(setting.train_env))
    return json.dumps(
        {"spec": spec, "setting": setting.name, "env": _plain(dict(setting.env)),
         "train_env": train_env,
         "ranges": _plain(setting.test_ranges.__dict__), "sizes": sizes.__dict__,
         "seed": seed, "code": _code_digest()},
        sort_keys=True, default=str,
    )  # fmt: skip


def _job_key(setting: BenchmarkSetting, spec: str, sizes: Sizes, seed: int) -> str:
    """The row's key in the job runner's store: its setting, detector and fingerprint.

    The fingerprint (:func:`_job_fingerprint`) enters as a digest, so a row of other sizes,
    seed or code has another key.
    """
    stem = f"{_slug(setting.name)}__{_slug(spec)}"[:150]
    digest = hashlib.sha256(_job_fingerprint(setting, spec, sizes, seed).encode()).hexdigest()
    return f"{stem}-{digest[:16]}"


#: Every how many steps the ROC curves and the per-step rankings read a score.
SCORE_STRIDE = 5


def _score_detector(
    spec: str,
    built: Any,
    setting: str,
    data: Mapping[str, LabelledData],
    sizes: Sizes,
    seed: int,
    clock: _Clock | None = None,
) -> tuple[dict[str, Any], Any]:
    """One leaderboard row (and its ROC points): fit, replay and score ``spec``.

    A learned detector is trained and scored once per training seed; its summary pools the
    seeds (:func:`_stack`), and ``training_seeds`` keeps each seed's headline figures. The
    fits are timed as ``training``, the replays and scores as ``scoring`` (in ``clock``).
    """
    clock = clock or _Clock()
    seeds = range(sizes.training_seeds) if spec in LEARNED_DETECTORS else (None,)
    parts, per_seed, row = [], [], {}
    for training_seed in seeds:
        detector = built if training_seed is None else make_detector(spec, training_seed)
        row = {"detector": getattr(detector, "name", spec), "setting": setting, "spec": spec}
        if getattr(detector, "needs_state", False) and data["test"].q is None:
            row["skipped"] = "needs the measured full state, which this setting lacks"
            return row, None
        with clock("training"):
            detector = _fit(detector, data["train"], data["validation"])
        with clock("scoring"):
            trace = run_detector(detector, data["test"])
            parts.append((data["test"], trace))
            if training_seed is not None:
                one = summarize(data["test"], trace, 0, seed)
                per_seed.append({"seed": training_seed, **{k: one[k] for k in _PER_SEED_KEYS}})
    with clock("scoring"):
        test, trace = _stack(parts)
        row["summary"] = summarize(test, trace, sizes.replications, seed, SCORE_STRIDE)
        if per_seed:
            row["training_seeds"] = per_seed
        scores, positive, _ = step_scores(test, trace, SCORE_STRIDE)
    return row, (scores, positive)


@dataclass(frozen=True)
class _ScoreJob:
    """A job of the detector phase: one leaderboard row, with its setting's labelled splits."""

    spec: str
    setting: str
    data: Mapping[str, LabelledData]
    sizes: Sizes
    seed: int


def _score_job(job: _ScoreJob) -> tuple[dict[str, Any], Any, dict[str, list[float]]]:
    """Worker entry of the detector phase: the row, its ROC points and the phases' times."""
    clock = _Clock()
    detector = make_detector(job.spec)  # built in the worker: a detector need not pickle
    row, roc = _score_detector(job.spec, detector, job.setting, job.data, job.sizes, job.seed,
                               clock)  # fmt: skip
    return row, roc, clock.times


def run_benchmark(
    detectors: Sequence[str] = tuple(DETECTORS),
    settings: Sequence[str] = tuple(SETTINGS),
    sizes: Sizes = SIZES,
    seed: int = 0,
    out: Path | None = None,
    save_data: bool = False,
    progress: Callable[[str], None] | None = None,
    store: Path | None = None,
    resume: bool = False,
    save_minari: bool = False,
    workers: int = 1,
) -> dict[str, Any]:
    """Generate the data, fit and score every detector in every setting.

    Both phases run through the job runner
    (:func:`flexarm_gym.agents.experiments.rollout.run_jobs`): first a job per split of
    every setting (the episodes), then a job per (setting, detector) row (the fits, the
    replay of the test split and the scores), the learned detectors' first (they take
    longest). They run on ``workers`` local processes, or on Ray inside a
    :func:`~flexarm_gym.agents.experiments.rollout.job_backend` of ``"ray"``; the result
    does not depend on either. On Ray a detector given by import path must be importable on
    the workers.

    Args:
        detectors: Built-in names (:data:`DETECTORS`) or import paths ``module:Class``.
        settings: Names of :data:`SETTINGS`.
        sizes: The splits' sizes (:data:`SIZES`, :data:`QUICK`).
        seed: The base seed of the episodes and the bootstrap.
        out: Where to write figures and data (a stage folder), or None.
        save_data: Also write each setting's splits as ``data/<setting>_<split>.npz``.
        progress: Called with a line of progress, or None.
        store: The job runner's store folder, where each finished (setting, detector) row
            is kept as soon as it is scored, or None.
        resume: Reuse the rows in ``store`` of the same detector, setting, sizes, seed and
            package code (a setting whose rows are all there generates no data); without
            it, this run's rows are deleted from ``store`` first.
        save_minari: Also write each setting's splits as Minari datasets
            ``flexarm-fdi/<setting>-<split>-v0`` in ``data/minari``
            (:func:`flexarm_gym.agents.experiments.datasets.labelled_data_dataset`; the
            ``minari`` extra).
        workers: Jobs run side by side (1: in this process, on the process backend).

    Returns:
        ``{"results": [row per detector x setting], "settings": ..., "sizes": ...,
        "timings": ...}``; a row holds the protocol's summary, or ``"skipped"`` with why.
        ``timings`` (the one part that differs from run to run) holds ``phases``, the wall
        and CPU seconds of the jobs run (not reused) per phase (``data``, ``training``,
        ``scoring``, and ``figures`` in this process), summed over the jobs;
        ``elapsed_s``, the wall time of each stage in this process; ``rows``, each scored
        row's job time.

    Raises:
        ValueError: For an unknown setting or detector, or a bad import path (before any
            episode runs), or a bad ``workers``.
    """
    for name in settings:
        if name not in SETTINGS:
            raise ValueError(f"unknown setting {name!r}; known: {sorted(SETTINGS)}")
    if not detectors or not settings:
        raise ValueError("at least one detector and one setting are needed")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    for spec in detectors:  # checks every path before any episode runs
        make_detector(spec)
    say = progress or (lambda line: None)
    clock, elapsed, row_times = _Clock(), {}, {}
    pairs = [(name, spec) for name in settings for spec in detectors]
    keys = [_job_key(SETTINGS[name], spec, sizes, seed) for name, spec in pairs]
    if store is not None and not resume:
        for key in keys:
            job_result_path(store, key).unlink(missing_ok=True)
    reused = {k for k in keys if store is not None and job_result_path(store, k).is_file()}
    # The data phase: the splits of every setting with a row to score (or data to write).
    splits = (("train", sizes.train), ("validation", sizes.validation), ("test", sizes.test))
    wanted = {
        (name, split): _split_job(SETTINGS[name], split, n, sizes, seed)
        for name in settings
        if save_data or save_minari
        or any(k not in reused for (s, _), k in zip(pairs, keys, strict=True) if s == name)
        for split, n in splits
    }  # fmt: skip
    unique = {job.key(): job for job in wanted.values()}
    start = time.perf_counter()
    generated = dict(zip(unique, run_jobs(_generate_split, list(unique.values()), workers),
                         strict=True))  # fmt: skip
    elapsed["data"] = time.perf_counter() - start
    for _, times in generated.values():
        clock.add(times)
    data_of: dict[str, dict[str, LabelledData]] = {}
    for (name, split), job in wanted.items():
        data_of.setdefault(name, {})[split] = generated[job.key()][0]
    for name, data in data_of.items():
        wall = sum(generated[wanted[(name, s)].key()][1]["data"][0] for s, _ in splits)
        row_times[f"data_{name}"] = wall
        say(f"{name}: {sum(d.n_episodes for d in data.values())} episodes in {wall:.1f} s")
        if save_data and out is not None:
            (out / "data").mkdir(exist_ok=True)
            for split, d in data.items():
                d.save(out / "data" / f"{name}_{split}.npz")
        if save_minari and out is not None:
            _save_minari(data, name, out / "data" / "minari")
    del generated, wanted  # the splits live on in data_of only
    # The detector phase: a job per row, the learned detectors' first (the longest jobs).
    for (name, spec), key in zip(pairs, keys, strict=True):
        if key in reused:
            say(f"{name}: {spec} reused from {store}")
    jobs = [_ScoreJob(spec, name, data_of.get(name, {}), sizes, seed) for name, spec in pairs]
    order = sorted(range(len(jobs)), key=lambda i: pairs[i][1] not in LEARNED_DETECTORS)
    start = time.perf_counter()
    results = run_jobs(_score_job, [jobs[i] for i in order], workers, store=store,
                       keys=None if store is None else [keys[i] for i in order])  # fmt: skip
    elapsed["detectors"] = time.perf_counter() - start
    by_pair = dict(zip(order, results, strict=True))
    rows, rocs = [], {}
    for i in range(len(pairs)):
        row, roc, times = by_pair[i]
        if roc is not None:
            rocs[(row["detector"], row["setting"])] = roc
        if keys[i] not in reused:
            clock.add(times)
            if "skipped" not in row:
                wall = sum(w for w, _ in times.values())
                row_times[f"{row['detector']}_{row['setting']}"] = wall
                say(f"{row['setting']}: {row['detector']} scored in {wall:.1f} s")
        rows.append(row)
    result = {
        "results": rows,
        "settings": {
            n: {
                "env": dict(SETTINGS[n].env),
                "train_env": None if SETTINGS[n].train_env is None else dict(SETTINGS[n].train_env),
                "description": SETTINGS[n].description,
                "test_ranges": SETTINGS[n].test_ranges.__dict__,
            }
            for n in settings
        },  # fmt: skip
        "sizes": sizes.__dict__,
        "seed": seed,
        "labels": list(L.LABELS),
        "classes": list(L.CLASS_NAMES),
    }
    if out is not None:
        start = time.perf_counter()
        with clock("figures"):
            write_figures(rows, rocs, out)
        elapsed["figures"] = time.perf_counter() - start
    result["timings"] = {
        "phases": {p: {"wall_s": w, "cpu_s": c} for p, (w, c) in clock.times.items()},
        "elapsed_s": elapsed,
        "rows": row_times,
    }
    return result


# ------------------------------------------------------------------------------ outputs


def _plain(value: Any) -> Any:
    """JSON data with NaN and infinities as null (strict JSON has neither)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def result_json(result: Mapping[str, Any]) -> str:
    """:func:`run_benchmark`'s result as strict JSON text (NaN and inf as null)."""
    return json.dumps(_plain(result), indent=1, allow_nan=False) + "\n"


def _number(value: Any, scale: float = 1.0) -> float:
    """A finite float times ``scale``, or NaN (None, NaN and inf: what JSON turned to null)."""
    if value is None or not math.isfinite(value):
        return math.nan
    return float(value) * scale


def _fmt(value: Any, digits: int = 3, scale: float = 1.0) -> str:
    value = _number(value, scale)
    return "–" if math.isnan(value) else f"{value:.{digits}g}"


def _with_interval(summary: Mapping[str, Any], key: str, scale: float = 1.0) -> str:
    text = _fmt(summary[key], scale=scale)
    interval = summary.get("intervals", {}).get(key)
    if interval is None or any(math.isnan(_number(x)) for x in interval):
        return text
    return f"{text} [{_fmt(interval[0], scale=scale)}, {_fmt(interval[1], scale=scale)}]"


def _shared_labels_phrase() -> str:
    """What the class F1 counts as right beyond the event's own label (labels.SHARED_LABELS)."""
    pairs = ", ".join(
        f"a `{L.LABELS[event]}` event isolated as `{L.LABELS[shared]}`"
        for event, shared in L.SHARED_LABELS
    )
    return (
        f"{pairs} counts as right (`flexarm_gym.fdi.labels.SHARED_LABELS`: no residual "
        "tells them apart); `leaderboard.json`'s `f1_strict` does not count it"
    )


def leaderboard_markdown(result: Mapping[str, Any]) -> str:
    """The leaderboard table (detector x setting) with its 95 % intervals, as Markdown."""
    sizes = result["sizes"]
    lines = [
        f"**FDI leaderboard** (test split of {sizes['test']} episodes of {sizes['duration']:g} s "
        "per setting: a quarter each fault-free, actuator fault, sensor bias, contact; base "
        f"seed {result['seed']}). 95 % intervals: percentile bootstrap over episodes "
        f"({sizes['replications']} replications, stratified by event class). FA: false "
        "alarms; time to detect and isolate: medians (ms); F1 per class (actuator, sensor, "
        f"contact; {_shared_labels_phrase()}); AUROC / AUPRC of the per-step scores.",
        "",
        "| detector | setting | FA per episode | FA per hour | detected | time to detect (ms) "
        "| time to isolate (ms) | F1 act | F1 sens | F1 cont | AUROC | AUPRC |",
        "|---|---|---|---:|---|---|---:|---:|---:|---:|---|---:|",
    ]
    for row in result["results"]:
        if "skipped" in row:
            lines.append(f"| {row['detector']} | {row['setting']} | {row['skipped']} |"
                         + " |" * 9)  # fmt: skip
            continue
        s = row["summary"]
        lines.append(
            f"| {row['detector']} | {row['setting']} | {_with_interval(s, 'false_alarm_rate')} "
            f"| {_fmt(s['false_alarms_per_hour'])} | {_with_interval(s, 'detection_rate')} "
            f"| {_with_interval(s, 'median_time_to_detect', 1e3)} "
            f"| {_fmt(s['median_time_to_isolate'], scale=1e3)} | {_fmt(s['f1_actuator'], 2)} "
            f"| {_fmt(s['f1_sensor'], 2)} | {_fmt(s['f1_contact'], 2)} "
            f"| {_with_interval(s, 'auroc')} | {_fmt(s['auprc'])} |"
        )
    lines.append("")
    for name, setting in result["settings"].items():
        lines.append(f"* `{name}`: {setting['description']}.")
    targets = targets_markdown(result)
    return "\n".join(lines) + "\n" + ("\n" + targets if targets else "")


#: The phases :func:`run_benchmark` times, in their order.
PHASES = ("data", "training", "scoring", "figures")


def timings_line(timings: Mapping[str, Any]) -> str:
    """:func:`run_benchmark`'s ``timings`` in one line: wall and CPU seconds per phase.

    A phase's seconds are summed over the jobs that ran it (on two workers, about twice
    the stage's elapsed time); the stages' elapsed times are this process's.
    """
    phases = timings["phases"]
    spent = "; ".join(f"{p} {phases[p]['wall_s']:.1f} s wall, {phases[p]['cpu_s']:.1f} s CPU"
                      for p in PHASES if p in phases)  # fmt: skip
    stages = ", ".join(f"{s} {t:.1f} s" for s, t in timings["elapsed_s"].items())
    return f"time per phase, summed over the jobs: {spent or 'none run'}; elapsed: {stages}"


#: The benchmark's targets for the best detector of the realistic setting: false alarms per 100
#: episodes at most, actuator and contact events detected at least (fractions), median time
#: to detect actuator faults at most (s), and every class's F1 at least.
TARGETS = {"false_alarms_per_100": 1.0, "actuator_detected": 0.95, "contact_detected": 0.90,
           "actuator_time_to_detect": 0.050, "f1": 0.9}  # fmt: skip


def target_figures(summary: Mapping[str, Any]) -> dict[str, float]:
    """What :data:`TARGETS` are about, from a row's summary.

    The false alarms are those of every episode (each runs fault-free before its onset) per
    100 episodes; a class's detected fraction is its detected events over its events (the
    class confusion's row); the time to detect is the median over the actuator faults.
    """
    labels = np.asarray(summary["delay_labels"], dtype=np.int64)
    delays = np.asarray(summary["delays"], dtype=float)
    classes = L.label_class(labels) if len(labels) else labels
    events = np.asarray(summary["class_confusion"]).sum(axis=1)

    def detected(name: str) -> float:
        c = L.CLASS_NAMES.index(name)
        return float((classes == c).sum() / events[c]) if events[c] else math.nan

    actuator = delays[classes == L.CLASS_NAMES.index("actuator")]
    f1 = [_number(summary[f"f1_{name}"]) for name in ("actuator", "sensor", "contact")]
    return {
        "false_alarms_per_100": 100.0 * summary["false_alarms"] / max(summary["episodes"], 1),
        "actuator_detected": detected("actuator"),
        "contact_detected": detected("contact"),
        "actuator_time_to_detect": float(np.median(actuator)) if len(actuator) else math.nan,
        "f1": min(f1) if not any(math.isnan(x) for x in f1) else math.nan,
    }


def targets_markdown(result: Mapping[str, Any], setting: str = "realistic") -> str:
    """The realistic setting's detectors against :data:`TARGETS`, as Markdown ("" if unscored)."""
    rows = [r for r in result["results"] if r["setting"] == setting and "summary" in r]
    if not rows:
        return ""
    lines = [
        f"**The benchmark's targets in `{setting}`** (met: yes / no): at most "
        f"{TARGETS['false_alarms_per_100']:g} false alarm per 100 episodes, at least "
        f"{TARGETS['actuator_detected'] * 100:g} % of actuator faults and "
        f"{TARGETS['contact_detected'] * 100:g} % of contacts detected, a median time to detect "
        f"actuator faults of at most {TARGETS['actuator_time_to_detect'] * 1e3:g} ms, every "
        f"class's F1 at least {TARGETS['f1']:g}. Point estimates of the test split (see the "
        "intervals above).",
        "",
        "| detector | FA per 100 episodes | actuator detected | contact detected "
        "| actuator time to detect (ms) | lowest class F1 |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    # (key, digits, scale, at most) of each column after the detector's name.
    columns = (("false_alarms_per_100", 3, 1.0, True), ("actuator_detected", 2, 1.0, False),
               ("contact_detected", 2, 1.0, False), ("actuator_time_to_detect", 3, 1e3, True),
               ("f1", 2, 1.0, False))  # fmt: skip
    for row in rows:
        got = target_figures(row["summary"])
        cells = []
        for key, digits, scale, at_most in columns:
            value, goal = got[key], TARGETS[key]
            met = not math.isnan(value) and (value <= goal if at_most else value >= goal)
            cells.append(f"{_fmt(value, digits, scale)} ({'yes' if met else 'no'})")
        lines.append(f"| {row['detector']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_figures(rows: Sequence[Mapping[str, Any]], rocs: Mapping, out: Path) -> list[str]:
    """``roc.png``, ``delays.png`` and ``confusion.png`` into ``out``; their names.

    Args:
        rows: The leaderboard's rows.
        rocs: ``(detector, setting)`` -> the ranked steps' (scores, positive flags).
        out: The folder.

    Needs matplotlib (the ``plots`` extra).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scored = [r for r in rows if "summary" in r]
    settings = list(dict.fromkeys(r["setting"] for r in scored))
    detectors = list(dict.fromkeys(r["detector"] for r in scored))
    names = []
    # ROC curves, one panel per setting.
    fig, axes = plt.subplots(1, len(settings), figsize=(4.2 * len(settings), 4), squeeze=False)
    styles = ("-", "--", ":", "-.")
    for ax, setting in zip(axes[0], settings, strict=True):
        for r in scored:
            if r["setting"] != setting:
                continue
            scores, positive = rocs[(r["detector"], setting)]
            fpr, tpr = roc_curve(scores, positive)
            # Detectors on the same residual share a curve: line styles keep both visible.
            k = detectors.index(r["detector"])
            ax.plot(fpr, tpr, ls=styles[k % len(styles)], color=f"C{k}", lw=1.4,
                    label=f"{r['detector']} ({_fmt(r['summary']['auroc'], 3)})")  # fmt: skip
        ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls="--")
        ax.set(title=f"{setting}: per-step ROC", xlabel="false-positive rate",
               ylabel="true-positive rate", xlim=(0, 1), ylim=(0, 1.01))  # fmt: skip
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "roc.png", dpi=110)
    plt.close(fig)
    names.append("roc.png")
    # Time-to-detect distributions by event class, one panel per setting.
    fig, axes = plt.subplots(1, len(settings), figsize=(4.2 * len(settings), 4), squeeze=False)
    markers = {1: "o", 2: "s", 3: "^"}
    # One delay axis for every panel (so panels compare), from the floor to the longest delay.
    longest = max((max(r["summary"]["delays"], default=0.0) for r in scored), default=0.0)
    delay_range = (DELAY_FLOOR_MS / 2, max(2e3 * longest, 10 * DELAY_FLOOR_MS))
    for ax, setting in zip(axes[0], settings, strict=True):
        labelled = set()
        for k, detector in enumerate(detectors):
            row = next((r for r in scored if r["setting"] == setting
                        and r["detector"] == detector), None)  # fmt: skip
            if row is None:
                continue
            # A delay of 0 (an alarm at the onset's own sample) shows at the axis' floor.
            delays = np.maximum(np.asarray(row["summary"]["delays"]) * 1e3, DELAY_FLOOR_MS)
            classes = L.label_class(np.asarray(row["summary"]["delay_labels"], dtype=np.int64))
            jitter = np.linspace(-0.25, 0.25, max(len(delays), 1))[: len(delays)]
            for c, marker in markers.items():
                sel = classes == c
                name = L.CLASS_NAMES[c] if c not in labelled and sel.any() else None
                if name is not None:
                    labelled.add(c)
                ax.scatter(delays[sel], k + jitter[sel], marker=marker, s=14, alpha=0.7,
                           color=f"C{c - 1}", label=name)  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlim(*delay_range)
        if not labelled:
            ax.text(0.5, 0.5, "no event detected", transform=ax.transAxes, ha="center",
                    va="center", fontsize=9, color="0.4")  # fmt: skip
        ax.set_yticks(range(len(detectors)), detectors, fontsize=7)
        ax.set(title=f"{setting}: time to detect", xlabel="delay after onset (ms)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "delays.png", dpi=110)
    plt.close(fig)
    names.append("delays.png")
    # Class confusion matrices: a row of panels per setting, a column per detector (so the
    # figure stays one screen tall however many detectors), the class names on the outer
    # panels only.
    panel = 1.75
    fig, axes = plt.subplots(len(settings), len(detectors),
                             figsize=(panel * len(detectors) + 0.9, panel * len(settings) + 0.9),
                             squeeze=False, sharex=True, sharey=True)  # fmt: skip
    ticks = range(len(L.CLASS_NAMES))
    for i, setting in enumerate(settings):
        for j, detector in enumerate(detectors):
            ax = axes[i][j]
            row = next((r for r in scored if r["setting"] == setting
                        and r["detector"] == detector), None)  # fmt: skip
            if i == 0:
                ax.set_title(detector.replace("_", " "), fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{setting}\ntrue event", fontsize=8)
            ax.set_xticks(ticks, L.CLASS_NAMES, fontsize=7, rotation=45)
            ax.set_yticks(ticks, L.CLASS_NAMES, fontsize=7)
            if row is None:
                ax.imshow(np.zeros((len(ticks), len(ticks))), cmap="Greys", vmin=0, vmax=1)
                ax.text(1.5, 1.5, "not scored\n(needs the\nfull state)", ha="center",
                        va="center", fontsize=7, color="0.4")  # fmt: skip
                continue
            m = np.asarray(row["summary"]["class_confusion"])
            ax.imshow(m, cmap="Blues")
            for (a, b), v in np.ndenumerate(m):
                ax.text(b, a, str(v), ha="center", va="center", fontsize=7,
                        color="white" if v > m.max() / 2 else "black")  # fmt: skip
    for ax in axes[-1]:
        ax.set_xlabel("isolated as", fontsize=8)
    fig.tight_layout(pad=0.4, w_pad=0.2, h_pad=0.4)
    fig.savefig(out / "confusion.png", dpi=100)
    plt.close(fig)
    names.append("confusion.png")
    return names
