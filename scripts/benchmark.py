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
import statistics
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
# numba's pool is sized at import: as large as the machine, narrowed by --threads.
os.environ.setdefault("NUMBA_NUM_THREADS", str(os.cpu_count() or 1))

import gymnasium as gym  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402

import flexarm_gym  # noqa: E402,F401  (registers Flexarm-v0)
from flexarm_gym.agents import PDController  # noqa: E402
from flexarm_gym.agents.experiments import cli as _cli  # noqa: E402
from flexarm_gym.agents.experiments.outputs import OutputRun  # noqa: E402
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode  # noqa: E402
from flexarm_gym.envs.flexarm_env import FlexarmSettings  # noqa: E402
from flexarm_gym.envs.vector_env import check_batch_size  # noqa: E402
from flexarm_gym.wrappers import ResidualMonitor  # noqa: E402


def _load_average() -> str:
    """The 1, 5 and 15 min load averages as ``"a / b / c"`` (``"unknown"`` off Unix)."""
    try:
        return " / ".join(f"{x:.1f}" for x in os.getloadavg())
    except (AttributeError, OSError):
        return "unknown"


def _median_rate(run, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        count, seconds = run()
        rates.append(count / seconds)
    return statistics.median(rates)


def single_env_runner(env: gym.Env, steps: int, discrete: bool = False):
    """A timed run of ``steps`` steps of ``env`` under fixed random actions, warmed up."""
    rng = np.random.default_rng(0)
    if discrete:
        actions = list(rng.integers(0, env.action_space.n, steps))
    else:
        actions = list(rng.uniform(-0.1, 0.1, (steps, 2)).astype(np.float32))

    def run():
        env.reset(seed=0)
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return steps, time.perf_counter() - start

    run()  # warm-up (numba compiles or loads its cache here)
    return run


#: The single-env monitors timed in turn with Acrobot-v1 (their ResidualMonitor arguments).
SINGLE_MONITORS = {
    "monitor": {},
    "monitor_sigma": {"uncertainty": 0.05},
    "monitor_observer": {"state_source": "observer"},
}


def single_env_rates(steps: int, repeats: int) -> dict[str, float]:
    """Acrobot-v1, Flexarm-v0 and Flexarm-v0 + each of :data:`SINGLE_MONITORS`, in turn.

    Interleaving them, and taking the median of the per-repeat ratios, keeps a load change
    on a shared machine from landing on one of them only.
    """
    runners = {
        "acrobot_v1_steps_per_s": single_env_runner(gym.make("Acrobot-v1"), steps, True),
        "flexarm_v0_steps_per_s": single_env_runner(gym.make("Flexarm-v0"), steps),
    }
    for name, kwargs in SINGLE_MONITORS.items():
        env = ResidualMonitor(gym.make("Flexarm-v0"), **kwargs)
        runners[f"flexarm_v0_{name}_steps_per_s"] = single_env_runner(env, steps)
    rates: dict[str, list[float]] = {key: [] for key in runners}
    ratios: dict[str, list[float]] = {name: [] for name in SINGLE_MONITORS}
    for _ in range(repeats):
        for key, run in runners.items():
            count, seconds = run()
            rates[key].append(count / seconds)
        for name in SINGLE_MONITORS:
            ratios[name].append(
                rates[f"flexarm_v0_{name}_steps_per_s"][-1] / rates["acrobot_v1_steps_per_s"][-1]
            )
    result = {key: statistics.median(values) for key, values in rates.items()}
    for name, values in ratios.items():
        result[f"ratio_{name}_to_acrobot"] = statistics.median(values)
        result[f"ratio_{name}_to_acrobot_min"] = min(values)
        result[f"ratio_{name}_to_acrobot_all"] = values
    return result


#: The measured-output study's monitor, timed on its own (steps/s of the single env).
MONITOR_VARIANTS = {
    "the measured-output study (noise, observer, sigma(t))": {
        "state_source": "observer",
        "observer": {"disturbance_std": 0.3, "measurement_noise": (1e-3, 1e-3)},
        "gain": 5.0,
        "blanking": 1.0,
        "uncertainty": 0.05,
    },
}


def monitor_variant_rates(steps: int, repeats: int) -> dict[str, float]:
    """Steps/s of Flexarm-v0 under each of :data:`MONITOR_VARIANTS` (fewer steps: slower)."""
    noise = {"theta_c": 1e-3, "y_tip": 1e-3}
    out = {}
    for label, kwargs in MONITOR_VARIANTS.items():
        env = ResidualMonitor(gym.make("Flexarm-v0", sensor_noise=noise), **kwargs)
        out[label] = _median_rate(single_env_runner(env, steps), repeats)
    return out


def vector_env_rate(num_envs: int, steps: int, repeats: int, monitor: bool | dict = True) -> float:
    """Env-steps/s of the vector env with the monitor ``monitor`` on, random scenarios."""
    envs = gym.make_vec("Flexarm-v0", num_envs=num_envs, scenario="random", monitor=monitor)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.1, 0.1, (8, num_envs, 2)).astype(np.float32)

    def run():
        envs.reset(seed=0)
        start = time.perf_counter()
        for k in range(steps):
            envs.step(actions[k % 8])
        return steps * num_envs, time.perf_counter() - start

    run()
    return _median_rate(run, repeats)


#: OpenMP waiting policies ``--wait-policy`` measures the vector env under.
WAIT_POLICIES = ("ACTIVE", "PASSIVE")


def vector_rates_with_wait_policy(
    policy: str, sizes: list[int], repeats: int, threads: int
) -> dict[str, float]:
    """The vector env's env-steps/s at ``sizes`` in a fresh process with ``OMP_WAIT_POLICY``.

    The policy is read when numba's OpenMP pool starts, so it needs a process of its own.
    """
    code = (
        "import json, sys, numba\n"
        "from flexarm_gym.scripts.benchmark import vector_env_rate, vector_steps\n"
        "sizes, repeats, threads = json.loads(sys.argv[1])\n"
        "numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))\n"
        "print(json.dumps({str(n): vector_env_rate(n, vector_steps(n), repeats) for n in sizes}))\n"
    )
    env = {**os.environ, "OMP_WAIT_POLICY": policy}
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("NUMBA_NUM_THREADS", str(os.cpu_count() or 1))
    done = subprocess.run(
        [sys.executable, "-c", code, json.dumps([sizes, repeats, threads])],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


#: What --cold-start times in a fresh process: the imports, the env's making, its reset and
#: its first two steps (seconds each), then the CPU seconds of the reset and the first step
#: (compiling is CPU work: on a loaded machine the wall time also counts the waiting),
#: printed as JSON.
_COLD_START_CODE = """
import json, sys, time
start = time.perf_counter()
import gymnasium as gym
import numpy as np
import flexarm_gym
from flexarm_gym.wrappers import ResidualMonitor
times = {"import": time.perf_counter() - start}
start = time.perf_counter()
if sys.argv[1] == "single":
    env = ResidualMonitor(gym.make("Flexarm-v0"))
    action = np.zeros(2, dtype=np.float32)
else:
    env = gym.make_vec("Flexarm-v0", num_envs=64, monitor=True)
    action = np.zeros((64, 2), dtype=np.float32)
times["make"] = time.perf_counter() - start
cpu = {}
for name, call in (("reset", lambda: env.reset(seed=0)), ("step 1", lambda: env.step(action)),
                   ("step 2", lambda: env.step(action))):
    start, cpu_start = time.perf_counter(), time.process_time()
    call()
    times[name] = time.perf_counter() - start
    cpu[name + " (CPU)"] = time.process_time() - cpu_start
times["reset (CPU)"], times["step 1 (CPU)"] = cpu["reset (CPU)"], cpu["step 1 (CPU)"]
times["module"] = flexarm_gym.__file__
print(json.dumps(times))
"""


def cold_start_times(pythonpath: str | None = None) -> dict[str, dict[str, float]]:
    """Seconds of each phase of a first single-env and vector-env run, on empty numba caches.

    Each in a fresh process (the interpreter's environment otherwise), with
    ``NUMBA_CACHE_DIR`` a new empty folder, which is also its working folder (``python -c``
    puts that first on ``sys.path``: in a checkout it would import the checkout's code).

    Args:
        pythonpath: ``PYTHONPATH`` of the runs (the code measured), default the process's.

    Raises:
        RuntimeError: If a run imported ``flexarm_gym`` from outside ``pythonpath``.
    """
    out = {}
    for kind in ("single", "vector"):
        with tempfile.TemporaryDirectory(prefix="flexarm-cold-") as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            if pythonpath is not None:
                env["PYTHONPATH"] = pythonpath
            done = subprocess.run(
                [sys.executable, "-c", _COLD_START_CODE, kind],
                env=env,
                cwd=cache,
                capture_output=True,
                text=True,
                check=True,
            )
        times = json.loads(done.stdout.strip().splitlines()[-1])
        module = times.pop("module")
        if pythonpath is not None and not module.startswith(pythonpath):
            raise RuntimeError(f"the cold start imported {module}, not the code in {pythonpath}")
        out[kind] = times
    return out


def vector_steps(num_envs: int) -> int:
    """Steps of one timed vector-env run of ``num_envs`` envs (about 400k env-steps)."""
    return max(20, min(2000, 400_000 // num_envs))


def run_case(scenario: str, record: bool = False) -> tuple[float, float]:
    """Run one 30 s case with the PD and the monitor (the project's episode runner).

    Returns:
        (max |r| over the steps, NaN unless ``record``; simulated seconds).
    """
    env = ResidualMonitor(gym.make("Flexarm-v0", scenario=scenario))
    recorders = [TraceRecorder(env, ["residual"], include_reset=False)] if record else []
    env = recorders[0] if record else env
    episode = run_episode(env, PDController(env), recorders, seed=0)
    env.close()
    peak = float(np.abs(episode.records[0]["residual"]).max()) if record else float("nan")
    return peak, episode.info["time"]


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
        lines = [
            "| first run, empty numba cache (s) | " + " | ".join(cold["single"]) + " |",
            "|---" * (1 + len(cold["single"])) + "|",
        ]
        labels = {"single": "ResidualMonitor(Flexarm-v0)", "vector": "vector env, N = 64"}
        for kind, times in cold.items():
            lines.append(
                f"| {labels[kind]} | " + " | ".join(f"{v:.2f}" for v in times.values()) + " |"
            )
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
        "load_average_at_start": _load_average(),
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

    single = results["single"]
    labels = {
        "monitor": "ResidualMonitor",
        "monitor_sigma": "ResidualMonitor(uncertainty=0.05) (sigma(t))",
        "monitor_observer": 'ResidualMonitor(state_source="observer") (EKF at 1 kHz)',
    }
    lines = [
        f"machine: {results['machine']}, {results['threads']} numba thread(s), load average "
        f"{results['load_average_at_start']} at the start",
        "",
        "| what | figure |",
        "|---|---|",
        f"| Acrobot-v1 | {single['acrobot_v1_steps_per_s']:,.0f} steps/s |",
        f"| Flexarm-v0 | {single['flexarm_v0_steps_per_s']:,.0f} steps/s |",
    ]
    for name, label in labels.items():
        lines.append(
            f"| Flexarm-v0 + {label} | {single[f'flexarm_v0_{name}_steps_per_s']:,.0f} steps/s, "
            f"ratio to Acrobot {single[f'ratio_{name}_to_acrobot']:.2f} (median), "
            f"{single[f'ratio_{name}_to_acrobot_min']:.2f} (smallest) |"
        )
    for label, rate in results["monitor_variants"].items():
        lines.append(f"| Flexarm-v0 + ResidualMonitor({label}) | {rate:,.0f} steps/s |")
    for n, rate in results["vector"].items():
        lines.append(f"| vector env + monitor, N = {n} | {rate:,.0f} env-steps/s |")
    if args.wait_policy is not None:
        for n, rate in results["vector_wait_policy"]["rates"].items():
            lines.append(
                f"| vector env + monitor, N = {n}, OMP_WAIT_POLICY={args.wait_policy} | "
                f"{rate:,.0f} env-steps/s |"
            )
    lines.append(
        f"| vector env + observer-fed monitor, N = 1024 | "
        f"{results['vector_observer_1024']:,.0f} env-steps/s |"
    )
    cs = results["case_studies"]
    lines += [
        f"| paper's four 30 s case studies | {cs['wall_time_s']:.2f} s wall, "
        f"real-time factor {cs['real_time_factor']:.0f} |",
        f"| fault-free residual floor (30 s, PD) | {floor:.1e} N m |",
    ]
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
