"""Steady-state speed of this checkout against another commit's, load-independent and interleaved.

    python -m flexarm_gym.scripts.speed_ab --against 5ad335d --out results/speed_ab

On a shared machine wall time varies more between two runs than a code change moves it, so
this program measures each of a few fixed workloads (:data:`ROWS`: the single env plain,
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
on empty numba caches (:func:`flexarm_gym.scripts.benchmark.cold_start_times`) K times for
each commit, alternating, and tables their reset and first step, wall and CPU seconds
(medians).

It prints the tables and writes them (``speed_ab.md``, with the commits and the load average)
into ``--out``. The workloads' code is this program's, the same for both commits; it uses only
the public API (``gym.make``, ``gym.make_vec``, ``ResidualMonitor``).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from flexarm_gym.agents.experiments import cli as _cli
from flexarm_gym.agents.experiments.outputs import OutputRun, git_state
from flexarm_gym.scripts.benchmark import cold_start_times

ROOT = Path(__file__).resolve().parent.parent
#: Where the installed package's sub-packages live in a checkout (pyproject's package-dir).
PACKAGE_DIRS = {"wrappers": "wrappers", "agents": "agents", "scripts": "scripts"}

#: The workloads: name -> (make expression, envs per step, steps counted by callgrind).
#: Wall time runs 10 times the steps.
ROWS: dict[str, tuple[str, int, int]] = {
    "single env": ('gym.make("Flexarm-v0", scenario="random")', 1, 400),
    "single env + monitor": (
        'ResidualMonitor(gym.make("Flexarm-v0", scenario="random"))', 1, 400,
    ),
    "single env + observer-fed monitor": (
        'ResidualMonitor(gym.make("Flexarm-v0", scenario="random"), state_source="observer")',
        1,
        40,
    ),
    "vector env + monitor, N = 64": (
        'gym.make_vec("Flexarm-v0", num_envs=64, scenario="random", monitor=True)', 64, 20,
    ),
    "vector env + monitor, N = 1024": (
        'gym.make_vec("Flexarm-v0", num_envs=1024, scenario="random", monitor=True)', 1024, 3,
    ),
}  # fmt: skip

#: The child: runs every row (warm-up steps, then the counted or timed steps) and prints JSON
#: {row: [env-steps, seconds]}. argv: rows JSON, steps factor, callgrind helper path or "".
_CHILD = """
import ctypes, json, sys, time
import gymnasium as gym
import numpy as np
import flexarm_gym
from flexarm_gym.wrappers import ResidualMonitor
rows, factor, helper = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
cg = ctypes.CDLL(helper) if helper else None
out = {"module": flexarm_gym.__file__}
for name, (make, n, steps) in rows.items():
    env = eval(make)
    actions = np.random.default_rng(0).uniform(-0.1, 0.1, (8, n, 2)).astype(np.float32)
    actions = actions[:, 0] if n == 1 else actions
    steps *= factor
    env.reset(seed=0)
    for k in range(10):
        env.step(actions[k % 8])
    env.reset(seed=1)
    if cg:
        cg.cg_start()
        cg.cg_zero()
    start = time.perf_counter()
    for k in range(steps):
        result = env.step(actions[k % 8])
        if n == 1 and (result[2] or result[3]):
            env.reset(seed=2 + k)
    seconds = time.perf_counter() - start
    if cg:
        cg.cg_dump(name.encode())
        cg.cg_stop()
    out[name] = [steps * n, seconds]
print(json.dumps(out))
"""

_HELPER_C = """
#include <valgrind/callgrind.h>
void cg_start(void) { CALLGRIND_START_INSTRUMENTATION; }
void cg_stop(void) { CALLGRIND_STOP_INSTRUMENTATION; }
void cg_zero(void) { CALLGRIND_ZERO_STATS; }
void cg_dump(const char *name) { CALLGRIND_DUMP_STATS_AT(name); }
"""


def source_tree(work: Path, name: str, commit: str | None) -> Path:
    """A folder to put on PYTHONPATH that imports ``flexarm_gym`` as the commit's code.

    ``commit`` None is this checkout's working tree, copied now (so that editing it while
    this runs changes nothing measured). The package is laid out as installed: the
    checkout's ``flexarm_gym/`` with ``wrappers/``, ``agents/`` and ``scripts/`` inside it
    (symbolic links into the copy).
    """
    src = work / f"{name}-src"
    if commit is None:
        skip = shutil.ignore_patterns("__pycache__", "*.pyc", "policies")
        for folder in ["flexarm_gym", *PACKAGE_DIRS.values()]:
            shutil.copytree(ROOT / folder, src / folder, ignore=skip)
    else:
        src.mkdir()
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", commit], capture_output=True, check=True
        )
        subprocess.run(["tar", "-x", "-C", str(src)], input=archive.stdout, check=True)
    package = work / f"{name}-site" / "flexarm_gym"
    package.mkdir(parents=True)
    for entry in (src / "flexarm_gym").iterdir():
        if entry.name != "__pycache__":
            (package / entry.name).symlink_to(entry)
    for inside, folder in PACKAGE_DIRS.items():
        if not (package / inside).exists():
            (package / inside).symlink_to(src / folder)
    return package.parent


def callgrind_helper(work: Path) -> Path | None:
    """The compiled helper that zeroes and dumps callgrind's counts, or None if unavailable."""
    if shutil.which("valgrind") is None or shutil.which("cc") is None:
        return None
    (work / "cgctl.c").write_text(_HELPER_C)
    done = subprocess.run(
        ["cc", "-shared", "-fPIC", "-O1", "-o", str(work / "cgctl.so"), str(work / "cgctl.c")],
        capture_output=True,
    )
    return work / "cgctl.so" if done.returncode == 0 else None


def run_child(
    site: Path, cache: Path, threads: int, factor: int, helper: Path | None, prefix: list[str]
) -> dict:
    """Run the workloads in a fresh process importing ``site``'s code; its JSON."""
    env = {
        **os.environ,
        "PYTHONPATH": str(site),
        "NUMBA_CACHE_DIR": str(cache),
        "NUMBA_NUM_THREADS": str(threads),
        "OMP_NUM_THREADS": "1",
        "PYTHONHASHSEED": "0",
    }
    done = subprocess.run(
        [*prefix, sys.executable, "-c", _CHILD, json.dumps(ROWS), str(factor), str(helper or "")],
        env=env,
        cwd=site,  # not this checkout: python -c puts the working folder first on sys.path
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"workload run failed ({site}):\n{done.stderr[-3000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not result.pop("module").startswith(str(site)):
        raise RuntimeError(f"the workload did not import the code under {site}")
    return result


def callgrind_counts(site: Path, cache: Path, helper: Path, work: Path, name: str) -> dict:
    """Instructions per env-step of each row under callgrind (one numba thread)."""
    out = work / f"callgrind-{name}"
    out.mkdir()
    prefix = [
        "valgrind", "--tool=callgrind", "--instr-atstart=no",
        f"--callgrind-out-file={out}/callgrind.out", "--dump-line=no",
    ]  # fmt: skip
    steps = run_child(site, cache, 1, 1, helper, prefix)
    counts = {}
    for dump in out.glob("callgrind.out.*"):
        text = dump.read_text()
        row = text.split("desc: Trigger: Client Request: ", 1)[1].splitlines()[0]
        total = int(text.split("\nsummary: ", 1)[1].splitlines()[0])
        counts[row] = total / steps[row][0]
    return counts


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
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="flexarm-speed-ab-") as tmp:
        work = Path(tmp)
        trees = {
            "this": source_tree(work, "this", None),
            "against": source_tree(work, "b", against),
        }
        caches = {name: work / f"cache-{name}" for name in trees}
        walls: dict[str, dict[str, list[float]]] = {name: {} for name in trees}
        for r in range(args.rounds):
            for name in list(trees) if r % 2 == 0 else list(trees)[::-1]:
                result = run_child(trees[name], caches[name], args.threads, 10, None, [])
                for row, (steps, seconds) in result.items():
                    walls[name].setdefault(row, []).append(steps / seconds)
                print(f"round {r + 1} {name}: done", flush=True)
        cold: dict[str, list[dict]] = {name: [] for name in trees}
        for r in range(args.cold_start_rounds):
            for name in list(trees) if r % 2 == 0 else list(trees)[::-1]:
                cold[name].append(cold_start_times(str(trees[name])))
                print(f"cold start {r + 1} {name}: done", flush=True)
        # Counted after the wall-time rounds filled the caches (not compiling under valgrind).
        helper = None if args.no_callgrind or not args.rounds else callgrind_helper(work)
        counts = {}
        if helper is not None:
            # Both at once: instruction counts do not depend on what else runs.
            with ThreadPoolExecutor(len(trees)) as pool:
                jobs = {
                    name: pool.submit(
                        callgrind_counts, trees[name], caches[name], helper, work, name
                    )
                    for name in trees
                }
                counts = {name: job.result() for name, job in jobs.items()}
    load_after = os.getloadavg()
    lines = [
        f"This checkout (`{this_commit}`) against `{against[:10]}`; load average "
        f"{load_before[0]:.1f} before, {load_after[0]:.1f} after; wall time on {args.threads} "
        f"numba threads, median of {args.rounds} interleaved rounds; instructions by "
        "callgrind on one thread.",
    ]
    if args.rounds:
        lines += [
            "",
            "| workload | instructions / env-step, this | against | ratio "
            "| env-steps/s, this | against | ratio |",
            "|---|---|---|---|---|---|---|",
        ]
    for row in ROWS if args.rounds else ():
        wall = {name: statistics.median(walls[name][row]) for name in trees}
        ins = [counts[name][row] for name in trees] if counts else None
        ins_cells = f"{ins[0]:,.0f} | {ins[1]:,.0f} | {ins[0] / ins[1]:.3f}" if ins else "- | - | -"
        lines.append(
            f"| {row} | {ins_cells} | {wall['this']:,.0f} | {wall['against']:,.0f} "
            f"| {wall['this'] / wall['against']:.3f} |"
        )
    if args.rounds and not counts:
        lines.append("\n(no instruction counts: valgrind, cc or valgrind/callgrind.h missing)")
    if args.cold_start_rounds:
        lines += [
            "",
            f"First runs on an empty numba cache, median of {args.cold_start_rounds} per commit "
            "(s; wall, then CPU):",
            "",
            "| first run | this: reset | step 1 | reset CPU | step 1 CPU "
            "| against: reset | step 1 | reset CPU | step 1 CPU |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        phases = ("reset", "step 1", "reset (CPU)", "step 1 (CPU)")
        for kind, label in (
            ("single", "ResidualMonitor(Flexarm-v0)"),
            ("vector", "vector, N = 64"),
        ):
            cells = [
                f"{statistics.median(run[kind][phase] for run in cold[name]):.2f}"
                for name in trees
                for phase in phases
            ]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    (outputs.stage / "speed_ab.md").write_text("\n".join(lines) + "\n")
    outputs.finish()
    return {"wall": walls, "instructions": counts, "cold_start": cold}


cli = _cli.console_script(main)

if __name__ == "__main__":
    raise SystemExit(cli())
