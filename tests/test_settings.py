"""The env's settings dataclass is the one source of its arguments, docs and attributes."""

import dataclasses
import inspect
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

import flexarm_gym  # noqa: F401
from flexarm_gym import FlexarmModel
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.envs.settings import FlexarmSettings
from flexarm_gym.envs.vector_env import FlexarmVectorEnv

FIELDS = [f.name for f in dataclasses.fields(FlexarmSettings) if f.init]


def test_every_setting_is_documented_in_the_env_docstring_and_signature():
    doc = FlexarmEnv.__doc__
    arguments = doc[doc.index("## Arguments") : doc.index("## Rendering")]
    for name in FIELDS:
        assert f"* ``{name}``" in arguments, name
        assert dataclasses.fields(FlexarmSettings)[FIELDS.index(name)].metadata["doc"]
    for cls in (FlexarmEnv, FlexarmVectorEnv):
        params = inspect.signature(cls).parameters
        for f in dataclasses.fields(FlexarmSettings):
            if f.init:
                assert params[f.name].default == f.default, (cls, f.name)
    assert "{settings}" not in doc


def test_settings_object_and_keywords_build_the_same_env():
    kwargs = {"duration": 0.2, "action_repeat": 3, "torque_limit": (12.0, 8.0), "sim_dt": 5e-4}
    settings = FlexarmSettings(**kwargs)
    a = FlexarmEnv(scenario="paper_case_1", **kwargs)
    b = FlexarmEnv(scenario="paper_case_1", settings=settings)
    c = FlexarmEnv(scenario="paper_case_1", settings=FlexarmSettings(duration=0.2), **kwargs)
    runs = []
    for env in (a, b, c):
        obs, _ = env.reset(seed=3)
        rows = [obs]
        for _ in range(5):
            rows.append(env.step(np.array([0.3, -0.2]))[0])
        runs.append(np.array(rows))
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])
    # The attributes read the settings (one home): the names users read today.
    for name in ("sim_dt", "action_repeat", "duration", "effort_weight", "render_mode"):
        assert getattr(b, name) == getattr(settings, name)
    assert b.torque_limit is settings.torque_limit and b.model is settings.model
    assert b.sensor_noise is settings.measurement.sensor_noise
    assert b.control_period == pytest.approx(1.5e-3)


def test_settings_attributes_are_read_only():
    env = FlexarmEnv()
    with pytest.raises(AttributeError, match="sim_dt"):
        env.sim_dt = 0.01
    with pytest.raises(dataclasses.FrozenInstanceError):
        env.settings.sim_dt = 0.01
    assert env.sim_dt == 0.001


def test_replace_checks_again():
    settings = FlexarmSettings()
    with pytest.raises(ValueError, match="sim_dt"):
        dataclasses.replace(settings, sim_dt=-1.0)
    assert dataclasses.replace(settings, duration=2.0).max_substeps == 2000


@pytest.mark.parametrize("make", ["env", "vector"])
def test_unknown_arguments_are_named(make):
    with pytest.raises(ValueError, match="sim_dtt"):
        if make == "env":
            gym.make("Flexarm-v0", sim_dtt=0.001)
        else:
            gym.make_vec("Flexarm-v0", num_envs=2, sim_dtt=0.001)
    with pytest.raises(ValueError, match="settings"):
        FlexarmEnv(settings="fast")


def test_a_spec_with_a_settings_object_round_trips_through_json():
    model = FlexarmModel.from_beam(payload_mass=0.05)
    settings = FlexarmSettings(model=model, duration=0.1, sensor_noise={"theta_c": 1e-4})
    env = gym.make("Flexarm-v0", settings=settings, effort_weight=0.5)
    text = env.spec.to_json()
    json.loads(text)
    again = gym.make(EnvSpec.from_json(text))
    base, other = env.unwrapped, again.unwrapped
    assert other.effort_weight == 0.5 and other.duration == 0.1
    assert other.model == base.model
    np.testing.assert_array_equal(other.sensor_noise, base.sensor_noise)
    a, _ = env.reset(seed=1)
    b, _ = again.reset(seed=1)
    np.testing.assert_array_equal(a, b)


def test_vector_env_takes_the_same_settings():
    settings = FlexarmSettings(duration=0.1, action_repeat=4)
    envs = gym.make_vec(
        "Flexarm-v0", num_envs=2, settings=settings, vectorization_mode="vector_entry_point"
    )
    assert envs.unwrapped.settings is settings
    single = FlexarmEnv(settings=settings)
    obs, _ = envs.reset(seed=7)
    first, _ = single.reset(seed=7)
    np.testing.assert_array_equal(obs[0], first)
    np.testing.assert_array_equal(envs.get_attr("torque_limit")[0], settings.torque_limit)


@pytest.mark.parametrize("mode", [5, 1.5, b"rgb_array", ["rgb_array"]])
def test_make_names_a_bad_render_mode(mode):
    # gymnasium's make reads the mode before it calls the env (``.endswith`` on an int).
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("Flexarm-v0", render_mode=mode)
    with pytest.raises(ValueError, match="render_mode"):
        gym.make_vec("Flexarm-v0", num_envs=2, render_mode=mode)


def test_make_keeps_gymnasiums_render_wrappers():
    env = gym.make("Flexarm-v0", render_mode="rgb_array_list", duration=0.01)
    env.reset(seed=0)
    env.step(np.zeros(2))
    frames = env.render()
    assert isinstance(frames, list) and frames[0].ndim == 3
