"""Tests of the comparison's library (flexarm_gym.agents.experiments.evaluation)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from roundoff import gamma, gap

from flexarm_gym.agents.experiments import evaluation as ev
from flexarm_gym.scenario import Scenario

_TYPES = {
    "policy": str,
    "run": str,
    "scenario": str,
    "onset_time": (float, type(None)),
    "rmse": float,
    "rmse_post_onset": (float, type(None)),
    "max_error": float,
    "rms_torque": float,
    "saturation_fraction": float,
    "detection_time": (float, type(None)),
    "detection_delay": (float, type(None)),
    "false_alarm": bool,
    "isolation_correct": (bool, type(None)),
    "isolation_detail": dict,
    "terminated": bool,
    "n_steps": int,
    "end_time": float,
    "wall_time": float,
}


@pytest.fixture(scope="module")
def small_rows():
    suite = [s for s in ev.build_suite(1, 0, 6.0) if s.name in ("paper_case_1", "random_000")]
    jobs = ev.comparison_jobs(suite, {"pd": None, "comp_pd": None}, 6.0, ["paper_case_1"])
    return ev.run_comparison(jobs, workers=1)


def test_build_suite_reproducible():
    a = ev.build_suite(3, 0, 30.0)
    b = ev.build_suite(3, 0, 30.0)
    assert a == b
    names = [s.name for s in a]
    assert names == [f"paper_case_{k}" for k in (1, 2, 3, 4)] + [
        "fault_free", "random_000", "random_001", "random_002"
    ]  # fmt: skip
    assert a[4] == Scenario(name="fault_free")
    # a prefix of a longer draw, different for another seed, and picklable as dicts
    assert ev.build_suite(5, 0, 30.0)[:8] == a
    assert ev.build_suite(3, 1, 30.0)[5:] != a[5:]
    assert [Scenario.from_dict(s.to_dict()) for s in a] == a
    # onsets of the random scenarios lie in the episode
    for s in ev.build_suite(20, 0, 6.0)[5:]:
        assert s.onset_time() is None or s.onset_time() <= 0.8 * 6.0


def test_expected_isolation_label_paper_rule():
    f = (False, False)
    label = ev.expected_isolation_label
    assert label(f, f) == "none"
    assert label((True, False), f) == "joint_1"
    assert label(f, (True, False)) == "joint_1"
    assert label((False, True), f) == "joint_2"
    assert label(f, (False, True)) == "joints_1_2"
    assert label((True, True), f) == "joints_1_2"
    assert label((False, True), (True, False)) == "joints_1_2"


def test_no_detection_is_none_whatever_the_monitor_reports():
    for none in (None, math.nan, math.inf, np.float64(np.inf)):
        assert ev.detection_time(none) is None
    assert ev.detection_time(np.float64(5.001)) == 5.001


def test_comparison_jobs_are_scenario_by_policy_and_keep_series_where_asked():
    suite = ev.build_suite(0, 0, 6.0)
    jobs = ev.comparison_jobs(suite, {"pd": None, "comp_pd": None}, 6, ["paper_case_2"])
    assert [(j.scenario.name, j.policy) for j in jobs[:4]] == [
        ("paper_case_1", "pd"), ("paper_case_1", "comp_pd"),
        ("paper_case_2", "pd"), ("paper_case_2", "comp_pd"),
    ]  # fmt: skip
    assert [j.record_series for j in jobs[:4]] == [False, False, True, True]
    assert all(j.duration == 6.0 and isinstance(j.duration, float) for j in jobs)


def test_rows_well_formed(small_rows):
    rows = small_rows
    assert [(r["policy"], r["scenario"]) for r in rows] == [
        (p, s) for s in ("paper_case_1", "random_000") for p in ("pd", "comp_pd")
    ]
    for row in rows:
        series = row.pop("series", None)
        assert (series is not None) == (row["scenario"] == "paper_case_1")
        assert tuple(row) == ev.ROW_KEYS
        for key, types in _TYPES.items():
            assert isinstance(row[key], types), (key, row[key])
        assert row["n_steps"] == 3000  # every 2 ms control period of 6 s
        assert not row["terminated"]
        assert row["end_time"] == pytest.approx(6.0)
        assert 0.0 <= row["saturation_fraction"] <= 1.0
        # rmse^2 <= 2 max^2 exactly; the running sum of 2 n squares, the division, the square
        # root and / 2**0.5 round the left side by at most gamma(2 n + 4) (the max is exact).
        slack = gamma(2 * row["n_steps"] + 4) * row["rmse"]
        assert row["max_error"] >= row["rmse"] / 2**0.5 - slack
        json.dumps(row, allow_nan=False)
        if series is not None:
            row["series"] = series


def test_metrics_match_an_independent_computation_from_the_series(small_rows):
    """The recorder's running sums against the same metrics from the recorded series."""
    for row in small_rows:
        if "series" not in row:
            continue
        s = row["series"]
        e = (s["theta_c_ref"] - s["theta_c"])[1:]  # the reset's row is not a control period
        u = s["u_commanded"][1:]
        t = s["time"][1:]
        assert len(t) == row["n_steps"]
        np.testing.assert_allclose(row["rmse"], np.sqrt(np.mean(np.sum(e**2, axis=1))))
        post = t >= row["onset_time"]
        np.testing.assert_allclose(
            row["rmse_post_onset"], np.sqrt(np.mean(np.sum(e[post] ** 2, axis=1)))
        )
        np.testing.assert_allclose(row["max_error"], np.max(np.abs(e)))
        np.testing.assert_allclose(row["rms_torque"], np.sqrt(np.mean(np.sum(u**2, axis=1))))
        first = t[np.flatnonzero(np.any(np.abs(s["residual"][1:]) >= s["threshold"], axis=1))[0]]
        # the monitor's detection (sensor resolution) lies within the step that crossed
        # Both are sample indices times dt (one rounding each), the subtraction one more.
        slack = gap(3, first)
        assert first - 0.002 - slack <= row["detection_time"] <= first + slack


def test_case1_compensation_and_isolation(small_rows):
    by = {(r["policy"], r["scenario"]): r for r in small_rows}
    pd, comp = by[("pd", "paper_case_1")], by[("comp_pd", "paper_case_1")]
    assert comp["rmse_post_onset"] < pd["rmse_post_onset"]
    assert pd["isolation_correct"] is True
    assert pd["isolation_detail"] == {"joint_1": "joint_1"}
    assert pd["onset_time"] == 5.0
    assert 0.0 <= pd["detection_delay"] < 0.01
    assert pd["false_alarm"] is False


def test_fault_free_episode():
    row = ev.compare_episode("pd", Scenario(name="fault_free"), 1.0, record_series=True)
    assert row["rmse_post_onset"] is None
    assert row["isolation_correct"] is None
    assert row["detection_time"] is None and row["detection_delay"] is None
    assert row["false_alarm"] is False
    series = row.pop("series")
    assert series["time"].shape == (501,)  # the reset and 500 control periods
    assert series["residual"].shape == (501, 2)
    assert series["threshold"] == pytest.approx(0.01)
    json.dumps(row, allow_nan=False)


def test_unknown_policy():
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        ev.compare_episode("nope", Scenario(), 0.1)


def test_a_learned_policy_is_recorded_below_its_two_rate_wrapper(tmp_path):
    """An untrained SAC policy folder, run in a 2-process pool next to the PD."""
    from stable_baselines3 import SAC

    from flexarm_gym.agents.learned import make_policy_env

    folder = tmp_path / "tiny_sac"
    folder.mkdir()
    env = make_policy_env("fault_aware", "paper_case_1", duration=2.0)
    model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, buffer_size=10, seed=0)
    model.save(folder / "model.zip")
    config = {"name": "tiny_sac", "algo": "sac", "flavour": "fault_aware", "inner_steps": 10,
              "correction_limit": [15.0, 10.0], "training": {"timesteps": 0}}  # fmt: skip
    (folder / "config.json").write_text(json.dumps(config))
    env.close()

    available = ev.available_policies([folder])
    assert available["tiny_sac"] == str(folder.resolve())
    suite = [s for s in ev.build_suite(0, 0, 2.0) if s.name in ("paper_case_1", "fault_free")]
    policies = {name: available[name] for name in ("pd", "tiny_sac")}
    jobs = ev.comparison_jobs(suite, policies, 2.0, ["paper_case_1"])
    rows = ev.run_comparison(jobs, workers=2)
    assert [(r["policy"], r["scenario"]) for r in rows] == [
        ("pd", "paper_case_1"), ("tiny_sac", "paper_case_1"),
        ("pd", "fault_free"), ("tiny_sac", "fault_free"),
    ]  # fmt: skip
    learned = rows[1]
    for key, types in _TYPES.items():
        assert isinstance(learned[key], types), (key, learned[key])
    # recorded at every control period below the 20 ms policy step
    assert learned["n_steps"] == 1000 or learned["terminated"]
    assert learned["series"]["time"].shape == (learned["n_steps"] + 1,)
    # the same episode in this process gives the same numbers
    again = ev.run_comparison_job(jobs[1])
    for key in ev.ROW_KEYS:
        if key != "wall_time":
            assert again[key] == learned[key], key
    with pytest.raises(ValueError, match="two policies are named"):
        other = tmp_path / "copy"
        other.mkdir()
        (other / "config.json").write_text(json.dumps(config))
        ev.available_policies([folder, other])
