"""Gymnasium conventions: render_fps, the spec's JSON round trip, the spec's step limit."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.wrappers import TimeAwareObservation

import flexarm_gym
from flexarm_gym import ConstantReference, Scenario, ScenarioDistribution, paper_case
from flexarm_gym.agents import PDController, PDResidualAction

gym.register_envs(flexarm_gym)


# ------------------------------------------------------------------ render_fps


@pytest.mark.parametrize(
    ("sim_dt", "action_repeat", "fps"), [(0.001, 2, 500.0), (0.001, 1, 1000.0), (0.002, 5, 100.0)]
)
def test_render_fps_is_one_over_the_step_period(sim_dt, action_repeat, fps):
    env = gym.make("Flexarm-v0", sim_dt=sim_dt, action_repeat=action_repeat)
    assert env.metadata["render_fps"] == pytest.approx(fps)
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(1.0 / env.unwrapped.control_period)
    # The class attribute is not changed by an instance.
    assert flexarm_gym.FlexarmEnv.metadata["render_fps"] == 500.0


@pytest.mark.parametrize(("inner_steps", "fps"), [(10, 50.0), (5, 100.0)])
def test_pd_residual_action_render_fps_is_one_over_the_policy_period(inner_steps, fps):
    env = PDResidualAction(gym.make("Flexarm-v0"), inner_steps=inner_steps)
    assert env.metadata["render_fps"] == pytest.approx(fps)
    assert env.metadata["render_fps"] == pytest.approx(1.0 / env.policy_period)
    assert env.env.metadata["render_fps"] == 500.0  # the wrapped env keeps its own
    assert env.metadata["render_modes"] == ["rgb_array"]


def _frames_and_fps(path):
    """Frame count (decoded one by one) and frame rate of a video file."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    count = sum(1 for _ in reader)
    return count, meta["fps"]


@pytest.mark.parametrize("two_rate", [False, True])
def test_record_video_writes_one_frame_per_step_at_render_fps(tmp_path, two_rate):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    duration = 0.2 if two_rate else 0.05
    env = gym.make(
        "Flexarm-v0", scenario="paper_case_1", duration=duration, render_mode="rgb_array"
    )
    if two_rate:
        env = PDResidualAction(env)
    captured = []

    class CountingRecordVideo(RecordVideo):
        def stop_recording(self):
            captured.append(len(self.recorded_frames))
            super().stop_recording()

    env = CountingRecordVideo(
        env, str(tmp_path / "videos"), episode_trigger=lambda _: True, name_prefix="case"
    )
    pd = PDController(env)
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        action = np.zeros(2) if two_rate else pd.predict(obs)[0]
        obs, _, terminated, truncated, _ = env.step(action)
        steps += 1
        if terminated or truncated:
            break
    env.close()
    fps = 50.0 if two_rate else 500.0
    assert steps == round(duration * fps)  # 10 policy steps, or 25 env steps
    (video,) = (tmp_path / "videos").glob("case-episode-0.mp4")
    frames, written_fps = _frames_and_fps(video)
    # RecordVideo takes a frame at reset and one per step: T * fps + 1 for a T s episode.
    assert captured == [steps + 1]
    assert written_fps == pytest.approx(fps)
    # moviepy 2.x may drop the last frame of an ImageSequenceClip (its duration is a sum of
    # 1/fps that can round below n/fps: moviepy issue 2507): n or n - 1 frames are written.
    assert frames in (steps, steps + 1)


def test_video_script_writes_a_case_video(tmp_path, capsys):
    pytest.importorskip("moviepy")
    from helpers import load_script

    out = tmp_path / "case_studies"
    summary = load_script("record_video").main(
        ["--case", "4", "--duration", "0.3", "--out", str(out)]
    )
    assert summary["path"] == str(out / "case4.mp4")
    assert summary["fps"] == 50.0 and summary["steps"] == 15
    frames, fps = _frames_and_fps(out / "case4.mp4")
    assert fps == pytest.approx(50.0)
    assert frames in (15, 16)  # 16 captured; moviepy may drop the last (see above)
    assert not (out / "case4-episode-0.mp4").exists()
    assert "case4.mp4" in capsys.readouterr().out
    manifest = json.loads((out / "case4.manifest.json").read_text())
    assert manifest["finished"] is True and manifest["files"] == ["case4.mp4"]
    assert sorted(p.name for p in out.iterdir()) == ["case4.manifest.json", "case4.mp4"]


# ------------------------------------------------------------------ spec round trip


def _rollout(env, seed, steps=60):
    """Observations, rewards and scenarios of a PD-driven episode (two resets)."""
    pd = PDController(env)
    out = []
    for episode in range(2):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        out.append(("reset", obs.copy(), info["scenario"], env.unwrapped.scenario))
        for _ in range(steps):
            obs, reward, terminated, truncated, info = env.step(pd.predict(obs)[0])
            out.append((obs.copy(), reward, info["fault_active"].copy(), info["tau_ext"].copy()))
            if terminated or truncated:
                break
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            if isinstance(u, np.ndarray):
                np.testing.assert_array_equal(u, v)
            else:
                assert u == v


# Events early enough to act within the short episodes of the test.
_EARLY = Scenario.from_dict(
    {
        "name": "early",
        "faults": [{"joint": 1, "start": 0.02, "kind": "effectiveness", "effectiveness": 0.3}],
        "contacts": [{"link": 2, "position": 0.5, "start": 0.04, "end": 0.1, "force": [1.0, -2.0]}],
    }
)

SCENARIO_SPECS = {
    "random": "random",
    "distribution": ScenarioDistribution(
        duration=0.15, earliest_onset=0.0, p_fault_free=0.0, bias_range=(0.5, 1.0)
    ),
    "paper_case_3": "paper_case_3",
    "scenario": _EARLY,
    "dict": _EARLY.to_dict(),
    "json": _EARLY.to_json(),
    "none": None,
}


@pytest.mark.parametrize("name", list(SCENARIO_SPECS))
def test_spec_round_trips_through_json(name):
    spec_arg = SCENARIO_SPECS[name]
    env = gym.make("Flexarm-v0", scenario=spec_arg, duration=0.1, initial_state_noise=0.01)
    text = env.spec.to_json()
    assert json.loads(text)["max_episode_steps"] == 50
    spec = EnvSpec.from_json(text)
    remade = gym.make(spec)
    assert remade.spec.to_json() == text  # a second round trip changes nothing
    _assert_same(_rollout(env, seed=7), _rollout(remade, seed=7))
    if name == "distribution":
        assert remade.unwrapped._scenario_source == spec_arg
    if name in ("scenario", "dict", "json"):
        assert remade.unwrapped._scenario_source == _EARLY


@pytest.mark.parametrize("name", ["random", "distribution", "paper_case_3", "scenario", "dict"])
def test_vector_env_spec_round_trips_through_json(name):
    vec = gym.make_vec("Flexarm-v0", num_envs=2, scenario=SCENARIO_SPECS[name], duration=0.1)
    remade = gym.make_vec(EnvSpec.from_json(vec.spec.to_json()))
    assert isinstance(remade, flexarm_gym.FlexarmVectorEnv) and remade.num_envs == 2
    actions = np.array([[0.3, -0.2], [-0.1, 0.4]])
    for first, second in zip(vec.reset(seed=5), remade.reset(seed=5), strict=True):
        if isinstance(first, np.ndarray):
            np.testing.assert_array_equal(first, second)
    for _ in range(60):  # past the 50-step episode end: the autoreset draws again
        a, b = vec.step(actions), remade.step(actions)
        for x, y in zip(a[:4], b[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a[4]["tau_ext"], b[4]["tau_ext"])


def test_spec_round_trip_of_a_reference_object():
    env = gym.make("Flexarm-v0", reference=ConstantReference((0.3, -0.2)), duration=0.05)
    remade = gym.make(EnvSpec.from_json(env.spec.to_json()))
    assert remade.unwrapped.reference == ConstantReference((0.3, -0.2))
    _assert_same(_rollout(env, seed=1), _rollout(remade, seed=1))


def test_scenario_distribution_dict_form():
    dist = ScenarioDistribution(max_faults=1, fault_kinds=("bias",), bias_range=(0.3, 0.4))
    d = dist.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert ScenarioDistribution.from_dict(d) == dist
    assert ScenarioDistribution.from_dict(json.loads(json.dumps(d))) == dist
    assert ScenarioDistribution.is_dict_form(d)
    assert not ScenarioDistribution.is_dict_form({})
    assert not ScenarioDistribution.is_dict_form(paper_case(1).to_dict())
    with pytest.raises(ValueError, match="unknown keys"):
        ScenarioDistribution.from_dict({"max_faults": 1, "nonsense": 2})


def test_scenario_dict_with_mixed_keys_is_rejected_naming_them():
    with pytest.raises(ValueError, match="unknown keys.*max_faults"):
        gym.make("Flexarm-v0", scenario={"name": "x", "max_faults": 1})
    with pytest.raises(ValueError, match="not valid JSON"):
        gym.make("Flexarm-v0", scenario="{not json")


# ------------------------------------------------------------------ max_episode_steps


def test_registered_spec_has_no_step_limit_but_instances_carry_theirs():
    assert gym.spec("Flexarm-v0").max_episode_steps is None
    env = gym.make("Flexarm-v0")
    assert env.spec.max_episode_steps == 15000
    assert env.unwrapped.max_episode_steps == 15000
    # No TimeLimit is added: the env truncates by itself.
    wrapped = env
    while isinstance(wrapped, gym.Wrapper):
        assert not isinstance(wrapped, gym.wrappers.TimeLimit)
        wrapped = wrapped.env
    assert gym.make("Flexarm-v0", duration=60.0).spec.max_episode_steps == 30000
    # A FlexarmEnv made directly has no spec, as any gymnasium env.
    assert flexarm_gym.FlexarmEnv().spec is None


def test_time_aware_observation_on_the_default_env():
    env = TimeAwareObservation(gym.make("Flexarm-v0"))
    assert env.max_timesteps == 15000
    inner = gym.make("Flexarm-v0").observation_space.shape[0]
    assert env.observation_space.shape == (inner + 1,)
    obs, _ = env.reset(seed=0)
    assert obs[-1] == 0
    obs, *_ = env.step(np.zeros(2))
    assert obs[-1] == 1


@pytest.mark.parametrize(
    ("kwargs", "steps"),
    [
        ({"duration": 0.05}, 25),
        ({"duration": 0.051}, 26),  # 51 substeps of 1 ms: the last step is one substep
        ({"duration": 0.1, "sim_dt": 0.002, "action_repeat": 5}, 10),
        ({"duration": 0.03, "action_repeat": 1}, 30),
    ],
)
def test_truncation_step_is_the_spec_limit(kwargs, steps):
    env = TimeAwareObservation(gym.make("Flexarm-v0", **kwargs), normalize_time=True)
    assert env.max_timesteps == steps
    remade = gym.make(EnvSpec.from_json(env.spec.to_json()))
    for e in (env, remade):
        obs, _ = e.reset(seed=0)
        for k in range(1, steps + 1):
            obs, _, terminated, truncated, _ = e.step(np.zeros(2))
            assert not terminated
            assert truncated == (k == steps)
        assert e.unwrapped.time == pytest.approx(kwargs["duration"])
        assert obs[-1] == pytest.approx(1.0)  # the spec's wrappers: remade has it too
