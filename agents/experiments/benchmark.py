"""What ``flexarm-benchmark`` measures: steady-state rates, case studies, cold starts.

The measurement behind :mod:`flexarm_gym.scripts.benchmark` (which parses the arguments,
calls these and writes the files): steps/s of Acrobot-v1 and of Flexarm-v0 with and without
the ResidualMonitor (:func:`single_env_rates`, interleaved), the measured-output study's
monitor (:func:`monitor_variant_rates`), env-steps/s of the vector env
(:func:`vector_env_rate`, and in a fresh process under an ``OMP_WAIT_POLICY``:
:func:`vector_rates_with_wait_policy`), the paper's case studies (:func:`run_case`), first
runs on empty numba caches (:func:`cold_start_times`), and the tables
(:func:`benchmark_table`, :func:`cold_start_table`). Timings are medians over repeats; the
callers say the load they ran under.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode
from flexarm_gym.agents.pd import PDController
from flexarm_gym.wrappers import ResidualMonitor


def load_average() -> str:
    """The 1, 5 and 15 min load averages as ``"a / b / c"`` (``"unknown"`` off Unix)."""
    try:
        return " / ".join(f"{x:.1f}" for x in os.getloadavg())
    except (AttributeError, OSError):
        return "unknown"


def median_rate(run: Callable[[], tuple[int, float]], repeats: int) -> float:
    """The median of ``repeats`` rates (count / seconds) of the timed ``run``."""
    rates = []
    for _ in range(repeats):
        count, seconds = run()
        rates.append(count / seconds)
    return statistics.median(rates)


def single_env_runner(
    env: gym.Env, steps: int, discrete: bool = False
) -> Callable[[], tuple[int, float]]:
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
        out[label] = median_rate(single_env_runner(env, steps), repeats)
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
    return median_rate(run, repeats)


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
        "from flexarm_gym.agents.experiments.benchmark import vector_env_rate, vector_steps\n"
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


def benchmark_table(results: dict[str, Any], wait_policy: str | None = None) -> list[str]:
    """The lines of the benchmark's markdown table (what it prints and writes to benchmark.md)."""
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
    if wait_policy is not None:
        for n, rate in results["vector_wait_policy"]["rates"].items():
            lines.append(
                f"| vector env + monitor, N = {n}, OMP_WAIT_POLICY={wait_policy} | "
                f"{rate:,.0f} env-steps/s |"
            )
    lines.append(
        f"| vector env + observer-fed monitor, N = 1024 | "
        f"{results['vector_observer_1024']:,.0f} env-steps/s |"
    )
    cs = results["case_studies"]
    floor = results["fault_free_residual_floor_Nm"]
    lines += [
        f"| paper's four 30 s case studies | {cs['wall_time_s']:.2f} s wall, "
        f"real-time factor {cs['real_time_factor']:.0f} |",
        f"| fault-free residual floor (30 s, PD) | {floor:.1e} N m |",
    ]
    return lines


def cold_start_table(cold: dict[str, dict[str, float]]) -> list[str]:
    """The lines of the cold-start table (cold_start.md) of :func:`cold_start_times`."""
    lines = [
        "| first run, empty numba cache (s) | " + " | ".join(cold["single"]) + " |",
        "|---" * (1 + len(cold["single"])) + "|",
    ]
    labels = {"single": "ResidualMonitor(Flexarm-v0)", "vector": "vector env, N = 64"}
    for kind, times in cold.items():
        lines.append(f"| {labels[kind]} | " + " | ".join(f"{v:.2f}" for v in times.values()) + " |")
    return lines
