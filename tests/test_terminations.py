"""Why episodes terminate: the bounds named, the traced episodes, the locked-torque sweep."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flexarm_gym.agents.experiments.evaluation import ComparisonJob, compare_episode
from flexarm_gym.agents.experiments.terminations import (
    crossed_bounds,
    fault_timeline,
    locked_torque_sweep,
    termination_jobs,
    termination_markdown,
    termination_report,
    termination_tables,
    trace_episode,
)
from flexarm_gym.envs.flexarm_env import MAX_JOINT_ANGLE, MAX_JOINT_RATE, MAX_TIP_DEFLECTION
from flexarm_gym.scenario import ActuatorFault, Scenario


def _stuck(value: float | None, end: float | None = None, name: str = "stuck") -> Scenario:
    fault = ActuatorFault(joint=2, start=0.5, end=end, kind="stuck", value=value)
    return Scenario(name=name, faults=[fault])


def test_crossed_bounds_names_each_bound_and_nothing_inside():
    q, qd = np.zeros(4), np.zeros(4)
    assert crossed_bounds(q, qd, 0.0) == []
    assert crossed_bounds(q, [0.0, MAX_JOINT_RATE * 1.01, 0, 0], 0.0) == ["joint_rate"]
    assert crossed_bounds([-MAX_JOINT_ANGLE * 1.01, 0, 0, 0], qd, 0.0) == ["joint_angle"]
    assert crossed_bounds(q, qd, -MAX_TIP_DEFLECTION * 1.01) == ["tip_deflection"]
    assert crossed_bounds([math.nan, 0, 0, 0], qd, 0.0) == ["non_finite"]
    # The modal rates are not joint rates: no bound on them but finiteness.
    assert crossed_bounds(q, [0, 0, 2 * MAX_JOINT_RATE, 0], 0.0) == []
    assert crossed_bounds([0, 200.0, 0, 0], qd, 2.0) == ["joint_angle", "tip_deflection"]


@pytest.mark.parametrize(
    ("torque", "duration", "bound"),
    # A motor-2 lock of 3 N m from 0.5 s spins the forearm past 100 rad within 9 s; one of
    # 4 N m spins it so fast that its tip deflects past 1 rad first, within 3 s.
    [(3.0, 9.0, "joint_angle"), (4.0, 4.0, "tip_deflection")],
)
def test_trace_of_a_spinning_forearm_matches_the_comparison_and_names_the_bound(
    torque, duration, bound
):
    scenario = _stuck(torque)
    trace = trace_episode(ComparisonJob("pd", None, scenario, duration))
    row = compare_episode("pd", scenario, duration)
    assert trace["terminated"] and row["terminated"]
    # Exact by construction: the trace re-runs the comparison's episode (same env, policy and
    # seed), so the same end time to the bit (the 1e-12 is slack).
    assert trace["end_time"] == pytest.approx(row["end_time"], abs=1e-12)
    assert trace["end_time"] < duration
    assert trace["bounds"] == [bound]
    assert (trace["max_abs_theta"][1] > MAX_JOINT_ANGLE) == (bound == "joint_angle")
    assert trace["faults_at_end"] == ["stuck@2"]
    assert trace["locked_torque"] == [{"joint": 2, "start": 0.5, "torque": torque}]
    json.dumps(trace, allow_nan=False)


def test_locked_torque_is_read_while_the_fault_acts_not_after_it_clears():
    # After the fault ends at 2 s the PD commands several N m; the lock was 0.3 N m.
    trace = trace_episode(ComparisonJob("comp_pd", None, _stuck(0.3, end=2.0), 3.0))
    assert not trace["terminated"] and trace["bounds"] == []
    assert trace["faults_at_end"] == []
    # Exact by construction: a lock at a given value delivers that value (the 1e-12 is slack).
    assert trace["locked_torque"][0]["torque"] == pytest.approx(0.3, abs=1e-12)


def test_a_lock_in_place_latches_the_torque_delivered_at_the_onset():
    trace = trace_episode(ComparisonJob("pd", None, _stuck(None), 2.0))
    series = compare_episode("pd", _stuck(None), 2.0, record_series=True)["series"]
    k = int(np.searchsorted(series["time"], 0.5))  # first row after the onset's period
    # Exact by construction: the latched torque is the delivered one, copied (1e-12: slack).
    assert trace["locked_torque"][0]["torque"] == pytest.approx(
        series["u_delivered"][k + 1, 1], abs=1e-12
    )
    assert np.all(series["u_delivered"][k + 1 :, 1] == series["u_delivered"][-1, 1])


def test_sweep_spins_further_with_a_larger_lock_and_equals_the_single_env():
    scenario = _stuck(None, name="sweep")
    rows = locked_torque_sweep(scenario, [0.5, -1.0, 2.0, 4.0], 8.0, workers=1)
    assert [r["torque"] for r in rows] == [0.5, -1.0, 2.0, 4.0]
    assert rows[0]["max_error"] < rows[1]["max_error"] < rows[2]["max_error"]
    assert [r["terminated"] for r in rows] == [False, False, False, True]
    single = compare_episode("pd", _stuck(4.0), 8.0)
    assert rows[3]["max_error"] == single["max_error"]
    assert rows[3]["end_time"] == single["end_time"]


def test_sweep_and_jobs_refuse_bad_input_naming_it():
    with pytest.raises(ValueError, match="0 stuck faults"):
        locked_torque_sweep(Scenario(name="none"), [1.0], 2.0)
    two = Scenario(
        name="two",
        faults=[
            ActuatorFault(joint=1, start=0.5, kind="stuck"),
            ActuatorFault(joint=2, start=0.5, kind="stuck"),
        ],
    )
    with pytest.raises(ValueError, match="2 stuck faults"):
        locked_torque_sweep(two, [1.0], 2.0)
    with pytest.raises(ValueError, match="nan"):
        locked_torque_sweep(_stuck(None), [1.0, math.nan], 2.0)
    rows = [{"scenario": "x", "run": "pd", "policy": "pd", "terminated": True}]
    with pytest.raises(ValueError, match=r"\['x'\]"):
        termination_jobs(rows, [_stuck(None)], {"pd": None}, 2.0)
    with pytest.raises(ValueError, match="'pd'"):
        termination_jobs(rows, [_stuck(None, name="x")], {}, 2.0)


def test_report_counts_terminations_per_scenario_and_method():
    scenario = _stuck(None, name="x")
    rows = [
        {"scenario": "x", "run": "pd", "policy": "pd", "terminated": True,
         "rmse_post_onset": 9.0},
        {"scenario": "x", "run": "a_s0", "policy": "a", "terminated": False,
         "rmse_post_onset": 4.0},
        {"scenario": "y", "run": "pd", "policy": "pd", "terminated": False,
         "rmse_post_onset": 0.1},
    ]  # fmt: skip
    jobs = termination_jobs(rows, [scenario, _stuck(None, name="y")], {"pd": None, "a_s0": "f"}, 2)
    assert [(j.run, j.scenario.name, j.policy_dir) for j in jobs] == [
        ("pd", "x", None),
        ("a_s0", "x", "f"),
    ]
    traces = [
        {"scenario": "x", "policy": "pd", "terminated": True, "bounds": ["joint_angle"],
         "faults_at_end": ["stuck@2"], "max_abs_theta": [1.0, 101.0],
         "locked_torque": [{"joint": 2, "start": 0.5, "torque": -0.6}]},
        {"scenario": "x", "policy": "a", "terminated": False, "bounds": [],
         "faults_at_end": ["stuck@2"], "max_abs_theta": [1.0, 40.0],
         "locked_torque": [{"joint": 2, "start": 0.5, "torque": 0.2}]},
    ]  # fmt: skip
    report = termination_report(rows, traces)
    x = report["scenarios"]["x"]
    assert report["total"] == {"terminated": 1, "episodes": 3}
    assert (x["runs"], x["terminated"], x["terminated_by_method"]) == (2, 1, {"pd": 1})
    assert x["bounds"] == {"joint_angle": 1}
    assert x["min_rmse_post_onset"] == 4.0
    assert x["max_abs_theta"] == [40.0, 101.0]
    assert x["locked_torque"] == {"terminated": [0.6, 0.6], "survived": [0.2, 0.2]}
    assert x["methods"] == {
        "pd": {"runs": 1, "terminated": 1, "locked_torque": [0.6, 0.6]},
        "a": {"runs": 1, "terminated": 0, "locked_torque": [0.2, 0.2]},
    }
    text = termination_markdown(report, {"x": [{"torque": 0.5, "terminated": True,
                                                "end_time": 1.5, "max_error": 101.0}]})  # fmt: skip
    assert "| x | 1 / 2 | joint_angle 1 | stuck@2 (1) | 4 | 40-101 | 0.6-0.6 / 0.2-0.2 |" in text
    assert "| +0.5 | 101 | yes | 1.50 |" in text
    assert "| pd | 1 / 1, 0.6-0.6 |" in text and "| a | 0 / 1, 0.2-0.2 |" in text
    # The same tables one by one, as the evaluation guide includes them; with the suite the
    # scenario table also gives each scenario's actuator faults.
    sweeps = {"x": [{"torque": 0.5, "terminated": True, "end_time": 1.5, "max_error": 101.0}]}
    tables = termination_tables(report, sweeps)
    assert sorted(tables) == ["methods", "scenarios", "sweeps"]
    assert all(table in text for table in tables.values())
    assert tables["scenarios"].startswith("1 of 3 episodes of the comparison terminated.")
    assert "| pd | 1 / 1, 0.6-0.6 |" in tables["methods"] and "| x | 1 / 2" in tables["scenarios"]
    assert "| x | 1 / 2" not in tables["methods"]
    assert tables["sweeps"].startswith("**x with the stuck fault's locked torque set**")
    with_suite = termination_report(rows, traces, [scenario, _stuck(None, end=3.0, name="y")])
    assert with_suite["scenarios"]["x"]["faults"] == ["stuck@2 0.5-"]
    assert (
        "| x | stuck@2 0.5- | 1 / 2 | joint_angle 1 |"
        in termination_tables(with_suite)["scenarios"]
    )
    assert fault_timeline(_stuck(None, end=3.0)) == ["stuck@2 0.5-3"]
    scoped = termination_report(rows, traces, scope="outside the recovery group")
    assert termination_tables(scoped)["scenarios"].startswith(
        "1 of 3 episodes of the comparison (outside the recovery group) terminated."
    )


def test_the_script_explains_a_finished_comparison(tmp_path, monkeypatch, capsys):
    """flexarm-terminations on a comparison of pd and comp_pd on the suite's random_019."""
    from helpers import load_script

    compare, terminations = load_script("compare"), load_script("terminations")
    argv = ["--out", str(tmp_path / "c"), "--random", "20", "--scenarios", "random_019",
            "--policies", "pd", "comp_pd", "--jobs", "1", "--reps", "10", "--no-progress"]  # fmt: skip
    assert compare.main(argv) == 0
    argv = ["--compare", str(tmp_path / "c"), "--out", str(tmp_path / "t"), "--jobs", "1",
            "--torques=-0.05,0.5", "--no-recovery", "--no-progress"]  # fmt: skip
    assert terminations.main(argv) == 0
    capsys.readouterr()
    data = json.loads((tmp_path / "t" / "terminations.json").read_text())
    s = data["report"]["scenarios"]["random_019"]
    # Both baselines lock about 0.47 N m on motor 2 at 1.13 s and spin it past 100 rad.
    assert (s["runs"], s["terminated"], s["bounds"]) == (2, 2, {"joint_angle": 2})
    assert 0.46 < s["locked_torque"]["terminated"][0] <= s["locked_torque"]["terminated"][1] < 0.47
    assert [(r["torque"], r["terminated"]) for r in data["sweeps"]["random_019"]] == [
        (-0.05, False),
        (0.5, True),
    ]
    summary = (tmp_path / "t" / "summary.md").read_text()
    assert "| random_019 | " in summary and " | 2 / 2 | joint_angle 2 |" in summary
    # The guide's tables, each in its own file: the scenario's faults from the suite.
    scenarios = (tmp_path / "t" / "scenarios.md").read_text()
    assert scenarios in summary and "stuck@2 1.13-" in scenarios
    assert "of the comparison (outside the recovery group) terminated." in scenarios
    assert "| pd | 1 / 1," in (tmp_path / "t" / "methods.md").read_text()
    assert "**random_019 with the stuck fault's" in (tmp_path / "t" / "sweeps.md").read_text()
    manifest = json.loads((tmp_path / "t" / "manifest.json").read_text())
    assert manifest["finished"] and manifest["record"]["episodes"] == 2


def test_report_of_a_comparison_without_terminations_says_so():
    rows = [{"scenario": "x", "run": "pd", "policy": "pd", "terminated": False,
             "rmse_post_onset": None}]  # fmt: skip
    assert termination_jobs(rows, [_stuck(None, name="x")], {"pd": None}, 2.0) == []
    report = termination_report(rows, [])
    assert report == {"scenarios": {}, "total": {"terminated": 0, "episodes": 1}}
    text = termination_markdown(report)
    assert "0 of 1 episodes of the comparison terminated." in text and "|" not in text


def test_a_terminated_scenario_without_events_has_no_post_onset_rmse():
    rows = [{"scenario": "x", "run": "pd", "policy": "pd", "terminated": True,
             "rmse_post_onset": None}]  # fmt: skip
    traces = [{"scenario": "x", "policy": "pd", "terminated": True, "bounds": ["non_finite"],
               "faults_at_end": [], "max_abs_theta": [1.0, 2.0], "locked_torque": []}]  # fmt: skip
    report = termination_report(rows, traces)
    assert report["scenarios"]["x"]["min_rmse_post_onset"] is None
    assert "| x | 1 / 1 | non_finite 1 | none (1) | - | 2-2 | no stuck fault |" in (
        termination_markdown(report)
    )
