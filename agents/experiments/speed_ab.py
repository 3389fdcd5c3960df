"""What ``speed_ab`` measures: a checkout's steady-state speed against another commit's.

The measurement behind :mod:`flexarm_gym.scripts.speed_ab` (which parses the arguments,
calls :func:`measure` and :func:`speed_ab_lines`, and writes the table): the workloads
(:data:`ROWS`), each commit's code laid out as installed (:func:`source_tree`), the
workload runs in fresh processes (:func:`run_child`), their instruction counts under
callgrind (:func:`callgrind_counts`) and the interleaved wall-time rounds.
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
from typing import Any

from flexarm_gym.agents.experiments.benchmark import cold_start_times

#: The two trees measured: the checkout's working tree and the ``--against`` commit's.
NAMES = ("this", "against")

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


def source_tree(root: Path, work: Path, name: str, commit: str | None) -> Path:
    """A folder to put on PYTHONPATH that imports ``flexarm_gym`` as the commit's code.

    ``root`` is the checkout; ``commit`` None is its working tree, copied now (so that
    editing it while this runs changes nothing measured). The package is laid out as
    installed: the
    checkout's ``flexarm_gym/`` with ``wrappers/``, ``agents/`` and ``scripts/`` inside it
    (symbolic links into the copy).
    """
    src = work / f"{name}-src"
    if commit is None:
        skip = shutil.ignore_patterns("__pycache__", "*.pyc", "policies")
        for folder in ["flexarm_gym", *PACKAGE_DIRS.values()]:
            shutil.copytree(root / folder, src / folder, ignore=skip)
    else:
        src.mkdir()
        archive = subprocess.run(
            ["git", "-C", str(root), "archive", commit], capture_output=True, check=True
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
    site: Path,
    cache: Path,
    threads: int,
    factor: int,
    helper: Path | None,
    prefix: list[str],
    rows: dict[str, tuple[str, int, int]] | None = None,
) -> dict:
    """Run the workloads in a fresh process importing ``site``'s code; its JSON.

    ``rows`` are the workloads (default :data:`ROWS`), each run for ``factor`` times its
    steps; the JSON maps a row to ``[env-steps, seconds]``.
    """
    env = {
        **os.environ,
        "PYTHONPATH": str(site),
        "NUMBA_CACHE_DIR": str(cache),
        "NUMBA_NUM_THREADS": str(threads),
        "OMP_NUM_THREADS": "1",
        "PYTHONHASHSEED": "0",
    }
    done = subprocess.run(
        [*prefix, sys.executable, "-c", _CHILD, json.dumps(ROWS if rows is None else rows)]
        + [str(factor), str(helper or "")],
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


def measure(
    root: Path,
    against: str,
    rounds: int,
    threads: int,
    callgrind: bool = True,
    cold_start_rounds: int = 0,
) -> dict[str, Any]:
    """Measure the checkout ``root``'s working tree against its commit ``against``.

    Args:
        root: The git checkout (its working tree is copied now).
        against: A commit of ``root`` (a verified hash).
        rounds: Interleaved wall-time rounds (0: none, and no instruction counts).
        threads: numba threads of the wall-time runs.
        callgrind: Count instructions under callgrind too (where valgrind and cc are).
        cold_start_rounds: First runs on empty numba caches per commit.

    Returns:
        ``wall`` ({"this", "against"} -> row -> env-steps/s per round), ``instructions``
        (the same keys -> row -> instructions per env-step; empty without counts),
        ``cold_start`` (the same keys -> a list of :func:`cold_start_times`) and ``load``
        (the 1-min load average before and after).
    """
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="flexarm-speed-ab-") as tmp:
        work = Path(tmp)
        trees = {
            "this": source_tree(root, work, "this", None),
            "against": source_tree(root, work, "b", against),
        }
        caches = {name: work / f"cache-{name}" for name in trees}
        walls: dict[str, dict[str, list[float]]] = {name: {} for name in trees}
        for r in range(rounds):
            for name in list(trees) if r % 2 == 0 else list(trees)[::-1]:
                result = run_child(trees[name], caches[name], threads, 10, None, [])
                for row, (steps, seconds) in result.items():
                    walls[name].setdefault(row, []).append(steps / seconds)
                print(f"round {r + 1} {name}: done", flush=True)
        cold: dict[str, list[dict]] = {name: [] for name in trees}
        for r in range(cold_start_rounds):
            for name in list(trees) if r % 2 == 0 else list(trees)[::-1]:
                cold[name].append(cold_start_times(str(trees[name])))
                print(f"cold start {r + 1} {name}: done", flush=True)
        # Counted after the wall-time rounds filled the caches (not compiling under valgrind).
        helper = None if not callgrind or not rounds else callgrind_helper(work)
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
    return {
        "wall": walls,
        "instructions": counts,
        "cold_start": cold,
        "load": (load_before[0], load_after[0]),
    }


def speed_ab_lines(
    measured: dict[str, Any],
    this_commit: str,
    against: str,
    rounds: int,
    threads: int,
    cold_start_rounds: int = 0,
) -> list[str]:
    """The lines of speed_ab.md: the commits, the load, the two tables of :func:`measure`."""
    walls, counts, cold = measured["wall"], measured["instructions"], measured["cold_start"]
    load = measured["load"]
    lines = [
        f"This checkout (`{this_commit}`) against `{against[:10]}`; load average "
        f"{load[0]:.1f} before, {load[1]:.1f} after; wall time on {threads} "
        f"numba threads, median of {rounds} interleaved rounds; instructions by "
        "callgrind on one thread.",
    ]
    if rounds:
        lines += [
            "",
            "| workload | instructions / env-step, this | against | ratio "
            "| env-steps/s, this | against | ratio |",
            "|---|---|---|---|---|---|---|",
        ]
    for row in ROWS if rounds else ():
        wall = {name: statistics.median(walls[name][row]) for name in NAMES}
        ins = [counts[name][row] for name in NAMES] if counts else None
        ins_cells = f"{ins[0]:,.0f} | {ins[1]:,.0f} | {ins[0] / ins[1]:.3f}" if ins else "- | - | -"
        lines.append(
            f"| {row} | {ins_cells} | {wall['this']:,.0f} | {wall['against']:,.0f} "
            f"| {wall['this'] / wall['against']:.3f} |"
        )
    if rounds and not counts:
        lines.append("\n(no instruction counts: valgrind, cc or valgrind/callgrind.h missing)")
    if cold_start_rounds:
        lines += [
            "",
            f"First runs on an empty numba cache, median of {cold_start_rounds} per commit "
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
                for name in NAMES
                for phase in phases
            ]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines
