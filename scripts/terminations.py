"""Why the comparison's terminated episodes terminated, from a finished comparison folder.

    python -m flexarm_gym.scripts.terminations            # after bash scripts/main.sh
    flexarm-terminations --compare results/compare --out results/terminations --jobs 2

Reads ``results.json`` and ``manifest.json`` of a finished ``flexarm-compare`` run (the
suite, the duration and the policy folders are the manifest's), runs every run of every
method again on each scenario where some episode terminated, traced at every control period
(:mod:`flexarm_gym.agents.experiments.terminations`), and, for each of those scenarios with one
stuck fault, the paper's PD with the locked torque set to each of ``--torques``. Writes
``terminations.json``, ``summary.md`` (every table) and the tables the evaluation guide
includes, each in its own file (``python -m flexarm_gym.scripts.refresh_docs`` copies them):
``scenarios.md`` (per scenario with a termination, its faults, the bounds crossed and the
locked torques), ``methods.md`` (terminated / runs per method) and ``sweeps.md`` (the
locked-torque sweeps).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.evaluation import (
    available_methods,
    build_suite,
    shielded_methods,
)
from flexarm_gym.agents.experiments.outputs import OutputRun, read_manifest, run_is_finished
from flexarm_gym.agents.experiments.protocol import RECOVERY_PREFIX
from flexarm_gym.agents.experiments.terminations import (
    locked_torque_sweep,
    locked_torques,
    run_traces,
    termination_jobs,
    termination_markdown,
    termination_report,
    termination_tables,
)

#: The locked torques of the sweep (N m): both signs, from barely above the detection
#: threshold to a tenth of motor 2's torque limit.
DEFAULT_TORQUES = (-1.0, -0.5, -0.3, -0.1, -0.05, 0.05, 0.1, 0.3, 0.5, 1.0)

#: The tables written each in its own file (``<name>.md``), from :func:`termination_tables`.
TABLE_FILES = ("scenarios", "methods", "sweeps")
RESULT_FILES = ("terminations.json", "summary.md", *(f"{name}.md" for name in TABLE_FILES))


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = _cli.parser(__doc__)
    parser.add_argument(
        "--compare", type=Path, default=Path("results/compare"),
        help="folder of a finished flexarm-compare run (default: results/compare)",
    )  # fmt: skip
    _cli.add_out(parser, "results/terminations")
    _cli.add_jobs(parser)
    parser.add_argument(
        "--torques", type=_cli.float_list(float), default=list(DEFAULT_TORQUES),
        help="locked torques of the sweep, N m, comma-separated (write --torques=-0.5,0.5 "
        "when the first is negative)",
    )  # fmt: skip
    parser.add_argument(
        "--no-recovery", action="store_true",
        help="leave the comparison's recovery group out (scored apart: its terminations are "
        "the recovery guide's)",
    )  # fmt: skip
    _cli.add_no_progress(parser)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Trace the terminated scenarios and write terminations.json and summary.md.

    Raises:
        ValueError: If the comparison folder holds no finished run, or a torque is not
            finite.
    """
    args = _parse(argv)
    torques = locked_torques("--torques", args.torques)  # before anything runs
    if not run_is_finished(args.compare):
        raise ValueError(f"{args.compare} holds no finished flexarm-compare run")
    manifest = read_manifest(args.compare)
    compared = manifest["arguments"]
    rows = json.loads((Path(args.compare) / "results.json").read_text())
    scope = None
    if args.no_recovery:
        rows = [r for r in rows if not str(r["scenario"]).startswith(RECOVERY_PREFIX)]
        scope = "outside the recovery group"
    duration = float(compared["duration"])
    # An older comparison's manifest has no no_recovery: its suite had no recovery group.
    recovery = not compared.get("no_recovery", True)
    suite = build_suite(int(compared["random"]), int(compared["seed"]), duration, recovery)
    methods = list(dict.fromkeys(str(r["policy"]) for r in rows))  # "m+shield" ones too
    available = shielded_methods(methods, available_methods(compared["policy_dirs"]))
    folders = {run.name: run.folder for runs in available.values() for run in runs}
    jobs = termination_jobs(rows, suite, folders, duration)
    outputs = OutputRun(args.out, "flexarm-terminations", args, results=RESULT_FILES).start()
    start = time.perf_counter()
    traces = run_traces(jobs, min(args.jobs, max(1, len(jobs))), progress=not args.no_progress)
    report = termination_report(rows, traces, suite, scope=scope)
    by_name = {s.name: s for s in suite}
    sweeps = {
        name: locked_torque_sweep(by_name[name], torques, duration, workers=args.jobs)
        for name in report["scenarios"]
        if sum(f.kind == "stuck" for f in by_name[name].faults) == 1
    }
    wall = time.perf_counter() - start
    data = {"report": report, "traces": traces, "sweeps": sweeps,
            "compare": str(args.compare), "compare_commit": manifest.get("git", {})}  # fmt: skip
    out = outputs.stage
    (out / "terminations.json").write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    summary = termination_markdown(report, sweeps)
    (out / "summary.md").write_text(summary)
    tables = termination_tables(report, sweeps)
    for name in TABLE_FILES:
        (out / f"{name}.md").write_text(tables[name])
    outputs.finish(record={"episodes": len(traces), "wall_time_s": wall})
    print(summary)
    print(f"{len(traces)} traced episodes and {sum(map(len, sweeps.values()))} sweep episodes "
          f"in {wall:.1f} s; files in {outputs.out}")  # fmt: skip
    return 0


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
