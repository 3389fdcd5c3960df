"""Fault-aware comparison of every policy over a suite of fault and contact scenarios.

The library is :mod:`flexarm_gym.agents.experiments.evaluation` (the policies, the suite, the
metrics and the isolation rule are described there):
:func:`~flexarm_gym.agents.experiments.evaluation.build_suite`,
:func:`~flexarm_gym.agents.experiments.evaluation.comparison_jobs`,
:func:`~flexarm_gym.agents.experiments.evaluation.run_comparison` (or
:func:`~flexarm_gym.agents.experiments.evaluation.compare_episode` for one episode) and
:func:`~flexarm_gym.agents.experiments.evaluation.policy_summary`. This script parses the arguments
and writes the files.

Every run (training seed) of every method is scored on the held-out suite; the evaluation
protocol (:mod:`flexarm_gym.agents.experiments.protocol`, rliable) aggregates the runs: IQM and mean
with 95 % stratified-bootstrap intervals, probabilities of improvement, performance profiles,
paired per-scenario differences, by group of scenarios.

Outputs in ``--out``: ``manifest.json`` (:mod:`flexarm_gym.agents.experiments.outputs`: the command,
seeds, git commit, times; ``"finished": true`` only once every file is in place),
``results.json`` (the rows, each with the suite's seed), ``protocol.json`` (the protocol's
numbers), ``summary.md`` (the tables), ``boxplot_post_fault_rmse.png`` (post-onset RMSE per
method over the random suite), ``case1_<run>.png`` (paper-style time plots on paper case 1:
theta_c vs reference, commanded vs delivered torque, residuals vs the threshold; the time
series are kept for case 1 only), and the protocol's figures: ``protocol_intervals.png``
(IQM and mean with their intervals), ``protocol_breakdown.png`` (IQM by group),
``protocol_improvement.png``, ``protocol_profiles.png`` and ``protocol_paired.png``.
``jobs/`` keeps every finished episode's row: ``--resume`` reuses them (a killed run resumes
where it was), otherwise they are cleared first.

``--ray`` runs the episodes on a local Ray with ``--jobs`` CPUs, ``--address HOST:PORT`` on a
running Ray cluster (the README says how to start one); the numbers are the same as with
local processes.

Usage::

    flexarm-compare [--out results/compare] [--random 50] [--seed 0]
        [--duration 30] [--jobs 2] [--policies METHOD...]
        [--policy-dirs DIR...] [--scenarios NAME...] [--reps 2000] [--bootstrap-seed 0]
        [--ray | --address HOST:PORT] [--resume] [--no-progress]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.evaluation import (
    RESET_SEED,
    ROW_KEYS,
    available_methods,
    build_suite,
    comparison_jobs,
    method_flavours,
    policy_summary,
    run_comparison,
)
from flexarm_gym.agents.experiments.outputs import OutputRun
from flexarm_gym.agents.experiments.protocol import (
    DEFAULT_REPS,
    MAIN_GROUPS,
    checks_markdown,
    default_pairs,
    evaluation_report,
    headline_checks,
    headline_method,
    report_markdown,
    residual_methods,
)

#: The scenario whose time series are kept and plotted.
PLOT_SCENARIO = "paper_case_1"

#: Sampling period of the plotted series (s).
PLOT_PERIOD = 0.01

#: The files a run writes into ``--out`` (an earlier run's are moved into ``previous/``).
RESULT_FILES = (
    "results.json", "protocol.json", "summary.md", "boxplot_post_fault_rmse.png",
    "case1_*.png", "protocol_*.png",
)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Summary and figures
# --------------------------------------------------------------------------------------------


def _values(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows if r[key] is not None]


def _fmt(x: float | None, digits: int = 4) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.{digits}g}"


def _pct(num: int, den: int) -> str:
    return f"{100.0 * num / den:.0f} % ({num}/{den})" if den else "n/a"


def summary_markdown(
    rows: list[dict[str, Any]], policies: Sequence[str], meta: dict[str, Any]
) -> str:
    """The markdown summary: per-policy aggregates and per-paper-case tables.

    Args:
        rows: All result rows.
        policies: Policy names, in table order.
        meta: Run parameters shown in the header (``duration``, ``seed``, ``n_random``,
            ``wall_time``, ``jobs``).

    Returns:
        The markdown text.
    """
    lines = [
        "# Policy comparison",
        "",
        f"Duration {meta['duration']:g} s per episode; random suite: {meta['n_random']} "
        f"scenarios of ScenarioDistribution.for_duration({meta['duration']:g}).sample_many("
        f"{meta['n_random']}, seed={meta['seed']}), held out from training (see "
        f"flexarm_gym.agents.experiments.evaluation); {len(rows)} episodes in "
        f"{meta['wall_time']:.1f} s wall time with {meta['jobs']} job(s)"
        f"{meta.get('backend_note', '')}.",
        "",
        "## Per policy (random suite)",
        "",
        "Post-onset RMSE of theta_c (rad, sqrt(mean(e1^2 + e2^2)) after the first onset) over the "
        "random scenarios with events; fault-free RMSE on the paper's trajectory without events; "
        "torque and saturation averaged over the random suite; detection rate over the random "
        "scenarios with events (detected at or after the onset); isolation accuracy over those "
        "where the monitor raised a label while an event was active (paper rule, see "
        "flexarm_gym.agents.experiments.evaluation). A method with several runs pools them.",
        "",
        "| policy | post-onset RMSE median | IQR [q25, q75] | fault-free RMSE | mean RMS torque "
        "(N m) | saturation | detection rate | median delay (ms) | isolation accuracy "
        "| false alarms | terminated |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for policy in policies:
        s = policy_summary(rows, policy)
        delay = None if s["delay_median"] is None else 1e3 * s["delay_median"]
        iqr = (
            f"{_fmt(s['post_rmse_q75'] - s['post_rmse_q25'], 3)} "
            f"[{_fmt(s['post_rmse_q25'], 3)}, {_fmt(s['post_rmse_q75'], 3)}]"
            if s["post_rmse_median"] is not None
            else "n/a"
        )
        saturation = "n/a" if s["saturation"] is None else f"{100.0 * s['saturation']:.2f} %"
        lines.append(
            f"| {policy} | {_fmt(s['post_rmse_median'])} | {iqr} | {_fmt(s['fault_free_rmse'])} "
            f"| {_fmt(s['rms_torque'], 3)} | {saturation} "
            f"| {_pct(s['detected'], s['with_events'])} | {_fmt(delay, 3)} "
            f"| {_pct(s['isolation_correct'], s['isolation_judged'])} | {s['false_alarms']} "
            f"| {s['terminated']}/{s['n']} |"
        )

    by_key = {(r["run"], r["scenario"]): r for r in rows}
    runs = list(dict.fromkeys(r["run"] for p in policies for r in rows if r["policy"] == p))
    cases = [f"paper_case_{k}" for k in (1, 2, 3, 4)]
    cases = [c for c in cases if any(r["scenario"] == c for r in rows)]
    if cases:
        header = "| run | " + " | ".join(cases) + " |"
        rule = "|---|" + "---|" * len(cases)
        lines += ["", "## Paper cases: post-onset RMSE (rad)", "", header, rule]
        for run in runs:
            cells = [_fmt(by_key[(run, c)]["rmse_post_onset"]) if (run, c) in by_key
                     else "n/a" for c in cases]  # fmt: skip
            lines.append(f"| {run} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "## Paper cases: detection delay (ms) / isolation correct",
            "",
            header,
            rule,
        ]
        for run in runs:
            cells = []
            for c in cases:
                r = by_key.get((run, c))
                if r is None:
                    cells.append("n/a")
                    continue
                delay = None if r["detection_delay"] is None else 1e3 * r["detection_delay"]
                iso = {True: "yes", False: "no", None: "n/a"}[r["isolation_correct"]]
                cells.append(f"{_fmt(delay, 3)} / {iso}")
            lines.append(f"| {run} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_boxplot(rows: list[dict[str, Any]], policies: Sequence[str], path: Path) -> None:
    """Box plots of the post-onset RMSE per policy over the random suite.

    Args:
        rows: All result rows.
        policies: Policy names, in plot order.
        path: PNG file written.
    """
    data = [
        _values(
            [r for r in rows if r["policy"] == p and r["scenario"].startswith("random_")],
            "rmse_post_onset",
        )
        for p in policies
    ]
    fig = Figure(figsize=(max(5.0, 1.3 * len(policies) + 2.0), 4.0))
    ax = fig.subplots()
    if any(data):
        ax.boxplot([d if d else [math.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(policies) + 1), list(policies))
        positive = [x for d in data for x in d if x > 0]
        if positive and max(positive) / min(positive) > 100:
            ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no random scenario with events", ha="center", transform=ax.transAxes)
    n = max((len(d) for d in data), default=0)
    ax.set_ylabel(r"post-onset RMSE of $\theta_c$ (rad)")
    ax.set_title(f"Post-onset RMSE, random suite ({n} scenarios with events)", fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_case1(row: dict[str, Any], path: Path) -> None:
    """Paper-style time plots of one policy on case 1.

    Args:
        row: A row of :func:`flexarm_gym.agents.experiments.evaluation.compare_episode` with
            ``"series"``.
        path: PNG file written.
    """
    s = row["series"]
    t = s["time"]
    k = max(1, int(round(PLOT_PERIOD / float(np.median(np.diff(t)))))) if t.size > 1 else 1
    t = t[::k]
    fig = Figure(figsize=(11.0, 8.0))
    axes = fig.subplots(3, 2, sharex=True)
    for i in range(2):
        j = i + 1
        ax = axes[0, i]
        ax.plot(t, s["theta_c_ref"][::k, i], "k--", lw=1.0, label="reference")
        ax.plot(t, s["theta_c"][::k, i], color="tab:blue", lw=1.2, label=rf"$\theta_{{c{j}}}$")
        ax.set_ylabel(rf"$\theta_{{c{j}}}$ (rad)")
        ax = axes[1, i]
        ax.plot(t, s["u_commanded"][::k, i], color="tab:blue", lw=1.0, label="commanded")
        ax.plot(t, s["u_delivered"][::k, i], color="tab:red", lw=1.0, label="delivered")
        ax.set_ylabel(rf"$u_{j}$ (N m)")
        ax = axes[2, i]
        ax.plot(t, s["residual"][::k, i], color="tab:green", lw=1.0, label=rf"$r_{j}$")
        threshold = s["threshold"]
        if math.isfinite(threshold):
            for sign in (1.0, -1.0):
                ax.axhline(sign * threshold, color="k", ls=":", lw=1.0,
                           label="threshold" if sign > 0 else None)  # fmt: skip
        ax.set_ylabel(rf"$r_{j}$ (N m)")
        axes[2, i].set_xlabel("time (s)")
        for ax in axes[:, i]:
            if row["onset_time"] is not None:
                ax.axvline(row["onset_time"], color="0.5", lw=0.8)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(
        f"{row['policy']} on {row['scenario']}: post-onset RMSE {_fmt(row['rmse_post_onset'])}"
        f" rad, detection {_fmt(row['detection_time'])} s"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)


# --------------------------------------------------------------------------------------------
# Figures of the evaluation protocol
# --------------------------------------------------------------------------------------------


def _errorbars(ax: Any, entries: Sequence[dict[str, float]], y: Sequence[float], **kw: Any) -> None:
    """Horizontal point estimates with their intervals."""
    x, err = _bars(entries)
    ax.errorbar(x, y, xerr=err, fmt="o", capsize=4, **kw)


def _bars(entries: Sequence[dict[str, float]]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Points and their (below, above) error-bar lengths.

    A percentile interval need not contain its point estimate (and a zero-width one can sit
    a rounding error beside it); matplotlib refuses negative lengths, so they are drawn as 0.
    """
    x = np.array([e["point"] for e in entries])
    below = np.maximum(x - np.array([e["low"] for e in entries]), 0.0)
    above = np.maximum(np.array([e["high"] for e in entries]) - x, 0.0)
    return x, [below, above]


def plot_intervals(report: dict[str, Any], path: Path) -> None:
    """IQM and mean per method, with both intervals, over all, fault-free and faulted scenarios.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    methods = list(report["runs"])
    groups = [g for g in MAIN_GROUPS if g in report["groups"]]
    fig = Figure(figsize=(4.2 * len(groups), 1.2 + 0.9 * len(methods) * 2))
    axes = np.atleast_2d(fig.subplots(2, len(groups), squeeze=False))
    y = np.arange(len(methods), dtype=float)
    for col, group in enumerate(groups):
        for row, stat in enumerate(("iqm", "mean")):
            ax = axes[row, col]
            for key, dy, color, label in (
                ("aggregates", -0.12, "tab:blue", "CI over runs"),
                ("aggregates_scenario_bootstrap", 0.12, "tab:orange", "CI over runs + scenarios"),
            ):
                entries = [report[key][group][m][stat] for m in methods]
                _errorbars(ax, entries, y + dy, color=color, label=label)
            ax.set_yticks(y, methods)
            ax.invert_yaxis()
            ax.set_xscale("log")
            n = len(report["groups"][group])
            ax.set_title(f"{stat.upper()}, {group} ({n} scenarios)", fontsize=10)
            ax.grid(True, axis="x", alpha=0.3)
            if row == 1:
                ax.set_xlabel("score (rad)")
    axes[0, 0].legend(fontsize=8, loc="best")
    counts = ", ".join(f"{m}: {len(r)}" for m, r in report["runs"].items())
    fig.suptitle(f"95 % stratified-bootstrap CIs; runs per method: {counts}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_breakdown(report: dict[str, Any], path: Path) -> None:
    """IQM per method in every group of scenarios, with the run-bootstrap interval.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    methods = list(report["runs"])
    groups = list(report["groups"])
    fig = Figure(figsize=(max(7.0, 0.9 * len(groups) + 2.0), 4.5))
    ax = fig.subplots()
    x = np.arange(len(groups), dtype=float)
    width = 0.8 / max(1, len(methods))
    for k, method in enumerate(methods):
        v, err = _bars([report["aggregates"][g][method]["iqm"] for g in groups])
        ax.errorbar(x - 0.4 + width * (k + 0.5), v, yerr=err, fmt="o", capsize=3, label=method)
    ax.set_xticks(x, [f"{g}\n({len(report['groups'][g])})" for g in groups], fontsize=7)
    ax.set_yscale("log")
    ax.set_ylabel("IQM score (rad)")
    ax.set_title("IQM by group of scenarios (95 % CI over runs)", fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=min(3, len(methods)))
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_improvement(report: dict[str, Any], path: Path) -> None:
    """Probabilities of improvement per pair, over all, fault-free and faulted scenarios.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    fig = Figure(figsize=(7.0, 4.0))
    ax = fig.subplots()
    if not report["improvement"]:
        ax.text(0.5, 0.5, "no pair of methods", ha="center", transform=ax.transAxes)
    else:
        groups = [g for g in MAIN_GROUPS if g in report["improvement"]]
        names = list(report["improvement"][groups[0]])
        y = np.arange(len(names), dtype=float)
        for k, group in enumerate(groups):
            entries = [report["improvement"][group][n] for n in names]
            _errorbars(ax, entries, y + 0.15 * (k - 1), label=group)
        ax.set_yticks(y, [n.replace(">", " better than ") for n in names], fontsize=8)
        ax.invert_yaxis()
        ax.axvline(0.5, color="0.5", lw=0.8)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel("P(X better than Y), 95 % CI over runs")
        ax.legend(fontsize=8)
        ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_profiles(report: dict[str, Any], path: Path) -> None:
    """Performance profiles over all scenarios: fraction of scores at most tau, with CIs.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    taus = np.array(report["profiles"]["taus"])
    fig = Figure(figsize=(7.0, 4.5))
    ax = fig.subplots()
    for method, p in report["profiles"]["methods"].items():
        (line,) = ax.plot(taus, p["profile"], lw=1.6, label=method)
        ax.fill_between(taus, p["low"], p["high"], color=line.get_color(), alpha=0.15)
    ax.set_xscale("log")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(r"$\tau$ (rad)")
    ax.set_ylabel(r"fraction of runs x scenarios with score $\leq \tau$")
    ax.set_title("Performance profiles, all scenarios (95 % CI over runs)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_paired(report: dict[str, Any], path: Path) -> None:
    """Per-scenario paired differences X - Y, sorted, one panel per pair.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    pairs = list(report["paired"])
    faulted = set(report["groups"].get("faulted", []))
    fig = Figure(figsize=(7.0, 2.4 * max(1, len(pairs)) + 0.6))
    axes = fig.subplots(max(1, len(pairs)), 1, squeeze=False)[:, 0]
    if not pairs:
        axes[0].text(0.5, 0.5, "no pair of methods", ha="center", transform=axes[0].transAxes)
    for ax, name in zip(axes, pairs, strict=False):
        p = report["paired"][name]
        items = sorted(p["per_scenario"].items(), key=lambda kv: kv[1])
        colors = ["tab:red" if s in faulted else "tab:green" for s, _ in items]
        ax.bar(np.arange(len(items)), [d for _, d in items], color=colors, width=0.9)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_yscale("symlog", linthresh=1e-2)
        m = p["mean"]
        ax.set_title(
            f"{name.replace('-', ' - ', 1)}: mean {m['point']:.3g} [{m['low']:.3g}, "
            f"{m['high']:.3g}] rad, X better on {100 * p['x_better']:.0f} %",
            fontsize=8,
        )
        ax.set_ylabel("difference (rad)", fontsize=8)
        ax.set_xticks([])
    axes[-1].set_xlabel(
        "scenarios, sorted by the difference (< 0: X better); red: faulted, green: fault-free"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = _cli.parser(__doc__)
    _cli.add_out(parser, "results/compare")
    parser.add_argument(
        "--random",
        type=_cli.count(_cli.MAX_EPISODES // 10, "scenarios, each run by every method", 0),
        default=50,
        help="number of random scenarios",
    )
    _cli.add_seed(parser, what="seed of the random scenarios")
    _cli.add_duration(parser)
    _cli.add_jobs(parser)
    parser.add_argument(
        "--policies", nargs="+", default=None, help="method names (default: all available)"
    )
    parser.add_argument(
        "--policy-dirs", nargs="+", default=[], type=Path,
        help="learned-policy folders (model.zip + config.json) beyond the shipped ones; a "
        "folder whose config.json names a \"method\" is one more run of that method",
    )  # fmt: skip
    parser.add_argument(
        "--scenarios", nargs="+", default=None, help="run only these suite scenarios (by name)"
    )
    parser.add_argument(
        "--reps", type=_cli.count(_cli.MAX_BOOTSTRAP_REPS, "bootstrap replications held in memory"),
        default=DEFAULT_REPS,
        help=f"bootstrap replications of every interval (default: {DEFAULT_REPS})",
    )  # fmt: skip
    parser.add_argument(
        "--bootstrap-seed", type=_cli.nonnegative_int, default=0,
        help="seed of the bootstrap (default: 0)",
    )  # fmt: skip
    parser.add_argument(
        "--resume", action="store_true",
        help="reuse the episodes finished in --out/jobs by an earlier (killed) run",
    )  # fmt: skip
    _cli.add_backend(parser)
    _cli.add_no_progress(parser)
    args = parser.parse_args(argv)
    if args.reps < 10:
        parser.error(f"argument --reps: must be >= 10, got {args.reps}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison and write results.json, protocol.json, summary.md and the figures.

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        Exit status, 0.
    """
    args = _parse(argv)
    available = available_methods(args.policy_dirs)
    policies = list(available) if args.policies is None else list(dict.fromkeys(args.policies))
    unknown = [p for p in policies if p not in available]
    if unknown:
        raise ValueError(f"unknown policies {unknown}; available: {list(available)}")
    suite = build_suite(args.random, args.seed, args.duration)
    if args.scenarios is not None:
        names = {s.name for s in suite}
        missing = [n for n in args.scenarios if n not in names]
        if missing:
            raise ValueError(f"unknown scenarios {missing}; the suite has {sorted(names)}")
        suite = [s for s in suite if s.name in set(args.scenarios)]
    jobs = comparison_jobs(
        suite, {p: available[p] for p in policies}, args.duration, series_for=[PLOT_SCENARIO]
    )
    store = Path(args.out) / "jobs"  # beside the staged results, kept across runs
    # From here the manifest says "unfinished"; the files are staged, renamed in at the end.
    outputs = OutputRun(
        args.out, "flexarm-compare", args, results=RESULT_FILES,
        seeds={"suite": args.seed, "reset": RESET_SEED, "bootstrap": args.bootstrap_seed},
    ).start()  # fmt: skip
    out = outputs.stage
    if not args.resume and store.is_dir():
        for stale in store.glob("*.pkl"):
            stale.unlink()
    start = time.perf_counter()
    n_jobs = min(args.jobs, max(1, len(jobs)))
    with _cli.backend(args):
        rows = run_comparison(jobs, n_jobs, progress=not args.no_progress, store=store)
    wall = time.perf_counter() - start

    for row in rows:
        if "series" in row:
            plot_case1(row, out / f"case1_{row['run']}.png")
    # Each row records the seeds it was run with (the suite's draws, the episode's reset).
    seeds = {"suite_seed": args.seed, "reset_seed": RESET_SEED}
    table_rows = [{**{k: row[k] for k in ROW_KEYS}, **seeds} for row in rows]
    (out / "results.json").write_text(json.dumps(table_rows, indent=1, allow_nan=False) + "\n")
    backend = "" if not (args.ray or args.address) else f" on Ray ({args.address or 'local'})"
    meta = {
        "duration": args.duration,
        "seed": args.seed,
        "n_random": sum(s.name.startswith("random_") for s in suite),
        "wall_time": wall,
        "jobs": n_jobs,
        "backend_note": backend,
    }
    start = time.perf_counter()
    flavours = method_flavours(args.policy_dirs)
    report = evaluation_report(
        table_rows, suite, policies, default_pairs({m: flavours[m] for m in policies
                                                    if m in flavours}),
        reps=args.reps, seed=args.bootstrap_seed,
    )  # fmt: skip
    # The headline claim's criteria for every residual-using method with a blind partner,
    # the best (lowest faulted IQM) first.
    headline = headline_method(report, flavours)
    checks_md = ""
    if headline is not None:
        report["headline"] = {"method": headline[0], "blind": headline[1]}
        others = [pair for pair in residual_methods(report, flavours) if pair != headline]
        report["headline_checks"] = {}
        for method, blind in [headline, *others]:
            checks = headline_checks(report, method, blind)
            report["headline_checks"][method] = checks
            checks_md += "\n" + checks_markdown(method, checks)
    (out / "protocol.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    summary = (
        summary_markdown(table_rows, policies, meta) + "\n" + report_markdown(report) + checks_md
    )
    (out / "summary.md").write_text(summary)
    plot_boxplot(table_rows, policies, out / "boxplot_post_fault_rmse.png")
    plot_intervals(report, out / "protocol_intervals.png")
    plot_breakdown(report, out / "protocol_breakdown.png")
    plot_improvement(report, out / "protocol_improvement.png")
    plot_profiles(report, out / "protocol_profiles.png")
    plot_paired(report, out / "protocol_paired.png")
    protocol_time = time.perf_counter() - start
    outputs.finish(
        record={"episodes": len(rows), "wall_time_s": wall, "jobs": n_jobs,
                "runs": report["runs"], "protocol_time_s": protocol_time}
    )  # fmt: skip
    print(summary)
    episode = np.mean([r["wall_time"] for r in rows]) if rows else math.nan
    print(
        f"{len(rows)} episodes in {wall:.1f} s wall time ({n_jobs} job(s){backend}, "
        f"{episode:.2f} s per episode in a worker); protocol and figures in "
        f"{protocol_time:.1f} s; files in {outputs.out}"
    )
    return 0


def cli() -> int:
    """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
    return _cli.run(main)


if __name__ == "__main__":
    raise SystemExit(cli())
