"""Tests of the threshold calibration: its statistics (flexarm_gym.monitor.calibration) and its episodes
(flexarm_gym.agents.experiments.calibration_study)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flexarm_gym.agents.experiments.calibration_study import (
    NOISY_OBSERVER,
    NOISY_OBSERVER_THRESHOLDS,
    StudySensing,
    calibration_study,
    evaluate,
    residual_traces,
)
from flexarm_gym.monitor.calibration import (
    ResidualTraces,
    calibrate_thresholds,
    episode_maxima,
    evaluate_traces,
    event_detections,
    event_table,
    expected_isolation,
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


def _synthetic(residual, sigma, scenarios, dt=0.5):
    residual = np.asarray(residual, dtype=float)
    time = dt * np.arange(1, residual.shape[1] + 1)
    return ResidualTraces(residual, time, np.zeros_like(residual), scenarios, np.asarray(sigma))


def test_state_dependent_calibration_uses_the_excess_over_scaled_sigma():
    # Two fault-free episodes: |r| follows sigma (a big motion-driven mismatch) plus a small
    # floor. Constant thresholds must sit above the peaks; base + 3 sigma only above the floor.
    sigma = np.array([[[0.0, 0.0], [0.1, 0.05], [0.02, 0.01]]] * 2)
    r = 2.5 * sigma + np.array([[[0.01, 0.004]], [[0.012, 0.003]]])
    tr = _synthetic(r, sigma, [Scenario()] * 2)
    constant = calibrate_thresholds(tr, false_alarm_rate=0.5)
    np.testing.assert_allclose(constant, [0.262, 0.129], rtol=1e-9)
    base = calibrate_thresholds(tr, false_alarm_rate=0.5, scale=3.0)
    # The largest excess is the floor at t = 0.5 s (sigma = 0): 0.012 and 0.004.
    np.testing.assert_allclose(base, [0.012, 0.004], rtol=1e-9)
    _, summary = evaluate_traces(base, tr, 3.0)
    assert summary["false_alarms"] == 0
    with pytest.raises(ValueError, match="scale"):
        calibrate_thresholds(tr.residual, scale=3.0)
    with pytest.raises(ValueError, match="scale"):
        calibrate_thresholds(tr, scale=-1.0)


def test_blanked_samples_are_ignored():
    r = np.array([[[np.nan, np.nan], [0.01, 0.01], [0.02, 0.01]]])
    tr = _synthetic(r, np.zeros_like(r), [Scenario()])
    np.testing.assert_allclose(episode_maxima(tr.residual), [[0.02, 0.01]])
    np.testing.assert_allclose(calibrate_thresholds(tr, 0.5), [0.02, 0.01], rtol=1e-9)


def test_every_event_of_case_3_is_scored_on_its_own_joint():
    # Case 3 (motor 1 at 5 s, motor 2 at 10 s): r1 crosses from 5.5 s on; r2 only at 12 s.
    time = 0.5 * np.arange(1, 41)
    r = np.zeros((1, 40, 2))
    r[0, time >= 5.5, 0] = 1.0
    r[0, time >= 12.0, 1] = 1.0
    tr = _synthetic(r, np.zeros_like(r), [paper_case(3)])
    (events,) = event_detections(0.5, tr)
    assert [(e["kind"], e["index"], e["onset"]) for e in events] == [
        ("fault", 1, 5.0),
        ("fault", 2, 10.0),
    ]
    assert events[0]["detected"] and events[0]["delay"] == pytest.approx(0.5)
    assert events[1]["detected"] and events[1]["delay"] == pytest.approx(2.0)
    # Without the r2 crossing the motor-2 fault is missed, though r1 stays above after 10 s.
    r[0, :, 1] = 0.0
    (events,) = event_detections(0.5, _synthetic(r, np.zeros_like(r), [paper_case(3)]))
    assert events[0]["detected"] and not events[1]["detected"] and events[1]["delay"] is None


def test_traces_with_the_observer_monitor_and_noise():
    noise = {"theta_c": 1e-3, "y_tip": 1e-3}
    tr = residual_traces(
        2, 0, 1.5, 0.05, gain=5.0,
        env_kwargs={"sensor_noise": noise},
        monitor_kwargs={"state_source": "observer", "blanking": 1.0, "uncertainty": 0.05},
    )  # fmt: skip
    blanked = tr.time <= 1.0 + 1e-9
    assert np.all(np.isnan(tr.residual[:, blanked])) and np.all(
        np.isnan(tr.uncertainty[:, blanked])
    )
    assert np.all(np.isfinite(tr.residual[:, ~blanked])) and np.all(tr.uncertainty[:, ~blanked] > 0)
    with pytest.raises(ValueError, match="threshold"):
        residual_traces(1, 0, 1.0, 0.05, monitor_kwargs={"threshold": 0.1})


def test_calibration_script_writes_its_outputs(tmp_path):
    import json

    from helpers import load_script

    script = load_script("calibrate_thresholds")

    args = ["--episodes", "3", "--random", "2", "--duration", "1.5", "--workers", "1",
            "--uncertainty", "0.05", "--out", str(tmp_path)]  # fmt: skip
    assert script.main(args) == 0
    out = json.loads((tmp_path / "calibration.json").read_text())
    assert out["scale"] == 3.0 and len(out["thresholds"]) == 2
    events = out["results"]["paper_event_table"]
    assert [row["case"] for row in events] == ["paper_case_1", "paper_case_2"] + [
        "paper_case_3"
    ] * 2 + ["paper_case_4"] * 2
    # Full state at 5 % model error: cases 1 and 2 are found within 50 ms either way.
    assert all(row["detected"] == 1 and row["max_delay"] < 0.05 for row in events[:2])
    assert set(out["roc"]) == {"constant", "base + 3 sigma"}
    assert (tmp_path / "roc.png").stat().st_size > 0
    assert (tmp_path / "residual_vs_fault.png").stat().st_size > 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["finished"] is True and manifest["seeds"] == {"seed": 0}
    assert sorted(manifest["files"]) == [
        "calibration.json", "calibration.md", "residual_vs_fault.png", "roc.png"
    ]  # fmt: skip
    # calibration.md: the tables the docs include, from the same numbers.
    table = (tmp_path / "calibration.md").read_text()
    th = out["thresholds"]
    assert f"| thresholds r1 / r2 (N m) | {th[0]:.4g} / {th[1]:.4g} + 3 sigma |" in table
    fresh = out["results"]["fresh_fault_free"]["summary"]
    assert f"| fresh fault free | 3 | {fresh['false_alarms']}/3 |" in table
    assert table.count("| paper_case_3 |") == 2 and "3 calibration episodes of 1.5 s" in table
    assert manifest["record"]["thresholds"] == out["thresholds"]
    # A preset fills only the flags not given.
    a = script.parse_args(["--preset", "noisy-observer", "--gain", "7"])
    assert a.gain == 7.0 and a.noise == 1e-3 and a.state_source == "observer"
    with pytest.raises(SystemExit):
        script.main(["--paper-draws", "0", "--out", str(tmp_path)])


def test_joints_raised_is_the_papers_rule():
    from flexarm_gym.monitor.residual import joints_raised

    assert joints_raised("fault", 1) == (1,) and joints_raised("fault", 2) == (2,)
    assert joints_raised("contact", 1) == (1,) and joints_raised("contact", 2) == (1, 2)
    for bad in (("fault", 3), ("collision", 1)):
        with pytest.raises(ValueError, match="kind is fault or contact"):
            joints_raised(*bad)


def test_event_table_pools_the_draws_of_a_scenario():
    # Case 3 on two plant draws: the motor-1 fault found in both, the motor-2 fault in one.
    time = 0.5 * np.arange(1, 41)
    r = np.zeros((2, 40, 2))
    r[:, time >= 5.5, 0] = 1.0
    r[0, time >= 12.0, 1] = 1.0
    tr = _synthetic(r, np.zeros_like(r), [paper_case(3)] * 2)
    events = event_detections(0.5, tr)
    rows, _ = evaluate_traces(0.5, tr)
    table = event_table(tr.scenarios, events, rows)
    assert [(t["case"], t["event"]) for t in table] == [
        ("paper_case_3", "fault 1 at 5 s"),
        ("paper_case_3", "fault 2 at 10 s"),
    ]
    first, second = table
    assert (first["n"], first["detected"], first["isolated"]) == (2, 2, 2)
    assert first["median_delay"] == pytest.approx(0.5) and first["max_delay"] == pytest.approx(0.5)
    assert (second["n"], second["detected"]) == (2, 1) and "isolated" not in second
    assert second["max_delay"] == pytest.approx(2.0)
    assert "isolated" not in event_table(tr.scenarios, events)[0]
    with pytest.raises(ValueError, match="one entry per episode"):
        event_table(tr.scenarios[:1], events)


def test_traces_do_not_depend_on_the_worker_count():
    # Episode i resets with its own seed whichever worker (and env) runs it.
    one = residual_traces(3, 4, 0.3, 0.05, workers=1)
    two = residual_traces(3, 4, 0.3, 0.05, workers=2)
    for a, b in ((one.residual, two.residual), (one.fault_torque, two.fault_torque)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(one.time, two.time)
    # ... and each episode's plant differs (its own draw)
    assert not np.array_equal(one.residual[0], one.residual[1])


def test_calibration_study_refuses_bad_counts_before_running():
    from flexarm_gym.agents.experiments.calibration_study import calibration_study

    with pytest.raises(ValueError, match="paper_draws"):
        calibration_study(paper_draws=0)
    with pytest.raises(ValueError, match="n_random"):
        calibration_study(n_random=-1)


# ----------------------------------------------------------- the vector env against single envs

#: The measured-output study's settings (the script's ``--preset noisy-observer``), shortened.
_NOISY = dataclasses.replace(NOISY_OBSERVER, blanking=0.3)
NOISY_ENV = _NOISY.env_kwargs()
NOISY_MONITOR = _NOISY.monitor_kwargs()


def test_study_sensing_builds_the_env_and_monitor_arguments():
    """The one source of the study's settings gives the env and monitor what they take."""
    assert StudySensing().env_kwargs() == {}
    assert StudySensing().monitor_kwargs() == {"blanking": 0.0}
    assert NOISY_OBSERVER.env_kwargs() == {
        "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3, "theta_c_rate": 1e-2},
        "observation_mode": "outputs",
    }
    assert NOISY_OBSERVER.monitor_kwargs() == {
        "blanking": 1.0,
        "uncertainty": 0.05,
        "uncertainty_scale": 3.0,
        "state_source": "observer",
        "observer": {
            "disturbance": True,
            "disturbance_std": 0.3,
            "measurement_noise": (1e-3, 1e-3),
        },
    }
    # The script's preset and the case studies' noisy sensing are this one setting.
    from flexarm_gym.agents.experiments.case_studies import SENSING
    from flexarm_gym.scripts import calibrate_thresholds as script

    a = script.parse_args(["--preset", "noisy-observer"])
    assert script.study_sensing(a) == NOISY_OBSERVER
    noisy = SENSING["noisy-observer"]
    assert noisy["monitor"] == NOISY_OBSERVER.monitor_kwargs()
    assert noisy["env"] == {**NOISY_OBSERVER.env_kwargs(), "model_error": 0.05}
    assert noisy["gain"] == NOISY_OBSERVER.gain and noisy["threshold"] == NOISY_OBSERVER_THRESHOLDS
    # Flags change one field each.
    a = script.parse_args(["--noise", "2e-3", "--state-source", "observer"])
    assert script.study_sensing(a) == StudySensing(noise=2e-3, state_source="observer")


@pytest.mark.slow
def test_noisy_observer_thresholds_are_what_the_study_calibrates():
    """The stored thresholds (used by the case studies) are the preset's calibration (~3 min of CPU)."""
    study = calibration_study(
        episodes=100, model_error=0.05, duration=30.0, seed=0, margin=1.25, n_random=1,
        paper_draws=1, gain=NOISY_OBSERVER.gain, scale=NOISY_OBSERVER.scale,
        env_kwargs=NOISY_OBSERVER.env_kwargs(), monitor_kwargs=NOISY_OBSERVER.monitor_kwargs(),
    )  # fmt: skip
    np.testing.assert_allclose(study.thresholds, NOISY_OBSERVER_THRESHOLDS, atol=5e-4)


def _single_env_traces(seed, scenarios, duration, model_error, gain, env_kwargs, monitor_kwargs):
    """The reference: each episode on its own ResidualMonitor(FlexarmEnv) through run_episode.

    What the calibration ran before it moved to the vector env (the PD on the single env's
    observation, the info keys recorded by TraceRecorder step by step).
    """
    from flexarm_gym.agents import PDController
    from flexarm_gym.agents.experiments.calibration_study import RECORDING_THRESHOLD, episode_seed
    from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode
    from flexarm_gym.envs.flexarm_env import FlexarmEnv
    from flexarm_gym.wrappers import ResidualMonitor

    keys = ("residual_peak", "residual_uncertainty", "threshold", "u_delivered", "u_commanded",
            "time")  # fmt: skip
    monitor = ResidualMonitor(
        FlexarmEnv(duration=duration, model_error=model_error, **env_kwargs),
        gain=gain, threshold=RECORDING_THRESHOLD, **monitor_kwargs,
    )  # fmt: skip
    env = TraceRecorder(monitor, keys, include_reset=False)
    pd = PDController(env)
    n_steps = int(round(duration / (env.unwrapped.sim_dt * env.unwrapped.action_repeat)))
    out = {k: np.full((len(scenarios), n_steps, 2), np.nan) for k in ("r", "sigma", "uf")}
    out["t"] = np.full((len(scenarios), n_steps), np.nan)
    for i, scenario in enumerate(scenarios):
        episode = run_episode(
            env, pd, [env], seed=episode_seed(seed, i), options={"scenario": scenario},
            max_steps=n_steps,
        )  # fmt: skip
        trace, k = episode.records[0], episode.steps
        live = np.all(np.isfinite(trace["threshold"]), axis=1)
        out["r"][i, :k][live] = trace["residual_peak"][live]
        out["sigma"][i, :k][live] = trace["residual_uncertainty"][live]
        out["uf"][i, :k] = trace["u_delivered"] - trace["u_commanded"]
        out["t"][i, :k] = trace["time"]
    env.close()
    return out


def _assert_traces_equal(tr, ref):
    for got, want in ((tr.residual, ref["r"]), (tr.uncertainty, ref["sigma"]),
                      (tr.fault_torque, ref["uf"])):  # fmt: skip
        # Exactly: the same engine, measurement model, monitor core and PD, batched.
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(tr.time, ref["t"][0])


@pytest.mark.parametrize("workers", [1, 2])
def test_vector_traces_equal_single_env_episodes_under_noise_and_observer(workers):
    # The measured-output study on the vector env: per episode its own plant draw, noise and
    # scenario, as the single env reset with the same seed draws them; faults inside.
    scenarios = [
        Scenario(name="fault_free"),
        Scenario(name="motor1", faults=(ActuatorFault(joint=1, start=0.5, effectiveness=0.2),)),
        Scenario(
            name="tip",
            contacts=(Contact(link=2, position=0.7, start=0.6, end=0.8, force=(0.5, 0.5)),),
        ),
    ]
    args = (5, scenarios, 1.0, 0.05, 5.0, NOISY_ENV, NOISY_MONITOR)
    tr = residual_traces(
        None, 5, 1.0, 0.05, scenario=scenarios, gain=5.0, workers=workers,
        env_kwargs=NOISY_ENV, monitor_kwargs=NOISY_MONITOR,
    )  # fmt: skip
    ref = _single_env_traces(*args)
    _assert_traces_equal(tr, ref)
    # Blanked, then recorded; the faults show in the true fault torque.
    assert np.all(np.isnan(tr.residual[:, tr.time <= 0.3 - 1e-9]))
    assert np.all(np.isfinite(tr.residual[:, tr.time > 0.3 + 1e-9]))
    assert np.all(tr.uncertainty[:, tr.time > 0.3 + 1e-9] > 0)
    assert np.abs(tr.fault_torque[1]).max() > 0.01 and np.all(tr.fault_torque[0] == 0)


def test_vector_traces_equal_single_env_episodes_full_state():
    # The default monitor (measured full state, no blanking), paper case 1 on plant draws.
    scenarios = [paper_case(1)] * 2
    tr = residual_traces(None, 3, 5.2, 0.05, scenario=scenarios)
    _assert_traces_equal(tr, _single_env_traces(3, scenarios, 5.2, 0.05, 100.0, {}, {}))
    assert not np.array_equal(tr.residual[0], tr.residual[1])  # two plants


@pytest.mark.slow
def test_short_study_on_the_vector_env_equals_the_single_env_study():
    # The whole study (its sets joined into batches, dealt to two workers): its thresholds
    # and paper-case traces are the single-env episodes', so every count is the same.
    from flexarm_gym.agents.experiments.calibration_study import PAPER_DURATION, calibration_study

    kwargs = {"uncertainty": 0.05, "blanking": 1.0}
    study = calibration_study(
        episodes=3, duration=2.0, seed=7, n_random=4, gain=5.0, scale=3.0, workers=2,
        monitor_kwargs=kwargs,
    )  # fmt: skip
    calib = _single_env_traces(7, [Scenario(name="fault_free")] * 3, 2.0, 0.05, 5.0, {}, kwargs)
    ref = ResidualTraces(calib["r"], calib["t"][0], calib["uf"], [Scenario()] * 3, calib["sigma"])
    np.testing.assert_array_equal(study.thresholds, calibrate_thresholds(ref, 0.01, scale=3.0))
    paper = _single_env_traces(10, study.paper_scenarios, PAPER_DURATION, 0.05, 5.0, {}, kwargs)
    _assert_traces_equal(study.paper_traces, paper)
