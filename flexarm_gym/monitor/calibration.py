"""Calibration of the residual monitor's thresholds under model error, and its evaluation.

With a perfect model the momentum residual of a fault-free episode stays at the integration
floor (about 1e-7 N m), so the paper's threshold of 0.01 N m never fires falsely. With
``model_error`` the plant differs from the monitor's nominal model, the residual picks up the
unexplained torque of the mismatch; with sensor noise (and the monitor on an observer's
estimates) it carries the noise too. The thresholds have to be chosen from data:

1. the calibration's episodes (PD + monitor closed loops, run side by side on the vector env
   in the agents layer by :func:`flexarm_gym.agents.experiments.calibration_study.residual_traces`)
   record per control step the peak |r_theta| over the step's sensor samples and sigma, the residual
   the monitor's parameter uncertainty explains, into :class:`ResidualTraces`; this module only
   takes them in;
2. :func:`calibrate_thresholds` picks per-joint thresholds from the per-episode maxima of
   fault-free traces so that at most a target fraction of episodes raise a false alarm: the
   constant threshold ``base_i``, or with ``scale`` the base of the state-dependent threshold
   ``base_i + scale * sigma_i(t)``;
   :func:`extreme_value_thresholds` instead extrapolates the maxima of fixed blocks of
   steps (a Gumbel tail) to an episode's whole exposure, where the calibration's episodes
   are too few, or observed too briefly, for the empirical quantile;
3. :func:`evaluate_traces` scores detection, false alarms, delay and the paper's isolation
   rule on faulty scenarios' traces; :func:`event_detections` scores every event, and
   :func:`event_table` counts them per scenario and event over repeated draws;
4. :func:`roc_curve` traces false-alarm rate against detection rate as the thresholds scale.

Steps inside the monitor's ``blanking`` window are recorded as NaN and ignored. Detection
times have the control period's resolution (the first step whose peak reaches the threshold;
the monitor itself reports the sample).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from flexarm_gym.monitor.residual import joints_raised
from flexarm_gym.scenario import Scenario
from flexarm_gym.validation import nonnegative_number, positive_number, positive_pair

__all__ = [
    "ResidualTraces",
    "calibrate_thresholds",
    "episode_maxima",
    "extreme_value_thresholds",
    "evaluate_traces",
    "event_detections",
    "event_table",
    "expected_isolation",
    "faulty_maxima_after_onset",
    "roc_curve",
]


class ResidualTraces(NamedTuple):
    """Recorded residuals of a batch of closed-loop episodes.

    Attributes:
        residual: Peak |r_theta| over each control step's sensor samples, (n_episodes, T, 2)
            (N m); NaN during the monitor's blanking window and after an episode that
            terminated early.
        time: Time of each step (s), (T,); step k ends at ``time[k]``.
        fault_torque: Delivered minus commanded torque during each step's last substep,
            (n_episodes, T, 2) (N m), the true u_F; NaN after termination.
        scenarios: The scenario of each episode.
        uncertainty: sigma per step (n_episodes, T, 2) (N m), the residual the monitor's
            parameter uncertainty explains, applied to the step; zeros without it.
    """

    residual: np.ndarray
    time: np.ndarray
    fault_torque: np.ndarray
    scenarios: list[Scenario]
    uncertainty: np.ndarray | None = None

    def excess(self, scale: float = 0.0) -> np.ndarray:
        """``residual - scale * uncertainty``: what the constant part of the threshold meets."""
        if scale == 0.0 or self.uncertainty is None:
            return self.residual
        return self.residual - scale * self.uncertainty


# ---------------------------------------------------------------------------------- calibration


def episode_maxima(residual: np.ndarray) -> np.ndarray:
    """Per-episode, per-joint maxima of traces (NaN samples, blanked or after termination, ignored).

    Args:
        residual: (n_episodes, T, 2) traces: |r| (``ResidualTraces.residual``) or the excess
            ``|r| - scale * sigma`` (``ResidualTraces.excess``), which can be negative.

    Returns:
        (n_episodes, 2) maxima (-inf for an episode with no sample).

    Raises:
        ValueError: If ``residual`` does not have shape (n, T, 2) with n, T >= 1.
    """
    arr = np.asarray(residual, dtype=float)
    if arr.ndim != 3 or arr.shape[2] != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"residual traces must have shape (n, T, 2), got {arr.shape}")
    finite = np.where(np.isnan(arr), -np.inf, arr)
    return finite.max(axis=1)


def calibrate_thresholds(
    fault_free_traces: np.ndarray | ResidualTraces,
    false_alarm_rate: float = 0.01,
    margin: float = 1.0,
    scale: float = 0.0,
) -> np.ndarray:
    """Per-joint thresholds with an episode false-alarm rate of at most the target.

    With ``scale`` > 0 (and traces with ``uncertainty``) they are the constant part ``base_i``
    of the state-dependent thresholds ``base_i + scale * sigma_i(t)``: everything below is the
    same with |r| replaced by the excess ``|r| - scale * sigma``. If no calibration episode
    reaches ``scale * sigma`` at all (the excess is negative throughout), sigma alone covers
    the fault-free residual and the base comes out as the smallest positive float: then the
    threshold is ``scale * sigma`` alone, which only a noise-free simulation can afford.

    An episode raises a false alarm when |r_1| or |r_2| reaches its threshold at some step.
    The rate ``alpha`` is split evenly between the joints (Bonferroni): each joint's threshold
    is set just above the empirical (1 - alpha/2) quantile of its per-episode maxima, i.e. at
    most ``floor(alpha/2 * n)`` of the n calibration episodes reach it, so by the union bound
    at most ``alpha * n`` episodes alarm on either joint (usually fewer: the joints' maxima
    are correlated). With fewer than ``2 / alpha`` episodes no exceedance is allowed and the
    threshold is just above the largest maximum. The guarantee holds on the calibration set;
    on fresh episodes the rate is only estimated (with n = 100 the maximum is roughly the
    99th percentile), hence the optional ``margin`` factor (> 1 to be safer).

    Args:
        fault_free_traces: (n, T, 2) |r| traces of fault-free episodes, or ResidualTraces.
        false_alarm_rate: Target episode-level false-alarm rate, in (0, 1).
        margin: Factor applied to the thresholds, > 0.
        scale: The factor on sigma of the state-dependent threshold (0: constant thresholds).

    Returns:
        (2,) thresholds (N m).

    Raises:
        ValueError: If an argument is invalid; the message names it and its value.
    """
    scale = nonnegative_number("scale", scale)
    if isinstance(fault_free_traces, ResidualTraces):
        fault_free_traces = fault_free_traces.excess(scale)
    elif scale != 0.0:
        raise ValueError("scale needs ResidualTraces (with their uncertainty), not an array")
    alpha = float(false_alarm_rate) if isinstance(false_alarm_rate, numbers.Real) else math.nan
    if isinstance(false_alarm_rate, (bool, np.bool_)) or not 0.0 < alpha < 1.0:
        raise ValueError(f"false_alarm_rate must be in (0, 1), got {false_alarm_rate!r}")
    margin = positive_number("margin", margin)
    maxima = episode_maxima(fault_free_traces)
    if not np.all(np.isfinite(maxima)):
        raise ValueError("fault-free traces must be finite (a diverged episode?)")
    n = maxima.shape[0]
    allowed = int(math.floor(alpha / 2.0 * n + 1e-9))
    ordered = np.sort(maxima, axis=0)[::-1]  # descending
    level = ordered[min(allowed, n - 1)]
    # Just above the (allowed+1)-th largest maximum: exactly `allowed` episodes (or fewer with
    # ties) reach it; the floor keeps a zero residual (or a negative excess) from giving a
    # threshold of zero or below.
    base = np.maximum(np.nextafter(level * (1.0 + 1e-12), np.inf), np.finfo(float).tiny)
    return base * margin


#: Euler-Mascheroni constant: the mean of a standard Gumbel variable.
_EULER_GAMMA = 0.5772156649015329


def extreme_value_thresholds(
    fault_free_traces: np.ndarray,
    false_alarm_rate: float,
    block_steps: int,
    exposure_steps: int,
) -> np.ndarray:
    """Per-joint thresholds from a Gumbel tail of block maxima, for an episode's exposure.

    :func:`calibrate_thresholds` sets a threshold at an empirical quantile of the episodes'
    maxima: with fewer than ``2 / alpha`` episodes that is just above the largest one, and
    its false-alarm rate on fresh episodes is only estimated (about ``1 / (n + 1)`` per
    episode), and lower still where the calibration's episodes were observed for less time
    than the episodes the monitor will run (faulty episodes observed until their onset).
    Here instead the fault-free steps are cut into blocks of ``block_steps`` consecutive
    observed steps, and each joint's block maxima are fitted by a Gumbel law (the limit law
    of maxima of light-tailed noise) by the method of moments: scale
    ``beta = s sqrt(6) / pi``, location ``mu = m - gamma beta`` (``m``, ``s`` their mean and
    standard deviation, ``gamma`` Euler's constant). If the blocks' maxima are independent
    and alike, the maximum over ``k = exposure_steps / block_steps`` blocks is Gumbel with
    location ``mu + beta ln k``, and the threshold it exceeds with probability ``alpha / 2``
    per joint (the Bonferroni split of :func:`calibrate_thresholds`) is
    ``mu + beta (ln k - ln(-ln(1 - alpha / 2)))``. Blocks of one trajectory's phases are
    not alike, which widens ``s`` and so errs on the safe side. The threshold is never
    below :func:`calibrate_thresholds`' on the same traces (with fewer than ``2 / alpha``
    episodes: just above the largest episode maximum, so no calibration episode alarms).

    Args:
        fault_free_traces: (n, T, 2) per-step excess (or |r|) of fault-free steps; NaN where
            a step was not observed (blanked, after an onset, after the episode's end).
        false_alarm_rate: Target episode false-alarm rate, in (0, 1).
        block_steps: Steps per block, >= 1 (blocks straddling a NaN are dropped).
        exposure_steps: Observed steps of the episode the rate is for (e.g. a whole episode
            after blanking), >= ``block_steps``.

    Returns:
        (2,) thresholds.

    Raises:
        ValueError: For a bad argument (named, with its value), fewer than 2 blocks, or an
            episode without an observed step.
    """
    arr = np.asarray(fault_free_traces, dtype=float)
    if arr.ndim != 3 or arr.shape[2] != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"residual traces must have shape (n, T, 2), got {arr.shape}")
    alpha = float(false_alarm_rate) if isinstance(false_alarm_rate, numbers.Real) else math.nan
    if isinstance(false_alarm_rate, (bool, np.bool_)) or not 0.0 < alpha < 1.0:
        raise ValueError(f"false_alarm_rate must be in (0, 1), got {false_alarm_rate!r}")
    for name, value in (("block_steps", block_steps), ("exposure_steps", exposure_steps)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if block_steps < 1:
        raise ValueError(f"block_steps must be a positive integer, got {block_steps!r}")
    if exposure_steps < block_steps:
        raise ValueError(
            f"exposure_steps must be at least block_steps={block_steps}, got {exposure_steps!r}"
        )
    n_blocks = arr.shape[1] // block_steps
    blocks = arr[:, : n_blocks * block_steps].reshape(arr.shape[0], n_blocks, block_steps, 2)
    observed = np.isfinite(blocks).all(axis=2).all(axis=2)
    maxima = blocks[observed].max(axis=1)  # (blocks, 2)
    if maxima.shape[0] < 2:
        raise ValueError(
            f"the traces hold {maxima.shape[0]} fully observed block(s) of {block_steps} "
            "steps; a Gumbel fit needs at least 2"
        )
    beta = maxima.std(axis=0, ddof=1) * math.sqrt(6.0) / math.pi
    mu = maxima.mean(axis=0) - _EULER_GAMMA * beta
    quantile = math.log(exposure_steps / block_steps) - math.log(-math.log1p(-alpha / 2.0))
    tail = mu + beta * quantile
    # Never below the empirical threshold (with few episodes: just above the largest
    # episode maximum), so the calibration's own episodes keep its guarantee.
    return np.maximum(tail, calibrate_thresholds(arr, alpha))


# ---------------------------------------------------------------------------------- evaluation


def _events(scenario: Scenario) -> list[tuple[float, str, int]]:
    """(start, kind, joint-or-link) of every event, sorted by start."""
    ev = [(f.start, "fault", f.joint) for f in scenario.faults]
    ev += [(c.start, "contact", c.link) for c in scenario.contacts]
    return sorted(ev)


def expected_isolation(scenario: Scenario) -> tuple[bool, bool] | None:
    """The joints whose residuals the paper's rule expects to fire on the first event.

    Motor-1 fault or link-1 contact: joint 1 only; motor-2 fault: joint 2 only; link-2
    contact: both. None for an empty scenario, or when several events share the first onset
    (the rule does not apply to simultaneous events).

    Args:
        scenario: The scenario.

    Returns:
        (joint 1 fires, joint 2 fires), or None.
    """
    ev = _events(scenario)
    if not ev or (len(ev) > 1 and ev[1][0] == ev[0][0]):
        return None
    joints = joints_raised(*ev[0][1:])
    return (1 in joints, 2 in joints)


def evaluate_traces(
    thresholds: Any, traces: ResidualTraces, scale: float = 0.0
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Score thresholds on recorded traces: constant, or ``thresholds + scale * sigma(t)``.

    Per episode, with t0 the first onset (None for a fault-free scenario):

    * ``false_alarm``: some |r_i| >= threshold_i at a step ending before t0 (any step for a
      fault-free scenario);
    * ``detected``: some |r_i| >= threshold_i at a step ending at or after t0; ``missed`` its
      negation (faulty scenarios only);
    * ``delay``: time of the first such step minus t0 (s), None if not detected;
    * ``isolation``: the joints crossing between t0 and the next distinct onset (or the end),
      compared with :func:`expected_isolation`; ``isolation_correct`` None when not
      applicable (not detected, or simultaneous first events).

    Args:
        thresholds: (2,) thresholds (N m), or one number for both joints.
        traces: From :func:`flexarm_gym.agents.experiments.calibration_study.residual_traces`.
        scale: The factor on sigma (0: constant thresholds).

    Returns:
        (per-episode dicts, summary dict with counts, rates, median/mean/max delay and
        isolation accuracy).

    Raises:
        ValueError: If the thresholds are invalid.
    """
    th = positive_pair("thresholds", thresholds)
    scale = nonnegative_number("scale", scale)
    excess = traces.excess(scale)
    time = np.asarray(traces.time, dtype=float)
    rows: list[dict[str, Any]] = []
    for i, scenario in enumerate(traces.scenarios):
        r = excess[i]
        cross = np.nan_to_num(r, nan=0.0) >= th  # (T, 2)
        ev = _events(scenario)
        row: dict[str, Any] = {"name": scenario.name, "faulty": bool(ev)}
        if not ev:
            row.update(false_alarm=bool(cross.any()), detected=None, missed=None, delay=None,
                       onset=None, isolation=None, isolation_expected=None,
                       isolation_correct=None)  # fmt: skip
            rows.append(row)
            continue
        t0 = ev[0][0]
        before = time < t0 - 1e-9
        after = ~before
        later = [s for s, _, _ in ev if s > t0]
        window = after & (time < later[0] - 1e-9) if later else after
        hits = np.flatnonzero(cross[after].any(axis=1))
        detected = hits.size > 0
        delay = float(time[after][hits[0]] - t0) if detected else None
        fired = tuple(bool(x) for x in cross[window].any(axis=0))
        expected = expected_isolation(scenario)
        correct = None if (expected is None or not detected) else fired == expected
        row.update(
            false_alarm=bool(cross[before].any()),
            detected=detected,
            missed=not detected,
            delay=delay,
            onset=t0,
            isolation=list(fired),
            isolation_expected=None if expected is None else list(expected),
            isolation_correct=correct,
        )
        rows.append(row)
    summary = _summary(rows, th)
    summary["scale"] = scale
    return rows, summary


def event_detections(
    thresholds: Any, traces: ResidualTraces, scale: float = 0.0
) -> list[list[dict[str, Any]]]:
    """Detection of every event of every episode, not just the first.

    An event is detected at the first step at or after its onset where a joint it acts on
    crosses: joint j for a motor-j fault, joint 1 for a link-1 contact, either joint for a
    link-2 contact (the paper's isolation rule). So the second fault of paper case 3 (motor 2
    at 10 s) counts only when r_2 crosses, whatever r_1 does for the first one.

    Args:
        thresholds: (2,) thresholds (N m), or one number for both joints.
        traces: From :func:`flexarm_gym.agents.experiments.calibration_study.residual_traces`.
        scale: The factor on sigma (0: constant thresholds).

    Returns:
        Per episode, per event in onset order: ``{"kind", "index", "onset", "detected",
        "delay"}`` (``index`` the joint or link; ``delay`` in s, None if not detected).
    """
    th = positive_pair("thresholds", thresholds)
    excess = traces.excess(nonnegative_number("scale", scale))
    time = np.asarray(traces.time, dtype=float)
    out = []
    for i, scenario in enumerate(traces.scenarios):
        cross = np.nan_to_num(excess[i], nan=-np.inf) >= th
        rows = []
        for onset, kind, index in _events(scenario):
            joints = [j - 1 for j in joints_raised(kind, index)]
            hits = np.flatnonzero((time >= onset - 1e-9) & cross[:, joints].any(axis=1))
            delay = float(time[hits[0]] - onset) if hits.size else None
            rows.append({"kind": kind, "index": index, "onset": onset,
                         "detected": hits.size > 0, "delay": delay})  # fmt: skip
        out.append(rows)
    return out


def _summary(rows: list[dict[str, Any]], th: np.ndarray) -> dict[str, Any]:
    faulty = [r for r in rows if r["faulty"]]
    delays = [r["delay"] for r in faulty if r["delay"] is not None]
    iso = [r["isolation_correct"] for r in faulty if r["isolation_correct"] is not None]
    n_ff = len(rows) - len(faulty)
    return {
        "thresholds": th.tolist(),
        "n_episodes": len(rows),
        "n_faulty": len(faulty),
        "n_fault_free": n_ff,
        "false_alarms": sum(r["false_alarm"] for r in rows),
        "false_alarm_rate": float(np.mean([r["false_alarm"] for r in rows])) if rows else None,
        "fault_free_false_alarm_rate": (
            float(np.mean([r["false_alarm"] for r in rows if not r["faulty"]])) if n_ff else None
        ),
        "missed": sum(r["missed"] for r in faulty),
        "missed_names": [r["name"] for r in faulty if r["missed"]],
        "detection_rate": float(np.mean([r["detected"] for r in faulty])) if faulty else None,
        "median_delay": float(np.median(delays)) if delays else None,
        "mean_delay": float(np.mean(delays)) if delays else None,
        "max_delay": float(np.max(delays)) if delays else None,
        "isolation_evaluated": len(iso),
        "isolation_accuracy": float(np.mean(iso)) if iso else None,
    }


def faulty_maxima_after_onset(traces: ResidualTraces, scale: float = 0.0) -> np.ndarray:
    """Per-episode, per-joint max excess ``|r| - scale * sigma`` from the first onset on.

    Args:
        traces: From :func:`flexarm_gym.agents.experiments.calibration_study.residual_traces`;
        fault-free
            episodes are skipped.
        scale: The factor on sigma (0: max |r|).

    Returns:
        (n_faulty, 2) maxima.
    """
    excess = traces.excess(nonnegative_number("scale", scale))
    out = []
    for i, scenario in enumerate(traces.scenarios):
        t0 = scenario.onset_time()
        if t0 is None:
            continue
        r = np.nan_to_num(excess[i], nan=-np.inf)[traces.time >= t0 - 1e-9]
        out.append(r.max(axis=0) if r.size else np.full(2, -np.inf))
    return np.array(out).reshape(-1, 2)


def roc_curve(
    fault_free_maxima: np.ndarray,
    faulty_maxima_after_onset: np.ndarray,
    thresholds_grid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Episode false-alarm rate and detection rate over a grid of thresholds.

    An episode alarms at thresholds (th_1, th_2) when its max |r_1| >= th_1 or its max
    |r_2| >= th_2. Both rates are non-increasing along a grid of growing thresholds, e.g.
    ``scales[:, None] * calibrated`` (joint-combined scale).

    Args:
        fault_free_maxima: (n_ff, 2) per-episode maxima of fault-free episodes.
        faulty_maxima_after_onset: (n_f, 2) per-episode maxima after the first onset.
        thresholds_grid: (K,) thresholds for both joints, or (K, 2) per-joint thresholds.

    Returns:
        (false_alarm_rate (K,), detection_rate (K,)).

    Raises:
        ValueError: If a shape is wrong or a threshold is not positive.
    """
    ff = np.asarray(fault_free_maxima, dtype=float)
    fa = np.asarray(faulty_maxima_after_onset, dtype=float)
    for name, arr in (("fault_free_maxima", ff), ("faulty_maxima_after_onset", fa)):
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 1:
            raise ValueError(f"{name} must have shape (n, 2) with n >= 1, got {arr.shape}")
    grid = np.asarray(thresholds_grid, dtype=float)
    if grid.ndim == 1:
        grid = np.repeat(grid[:, None], 2, axis=1)
    if grid.ndim != 2 or grid.shape[1] != 2 or grid.shape[0] < 1:
        raise ValueError(f"thresholds_grid must have shape (K,) or (K, 2), got {grid.shape}")
    if not np.all(np.isfinite(grid)) or np.any(grid <= 0.0):
        raise ValueError("thresholds_grid must hold positive finite thresholds")
    fa_rate = (ff[None, :, :] >= grid[:, None, :]).any(axis=2).mean(axis=1)
    det_rate = (fa[None, :, :] >= grid[:, None, :]).any(axis=2).mean(axis=1)
    return fa_rate, det_rate


def event_table(
    scenarios: Sequence[Scenario],
    events: Sequence[Sequence[dict[str, Any]]],
    rows: Sequence[dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Per scenario name and event: detections out of the episodes, delays, isolation.

    Episodes of the same scenario name (e.g. a paper case on several plant draws) are pooled.

    Args:
        scenarios: The scenario of each episode.
        events: :func:`event_detections` of the same episodes.
        rows: :func:`evaluate_traces` rows of the same episodes, to count the first events
            correctly isolated (None: not counted).

    Returns:
        One dict per (scenario name, event index), in order of first appearance: ``case``
        (the name), ``event`` (e.g. ``"fault 1 at 5 s"``), ``n`` (episodes), ``detected``
        (how many), ``median_delay`` and ``max_delay`` (s, None if none detected), and with
        ``rows`` for the first event ``isolated`` (how many correctly isolated).

    Raises:
        ValueError: If the lengths of ``scenarios``, ``events`` and ``rows`` differ.
    """
    if len(scenarios) != len(events) or (rows is not None and len(rows) != len(events)):
        raise ValueError(
            f"scenarios, events and rows must have one entry per episode, got {len(scenarios)}, "
            f"{len(events)} and {None if rows is None else len(rows)}"
        )
    table: dict[tuple[str, int], dict[str, Any]] = {}
    for i, (scenario, episode_events) in enumerate(zip(scenarios, events, strict=True)):
        for j, e in enumerate(episode_events):
            key = (scenario.name, j)
            row = table.setdefault(
                key,
                {"case": scenario.name, "event": f"{e['kind']} {e['index']} at {e['onset']:g} s",
                 "n": 0, "detected": 0, "delays": []},
            )  # fmt: skip
            row["n"] += 1
            if e["detected"]:
                row["detected"] += 1
                row["delays"].append(e["delay"])
            if j == 0 and rows is not None:
                row["isolated"] = row.get("isolated", 0) + bool(rows[i]["isolation_correct"])
    out = []
    for row in table.values():
        delays = row.pop("delays")
        row["median_delay"] = float(np.median(delays)) if delays else None
        row["max_delay"] = float(np.max(delays)) if delays else None
        out.append(row)
    return out
