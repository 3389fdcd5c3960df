"""StateObserver wrapper: the EKF's estimates of the full state from the measured outputs."""

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from flexarm_gym.agents import PDController
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.scenario import paper_case
from flexarm_gym.wrappers import ResidualMonitor, StateObserver


def test_estimates_follow_the_true_state_and_the_fault_torque():
    # Case 2 without noise: the estimate tracks the modal state the sensors do not measure,
    # and the disturbance state converges to the delivered minus commanded torque of motor 2.
    env = StateObserver(FlexarmEnv(scenario=paper_case(2), duration=6.0), disturbance=True)
    pd = PDController(env)
    obs, info = env.reset(seed=0)
    assert info["q_estimate"].shape == (4,) and info["disturbance_estimate"].shape == (2,)
    while True:
        obs, _, term, trunc, info = env.step(pd.predict(obs)[0])
        if info["time"] > 1.0:
            np.testing.assert_allclose(info["q_estimate"], info["q"], atol=2e-4)
            np.testing.assert_allclose(info["qd_estimate"], info["qd"], atol=2e-2)
        if term or trunc:
            break
    fault = info["u_delivered"] - info["u_commanded"]
    assert abs(fault[1]) > 0.05
    np.testing.assert_allclose(info["disturbance_estimate"], fault, atol=0.1 * abs(fault[1]))


def test_the_monitor_on_its_observer_sees_what_the_wrapper_sees():
    # Same filter settings, same readings: the monitor's internal estimate is the wrapper's
    # (both run MonitorCore's compiled filter on one env: equal to the last bit).
    settings = {"disturbance": True, "disturbance_std": 10.0}
    noise = {"theta_c": 1e-3, "y_tip": 1e-3}
    obs_env = StateObserver(FlexarmEnv(duration=0.2, sensor_noise=noise), **settings)
    mon = ResidualMonitor(
        FlexarmEnv(duration=0.2, sensor_noise=noise), state_source="observer", observer=settings
    )
    a, _ = obs_env.reset(seed=5)
    mon.reset(seed=5)
    pd = PDController(obs_env)
    for _ in range(50):
        action = pd.predict(a)[0]
        a, *_, info = obs_env.step(action)
        mon.step(action)
        np.testing.assert_allclose(info["q_estimate"], mon.observer.q, rtol=0, atol=1e-12)


def test_estimate_observation_and_both_checkers():
    env = StateObserver(FlexarmEnv(observation_mode="outputs"), observation="estimate")
    assert env.observation_space.shape == (9 + 8,)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=True)  # it warns on any wrapper
        sb3_check_env(env, warn=True)
    obs, info = env.reset(seed=1)
    np.testing.assert_allclose(obs[9:13], info["q_estimate"], rtol=1e-6, atol=1e-7)
    for _ in range(20):
        obs, *_, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
    np.testing.assert_allclose(obs[13:], info["qd_estimate"], rtol=1e-5, atol=1e-6)


def test_bad_arguments_and_step_before_reset():
    with pytest.raises(ValueError, match="observation"):
        StateObserver(FlexarmEnv(), observation="state")
    with pytest.raises(ValueError, match="disturbance_std"):
        StateObserver(FlexarmEnv(), disturbance_std=1.0)
    with pytest.raises(ValueError, match="model"):
        StateObserver(FlexarmEnv(), model="published")
    import gymnasium as gym

    with pytest.raises(ValueError, match="last_samples"):
        StateObserver(gym.make("Pendulum-v1"))
    env = StateObserver(FlexarmEnv())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2))
