"""The fault-detection benchmark: settings, detectors, data, scores, leaderboard and figures.

``flexarm-fdi-benchmark`` (:mod:`flexarm_gym.scripts.fdi_benchmark`) is :func:`run_benchmark`
with its arguments from the command line. For every setting of :data:`SETTINGS` it generates
the labelled splits on the vector env (:mod:`flexarm_gym.fdi.data`: train, validation and
test on disjoint seeds; the ``ood`` setting's test split from
:data:`flexarm_gym.fdi.data.OOD_RANGES`), fits every detector on the training split, replays
the test split through it (:func:`flexarm_gym.fdi.data.run_detector`) and scores it
(:func:`flexarm_gym.fdi.protocol.summarize`). A detector that needs the measured full state is
scored only where the setting measures it (``ideal``).

A setting is a named recipe of env arguments (and the ranges its events are drawn from):
``realistic`` is noise, quantization, 5 % parameter error, joint friction and an actuator
lag (the plant-realism options of issue 24 item 1; the envs do not build a 4-mode plant yet).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_gym.agents.experiments.calibration_study import (
    NOISY_OBSERVER,
    NOISY_OBSERVER_THRESHOLDS,
)
from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.adapters import MonitorDetector
from flexarm_gym.fdi.data import (
    OOD_RANGES,
    TRAINING_RANGES,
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
    "QUICK",
    "SETTINGS",
    "SIZES",
    "BenchmarkSetting",
    "Sizes",
    "builtin_detector",
    "leaderboard_markdown",
    "make_detector",
    "result_json",
    "run_benchmark",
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
    """

    name: str
    env: Mapping[str, Any]
    test_ranges: EventRanges
    test_split: str
    description: str


_REALISTIC_ENV = {
    **NOISY_OBSERVER.env_kwargs(),
    "model_error": 0.05,
    "quantization": REALISTIC_QUANTIZATION,
    # The example friction (N m s/rad, N m per joint) and a 50 Hz torque lag (rad/s).
    "joint_friction": {"viscous": (0.05, 0.05), "coulomb": (0.05, 0.05)},
    "actuator_bandwidth": 2 * math.pi * 50.0,
}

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
        "joint friction 0.05 N m s/rad + 0.05 N m, 50 Hz actuator lag (no 4-mode plant yet)",
    ),
    "ood": BenchmarkSetting(
        "ood", _REALISTIC_ENV, OOD_RANGES, "ood",
        "the realistic plant and sensing; test events smaller, later and on a faster, wider "
        "reference than training's (friction in training too: one env for every split)",
    ),
}  # fmt: skip

_OBSERVER_MONITOR = {
    **NOISY_OBSERVER.monitor_kwargs(),
    "gain": NOISY_OBSERVER.gain,
    "threshold": NOISY_OBSERVER_THRESHOLDS,
}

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
}


@dataclass(frozen=True)
class Sizes:
    """How many episodes each split holds (multiples of the 4 event groups) and how long.

    Attributes:
        train: Training episodes.
        validation: Validation episodes.
        test: Test episodes.
        duration: Episode length (s).
        replications: Bootstrap replications of the intervals.
    """

    train: int
    validation: int
    test: int
    duration: float
    replications: int


#: The default run's sizes, and ``--quick``'s (for CI).
SIZES = Sizes(train=32, validation=16, test=64, duration=10.0, replications=1000)
QUICK = Sizes(train=4, validation=4, test=8, duration=10.0, replications=100)


def builtin_detector(name: str) -> Any:
    """A fresh built-in detector (:data:`DETECTORS`).

    Raises:
        ValueError: If ``name`` is not one of them.
    """
    if name not in DETECTORS:
        raise ValueError(f"unknown detector {name!r}; built in: {sorted(DETECTORS)}")
    return DETECTORS[name]()


def make_detector(spec: str) -> Any:
    """A built-in detector by name, or a user's by import path ``module:Class``.

    Raises:
        ValueError: For an unknown name or a bad import path.
    """
    return load_detector(spec) if ":" in spec else builtin_detector(spec)


def _split_data(
    setting: BenchmarkSetting, split: str, n: int, sizes: Sizes, seed: int, cache: dict
) -> LabelledData:
    """The labelled episodes of one split of a setting (generated once per env and seeds)."""
    ranges = setting.test_ranges if split == "test" else TRAINING_RANGES
    seed_block = setting.test_split if split == "test" else split
    env = dict(setting.env)
    if ranges.reference is not None:
        env["reference"] = ranges.reference
    key = (json.dumps(env, sort_keys=True, default=str), seed_block, n, sizes.duration)
    if key not in cache:
        seeds = split_seeds(seed_block, n, seed)
        cache[key] = generate(
            event_scenarios(seeds, ranges), seeds, env, sizes.duration, split=seed_block
        )
    return cache[key]


def run_benchmark(
    detectors: Sequence[str] = tuple(DETECTORS),
    settings: Sequence[str] = tuple(SETTINGS),
    sizes: Sizes = SIZES,
    seed: int = 0,
    out: Path | None = None,
    save_data: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Generate the data, fit and score every detector in every setting.

    Args:
        detectors: Built-in names (:data:`DETECTORS`) or import paths ``module:Class``.
        settings: Names of :data:`SETTINGS`.
        sizes: The splits' sizes (:data:`SIZES`, :data:`QUICK`).
        seed: The base seed of the episodes and the bootstrap.
        out: Where to write figures and data (a stage folder), or None.
        save_data: Also write each setting's splits as ``data/<setting>_<split>.npz``.
        progress: Called with a line of progress, or None.

    Returns:
        ``{"results": [row per detector x setting], "settings": ..., "sizes": ...,
        "timings": ...}``; a row holds the protocol's summary, or ``"skipped"`` with why.

    Raises:
        ValueError: For an unknown setting or detector, or a bad import path (before any
            episode runs).
    """
    for name in settings:
        if name not in SETTINGS:
            raise ValueError(f"unknown setting {name!r}; known: {sorted(SETTINGS)}")
    if not detectors or not settings:
        raise ValueError("at least one detector and one setting are needed")
    built = {spec: make_detector(spec) for spec in detectors}  # checks every path first
    say = progress or (lambda line: None)
    cache: dict = {}
    rows, traces, timings = [], {}, {}
    for name in settings:
        setting = SETTINGS[name]
        start = time.perf_counter()
        data = {
            split: _split_data(setting, split, n, sizes, seed, cache)
            for split, n in (
                ("train", sizes.train),
                ("validation", sizes.validation),
                ("test", sizes.test),
            )  # fmt: skip
        }
        timings[f"data_{name}"] = time.perf_counter() - start
        say(f"{name}: {sum(d.n_episodes for d in data.values())} episodes in "
            f"{timings[f'data_{name}']:.1f} s")  # fmt: skip
        if save_data and out is not None:
            (out / "data").mkdir(exist_ok=True)
            for split, d in data.items():
                d.save(out / "data" / f"{name}_{split}.npz")
        for spec in detectors:
            detector = built[spec] if len(settings) == 1 else make_detector(spec)
            label = getattr(detector, "name", spec)
            row: dict[str, Any] = {"detector": label, "setting": name, "spec": spec}
            if getattr(detector, "needs_state", False) and data["test"].q is None:
                row["skipped"] = "needs the measured full state, which this setting lacks"
                rows.append(row)
                continue
            start = time.perf_counter()
            fit = getattr(detector, "fit", None)
            if fit is not None:
                detector = fit(data["train"]) or detector
            trace = run_detector(detector, data["test"])
            row["summary"] = summarize(data["test"], trace, sizes.replications, seed)
            timings[f"{label}_{name}"] = time.perf_counter() - start
            say(f"{name}: {label} scored in {timings[f'{label}_{name}']:.1f} s")
            traces[(label, name)] = (data["test"], trace)
            rows.append(row)
    result = {
        "results": rows,
        "settings": {
            n: {
                "env": dict(SETTINGS[n].env),
                "description": SETTINGS[n].description,
                "test_ranges": SETTINGS[n].test_ranges.__dict__,
            }
            for n in settings
        },  # fmt: skip
        "sizes": sizes.__dict__,
        "seed": seed,
        "labels": list(L.LABELS),
        "classes": list(L.CLASS_NAMES),
        "timings": timings,
    }
    if out is not None:
        write_figures(rows, traces, out)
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


def leaderboard_markdown(result: Mapping[str, Any]) -> str:
    """The leaderboard table (detector x setting) with its 95 % intervals, as Markdown."""
    sizes = result["sizes"]
    lines = [
        f"**FDI leaderboard** (test split of {sizes['test']} episodes of {sizes['duration']:g} s "
        "per setting: a quarter each fault-free, actuator fault, sensor bias, contact; base "
        f"seed {result['seed']}). 95 % intervals: percentile bootstrap over episodes "
        f"({sizes['replications']} replications, stratified by event class). FA: false "
        "alarms; time to detect and isolate: medians (ms); F1 per class (actuator, sensor, "
        "contact); AUROC / AUPRC of the per-step scores.",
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
    return "\n".join(lines) + "\n"


def write_figures(rows: Sequence[Mapping[str, Any]], traces: Mapping, out: Path) -> list[str]:
    """``roc.png``, ``delays.png`` and ``confusion.png`` into ``out``; their names.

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
            data, trace = traces[(r["detector"], setting)]
            scores, positive, _ = step_scores(data, trace, 5)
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
    for ax, setting in zip(axes[0], settings, strict=True):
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
                name = L.CLASS_NAMES[c] if k == 0 else None
                ax.scatter(delays[sel], k + jitter[sel], marker=marker, s=14, alpha=0.7,
                           color=f"C{c - 1}", label=name)  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlim(left=DELAY_FLOOR_MS / 2)
        ax.set_yticks(range(len(detectors)), detectors, fontsize=7)
        ax.set(title=f"{setting}: time to detect", xlabel="delay after onset (ms)")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "delays.png", dpi=110)
    plt.close(fig)
    names.append("delays.png")
    # Class confusion matrices, detector x setting.
    fig, axes = plt.subplots(len(detectors), len(settings),
                             figsize=(3.2 * len(settings), 3.0 * len(detectors)),
                             squeeze=False)  # fmt: skip
    for i, detector in enumerate(detectors):
        for j, setting in enumerate(settings):
            ax = axes[i][j]
            row = next((r for r in scored if r["setting"] == setting
                        and r["detector"] == detector), None)  # fmt: skip
            if row is None:
                ax.axis("off")
                ax.set_title(f"{detector}\n{setting}: not scored", fontsize=8)
                continue
            m = np.asarray(row["summary"]["class_confusion"])
            ax.imshow(m, cmap="Blues")
            for (a, b), v in np.ndenumerate(m):
                ax.text(b, a, str(v), ha="center", va="center", fontsize=8,
                        color="white" if v > m.max() / 2 else "black")  # fmt: skip
            ticks = range(len(L.CLASS_NAMES))
            ax.set_xticks(ticks, L.CLASS_NAMES, fontsize=7, rotation=30)
            ax.set_yticks(ticks, L.CLASS_NAMES, fontsize=7)
            ax.set_title(f"{detector}\n{setting}", fontsize=8)
            ax.set_xlabel("isolated as", fontsize=7)
            ax.set_ylabel("true event", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "confusion.png", dpi=110)
    plt.close(fig)
    names.append("confusion.png")
    return names
