"""The detector interface, the monitor's adapters and the labelled data (flexarm_gym.fdi)."""

import json

import numpy as np
import pytest

from flexarm_gym.agents.experiments.fdi_benchmark import DETECTORS, SETTINGS, builtin_detector
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.fdi import Detector, MonitorDetector, Readings, load_detector
from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.data import (
    SPLITS,
    LabelledData,
    event_scenarios,
    generate,
    run_detector,
    split_seeds,
)
from flexarm_gym.fdi.interface import reset_mask
from flexarm_gym.fdi.protocol import episode_outcomes
from flexarm_gym.scenario import Scenario, paper_case
from flexarm_gym.sim.control import PAPER_KD, PAPER_KP, pd_action


@pytest.fixture(scope="module")
def small_ideal():
    seeds = split_seeds("test", 8)
    return generate(event_scenarios(seeds), seeds, {}, duration=8.0)


@pytest.fixture(scope="module")
def paper_cases():
    cases = [paper_case(k) for k in (1, 2, 3, 4)]
    return cases, generate(cases, [0, 0, 0, 0], {}, duration=30.0)


def _env_monitor_detections(scenarios, seeds, env_kwargs, monitor, duration):
    """The vector env's own monitor on the same episodes, driven by the same PD."""
    env = FlexarmVectorEnv(
        num_envs=len(scenarios), scenario=list(scenarios), duration=duration, monitor=monitor,
        **env_kwargs,
    )  # fmt: skip
    obs, _ = env.reset(seed=list(seeds))
    kp, kd = np.asarray(PAPER_KP), np.asarray(PAPER_KD)
    for _ in range(env.settings.max_substeps // env.settings.action_repeat):
        obs, *_, info = env.step(pd_action(obs[:, :4], kp, kd, env.torque_limit))
    return info["first_detection_time"], info["joint_detection_times"]


# ---------------------------------------------------------------------------- interface


def test_reset_mask_takes_a_count_or_a_mask_and_names_bad_input():
    mask, n = reset_mask(3, None)
    assert mask.tolist() == [True] * 3 and n == 3
    mask, n = reset_mask(np.array([True, False, True]), 3)
    assert n == 3 and mask.tolist() == [True, False, True]
    for bad in (0, True, "3", np.array([1, 0])):
        with pytest.raises(ValueError, match="reset"):
            reset_mask(bad, 2)
    with pytest.raises(ValueError, match="2 entries, the batch 3"):
        reset_mask(np.array([True, False]), 3)


def test_load_detector_names_what_is_wrong():
    with pytest.raises(ValueError, match="'nocolon'"):
        load_detector("nocolon")
    with pytest.raises(ValueError, match="cannot import"):
        load_detector("no_such_module_xyz:Thing")
    with pytest.raises(ValueError, match="no callable 'Nope'"):
        load_detector("flexarm_gym.fdi:Nope")
    with pytest.raises(ValueError, match="no update"):
        load_detector("fractions:Fraction")
    detector = load_detector("flexarm_gym.fdi:MonitorDetector", labels="isolation")
    assert isinstance(detector, MonitorDetector) and detector.labels == "isolation"


def test_monitor_detector_refuses_bad_options_and_missing_state():
    with pytest.raises(ValueError, match="'guess'"):
        MonitorDetector(labels="guess")
    with pytest.raises(ValueError, match="gain"):
        MonitorDetector({"gain": -1.0}).fit()
    detector = MonitorDetector().fit()
    readings = Readings(np.zeros((2, 1, 3)), None, None, np.zeros(2, int), np.zeros(2, int))
    with pytest.raises(ValueError, match="full state"):
        detector.reset(2, readings)


def test_detections_never_see_the_ground_truth(small_ideal):
    # What run_detector hands over: readings, torques, times only.
    seen = []

    class Spy(Detector):
        def update(self, readings, commanded_torque, t):
            seen.append((type(readings), readings._fields, commanded_torque.shape, t.shape))
            n = len(t)
            return np.zeros(n, bool), np.zeros(n, np.int64), np.zeros(n)

    run_detector(Spy(), small_ideal)
    assert seen[0] == (Readings, ("outputs", "q", "qd", "n_samples", "first_sample"), (8, 2),
                       (8,))  # fmt: skip


# ---------------------------------------------------------------------------- the data


def test_splits_have_disjoint_seeds():
    seeds = [set(split_seeds(split, 500, base=7)) for split in SPLITS]
    for i in range(len(seeds)):
        for j in range(i + 1, len(seeds)):
            assert not seeds[i] & seeds[j]
    with pytest.raises(ValueError, match="'training'"):
        split_seeds("training", 3)


def test_labels_from_the_infos_agree_with_the_scenarios(small_ideal):
    d = small_ideal
    for i in range(d.n_episodes):
        s = Scenario.from_json(str(d.scenario[i]))
        if s.faults:
            expected = s.faults[0].joint  # actuator_1 / actuator_2
        elif s.contacts:
            expected = L.CONTACT_LINK_1 + s.contacts[0].link - 1
        elif s.sensor_faults:
            expected = L.label_code(f"sensor_{s.sensor_faults[0].sensor}")
        else:
            expected = L.NONE
        assert d.event_label[i] == expected
        # The info's label (acting during the step's last substep) first holds within two
        # control periods of the onset.
        held = np.flatnonzero(d.labels[i])
        if expected:
            assert d.onset[i] <= d.t[i, held[0]] < d.onset[i] + 0.004
        else:
            assert not len(held) and d.onset[i] == np.inf


def test_data_round_trips_through_npz(small_ideal, tmp_path):
    small_ideal.save(tmp_path / "d.npz")
    back = LabelledData.load(tmp_path / "d.npz")
    for name in ("outputs", "q", "qd", "u", "t", "active", "length", "event_label", "onset",
                 "seed"):  # fmt: skip
        np.testing.assert_array_equal(getattr(back, name), getattr(small_ideal, name))
    assert back.scenario.tolist() == small_ideal.scenario.tolist()
    assert back.meta == json.loads(json.dumps(small_ideal.meta))


def test_a_step_reads_the_samples_of_its_control_period(small_ideal):
    d = small_ideal
    r = d.readings(3)
    k = d.samples_per_step
    np.testing.assert_array_equal(r.outputs, d.outputs[:, 3 * k : 4 * k + 1])
    assert r.n_samples.tolist() == [k] * 8 and r.first_sample.tolist() == [3 * k] * 8
    # Row 0 of a step is the last sample of the one before.
    np.testing.assert_array_equal(r.q[:, 0], d.readings(2).q[:, -1])


# ---------------------------------------------------------------------------- adapters


@pytest.mark.parametrize("name", ["paper_monitor", "observer_monitor", "observer_compensated"])
def test_adapters_detect_when_the_envs_own_monitor_does(name):
    """The adapter runs the vector env's one monitor core: the same detection times, bit for
    bit, on the same episodes (noisy outputs with 5 % model error for the observer; for the
    compensated one, the env's monitor given the friction, lag and thresholds it fitted)."""
    setting = SETTINGS["ideal" if name == "paper_monitor" else "realistic"]
    seeds = split_seeds("validation", 4, base=11)
    scenarios = event_scenarios(seeds)
    data = generate(scenarios, seeds, setting.env, duration=6.0)
    detector = builtin_detector(name).fit(data)
    trace = run_detector(detector, data)
    first, joints = _env_monitor_detections(scenarios, seeds, setting.env, detector.monitor, 6.0)
    np.testing.assert_array_equal(detector.core.joint_detection, joints)
    sensor_time = detector.core.sensor_check.detection_time
    # The paper's monitor alarms on its residual alone; the others on the sensor check too.
    expected = first if detector.labels == "isolation" else np.minimum(first, sensor_time)
    got = np.where(trace.alarm, trace.alarm_time, np.inf).min(axis=1)
    np.testing.assert_array_equal(got, expected)


def test_the_paper_monitor_in_the_ideal_setting_scores_as_the_docs_say(paper_cases):
    """Issue 24's check: through the interface, the paper's monitor detects every event of
    the paper's four cases with no false alarm, at the times of docs/guides/paper.md (the
    control step that ends after the crossing: 5.002, 5.002, 5.002 and 10.964, 10.002 and
    25.002 s) and of the env's own monitor (the 1 ms sample: 5.001 s for case 1, as
    docs/guides/monitor.md says)."""
    cases, data = paper_cases
    detector = builtin_detector("paper_monitor").fit(data)
    trace = run_detector(detector, data)
    out = episode_outcomes(data, trace)
    assert not out.false_alarm.any() and out.detected.all()
    first_step = np.argmax(trace.alarm, axis=1)
    np.testing.assert_allclose(data.t[np.arange(4), first_step], [5.002, 5.002, 5.002, 10.002],
                               atol=1e-9)  # fmt: skip
    np.testing.assert_allclose(out.first_alarm[0], 5.001, atol=1e-9)
    assert out.isolation.tolist() == [L.ACTUATOR_1, L.ACTUATOR_2, L.ACTUATOR_1, L.ACTUATOR_1]
    # The second events: case 3's motor 2 when r2 crosses, case 4's tip contact when the
    # residual crosses again after the first contact's residual died away.
    np.testing.assert_allclose(detector.core.joint_detection[2, 1], 10.964, atol=1e-9)
    above = trace.score[3] >= 1.0
    tip = np.flatnonzero(above & (data.t[3] >= 25.0))[0]
    assert not above[(data.t[3] >= 12.5) & (data.t[3] < 25.0)].any()
    np.testing.assert_allclose(data.t[3, tip], 25.002, atol=1e-9)
    assert trace.label[3, tip] == L.CONTACT_LINK_2  # both joints: the paper's link-2 rule
    first, joints = _env_monitor_detections(cases, [0] * 4, {}, detector.monitor, 30.0)
    np.testing.assert_array_equal(out.first_alarm, first)
    np.testing.assert_array_equal(detector.core.joint_detection, joints)


def test_every_builtin_detector_answers_in_the_table(small_ideal):
    for name in DETECTORS:
        trace = run_detector(builtin_detector(name).fit(small_ideal), small_ideal)
        assert trace.label.min() >= 0 and trace.label.max() < len(L.LABELS)
        assert np.isfinite(trace.score).all()
        if not name.startswith("pyod"):
            # Residual norms and class probabilities; PyOD's scores, as its own, have no sign
            # (the interface asks only: higher = more anomalous).
            assert (trace.score >= 0).all()
        assert not (trace.alarm & (trace.label < 0)).any()


def test_a_partial_reset_restarts_only_its_envs(small_ideal):
    d = small_ideal
    a = builtin_detector("paper_monitor").fit(d)
    a.reset(d.n_episodes, d.reset_readings())
    for j in range(2600):
        a.update(d.readings(j), d.u[:, j], d.t[:, j])
    mask = np.zeros(d.n_episodes, dtype=bool)
    mask[1] = True
    kept = a.core.joint_detection.copy()
    a.reset(mask, d.reset_readings())
    assert np.isinf(a.core.joint_detection[1]).all()
    np.testing.assert_array_equal(a.core.joint_detection[~mask], kept[~mask])


def test_a_diverging_episode_ends_its_record_and_the_others_go_on():
    # 10 N m added to motor 2 from 0.5 s drives the forearm off its reference: with
    # max_tracking_error the env terminates the episode (as a diverging one).
    from flexarm_gym.scenario import ActuatorFault

    runaway = Scenario(faults=(ActuatorFault(joint=2, start=0.5, kind="bias", bias=10.0),))
    env = {"max_tracking_error": 0.5}
    data = generate([Scenario(), runaway], [1, 2], env, duration=3.0)
    assert data.length[0] == data.n_steps and data.length[1] < data.n_steps
    trace = run_detector(builtin_detector("paper_monitor").fit(data), data)
    past = np.arange(data.n_steps) >= data.length[1]
    assert not trace.alarm[1, past].any() and (trace.score[1, past] == 0).all()
    assert trace.alarm[1, ~past].any() and not trace.alarm[0].any()


def test_the_vector_envs_measured_state_is_the_truth_plus_a_sensor_bias():
    """FlexarmVectorEnv.last_measured_state (what fdi.data reads): the true samples where no
    sensor fault acts; with a theta_1 bias from t = 0, q[0] of every sample is the healthy
    twin's plus the bias and the rest is equal (the same seed: the same plant). Read-only."""
    from flexarm_gym.scenario import SensorFault

    biased = Scenario(sensor_faults=(SensorFault("theta_1", 0.0, "bias", bias=0.02),), name="b")
    env = FlexarmVectorEnv(num_envs=2, scenario=[Scenario(name="healthy"), biased], duration=1.0)
    obs, _ = env.reset(seed=[3, 3])
    kp, kd = np.asarray(PAPER_KP), np.asarray(PAPER_KD)
    for _ in range(5):
        # The healthy twin's action for both: the same plant trajectory.
        action = pd_action(obs[:1, :4], kp, kd, env.torque_limit).repeat(2, axis=0)
        obs, *_ = env.step(action)
    q, qd = env.last_measured_state
    assert q.shape == (2, env.settings.action_repeat + 1, env.model.nq) == qd.shape
    np.testing.assert_allclose(q[1, :, 0] - q[0, :, 0], 0.02, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(q[1, :, 1:], q[0, :, 1:])
    np.testing.assert_array_equal(qd[1], qd[0])
    assert not q.flags.writeable and not qd.flags.writeable
    env.close()


def test_the_compensated_monitor_fits_the_plants_friction_and_refuses_to_be_given_it():
    """On the full state of an exact model (the ideal sensing) with the realistic plant's
    friction and lag, the fitted friction is the plant's within a few percent (the noise-free
    fit's error is the residual's integration error, tests/test_monitor_friction.py), and
    the calibrated bases stay below the friction's size (0.05 N m) it would otherwise read."""
    from flexarm_gym.fdi.adapters import CompensatedMonitorDetector

    realistic = SETTINGS["realistic"].env
    plant = {k: realistic[k] for k in ("joint_friction", "actuator_bandwidth")}
    seeds = split_seeds("train", 4, base=3)
    data = generate([Scenario()] * 4, seeds, plant, duration=4.0)
    detector = CompensatedMonitorDetector({"gain": 5.0, "blanking": 0.5}).fit(data)
    truth = plant["joint_friction"]
    for key in ("viscous", "coulomb"):
        np.testing.assert_allclose(detector.fitted_friction[key], truth[key], rtol=0.05)
    assert np.all(detector.fitted_thresholds < 0.05)
    assert detector.settings.lag is not None and detector.settings.friction is not None
    with pytest.raises(ValueError, match="friction"):
        CompensatedMonitorDetector({"friction": plant["joint_friction"]})
    with pytest.raises(ValueError, match="false_alarm_rate"):
        CompensatedMonitorDetector(false_alarm_rate=2.0)


def test_a_link_1_contact_and_a_motor_1_fault_push_the_residual_the_same_way():
    """Why no detector of the residual tells a link-1 contact from a motor-1 fault: link 1 is
    rigid, so a force F anywhere on it does the generalized force J^T F = (tau, 0, 0, 0) of
    every configuration, the direction e1 in which motor 1's torque enters (the input
    matrix's first column); a forearm contact's has a theta_2 row (and modal rows)."""
    from flexarm_gym.dynamics.model import FlexarmModel

    model = FlexarmModel()
    rng = np.random.default_rng(24)
    motor_1 = model.G[:, 0] / np.linalg.norm(model.G[:, 0])
    np.testing.assert_allclose(motor_1, np.eye(model.nq)[0], atol=1e-15)
    for _ in range(20):
        q = rng.uniform(-1.0, 1.0, model.nq) * np.r_[np.pi, np.pi, np.full(model.nq - 2, 0.01)]
        force = rng.uniform(-3.0, 3.0, 2)
        link_1 = model.jacobian(q, 1, rng.uniform(0.0, model.l1)).T @ force
        assert np.all(link_1[1:] == 0.0) and link_1[0] != 0.0
        forearm = model.jacobian(q, 2, rng.uniform(0.3, 1.0) * model.l2).T @ force
        assert np.abs(forearm[1:]).max() > 1e-3 * np.abs(forearm).max()


def test_the_windowed_diagnosis_names_the_event_after_its_window(small_ideal):
    """With a diagnosis window the alarms are the monitor's, unchanged bit for bit; the
    label is none until the window after the first detection has passed, then the
    diagnosis of the window's residual direction (here the full-state monitor's, which names
    the motor-2 fault, the forearm contact and the motor-1 fault right), held."""
    from flexarm_gym.scenario import ActuatorFault, Contact

    scenarios = [
        Scenario(faults=(ActuatorFault(joint=2, start=2.0, kind="bias", bias=0.5),)),
        Scenario(contacts=(Contact(link=2, position=0.5, start=2.0, end=3.0, force=(2.0, 0.0)),)),
        Scenario(faults=(ActuatorFault(joint=1, start=2.0, effectiveness=0.3),)),
    ]
    data = generate(scenarios, [1, 2, 3], {}, duration=3.0)
    monitor = {"gain": 100.0, "threshold": 0.01}
    plain = run_detector(MonitorDetector(monitor).fit(data), data)
    window = 0.05
    windowed = run_detector(MonitorDetector(monitor, diagnosis_window=window).fit(data), data)
    np.testing.assert_array_equal(windowed.alarm, plain.alarm)
    np.testing.assert_array_equal(windowed.alarm_time, plain.alarm_time)
    first = np.where(plain.alarm, plain.alarm_time, np.inf).min(axis=1)
    assert np.isfinite(first).all()
    for i, expected in enumerate([L.ACTUATOR_2, L.CONTACT_LINK_2, L.ACTUATOR_1]):
        before = data.t[i] < first[i] + window - 0.5e-3
        assert (windowed.label[i, before] == L.NONE).all()
        assert (windowed.label[i, ~before] == expected).all()
    # The joints rule (the paper's rule on the window's r1, r2): the same alarms, each
    # motor named by its joint.
    joints = run_detector(
        MonitorDetector(monitor, labels="joints", diagnosis_window=window).fit(data), data
    )
    np.testing.assert_array_equal(joints.alarm_time, plain.alarm_time)
    for i, expected in ((0, L.ACTUATOR_2), (2, L.ACTUATOR_1)):
        before = data.t[i] < first[i] + window - 0.5e-3
        assert (joints.label[i, before] == L.NONE).all()
        assert (joints.label[i, ~before] == expected).all()
    with pytest.raises(ValueError, match="diagnosis_window"):
        MonitorDetector(monitor, diagnosis_window=-0.1)
    with pytest.raises(ValueError, match="'isolation' rule"):
        MonitorDetector(monitor, labels="isolation", diagnosis_window=0.05)


def test_the_cross_talk_rule_reads_the_joints_from_the_ratio_of_the_windows_rows():
    """With ``cross_talk`` the joints rule names the joints by the ratio of the window's
    joint rows, not by their thresholds: the alarms are the same bit for bit; the motor
    faults keep their motor; a forearm contact whose joint-2 row stays below its threshold
    (5 N m here, above the contact's s F = 1 N m), which the threshold rule reads as motor
    1, is a contact by the ratio (its rows are of the same size: r1 = r2 = s F for a force
    normal to a straight arm)."""
    from flexarm_gym.scenario import ActuatorFault, Contact

    scenarios = [
        Scenario(faults=(ActuatorFault(joint=2, start=2.0, kind="bias", bias=0.5),)),
        Scenario(faults=(ActuatorFault(joint=1, start=2.0, effectiveness=0.3),)),
        Scenario(contacts=(Contact(link=2, position=0.5, start=2.0, end=3.0, force=(2.0, 0.0)),)),
    ]
    data = generate(scenarios, [1, 2, 3], {}, duration=3.0)
    window, ratios = 0.05, (0.2, 0.2)

    def labels(threshold, cross_talk):
        detector = MonitorDetector({"gain": 100.0, "threshold": threshold}, labels="joints",
                                   diagnosis_window=window, cross_talk=cross_talk)  # fmt: skip
        trace = run_detector(detector.fit(data), data)
        return trace, trace.label[:, -1], detector.window_direction

    plain, plain_labels, _ = labels((0.01, 0.01), None)
    ratio, ratio_labels, direction = labels((0.01, 0.01), ratios)
    np.testing.assert_array_equal(ratio.alarm_time, plain.alarm_time)
    assert list(ratio_labels) == list(plain_labels) == [L.ACTUATOR_2, L.ACTUATOR_1,
                                                        L.CONTACT_LINK_2]  # fmt: skip
    # No cross-talk with the full state and the exact model: a motor fault's window
    # direction lies on its own joint's row.
    assert direction[0, 0] < 1e-3 * direction[0, 1] and direction[1, 1] < 1e-3 * direction[1, 0]
    _, high_labels, _ = labels((0.01, 5.0), None)
    _, high_ratio_labels, direction = labels((0.01, 5.0), ratios)
    assert high_labels[2] == L.ACTUATOR_1 and high_ratio_labels[2] == L.CONTACT_LINK_2
    assert direction[2, 1] > ratios[0] * direction[2, 0]
    for bad in ((0.2,), (0.2, 1.0), (-0.1, 0.2), "ab", (0.2, float("nan"))):
        with pytest.raises(ValueError, match="cross_talk"):
            MonitorDetector(labels="joints", diagnosis_window=window, cross_talk=bad)
    with pytest.raises(ValueError, match="cross_talk"):
        MonitorDetector(labels="diagnosis", diagnosis_window=window, cross_talk=ratios)
    with pytest.raises(ValueError, match="cross_talk"):
        MonitorDetector(labels="joints", cross_talk=ratios)


def test_the_fitted_cross_talk_is_the_training_faults_largest_ratio_with_its_margin(small_ideal):
    """The compensated monitor's fitted cross-talk ratios are 1.5 times the largest ratio of
    the other joint's row to the faulty joint's over the training split's detected motor
    faults (here the full-state monitor of the exact model, where that ratio is the
    residual's integration error: far below any forearm contact's)."""
    from flexarm_gym.fdi.adapters import CompensatedMonitorDetector

    detector = CompensatedMonitorDetector(
        {"gain": 100.0}, labels="joints", diagnosis_window=0.05, fit_cross_talk=True, margin=100.0
    ).fit(small_ideal)
    assert detector.cross_talk == detector.fitted_cross_talk
    probe = MonitorDetector(detector.monitor, labels="joints", diagnosis_window=0.05).fit(
        small_ideal
    )
    run_detector(probe, small_ideal)
    motor = np.isin(small_ideal.event_label, (L.ACTUATOR_1, L.ACTUATOR_2))
    assert motor.any()
    own = (small_ideal.event_label == L.ACTUATOR_2).astype(int)
    rows = probe.window_direction
    ratios = rows[np.arange(len(own)), 1 - own] / rows[np.arange(len(own)), own]
    expected = [1.5 * ratios[motor & (own == j)].max() for j in (0, 1)]
    np.testing.assert_allclose(detector.fitted_cross_talk, expected, rtol=1e-12)
    assert max(detector.fitted_cross_talk) < 0.01
    with pytest.raises(ValueError, match="fit_cross_talk"):
        CompensatedMonitorDetector(labels="diagnosis", fit_cross_talk=True)
