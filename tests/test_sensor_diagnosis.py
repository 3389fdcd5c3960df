"""The monitor's sensor diagnosis: which sensor is faulty, told from actuator faults and contacts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym
from flexarm_gym import ActuatorFault, Contact, Scenario, SensorFault
from flexarm_gym.agents.sensor_diagnosis import run_suite, single_fault_suite, summarize
from flexarm_gym.control import PAPER_KD, PAPER_KP, pd_action
from flexarm_gym.sensor_diagnosis import SENSOR_DIAGNOSIS_LABELS
from flexarm_gym.wrappers import ResidualMonitor

gym.register_envs(flexarm_gym)

ONSET = 0.5


def _final_info(scenario, duration=1.2, **monitor):
    """The monitor's last info over a PD episode of a single env."""
    env = ResidualMonitor(gym.make("Flexarm-v0", scenario=scenario, duration=duration), **monitor)
    obs, info = env.reset(seed=0)
    limit = env.unwrapped.torque_limit
    seen = set()
    while True:
        a = pd_action(obs, np.array(PAPER_KP), np.array(PAPER_KD), limit)
        obs, _, terminated, truncated, info = env.step(a)
        seen.add(info["diagnosis"])
        if terminated or truncated:
            return info, seen


def _sensor(sensor, kind, **kw):
    return Scenario(sensor_faults=[SensorFault(sensor, ONSET, kind, **kw)])


@pytest.mark.parametrize(
    ("scenario", "label"),
    [
        (_sensor("theta_1", "bias", bias=0.005), "sensor_theta_1"),
        (_sensor("theta_2", "freeze"), "sensor_theta_2"),
        (_sensor("y_tip", "bias", bias=-0.005), "sensor_y_tip"),
        (_sensor("theta_1_rate", "bias", bias=0.05), "sensor_theta_1_rate"),
        (_sensor("theta_2_rate", "freeze"), "sensor_theta_2_rate"),
    ],
)
def test_each_sensor_label_on_the_measured_state(scenario, label):
    info, _ = _final_info(scenario)
    assert info["diagnosis"] == label
    assert ONSET <= info["sensor_detection_time"] < ONSET + 0.1
    # The paper's isolation is the residual's rule, untouched by the sensor check.
    exceeds = info["residual_exceeds"]
    assert (
        info["isolation"]
        == ["none", "joint_1", "joint_2", "joints_1_2"][int(exceeds[0]) + 2 * int(exceeds[1])]
    )


@pytest.mark.parametrize(
    "scenario",
    [
        Scenario(faults=[ActuatorFault(1, ONSET, effectiveness=0.1)]),
        Scenario(faults=[ActuatorFault(2, ONSET, "stuck")]),
        Scenario(faults=[ActuatorFault(1, ONSET, "total_loss")]),
        Scenario(contacts=[Contact(2, 0.7, ONSET, ONSET + 0.3, (1.0, 1.0), "half_sine")]),
        Scenario(),
    ],
)
def test_actuator_faults_and_contacts_name_no_sensor(scenario):
    info, seen = _final_info(scenario)
    assert not any(d.startswith("sensor_") for d in seen)
    assert info["sensor_detection_time"] == np.inf
    if scenario.faults or scenario.contacts:
        assert info["first_detection_time"] >= ONSET  # the residual still sees the event
        assert info["first_detection_time"] < np.inf


@pytest.mark.parametrize(
    ("scenario", "label"),
    [
        (_sensor("theta_1", "bias", bias=0.005, end=1.0), "sensor_theta_1"),
        (_sensor("y_tip", "freeze", end=1.0), "sensor_y_tip"),
        (Scenario(faults=[ActuatorFault(2, ONSET, effectiveness=0.1)]), None),
    ],
)
def test_labels_with_the_observer(scenario, label):
    monitor = {"state_source": "observer", "observer": {"measurement_noise": (1e-4, 1e-4)}}
    info, seen = _final_info(scenario, **monitor)
    names = {d for d in seen if d.startswith("sensor_")}
    assert names == (set() if label is None else {label})


def test_vector_env_gives_the_same_labels_and_the_suite_counts_them():
    scenarios = single_fault_suite(2, 3, 2.0)
    result = run_suite(scenarios, 2.0)
    for scenario, label, t in zip(
        result.scenarios, result.labels, result.detection_times, strict=True
    ):
        info, _ = _final_info(scenario, duration=2.0)
        assert info["sensor_detection_time"] == t
        assert info["sensor_label_code"] == (-1 if label is None else
                                             SENSOR_DIAGNOSIS_LABELS.index(label))  # fmt: skip
        if label is not None:
            assert info["diagnosis"] == label
        assert label is None or label in SENSOR_DIAGNOSIS_LABELS
    summary = summarize(result)
    assert summary["sensor"]["n"] == summary["actuator"]["n"] == summary["contact"]["n"] == 2


def test_bad_sensor_threshold():
    with pytest.raises(ValueError, match="sensor_threshold must be a positive number"):
        ResidualMonitor(gym.make("Flexarm-v0"), sensor_threshold=-1.0)
    with pytest.raises(ValueError, match="sensor_threshold"):
        gym.make_vec("Flexarm-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     monitor={"sensor_threshold": float("nan")})  # fmt: skip


def test_script_writes_the_summary(tmp_path, capsys):
    import json

    from flexarm_gym.scripts import sensor_diagnosis

    assert sensor_diagnosis.main(["--per-group", "1", "--duration", "1.5", "--out",
                                  str(tmp_path)]) == 0  # fmt: skip
    data = json.loads((tmp_path / "sensor_diagnosis.json").read_text())
    assert data["summary"]["sensor"]["n"] == 1
    assert json.loads((tmp_path / "manifest.json").read_text())["finished"] is True
    assert "sensor faults named right" in capsys.readouterr().out
