"""The monitor's sensor diagnosis: which sensor is faulty, told from actuator faults and contacts."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym
from flexarm_gym import ActuatorFault, Contact, FlexarmEnv, Scenario, SensorFault, kernels
from flexarm_gym.agents.sensor_diagnosis import run_suite, single_fault_suite, summarize
from flexarm_gym.control import PAPER_KD, PAPER_KP, pd_action
from flexarm_gym.monitor import MonitorCore, MonitorSettings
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


@pytest.mark.parametrize("state_source", ["measured", "observer"])
def test_the_check_in_the_residuals_compiled_call_equals_the_check_alone(state_source):
    # Below kernels.PARALLEL_MIN_ENVS envs monitor_step runs the sensor check in the
    # residual's compiled call, from there on after it: both are the check on its own
    # (SensorCheck.update), bit for bit, and so is the residual.
    faults = [SensorFault("theta_1", 0.1, "bias", bias=0.005),
              SensorFault("theta_2_rate", 0.05, "freeze")]  # fmt: skip
    env = FlexarmEnv(scenario=Scenario(sensor_faults=faults), duration=0.3)
    options = {"state_source": state_source}
    if state_source == "observer":
        options["observer"] = {"measurement_noise": (1e-4, 1e-4)}
    settings = MonitorSettings.create(env.model, env.sim_dt, options)
    n = kernels.PARALLEL_MIN_ENVS
    fused, batched = MonitorCore(settings, 1), MonitorCore(settings, n)
    obs, _ = env.reset(seed=0)
    s = env.last_samples
    fused.reset(np.ones(1, bool), s.q[-1:], s.outputs[-1:])
    batched.reset(np.ones(n, bool), np.repeat(s.q[-1:], n, 0), np.repeat(s.outputs[-1:], n, 0))
    alone = copy.deepcopy(fused.sensor_check)
    limit = env.torque_limit
    while True:
        obs, _, terminated, truncated, _ = env.step(
            pd_action(obs, np.array(PAPER_KP), np.array(PAPER_KD), limit)
        )
        s = env.last_samples
        k = len(s.time) - 1
        args = (s.q[None], s.qd[None], s.outputs[None], np.array([k]),
                np.array([s.first_substep]), np.ascontiguousarray(s.u_commanded[:1]))  # fmt: skip
        fused.update(*args)
        batched.update(*(np.ascontiguousarray(np.repeat(a, n, 0)) for a in args))
        alone.update(args[0], args[1], args[2], fused._work[1], args[3], args[4])
        np.testing.assert_array_equal(fused.sensor_check.state[0], alone.state[0])
        np.testing.assert_array_equal(batched.sensor_check.state, np.repeat(alone.state, n, 0))
        np.testing.assert_array_equal(batched.state, np.repeat(fused.state, n, 0))
        if terminated or truncated:
            break
    assert fused.info(0)["diagnosis"].startswith("sensor_")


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
