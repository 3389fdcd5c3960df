"""Agents: the paper's PD closed loop, the compensating PD, the two-rate wrapper, training."""

import json

import gymnasium as gym
import numpy as np
import pytest
from helpers import tiny_hyperparams
from roundoff import assert_within, gap

import flexarm_gym  # noqa: F401
from flexarm_gym import ActuatorFault, Scenario, paper_case
from flexarm_gym.agents import PDController, PDResidualAction, ResidualCompensatingPD
from flexarm_gym.agents.experiments.train import latest_checkpoint, train
from flexarm_gym.agents.learned import FLAVOUR_SPECS, load_config, load_policy, make_policy_env
from flexarm_gym.wrappers import ResidualMonitor


def run(env, policy):
    obs, info = env.reset(seed=0)
    rows = []
    while True:
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        rows.append((info["time"], *(info["theta_c_ref"] - info["theta_c"]), *info["u_commanded"]))
        if term or trunc:
            return np.array(rows)


def test_pd_reproduces_the_papers_closed_loop():
    """Fault-free on trajectory (21): the figures of an independent prototype of this model."""
    env = gym.make("Flexarm-v0", duration=30.0)
    rows = run(env, PDController(env))
    max_error = np.abs(rows[:, 1:3]).max(axis=0)
    max_torque = np.abs(rows[:, 3:5]).max(axis=0)
    np.testing.assert_allclose(max_error, [0.35, 0.43], rtol=0.03)
    np.testing.assert_allclose(max_torque, [1.6, 1.3], rtol=0.05)


def test_pd_action_is_eq_19_from_the_observation():
    env = gym.make("Flexarm-v0")
    pd = PDController(env, kp=(3.0, 1.0), kd=(1.5, 1.0))
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step(pd.predict(obs)[0])
    action, state = pd.predict(obs)
    expected = (np.array([3.0, 1.0]) * obs[:2] + np.array([1.5, 1.0]) * obs[2:4]) / np.array(
        [15.0, 10.0]
    )
    np.testing.assert_allclose(action, expected, rtol=1e-6)
    assert action.dtype == np.float32 and state is None
    with pytest.raises(ValueError, match="kp"):
        PDController(env, kp=(1.0, np.nan))


def test_residual_compensating_pd_recovers_tracking_after_a_90_percent_loss():
    env = ResidualMonitor(
        gym.make("Flexarm-v0", scenario="paper_case_1", duration=12.0), observation="residual"
    )
    pd = run(env, PDController(env))
    comp = run(env, ResidualCompensatingPD(env))
    post = pd[:, 0] > 5.0
    rmse_pd = np.sqrt(np.mean(pd[post, 1] ** 2))
    rmse_comp = np.sqrt(np.mean(comp[post, 1] ** 2))
    assert rmse_comp < 0.3 * rmse_pd
    # Fault-free, it is the PD (the residual is ~1e-7).
    env0 = ResidualMonitor(gym.make("Flexarm-v0", duration=3.0), observation="residual")
    np.testing.assert_allclose(
        run(env0, ResidualCompensatingPD(env0)), run(env0, PDController(env0)), atol=1e-5
    )
    with pytest.raises(ValueError, match="observation='residual'"):
        ResidualCompensatingPD(ResidualMonitor(gym.make("Flexarm-v0")))


def test_two_rate_wrapper_with_zero_correction_is_the_pd():
    base = ResidualMonitor(gym.make("Flexarm-v0", scenario="paper_case_2", duration=6.0))
    pd_rows = run(base, PDController(base))
    wrapped = PDResidualAction(
        ResidualMonitor(gym.make("Flexarm-v0", scenario="paper_case_2", duration=6.0))
    )
    assert wrapped.policy_period == pytest.approx(0.02)
    obs, _ = wrapped.reset(seed=0)
    steps = 0
    while True:
        obs, _, term, trunc, info = wrapped.step(np.zeros(2))
        steps += 1
        if term or trunc:
            break
    assert steps == 300 and info["inner_steps"] == 10
    np.testing.assert_allclose(info["theta_c_ref"] - info["theta_c"], pd_rows[-1, 1:3], atol=1e-12)
    # A correction is added to the PD's torque.
    wrapped.reset(seed=0)
    _, _, _, _, info = wrapped.step(np.array([0.2, -0.1]))
    np.testing.assert_allclose(info["u_correction"], [3.0, -1.0])
    with pytest.raises(ValueError, match="inner_steps"):
        PDResidualAction(base, inner_steps=0)
    with pytest.raises(ValueError, match="finite"):
        wrapped.step(np.array([np.nan, 0.0]))


def test_policy_env_flavours():
    blind = make_policy_env("blind", duration=1.0)
    aware = make_policy_env("fault_aware", duration=1.0)
    assert blind.observation_space.shape == (12,) and aware.observation_space.shape == (14,)
    compensated = make_policy_env("compensated", duration=1.0)
    both = make_policy_env("compensated_fault_aware", duration=1.0)
    assert compensated.observation_space.shape == (12,) and both.observation_space.shape == (14,)
    assert (blind.compensation, aware.compensation) == (0.0, 0.0)
    assert (compensated.compensation, both.compensation) == (1.0, 1.0)
    gated = make_policy_env("gated_identified", duration=1.0)
    estimate = make_policy_env("gated_estimate", duration=1.0)
    # r_theta, effectiveness, added torque; only the last two for gated_estimate.
    assert gated.observation_space.shape == (18,) and estimate.observation_space.shape == (16,)
    assert gated.loop.gated and estimate.loop.gated and not compensated.loop.gated
    obs, _ = estimate.reset(seed=0)
    np.testing.assert_array_equal(obs[-4:], [1.0, 1.0, 0.0, 0.0])  # healthy until detected
    with pytest.raises(ValueError, match="flavour"):
        make_policy_env("clairvoyant")


def test_compensating_loop_is_the_residual_compensating_pd_plus_the_correction():
    """u = u_PD - r + correction at every control period, r the residual of the period before.

    Checked step by step against what the monitored env below the loop observed and reported,
    with a correction that changes every policy step; and with no correction the loop tracks
    as ResidualCompensatingPD does (which reads r from the float32 observation: equal up to
    that rounding).
    """

    class Record(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.rows = []

        def _keep(self, obs, info):
            self.rows.append((np.asarray(obs, float), info["u_commanded"].copy(),
                              np.asarray(info["residual"], float)[:2].copy()))  # fmt: skip

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self._keep(obs, info)
            return obs, info

        def step(self, action):
            obs, reward, terminated, truncated, info = self.env.step(action)
            self._keep(obs, info)
            return obs, reward, terminated, truncated, info

    records = []

    def wrap(monitor):
        records.append(Record(monitor))
        return records[-1]

    env = make_policy_env("compensated", paper_case(1), wrap_monitor=wrap, duration=7.0)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    corrections = []
    for _ in range(350):
        a = rng.uniform(-0.2, 0.2, 2)
        env.step(a)
        corrections.append(a * env.correction_limit)
    obs, u, r = (np.array(column) for column in zip(*records[0].rows, strict=True))
    correction = np.repeat(corrections, env.inner_steps, axis=0)
    loop, limit = env.loop, env.torque_limit
    assert loop.compensation == 1.0
    expected = np.clip(loop.kp * obs[:-1, 0:2] + loop.kd * obs[:-1, 2:4] + correction - r[:-1],
                       -limit, limit)  # fmt: skip
    # The same four terms summed in another order, and the action's / limit * limit: each
    # within 7 roundings of their sizes (the clip only moves them closer).
    size = (np.abs(loop.kp * obs[:-1, 0:2]) + np.abs(loop.kd * obs[:-1, 2:4]) + np.abs(correction)
            + np.abs(r[:-1]))  # fmt: skip
    assert_within(u[1:], expected, gap(7, size))
    assert np.abs(r).max() > 0.1  # the 90 % loss from 5 s on: the compensation acts

    def rmse(loop_env, act):
        o, _ = loop_env.reset(seed=0)
        errors = []
        while True:
            o, _, terminated, truncated, info = loop_env.step(act(o))
            if info["time"] >= 5.0:  # after the onset
                errors.append(info["theta_c_ref"] - info["theta_c"])
            if terminated or truncated:
                return float(np.sqrt(np.mean(np.sum(np.square(errors), axis=1))))

    loop = make_policy_env("compensated", paper_case(1), duration=12.0)
    monitored = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=paper_case(1), duration=12.0), observation="residual"
    )
    comp_pd = ResidualCompensatingPD(monitored)
    with_loop = rmse(loop, lambda o: np.zeros(2))
    plain = rmse(make_policy_env("blind", paper_case(1), duration=12.0), lambda o: np.zeros(2))
    reference = rmse(monitored, lambda o: comp_pd.predict(o)[0])
    assert with_loop == pytest.approx(reference, rel=1e-3)
    assert with_loop < 0.5 * plain  # the 90 % loss of case 1 is compensated


@pytest.mark.parametrize(("algo", "vector"), [("sac", False), ("ppo", False), ("ppo", True)])
def test_smoke_training_checkpoints_resume_and_ship(algo, vector, tmp_path, monkeypatch):
    import flexarm_gym.agents.experiments.train
    import flexarm_gym.agents.learned

    monkeypatch.setattr(flexarm_gym.agents.experiments.train, "POLICY_DIR", tmp_path / "policies")
    params = tiny_hyperparams(tmp_path, algo)
    run_dir = tmp_path / "run"
    record = train(
        algo,
        "fault_aware",
        seed=1,
        out=run_dir,
        hyperparams=params,
        progress_bar=False,
        vector=vector,
    )
    assert record["timesteps"] >= 64 and (run_dir / "final_model.zip").is_file()
    monitor_file = "seg0_vector.monitor.csv" if vector else "seg0_env_0.monitor.csv"
    assert (run_dir / "monitor" / monitor_file).is_file()
    checkpoint = latest_checkpoint(run_dir)
    assert checkpoint is not None
    resumed = train(
        algo,
        "fault_aware",
        seed=1,
        timesteps=96,
        out=run_dir,
        hyperparams=params,
        resume=True,
        progress_bar=False,
        ship="tiny",
        vector=vector,
    )
    assert resumed["resumed_from"] == checkpoint[1] and resumed["timesteps"] >= 96
    config = json.loads((tmp_path / "policies" / "tiny" / "config.json").read_text())
    assert config["algo"] == algo and config["training"]["seed"] == 1
    model, cfg = load_policy(tmp_path / "policies" / "tiny")
    env = make_policy_env(cfg["flavour"], duration=0.1)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))


def test_policy_config_validation(tmp_path):
    with pytest.raises(ValueError, match="config.json"):
        load_config(tmp_path)
    (tmp_path / "config.json").write_text(
        json.dumps({"name": "x", "algo": "dqn", "flavour": "blind"})
    )
    with pytest.raises(ValueError, match="dqn"):
        load_config(tmp_path)


def test_shipped_policies_load_and_act():
    from flexarm_gym.agents.learned import shipped_policies

    folders = shipped_policies()
    assert folders, "no shipped policies in agents/policies"
    for folder in folders:
        model, config = load_policy(folder)
        assert {"command", "timesteps", "seed", "wall_time_s"} <= set(config["training"])
        env = make_policy_env(config["flavour"], scenario="paper_case_1", duration=0.2)
        obs, _ = env.reset(seed=0)
        action, _ = model.predict(obs, deterministic=True)
        assert env.action_space.contains(action.astype(np.float32))


def _motor_2_torques(gated, scenario, duration):
    """(time, commanded, delivered, identified kind) of motor 2 under the compensating loop."""
    env = PDResidualAction(
        ResidualMonitor(flexarm_gym.FlexarmEnv(scenario=scenario, duration=duration),
                        identification=True),
        compensation=1.0,
        gated=gated,
    )  # fmt: skip
    env.reset(seed=0)
    rows = []
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        rows.append((info["time"], info["u_commanded"][1], info["u_delivered"][1],
                     info["fault_estimate"]["kind"][1]))  # fmt: skip
    t, commanded, delivered, kind = zip(*rows, strict=True)
    return np.array(t), np.array(commanded), np.array(delivered), np.array(kind)


def test_gated_compensation_does_not_wind_up_a_stuck_motor():
    """With gated=True no residual of a joint identified as stuck is fed back.

    Motor 2 is stuck (its torque at onset locked) from 1 s to 2 s. Ungated, u = u_PD - r winds
    motor 2's command up to its torque limit within the fault; gated, the command stays the
    PD's (about 1 N m), and the torque that reaches the joint when the motor recovers is half
    the ungated one's.
    """
    scenario = Scenario(faults=[ActuatorFault(joint=2, start=1.0, end=2.0, kind="stuck")])
    limit = flexarm_gym.FlexarmEnv().torque_limit[1]
    ungated = _motor_2_torques(False, scenario, 2.5)
    gated = _motor_2_torques(True, scenario, 2.5)
    np.testing.assert_array_equal(ungated[0], gated[0])
    t, _, _, kind = gated
    stuck = (t > 1.1) & (t <= 2.0)
    assert set(kind[stuck]) == {"stuck"}  # identified within 0.1 s, for the whole fault
    assert np.abs(ungated[1][stuck]).max() == pytest.approx(limit)
    assert np.abs(gated[1][stuck]).max() < 0.2 * limit
    # Before the identification reads the fault, both loops are the same law.
    early = t <= 1.0
    # Exact by construction: until a stuck motor is identified the gate passes the residual
    # unchanged, so both loops compute u = u_PD - r + correction from the same numbers.
    np.testing.assert_allclose(gated[1][early], ungated[1][early], rtol=0, atol=1e-12)
    recovery = (t > 2.0) & (t <= 2.1)
    assert np.abs(gated[2][recovery]).max() < 0.6 * np.abs(ungated[2][recovery]).max()


def test_gated_compensation_needs_the_compensation_and_the_identification():
    from flexarm_gym.envs.vector_env import FlexarmVectorEnv

    monitored = ResidualMonitor(flexarm_gym.FlexarmEnv(duration=0.2), identification=True)
    for bad, match in (
        ({"gated": True}, r"gated=True gates the residual compensation.*compensation=0.0"),
        ({"gated": "yes", "compensation": 1.0}, "gated must be True or False, got 'yes'"),
    ):
        with pytest.raises(ValueError, match=match):
            PDResidualAction(monitored, **bad)
        with pytest.raises(ValueError, match="inner_pd " + match):
            FlexarmVectorEnv(num_envs=2, monitor={"identification": True}, inner_pd=bad)
    # The gate reads the identified kinds: refused without the identification, in both.
    with pytest.raises(ValueError, match="gated=True needs the ResidualMonitor's fault"):
        PDResidualAction(ResidualMonitor(flexarm_gym.FlexarmEnv(duration=0.2)),
                         compensation=1.0, gated=True)  # fmt: skip
    with pytest.raises(ValueError, match="inner_pd gated=True needs the monitor's fault"):
        FlexarmVectorEnv(num_envs=2, monitor=True, inner_pd={"compensation": 1.0, "gated": True})
    core = ResidualMonitor(flexarm_gym.FlexarmEnv(duration=0.2)).core
    with pytest.raises(ValueError, match="gated joint residual needs the monitor's fault"):
        core.joint_residual(gated=True)


@pytest.mark.parametrize("bad", ["0.5", float("nan"), -0.1, 2.0, True])
def test_residual_compensating_pd_refuses_a_bad_compensation(bad):
    env = ResidualMonitor(gym.make("Flexarm-v0"), observation="residual")
    with pytest.raises(ValueError, match=r"compensation must be a number in \[0, 1\]"):
        ResidualCompensatingPD(env, compensation=bad)


@pytest.mark.parametrize("flavour", sorted(FLAVOUR_SPECS))
def test_training_and_evaluation_run_the_same_closed_loop(flavour):
    """The vector training env, the evaluation's vector env and the single env of a flavour
    have the same two-rate loop (compensation and gate included) and monitor options."""
    from flexarm_gym.agents.experiments.train import make_vector_training_env
    from flexarm_gym.agents.learned import make_policy_vector_env

    training = make_vector_training_env(flavour, 2, 1.0, 0, None).venv.vector_env
    evaluation = make_policy_vector_env(flavour, ["none", "none"], duration=1.0)
    single = make_policy_env(flavour, duration=1.0)
    loops = [training._inner, evaluation._inner, single.loop]
    for loop in loops[1:]:
        assert (loop.inner_steps, loop.compensation, loop.gated) == (
            loops[0].inner_steps, loops[0].compensation, loops[0].gated,
        )  # fmt: skip
        for name in ("correction_limit", "kp", "kd"):
            np.testing.assert_array_equal(getattr(loop, name), getattr(loops[0], name))
    spec = FLAVOUR_SPECS[flavour]
    assert loops[0].gated == spec.gated and loops[0].compensation == spec.compensation
    for vec in (training, evaluation):
        settings = vec.monitor_settings
        assert settings.observation == spec.observation
        assert (settings.identification is not None) == (spec.identification or spec.gated)
    assert training.observation_space.shape[1:] == single.observation_space.shape
