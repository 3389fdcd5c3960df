"""Property-based tests: every input is accepted and runs finitely, or refused clearly.

For scenario dicts, env arguments, monitor arguments, actions and reset options drawn by
hypothesis (valid values, values just outside their range, and values of the wrong type),
the project either accepts the input, and then a short episode stays finite, or refuses it
with a ValueError or TypeError whose message names the argument; a refused step changes
nothing. The fast profile (CI) draws 100-300 examples per property, 1,000 in all, in seconds;
the slow one, ``HYPOTHESIS_PROFILE=slow pytest tests/test_properties.py``, 25,000 in all.
"""

import dataclasses
import math
import os

import gymnasium as gym
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import flexarm_gym  # noqa: F401
from flexarm_gym import Scenario
from flexarm_gym.envs.settings import FlexarmSettings
from flexarm_gym.wrappers import ResidualMonitor

settings.register_profile(
    "fast", max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "slow", max_examples=2500, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "fast"))

#: Anything a user might pass by mistake, for any argument.
ANYTHING = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**12), max_value=10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-10, max_value=10),
    st.text(max_size=6),
    st.sampled_from(["0.01", "1", "true", "nan", "full_state", "random", "{}", "[]"]),
    st.lists(st.floats(-5, 5), max_size=3),
    st.dictionaries(
        st.sampled_from(["theta_c", "y_tip", "J1t", "x"]), st.floats(-1, 1), max_size=2
    ),
)

CLEAR = (ValueError, TypeError)


def refused_clearly(error: BaseException, name: str) -> bool:
    return isinstance(error, CLEAR) and name.lower() in str(error).lower()


def run_briefly(env: gym.Env, steps: int = 3, seed: int = 0) -> None:
    obs, info = env.reset(seed=seed)
    assert np.all(np.isfinite(obs))
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if terminated or truncated:
            break


# ---------------------------------------------------------------------------- env arguments

#: Valid values of the env's arguments that have a range; every other setting is drawn at its
#: default. Each argument is drawn from these and from ANYTHING.
VALID_ENV_VALUES = {
    "sim_dt": st.floats(1e-5, 0.005),
    "action_repeat": st.integers(1, 20),
    "duration": st.floats(0.01, 60.0),
    "torque_limit": st.tuples(st.floats(0.1, 20), st.floats(0.1, 20)),
    "observation_mode": st.sampled_from(["full_state", "outputs"]),
    "sensor_noise": st.fixed_dictionaries(
        {"theta_c": st.floats(0, 0.01)}, optional={"y_tip": st.floats(0, 0.01)}
    ),
    "quantization": st.fixed_dictionaries({"theta_c": st.floats(0, 1e-2)}),
    "model_error": st.floats(0, 0.3),
    "tracking_weight": st.floats(0, 10),
    "effort_weight": st.floats(0, 10),
    "termination_penalty": st.floats(0, 1000),
    "initial_state_noise": st.floats(0, 0.1),
    "max_tracking_error": st.floats(0.01, 10),
    "render_mode": st.sampled_from([None, "rgb_array"]),
    "render_deflection_gain": st.floats(0.1, 100),
    "plant_modes": st.integers(2, 6),
    "scenario": st.sampled_from(
        ["random", "none", "paper_case_1", "paper_case_4", "paper_case_01"]
    ),
}

#: Every argument of the env: the scenario and the fields of its settings (one source, so an
#: argument added there is drawn here too).
ENV_ARGUMENTS = {
    "scenario": st.one_of(VALID_ENV_VALUES["scenario"], ANYTHING),
    **{
        f.name: st.one_of(VALID_ENV_VALUES.get(f.name, st.just(f.default)), ANYTHING)
        for f in dataclasses.fields(FlexarmSettings)
        if f.init
    },
}


def test_the_drawn_arguments_are_the_envs():
    assert set(VALID_ENV_VALUES) <= set(ENV_ARGUMENTS), set(VALID_ENV_VALUES) - set(ENV_ARGUMENTS)


@given(name=st.sampled_from(sorted(ENV_ARGUMENTS)), data=st.data())
@settings(max_examples=settings().max_examples * 3)
def test_env_arguments_run_finitely_or_are_refused(name, data):
    value = data.draw(ENV_ARGUMENTS[name], label=name)
    try:
        env = (
            gym.make("Flexarm-v0", duration=0.05, **{name: value})
            if name != "duration"
            else (gym.make("Flexarm-v0", duration=value))
        )
    except Exception as error:  # noqa: BLE001 - the property is about which errors
        assert refused_clearly(error, name), f"{name}={value!r}: unclear {error!r}"
        return
    run_briefly(env)


# ---------------------------------------------------------------------------- monitor arguments

MONITOR_ARGUMENTS = {
    "gain": st.one_of(st.floats(0.1, 500), ANYTHING),
    "threshold": st.one_of(
        st.floats(1e-4, 1.0), st.tuples(st.floats(1e-4, 1), st.floats(1e-4, 1)), ANYTHING
    ),
    "observation": st.one_of(st.sampled_from([None, "residual", "residual_full"]), ANYTHING),
    "blanking": st.one_of(st.floats(0, 0.05), ANYTHING),
    "uncertainty": st.one_of(st.floats(0, 0.2), ANYTHING),
    "uncertainty_scale": st.one_of(st.floats(0, 5), ANYTHING),
    "state_source": st.one_of(st.sampled_from(["measured", "observer"]), ANYTHING),
    "contact_grid_step": st.one_of(st.floats(1e-3, 0.05), ANYTHING),
    "min_contact_position": st.one_of(st.floats(0, 0.3), ANYTHING),
    "contact_misfit_ratio": st.one_of(st.floats(0.01, 1), ANYTHING),
    "sensor_threshold": st.one_of(st.floats(1e-4, 1.0), ANYTHING),
    "identification": st.one_of(
        st.booleans(),
        st.fixed_dictionaries(
            {},
            optional={
                "memory": st.one_of(st.floats(0.01, 5), ANYTHING),
                "effectiveness_tolerance": st.one_of(st.floats(0.001, 0.6), ANYTHING),
                "bias_tolerance": st.one_of(st.none(), st.floats(1e-4, 1), ANYTHING),
                "min_confidence": st.one_of(st.floats(0, 1), ANYTHING),
                "initial_covariance": st.one_of(st.floats(1, 1e8), ANYTHING),
                "drift": st.one_of(st.booleans(), ANYTHING),
            },
        ),
        ANYTHING,
    ),
}


@given(name=st.sampled_from(sorted(MONITOR_ARGUMENTS)), data=st.data())
@settings(max_examples=settings().max_examples * 2)
def test_monitor_arguments_run_finitely_or_are_refused(name, data):
    value = data.draw(MONITOR_ARGUMENTS[name], label=name)
    base = gym.make("Flexarm-v0", scenario="paper_case_1", duration=0.05)
    try:
        env = ResidualMonitor(base, **{name: value})
    except Exception as error:  # noqa: BLE001
        assert refused_clearly(error, name), f"{name}={value!r}: unclear {error!r}"
        return
    run_briefly(env)


# ---------------------------------------------------------------------------- scenarios

FAULT = st.fixed_dictionaries(
    {
        "joint": st.one_of(st.sampled_from([1, 2]), ANYTHING),
        "start": st.one_of(st.floats(0, 0.05), ANYTHING),
    },
    optional={
        "kind": st.one_of(
            st.sampled_from(
                ["effectiveness", "bias", "stuck", "total_loss", "drift", "intermittent"]
            ),
            ANYTHING,
        ),
        "effectiveness": st.one_of(st.floats(0, 1), ANYTHING),
        "bias": st.one_of(st.floats(-2, 2), ANYTHING),
        "end": st.one_of(st.floats(0, 0.1), ANYTHING),
        "period": st.one_of(st.floats(0.001, 0.1), ANYTHING),
    },
)
CONTACT = st.fixed_dictionaries(
    {
        "link": st.one_of(st.sampled_from([1, 2]), ANYTHING),
        "position": st.one_of(st.floats(0, 0.7), ANYTHING),
        "start": st.one_of(st.floats(0, 0.05), ANYTHING),
        "end": st.one_of(st.floats(0.0, 0.1), ANYTHING),
        "force": st.one_of(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), ANYTHING),
    },
    optional={"profile": st.one_of(st.sampled_from(["constant", "ramp", "half_sine"]), ANYTHING)},
)
SENSOR_FAULT = st.fixed_dictionaries(
    {
        "sensor": st.one_of(
            st.sampled_from(["theta_1", "theta_2", "theta_1_rate", "theta_2_rate", "y_tip"]),
            ANYTHING,
        ),
        "start": st.one_of(st.floats(0, 0.05), ANYTHING),
    },
    optional={
        "kind": st.one_of(
            st.sampled_from(["bias", "drift", "freeze", "dropout", "noise_burst"]), ANYTHING
        ),
        "end": st.one_of(st.floats(0, 0.1), ANYTHING),
        "bias": st.one_of(st.floats(-0.1, 0.1), ANYTHING),
        "rate": st.one_of(st.floats(-1, 1), ANYTHING),
        "std": st.one_of(st.floats(0, 0.1), ANYTHING),
        "dropout_rate": st.one_of(st.floats(0, 1), ANYTHING),
        "seed": st.one_of(st.integers(0, 2**40), ANYTHING),
    },
)
SCENARIO = st.fixed_dictionaries(
    {},
    optional={
        "sensor_faults": st.one_of(st.lists(SENSOR_FAULT, max_size=2), ANYTHING),
        "faults": st.one_of(st.lists(FAULT, max_size=3), ANYTHING),
        "contacts": st.one_of(st.lists(CONTACT, max_size=2), ANYTHING),
        "name": st.one_of(st.text(max_size=8), ANYTHING),
    },
)


@given(SCENARIO)
@settings(max_examples=settings().max_examples * 3)
def test_scenario_dicts_run_finitely_or_are_refused(d):
    try:
        scenario = Scenario.from_dict(d)
    except Exception as error:  # noqa: BLE001
        assert isinstance(error, CLEAR) and "Scenario" in str(error), f"{d!r}: unclear {error!r}"
        return
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    run_briefly(gym.make("Flexarm-v0", scenario=scenario, duration=0.06), steps=30)
    # The same scenario, monitored (sensor check, identification) in the single and vector env.
    monitor = {"identification": True}
    run_briefly(
        ResidualMonitor(gym.make("Flexarm-v0", scenario=scenario, duration=0.06), **monitor),
        steps=30,
    )
    envs = gym.make_vec("Flexarm-v0", num_envs=2, scenario=scenario, duration=0.06, monitor=monitor)
    envs.reset(seed=0)
    for _ in range(30):
        obs, reward, *_ = envs.step(envs.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))


# ---------------------------------------------------------------------------- actions, options

ACTION = st.one_of(
    st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats()),
    st.lists(st.floats(-1, 1), max_size=4),
    ANYTHING,
    st.tuples(st.sampled_from(["0.5", "1"]), st.sampled_from(["0.5", "x"])),
    st.tuples(st.booleans(), st.booleans()),
)


@given(actions=st.lists(ACTION, min_size=1, max_size=6), monitored=st.booleans())
def test_actions_step_finitely_or_are_refused_without_effect(actions, monitored):
    env = gym.make("Flexarm-v0", scenario="paper_case_1", duration=0.05)
    if monitored:
        env = ResidualMonitor(env)
    env.reset(seed=0)
    base = env.unwrapped
    for action in actions:
        before = (base.time, base.q, base.qd)
        try:
            obs, reward, terminated, truncated, _ = env.step(action)
        except Exception as error:  # noqa: BLE001
            assert refused_clearly(error, "action"), f"{action!r}: unclear {error!r}"
            after = (base.time, base.q, base.qd)
            assert before[0] == after[0]
            assert np.array_equal(before[1], after[1]) and np.array_equal(before[2], after[2])
            continue
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if terminated or truncated:
            env.reset(seed=0)


RESET_OPTIONS = st.one_of(
    st.none(),
    st.fixed_dictionaries(
        {"scenario": st.one_of(st.sampled_from(["random", "paper_case_2"]), ANYTHING)}
    ),
    st.fixed_dictionaries(
        {"state": st.one_of(st.lists(st.floats(-1, 1), min_size=8, max_size=8), ANYTHING)}
    ),
    st.dictionaries(st.text(max_size=5), ANYTHING, max_size=2),
)


@given(options=RESET_OPTIONS)
def test_reset_options_run_finitely_or_are_refused_without_effect(options):
    env = gym.make("Flexarm-v0", scenario="paper_case_1", duration=0.05)
    env.reset(seed=0)
    env.step(np.array([0.3, -0.2], dtype=np.float32))
    base = env.unwrapped
    before = (base.time, base.q, base.scenario)
    try:
        obs, _ = env.reset(seed=1, options=options)
    except Exception as error:  # noqa: BLE001
        keys = [str(k) for k in (options or {})]
        text = str(error).lower()
        assert isinstance(error, CLEAR) and (
            any(k.lower() in text for k in keys) or "option" in text
        ), f"{options!r}: unclear {error!r}"
        assert base.time == before[0] and np.array_equal(base.q, before[1])
        assert base.scenario is before[2]
        return
    assert np.all(np.isfinite(obs))
