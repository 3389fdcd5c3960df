"""Speed of Flexarm-v0: single env, vector env, case studies, against gymnasium's Acrobot-v1.

Prints a table and writes JSON (``--out``, default results/benchmark.json) and the table as
markdown beside it (``benchmark.md``, which the docs include). Every figure is
a median over ``--repeats`` timed runs (numba compiles before timing), on ``--threads``
numba threads (default 1; the vector env from 256 envs on uses more than one: its engine,
task and monitor loops run in chunks of envs over the threads, with the same numbers):

* steps/s of Acrobot-v1 and of Flexarm-v0 without and with the ResidualMonitor (plain,
  sigma(t) and observer-fed; all made by ``gym.make``, default periods: 1 ms physics, 2 ms
  control), timed in turn within each repeat, with the median (and, for the plain monitor,
  the smallest) of the per-repeat ratios to Acrobot-v1;
* steps/s of the measured-output study's monitor (noise, observer, sigma(t));
* env-steps/s of the vector env (``gym.make_vec``) with the monitor at N = 1, 64, 1024, 8192,
  and with the observer-fed monitor at N = 1024;
* wall time of the paper's four 30 s case studies (PD + monitor) and the real-time factor;
* the fault-free residual floor at these settings (the paper's scenario, 30 s, PD).

``--cold-start`` measures instead (and only) what a first run costs on an empty numba cache:
in a fresh process each, with ``NUMBA_CACHE_DIR`` an empty temporary folder, the seconds of
the imports, ``gym.make``, the reset, the first and the second step (and the CPU seconds of
the reset and the first step) of
``ResidualMonitor(gym.make("Flexarm-v0"))``, and the same of ``gym.make_vec("Flexarm-v0",
num_envs=64, monitor=True)`` (the compilation lands on the first call of each kernel); its
table goes to ``cold_start.md`` beside ``--out``.

The table's figures are what numba's threads give with the process's own OpenMP settings
(the default waiting policy unless ``OMP_WAIT_POLICY`` is set). ``--wait-policy ACTIVE`` (or
``PASSIVE``) adds the vector env's figures measured again in a fresh process with that
``OMP_WAIT_POLICY`` (read once, when the thread pool starts), as extra rows.
"""

from __future__ import annotations

import json
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
# numba's pool is sized at import: as large as the machine, narrowed by --threads.
os.environ.setdefault("NUMBA_NUM_THREADS", str(os.cpu_count() or 1))

import numba  # noqa: E402

import flexarm_gym  # noqa: E402,F401  (registers Flexarm-v0)
from flexarm_gym.agents.experiments import cli as _cli  # noqa: E402
from flexarm_gym.agents.experiments.benchmark import (  # noqa: E402
    WAIT_POLICIES,
    benchmark_table,
    cold_start_table,
    cold_start_times,
    load_average,
    monitor_variant_rates,
    run_case,
    single_env_rates,
    vector_env_rate,
    vector_rates_with_wait_policy,
    vector_steps,
)
from flexarm_gym.agents.experiments.outputs import OutputRun  # noqa: E402
from flexarm_gym.envs.flexarm_env import FlexarmSettings  # noqa: E402
from flexarm_gym.envs.vector_env import check_batch_size  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmarks, print the table, write the JSON."""
    parser = _cli.parser(__doc__)
    _cli.add_out(parser, "results/benchmark.json", what="JSON file written")
    parser.add_argument(
        "--steps", type=_cli.positive_int, default=20000, help="steps per single-env run"
    )
    parser.add_argument("--repeats", type=_cli.positive_int, default=7)
    parser.add_argument("--sizes", type=_cli.positive_int, nargs="+", default=[1, 64, 1024, 8192])
    parser.add_argument(
        "--threads",
        type=_cli.positive_int,
        default=1,
        help="numba threads (the vector env from 256 envs on)",
    )
    parser.add_argument(
        "--wait-policy",
        choices=WAIT_POLICIES,
        default=None,
        help="also measure the vector env with this OMP_WAIT_POLICY (in a fresh process)",
    )
    parser.add_argument(
        "--cold-start",
        action="store_true",
        help="only time a first run on an empty numba cache (fresh processes; writes "
        "cold_start.md beside --out)",
    )
    args = parser.parse_args(argv)
    if args.cold_start:
        # The table goes to cold_start.md beside --out's JSON (which it leaves alone), for
        # the docs to include, with a manifest of its own.
        outputs = OutputRun(
            args.out.parent, "flexarm-benchmark", args, results=["cold_start.md"],
            manifest="cold_start.manifest.json",
        ).start()  # fmt: skip
        cold = cold_start_times()
        lines = cold_start_table(cold)
        print("\n".join(lines))
        (outputs.stage / "cold_start.md").write_text("\n".join(lines) + "\n")
        outputs.finish()
        print(f"\nwrote {args.out.parent / 'cold_start.md'}")
        return {"cold_start": cold}
    if args.out.is_dir():  # --out names the JSON file: a folder there is never replaced
        parser.error(f"--out {str(args.out)!r} is a folder; name the JSON file to write")
    settings = FlexarmSettings.from_args()  # the benchmarked envs' (the defaults)
    for n in args.sizes:
        try:  # refused here, not after the single-env timings
            check_batch_size(n, settings.action_repeat, settings.model.nq)
        except ValueError as err:
            parser.error(f"--sizes {n}: {err}")
    # The manifest (benchmark.manifest.json beside the JSON) says "unfinished" until the end.
    outputs = OutputRun(
        args.out.parent,
        "flexarm-benchmark",
        args,
        results=[args.out.name, f"{args.out.stem}.md"],
        manifest=f"{args.out.stem}.manifest.json",
    ).start()
    numba.set_num_threads(max(1, min(args.threads, numba.config.NUMBA_NUM_THREADS)))

    results: dict = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}",
        "threads": numba.get_num_threads(),
        # On a shared machine the figures are only read with the load they ran under.
        "load_average_at_start": load_average(),
    }
    results["single"] = single_env_rates(args.steps, args.repeats)
    results["monitor_variants"] = monitor_variant_rates(
        max(200, args.steps // 10), max(1, args.repeats // 2)
    )
    results["vector"] = {}
    for n in args.sizes:
        results["vector"][str(n)] = vector_env_rate(n, vector_steps(n), args.repeats)
    if args.wait_policy is not None:
        results["vector_wait_policy"] = {
            "policy": args.wait_policy,
            "rates": vector_rates_with_wait_policy(
                args.wait_policy, args.sizes, args.repeats, results["threads"]
            ),
        }
    results["vector_observer_1024"] = vector_env_rate(
        1024, 100, args.repeats, {"state_source": "observer"}
    )

    start = time.perf_counter()
    simulated = 0.0
    for case in range(1, 5):
        _, seconds = run_case(f"paper_case_{case}")
        simulated += seconds
    wall = time.perf_counter() - start
    floor, _ = run_case("none", record=True)
    results["case_studies"] = {
        "wall_time_s": wall,
        "simulated_s": simulated,
        "real_time_factor": simulated / wall,
    }
    results["fault_free_residual_floor_Nm"] = floor

    lines = benchmark_table(results, args.wait_policy)
    print("\n".join(lines))
    (outputs.stage / args.out.name).write_text(json.dumps(results, indent=2))
    # The table as printed, beside the JSON (benchmark.md), for the docs to include.
    (outputs.stage / f"{args.out.stem}.md").write_text("\n".join(lines) + "\n")
    outputs.finish()
    print(f"\nwrote {args.out}")
    return results


cli = _cli.console_script(main)


if __name__ == "__main__":
    raise SystemExit(cli())
