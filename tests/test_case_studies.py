"""Tests of the paper's case studies: the library (flexarm_gym.agents.experiments.case_studies) and, end to
end, the script (flexarm-case-studies)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import load_script

from flexarm_gym.agents.experiments import case_studies as cs


@pytest.fixture(scope="module")
def case1_short():
    return cs.run_case(1, duration=6.0)


def test_no_detection_is_reported_inside_the_monitors_blanking_window():
    # Noisy-observer sensing: the observer's start-up transient drives |r| far above the base
    # threshold in the first second, which the monitor blanks (threshold +inf there). The
    # summary reads detections against the threshold in force, as the monitor does, so
    # nothing is detected before case 1's fault at 5 s; read against the constant base
    # threshold, the same series gave "0.002 (false alarm)" on both joints.
    setup = cs.SENSING["noisy-observer"]
    series = cs.run_case(1, duration=2.0, sensing="noisy-observer")
    t, threshold = series["time"], series["threshold"]
    assert threshold.shape == (t.size, 2)
    blanked = t < setup["monitor"]["blanking"] - 1e-9
    armed = t > setup["monitor"]["blanking"] + 1e-9  # (the step that ends the window arms)
    assert np.isinf(threshold[blanked]).all() and np.isfinite(threshold[armed]).all()
    assert (threshold[armed] >= np.asarray(setup["threshold"]) - 1e-12).all()  # + k sigma(t)
    assert (np.abs(series["residual"][blanked]) > np.asarray(setup["threshold"])).any(axis=0).all()
    summary = cs.summarize_case(1, series, setup["threshold"])
    for joint in ("joint_1", "joint_2"):
        assert summary["detection"][joint]["time"] is None, joint
        assert not summary["detection"][joint]["false_alarm"], joint
    assert summary["first_detection"]["time"] is None
    without = {key: value for key, value in series.items() if key != "threshold"}
    constant = cs.summarize_case(1, without, setup["threshold"])["detection"]
    assert constant["joint_1"]["time"] == constant["joint_2"]["time"] == 0.002


def test_run_case_series_shapes(case1_short):
    s = case1_short
    T = s["time"].shape[0]
    assert T == 3001  # reset + 3000 steps of 2 ms
    assert s["time"][0] == 0.0 and s["time"][-1] == pytest.approx(6.0)
    for key in ("theta_c", "theta_c_ref", "u_commanded", "u_delivered", "residual"):
        assert s[key].shape == (T, 2), key
    assert s["residual_full"].shape[0] == T and s["residual_full"].shape[1] >= 3
    assert s["tau_ext"].shape == s["residual_full"].shape
    assert s["y_tip"].shape == (T,)
    assert s["fault_active"].dtype == bool and s["contact_active"].dtype == bool
    assert s["isolation"].shape == (T,) and s["diagnosis"].shape == (T,)
    assert s["contact_position"].dtype == float and np.all(np.isnan(s["contact_position"]))
    # Fault ground truth: motor 1 from 5 s; delivered 10 % of commanded.
    after = s["time"] > 5.01
    assert s["fault_active"][after, 0].all() and not s["fault_active"][:, 1].any()
    np.testing.assert_allclose(
        s["u_delivered"][after, 0], 0.1 * s["u_commanded"][after, 0], atol=1e-12
    )


def test_summarize_case_1(case1_short):
    summary = cs.summarize_case(1, case1_short, 0.01)
    j1, j2 = summary["detection"]["joint_1"], summary["detection"]["joint_2"]
    assert 5.0 < j1["time"] <= 5.02
    assert 0.0 < j1["delay"] <= 0.02
    assert not j1["false_alarm"]
    assert j2["time"] is None and j2["delay"] is None and not j2["false_alarm"]
    assert [d["label"] for d in summary["isolation"]] == ["joint_1"]
    assert summary["isolation"][0]["first_time"] == pytest.approx(j1["time"])
    (row,) = summary["tracking"]
    assert row["joint"] == 1 and row["max_true"] > 0.5
    assert row["relative_error_percent"] < 10.0
    assert summary["contacts"] == []
    json.dumps(summary, allow_nan=False)


def test_true_extra_torque_before_fault_is_zero(case1_short):
    u_f = cs.true_extra_torque(case1_short)
    before = case1_short["time"] < 5.0
    assert np.all(u_f[before] == 0.0)
    # The residual stays far below the threshold before the onset.
    assert np.max(np.abs(case1_short["residual"][before])) < 1e-3


def test_label_sequence():
    t = np.arange(6) * 0.5
    labels = np.array(["none", "joint_1", "joint_1", "joints_1_2", "joint_1", "none"])
    seq = cs.label_sequence(t, labels)
    assert [d["label"] for d in seq] == ["joint_1", "joints_1_2"]
    assert seq[0]["first_time"] == 0.5 and seq[0]["total_time"] == pytest.approx(1.5)
    assert seq[1]["first_time"] == 1.5


def test_main_writes_outputs(tmp_path, capsys):
    script = load_script("case_studies")
    out = tmp_path / "cs"
    assert script.main(["--cases", "1", "--duration", "6", "--out", str(out), "--jobs", "1"]) == 0
    for name in ("case1_outputs.png", "case1_torques.png", "case1_residuals.png"):
        path = out / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert path.stat().st_size < 300_000, name
    table = (out / "case_studies.md").read_text()
    assert "| 1 |" in table and "joint_1" in table
    report = json.loads((out / "case_studies.json").read_text())
    assert report["parameters"]["duration"] == 6.0
    (case,) = report["cases"]
    assert case["case"] == 1
    assert 5.0 < case["detection"]["joint_1"]["time"] <= 5.02
    assert case["detection"]["joint_2"]["time"] is None
    assert "Case studies" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["finished"] is True and manifest["program"] == "flexarm-case-studies"
    assert sorted(manifest["files"]) == sorted(
        ["case1_outputs.png", "case1_torques.png", "case1_residuals.png", "case_studies.json",
         "case_studies.md"]
    )  # fmt: skip


def test_cli_rejects_bad_arguments(tmp_path):
    script = load_script("case_studies")
    for argv in (["--cases", "5"], ["--duration", "0"], ["--gain", "-1"], ["--jobs", "0"]):
        with pytest.raises(SystemExit):
            script.main([*argv, "--out", str(tmp_path)])


def test_run_case_studies_in_workers_matches_one_by_one(case1_short):
    cases = cs.run_case_studies([2, 1], duration=6.0, workers=2)
    assert [c.number for c in cases] == [2, 1]
    one = cases[1]
    for key, values in case1_short.items():
        np.testing.assert_array_equal(one.series[key], values, err_msg=key)
    assert one.summary == cs.summarize_case(1, case1_short, 0.01)
    assert cases[0].summary["detection"]["joint_2"]["delay"] <= 0.02
    assert one.wall_time > 0
    with pytest.raises(ValueError):
        cs.run_case_studies([1, 5])


def test_no_detection_reads_as_none_whatever_the_monitor_reports(case1_short):
    """A joint never detected gives None, whether the monitor says NaN or +inf."""
    for never in (np.nan, np.inf):
        series = dict(case1_short)
        times = np.array(series["joint_detection_times"], dtype=float)
        times[:, 1] = never
        series["joint_detection_times"] = times
        summary = cs.summarize_case(1, series, 0.01)
        assert summary["detection"]["joint_2"]["monitor_time"] is None
        json.dumps(summary, allow_nan=False)


def test_case_4_first_contact():
    series = cs.run_case(4, duration=12.5)
    summary = cs.summarize_case(4, series, 0.01)
    assert 10.0 < summary["detection"]["joint_1"]["time"] <= 10.02
    assert summary["detection"]["joint_2"]["time"] is None
    assert [d["label"] for d in summary["isolation"]] == ["joint_1"]
    (contact,) = summary["contacts"]
    assert contact["link"] == 1
    assert math.isclose(contact["peak_residual"][0], contact["peak_true"][0], rel_tol=0.05)
