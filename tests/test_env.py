"""Flexarm-v0: the Gymnasium contract, determinism, bad inputs, and the paper's case 1."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers import ENV_INFO_KEYS
from roundoff import force_magnitude, gap
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import flexarm_gym
from flexarm_gym import ActuatorFault, Contact, FlexarmEnv, Scenario

PD_KP = np.array([3.0, 1.0])
PD_KD = np.array([1.5, 1.0])


def pd_action(env, obs):
    return (PD_KP * obs[:2] + PD_KD * obs[2:4]) / env.unwrapped.torque_limit


def test_registered_on_import():
    env = gym.make("Flexarm-v0")
    assert isinstance(env.unwrapped, FlexarmEnv)
    assert flexarm_gym.FlexarmEnv is FlexarmEnv


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"scenario": "paper_case_4"},
        {"observation_mode": "outputs", "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3}},
        {"scenario": "random", "initial_state_noise": 0.05},
    ],
)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(FlexarmEnv(**kwargs), skip_render_check=True)
        sb3_check_env(FlexarmEnv(**kwargs), warn=True)
        gym_check_env(gym.make("Flexarm-v0", **kwargs).unwrapped, skip_render_check=True)


def test_render_check_and_frame():
    env = gym.make("Flexarm-v0", scenario="paper_case_4", render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert FlexarmEnv().render() is None


def rollout(env, seed, steps, policy=None):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        action = env.action_space.sample() if policy is None else policy(env, obs)
        obs, reward, term, trunc, info = env.step(action)
        out.append(np.concatenate([obs, [reward], info["q"], info["u_delivered"]]))
        if term or trunc:
            break
    return out


def test_same_seed_same_episode():
    def make():
        env = FlexarmEnv(
            scenario="random",
            initial_state_noise=0.1,
            observation_mode="outputs",
            sensor_noise={"theta_c": 1e-3, "theta_c_rate": 1e-2, "y_tip": 1e-3},
        )
        env.action_space.seed(3)
        return env

    a = rollout(make(), 7, 50)
    b = rollout(make(), 7, 50)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    env = make()
    env.reset(seed=7)
    s1 = env.scenario
    env.reset(seed=8)
    assert env.scenario != s1 or env.scenario == Scenario(name="random")


def test_pickle_round_trip_mid_episode():
    env = FlexarmEnv(scenario="paper_case_4")
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, *_ = env.step(pd_action(env, obs))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(20):
        a = pd_action(env, obs)
        obs, r, _, _, info = env.step(a)
        obs2, r2, _, _, info2 = clone.step(a)
        np.testing.assert_array_equal(obs, obs2)
        assert r == r2
        # The info too: the clone's rows are its own state's (views made again on loading).
        for key in ("q", "qd", "u_commanded", "u_delivered", "tau_ext", "theta_c"):
            np.testing.assert_array_equal(info[key], info2[key])
    np.testing.assert_array_equal(clone.step(np.zeros(2))[4]["q"], clone.q)


def test_info_contents_and_fresh_arrays():
    env = FlexarmEnv(scenario="paper_case_1")
    obs, info0 = env.reset(seed=0)
    keys = set(ENV_INFO_KEYS)
    assert keys <= set(info0)
    obs, _, _, _, info1 = env.step(np.array([0.1, -0.1], np.float32))
    for key in keys:
        if isinstance(info1[key], np.ndarray):
            assert not np.shares_memory(info0[key], info1[key]), key
    assert info1["time"] == pytest.approx(env.control_period)
    np.testing.assert_allclose(info1["u_commanded"], [1.5, -1.0])
    np.testing.assert_allclose(info1["theta_c"], env.model.clamped_angles(info1["q"]))
    # The observation is the documented vector.
    np.testing.assert_allclose(
        obs[:2], info1["theta_c_ref"] - info1["theta_c"], rtol=1e-6, atol=1e-7
    )
    np.testing.assert_allclose(obs[8:10], info1["q"][2:], rtol=1e-6, atol=1e-9)


def test_step_samples_cover_every_substep():
    env = FlexarmEnv(action_repeat=5)
    env.reset(seed=0)
    env.step(np.array([0.2, 0.0]))
    samples = env.last_samples
    np.testing.assert_allclose(samples.time, np.arange(6) * 1e-3)
    assert samples.q.shape == (6, 4) and samples.u_commanded.shape == (5, 2)
    np.testing.assert_array_equal(samples.q[-1], env.q)


def test_truncated_at_duration_and_action_repeat():
    env = FlexarmEnv(duration=0.05, action_repeat=10)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]
    assert env.time == pytest.approx(0.05)
    assert env.control_period == pytest.approx(0.01)


def test_terminated_when_state_diverges():
    env = FlexarmEnv()
    x = np.zeros(8)
    x[4] = 60.0  # joint 1 rate above the 50 rad/s bound
    env.reset(seed=0, options={"state": x})
    obs, reward, term, trunc, _ = env.step(np.zeros(2))
    assert term and not trunc
    assert reward <= -env.termination_penalty
    assert np.all(np.isfinite(obs))


def test_contact_applies_jacobian_transpose_force():
    scenario = Scenario(
        contacts=[Contact(link=2, position=0.4, start=0.0, end=1.0, force=(0.0, 2.0))]
    )
    env = FlexarmEnv(scenario=scenario)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2))
    force = np.array([0.0, 2.0])
    expected = env.model.jacobian(info["q"], 2, 0.4).T @ force
    # The engine's J^T F at the same q: round-off only (sums of nq terms, sin and cos).
    size = force_magnitude(env.model, info["q"], np.zeros(2), [(2, 0.4, force)])
    np.testing.assert_allclose(info["tau_ext"], expected, rtol=0, atol=gap(env.model.nq + 8, size))
    assert np.all(np.abs(info["tau_ext"][2:]) > 0)  # the modes feel the contact too
    np.testing.assert_array_equal(info["contact_active"], [False, True])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scenario": {"faults": [{"joint": 3, "start": 1.0}]}}, "joint must be 1 or 2, got 3"),
        ({"scenario": {"faults": [{"joint": 1, "start": -1.0}]}}, "-1.0"),
        ({"scenario": {"falts": []}}, "falts"),
        ({"scenario": "paper_case_9"}, "9"),
        ({"scenario": "bogus"}, "bogus"),
        (
            {
                "scenario": Scenario(
                    contacts=[Contact(link=2, position=0.9, start=0, end=1, force=(1, 0))]
                )
            },
            "0.9",
        ),
        ({"sim_dt": -0.001}, "sim_dt"),
        ({"action_repeat": 0}, "action_repeat"),
        ({"action_repeat": 1.5}, "action_repeat"),
        ({"torque_limit": (1.0, float("nan"))}, "torque_limit"),
        ({"observation_mode": "pixels"}, "pixels"),
        ({"sensor_noise": {"encoder": 1e-3}}, "encoder"),
        ({"sensor_noise": {"theta_c": -1.0}}, "-1.0"),
        ({"render_mode": "human"}, "human"),
    ],
)
def test_bad_constructor_arguments_raise_clearly(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlexarmEnv(**kwargs)


@pytest.mark.parametrize(
    ("action", "match"),
    [([np.nan, 0.0], "finite"), ([0.0, np.inf], "finite"), ([0.1, 0.2, 0.3], "shape")],
)
def test_bad_actions_raise_and_change_nothing(action, match):
    env = FlexarmEnv()
    env.reset(seed=0)
    env.step(np.array([0.3, 0.3]))
    before = (env.q, env.qd, env.time)
    with pytest.raises(ValueError, match=match):
        env.step(np.array(action))
    np.testing.assert_array_equal(env.q, before[0])
    np.testing.assert_array_equal(env.qd, before[1])
    assert env.time == before[2]


def test_bad_reset_options_raise_and_change_nothing():
    env = FlexarmEnv(scenario="paper_case_1")
    env.reset(seed=0)
    env.step(np.array([0.3, 0.3]))
    before = (env.q, env.time, env.scenario)
    with pytest.raises(ValueError, match="kind"):
        env.reset(options={"scenario": {"faults": [{"joint": 1, "start": 1.0, "kind": "melted"}]}})
    with pytest.raises(ValueError, match="colour"):
        env.reset(options={"colour": "red"})
    with pytest.raises(ValueError, match="state"):
        env.reset(options={"state": [0.0] * 3})
    np.testing.assert_array_equal(env.q, before[0])
    assert env.time == before[1] and env.scenario == before[2]


def test_reset_option_scenario_applies_to_that_episode():
    env = FlexarmEnv()
    fault = ActuatorFault(joint=2, start=0.0, kind="total_loss")
    env.reset(seed=0, options={"scenario": Scenario(faults=[fault])})
    _, _, _, _, info = env.step(np.array([0.0, 0.5]))
    np.testing.assert_array_equal(info["u_delivered"], [0.0, 0.0])
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 0.5]))
    np.testing.assert_allclose(info["u_delivered"], [0.0, 5.0])


def test_paper_case_1_fault_on_motor_1_and_tracking_lost():
    """Motor 1 at 10 % from 5 s, PD (3, 1), (1.5, 1): delivered = 0.1 commanded, theta_c1 lost."""
    env = FlexarmEnv(scenario="paper_case_1", duration=12.0)
    obs, info = env.reset(seed=0)
    err_before, err_after, ratios = [], [], []
    while True:
        obs, _, term, trunc, info = env.step(pd_action(env, obs))
        e = abs(info["theta_c_ref"][0] - info["theta_c"][0])
        if info["time"] <= 5.0:
            if info["time"] > 2.0:  # after the start-up transient
                err_before.append(e)
            np.testing.assert_allclose(info["u_delivered"], info["u_commanded"])
            assert not info["fault_active"][0]
        else:
            err_after.append(e)
            if info["time"] > 5.0 + env.control_period:
                assert info["fault_active"][0] and not info["fault_active"][1]
                np.testing.assert_allclose(info["u_delivered"][0], 0.1 * info["u_commanded"][0])
                np.testing.assert_allclose(info["u_delivered"][1], info["u_commanded"][1])
                ratios.append(info["u_delivered"][0] / info["u_commanded"][0])
        if term or trunc:
            break
    assert not term
    assert max(err_before) < 0.3
    assert max(err_after) > 3 * max(err_before)  # tracking of theta_c1 is visibly lost
    assert np.mean(err_after) > 2 * np.mean(err_before)


def test_max_tracking_error_terminates():
    env = FlexarmEnv(max_tracking_error=0.05)
    env.reset(seed=0)
    steps = 0
    while steps < 200:
        _, reward, term, trunc, _ = env.step(
            np.array([-1.0, 0.0])
        )  # drives joint 1 off the reference
        steps += 1
        if term:
            break
    assert term and not trunc and steps < 200
    assert reward <= -env.termination_penalty
    with pytest.raises(ValueError, match="max_tracking_error"):
        FlexarmEnv(max_tracking_error=-1.0)


def test_step_samples_carry_the_sensor_outputs():
    env = FlexarmEnv(scenario="paper_case_4", action_repeat=3)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.3, -0.2]))
    s = env.last_samples
    assert s.outputs.shape == (4, 3)
    np.testing.assert_allclose(s.outputs[:, :2], env.model.clamped_angles(s.q), atol=1e-15)
    np.testing.assert_allclose(s.outputs[:, 2], env.model.tip_deflection(s.q), atol=1e-15)
