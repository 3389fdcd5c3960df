"""The benchmark's scoring protocol: DXC-style event scores and threshold-free rankings.

Everything here is computed from a data set's ground truth (:class:`flexarm_gym.fdi.data.
LabelledData`: each episode's first event, its label and onset, the per-step labels) and a
detector's answers (:class:`flexarm_gym.fdi.data.DetectorTrace`). Per episode
(:func:`episode_outcomes`), with ``first`` the earliest alarm time of the episode:

* **false alarm**: ``first`` before the onset (any alarm of a fault-free episode);
* **detected**: a faulty episode with ``first >= onset``; **time to detect** ``first - onset``;
  **missed**: a faulty episode without an alarm. An event preceded by a false alarm is
  neither detected nor missed (``preempted``), so the detection rate counts it as not
  detected;
* **isolation**: the first label other than none the detector gives at or after its first
  alarm (none if it never names one); **time to isolate**: from the onset to the first step
  at or after it whose label is the event's (the alarm time at the alarm's own step).

Summaries (:func:`summarize`): the false-alarm rate per episode (false-alarm episodes over
all episodes) and per hour (false alarms per hour of fault-free operation: every episode's
time before its onset), the detection and missed rates over the faulty episodes, the median
times, the confusion matrix of labels (rows: truth, columns: isolation; none for a missed
event) and of the classes ``none, actuator, sensor, contact``, each class's F1 from it (a
link-1 contact isolated as ``actuator_1`` counted as right, the one label pair no residual
tells apart: :data:`flexarm_gym.fdi.labels.SHARED_LABELS`; ``f1_strict`` without it), and
the AUROC and AUPRC (average precision) of the per-step scores: positives are the steps at
whose end the first event's label holds, negatives the steps before every onset (and of the
fault-free episodes); steps after an event ended are left out. 95 % intervals are
percentiles of a bootstrap over episodes (scenarios), stratified by event class.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from flexarm_gym.fdi import labels as L

__all__ = [
    "EpisodeOutcomes",
    "average_precision",
    "bootstrap_interval",
    "bootstrap_rows",
    "confusion_matrix",
    "episode_outcomes",
    "f1_scores",
    "roc_auc",
    "roc_curve",
    "shared_class",
    "step_scores",
    "summarize",
]

#: The classes the F1 scores are reported for (:data:`flexarm_gym.fdi.labels.CLASS_NAMES`).
F1_CLASSES = ("actuator", "sensor", "contact")


class EpisodeOutcomes(NamedTuple):
    """Per-episode outcomes of a detector on a data set (E entries each).

    Attributes:
        true_label: The first event's label (0: fault-free).
        onset: Its onset (s; inf: fault-free).
        first_alarm: The earliest alarm time (s; inf: none).
        false_alarm: Whether ``first_alarm`` is before the onset.
        detected: A faulty episode whose first alarm is at or after the onset.
        missed: A faulty episode with no alarm.
        delay: ``first_alarm - onset`` where detected, else NaN (s).
        isolation: The detector's isolation label (0: none).
        isolation_delay: From the onset to the first right label at or after it (s; NaN:
            never right).
        fault_free_time: Time observed before the onset (s; the whole episode if none).
    """

    true_label: np.ndarray
    onset: np.ndarray
    first_alarm: np.ndarray
    false_alarm: np.ndarray
    detected: np.ndarray
    missed: np.ndarray
    delay: np.ndarray
    isolation: np.ndarray
    isolation_delay: np.ndarray
    fault_free_time: np.ndarray


def episode_outcomes(data: Any, trace: Any) -> EpisodeOutcomes:
    """The per-episode outcomes (module docstring) of ``trace`` on ``data``."""
    alarm = np.asarray(trace.alarm, dtype=bool)
    label = np.asarray(trace.label, dtype=np.int64)
    alarm_time = np.where(alarm, trace.alarm_time, np.inf)
    t = np.asarray(data.t, dtype=float)
    e = alarm.shape[0]
    onset = np.asarray(data.onset, dtype=float)
    true = np.asarray(data.event_label, dtype=np.int64)
    faulty = true > 0
    first = alarm_time.min(axis=1)
    false_alarm = first < onset
    detected = faulty & ~false_alarm & np.isfinite(first)
    missed = faulty & ~np.isfinite(first)
    delay = np.full(e, np.nan)
    delay[detected] = first[detected] - onset[detected]
    isolation = np.zeros(e, dtype=np.int64)
    isolation_delay = np.full(e, np.nan)
    for i in range(e):
        if not np.isfinite(first[i]):
            continue
        after = np.flatnonzero((t[i] >= first[i]) & (label[i] != L.NONE))
        # The alarm's own step counts from the alarm time (it may fall inside the step).
        first_step = int(np.argmax(alarm[i]))
        if label[i, first_step] != L.NONE:
            after = np.union1d(after, [first_step])
        if len(after):
            isolation[i] = label[i, after[0]]
        if faulty[i]:
            right = np.flatnonzero((t[i] >= onset[i]) & (label[i] == true[i]) & alarm[i])
            if len(right):
                j = right[0]
                at = max(float(trace.alarm_time[i, j]), onset[i]) if j == first_step else t[i, j]
                isolation_delay[i] = at - onset[i]
    duration = np.asarray(data.length) * data.samples_per_step * float(data.meta["sim_dt"])
    fault_free_time = np.minimum(onset, duration)
    return EpisodeOutcomes(true, onset, first, false_alarm, detected, missed, delay, isolation,
                           isolation_delay, fault_free_time)  # fmt: skip


def confusion_matrix(true: np.ndarray, predicted: np.ndarray, n: int) -> np.ndarray:
    """Counts (n, n): rows the true codes 0..n-1, columns the predicted ones."""
    out = np.zeros((n, n), dtype=np.int64)
    np.add.at(out, (np.asarray(true, dtype=np.int64), np.asarray(predicted, dtype=np.int64)), 1)
    return out


def f1_scores(confusion: np.ndarray) -> np.ndarray:
    """Each class's F1 = 2 TP / (2 TP + FP + FN) from a confusion matrix (NaN: no support)."""
    c = np.asarray(confusion, dtype=float)
    tp = np.diag(c)
    fp = c.sum(axis=0) - tp
    fn = c.sum(axis=1) - tp
    denominator = 2 * tp + fp + fn
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, 2 * tp / denominator, np.nan)


def _ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n of ``values``, ties given their average rank."""
    order = np.argsort(values, kind="mergesort")
    sorted_values = values[order]
    boundaries = np.flatnonzero(np.diff(sorted_values)) + 1
    starts = np.r_[0, boundaries]
    ends = np.r_[boundaries, len(values)]
    average = (starts + ends + 1) / 2.0  # mean of the ranks starts+1 .. ends
    ranks = np.empty(len(values))
    ranks[order] = np.repeat(average, ends - starts)
    return ranks


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """The area under the ROC curve (Mann-Whitney: ties count one half); NaN if one class.

    Args:
        scores: (n,) higher = more anomalous.
        positive: (n,) bool.
    """
    scores = np.asarray(scores, dtype=float)
    positive = np.asarray(positive, dtype=bool)
    n_pos = int(positive.sum())
    n_neg = len(positive) - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = _ranks(scores)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def _counts_by_threshold(scores: np.ndarray, positive: np.ndarray) -> tuple[np.ndarray, ...]:
    """True and false positives at each distinct score taken as the threshold (descending)."""
    order = np.argsort(-scores, kind="mergesort")
    s = scores[order]
    p = positive[order]
    last_of_value = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1]
    tp = np.cumsum(p)[last_of_value]
    fp = np.cumsum(~p)[last_of_value]
    return tp, fp, s[last_of_value]


def roc_curve(scores: np.ndarray, positive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ROC curve's (false-positive rate, true-positive rate) points, from (0, 0)."""
    scores = np.asarray(scores, dtype=float)
    positive = np.asarray(positive, dtype=bool)
    tp, fp, _ = _counts_by_threshold(scores, positive)
    n_pos, n_neg = max(int(positive.sum()), 1), max(int((~positive).sum()), 1)
    return np.r_[0.0, fp / n_neg], np.r_[0.0, tp / n_pos]


def average_precision(scores: np.ndarray, positive: np.ndarray) -> float:
    """AUPRC as average precision: sum over thresholds of (R_k - R_k-1) P_k; NaN if no positive.

    The step-wise area (no interpolation), as scikit-learn's ``average_precision_score``.
    """
    scores = np.asarray(scores, dtype=float)
    positive = np.asarray(positive, dtype=bool)
    n_pos = int(positive.sum())
    if n_pos == 0:
        return float("nan")
    tp, fp, _ = _counts_by_threshold(scores, positive)
    precision = tp / (tp + fp)
    recall = tp / n_pos
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def bootstrap_rows(strata: np.ndarray, replications: int, seed: int) -> list[np.ndarray]:
    """Bootstrap resamples of episode indices, each stratum resampled within itself.

    Args:
        strata: (E,) each episode's stratum.
        replications: How many resamples.
        seed: The generator's seed.
    """
    rng = np.random.default_rng(seed)
    groups = [np.flatnonzero(strata == s) for s in np.unique(strata)]
    return [
        np.concatenate([g[rng.integers(0, len(g), len(g))] for g in groups])
        for _ in range(replications)
    ]


def _percentiles(values: Any, level: float = 0.95) -> list[float]:
    """The central ``level`` interval of the finite ``values`` ([NaN, NaN] if none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return [float("nan"), float("nan")]
    alpha = (1.0 - level) / 2.0
    return [float(x) for x in np.quantile(v, [alpha, 1.0 - alpha])]


def bootstrap_interval(
    statistic: Any,
    strata: np.ndarray,
    replications: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
    """The percentile bootstrap interval of ``statistic(rows)`` over resampled episodes.

    Args:
        statistic: A function of an index array of episodes, returning a float (NaN allowed).
        strata: (E,) each episode's stratum: episodes are resampled within their stratum.
        replications: Bootstrap replications.
        seed: The generator's seed.
        level: The interval's coverage.

    Returns:
        (low, high); NaN where every replication is NaN.
    """
    values = [statistic(rows) for rows in bootstrap_rows(strata, replications, seed)]
    low, high = _percentiles(values, level)
    return low, high


def step_scores(data: Any, trace: Any, stride: int) -> tuple[np.ndarray, ...]:
    """The ranked steps (every ``stride``-th): their scores, positive flags and episodes.

    Positives: the steps at whose end the first event's label holds; negatives: the steps
    before the onset; the others (after an event ended) are left out.
    """
    labels = data.labels[:, ::stride]
    t = data.t[:, ::stride]
    score = np.asarray(trace.score)[:, ::stride]
    valid = np.arange(data.n_steps)[::stride][None, :] < np.asarray(data.length)[:, None]
    positive = labels > 0
    negative = t < np.asarray(data.onset)[:, None]
    keep = valid & (positive | negative)
    episode = np.broadcast_to(np.arange(data.n_episodes)[:, None], keep.shape)
    return score[keep], positive[keep], episode[keep]


def shared_class(
    true: np.ndarray, predicted: np.ndarray, predicted_class: np.ndarray
) -> np.ndarray:
    """``predicted_class`` with the label pairs no residual tells apart read as right.

    Where the true label is the event of a :data:`~flexarm_gym.fdi.labels.SHARED_LABELS`
    pair and the prediction its shared label, the class is the true label's.

    Args:
        true: (E,) the events' labels.
        predicted: (E,) the isolation labels scored.
        predicted_class: (E,) their classes.
    """
    out = np.array(predicted_class, dtype=np.int64, copy=True)
    for event, shared in L.SHARED_LABELS:
        out[(true == event) & (predicted == shared)] = L.LABEL_CLASSES[event]
    return out


def _median(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return float(np.median(values)) if len(values) else float("nan")


def summarize(
    data: Any,
    trace: Any,
    replications: int = 1000,
    seed: int = 0,
    score_stride: int = 5,
) -> dict[str, Any]:
    """Every score of the protocol (module docstring) with 95 % bootstrap intervals.

    Args:
        data: The labelled data.
        trace: The detector's answers on it.
        replications: Bootstrap replications over episodes (0: no intervals).
        seed: The bootstrap's seed.
        score_stride: Rank every this-many-th step's score (their correlation makes more
            steps add little, and the rankings' cost grows with them).

    Returns:
        A JSON-ready dict: counts, rates, times (s), ``confusion`` (labels) and
        ``class_confusion`` (lists of lists), ``f1`` per class, ``auroc``, ``auprc``, and
        ``intervals`` (``[low, high]`` per rate and time).
    """
    out = episode_outcomes(data, trace)
    faulty = out.true_label > 0
    n_faulty = int(faulty.sum())
    hours = out.fault_free_time.sum() / 3600.0
    true_class = L.label_class(out.true_label)
    predicted_class = L.label_class(out.isolation)
    # The isolation of an event the detector did not detect is none (a false alarm's label
    # before a faulty episode's onset is not its isolation).
    predicted = np.where(faulty & ~out.detected, L.NONE, out.isolation)
    strict_class = np.where(faulty & ~out.detected, 0, predicted_class)
    predicted_class = shared_class(out.true_label, predicted, strict_class)
    confusion = confusion_matrix(out.true_label, predicted, len(L.LABELS))
    class_confusion = confusion_matrix(true_class, predicted_class, len(L.CLASS_NAMES))
    f1 = f1_scores(class_confusion)
    f1_strict = f1_scores(confusion_matrix(true_class, strict_class, len(L.CLASS_NAMES)))
    scores, positive, episode = step_scores(data, trace, score_stride)

    def rates(rows: np.ndarray) -> dict[str, float]:
        f = faulty[rows]
        fa = out.false_alarm[rows]
        n_f = f.sum()
        cc = confusion_matrix(true_class[rows], predicted_class[rows], len(L.CLASS_NAMES))
        f1_rows = f1_scores(cc)
        return {
            "false_alarm_rate": float(fa.mean()),
            "false_alarms_per_hour": float(
                fa.sum() / max(out.fault_free_time[rows].sum(), 1e-12) * 3600.0
            ),  # fmt: skip
            "detection_rate": float(out.detected[rows].sum() / n_f) if n_f else float("nan"),
            "missed_rate": float(out.missed[rows].sum() / n_f) if n_f else float("nan"),
            "median_time_to_detect": _median(out.delay[rows]),
            "median_time_to_isolate": _median(out.isolation_delay[rows]),
            **{f"f1_{name}": float(f1_rows[L.CLASS_NAMES.index(name)]) for name in F1_CLASSES},
        }

    summary: dict[str, Any] = {
        "episodes": int(len(faulty)),
        "faulty_episodes": n_faulty,
        "false_alarms": int(out.false_alarm.sum()),
        "fault_free_hours": float(hours),
        "detected": int(out.detected.sum()),
        "missed": int(out.missed.sum()),
        "preempted": int((faulty & out.false_alarm).sum()),
        **rates(np.arange(len(faulty))),
        "auroc": roc_auc(scores, positive),
        "auprc": average_precision(scores, positive),
        "f1": {name: float(f1[L.CLASS_NAMES.index(name)]) for name in F1_CLASSES},
        "f1_strict": {name: float(f1_strict[L.CLASS_NAMES.index(name)]) for name in F1_CLASSES},
        "confusion": confusion.tolist(),
        "class_confusion": class_confusion.tolist(),
        "delays": [float(d) for d in out.delay[np.isfinite(out.delay)]],
        "delay_labels": [int(x) for x in out.true_label[np.isfinite(out.delay)]],
    }
    if replications > 0:
        samples = bootstrap_rows(true_class, replications, seed)
        draws = [rates(rows) for rows in samples]
        intervals = {k: _percentiles([d[k] for d in draws]) for k in draws[0]}
        by_episode = [np.flatnonzero(episode == i) for i in range(len(faulty))]
        # The rankings sort every scored step: a fifth of the replications.
        ranked = samples[: max(1, replications // 5)]
        for which, fn in (("auroc", roc_auc), ("auprc", average_precision)):
            values = []
            for rows in ranked:
                idx = np.concatenate([by_episode[i] for i in rows])
                values.append(fn(scores[idx], positive[idx]))
            intervals[which] = _percentiles(values)
        summary["intervals"] = intervals
    return summary
