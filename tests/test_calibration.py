"""Tests of the threshold calibration and its evaluation (flexarm_gym.calibration)."""

from __future__ import annotations

import numpy as np
import pytest

from flexarm_gym.calibration import (
    calibrate_thresholds,
    episode_maxima,
    evaluate,
    expected_isolation,
    residual_traces,
    roc_curve,
)
from flexarm_gym.scenario import ActuatorFault, Contact, Scenario, paper_case

TARGET = 0.1


@pytest.fixture(scope="module")
def fault_free():
    return residual_traces(10, 0, 2.0, 0.05)


def test_traces_shape(fault_free):
    assert fault_free.residual.shape == (10, 1000, 2)
    assert fault_free.time.shape == (1000,)
    assert np.isclose(fault_free.time[-1], 2.0)
    assert np.all(fault_free.residual >= 0)


def test_calibrated_thresholds_bound_false_alarms(fault_free):
    th = calibrate_thresholds(fault_free.residual, false_alarm_rate=TARGET)
    assert th.shape == (2,) and np.all(th > 0)
    maxima = episode_maxima(fault_free.residual)
    alarms = (maxima >= th).any(axis=1)
    assert alarms.mean() <= TARGET
    # A margin scales the thresholds.
    np.testing.assert_allclose(calibrate_thresholds(fault_free, TARGET, margin=2.0), 2 * th)


def test_evaluate_paper_case_1_detects_joint_1(fault_free):
    th = calibrate_thresholds(fault_free.residual, false_alarm_rate=0.01)
    rows, summary = evaluate(th, [paper_case(1)], model_error=0.05, seed=0, duration=6.0)
    row = rows[0]
    assert row["detected"] and not row["false_alarm"]
    assert row["isolation"][0]
    assert 0.0 <= row["delay"] < 0.5
    assert summary["missed"] == 0 and summary["n_faulty"] == 1


def test_expected_isolation_rule():
    assert expected_isolation(paper_case(1)) == (True, False)
    assert expected_isolation(paper_case(2)) == (False, True)
    assert expected_isolation(paper_case(3)) == (True, False)  # first event only
    assert expected_isolation(paper_case(4)) == (True, False)
    tip = Scenario(contacts=(Contact(link=2, position=0.7, start=1.0, end=2.0, force=(1, 1)),))
    assert expected_isolation(tip) == (True, True)
    assert expected_isolation(Scenario()) is None
    both = Scenario(faults=(ActuatorFault(joint=1, start=1.0), ActuatorFault(joint=2, start=1.0)))
    assert expected_isolation(both) is None


def test_roc_monotone():
    rng = np.random.default_rng(0)
    ff = rng.exponential(0.1, (50, 2))
    faulty = rng.exponential(1.0, (30, 2))
    grid = np.logspace(-3, 1, 40)
    fa, det = roc_curve(ff, faulty, grid)
    assert fa.shape == det.shape == (40,)
    assert np.all(np.diff(fa) <= 0) and np.all(np.diff(det) <= 0)
    assert fa[0] == 1.0 and det[-1] < 1.0
    fa2, det2 = roc_curve(ff, faulty, np.stack([grid, 2 * grid], axis=1))
    assert np.all(np.diff(fa2) <= 0) and np.all(np.diff(det2) <= 0)


@pytest.mark.parametrize("rate", [0.0, 1.0, -0.1, 1.5, True])
def test_bad_false_alarm_rate(fault_free, rate):
    with pytest.raises(ValueError, match="false_alarm_rate"):
        calibrate_thresholds(fault_free.residual, false_alarm_rate=rate)


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"\(n, T, 2\)"):
        calibrate_thresholds(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="margin"):
        calibrate_thresholds(np.ones((3, 4, 2)), margin=-1.0)
    with pytest.raises(ValueError, match="n_episodes"):
        residual_traces(0, 0, 1.0, 0.05)
    with pytest.raises(ValueError, match="duration"):
        residual_traces(2, 0, -1.0, 0.05)
    with pytest.raises(ValueError, match="model_error"):
        residual_traces(2, 0, 1.0, 0.5)
    with pytest.raises(ValueError, match="seed"):
        residual_traces(2, -3, 1.0, 0.05)
    with pytest.raises(ValueError, match="thresholds"):
        evaluate([0.1, -1.0], [paper_case(1)], 0.05, 0, 1.0)
    with pytest.raises(ValueError, match="thresholds_grid"):
        roc_curve(np.ones((2, 2)), np.ones((2, 2)), [0.1, 0.0])
    with pytest.raises(ValueError, match="fault_free_maxima"):
        roc_curve(np.ones(2), np.ones((2, 2)), [0.1])
