"""Reproduce the four case studies of Gaz, Cristofaro, De Luca (Figs. 3-14 and their numbers).

Each case runs the paper's PD baseline (Kp = diag(3, 1), Kd = diag(1.5, 1) on the clamped
angles, eqs. (19)-(20)) on ``Flexarm-v0`` with the scenario ``paper_case_N``, wrapped in the
momentum-residual monitor (:class:`flexarm_gym.wrappers.residual_monitor.ResidualMonitor`, gain
Kr and threshold r_th), from seed 0 until the episode is truncated:

1. motor 1 loses 90 % of its effectiveness at t = 5 s;
2. motor 2 loses 90 % of its effectiveness at t = 5 s;
3. motor 1 delivers 80 % from t = 5 s, motor 2 delivers 80 % from t = 10 s;
4. F = (1, 1) N at o1 (end of link 1) during [10, 12) s and at o2e (forearm tip) during
   [25, 27) s.

For every case it writes, in ``--out``, ``caseN_outputs.png`` (theta_c and y_tip),
``caseN_torques.png`` (commanded vs delivered torque) and ``caseN_residuals.png`` (r against
the threshold and the true extra joint torque), and for all cases together
``case_studies.md`` and ``case_studies.json`` (detection times, isolation and diagnosis
labels, how closely the residual tracks the true extra torque, contact estimates).

The true extra joint torque is ``u_F = u_delivered - u_commanded`` plus the joint rows of the
contacts' generalized force ``J^T F``: what the residual converges to, rdot = Kr (u_F - r).
(The paper writes its u_F with the opposite sign, commanded minus actual.)

Usage::

    python scripts/case_studies.py [--out results/case_studies] [--cases 1 2 3 4]
        [--duration 30] [--gain 100] [--threshold 0.01] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.pd import PDController
from flexarm_gym.residual import joints_raised
from flexarm_gym.scenario import paper_case
from flexarm_gym.wrappers.residual_monitor import ResidualMonitor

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

#: Sampling period of the series drawn in the figures (s).
PLOT_PERIOD = 0.01

SEED = 0


# --------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------


def run_case(
    number: int, duration: float = 30.0, gain: float = 100.0, threshold: float = 0.01
) -> dict[str, np.ndarray]:
    """Run one case study with the paper's PD and the residual monitor, recording every step.

    Args:
        number: Case study, 1 to 4.
        duration: Episode length (s).
        gain: Residual gain Kr (1/s).
        threshold: Detection threshold r_th (N m).

    Returns:
        Time series, one row per env step, the reset included (row 0, t = 0): ``time`` (T,),
        ``theta_c`` and ``theta_c_ref`` (T, 2) rad, ``y_tip`` (T,) rad, ``u_commanded`` and
        ``u_delivered`` (T, 2) N m, ``residual`` (T, 2) and ``residual_full`` (T, 2+n),
        ``tau_ext`` (T, 2+n), ``fault_active`` and ``contact_active`` (T, 2) bool,
        ``isolation`` and ``diagnosis`` (T,) str, ``contact_position`` (T,) m (NaN when the
        monitor has no contact estimate) and ``joint_detection_times`` (T, 2) s (the
        monitor's, at the sensor rate; NaN until detected).

    Raises:
        ValueError: If ``number`` is not 1..4 or a parameter is invalid.
    """
    paper_case(number)  # validates the number
    env = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=f"paper_case_{number}", duration=duration),
        gain=gain,
        threshold=threshold,
    )
    policy = PDController(env)
    keys = (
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
    )
    rows: dict[str, list[Any]] = {key: [] for key in keys}
    rows["contact_position"] = []

    def record(info: dict[str, Any]) -> None:
        for key in keys:
            rows[key].append(info[key])
        estimate = info["contact_estimate"]
        rows["contact_position"].append(math.nan if estimate is None else estimate["position"])

    try:
        obs, info = env.reset(seed=SEED)
        record(info)
        while True:
            action, _ = policy.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            record(info)
            if terminated or truncated:
                break
    finally:
        env.close()
    series = {key: np.asarray(values) for key, values in rows.items()}
    series["time"] = series["time"].astype(float)
    series["contact_position"] = series["contact_position"].astype(float)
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


# --------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------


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


def _label_sequence(t: np.ndarray, labels: np.ndarray) -> list[dict[str, Any]]:
    """Distinct non-"none" labels in order of first appearance, with time first seen and total."""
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
        threshold: Detection threshold r_th (N m).

    Returns:
        A JSON-serializable dict (None where a number does not exist):

        * ``events``: see :func:`case_events` (only those that started).
        * ``detection``: per joint (``"joint_1"``, ``"joint_2"``): ``time``, the first time
          |r_i| >= threshold (s, step resolution); ``monitor_time``, the monitor's own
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

    exceeds = np.abs(r) >= threshold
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
                    "diagnosis": _label_sequence(t[window], series["diagnosis"][window]),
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
        "isolation": _label_sequence(t, series["isolation"]),
        "diagnosis": _label_sequence(t, series["diagnosis"]),
        "tracking": tracking,
        "contacts": contacts,
    }


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def _windows(t: np.ndarray, active: np.ndarray) -> list[tuple[float, float]]:
    """Contiguous [start, end] intervals where ``active`` (T,) holds."""
    a = np.concatenate([[False], active.astype(bool), [False]])
    edges = np.flatnonzero(np.diff(a.astype(int)))
    starts, ends = edges[0::2], edges[1::2] - 1
    # Row i holds the state of the step ending at t[i]: the event was on in (t[i-1], t[i]].
    return [(float(t[max(s - 1, 0)]), float(t[e])) for s, e in zip(starts, ends, strict=True)]


def _stride(t: np.ndarray) -> int:
    if t.size < 2:
        return 1
    return max(1, int(round(PLOT_PERIOD / float(np.median(np.diff(t))))))


def _save(fig: Figure, path: Path) -> None:
    fig.savefig(path, dpi=100)


def plot_case(
    number: int, series: dict[str, np.ndarray], threshold: float, out: Path
) -> list[Path]:
    """Draw the three figures of a case (outputs, torques, residuals) into ``out``.

    Args:
        number: Case study, 1 to 4.
        series: Output of :func:`run_case`.
        threshold: Detection threshold r_th (N m), drawn dotted on the residuals.
        out: Output directory (created if needed).

    Returns:
        The paths written.
    """
    out.mkdir(parents=True, exist_ok=True)
    k = _stride(series["time"])
    t = series["time"][::k]
    title = CASE_TITLES[number]
    paths = []

    # 1. outputs
    fig = Figure(figsize=(7.0, 5.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    colors = ("tab:blue", "tab:red")
    for i in range(2):
        ax1.plot(
            t, series["theta_c"][::k, i], color=colors[i], lw=1.2, label=rf"$\theta_{{c{i + 1}}}$"
        )
        ax1.plot(
            t,
            series["theta_c_ref"][::k, i],
            color=colors[i],
            lw=1.0,
            ls="--",
            label=rf"$\theta_{{c{i + 1},d}}$",
        )
    ax1.set_ylabel("clamped angle (rad)")
    ax1.legend(loc="best", fontsize=8, framealpha=0.8, ncol=4)
    ax1.grid(alpha=0.3)
    ax2.plot(t, series["y_tip"][::k], color="tab:green", lw=1.0)
    ax2.set_ylabel(r"$y_{tip}$ (rad)")
    ax2.set_xlabel("time (s)")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"Case study {number}: system outputs with {title}")
    fig.tight_layout()
    paths.append(out / f"case{number}_outputs.png")
    _save(fig, paths[-1])

    # 2. torques
    fig = Figure(figsize=(7.0, 5.0))
    axes = fig.subplots(2, 1, sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(
            t,
            series["u_commanded"][::k, i],
            color="tab:blue",
            lw=1.0,
            label=rf"commanded $u_{i + 1}$",
        )
        ax.plot(
            t,
            series["u_delivered"][::k, i],
            color="tab:red",
            lw=1.0,
            label=rf"delivered $u_{{act,{i + 1}}}$",
        )
        ax.set_ylabel(f"joint {i + 1} torque (N m)")
        ax.legend(loc="best", fontsize=8, framealpha=0.8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Case study {number}: commanded vs. delivered torques")
    fig.tight_layout()
    paths.append(out / f"case{number}_torques.png")
    _save(fig, paths[-1])

    # 3. residuals
    full_t = series["time"]
    u_f = true_extra_torque(series)
    contact_windows = _windows(full_t, series["contact_active"].any(axis=1))
    fig = Figure(figsize=(7.0, 5.0))
    axes = fig.subplots(2, 1, sharex=True)
    for i, ax in enumerate(axes):
        for j, (a, b) in enumerate(_windows(full_t, series["fault_active"][:, i])):
            ax.axvspan(
                a,
                b,
                color="tab:red",
                alpha=0.08,
                lw=0,
                label=f"fault on motor {i + 1}" if j == 0 else None,
            )
        for j, (a, b) in enumerate(contact_windows):
            ax.axvspan(
                a, b, color="tab:green", alpha=0.12, lw=0, label="contact" if j == 0 else None
            )
        ax.plot(t, series["residual"][::k, i], color="tab:blue", lw=1.2, label=rf"$r_{i + 1}$")
        ax.plot(
            t,
            u_f[::k, i],
            color="black",
            lw=1.0,
            ls="--",
            label=rf"true extra torque $u_{{F,{i + 1}}}$",
        )
        ax.axhline(threshold, color="gray", ls=":", lw=1.0, label=r"$\pm r_{th}$")
        ax.axhline(-threshold, color="gray", ls=":", lw=1.0)
        ax.set_ylabel(f"residual {i + 1} (N m)")
        ax.legend(loc="best", fontsize=8, framealpha=0.8, ncol=2)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Case study {number}: residuals with {title}")
    fig.tight_layout()
    paths.append(out / f"case{number}_residuals.png")
    _save(fig, paths[-1])
    return paths


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _fmt_labels(labels: list[dict[str, Any]]) -> str:
    if not labels:
        return "-"
    return "; ".join(
        f"{d['label']} @ {d['first_time']:.3f} s ({d['total_time']:.3f} s)" for d in labels
    )


def markdown_table(summaries: Sequence[dict[str, Any]], gain: float, threshold: float) -> str:
    """Render the summaries of the cases as markdown tables.

    Args:
        summaries: Outputs of :func:`summarize_case`, one per case.
        gain: Residual gain Kr (1/s), for the caption.
        threshold: Detection threshold (N m), for the caption.

    Returns:
        The markdown text.
    """
    lines = [
        "# Case studies (Gaz, Cristofaro, De Luca)",
        "",
        f"PD baseline Kp = diag(3, 1), Kd = diag(1.5, 1); residual gain Kr = {gain:g} 1/s, "
        f"threshold r_th = {threshold:g} N m; seed {SEED}.",
        "",
        "## Detection and isolation",
        "",
        "Detection: first time |r_i| >= r_th (s, env-step resolution); delay after the first "
        "onset of an event that should raise r_i (a fault at joint i, a contact on link i or "
        'beyond). Labels: distinct non-"none" labels in order of appearance, with the time '
        "first seen and (in parentheses) the total time shown.",
        "",
        "| Case | Events | r1 detected (s) | r1 delay (s) | r2 detected (s) | r2 delay (s) "
        "| Isolation | Diagnosis |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        cells = [str(s["case"]), s["events_text"]]
        for key in ("joint_1", "joint_2"):
            d = s["detection"][key]
            det = _fmt(d["time"])
            if d["false_alarm"]:
                det += " (false alarm)"
            cells += [det, _fmt(d["delay"])]
        cells += [_fmt_labels(s["isolation"]), _fmt_labels(s["diagnosis"])]
        lines.append("| " + " | ".join(cells) + " |")

    lines += [
        "",
        "## Residual vs true extra joint torque",
        "",
        f"u_F,i = delivered - commanded torque (+ the joint rows of J^T F for contacts), over "
        f"[onset + {SETTLING_TIME:g} s, end of the event).",
        "",
        "| Case | Event | Joint | Window (s) | max abs(u_F) (N m) | max abs(r - u_F) (N m) "
        "| relative (%) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        for row in s["tracking"]:
            event = s["events"][row["event"]]
            name = (
                f"fault motor {event['joint']}"
                if event["kind"] == "fault"
                else f"contact link {event['link']}"
            )
            a, b = row["window"]
            lines.append(
                f"| {s['case']} | {name} | {row['joint']} | {a:.1f}-{b:.1f} "
                f"| {_fmt(row['max_true'], 4)} | {_fmt(row['max_error'], 4)} "
                f"| {_fmt(row['relative_error_percent'], 2)} |"
            )

    contact_rows = [(s, c) for s in summaries for c in s["contacts"]]
    if contact_rows:
        lines += [
            "",
            "## Contacts",
            "",
            "Peaks over the contact window (N m); position: true arc length along the link vs "
            "the median of the monitor's estimate over the window (m), with the fraction of "
            "the window that had an estimate.",
            "",
            "| Case | Link | Window (s) | peak abs(r1) | peak abs(r2) | true peak abs(u_F,1) "
            "| true peak abs(u_F,2) | true position | estimated position (coverage) "
            "| diagnosis in window |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for s, c in contact_rows:
            a, b = c["window"]
            est = _fmt(c["position_estimate"], 3)
            est += f" ({100 * c['estimate_coverage']:.0f} %)"
            lines.append(
                f"| {s['case']} | {c['link']} | {a:g}-{b:g} "
                f"| {_fmt(c['peak_residual'][0], 4)} | {_fmt(c['peak_residual'][1], 4)} "
                f"| {_fmt(c['peak_true'][0], 4)} | {_fmt(c['peak_true'][1], 4)} "
                f"| {c['position_true']:g} | {est} | {_fmt_labels(c['diagnosis'])} |"
            )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _run_and_report(
    number: int, duration: float, gain: float, threshold: float, out: str
) -> tuple[dict[str, Any], float]:
    """Worker: run a case, draw its figures, return its summary and the wall time (s)."""
    start = time.perf_counter()
    series = run_case(number, duration=duration, gain=gain, threshold=threshold)
    plot_case(number, series, threshold, Path(out))
    summary = summarize_case(number, series, threshold)
    return summary, time.perf_counter() - start


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Reproduce the four case studies of the paper (figures and a table)."
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results/case_studies"),
        help="output directory (default: results/case_studies)",
    )
    parser.add_argument(
        "--cases",
        type=int,
        nargs="+",
        default=[1, 2, 3, 4],
        choices=[1, 2, 3, 4],
        help="case studies to run (default: all)",
    )
    parser.add_argument(
        "--duration", type=float, default=30.0, help="episode length, s (default: 30)"
    )
    parser.add_argument(
        "--gain", type=float, default=100.0, help="residual gain Kr, 1/s (default: 100)"
    )
    parser.add_argument(
        "--threshold", type=float, default=0.01, help="detection threshold, N m (default: 0.01)"
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=2,
        help="parallel worker processes, at most 2 (default: 2; 1 disables)",
    )
    args = parser.parse_args(argv)
    if args.duration <= 0 or args.gain <= 0 or args.threshold <= 0:
        parser.error("--duration, --gain and --threshold must be positive")
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    args.cases = list(dict.fromkeys(args.cases))  # unique, in the order given
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the requested cases, write figures, ``case_studies.md`` and ``case_studies.json``.

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        Exit status, 0.
    """
    args = _parse(argv)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    jobs = min(args.jobs, 2, len(args.cases))
    params = (args.duration, args.gain, args.threshold, str(out))
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_run_and_report, n, *params) for n in args.cases]
            results = [f.result() for f in futures]
    else:
        results = [_run_and_report(n, *params) for n in args.cases]
    wall = time.perf_counter() - start

    summaries = [summary for summary, _ in results]
    report = {
        "parameters": {
            "duration": args.duration,
            "gain": args.gain,
            "threshold": args.threshold,
            "seed": SEED,
            "kp": [3.0, 1.0],
            "kd": [1.5, 1.0],
            "settling_time": SETTLING_TIME,
        },
        "cases": summaries,
        "timing": {
            "wall_time": round(wall, 2),
            "per_case": {str(s["case"]): round(dt, 2) for s, dt in results},
            "jobs": jobs,
        },
    }
    (out / "case_studies.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    table = markdown_table(summaries, args.gain, args.threshold)
    (out / "case_studies.md").write_text(table)
    print(table)
    per_case = ", ".join(f"case {s['case']} {dt:.1f} s" for s, dt in results)
    print(f"wall time {wall:.1f} s ({per_case}; {jobs} job(s)); files in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
