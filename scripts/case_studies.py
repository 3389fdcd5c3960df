"""Reproduce the four case studies of Gaz, Cristofaro, De Luca (Figs. 3-14 and their numbers).

The runs and their numbers are :mod:`flexarm_gym.agents.experiments.case_studies`
(:func:`~flexarm_gym.agents.experiments.case_studies.run_case_studies`,
:func:`~flexarm_gym.agents.experiments.case_studies.run_case`,
:func:`~flexarm_gym.agents.experiments.case_studies.summarize_case`); this script parses the
arguments, draws the figures and writes the tables.

For every case it writes, in ``--out``, ``caseN_outputs.png`` (theta_c and y_tip),
``caseN_torques.png`` (commanded vs delivered torque) and ``caseN_residuals.png`` (r against
the threshold and the true extra joint torque), and for all cases together
``case_studies.md`` and ``case_studies.json`` (detection times, isolation and diagnosis
labels, how closely the residual tracks the true extra torque, contact estimates), with
``manifest.json`` (:mod:`flexarm_gym.agents.experiments.outputs`: ``"finished": true`` only once
every file is in place).

With ``--identification`` the monitor also estimates each detected joint's fault online, and
the script writes ``caseN_identification.png`` (the effectiveness estimate against the truth,
the kind) for the cases with actuator faults and a "Fault identification" table.
``--sensing noisy-observer`` runs the README's measured-output study's sensing and monitor
instead of the paper's, on ``--draws`` plants (seeds 0, 1, ...); the other figures and tables
are then those of the first draw.

Usage::

    flexarm-case-studies [--out results/case_studies] [--cases 1 2 3 4]
        [--duration 30] [--gain 100] [--threshold 0.01] [--jobs 2]
        [--identification] [--sensing full|noisy-observer] [--draws 1]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexarm_gym.agents.experiments import cli as _cli

try:  # the optional dependencies: one line naming the extras when one is missing
    from matplotlib.figure import Figure

    from flexarm_gym.agents.experiments.case_studies import (
        CASE_TITLES,
        EFFECTIVENESS_TOLERANCE,
        SEED,
        SENSING,
        SETTLING_TIME,
        CaseStudy,
        run_case_studies,
        true_extra_torque,
    )
except ModuleNotFoundError as _err:
    _cli.exit_missing_extras("flexarm-case-studies", ("rl", "plots"), _err)
from flexarm_gym.agents.experiments.outputs import OutputRun
from flexarm_gym.monitor.identification import FAULT_ESTIMATE_KINDS

#: Sampling period of the series drawn in the figures (s).
PLOT_PERIOD = 0.01

#: The files a run writes into ``--out`` (an earlier run's are moved into ``previous/``).
RESULT_FILES = (
    "case_studies.json", "case_studies.md", "case[1-4]_outputs.png", "case[1-4]_torques.png",
    "case[1-4]_residuals.png", "case[1-4]_identification.png",
)  # fmt: skip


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


def plot_case(number: int, series: dict[str, np.ndarray], threshold: Any, out: Path) -> list[Path]:
    """Draw the three figures of a case (outputs, torques, residuals) into ``out``.

    Args:
        number: Case study, 1 to 4.
        series: Output of :func:`flexarm_gym.agents.experiments.case_studies.run_case`.
        threshold: Detection threshold r_th (N m), one or per joint, drawn dotted on the
            residuals.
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
    thresholds = np.broadcast_to(np.asarray(threshold, dtype=float), (2,))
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
        if "threshold" in series:
            # The threshold in force (base + k sigma(t) with the uncertainty; none drawn while
            # the monitor is blanked, where it is +inf).
            in_force = np.where(np.isfinite(series["threshold"]), series["threshold"], np.nan)
            ax.plot(t, in_force[::k, i], color="gray", ls=":", lw=1.0, label=r"$\pm r_{th}$")
            ax.plot(t, -in_force[::k, i], color="gray", ls=":", lw=1.0)
        else:
            ax.axhline(thresholds[i], color="gray", ls=":", lw=1.0, label=r"$\pm r_{th}$")
            ax.axhline(-thresholds[i], color="gray", ls=":", lw=1.0)
        ax.set_ylabel(f"residual {i + 1} (N m)")
        ax.legend(loc="best", fontsize=8, framealpha=0.8, ncol=2)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Case study {number}: residuals with {title}")
    fig.tight_layout()
    paths.append(out / f"case{number}_residuals.png")
    _save(fig, paths[-1])
    return paths


def plot_identification(number: int, studies: Sequence[CaseStudy], out: Path) -> Path | None:
    """Draw a case's fault estimates converging (one line per draw) into ``out``.

    Per joint with an actuator fault, over the whole run (left) and from the onset to 2 s
    after the last detection (right, every step): the effectiveness estimate against the truth
    (with the +-0.02 band and the joint's detection), and below it the estimated kind.

    Args:
        number: Case study, 1 to 4.
        studies: The runs of that case (one per seed), with identification.
        out: Output directory.

    Returns:
        The path written, or None for a case without actuator faults.
    """
    rows = studies[0].summary["identification"]
    if not rows:
        return None
    fig = Figure(figsize=(10.0, 3.4 * len(rows) + 0.8))
    axes = fig.subplots(
        2 * len(rows), 2, squeeze=False,
        gridspec_kw={"height_ratios": [2.6, 1.4] * len(rows), "width_ratios": [3, 2]},
    )  # fmt: skip
    alpha = 1.0 if len(studies) == 1 else 0.6
    for n, row in enumerate(rows):
        i = row["joint"] - 1
        # The kind axis names only the kinds this joint's estimates took (and "none"), in
        # FAULT_ESTIMATE_KINDS order: all seven would not be legible in a strip this high.
        seen = {"none", *(str(x) for st in studies for x in st.series["estimate_kind"][:, i])}
        kinds = [kind for kind in FAULT_ESTIMATE_KINDS if kind in seen]
        detections = [st.summary["identification"][n]["detection"] for st in studies]
        found = [d for d in detections if d is not None]
        zoom = (row["start"] - 0.2, (max(found) if found else row["start"]) + 2.0)
        for col in range(2):
            ax, kax = axes[2 * n, col], axes[2 * n + 1, col]
            for m, study in enumerate(studies):
                series = study.series
                k = _stride(series["time"]) if col == 0 else 1
                t = series["time"][::k]
                label = "estimate" if len(studies) == 1 else "estimates (one per draw)"
                ax.plot(t, series["estimate_effectiveness"][::k, i], color="tab:blue", lw=1.0,
                        alpha=alpha, label=label if m == 0 else None)  # fmt: skip
                codes = [kinds.index(str(x)) for x in series["estimate_kind"][::k, i]]
                kax.step(t, codes, where="post", color="tab:blue", lw=0.8, alpha=alpha)
                if detections[m] is not None:
                    ax.axvline(detections[m], color="gray", ls=":", lw=1.0,
                               label="detection" if m == 0 else None)  # fmt: skip
            t_all = studies[0].series["time"]
            truth = np.where(t_all >= row["start"], row["effectiveness_true"], 1.0)
            ax.plot(t_all, truth, color="black", ls="--", lw=1.0, label="true effectiveness")
            ax.fill_between(t_all, truth - EFFECTIVENESS_TOLERANCE,
                            truth + EFFECTIVENESS_TOLERANCE, color="black", alpha=0.12, lw=0,
                            label=r"$\pm 0.02$")  # fmt: skip
            ax.set_ylim(-0.2, 1.4)
            ax.grid(alpha=0.3)
            kax.set_yticks(range(len(kinds)), kinds if col == 0 else [], fontsize=8)
            kax.set_ylim(-0.5, len(kinds) - 0.5)
            kax.grid(alpha=0.3)
            ax.tick_params(labelbottom=False)
            kax.sharex(ax)
            if col == 1:
                ax.set_xlim(*zoom)
                ax.set_title(f"zoom: {zoom[0]:.1f}-{zoom[1]:.1f} s", fontsize=8)
            else:
                ax.set_ylabel(f"motor {row['joint']} effectiveness")
                kax.set_ylabel("kind", fontsize=8)
        axes[2 * n, 0].legend(loc="lower left", fontsize=7, framealpha=0.8)
    for col in range(2):
        axes[-1, col].set_xlabel("time (s)")
    fig.suptitle(f"Case study {number}: fault identification with {CASE_TITLES[number]}")
    fig.tight_layout()
    path = out / f"case{number}_identification.png"
    _save(fig, path)
    return path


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


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _fmt_threshold(threshold: Any) -> str:
    values = np.atleast_1d(np.asarray(threshold, dtype=float))
    return " / ".join(f"{v:g}" for v in values)


def markdown_table(
    summaries: Sequence[dict[str, Any]], gain: float, threshold: Any, sensing: str = "full"
) -> str:
    """Render the summaries of the cases as markdown tables.

    Args:
        summaries: Outputs of :func:`flexarm_gym.agents.experiments.case_studies.summarize_case`,
            one per case.
        gain: Residual gain Kr (1/s), for the caption.
        threshold: Detection threshold (N m), one or per joint, for the caption.
        sensing: The sensing (a key of :data:`flexarm_gym.agents.experiments.case_studies.SENSING`).

    Returns:
        The markdown text.
    """
    lines = [
        "# Case studies (Gaz, Cristofaro, De Luca)",
        "",
        f"PD baseline Kp = diag(3, 1), Kd = diag(1.5, 1); residual gain Kr = {gain:g} 1/s, "
        f"threshold r_th = {_fmt_threshold(threshold)} N m; seed {SEED}; sensing {sensing}.",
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


def identification_table(studies: Sequence[CaseStudy], sensing: str) -> str:
    """Render the fault identification of every run (case, draw, fault) as markdown.

    Args:
        studies: The runs, with identification.
        sensing: The sensing, for the caption.

    Returns:
        The markdown text.
    """
    lines = [
        "## Fault identification",
        "",
        f"Sensing {sensing}. Per actuator fault: the joint's detection, the first time after "
        f"which the effectiveness estimate stayed within {EFFECTIVENESS_TOLERANCE:g} of the "
        "truth (and the kind right) to the end of the run, as delays after the detection; from "
        "0.5 s after the detection on, the largest and the median error and the fraction of "
        "steps within 0.02 and with the right kind; the final estimate.",
        "",
        "| Case | Seed | Motor | True e | Detected (s) | e within 0.02 after (s) "
        "| kind right after (s) | max / median error | within 0.02 | kind right "
        "| final e | final kind | met |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [(st, row) for st in studies for row in st.summary.get("identification", [])]
    for st, row in rows:
        lines.append(
            f"| {st.number} | {st.seed} | {row['joint']} | {row['effectiveness_true']:g} "
            f"| {_fmt(row['detection'])} | {_fmt(row['effectiveness_delay'])} "
            f"| {_fmt(row['kind_delay'])} | {_fmt(row['max_error_after'])} / "
            f"{_fmt(row['median_error_after'])} | {_pct(row['fraction_within'])} "
            f"| {_pct(row['kind_fraction'])} "
            f"| {_fmt(row['final_effectiveness'])} | {row['final_kind']} "
            f"| {'yes' if row['met'] else 'no'} |"
        )
    met = sum(row["met"] for _, row in rows)
    lines += ["", f"Met (both within 0.5 s of the detection): {met} of {len(rows)}."]
    if rows:
        medians = [row["median_error_after"] for _, row in rows if row["median_error_after"]]
        within = [row["fraction_within"] for _, row in rows if row["fraction_within"] is not None]
        kinds = [row["kind_fraction"] for _, row in rows if row["kind_fraction"] is not None]
        if medians:
            lines.append(
                f"Over all faults, from 0.5 s after the detection: median error "
                f"{np.median(medians):.3f}, {_pct(float(np.mean(within)))} of the steps within "
                f"0.02, {_pct(float(np.mean(kinds)))} with the right kind."
            )
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = _cli.parser("Reproduce the four case studies of the paper (figures and a table).")
    _cli.add_out(parser, "results/case_studies")
    parser.add_argument(
        "--cases",
        type=int,
        nargs="+",
        default=[1, 2, 3, 4],
        choices=[1, 2, 3, 4],
        help="case studies to run (default: all)",
    )
    _cli.add_duration(parser)
    parser.add_argument(
        "--gain", type=_cli.positive_float, default=None,
        help="residual gain Kr, 1/s (default: the sensing's, 100 for full)",
    )  # fmt: skip
    parser.add_argument(
        "--threshold", type=_cli.positive_float, default=None,
        help="detection threshold, N m (default: the sensing's, 0.01 for full)",
    )  # fmt: skip
    parser.add_argument(
        "--identification", action="store_true",
        help="estimate each detected fault online (fault kind and effectiveness)",
    )  # fmt: skip
    parser.add_argument(
        "--memory", type=_cli.positive_float, default=None,
        help="with --identification: the estimator's forgetting time, s (default: 0.5)",
    )  # fmt: skip
    parser.add_argument(
        "--sensing", choices=sorted(SENSING), default="full",
        help="full: the paper's; noisy-observer: the README's measured-output study",
    )  # fmt: skip
    parser.add_argument(
        "--draws", type=_cli.count(_cli.MAX_EPISODES // 4, "episodes a run may ask for"),
        default=1,
        help="runs per case, seeds 0, 1, ... (with noisy-observer: a plant each)",
    )  # fmt: skip
    _cli.add_jobs(parser)
    args = parser.parse_args(argv)
    if args.memory is not None and not args.identification:
        parser.error("--memory sets the fault identification's memory: it needs --identification")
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
    setup = SENSING[args.sensing]
    gain = setup["gain"] if args.gain is None else args.gain
    threshold = setup["threshold"] if args.threshold is None else args.threshold
    seeds = [SEED + i for i in range(args.draws)]
    # From here the manifest says "unfinished"; the files are staged, renamed in at the end.
    outputs = OutputRun(
        args.out, "flexarm-case-studies", args, seeds={"plant_draws": seeds},
        results=RESULT_FILES,
    ).start()  # fmt: skip
    out = outputs.stage
    start = time.perf_counter()
    identification = None
    if args.identification:
        identification = {} if args.memory is None else {"memory": args.memory}
    jobs = min(args.jobs, len(args.cases) * len(seeds))
    runs = run_case_studies(
        args.cases, args.duration, gain, threshold, workers=jobs,
        identification=identification, sensing=args.sensing, seeds=seeds,
    )  # fmt: skip
    cases = [run for run in runs if run.seed == SEED]
    for case in cases:
        plot_case(case.number, case.series, threshold, out)
        if args.identification:
            plot_identification(case.number, [r for r in runs if r.number == case.number], out)
    wall = time.perf_counter() - start

    summaries = [case.summary for case in cases]
    report = {
        "parameters": {
            "duration": args.duration,
            "gain": gain,
            "threshold": threshold,
            "sensing": args.sensing,
            "identification": identification,
            "seed": SEED,
            "seeds": seeds,
            "kp": [3.0, 1.0],
            "kd": [1.5, 1.0],
            "settling_time": SETTLING_TIME,
        },
        "cases": summaries,
        "timing": {
            "wall_time": round(wall, 2),
            "per_case": {str(case.number): round(case.wall_time, 2) for case in cases},
            "jobs": jobs,
        },
    }
    if args.identification:
        report["identification"] = [
            {"case": run.number, "seed": run.seed, "faults": run.summary["identification"]}
            for run in runs
        ]
    (out / "case_studies.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    table = markdown_table(summaries, gain, threshold, args.sensing)
    if args.identification:
        table += "\n" + identification_table(runs, args.sensing)
    (out / "case_studies.md").write_text(table)
    outputs.finish(record={"cases": args.cases, "wall_time_s": round(wall, 2)})
    print(table)
    per_case = ", ".join(f"case {case.number} {case.wall_time:.1f} s" for case in cases)
    print(f"wall time {wall:.1f} s ({per_case}; {jobs} job(s)); files in {outputs.out}")
    return 0


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
