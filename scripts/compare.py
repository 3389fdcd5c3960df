"""Fault-aware comparison of every policy over a suite of fault and contact scenarios.

The library is :mod:`flexarm_gym.agents.experiments.evaluation` (the policies, the suite, the
metrics and the isolation rule are described there):
:func:`~flexarm_gym.agents.experiments.evaluation.build_suite`,
:func:`~flexarm_gym.agents.experiments.evaluation.comparison_jobs`,
:func:`~flexarm_gym.agents.experiments.evaluation.run_comparison` (or
:func:`~flexarm_gym.agents.experiments.evaluation.compare_episode` for one episode) and
:func:`~flexarm_gym.agents.experiments.evaluation.policy_summary`. This script parses the arguments
and writes the files.

Without ``--policies`` the methods are every available one and, once their episodes have run,
the headline method (the residual-using one of lowest faulted IQM) with the shield of
``--headline-shield`` (default ``shield_arm``, docs/guides/recovery.md), a method of its own
(``<headline>+shield_arm``) in every table, its criteria beside the headline's.

Every run (training seed) of every method is scored on the held-out suite; the evaluation
protocol (:mod:`flexarm_gym.agents.experiments.protocol`, rliable) aggregates the runs: IQM and mean
with 95 % stratified-bootstrap intervals, probabilities of improvement, performance profiles,
paired per-scenario differences, by group of scenarios.

Outputs in ``--out``: ``manifest.json`` (:mod:`flexarm_gym.agents.experiments.outputs`: the command,
seeds, git commit, times; ``"finished": true`` only once every file is in place),
``results.json`` (the rows, each with the suite's seed), ``protocol.json`` (the protocol's
numbers), ``summary.md`` (the leaderboard, then the headline criteria met or not),
``leaderboard.md`` (the leaderboard alone, a table under a one-line caption), ``details.md``
(per-policy metrics, per-run paper-case tables, every protocol table, each method's
criteria with the measured values), ``boxplot_post_fault_rmse.png`` (post-onset RMSE per
method over the random suite), ``case1_<method>.png`` (paper-style time plots of each
method's median run on paper case 1: theta_c vs reference, commanded vs delivered torque,
residuals vs the threshold; only those episodes keep their series, run after the batched
ones), and the protocol's figures: ``protocol_intervals.png`` (IQM and mean with their
intervals), ``protocol_breakdown.png`` (IQM by group), ``protocol_improvement.png``,
``protocol_profiles.png`` and ``protocol_paired.png``. The console prints the leaderboard,
the verdict on the headline claim and where the files are.
``jobs/`` keeps every finished episode's row: ``--resume`` reuses them (a killed run resumes
where it was), otherwise they are cleared first.

``--ray`` runs the episodes on a local Ray with ``--jobs`` CPUs, ``--address HOST:PORT`` on a
running Ray cluster (the README says how to start one); the numbers are the same as with
local processes.

Usage::

    flexarm-compare [--out results/compare] [--random 50] [--seed 0]
        [--duration 30] [--jobs 2] [--policies METHOD...]
        [--policy-dirs DIR...] [--scenarios NAME...] [--no-recovery] [--reps 2000]
        [--bootstrap-seed 0] [--headline-shield shield_arm]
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

from flexarm_gym.agents.experiments import cli as _cli

try:  # the optional dependencies: one line naming the extras when one is missing
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    from flexarm_gym.agents.experiments.evaluation import (
        RESET_SEED,
        ROW_KEYS,
        ComparisonJob,
        available_methods,
        build_suite,
        comparison_jobs,
        handback_jobs,
        method_flavours,
        policy_summary,
        run_comparison,
        shielded_methods,
    )
    from flexarm_gym.agents.experiments.outputs import OutputRun
    from flexarm_gym.agents.experiments.protocol import (
        CRITERIA,
        DEFAULT_REPS,
        MAIN_GROUPS,
        checks_markdown,
        criteria_markdown,
        default_pairs,
        evaluation_report,
        handback_candidates,
        headline_checks,
        headline_method,
        leaderboard,
        leaderboard_markdown,
        median_runs,
        provisional_headline,
        report_markdown,
        residual_methods,
        safety_markdown,
    )
    from flexarm_gym.agents.residual_policy import SHIELD_VARIANTS
except ModuleNotFoundError as _err:
    _cli.exit_missing_extras("flexarm-compare", ("rl", "plots", "eval"), _err)

#: The shield of the headline's shielded run in the default comparison (``--headline-shield``):
#: the whole-arm error shield, the variant that ended no episode comp_pd keeps on the project
#: suite and held-out seed 4242 (docs/guides/recovery.md).
HEADLINE_SHIELD = "shield_arm"

#: The scenario whose time series are kept and plotted.
PLOT_SCENARIO = "paper_case_1"

#: Sampling period of the plotted series (s).
PLOT_PERIOD = 0.01

#: The files a run writes into ``--out`` (an earlier run's are moved into ``previous/``).
RESULT_FILES = (
    "results.json", "protocol.json", "summary.md", "leaderboard.md", "details.md",
    "boxplot_post_fault_rmse.png", "case1_*.png", "protocol_*.png",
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


def details_markdown(
    rows: list[dict[str, Any]], policies: Sequence[str], meta: dict[str, Any]
) -> str:
    """The detailed tables: per-policy aggregates and per-run paper-case tables.

    Args:
        rows: All result rows.
        policies: Policy names, in table order.
        meta: Run parameters shown in the header (``duration``, ``seed``, ``n_random``,
            ``wall_time``, ``jobs``).

    Returns:
        The markdown text.
    """
    lines = [
        "# Policy comparison: details",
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
    """Box plots of the post-onset RMSE per policy over the random suite, one row each.

    Args:
        rows: All result rows.
        policies: Policy names, in plot order (top to bottom).
        path: PNG file written.
    """
    random_rows = [r for r in rows if r["scenario"].startswith("random_")]
    data = [_values([r for r in random_rows if r["policy"] == p], "rmse_post_onset")
            for p in policies]  # fmt: skip
    fig = Figure(figsize=(8.0, _height(len(policies), 0.32, 1.4)))
    ax = fig.subplots()
    if any(data):
        ax.boxplot([d if d else [math.nan] for d in data], orientation="horizontal",
                   showfliers=True, flierprops={"markersize": 3})  # fmt: skip
        ax.set_yticks(range(1, len(policies) + 1), list(policies), fontsize=8)
        ax.invert_yaxis()
        positive = [x for d in data for x in d if x > 0]
        if positive and max(positive) / min(positive) > 100:
            _log_x(ax)
    else:
        ax.text(0.5, 0.5, "no random scenario with events", ha="center", transform=ax.transAxes)
    scenarios = len({r["scenario"] for r in random_rows if r["rmse_post_onset"] is not None})
    ax.set_xlabel(r"post-onset RMSE of $\theta_c$ (rad)")
    ax.set_title(f"Post-onset RMSE, random suite: {scenarios} scenarios with events\n(all "
                 "runs of a method pooled)", fontsize=10)  # fmt: skip
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)


def plot_case1(row: dict[str, Any], path: Path, n_runs: int = 1) -> None:
    """Paper-style time plots of one run on case 1 (a method's median run).

    Args:
        row: A row of :func:`flexarm_gym.agents.experiments.evaluation.compare_episode` with
            ``"series"``.
        path: PNG file written.
        n_runs: The method's number of runs (the title says which of them this is).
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
    which = f"run {row['run']}, the median of {n_runs} by this RMSE; " if n_runs > 1 else ""
    fig.suptitle(
        f"{row['policy']} on {row['scenario']}: post-onset RMSE {_fmt(row['rmse_post_onset'])}"
        f" rad\n({which}detection at {_fmt(row['detection_time'])} s)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)


# --------------------------------------------------------------------------------------------
# Figures of the evaluation protocol
# --------------------------------------------------------------------------------------------

#: Saved resolution of every figure (dots per inch); the figure sizes keep them under about
#: 1000 px tall at this resolution.
DPI = 100


def _errorbars(ax: Any, entries: Sequence[dict[str, float]], y: Sequence[float], **kw: Any) -> None:
    """Horizontal point estimates with their intervals."""
    x, err = _bars(entries)
    ax.errorbar(x, y, xerr=err, fmt="o", capsize=3, ms=4, **kw)


def _bars(entries: Sequence[dict[str, float]]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Points and their (below, above) error-bar lengths.

    A percentile interval need not contain its point estimate (and a zero-width one can sit
    a rounding error beside it); matplotlib refuses negative lengths, so they are drawn as 0.
    """
    x = np.array([e["point"] for e in entries])
    below = np.maximum(x - np.array([e["low"] for e in entries]), 0.0)
    above = np.maximum(np.array([e["high"] for e in entries]) - x, 0.0)
    return x, [below, above]


def _log_x(ax: Any) -> None:
    """Log scale with ticks at 1, 2 and 5 per decade, plainly labelled, no minor labels.

    matplotlib labels the minor ticks of an axis spanning less than a decade, and those
    labels overlap; these ticks are few enough to read.
    """
    ax.set_xscale("log")
    axis = ax.xaxis
    axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _run_counts(runs: dict[str, list[str]]) -> str:
    """'5 runs each, but pd 1, comp_pd 1, ...': the run counts in one short phrase."""
    counts = {m: len(r) for m, r in runs.items()}
    common = max(set(counts.values()), key=list(counts.values()).count)
    others = ", ".join(f"{m} {n}" for m, n in counts.items() if n != common)
    return f"{common} runs per method" + (f" ({others})" if others else "")


def _height(n_rows: int, per_row: float = 0.26, extra: float = 1.6) -> float:
    """A figure height (in) for ``n_rows`` labelled rows, at most 9.8 in (980 px at DPI)."""
    return min(9.8, extra + per_row * max(1, n_rows))


def plot_intervals(report: dict[str, Any], path: Path) -> None:
    """IQM and mean per method, with both intervals, over all, fault-free and faulted scenarios.

    One row per method (shared by the panels), one panel per statistic and group.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    methods = list(report["runs"])
    groups = [g for g in MAIN_GROUPS if g in report["groups"]]
    panels = [(stat, g) for stat in ("iqm", "mean") for g in groups]
    fig = Figure(figsize=(3.0 + 2.3 * len(panels), _height(len(methods), 0.4, 1.8)))
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    y = np.arange(len(methods), dtype=float)
    for ax, (stat, group) in zip(axes, panels, strict=True):
        for key, dy, color, label in (
            ("aggregates", -0.15, "tab:blue", "95 % CI over runs"),
            ("aggregates_scenario_bootstrap", 0.15, "tab:orange", "over runs + scenarios"),
        ):
            entries = [report[key][group][m][stat] for m in methods]
            _errorbars(ax, entries, y + dy, color=color, label=label)
        _log_x(ax)
        ax.tick_params(axis="x", labelsize=8, labelrotation=45)
        n = len(report["groups"][group])
        ax.set_title(f"{stat.upper()}, {group.replace('_', '-')}\n({n} scenarios)", fontsize=9)
        ax.grid(True, axis="x", alpha=0.3)
        ax.set_xlabel("score (rad)", fontsize=8)
    axes[0].set_yticks(y, methods, fontsize=8)
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.suptitle(f"IQM and mean score, lower is better; {_run_counts(report['runs'])}",
                 fontsize=10)  # fmt: skip
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, dpi=DPI)


def plot_breakdown(report: dict[str, Any], path: Path) -> None:
    """IQM per method (rows) in every group of scenarios (columns), as a coloured table.

    The colour is the IQM relative to comp_pd's in the same group (log scale: green lower,
    red higher), so each column ranks the methods whatever its scale; the text is the IQM
    (rad).

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    methods = list(report["runs"])
    groups = list(report["groups"])
    iqm = np.array([[report["aggregates"][g][m]["iqm"]["point"] for g in groups]
                    for m in methods])  # fmt: skip
    reference = "comp_pd" if "comp_pd" in methods else methods[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log2(iqm / iqm[methods.index(reference)])
    fig = Figure(figsize=(3.0 + 0.72 * len(groups), _height(len(methods), 0.36, 2.2)))
    ax = fig.subplots()
    image = ax.imshow(np.nan_to_num(ratio), cmap="RdYlGn_r", vmin=-2.0, vmax=2.0, aspect="auto")
    # The colour map's ends are dark: their figures in white, to stay readable.
    dark = np.abs(np.clip(np.nan_to_num(ratio), -2.0, 2.0)) > 1.2
    for i in range(len(methods)):
        for j in range(len(groups)):
            ax.text(j, i, f"{iqm[i, j]:.2g}", ha="center", va="center", fontsize=7,
                    color="white" if dark[i, j] else "black")  # fmt: skip
    labels = [f"{g.removeprefix('kind:')} ({len(report['groups'][g])})" for g in groups]
    ax.set_xticks(range(len(groups)), labels, fontsize=7, rotation=45, ha="right")
    ax.set_yticks(range(len(methods)), methods, fontsize=8)
    bar = fig.colorbar(image, ax=ax, fraction=0.03, pad=0.02)
    bar.set_label(f"log2(IQM / {reference}'s IQM)", fontsize=8)
    bar.ax.tick_params(labelsize=7)
    ax.set_title("IQM score (rad) by group of scenarios (scenario count); colour: relative to "
                 f"{reference}", fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)


def _pair_label(name: str, sep: str) -> str:
    return name.replace(sep, " vs ", 1)


def plot_improvement(report: dict[str, Any], path: Path) -> None:
    """Probabilities of improvement per pair, on the faulted and on all scenarios.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    names = list(next(iter(report["improvement"].values()))) if report["improvement"] else []
    fig = Figure(figsize=(8.5, _height(len(names), 0.22, 1.4)))
    ax = fig.subplots()
    if not names:
        ax.text(0.5, 0.5, "no pair of methods", ha="center", transform=ax.transAxes)
    else:
        groups = [g for g in ("faulted", "all") if g in report["improvement"]]
        y = np.arange(len(names), dtype=float)
        for k, (group, color) in enumerate(zip(groups, ("tab:red", "tab:gray"), strict=False)):
            entries = [report["improvement"][group][n] for n in names]
            _errorbars(ax, entries, y + 0.18 * (k - 0.5), color=color, label=f"{group} scenarios")
        ax.set_yticks(y, [_pair_label(n, ">") for n in names], fontsize=7)
        ax.set_ylim(len(names) - 0.5, -0.5)
        ax.axvline(0.5, color="0.4", lw=0.8)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel("P(X better than Y), 95 % CI over runs", fontsize=9)
        fig.legend(fontsize=8, loc="lower center", ncol=2, frameon=False)
        ax.grid(True, axis="x", alpha=0.3)
    ax.set_title("Probability of improvement of X over Y\n(> 0.5: X better)", fontsize=10,
                 loc="left")  # fmt: skip
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=DPI)


def _highlighted(report: dict[str, Any]) -> list[str]:
    """The methods a figure draws in colour: the baselines and the headline pair."""
    head = report.get("headline", {})
    keep = ["pd", "comp_pd", head.get("blind"), head.get("method")]
    return [m for m in dict.fromkeys(keep) if m in report["runs"]]


def plot_profiles(report: dict[str, Any], path: Path) -> None:
    """Performance profiles over all scenarios: fraction of scores at most tau, with CIs.

    The baselines and the headline method and its blind partner in colour with their
    intervals, every other method as a thin grey line.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    taus = np.array(report["profiles"]["taus"])
    profiles = report["profiles"]["methods"]
    shown = _highlighted(report)
    fig = Figure(figsize=(8.0, 4.8))
    ax = fig.subplots()
    others = [m for m in profiles if m not in shown]
    for k, method in enumerate(others):
        ax.plot(taus, profiles[method]["profile"], color="0.7", lw=0.8,
                label="other methods" if k == 0 else None)  # fmt: skip
    for method, color in zip(shown, ("k", "tab:orange", "tab:blue", "tab:green"), strict=False):
        p = profiles[method]
        ax.plot(taus, p["profile"], lw=1.8, color=color, label=method)
        ax.fill_between(taus, p["low"], p["high"], color=color, alpha=0.2)
    _log_x(ax)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(r"$\tau$ (rad)")
    ax.set_ylabel(r"fraction of runs x scenarios, score $\leq \tau$")
    ax.set_title("Performance profiles, all scenarios (95 % CI over runs); higher is better",
                 fontsize=10)  # fmt: skip
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)


def plot_paired(report: dict[str, Any], path: Path) -> None:
    """Per-scenario paired differences X - Y, one row per pair, with the mean's interval.

    Each dot is one scenario's difference of the run-mean scores (red: faulted, green:
    fault-free); the black bar is the mean difference with its 95 % interval.

    Args:
        report: From :func:`flexarm_gym.agents.experiments.protocol.evaluation_report`.
        path: PNG file written.
    """
    pairs = list(report["paired"])
    faulted = set(report["groups"].get("faulted", []))
    fig = Figure(figsize=(8.5, _height(len(pairs), 0.22, 1.6)))
    ax = fig.subplots()
    if not pairs:
        ax.text(0.5, 0.5, "no pair of methods", ha="center", transform=ax.transAxes)
    for i, name in enumerate(pairs):
        p = report["paired"][name]
        items = list(p["per_scenario"].items())
        ax.scatter([d for _, d in items], np.full(len(items), float(i)), s=6, alpha=0.6,
                   c=["tab:red" if s in faulted else "tab:green" for s, _ in items],
                   linewidths=0)  # fmt: skip
        _errorbars(ax, [p["mean"]], [float(i)], color="k")
    ax.axvline(0.0, color="0.4", lw=0.8)
    ax.set_xscale("symlog", linthresh=1e-2)
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_yticks(range(len(pairs)), [_pair_label(n, "-") for n in pairs], fontsize=7)
    ax.set_ylim(max(1, len(pairs)) - 0.5, -0.5)
    ax.set_xlabel("X - Y per scenario (rad, symlog; < 0: X better)", fontsize=9)
    marks = [Line2D([], [], ls="", marker="o", ms=4, color=c, label=t) for c, t in
             (("tab:red", "a faulted scenario"), ("tab:green", "fault-free"),
              ("k", "mean, 95 % CI"))]  # fmt: skip
    fig.legend(handles=marks, fontsize=8, loc="lower center", ncol=3, frameon=False)
    ax.set_title("Paired differences of the\nrun-mean scores, all scenarios", fontsize=10,
                 loc="left")  # fmt: skip
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    fig.savefig(path, dpi=DPI)


# --------------------------------------------------------------------------------------------
# The protocol, the tables and the figures of a finished set of episodes
# --------------------------------------------------------------------------------------------


def leaderboard_caption(report: dict[str, Any], meta: dict[str, Any]) -> str:
    """The leaderboard's one-line caption: the suite, its seeds, the runs and the intervals."""
    n_runs = sum(len(r) for r in report["runs"].values())
    return (
        f"**Leaderboard** ({len(report['groups']['all'])} scenarios: the paper's cases, "
        f"fault_free and {meta['n_random']} random draws, suite seed {meta['seed']}, reset seed "
        f"{RESET_SEED}, {meta['duration']:g} s episodes; {n_runs} runs of "
        f"{len(report['runs'])} methods). Score: RMSE of theta_c (rad) after the first onset, "
        f"lower is better; IQM over runs x scenarios with {round(100 * report['confidence'])} % "
        f"stratified-bootstrap CIs over runs ({report['reps']} replications, seed "
        f"{report['seed']}); P on the faulted scenarios; cases: mean over runs; terminations: "
        "the termination criterion's count per run (the recovery group apart, those on a "
        "scenario every run terminated or that the run handed back at the first onset repeats "
        "left out)."
    )


def summary_text(
    meta: dict[str, Any], board_md: str, criteria_md: str, report: dict[str, Any]
) -> str:
    """summary.md: the leaderboard, then the headline criteria, met or not."""
    single = [m for m, r in report["runs"].items() if len(r) < 2]
    lines = [
        "# Policy comparison",
        "",
        f"{meta['episodes']} episodes in {meta['wall_time']:.1f} s wall time with "
        f"{meta['jobs']} job(s){meta.get('backend_note', '')}.",
        "",
        board_md.rstrip("\n"),
    ]
    if single:
        lines += [
            "",
            f"{', '.join(single)}: one run each, so their intervals over runs have zero width "
            "(seed-to-seed variation is not measured; see details.md).",
        ]
    if criteria_md:
        head = report["headline"]
        lines += [
            "",
            '## The headline claim "the residual helps the learner", criterion by criterion',
            "",
            f"Best residual-using method (lowest faulted IQM): {head['method']}, against "
            f"{head['blind']}. Each criterion with what was measured: details.md.",
            "",
            criteria_md.rstrip("\n"),
        ]
    safety = safety_markdown(report)
    if safety:
        lines += ["", safety.rstrip("\n")]
    lines += [
        "",
        "details.md: per-policy metrics (detection, isolation, torque), the per-run paper-case "
        "tables, every table of the evaluation protocol and each method's criteria with the "
        "measured values. protocol.json: every number.",
    ]
    return "\n".join(lines) + "\n"


def write_results(
    out: Path,
    rows: list[dict[str, Any]],
    series_rows: Sequence[dict[str, Any]],
    suite: Sequence[Any],
    policies: Sequence[str],
    flavours: dict[str, tuple[str, str]],
    meta: dict[str, Any],
    reps: int = DEFAULT_REPS,
    seed: int = 0,
    handback: Sequence[dict[str, Any]] = (),
) -> tuple[dict[str, Any], str]:
    """Run the protocol on the rows and write every file but the manifest into ``out``.

    Args:
        out: The folder written (the run's stage).
        rows: Every episode's row (keys :data:`ROW_KEYS` and the seeds).
        series_rows: Rows with ``"series"``, one per method (:func:`plot_case1`).
        suite: The scenarios.
        policies: The methods, in table order.
        flavours: learned method -> (training group, flavour).
        meta: ``duration``, ``seed``, ``n_random``, ``wall_time``, ``jobs``, ``episodes``,
            optionally ``backend_note``.
        reps: Bootstrap replications of every interval.
        seed: Seed of every bootstrap.
        handback: The handed-back rows of the learned runs that terminated or broke the
            no-regret bound (:func:`~flexarm_gym.agents.experiments.evaluation.handback_rows`).

    Returns:
        (the protocol's report, the console's text: the leaderboard and the verdict).
    """
    mine = {m: flavours[m] for m in policies if m in flavours}
    report = evaluation_report(
        rows, suite, policies, default_pairs(mine), reps=reps, seed=seed, handback=handback
    )
    # The headline claim's criteria for every residual-using method with a blind partner,
    # the best (lowest faulted IQM) first.
    headline = headline_method(report, mine)
    checks_md = ""
    if headline is not None:
        report["headline"] = {"method": headline[0], "blind": headline[1]}
        others = [pair for pair in residual_methods(report, mine) if pair != headline]
        report["headline_checks"] = {}
        for method, blind in [headline, *others]:
            checks = headline_checks(report, method, blind)
            report["headline_checks"][method] = checks
            checks_md += "\n" + checks_markdown(method, checks)
    (out / "protocol.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    board_md = ""
    if "faulted" in report["groups"] and "fault_free" in report["groups"]:
        board = leaderboard(report, mine)
        board_md = leaderboard_markdown(board, leaderboard_caption(report, meta))
        (out / "leaderboard.md").write_text(board_md)
    criteria_md = criteria_markdown(report.get("headline_checks", {})) if checks_md else ""
    (out / "summary.md").write_text(summary_text(meta, board_md, criteria_md, report))
    details = details_markdown(rows, policies, meta) + "\n" + report_markdown(report) + checks_md
    (out / "details.md").write_text(details)

    plot_boxplot(rows, policies, out / "boxplot_post_fault_rmse.png")
    for row in series_rows:
        plot_case1(row, out / f"case1_{row['policy']}.png", len(report["runs"][row["policy"]]))
    plot_intervals(report, out / "protocol_intervals.png")
    plot_breakdown(report, out / "protocol_breakdown.png")
    plot_improvement(report, out / "protocol_improvement.png")
    plot_profiles(report, out / "protocol_profiles.png")
    plot_paired(report, out / "protocol_paired.png")

    console = [board_md.rstrip("\n") or "(no leaderboard: the suite lacks a faulted or a "
               "fault-free scenario)"]  # fmt: skip
    # The best one, and the same method with (or without) a shield; every method's criteria
    # are in summary.md.
    checked = report.get("headline_checks", {})
    best = report.get("headline", {}).get("method", "")
    for method, checks in checked.items():
        if method.partition("+")[0] != best.partition("+")[0]:
            continue
        failed = [CRITERIA[c["name"]] for c in checks if not c["passed"]]
        verdict = "all criteria met" if not failed else "not met: " + "; ".join(failed)
        console.append(f"Headline claim for {method} vs {report['headline']['blind']}: {verdict}.")
    return report, "\n".join(console)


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
        "--policies", nargs="+", default=None,
        help="method names (default: all available); a learned one with a shield suffix, "
        "e.g. ppo_blind_1m+shield, runs its runs with the supervisor of the correction "
        "(+shield, +shield_error, +shield_ident, +shield_rate, +shield_arm: "
        "docs/guides/recovery.md)",
    )  # fmt: skip
    parser.add_argument(
        "--policy-dirs", nargs="+", default=[], type=Path,
        help="learned-policy folders (model.zip + config.json) beyond the shipped ones; a "
        "folder whose config.json names a \"method\" is one more run of that method",
    )  # fmt: skip
    parser.add_argument(
        "--scenarios", nargs="+", default=None, help="run only these suite scenarios (by name)"
    )
    parser.add_argument(
        "--no-recovery", action="store_true",
        help="leave out the recovery group (a stuck or lost motor that recovers after a "
        "large error; scored in a group of its own, in no other group)",
    )  # fmt: skip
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
        "--headline-shield", default=HEADLINE_SHIELD, choices=[*SHIELD_VARIANTS, "none"],
        help="without --policies, also run the headline method (the residual-using one of "
        "lowest faulted IQM, picked from the other methods' episodes) with this shield, "
        f"scored as one more method (default: {HEADLINE_SHIELD}; none: not)",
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
    # A learned method with a shield suffix ("m+shield") runs m's runs, supervised.
    available = shielded_methods(policies, available)
    suite = build_suite(args.random, args.seed, args.duration, recovery=not args.no_recovery)
    if args.scenarios is not None:
        names = {s.name for s in suite}
        missing = [n for n in args.scenarios if n not in names]
        if missing:
            raise ValueError(f"unknown scenarios {missing}; the suite has {sorted(names)}")
        suite = [s for s in suite if s.name in set(args.scenarios)]
    jobs = comparison_jobs(suite, {p: available[p] for p in policies}, args.duration)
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
        # The default comparison also scores the headline with its shield: which method is
        # the headline is known only from the episodes, so its shielded runs come after them.
        if args.policies is None and args.headline_shield != "none":
            head = provisional_headline(rows, suite, method_flavours(args.policy_dirs, policies))
            if head is not None:
                name = f"{head[0]}+{args.headline_shield}"
                available.update(shielded_methods([name], available))
                policies.append(name)
                extra = comparison_jobs(suite, {name: available[name]}, args.duration)
                rows += run_comparison(
                    extra, min(n_jobs, len(extra)), progress=not args.no_progress, store=store
                )
        # The case-1 time series of each method's median run only: an episode that keeps its
        # series runs alone, not batched (about 20 times the time of a batched one), so one
        # per method rather than one per run. Its row is the batched one's (the same episode).
        picks = median_runs(rows, PLOT_SCENARIO)
        plot_jobs = [
            ComparisonJob(p, run.folder, case_1, float(args.duration), True, run.name)
            for case_1 in suite if case_1.name == PLOT_SCENARIO
            for p in policies if p in picks
            for run in available[p] if run.name == picks[p]
        ]  # fmt: skip
        series_rows = (
            run_comparison(plot_jobs, min(n_jobs, len(plot_jobs)), store=store)
            if plot_jobs else []
        )  # fmt: skip
        # The learned runs that terminated or broke the no-regret bound, again with the loop
        # handed back to its inner law at the first onset: what they repeat was set before any
        # fault existed.
        back = [
            job
            for method, names in handback_candidates(rows, suite, policies).items()
            for job in handback_jobs(
                method, available[method], [s for s in suite if s.name in set(names)],
                args.duration,
            )
        ]  # fmt: skip
        handback = run_comparison(back, min(n_jobs, max(1, len(back))), store=store)
    wall = time.perf_counter() - start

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
        "episodes": len(rows) + len(series_rows) + len(handback),
        "backend_note": backend,
    }
    start = time.perf_counter()
    report, console = write_results(
        out, table_rows, series_rows, suite, policies,
        method_flavours(args.policy_dirs, policies), meta, reps=args.reps, seed=args.bootstrap_seed,
        handback=handback,
    )  # fmt: skip
    protocol_time = time.perf_counter() - start
    outputs.finish(
        record={"episodes": meta["episodes"], "wall_time_s": wall, "jobs": n_jobs,
                "runs": report["runs"], "protocol_time_s": protocol_time}
    )  # fmt: skip
    episode = np.mean([r["wall_time"] for r in rows]) if rows else math.nan
    print(console)
    print(
        f"{meta['episodes']} episodes in {wall:.1f} s wall time ({n_jobs} job(s){backend}, "
        f"{episode:.2f} s per batched episode in a worker, {len(series_rows)} with the case-1 "
        f"series, {len(handback)} handed back at the first onset); protocol and figures in "
        f"{protocol_time:.1f} s"
    )
    print(
        f"Files in {outputs.out}: summary.md (leaderboard, criteria), leaderboard.md, "
        "details.md, protocol.json, results.json, case1_<method>.png, protocol_*.png"
    )
    return 0


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
