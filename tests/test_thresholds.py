"""Per-joint, start-up-blanked and state-dependent thresholds of the ResidualMonitor."""

import dataclasses

import numpy as np
import pytest
from roundoff import residual_gaps

from flexarm_gym import FlexarmModel, Scenario
from flexarm_gym.agents import PDController
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.monitor.residual import residual_update_reference
from flexarm_gym.monitor.uncertainty import UNCERTAIN_PARAMETERS, uncertainty_spec
from flexarm_gym.scenario import paper_case
from flexarm_gym.wrappers import ResidualMonitor

NOMINAL = FlexarmModel()


def run(env, seed=0, scenario=None):
    """PD closed loop under a monitor; the info of every step."""
    pd = PDController(env)
    options = None if scenario is None else {"scenario": scenario}
    obs, info = env.reset(seed=seed, options=options)
    rows = [info]
    while True:
        obs, _, term, trunc, info = env.step(pd.predict(obs)[0])
        rows.append(info)
        if term or trunc:
            return rows


def moved(model, **factors):
    """``model`` with scalar constants multiplied by the given factors."""
    return dataclasses.replace(model, **{k: getattr(model, k) * f for k, f in factors.items()})


# ------------------------------------------------------------------ sigma(t)


@pytest.mark.parametrize("name, mode", [("J1t", None), ("h3", None), ("h", 0), ("h", 1)])
def test_sensitivity_of_one_constant_is_the_residual_its_error_leaves(name, mode):
    # A plant with exactly one constant off by the stated std: the residual of the moved model
    # is then the plant's own (zero up to the floor), so that constant's sensitivity must be
    # minus the nominal residual, and with only it uncertain sigma = |r|.
    std = 0.05
    value = np.array(getattr(NOMINAL, name), dtype=float)
    if mode is None:
        plant = dataclasses.replace(NOMINAL, **{name: float(value) * (1 + std)})
    else:
        value[mode] *= 1 + std
        plant = dataclasses.replace(NOMINAL, **{name: tuple(value.tolist())})
    env = ResidualMonitor(
        FlexarmEnv(model=plant, duration=3.0), model=NOMINAL, threshold=1e9,
        uncertainty={name: std}, uncertainty_scale=0.0,
    )  # fmt: skip
    pd = PDController(env)
    obs, _ = env.reset(seed=0)
    row = env.envelope.labels.index(name if mode is None else f"{name}[{mode}]")
    worst = 0.0
    for _ in range(1500):
        obs, *_, info = env.step(pd.predict(obs)[0])
        np.testing.assert_allclose(env.envelope.sensitivity[row], -info["residual"], atol=2e-6)
        if mode is None:
            np.testing.assert_allclose(
                info["residual_uncertainty"], np.abs(info["residual"]), atol=2e-6
            )
        worst = max(worst, float(np.abs(info["residual"]).max()))
    assert worst > 5e-3  # the error is visible


def test_sigma_is_the_first_order_sum_over_several_errors():
    # J1t +5 %, h3 -3 %, J2t +2 % (std 5 % each): the nominal residual is minus the
    # sensitivities weighted by error / std (exact for these linear constants, up to the floor).
    std = 0.05
    errors = {"J1t": 0.05, "h3": -0.03, "J2t": 0.02}
    plant = moved(NOMINAL, **{k: 1.0 + v for k, v in errors.items()})
    env = ResidualMonitor(
        FlexarmEnv(model=plant, duration=2.0), model=NOMINAL, threshold=1e9, uncertainty=std
    )
    pd = PDController(env)
    obs, _ = env.reset(seed=1)
    envelope = env.envelope
    weights = np.array([errors.get(label, 0.0) / std for label in envelope.labels])
    worst = 0.0
    for _ in range(500):
        obs, *_, info = env.step(pd.predict(obs)[0])
        predicted = -weights @ envelope.sensitivity
        np.testing.assert_allclose(info["residual"], predicted, atol=2e-5)
        worst = max(worst, float(np.abs(info["residual"]).max()))
    assert worst > 1e-2


def test_state_dependent_threshold_removes_false_alarms_but_keeps_case_1():
    # 5 % model error: the paper's constant 0.01 N m fires on fault-free runs; 0.01 + 3 sigma
    # does not, and still catches case 1 within a few ms.
    for seed in range(3):
        kwargs = dict(threshold=0.01)
        constant = run(ResidualMonitor(FlexarmEnv(duration=4.0, model_error=0.05), **kwargs), seed)
        assert constant[-1]["first_detection_time"] < np.inf
        adaptive = run(
            ResidualMonitor(FlexarmEnv(duration=4.0, model_error=0.05), uncertainty=0.05, **kwargs),
            seed,
        )
        assert adaptive[-1]["first_detection_time"] == np.inf
        th = np.array([row["threshold"] for row in adaptive])
        sigma = np.array([row["residual_uncertainty"] for row in adaptive])
        np.testing.assert_allclose(th, 0.01 + 3.0 * sigma)
        assert sigma.max() > 0.05  # the threshold follows the motion
    rows = run(
        ResidualMonitor(
            FlexarmEnv(duration=5.2, model_error=0.05), threshold=0.01, uncertainty=0.05
        ),
        0,
        paper_case(1),
    )
    t1, t2 = rows[-1]["joint_detection_times"]
    assert 5.0 < t1 < 5.01 and np.isinf(t2)


def test_uncertainty_spec_checks_its_input():
    assert uncertainty_spec(None) is None
    assert uncertainty_spec(0.0) is None
    assert set(uncertainty_spec(0.05)) == set(UNCERTAIN_PARAMETERS)
    assert uncertainty_spec({"J1t": 0.1, "h": 0.0}) == {"J1t": 0.1}
    for bad, match in (
        ({"J3t": 0.1}, "J3t"),
        (-0.1, "-0.1"),
        (float("nan"), "nan"),
        (True, "True"),
        ({"h": "big"}, "big"),
        (1.5, "1.5"),
    ):
        with pytest.raises(ValueError, match=match):
            uncertainty_spec(bad)
    with pytest.raises(ValueError, match="J3t"):
        ResidualMonitor(FlexarmEnv(), uncertainty={"J3t": 0.1})


# ------------------------------------------------------------------ per joint, blanking, peak


def test_per_joint_thresholds():
    # Case 2 (motor 2 at 5 s): a huge threshold on joint 2 hides it, one on joint 1 does not.
    hidden = run(ResidualMonitor(FlexarmEnv(duration=5.3), threshold=(0.01, 1e3)), 0, paper_case(2))
    seen = run(ResidualMonitor(FlexarmEnv(duration=5.3), threshold=(1e3, 0.01)), 0, paper_case(2))
    assert hidden[-1]["first_detection_time"] == np.inf
    t1, t2 = seen[-1]["joint_detection_times"]
    assert np.isinf(t1) and 5.0 < t2 < 5.01
    assert seen[-1]["isolation"] == "joint_2" and seen[-1]["diagnosis"] == "motor_2"
    np.testing.assert_array_equal(seen[-1]["threshold"], [1e3, 0.01])
    for bad in ((0.01, -1.0), (0.01, 0.02, 0.03), "high", float("inf"), (0.01, float("nan"))):
        with pytest.raises(ValueError, match="threshold"):
            ResidualMonitor(FlexarmEnv(), threshold=bad)


def test_blanking_hides_the_start_and_restarts_the_residual():
    env = ResidualMonitor(FlexarmEnv(duration=1.0, model_error=0.05), threshold=1e-6, blanking=0.3)
    rows = run(env, seed=2)
    times = np.array([row["time"] for row in rows])
    th = np.array([row["threshold"] for row in rows])
    # The step that ends at 0.3 s is still blanked; the residual restarts at its end.
    inside = times < 0.3 + 1e-9
    assert np.all(np.isinf(th[inside])) and np.all(th[~inside] == 1e-6)
    arming = int(np.flatnonzero(inside)[-1])
    assert times[arming] == pytest.approx(0.3)
    assert np.abs(rows[arming - 1]["residual"]).max() > 1e-3  # grown by the model error
    np.testing.assert_array_equal(rows[arming]["residual_full"], 0.0)
    assert rows[arming]["detected"] is False
    assert rows[-1]["first_detection_time"] > 0.3
    for bad in (-0.1, float("nan"), "soon"):
        with pytest.raises(ValueError, match="blanking"):
            ResidualMonitor(FlexarmEnv(), blanking=bad)


def test_residual_peak_is_the_largest_sample_of_the_step():
    env = ResidualMonitor(FlexarmEnv(duration=0.2, model_error=0.05), threshold=1e9)
    pd = PDController(env)
    obs, _ = env.reset(seed=3)
    r = np.zeros(NOMINAL.nq)
    bound = 0.0
    for _ in range(100):
        obs, *_, info = env.step(pd.predict(obs)[0])
        s = env.unwrapped.last_samples
        dt = env.unwrapped.sim_dt
        samples = residual_update_reference(NOMINAL, s.q, s.qd, s.u_commanded, dt, env.gain, r)
        # The compiled and the numpy residual run side by side: their round-off, carried
        # over the steps (roundoff.residual_gaps); the peak is exact given the samples.
        gaps = residual_gaps(NOMINAL, s.q, s.qd, s.u_commanded, dt, env.gain, r, samples, bound)
        r, bound = samples[-1], gaps[-1]
        np.testing.assert_allclose(info["residual_peak"], np.abs(samples[:, :2]).max(axis=0),
                                   rtol=1e-9, atol=gaps.max())  # fmt: skip


# ------------------------------------------------------------------ the noisy measured-output study


def test_observer_with_noise_and_model_error_detects_and_isolates_case_2():
    # The README's measured-output set-up, on a short run: noisy encoders and tip sensor, 5 %
    # model error, observer with a slow disturbance state, Kr = 5, blanking and sigma(t).
    noise = {"theta_c": 1e-3, "y_tip": 1e-3, "theta_c_rate": 1e-2}
    env = ResidualMonitor(
        FlexarmEnv(duration=5.5, model_error=0.05, sensor_noise=noise, observation_mode="outputs"),
        gain=5.0,
        threshold=(0.06, 0.02),
        state_source="observer",
        observer={"disturbance_std": 0.3, "measurement_noise": (1e-3, 1e-3)},
        blanking=1.0,
        uncertainty=0.05,
    )
    rows = run(env, seed=4, scenario=paper_case(2))
    t1, t2 = rows[-1]["joint_detection_times"]
    assert np.isinf(t1) and 5.0 < t2 < 5.1
    assert rows[-1]["isolation"] == "joint_2"


def test_fault_free_scenario_records_no_event():
    rows = run(ResidualMonitor(FlexarmEnv(duration=0.1), uncertainty=0.05), 0, Scenario())
    assert all(not row["detected"] for row in rows)
