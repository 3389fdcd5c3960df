"""The monitor's sensor diagnosis: which sensor is faulty, told from actuator faults and contacts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym
from flexarm_gym import ActuatorFault, Contact, Scenario, SensorFault
from flexarm_gym.agents.experiments.diagnosis_study import (
    ESTIMATED_KINDS,
    SETTINGS,
    TRUE_KINDS,
    accepted_kinds,
    confusion,
    episode_rows,
    evaluate,
    label_class,
    rate,
    run_suite,
    single_fault_suite,
    summarize,
    wilson_interval,
)
from flexarm_gym.dynamics import kernels
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.monitor.core import MonitorCore
from flexarm_gym.monitor.sensor_check import SENSOR_DIAGNOSIS_LABELS, SensorCheck
from flexarm_gym.sim.control import PAPER_KD, PAPER_KP, pd_action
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


def test_script_writes_the_tables(tmp_path, capsys):
    import json

    from flexarm_gym.scripts import sensor_diagnosis

    assert sensor_diagnosis.main(["--per-group", "1", "--fault-free", "1", "--duration", "1.5",
                                  "--setting", "full", "--out", str(tmp_path)]) == 0  # fmt: skip
    data = json.loads((tmp_path / "diagnosis_full.json").read_text())
    assert data["sensor_summary"]["sensor"]["n"] == 1
    assert len(data["episodes"]) == 4 and np.sum(data["class_confusion"]) == 4
    assert (tmp_path / "diagnosis_full.png").stat().st_size > 0
    assert json.loads((tmp_path / "manifest.json").read_text())["finished"] is True
    assert "class confusion" in capsys.readouterr().out
    # diagnosis_full.md: the tables the docs include, from the same numbers.
    table = (tmp_path / "diagnosis_full.md").read_text()
    right = data["rates"]["sensor_right"]
    assert f"| sensor faults named as the right sensor | {right['k']}/1, " in table
    rows = [line for line in table.splitlines() if line.startswith("| none | ")]
    assert rows[0] == "| none | " + " | ".join(map(str, data["class_confusion"][0])) + " |"
    assert "Setting `full`: 4 episodes (1 per group, 1 fault-free) of 1.5 s" in table


# ---------------------------------------------------------------------- the evaluation


def test_wilson_interval_against_hand_computed_values():
    # z^2 / (n + z^2) at 0 of 10; centre 0.5 +- z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n).
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.27753, abs=1e-5))
    assert wilson_interval(10, 10) == (pytest.approx(0.72247, abs=1e-5), 1.0)
    low, high = wilson_interval(5, 10)
    assert (low, high) == (pytest.approx(0.23659, abs=1e-5), pytest.approx(0.76341, abs=1e-5))
    assert wilson_interval(0, 0) == (0.0, 1.0)
    low, high = wilson_interval(1, 200)  # a small rate: the interval is asymmetric
    assert low < 0.005 < high and high - 0.005 > 0.005 - low
    low, high = wilson_interval(3, 4)
    assert rate(3, 4) == {"k": 3, "n": 4, "rate": 0.75, "low": low, "high": high}
    for bad in ((5, 4), (-1, 4), (1.0, 4), (True, 4)):
        with pytest.raises(ValueError, match="successes"):
            wilson_interval(*bad)


def test_confusion_counts_hand_counted_cases():
    truths = ["a", "a", "b", "c", "c", "c"]
    predicted = ["a", "b", "b", "c", "a", "c"]
    m = confusion(truths, predicted, ("a", "b", "c"), ("a", "b", "c", "x"))
    assert m.tolist() == [[1, 1, 0, 0], [0, 1, 0, 0], [1, 0, 2, 0]]
    with pytest.raises(ValueError, match="'z' is not one of"):
        confusion(["z"], ["a"], ("a",), ("a",))
    with pytest.raises(ValueError, match="prediction 'z'"):
        confusion(["a"], ["z"], ("a",), ("a",))
    with pytest.raises(ValueError, match="2 truths for 1"):
        confusion(["a", "a"], ["a"], ("a",), ("a",))


def test_label_classes_and_accepted_kinds():
    assert [label_class(d) for d in ("none", None, "joint_1", "motor_2", "joint_1+motor_2",
                                     "forearm_contact", "sensor_y_tip")] == [
        "none", "none", "actuator", "actuator", "actuator", "contact", "sensor"]  # fmt: skip
    # The identifier's own equivalences: e below its tolerance is a total loss, a capped
    # drift past its cap a bias.
    assert accepted_kinds(ActuatorFault(1, 1.0, "effectiveness", effectiveness=0.02), 2.0) == (
        "effectiveness", "total_loss")  # fmt: skip
    assert accepted_kinds(ActuatorFault(1, 1.0, "effectiveness", effectiveness=0.5), 2.0) == (
        "effectiveness",)  # fmt: skip
    capped = ActuatorFault(1, 1.0, "drift", rate=0.1, bias=0.2)
    assert accepted_kinds(capped, 2.9) == ("drift",)
    assert accepted_kinds(capped, 3.1) == ("drift", "bias")


def _row(true_class, label_class="none", **kw):
    row = {"true_class": true_class, "label_class": label_class, "true_kind": None,
           "estimated_kind": None, "kind_right": None, "true_sensor": None,
           "true_sensor_kind": None, "sensor_label": None, "false_alarm": False, "delay": None,
           "diverged": False, "estimate_error": None}  # fmt: skip
    row.update(kw)
    return row


def test_evaluate_bookkeeping_on_hand_made_rows():
    rows = [
        _row("none"),
        _row("none", "actuator", false_alarm=True),
        _row(
            "actuator",
            "actuator",
            true_kind="bias",
            estimated_kind="bias",
            kind_right=True,
            delay=0.01,
        ),
        _row(
            "actuator",
            "sensor",
            true_kind="stuck",
            estimated_kind="total_loss",
            kind_right=False,
            sensor_label="sensor_theta_1",
            delay=0.03,
        ),
        _row(
            "actuator",
            "actuator",
            true_kind="intermittent",
            estimated_kind="effectiveness",
            kind_right=False,
            delay=0.02,
        ),
        _row(
            "sensor",
            "sensor",
            true_sensor="theta_1",
            true_sensor_kind="bias",
            sensor_label="sensor_theta_1",
            delay=0.001,
        ),
        # Named right, but before the onset: a false alarm, not a right sensor.
        _row(
            "sensor",
            "sensor",
            true_sensor="y_tip",
            true_sensor_kind="freeze",
            sensor_label="sensor_y_tip",
            false_alarm=True,
        ),
        _row(
            "sensor",
            "sensor",
            true_sensor="theta_2",
            true_sensor_kind="bias",
            sensor_label="sensor_theta_1",
            delay=0.002,
        ),
        _row("contact", "actuator", delay=0.1),
    ]
    table = evaluate(rows)
    assert table["class_confusion"] == [[1, 1, 0, 0], [0, 2, 0, 1], [0, 1, 0, 0], [0, 0, 0, 3]]
    kinds = np.array(table["kind_confusion"])
    assert kinds.sum() == 3
    assert kinds[TRUE_KINDS.index("stuck"), ESTIMATED_KINDS.index("total_loss")] == 1
    r = table["rates"]
    assert (r["kind_right"]["k"], r["kind_right"]["n"]) == (1, 2)  # intermittent left out
    assert (r["kind_right_all"]["k"], r["kind_right_all"]["n"]) == (1, 3)
    assert (r["sensor_right"]["k"], r["sensor_right"]["n"]) == (1, 3)
    assert (r["actuator_as_sensor"]["k"], r["actuator_as_sensor"]["n"]) == (1, 3)
    assert (r["false_alarm"]["k"], r["false_alarm"]["n"]) == (1, 2)
    assert (r["false_alarm_any"]["k"], r["false_alarm_any"]["n"]) == (2, 9)
    assert (r["detected_sensor"]["k"], r["detected_sensor"]["n"]) == (2, 3)
    assert table["delays"]["actuator"] == {"n": 3, "median": 0.02, "max": 0.03}
    assert table["per_sensor_kind"] == {"theta_1/bias": "1/1", "theta_2/bias": "0/1",
                                        "y_tip/freeze": "0/1"}  # fmt: skip


def test_suite_rows_on_a_handful_of_episodes():
    onset_ = 0.5
    scenarios = [
        Scenario([ActuatorFault(1, onset_, "effectiveness", effectiveness=0.3)], name="eff"),
        Scenario([ActuatorFault(2, onset_, "bias", bias=0.5)], name="bias"),
        Scenario(sensor_faults=[SensorFault("theta_2", onset_, "bias", bias=0.02)], name="s"),
        Scenario(name="none"),
    ]
    result = run_suite(scenarios, 1.5, monitor=SETTINGS["full"]["monitor"])
    assert result.episodes.records["fault_estimate.kind"].dtype == float  # the kinds' codes
    rows = episode_rows(result)
    assert [r["true_class"] for r in rows] == ["actuator", "actuator", "sensor", "none"]
    assert [r["label_class"] for r in rows] == ["actuator", "actuator", "sensor", "none"]
    assert [r["estimated_kind"] for r in rows] == ["effectiveness", "bias", None, None]
    assert rows[0]["kind_right"] and rows[1]["kind_right"]
    assert rows[2]["sensor_label"] == "sensor_theta_2"
    assert not any(r["false_alarm"] for r in rows)
    for r in rows[:3]:
        assert 0.0 <= r["delay"] < 0.05
    # The estimate converges: the error after 0.5 s is far below the 0.02.
    for r, tolerance in zip(rows[:2], (0.02, 0.01), strict=True):
        err = r["estimate_error"]
        assert err["time"][0] >= 0.0
        late = np.array(err["error"])[np.array(err["time"]) >= 0.5]
        assert late.size and late.max() < tolerance
    table = evaluate(rows)
    assert table["rates"]["kind_right"]["k"] == 2 and table["rates"]["false_alarm"]["k"] == 0
    with pytest.raises(ValueError, match="no recorded steps"):
        episode_rows(type(result)(result.scenarios, result.labels, result.detection_times))


# ---------------------------------------------------------------- the check inside the monitor

#: Sensor faults of every kind on every sensor, short windows so that one episode sees them.
FUSED_SCENARIOS = [
    Scenario(
        sensor_faults=[
            SensorFault("theta_1", 0.05, "bias", end=0.12, bias=0.004),
            SensorFault("y_tip", 0.15, "freeze", end=0.3),
        ],
        faults=[ActuatorFault(2, 0.1, effectiveness=0.3)],
    ),
    Scenario(sensor_faults=[SensorFault("theta_2", 0.04, "noise_burst", end=0.2, std=2e-3)]),
    Scenario(sensor_faults=[SensorFault("theta_1_rate", 0.06, "drift", rate=0.5, bias=0.05)]),
    Scenario(sensor_faults=[SensorFault("theta_2", 0.03, "dropout", dropout_rate=0.5, seed=3)]),
    Scenario(
        sensor_faults=[SensorFault("theta_2_rate", 0.05, "freeze", end=0.25)],
        contacts=[Contact(2, 0.6, 0.1, 0.2, (1.0, -1.0), "half_sine")],
    ),
]

OBSERVER = {"state_source": "observer", "observer": {"measurement_noise": (1e-4, 1e-4)}}


class _ReferenceCheck:
    """Runs a standalone SensorCheck next to every MonitorCore.update, on the same samples.

    The reference of the check the core runs inside its compiled step: a SensorCheck with
    its own state, fed the arrays the core was given (and, with the observer, the filter's
    rate estimates the core's step left in its work arrays). Both run the same compiled
    per-env check (``check_env``, inlined in each) on the same numbers, so they agree to the
    last bit by construction; ``largest <= 1e-12`` is slack, not a round-off allowance.
    """

    def __init__(self, monkeypatch):
        self.checks = {}
        self.largest = 0.0
        self.compared = 0
        self.labelled = 0
        original = MonitorCore.update

        def update(core, samples_q, samples_qd, outputs, n_substeps, first_substep, u):
            # The reference starts each step where the core's check is (so it follows the
            # core's resets too), and runs the step on the arrays the core was given.
            before = core.sensor_check.state.copy()
            original(core, samples_q, samples_qd, outputs, n_substeps, first_substep, u)
            check = self.checks.get(id(core))
            if check is None:
                s = core.settings
                check = self.checks[id(core)] = SensorCheck(
                    s.model, s.dt, s.state_source, s.sensor_threshold, core.n_envs,
                    None if s.ekf is None else s.ekf.measurement_std,
                )  # fmt: skip
            check.state[:] = before
            check.update(
                samples_q, samples_qd, outputs, core._estimates[1] if core.nz else None, n_substeps,
                first_substep,
            )  # fmt: skip
            fused = core.sensor_check.state
            assert np.array_equal(np.isinf(fused), np.isinf(check.state))
            finite = np.isfinite(fused)
            gap = np.abs(fused[finite] - check.state[finite])
            self.largest = max(self.largest, float(np.max(gap)))
            self.compared += 1
            self.labelled = max(self.labelled, int(np.sum(check.codes >= 0)))

        monkeypatch.setattr(MonitorCore, "update", update)


@pytest.mark.parametrize("monitor", [{}, OBSERVER], ids=["measured", "observer"])
def test_the_fused_check_equals_the_standalone_check_in_the_single_env(monkeypatch, monitor):
    reference = _ReferenceCheck(monkeypatch)
    for scenario in FUSED_SCENARIOS:
        env = ResidualMonitor(gym.make("Flexarm-v0", scenario=scenario, duration=0.35), **monitor)
        obs, info = env.reset(seed=1)
        limit = env.unwrapped.torque_limit
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(
                pd_action(obs, np.array(PAPER_KP), np.array(PAPER_KD), limit)
            )
            done = terminated or truncated
            row = env.core.sensor_check.state[0]
            np.testing.assert_array_equal(info["sensor_residual"], row[0:3])
            assert info["sensor_label_code"] == int(row[3])
            assert info["sensor_detection_time"] == row[4]
    assert reference.compared > 5 * 100
    assert reference.largest <= 1e-12
    assert reference.labelled >= 1  # the scenarios exercise the latching, not only the filter


@pytest.mark.parametrize("monitor", [{}, OBSERVER], ids=["measured", "observer"])
def test_the_fused_check_equals_the_standalone_check_in_threaded_chunks(monkeypatch, monitor):
    # The vector env's monitor with its residual loop (measured) or its filter (observer)
    # over numba's threads in chunks of 2 envs: the check runs inside each chunk.
    monkeypatch.setattr(kernels, "PARALLEL_MIN_ENVS", 1)
    monkeypatch.setattr(kernels, "CHUNK_ENVS", 2)
    reference = _ReferenceCheck(monkeypatch)
    vec = FlexarmVectorEnv(
        num_envs=len(FUSED_SCENARIOS), scenario=FUSED_SCENARIOS, duration=0.2, monitor=monitor
    )
    vec.reset(seed=2)
    rng = np.random.default_rng(4)
    for _ in range(150):  # past the episodes' end: autoresets
        vec.step(rng.uniform(-0.3, 0.3, (len(FUSED_SCENARIOS), 2)))
    assert reference.compared == 150
    assert reference.largest <= 1e-12
    assert reference.labelled >= 1


def test_the_check_state_must_fit():
    model = gym.make("Flexarm-v0").unwrapped.model
    with pytest.raises(ValueError, match="state must be a float64 array of shape"):
        SensorCheck(model, 1e-3, "measured", None, 2, state=np.zeros((2, 5)))
