"""Steady-state speed of this checkout against another commit's, load-independent and interleaved.

    python -m flexarm_gym.scripts.speed_ab --against 5ad335d --out results/speed_ab

On a shared machine wall time varies more between two runs than a code change moves it, so
this program measures each of a few fixed workloads
(:data:`flexarm_gym.agents.experiments.speed_ab.ROWS`: the single env plain,
with the monitor and with the observer-fed monitor, the vector env with the monitor at N = 64
and N = 1024) two ways, for this checkout's code and for the ``--against`` commit's
(``git archive`` into a temporary folder), each in fresh processes with its own numba cache
(filled by a first, untimed pass):

* **instructions per env-step**, counted by valgrind's callgrind (a small C helper, compiled
  with ``cc`` against valgrind's ``callgrind.h``, zeroes and dumps the counts around each
  workload, after its warm-up steps). Instructions are what the CPU executes, whatever else
  runs on the machine, so the two commits' counts compare under any load; they do not see
  cache misses or the threads' waiting, and the run is on one numba thread (under valgrind
  the threads take turns). Skipped with ``--no-callgrind`` or when valgrind, ``cc`` or the
  header is missing;
* **env-steps/s (wall time)** on ``--threads`` numba threads, the median over ``--rounds``
  rounds, the two commits alternating within each round (which goes first alternates too),
  so both see the same load.

With ``--cold-start-rounds K`` it also runs ``flexarm-benchmark --cold-start``'s first runs
on empty numba caches (:func:`flexarm_gym.agents.experiments.benchmark.cold_start_times`) K
times for each commit, alternating, and tables their reset and first step, wall and CPU seconds
(medians).

It prints the tables and writes them (``speed_ab.md``, with the commits and the load average)
into ``--out``. The measurement is :mod:`flexarm_gym.agents.experiments.speed_ab`; the
workloads' code is this checkout's, the same for both commits; it uses only
the public API (``gym.make``, ``gym.make_vec``, ``ResidualMonitor``).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import OutputRun, git_state
from flexarm_gym.agents.experiments.speed_ab import measure, speed_ab_lines

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> dict:
    """Measure both commits, print the table, write speed_ab.md."""
    parser = _cli.parser(__doc__)
    _cli.add_out(parser, "results/speed_ab", what="folder written")
    parser.add_argument("--against", default="5ad335d", help="the commit to compare with")
    parser.add_argument(
        "--rounds",
        type=_cli.nonnegative_int,
        default=3,
        help="interleaved wall-time rounds (0: no steady-state table, no instruction counts)",
    )
    parser.add_argument("--threads", type=_cli.positive_int, default=2)
    parser.add_argument("--no-callgrind", action="store_true", help="only the wall times")
    parser.add_argument(
        "--cold-start-rounds",
        type=_cli.nonnegative_int,
        default=0,
        help="also time first runs on empty numba caches, this many per commit",
    )
    args = parser.parse_args(argv)
    verified = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--verify", "--quiet", f"{args.against}^{{commit}}"],
        capture_output=True,
        text=True,
    )
    if verified.returncode != 0:
        parser.error(f"--against {args.against!r} is not a commit of this repository")
    against = verified.stdout.strip()
    outputs = OutputRun(args.out, "speed_ab", args, results=["speed_ab.md"]).start()
    # The code measured is the working tree as it is now (copied next): its commit now.
    state = git_state(ROOT)
    this_commit = f"{str(state['commit'])[:10]}{' with local changes' if state['dirty'] else ''}"
    measured = measure(
        ROOT, against, args.rounds, args.threads, not args.no_callgrind, args.cold_start_rounds
    )
    lines = speed_ab_lines(
        measured, this_commit, against, args.rounds, args.threads, args.cold_start_rounds
    )
    print("\n".join(lines))
    (outputs.stage / "speed_ab.md").write_text("\n".join(lines) + "\n")
    outputs.finish()
    return {key: measured[key] for key in ("wall", "instructions", "cold_start")}


cli = _cli.console_script(main)

if __name__ == "__main__":
    raise SystemExit(cli())
