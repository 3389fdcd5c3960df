"""Tests of scripts/compare.py (the fault-aware comparison of policies over a scenario suite)."""

from __future__ import annotations

import json

import pytest
from helpers import load_script

from flexarm_gym.scenario import Scenario

cmp = load_script("compare")

_TYPES = {
    "policy": str,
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
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    argv = ["--out", str(out), "--random", "1", "--duration", "6", "--jobs", "1",
            "--policies", "pd", "comp_pd", "--scenarios", "paper_case_1", "random_000",
            "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    rows = json.loads((out / "results.json").read_text())
    return out, rows


def test_build_suite_reproducible():
    a = cmp.build_suite(3, 0, 30.0)
    b = cmp.build_suite(3, 0, 30.0)
    assert a == b
    names = [s.name for s in a]
    assert names == [f"paper_case_{k}" for k in (1, 2, 3, 4)] + [
        "fault_free", "random_000", "random_001", "random_002"
    ]  # fmt: skip
    assert a[4] == Scenario(name="fault_free")
    # a prefix of a longer draw, different for another seed, and picklable as dicts
    assert cmp.build_suite(5, 0, 30.0)[:8] == a
    assert cmp.build_suite(3, 1, 30.0)[5:] != a[5:]
    assert [Scenario.from_dict(s.to_dict()) for s in a] == a
    # onsets of the random scenarios lie in the episode
    for s in cmp.build_suite(20, 0, 6.0)[5:]:
        assert s.onset_time() is None or s.onset_time() <= 0.8 * 6.0


def test_expected_isolation_paper_rule():
    f = (False, False)
    assert cmp.expected_isolation(f, f) == "none"
    assert cmp.expected_isolation((True, False), f) == "joint_1"
    assert cmp.expected_isolation(f, (True, False)) == "joint_1"
    assert cmp.expected_isolation((False, True), f) == "joint_2"
    assert cmp.expected_isolation(f, (False, True)) == "joints_1_2"
    assert cmp.expected_isolation((True, True), f) == "joints_1_2"
    assert cmp.expected_isolation((False, True), (True, False)) == "joints_1_2"


def test_results_json_well_formed(small_run):
    _, rows = small_run
    assert len(rows) == 4
    assert {(r["policy"], r["scenario"]) for r in rows} == {
        (p, s) for p in ("pd", "comp_pd") for s in ("paper_case_1", "random_000")
    }
    for row in rows:
        assert tuple(row) == cmp.ROW_KEYS
        for key, types in _TYPES.items():
            assert isinstance(row[key], types), (key, row[key])
        assert row["n_steps"] == 3000  # every 2 ms control period of 6 s
        assert not row["terminated"]
        assert row["end_time"] == pytest.approx(6.0)
        assert 0.0 <= row["saturation_fraction"] <= 1.0
        assert row["max_error"] >= row["rmse"] / 2**0.5 - 1e-12


def test_outputs_exist(small_run):
    out, _ = small_run
    summary = (out / "summary.md").read_text()
    assert "| pd |" in summary and "| comp_pd |" in summary
    assert "paper_case_1" in summary
    for name in ("boxplot_post_fault_rmse.png", "case1_pd.png", "case1_comp_pd.png"):
        assert (out / name).stat().st_size > 1000, name


def test_case1_compensation_and_isolation(small_run):
    _, rows = small_run
    by = {(r["policy"], r["scenario"]): r for r in rows}
    pd, comp = by[("pd", "paper_case_1")], by[("comp_pd", "paper_case_1")]
    assert comp["rmse_post_onset"] < pd["rmse_post_onset"]
    assert pd["isolation_correct"] is True
    assert pd["isolation_detail"] == {"joint_1": "joint_1"}
    assert pd["onset_time"] == 5.0
    assert 0.0 <= pd["detection_delay"] < 0.01
    assert pd["false_alarm"] is False


def test_fault_free_episode():
    row = cmp.run_episode("pd", Scenario(name="fault_free"), 1.0, record_series=True)
    assert row["rmse_post_onset"] is None
    assert row["isolation_correct"] is None
    assert row["detection_time"] is None and row["detection_delay"] is None
    assert row["false_alarm"] is False
    series = row.pop("series")
    assert series["time"].shape == (501,)  # the reset and 500 control periods
    assert series["residual"].shape == (501, 2)
    assert series["threshold"] == pytest.approx(0.01)
    json.dumps(row, allow_nan=False)


def test_unknown_policy_and_scenario(tmp_path):
    with pytest.raises(SystemExit):
        cmp.main(["--out", str(tmp_path), "--policies", "nope", "--random", "0"])
    with pytest.raises(SystemExit):
        cmp.main(["--out", str(tmp_path), "--scenarios", "nope", "--random", "0"])
    with pytest.raises(ValueError):
        cmp.run_episode("nope", Scenario(), 0.1)


def test_learned_policy_path(tmp_path):
    """An untrained SAC policy folder, added with --policy-dirs, run in a 2-process pool."""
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

    out = tmp_path / "out"
    argv = ["--out", str(out), "--random", "0", "--duration", "2", "--jobs", "2",
            "--policy-dirs", str(folder), "--policies", "pd", "tiny_sac",
            "--scenarios", "paper_case_1", "fault_free", "--no-progress"]  # fmt: skip
    assert cmp.main(argv) == 0
    rows = json.loads((out / "results.json").read_text())
    assert [(r["policy"], r["scenario"]) for r in rows] == [
        ("pd", "paper_case_1"), ("tiny_sac", "paper_case_1"),
        ("pd", "fault_free"), ("tiny_sac", "fault_free"),
    ]  # fmt: skip
    learned = rows[1]
    for key, types in _TYPES.items():
        assert isinstance(learned[key], types), (key, learned[key])
    # recorded at every control period below the 20 ms policy step
    assert learned["n_steps"] == 1000 or learned["terminated"]
    assert (out / "case1_tiny_sac.png").is_file()
    assert "| tiny_sac |" in (out / "summary.md").read_text()
