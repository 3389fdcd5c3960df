"""Fault-aware comparison of every policy over a suite of fault and contact scenarios.

The library is :mod:`flexarm_gym.agents.evaluation` (the policies, the suite, the metrics and
the isolation rule are described there): :func:`~flexarm_gym.agents.evaluation.build_suite`,
:func:`~flexarm_gym.agents.evaluation.comparison_jobs`,
:func:`~flexarm_gym.agents.evaluation.run_comparison` (or
:func:`~flexarm_gym.agents.evaluation.compare_episode` for one episode) and
:func:`~flexarm_gym.agents.evaluation.policy_summary`. This script parses the arguments and
writes the files.

Outputs in ``--out``: ``manifest.json`` (:mod:`flexarm_gym.agents.outputs`: the command,
seeds, git commit, times; ``"finished": true`` only once every file is in place),
``results.json`` (the rows, each with the suite's seed), ``summary.md``,
``boxplot_post_fault_rmse.png`` (post-onset RMSE per policy over the random suite) and
``case1_<policy>.png`` (paper-style time plots on paper case 1: theta_c vs reference,
commanded vs delivered torque, residuals vs the threshold; the time series are kept for case
1 only).

Usage::

    flexarm-compare [--out results/compare] [--random 50] [--seed 0]
        [--duration 30] [--jobs 2] [--policies pd comp_pd <learned names>...]
        [--policy-dirs DIR...] [--scenarios NAME...] [--no-progress]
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

from flexarm_gym.agents import cli as _cli
from flexarm_gym.agents.evaluation import (
    RESET_SEED,
    ROW_KEYS,
    available_policies,
    build_suite,
    comparison_jobs,
    policy_summary,
    run_comparison,
)
from flexarm_gym.agents.outputs import OutputRun

#: The scenario whose time series are kept and plotted.
PLOT_SCENARIO = "paper_case_1"

#: Sampling period of the plotted series (s).
PLOT_PERIOD = 0.01

#: The files a run writes into ``--out`` (an earlier run's are moved into ``previous/``).
RESULT_FILES = ("results.json", "summary.md", "boxplot_post_fault_rmse.png", "case1_*.png")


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
        f"{meta['n_random']}, seed={meta['seed']}); {len(rows)} episodes in "
        f"{meta['wall_time']:.1f} s wall time with {meta['jobs']} job(s).",
        "",
        "## Per policy (random suite)",
        "",
        "Post-onset RMSE of theta_c (rad, sqrt(mean(e1^2 + e2^2)) after the first onset) over the "
        "random scenarios with events; fault-free RMSE on the paper's trajectory without events; "
        "torque and saturation averaged over the random suite; detection rate over the random "
        "scenarios with events (detected at or after the onset); isolation accuracy over those "
        "where the monitor raised a label while an event was active (paper rule, see "
        "flexarm_gym.agents.evaluation).",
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

    by_key = {(r["policy"], r["scenario"]): r for r in rows}
    cases = [f"paper_case_{k}" for k in (1, 2, 3, 4)]
    cases = [c for c in cases if any(r["scenario"] == c for r in rows)]
    if cases:
        header = "| policy | " + " | ".join(cases) + " |"
        rule = "|---|" + "---|" * len(cases)
        lines += ["", "## Paper cases: post-onset RMSE (rad)", "", header, rule]
        for policy in policies:
            cells = [_fmt(by_key[(policy, c)]["rmse_post_onset"]) if (policy, c) in by_key
                     else "n/a" for c in cases]  # fmt: skip
            lines.append(f"| {policy} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "## Paper cases: detection delay (ms) / isolation correct",
            "",
            header,
            rule,
        ]
        for policy in policies:
            cells = []
            for c in cases:
                r = by_key.get((policy, c))
                if r is None:
                    cells.append("n/a")
                    continue
                delay = None if r["detection_delay"] is None else 1e3 * r["detection_delay"]
                iso = {True: "yes", False: "no", None: "n/a"}[r["isolation_correct"]]
                cells.append(f"{_fmt(delay, 3)} / {iso}")
            lines.append(f"| {policy} | " + " | ".join(cells) + " |")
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
        row: A row of :func:`flexarm_gym.agents.evaluation.compare_episode` with ``"series"``.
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
# CLI
# --------------------------------------------------------------------------------------------


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = _cli.parser(__doc__)
    _cli.add_out(parser, "results/compare")
    parser.add_argument(
        "--random", type=_cli.nonnegative_int, default=50, help="number of random scenarios"
    )
    _cli.add_seed(parser, what="seed of the random scenarios")
    _cli.add_duration(parser)
    _cli.add_jobs(parser)
    parser.add_argument(
        "--policies", nargs="+", default=None, help="policy names (default: all available)"
    )
    parser.add_argument(
        "--policy-dirs", nargs="+", default=[], type=Path,
        help="learned-policy folders (model.zip + config.json) beyond the shipped ones",
    )  # fmt: skip
    parser.add_argument(
        "--scenarios", nargs="+", default=None, help="run only these suite scenarios (by name)"
    )
    _cli.add_no_progress(parser)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the comparison and write results.json, summary.md and the figures.

    Args:
        argv: Command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        Exit status, 0.
    """
    args = _parse(argv)
    available = available_policies(args.policy_dirs)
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
    # From here the manifest says "unfinished"; the files are staged, renamed in at the end.
    outputs = OutputRun(
        args.out, "flexarm-compare", args, results=RESULT_FILES,
        seeds={"suite": args.seed, "reset": RESET_SEED},
    ).start()  # fmt: skip
    out = outputs.stage
    start = time.perf_counter()
    n_jobs = min(args.jobs, max(1, len(jobs)))
    rows = run_comparison(jobs, n_jobs, progress=not args.no_progress)
    wall = time.perf_counter() - start

    for row in rows:
        if "series" in row:
            plot_case1(row, out / f"case1_{row['policy']}.png")
    # Each row records the seeds it was run with (the suite's draws, the episode's reset).
    seeds = {"suite_seed": args.seed, "reset_seed": RESET_SEED}
    table_rows = [{**{k: row[k] for k in ROW_KEYS}, **seeds} for row in rows]
    (out / "results.json").write_text(json.dumps(table_rows, indent=1, allow_nan=False) + "\n")
    meta = {
        "duration": args.duration,
        "seed": args.seed,
        "n_random": sum(s.name.startswith("random_") for s in suite),
        "wall_time": wall,
        "jobs": n_jobs,
    }
    summary = summary_markdown(table_rows, policies, meta)
    (out / "summary.md").write_text(summary)
    plot_boxplot(table_rows, policies, out / "boxplot_post_fault_rmse.png")
    outputs.finish(record={"episodes": len(rows), "wall_time_s": wall, "jobs": n_jobs})
    print(summary)
    episode = np.mean([r["wall_time"] for r in rows]) if rows else math.nan
    print(
        f"{len(rows)} episodes in {wall:.1f} s wall time ({n_jobs} job(s), "
        f"{episode:.2f} s per episode in a worker); files in {outputs.out}"
    )
    return 0


def cli() -> int:
    """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
    return _cli.run(main)


if __name__ == "__main__":
    raise SystemExit(cli())
