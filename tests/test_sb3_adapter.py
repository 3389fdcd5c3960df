"""SB3VecEnvAdapter: step-by-step equality with SB3's DummyVecEnv, and SB3 training on it."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv
from gymnasium.vector.utils import batch_space
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecMonitor, VecNormalize

from flexarm_gym.envs.sb3_adapter import SB3VecEnvAdapter

torch.set_num_threads(1)

N_ENVS = 4


def make_pendulum(render_mode=None):
    return gym.make("Pendulum-v1", max_episode_steps=50, render_mode=render_mode)


class Tagged(gym.Wrapper):
    """Pendulum with rich infos (scalars, arrays, nested, intermittent) and optional termination."""

    def __init__(self, env, term_at=None):
        super().__init__(env)
        self.term_at = term_at
        self.t = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.t = 0
        return obs, {**info, "reset_tag": 7, "start": np.array(obs[:2])}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        info = {
            **info,
            "step": self.t,
            "vec": np.array([self.t, 2.0 * self.t]),
            "nested": {"a": -self.t, "b": np.array([obs[0]])},
        }
        if self.t % 3 == 0:
            info["sometimes"] = "third"
        if self.term_at is not None and self.t == self.term_at:
            terminated = True
        return obs, reward, terminated, truncated, info


def tagged_fns():
    # term_at=50 coincides with the 50-step time limit: terminated and truncated together.
    return [lambda t=t: Tagged(make_pendulum(), term_at=t) for t in (None, 50, 20, None)]


def make_pair(env_fns=None, info_keys=None):
    env_fns = env_fns or [make_pendulum] * N_ENVS
    vector_env = SyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return SB3VecEnvAdapter(vector_env, info_keys=info_keys), DummyVecEnv(env_fns)


def random_actions(rng, n=N_ENVS):
    return rng.uniform(-2.0, 2.0, size=(n, 1)).astype(np.float32)


def assert_infos_equal(got, expected):
    assert len(got) == len(expected)
    for g, e in zip(got, expected, strict=True):
        assert g.keys() == e.keys()
        np.testing.assert_equal(g, e)


# ------------------------------------------------------------------- the contract


def test_is_an_sb3_vec_env_with_single_spaces():
    adapter, dummy = make_pair()
    assert isinstance(adapter, VecEnv)
    assert adapter.num_envs == N_ENVS
    assert adapter.observation_space == dummy.observation_space
    assert adapter.action_space == dummy.action_space
    assert adapter.render_mode is None
    assert adapter.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert adapter.env_is_wrapped(gym.Wrapper) == [False] * N_ENVS
    assert adapter.seed(11) == dummy.seed(11) == [11, 12, 13, 14]


@pytest.mark.parametrize("fns", ["pendulum", "tagged"])
def test_matches_dummy_vec_env_step_by_step_across_episode_boundaries(fns):
    # Exact by construction: the same envs, seeds and actions; the adapter only rearranges
    # what they return.
    env_fns = tagged_fns() if fns == "tagged" else None
    adapter, dummy = make_pair(env_fns)
    adapter.seed(123)
    dummy.seed(123)
    obs, expected_obs = adapter.reset(), dummy.reset()
    assert obs.dtype == expected_obs.dtype
    np.testing.assert_array_equal(obs, expected_obs)
    assert_infos_equal(adapter.reset_infos, dummy.reset_infos)

    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(130):  # two and a half 50-step episodes
        actions = random_actions(rng)
        obs, rewards, dones, infos = adapter.step(actions)
        expected = dummy.step(actions)
        np.testing.assert_array_equal(obs, expected[0])
        assert rewards.dtype == np.float32 and rewards.shape == (N_ENVS,)
        np.testing.assert_array_equal(rewards, expected[1])
        assert dones.dtype == bool
        np.testing.assert_array_equal(dones, expected[2])
        assert_infos_equal(infos, expected[3])
        assert_infos_equal(adapter.reset_infos, dummy.reset_infos)
        for info, done in zip(infos, dones, strict=True):
            if done:
                seen.add(info["TimeLimit.truncated"])
    assert seen == {True, False} if fns == "tagged" else seen == {True}


def test_info_keys_select_what_is_unbatched():
    (adapter, dummy), (fast, _) = (
        make_pair(tagged_fns(), ("step", "nested")),
        make_pair(tagged_fns(), ()),
    )
    for env in (adapter, dummy, fast):
        env.seed(5)
        env.reset()
    assert fast.reset_infos == [{}] * N_ENVS
    assert all(info.keys() == set() for info in adapter.reset_infos)  # no step/nested at reset
    rng = np.random.default_rng(1)
    for _ in range(60):
        actions = random_actions(rng)
        _, _, dones, infos = adapter.step(actions)
        _, _, _, fast_infos = fast.step(actions)
        _, _, _, expected = dummy.step(actions)
        for info, fast_info, exp, done in zip(infos, fast_infos, expected, dones, strict=True):
            required = {"TimeLimit.truncated"} | ({"terminal_observation"} if done else set())
            assert fast_info.keys() == required
            assert info.keys() == required | {"step", "nested"}
            np.testing.assert_equal(info, {k: exp[k] for k in info})
            np.testing.assert_equal(fast_info, {k: exp[k] for k in fast_info})


def test_info_keys_only_at_episode_end_give_the_finished_envs_what_dummy_vec_env_does():
    # What a VecMonitor's info_keywords read: the finished envs' infos, the same as every-step
    # unbatching gives them; the other envs carry SB3's keys alone.
    keys = ("step", "nested")
    (every, dummy), (at_end, _) = make_pair(tagged_fns(), keys), make_pair(tagged_fns(), keys)
    at_end = SB3VecEnvAdapter(at_end.vector_env, info_keys=keys, only_at_episode_end=True)
    for env in (every, dummy, at_end):
        env.seed(5)
        env.reset()
    rng = np.random.default_rng(2)
    finished = 0
    for _ in range(110):
        actions = random_actions(rng)
        _, _, dones, infos = at_end.step(actions)
        _, _, _, every_infos = every.step(actions)
        dummy.step(actions)
        for info, every_info, done in zip(infos, every_infos, dones, strict=True):
            if done:
                np.testing.assert_equal(info, every_info)
                finished += 1
            else:
                assert info.keys() == {"TimeLimit.truncated"}
        assert_infos_equal(at_end.reset_infos, every.reset_infos)
    assert finished >= 6  # episodes of 20 and 50 steps ended, terminated and truncated
    with pytest.raises(ValueError, match="only_at_episode_end must be true or false, got 1"):
        SB3VecEnvAdapter(every.vector_env, only_at_episode_end=1)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED, None])
def test_other_autoreset_modes_are_refused(mode):
    vector_env = SyncVectorEnv([make_pendulum] * 2, autoreset_mode=mode or AutoresetMode.SAME_STEP)
    if mode is None:
        del vector_env.metadata["autoreset_mode"]
    with pytest.raises(
        ValueError, match=r"autoreset_mode=gymnasium\.vector\.AutoresetMode\.SAME_STEP"
    ) as err:
        SB3VecEnvAdapter(vector_env)
    assert (str(mode) if mode else "no metadata['autoreset_mode']") in str(err.value)


def test_a_single_env_is_refused():
    with pytest.raises(TypeError, match="DummyVecEnv"):
        SB3VecEnvAdapter(make_pendulum())


def test_seed_then_reset_is_reproducible_and_seeds_are_used_once():
    adapter, _ = make_pair()

    def rollout(seed):
        if seed is not None:
            adapter.seed(seed)
        observations = [adapter.reset()]
        rng = np.random.default_rng(2)
        observations += [adapter.step(random_actions(rng))[0] for _ in range(60)]
        return np.stack(observations)

    first = rollout(7)
    assert adapter._seeds == [None] * N_ENVS
    np.testing.assert_array_equal(rollout(7), first)
    assert not np.array_equal(rollout(8)[0], first[0])
    assert not np.array_equal(rollout(None)[0], first[0])


def test_reset_options_are_passed_once_and_must_be_shared():
    adapter, dummy = make_pair()
    for env in (adapter, dummy):
        env.seed(3)
        env.set_options({"x_init": 0.1, "y_init": 0.1})
    np.testing.assert_array_equal(adapter.reset(), dummy.reset())
    assert adapter._options == [{}] * N_ENVS
    adapter.set_options([{"x_init": 0.1}, {}, {}, {}])
    with pytest.raises(ValueError, match="one reset options dict"):
        adapter.reset()


# ------------------------------------------------------------------- SB3 wrappers


def test_vec_monitor_records_the_same_episodes_as_on_dummy_vec_env():
    adapter, dummy = make_pair(tagged_fns(), info_keys=())  # VecMonitor needs no env info
    monitored, expected_monitored = VecMonitor(adapter), VecMonitor(dummy)
    for env in (monitored, expected_monitored):
        env.seed(9)
        env.reset()
    rng = np.random.default_rng(3)
    episodes, expected_episodes = [], []
    for _ in range(160):
        actions = random_actions(rng)
        for env, out in ((monitored, episodes), (expected_monitored, expected_episodes)):
            _, _, dones, infos = env.step(actions)
            out += [
                (i, info["episode"]["r"], info["episode"]["l"])
                for i, info in enumerate(infos)
                if dones[i]
            ]
    assert len(episodes) >= 3 * N_ENVS
    assert episodes == expected_episodes


def test_vec_normalize_sees_the_same_data_as_on_dummy_vec_env():
    adapter, dummy = make_pair()
    normalized, expected_normalized = VecNormalize(adapter), VecNormalize(dummy)
    for env in (normalized, expected_normalized):
        env.seed(4)
    np.testing.assert_allclose(normalized.reset(), expected_normalized.reset(), rtol=1e-6)
    rng = np.random.default_rng(4)
    for _ in range(110):
        actions = random_actions(rng)
        obs, rewards, dones, infos = normalized.step(actions)
        exp_obs, exp_rewards, exp_dones, exp_infos = expected_normalized.step(actions)
        np.testing.assert_allclose(obs, exp_obs, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(rewards, exp_rewards, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(dones, exp_dones)
        for i in np.flatnonzero(dones):
            np.testing.assert_allclose(
                infos[i]["terminal_observation"],
                exp_infos[i]["terminal_observation"],
                rtol=1e-6,
                atol=1e-7,
            )
    np.testing.assert_allclose(normalized.obs_rms.mean, expected_normalized.obs_rms.mean, rtol=1e-6)


# ------------------------------------------------------------------- SB3 training


def test_ppo_learns_through_vec_normalize_and_vec_monitor():
    adapter, _ = make_pair(info_keys=())
    env = VecNormalize(VecMonitor(adapter))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(300)
    assert model.num_timesteps >= 300
    assert len(model.ep_info_buffer) >= N_ENVS  # 128 steps per env cross the 50-step limit
    env.close()


def test_sac_learns_and_stores_time_limit_truncations():
    adapter, _ = make_pair(info_keys=())
    model = SAC(
        "MlpPolicy",
        adapter,
        learning_starts=50,
        buffer_size=1000,
        batch_size=64,
        policy_kwargs={"net_arch": [32, 32]},
        seed=0,
        device="cpu",
    )
    model.learn(300)
    assert model.num_timesteps >= 300
    stored = model.replay_buffer.pos
    # A time-limit end is stored as a timeout (bootstrapped), not as a terminal state.
    assert model.replay_buffer.timeouts[:stored].any()
    np.testing.assert_array_equal(
        model.replay_buffer.timeouts[:stored], model.replay_buffer.dones[:stored]
    )


# ------------------------------------------------------------------- a native batched env


class BatchedDrift(VectorEnv):
    """A natively batched env: reuses its observation buffer and batches final_obs/final_info."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs=3, max_steps=(4, 6, 100)):
        self.num_envs = num_envs
        self.max_steps = np.array(max_steps)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None
        self.gains = np.arange(num_envs, dtype=float)
        self.seeds_received = []
        self._obs = np.zeros((num_envs, 2), np.float32)  # reused on every step
        self._t = np.zeros(num_envs, dtype=int)

    def scaled_gains(self, k):
        return self.gains * k

    def reset(self, *, seed=None, options=None):
        self.seeds_received.append(seed)
        self._rng = np.random.default_rng(seed)
        self._obs[:, 0] = self._rng.uniform(-1, 1, self.num_envs)
        self._obs[:, 1] = 0.0
        self._t[:] = 0
        return self._obs, {"x": self._obs[:, 0].copy()}

    def step(self, actions):
        self._obs[:, 0] += actions[:, 0]
        self._t += 1
        self._obs[:, 1] = self._t
        rewards = -(self._obs[:, 0] ** 2)
        terminated = np.abs(self._obs[:, 0]) > 2.5
        truncated = self._t >= self.max_steps
        done = terminated | truncated
        info = {"x": self._obs[:, 0].copy(), "speed": np.repeat(actions, 2, axis=1)}
        if done.any():
            info.update(
                final_obs=self._obs.copy(),
                _final_obs=done,
                final_info={"length": self._t.copy(), "_length": done.copy()},
                _final_info=done,
            )
            self._obs[done, 0] = self._rng.uniform(-1, 1, done.sum())
            self._obs[done, 1] = 0.0
            self._t[done] = 0
            info["x"] = self._obs[:, 0].copy()  # a done env's top-level info: the new episode
        return self._obs, rewards, terminated, truncated, info


def test_native_batched_env_infos_terminal_obs_and_buffer_copies():
    native = BatchedDrift()
    env = SB3VecEnvAdapter(native)
    env.seed(3)
    obs = env.reset()
    assert native.seeds_received == [3]  # seed() -> [3, 4, 5] is passed as the int 3
    assert [info.keys() for info in env.reset_infos] == [{"x"}] * 3
    done_seen = 0
    for _ in range(12):
        previous = obs.copy()
        new_obs, rewards, dones, infos = env.step(np.full((3, 1), 0.1, np.float32))
        # The env overwrote its buffer in place; what SB3 was handed must not change.
        np.testing.assert_array_equal(obs, previous)
        assert rewards.dtype == np.float32
        for i in range(3):
            if dones[i]:
                done_seen += 1
                length = native.max_steps[i]
                assert infos[i]["length"] == length and infos[i]["TimeLimit.truncated"]
                assert infos[i]["terminal_observation"][1] == length
                assert new_obs[i, 1] == 0 and env.reset_infos[i]["x"] == new_obs[i, 0]
                assert "x" not in infos[i]
            else:
                assert infos[i]["x"] == new_obs[i, 0] and "length" not in infos[i]
                np.testing.assert_array_equal(infos[i]["speed"], np.full(2, 0.1, np.float32))
        obs = new_obs
    assert done_seen == 12 // 4 + 12 // 6


def test_attributes_and_methods_act_on_the_vector_env():
    native = BatchedDrift()
    env = SB3VecEnvAdapter(native)
    assert env.get_attr("gains") == [0.0, 1.0, 2.0]  # a length-N array is per env
    assert env.get_attr("gains", indices=[2, 0]) == [2.0, 0.0]
    assert env.get_attr("max_steps", indices=1) == [6]
    assert env.get_attr("render_mode") == [None] * 3  # anything else is shared
    assert env.env_method("scaled_gains", 2.0, indices=[1]) == [2.0]
    env.set_attr("gains", 9.0, indices=[0])
    np.testing.assert_array_equal(native.gains, [9.0, 1.0, 2.0])
    env.set_attr("label", "arm")
    assert native.label == "arm"
    with pytest.raises(ValueError, match="cannot be set for some envs"):
        env.set_attr("label", "x", indices=[0])
    assert env.has_attr("gains") and not env.has_attr("missing")
    with pytest.raises(AttributeError):
        env.get_attr("missing")


def test_images_need_a_batched_render():
    # Flexarm-v0 renders with numpy alone (Pendulum's renderer would need pygame).
    import flexarm_gym  # noqa: F401

    adapter, _ = make_pair(
        [lambda: gym.make("Flexarm-v0", render_mode="rgb_array", duration=0.1)] * N_ENVS
    )
    adapter.reset()
    images = adapter.get_images()
    assert len(images) == N_ENVS and images[0].ndim == 3
    tiled = adapter.render(mode="rgb_array")
    assert tiled.shape == (2 * images[0].shape[0], 2 * images[0].shape[1], 3)
    adapter.close()

    plain, _ = make_pair()
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        assert plain.get_images() == [None] * N_ENVS
