"""The paper's four case studies (Gaz, Cristofaro, De Luca, Figs. 3-14): runs and their numbers.

Each case runs the paper's PD baseline (Kp = diag(3, 1), Kd = diag(1.5, 1) on the clamped
angles, eqs. (19)-(20)) on ``Flexarm-v0`` with the scenario ``paper_case_N``, wrapped in the
momentum-residual monitor (:class:`flexarm_gym.wrappers.ResidualMonitor`, gain Kr and
threshold r_th), from seed 0 until the episode is truncated, through
:func:`flexarm_gym.agents.experiments.rollout.run_episode` with a
:class:`flexarm_gym.agents.experiments.rollout.TraceRecorder`:

1. motor 1 loses 90 % of its effectiveness at t = 5 s;
2. motor 2 loses 90 % of its effectiveness at t = 5 s;
3. motor 1 delivers 80 % from t = 5 s, motor 2 delivers 80 % from t = 10 s;
4. F = (1, 1) N at o1 (end of link 1) during [10, 12) s and at o2e (forearm tip) during
   [25, 27) s.

:func:`run_case` gives a case's time series, :func:`summarize_case` its numbers (detection
times, isolation and diagnosis labels, how closely the residual tracks the true extra
torque, contact estimates); :func:`run_case_studies` runs several cases (in worker processes
with ``workers`` > 1) and returns both for each.

With ``identification``, the monitor also estimates each detected joint's fault online
(:mod:`flexarm_gym.monitor.identification`), and :func:`summarize_identification` says how soon the
effectiveness estimate came within :data:`EFFECTIVENESS_TOLERANCE` of the truth and the kind
was right, for good. ``sensing="noisy-observer"`` runs a case with the README's measured-output
study's sensing instead of the paper's (:data:`SENSING`).

The true extra joint torque (:func:`true_extra_torque`) is ``u_F = u_delivered - u_commanded``
plus the joint rows of the contacts' generalized force ``J^T F``: what the residual converges
to, rdot = Kr (u_F - r). (The paper writes its u_F with the opposite sign, commanded minus
actual.)
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.experiments.calibration_study import (
    NOISY_OBSERVER,
    NOISY_OBSERVER_THRESHOLDS,
)
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode, run_jobs
from flexarm_gym.agents.pd import PDController
from flexarm_gym.monitor.residual import joints_raised
from flexarm_gym.scenario import paper_case
from flexarm_gym.wrappers.residual_monitor import ResidualMonitor

__all__ = [
    "CASE_EVENTS",
    "CASE_TITLES",
    "EFFECTIVENESS_TOLERANCE",
    "ESTIMATE_KEYS",
    "SEED",
    "SENSING",
    "SETTLING_TIME",
    "CaseStudy",
    "case_events",
    "label_sequence",
    "run_case",
    "run_case_studies",
    "summarize_case",
    "summarize_identification",
    "true_extra_torque",
]

#: Short description of each case, used in the figure titles and the table.
CASE_TITLES = {
    1: "a fault on the first motor",
    2: "a fault on the second motor",
    3: "faults on both motors",
    4: "collisions on both links",
}

#: Short description of the events of each case, for the table.
CASE_EVENTS = {
    1: "motor 1 at 10 % from 5 s",
    2: "motor 2 at 10 % from 5 s",
    3: "motor 1 at 80 % from 5 s, motor 2 at 80 % from 10 s",
    4: "F = (1, 1) N at o1 10-12 s, at o2e 25-27 s",
}

#: Time after an onset excluded from the steady-state comparison of r with u_F (s).
SETTLING_TIME = 0.2

#: Seed of every case's reset.
SEED = 0

#: A case's sensing and the monitor that goes with it. ``"full"``: the paper's (full state,
#: noise-free, the exact model; gain 100, threshold 0.01). ``"noisy-observer"``: the README's
#: measured-output study (``flexarm-calibrate --preset noisy-observer``): 1e-3 rad noise on the
#: encoders and the tip sensor (1e-2 rad/s on the rate the PD reads), a plant drawn with 5 %
#: model error at each reset, the PD on the noisy outputs, the monitor on the slow-disturbance
#: EKF with Kr = 5, 1 s blanking and that study's calibrated thresholds base + 3 sigma(t).
SENSING: dict[str, dict[str, Any]] = {
    "full": {"env": {}, "monitor": {}, "gain": 100.0, "threshold": 0.01},
    "noisy-observer": {
        "env": {**NOISY_OBSERVER.env_kwargs(), "model_error": 0.05},
        "monitor": NOISY_OBSERVER.monitor_kwargs(),
        "gain": NOISY_OBSERVER.gain,
        "threshold": NOISY_OBSERVER_THRESHOLDS,
    },
}

#: What "the effectiveness estimate is right" means (the issue's 0.02).
EFFECTIVENESS_TOLERANCE = 0.02

#: The fault-estimate entries a case records with ``identification`` (each (T, 2)).
ESTIMATE_KEYS = ("kind", "effectiveness", "bias", "drift_rate", "confidence")

#: The info entries a case records at the reset and every step.
CASE_KEYS = (
    "time",
    "theta_c",
    "theta_c_ref",
    "y_tip",
    "u_commanded",
    "u_delivered",
    "residual",
    "residual_full",
    "tau_ext",
    "fault_active",
    "contact_active",
    "isolation",
    "diagnosis",
    "joint_detection_times",
    "threshold",
)


# --------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------


def run_case(
    number: int,
    duration: float = 30.0,
    gain: float | None = None,
    threshold: Any = None,
    identification: bool | dict[str, Any] | None = None,
    sensing: str = "full",
    seed: int = SEED,
) -> dict[str, np.ndarray]:
    """Run one case study with the paper's PD and the residual monitor, recording every step.

    Args:
        number: Case study, 1 to 4.
        duration: Episode length (s).
        gain: Residual gain Kr (1/s); None: the sensing's (100 for ``"full"``).
        threshold: Detection threshold r_th (N m), one or per joint; None: the sensing's.
        identification: The monitor's ``identification`` option (None: off).
        sensing: A key of :data:`SENSING`.
        seed: The reset's seed (with model error: the plant drawn).

    Returns:
        Time series, one row per env step, the reset included (row 0, t = 0): ``time`` (T,),
        ``theta_c`` and ``theta_c_ref`` (T, 2) rad, ``y_tip`` (T,) rad, ``u_commanded`` and
        ``u_delivered`` (T, 2) N m, ``residual`` (T, 2) and ``residual_full`` (T, 2+n),
        ``tau_ext`` (T, 2+n), ``fault_active`` and ``contact_active`` (T, 2) bool,
        ``isolation`` and ``diagnosis`` (T,) str, ``contact_position`` (T,) m (NaN when the
        monitor has no contact estimate), ``joint_detection_times`` (T, 2) s (the
        monitor's, at the sensor rate; not finite until detected) and ``threshold`` (T, 2)
        N m (the monitor's threshold in force: +inf while blanking, base + k sigma(t) with
        the uncertainty); with ``identification`` also ``estimate_<key>`` (T, 2) for each of
        :data:`ESTIMATE_KEYS`.

    Raises:
        ValueError: If ``number`` is not 1..4 or a parameter is invalid.
    """
    paper_case(number)  # validates the number
    if sensing not in SENSING:
        raise ValueError(f"sensing must be one of {sorted(SENSING)}, got {sensing!r}")
    setup = SENSING[sensing]
    monitor = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=f"paper_case_{number}", duration=duration, **setup["env"]),
        gain=setup["gain"] if gain is None else gain,
        threshold=setup["threshold"] if threshold is None else threshold,
        identification=identification,
        **setup["monitor"],
    )
    keys = (*CASE_KEYS, "contact_estimate")
    if monitor.settings.identification is not None:
        keys = (*keys, "fault_estimate")
    env = TraceRecorder(monitor, keys)
    try:
        episode = run_episode(env, PDController(env), [env], seed=seed)
    finally:
        env.close()
    series = episode.records[0]
    if "fault_estimate" in series:
        rows = series.pop("fault_estimate")
        for key in ESTIMATE_KEYS:
            series[f"estimate_{key}"] = np.stack([row[key] for row in rows])
    estimates = series.pop("contact_estimate")
    series["time"] = series["time"].astype(float)
    series["contact_position"] = np.array(
        [math.nan if e is None else e["position"] for e in estimates], dtype=float
    )
    series["isolation"] = series["isolation"].astype(str)
    series["diagnosis"] = series["diagnosis"].astype(str)
    return series


def true_extra_torque(series: dict[str, np.ndarray]) -> np.ndarray:
    """The extra joint torque the residual should converge to, (T, 2) N m.

    Args:
        series: Output of :func:`run_case`.

    Returns:
        ``u_delivered - u_commanded + tau_ext[:, :2]``.
    """
    return series["u_delivered"] - series["u_commanded"] + series["tau_ext"][:, :2]


def case_events(number: int, end_time: float = math.inf) -> list[dict[str, Any]]:
    """The events of a case that start before ``end_time``, with the joints they should raise.

    An actuator fault at joint j should raise r_j only; a contact on link 1, r_1 only; a
    contact on link 2, r_1 and r_2 (the paper's isolation rule).

    Args:
        number: Case study, 1 to 4.
        end_time: Events starting at or after this time (s) are left out.

    Returns:
        One dict per event: ``kind`` ("fault" or "contact"), ``joint`` or ``link``,
        ``start``, ``end`` (None: permanent), ``joints`` (list of joint numbers), and for
        contacts ``position`` (m) and ``force`` (N).
    """
    scenario = paper_case(number)
    events: list[dict[str, Any]] = []
    for f in scenario.faults:
        if f.start < end_time:
            events.append(
                {
                    "kind": "fault",
                    "joint": f.joint,
                    "start": f.start,
                    "end": f.end,
                    "joints": list(joints_raised("fault", f.joint)),
                }
            )
    for c in scenario.contacts:
        if c.start < end_time:
            events.append(
                {
                    "kind": "contact",
                    "link": c.link,
                    "position": c.position,
                    "start": c.start,
                    "end": c.end,
                    "force": [float(x) for x in c.force],
                    "joints": list(joints_raised("contact", c.link)),
                }
            )
    events.sort(key=lambda e: e["start"])
    return events


def _first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else None


def label_sequence(t: np.ndarray, labels: np.ndarray) -> list[dict[str, Any]]:
    """Distinct non-"none" labels in order of first appearance, with time first seen and total.

    Args:
        t: (T,) times (s); row i covers the step that ended at ``t[i]``.
        labels: (T,) labels.

    Returns:
        One dict per distinct label: ``label``, ``first_time`` and ``total_time`` (s).
    """
    dt = np.diff(t, prepend=t[0])  # time covered by each row (the step that ended there)
    out: list[dict[str, Any]] = []
    seen: set[str] = set()
    for i, label in enumerate(labels):
        label = str(label)
        if label != "none" and label not in seen:
            seen.add(label)
            out.append(
                {
                    "label": label,
                    "first_time": float(t[i]),
                    "total_time": float(np.sum(dt[labels == label])),
                }
            )
    return out


def _round(x: float | None, digits: int = 6) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)


def summarize_case(number: int, series: dict[str, np.ndarray], threshold: float) -> dict[str, Any]:
    """Numbers of one case: detection, isolation, diagnosis, residual tracking, contacts.

    Args:
        number: Case study, 1 to 4.
        series: Output of :func:`run_case` for that case.
        threshold: Detection threshold r_th (N m), used where the series has no
            ``threshold`` (the monitor's in force at each step).

    Returns:
        A JSON-serializable dict (None where a number does not exist):

        * ``events``: see :func:`case_events` (only those that started).
        * ``detection``: per joint (``"joint_1"``, ``"joint_2"``): ``time``, the first time
          |r_i| >= the threshold in force (s, step resolution: the series' ``threshold``
          when recorded, so never inside the monitor's blanking window, else
          ``threshold``); ``monitor_time``, the monitor's own
          (sensor resolution); ``onset``, the first onset of an event that should raise r_i;
          ``delay`` = time - onset; ``false_alarm``: detected before any such onset (or
          never expected).
        * ``first_detection``: ``time``, ``onset`` (first event of the case) and ``delay``.
        * ``isolation`` and ``diagnosis``: the distinct non-"none" labels in order of
          appearance, each with ``first_time`` and ``total_time`` (s).
        * ``tracking``: per event and affected joint, over [start + 0.2 s, end): ``max_true``
          = max |u_F,i|, ``max_error`` = max |r_i - u_F,i| (N m) and ``relative_error_percent``.
        * ``contacts``: per contact: ``peak_residual`` and ``peak_true`` (max |r_i| and
          |u_F,i| over the window, per joint, N m), ``position_true``, ``position_estimate``
          (median of the monitor's estimates over the window, m) and ``estimate_coverage``
          (fraction of the window with an estimate).
    """
    t = series["time"]
    r = series["residual"]
    u_f = true_extra_torque(series)
    end_time = float(t[-1])
    events = case_events(number, end_time)

    # The monitor's own rule: |r| against the threshold in force at each step (+inf while it
    # is blanked, time-varying with the uncertainty), not a constant one: a constant threshold
    # reads the observer's start-up transient inside the blanking window as a false alarm.
    in_force = series.get("threshold", threshold)
    exceeds = np.abs(r) >= in_force
    detection: dict[str, Any] = {}
    for i in range(2):
        det = _first_time(t, exceeds[:, i])
        onsets = [e["start"] for e in events if i + 1 in e["joints"]]
        onset = min(onsets) if onsets else None
        monitor = None
        if "joint_detection_times" in series:
            monitor = float(series["joint_detection_times"][-1, i])
        detection[f"joint_{i + 1}"] = {
            "time": _round(det),
            "monitor_time": _round(monitor),
            "onset": onset,
            "delay": _round(det - onset) if det is not None and onset is not None else None,
            "false_alarm": det is not None and (onset is None or det < onset),
        }
    first_det = _first_time(t, exceeds.any(axis=1))
    first_onset = events[0]["start"] if events else None
    first_detection = {
        "time": _round(first_det),
        "onset": first_onset,
        "delay": _round(first_det - first_onset)
        if first_det is not None and first_onset is not None
        else None,
    }

    tracking: list[dict[str, Any]] = []
    contacts: list[dict[str, Any]] = []
    for k, event in enumerate(events):
        end = end_time if event["end"] is None else min(event["end"], end_time)
        steady = (t >= event["start"] + SETTLING_TIME) & (t < end)
        for j in event["joints"]:
            i = j - 1
            if not steady.any():
                continue
            max_true = float(np.max(np.abs(u_f[steady, i])))
            max_error = float(np.max(np.abs(r[steady, i] - u_f[steady, i])))
            tracking.append(
                {
                    "event": k,
                    "kind": event["kind"],
                    "joint": j,
                    "window": [event["start"] + SETTLING_TIME, end],
                    "max_true": _round(max_true),
                    "max_error": _round(max_error),
                    "relative_error_percent": _round(100.0 * max_error / max_true, 3)
                    if max_true > 0
                    else None,
                }
            )
        if event["kind"] == "contact":
            # Rows whose step ended inside the window, plus the filter's tail up to one step.
            window = (t > event["start"]) & (t <= end)
            positions = series["contact_position"][window]
            estimated = positions[np.isfinite(positions)]
            contacts.append(
                {
                    "event": k,
                    "link": event["link"],
                    "window": [event["start"], end],
                    "peak_residual": [
                        _round(float(np.max(np.abs(r[window, i])))) for i in range(2)
                    ],
                    "peak_true": [_round(float(np.max(np.abs(u_f[window, i])))) for i in range(2)],
                    "position_true": event["position"],
                    "position_estimate": _round(float(np.median(estimated)), 4)
                    if estimated.size
                    else None,
                    "estimate_coverage": _round(estimated.size / max(1, positions.size), 4),
                    "diagnosis": label_sequence(t[window], series["diagnosis"][window]),
                }
            )

    return {
        "case": number,
        "title": CASE_TITLES[number],
        "events_text": CASE_EVENTS[number],
        "end_time": end_time,
        "threshold": threshold,
        "events": events,
        "detection": detection,
        "first_detection": first_detection,
        "isolation": label_sequence(t, series["isolation"]),
        "diagnosis": label_sequence(t, series["diagnosis"]),
        "tracking": tracking,
        "contacts": contacts,
    }


def _settled_from(t: np.ndarray, good: np.ndarray, since: float) -> float | None:
    """The first time from ``since`` on after which ``good`` holds on every row, or None."""
    rows = t >= since
    if not rows.any():
        return None
    tt, ok = t[rows], good[rows]
    if ok[-1] == 0:
        return None
    bad = np.flatnonzero(~ok)
    return float(tt[0]) if bad.size == 0 else float(tt[bad[-1] + 1])


def summarize_identification(
    number: int, series: dict[str, np.ndarray], settle_limit: float = 0.5
) -> list[dict[str, Any]]:
    """How the fault estimate of each actuator fault of a case converged.

    Args:
        number: Case study, 1 to 4.
        series: Output of :func:`run_case` with ``identification``.
        settle_limit: The time after detection the estimate has to be right by (s).

    Returns:
        One JSON-serializable dict per actuator fault that started: ``joint``, ``start``,
        ``kind_true``, ``effectiveness_true``, ``detection`` (the monitor's joint detection
        time, s, None if never), ``effectiveness_time`` (the first time from the detection on
        after which |e - e_true| <= :data:`EFFECTIVENESS_TOLERANCE` held on every step while
        the fault lasted, None if never), ``kind_time`` (the same for the kind),
        ``effectiveness_delay`` and ``kind_delay`` (from the detection, s),
        ``max_error_after`` and ``median_error_after`` (of |e - e_true| from ``settle_limit``
        after the detection on), ``fraction_within`` and ``kind_fraction`` (of those steps,
        the fraction with |e - e_true| <= the tolerance, with the right kind),
        ``final_effectiveness``, ``final_kind`` and ``met`` (both delays <= ``settle_limit``).
    """
    t = series["time"]
    end_time = float(t[-1])
    out: list[dict[str, Any]] = []
    for fault in paper_case(number).faults:
        if fault.start >= end_time or fault.kind != "effectiveness":
            continue
        i = fault.joint - 1
        end = end_time if fault.end is None else min(fault.end, end_time)
        during = t <= end
        det = float(series["joint_detection_times"][-1, i])
        e = series["estimate_effectiveness"][during, i]
        kind = series["estimate_kind"][during, i]
        td = t[during]
        row: dict[str, Any] = {
            "joint": fault.joint,
            "start": fault.start,
            "kind_true": fault.kind,
            "effectiveness_true": fault.effectiveness,
            "detection": _round(det),
        }
        e_time = k_time = max_after = median_after = within = kind_fraction = None
        if math.isfinite(det):
            error = np.abs(e - fault.effectiveness)
            e_time = _settled_from(td, error <= EFFECTIVENESS_TOLERANCE, det)
            k_time = _settled_from(td, kind == fault.kind, det)
            after = td >= det + settle_limit
            if after.any():
                max_after = float(np.max(error[after]))
                median_after = float(np.median(error[after]))
                within = float(np.mean(error[after] <= EFFECTIVENESS_TOLERANCE))
                kind_fraction = float(np.mean(kind[after] == fault.kind))
        row.update(
            {
                "effectiveness_time": _round(e_time),
                "kind_time": _round(k_time),
                "effectiveness_delay": _round(e_time - det) if e_time is not None else None,
                "kind_delay": _round(k_time - det) if k_time is not None else None,
                "max_error_after": _round(max_after),
                "median_error_after": _round(median_after),
                "fraction_within": _round(within, 4),
                "kind_fraction": _round(kind_fraction, 4),
                "final_effectiveness": _round(float(e[-1])),
                "final_kind": str(kind[-1]),
            }
        )
        row["met"] = bool(
            row["effectiveness_delay"] is not None
            and row["kind_delay"] is not None
            and row["effectiveness_delay"] <= settle_limit
            and row["kind_delay"] <= settle_limit
        )
        out.append(row)
    return out


# --------------------------------------------------------------------------------------------
# Several cases
# --------------------------------------------------------------------------------------------


class CaseStudy(NamedTuple):
    """One case of :func:`run_case_studies`.

    Attributes:
        number: The case, 1 to 4.
        series: :func:`run_case`'s time series.
        summary: :func:`summarize_case`'s numbers; with identification also
            ``"identification"``, :func:`summarize_identification`'s rows.
        wall_time: Seconds to run and summarize it (in its worker).
        seed: The reset's seed.
    """

    number: int
    series: dict[str, np.ndarray]
    summary: dict[str, Any]
    wall_time: float
    seed: int = SEED


@dataclass(frozen=True)
class CaseJob:
    """A picklable description of one case to run (see :func:`run_case`)."""

    number: int
    duration: float
    gain: float | None
    threshold: Any
    identification: bool | dict[str, Any] | None = None
    sensing: str = "full"
    seed: int = SEED


def run_case_job(job: CaseJob) -> CaseStudy:
    """Worker entry: run one case and summarize it."""
    start = time.perf_counter()
    series = run_case(
        job.number, duration=job.duration, gain=job.gain, threshold=job.threshold,
        identification=job.identification, sensing=job.sensing, seed=job.seed,
    )  # fmt: skip
    threshold = SENSING[job.sensing]["threshold"] if job.threshold is None else job.threshold
    summary = summarize_case(job.number, series, threshold)
    if "estimate_effectiveness" in series:
        summary["identification"] = summarize_identification(job.number, series)
    return CaseStudy(job.number, series, summary, time.perf_counter() - start, job.seed)


def run_case_studies(
    numbers: Sequence[int] = (1, 2, 3, 4),
    duration: float = 30.0,
    gain: float | None = None,
    threshold: Any = None,
    workers: int = 1,
    identification: bool | dict[str, Any] | None = None,
    sensing: str = "full",
    seeds: Sequence[int] = (SEED,),
) -> list[CaseStudy]:
    """Run and summarize several case studies.

    Args:
        numbers: The cases, each 1 to 4.
        duration: Episode length (s).
        gain: Residual gain Kr (1/s); None: the sensing's.
        threshold: Detection threshold r_th (N m), one or per joint; None: the sensing's.
        workers: Worker processes (1: in this process).
        identification: The monitor's ``identification`` option (None: off).
        sensing: A key of :data:`SENSING`.
        seeds: The resets' seeds: each case runs once per seed (with model error, a plant
            drawn per seed).

    Returns:
        One :class:`CaseStudy` per number and seed, in the order given (seeds inner).

    Raises:
        ValueError: If a number is not 1..4 or a parameter is invalid.
    """
    for number in numbers:
        paper_case(number)  # validates each number before anything runs
    if sensing not in SENSING:
        raise ValueError(f"sensing must be one of {sorted(SENSING)}, got {sensing!r}")
    jobs = [
        CaseJob(
            int(n),
            float(duration),
            None if gain is None else float(gain),
            threshold,
            identification,
            sensing,
            int(seed),
        )  # fmt: skip
        for n in numbers
        for seed in seeds
    ]
    return run_jobs(run_case_job, jobs, workers)
