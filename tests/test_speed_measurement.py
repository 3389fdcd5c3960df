"""The measurement behind flexarm-benchmark and speed_ab (flexarm_gym.agents.experiments).

Not timed: each workload runs and returns its fields (counts, positive rates), the tables
hold a row per measured figure, and speed_ab's copy of a tree imports that tree's code.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from flexarm_gym.agents.experiments import benchmark, speed_ab

ROOT = Path(__file__).resolve().parent.parent


def test_the_single_env_runner_steps_the_env_and_returns_count_and_seconds():
    run = benchmark.single_env_runner(gym.make("Flexarm-v0"), 7)
    steps, seconds = run()
    assert steps == 7 and seconds > 0.0
    assert benchmark.median_rate(lambda: (10, 2.0), 3) == 5.0


def test_the_vector_rate_is_positive_and_the_steps_span_the_sizes():
    assert benchmark.vector_env_rate(2, 3, 1) > 0.0
    assert benchmark.vector_steps(1) == 2000 and benchmark.vector_steps(8192) == 48
    assert benchmark.vector_steps(10**6) == 20


def test_the_benchmark_table_has_a_row_per_figure():
    single = {"acrobot_v1_steps_per_s": 1e4, "flexarm_v0_steps_per_s": 2e4}
    for name in benchmark.SINGLE_MONITORS:
        single[f"flexarm_v0_{name}_steps_per_s"] = 5e3
        single[f"ratio_{name}_to_acrobot"] = 0.5
        single[f"ratio_{name}_to_acrobot_min"] = 0.4
    results = {
        "machine": "x86_64",
        "threads": 1,
        "load_average_at_start": "1.0 / 1.0 / 1.0",
        "single": single,
        "monitor_variants": {"study": 1e3},
        "vector": {"1": 1e3, "64": 5e4},
        "vector_wait_policy": {"policy": "PASSIVE", "rates": {"64": 4e4}},
        "vector_observer_1024": 1e4,
        "case_studies": {"wall_time_s": 2.0, "simulated_s": 120.0, "real_time_factor": 60.0},
        "fault_free_residual_floor_Nm": 1e-7,
    }
    lines = benchmark.benchmark_table(results, "PASSIVE")
    rows = [line for line in lines if line.startswith("| ") and "---" not in line][1:]
    # Acrobot, Flexarm, 3 monitors, 1 variant, 2 sizes, 1 wait-policy row, observer, cases, floor
    assert len(rows) == 12
    assert "| vector env + monitor, N = 64 | 50,000 env-steps/s |" in lines
    assert "real-time factor 60" in lines[-2] and "1.0e-07 N m" in lines[-1]
    assert len(benchmark.benchmark_table(results)) == len(lines) - 1


def test_the_cold_start_table_has_a_row_per_run():
    cold = {kind: {"import": 1.0, "reset": 2.0} for kind in ("single", "vector")}
    lines = benchmark.cold_start_table(cold)
    assert lines[0] == "| first run, empty numba cache (s) | import | reset |"
    assert lines[2:] == [
        "| ResidualMonitor(Flexarm-v0) | 1.00 | 2.00 |",
        "| vector env, N = 64 | 1.00 | 2.00 |",
    ]


def test_speed_ab_lines_give_the_ratios_of_the_medians():
    walls = {name: {row: [1.0, 3.0, 2.0] for row in speed_ab.ROWS} for name in speed_ab.NAMES}
    walls["this"] = {row: [2.0, 6.0, 4.0] for row in speed_ab.ROWS}
    counts = {
        "this": dict.fromkeys(speed_ab.ROWS, 90.0),
        "against": dict.fromkeys(speed_ab.ROWS, 100.0),
    }
    measured = {"wall": walls, "instructions": counts, "cold_start": {}, "load": (1.0, 2.0)}
    lines = speed_ab.speed_ab_lines(measured, "abc", "def0123456789", 3, 2)
    assert "against `def0123456`; load average 1.0 before, 2.0 after" in lines[0]
    table = [line for line in lines if line.startswith("| single env |")]
    assert table == ["| single env | 90 | 100 | 0.900 | 4 | 2 | 2.000 |"]
    measured["instructions"] = {}
    assert "(no instruction counts" in speed_ab.speed_ab_lines(measured, "a", "b", 3, 2)[-1]


def test_speed_ab_copies_the_working_tree_laid_out_as_installed(tmp_path):
    site = speed_ab.source_tree(ROOT, tmp_path, "this", None)
    for inside in ("wrappers", "agents", "scripts", "envs"):
        assert (site / "flexarm_gym" / inside).is_dir()
    # It imports the copy's code, not the checkout's.
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            "import flexarm_gym.agents.experiments.speed_ab as m; print(m.__file__)",
        ],
        env={"PYTHONPATH": str(site), "PATH": ""},
        cwd=site,
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.strip().startswith(str(site))


@pytest.mark.slow
def test_a_speed_ab_workload_runs_in_a_fresh_process_and_returns_its_fields(tmp_path):
    site = speed_ab.source_tree(ROOT, tmp_path, "this", None)
    rows = {"single env": ('gym.make("Flexarm-v0", scenario="random")', 1, 5)}
    result = speed_ab.run_child(site, tmp_path / "cache", 1, 2, None, [], rows)
    steps, seconds = result["single env"]
    assert steps == 10 and seconds > 0.0 and math.isfinite(seconds)
    assert json.loads(json.dumps(result)) == result
