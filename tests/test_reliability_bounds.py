"""Issue 26's bounds: every returned number finite, every size bounded, a clear error else.

Arguments beyond a physically motivated bound are refused at construction with a ValueError
naming the value; at the bound itself the episode ends (terminated) with finite numbers.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from flexarm_gym import (
    Contact,
    FlexarmEnv,
    FlexarmModel,
    FlexarmVectorEnv,
    Scenario,
    ScenarioDistribution,
    SensorFault,
)
from flexarm_gym.envs.settings import MAX_REWARD_WEIGHT, MAX_TORQUE
from flexarm_gym.scenario.contacts import MAX_CONTACT_FORCE
from flexarm_gym.scenario.distribution import MAX_DURATION, MAX_EVENTS
from flexarm_gym.wrappers import ResidualMonitor

# Keys that are not finite by design: +inf until a detection, inf thresholds in the
# blanking window, None (NaN as a float) where no contact is located.
NOT_FINITE_BY_DESIGN = ("detection_time", "threshold", "contact_estimate")


def non_finite(info: dict, obs: np.ndarray, reward) -> list[str]:
    """The names of the returned numbers that are NaN or infinite."""
    bad = [] if np.all(np.isfinite(obs)) else ["obs"]
    bad += [] if np.all(np.isfinite(reward)) else ["reward"]
    for key, value in info.items():
        if any(skip in key for skip in NOT_FINITE_BY_DESIGN) or key.startswith("_"):
            continue
        for sub, entry in value.items() if isinstance(value, dict) else [("", value)]:
            try:
                arr = np.asarray(entry, dtype=float)
            except (TypeError, ValueError):
                continue  # strings (isolation, diagnosis labels)
            if not np.all(np.isfinite(arr)):
                bad.append(f"{key}{'.' if sub else ''}{sub}")
    return bad


# ----------------------------------------------------------------- issue item 3: noise burst

# The repro: a noise burst of std 431 rad on the theta_2 encoder, seed 2, from
# 0.9 s: at step 451 (the first step of the burst) the observer-fed monitor's residual was
# inf while observer_diverged stayed False.
BURST = Scenario(
    sensor_faults=(SensorFault("theta_2", 0.9, "noise_burst", std=431.0, seed=2),), name="burst"
)
OBSERVER_MONITOR = {"state_source": "observer", "identification": True}


def test_an_extreme_noise_burst_ends_the_single_envs_episode_with_finite_numbers():
    env = ResidualMonitor(FlexarmEnv(scenario=BURST, duration=1.0), **OBSERVER_MONITOR)
    env.reset(seed=2)
    for step in range(1, 500):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        assert non_finite(info, obs, reward) == [], step
        if terminated or truncated:
            break
    assert step == 451 and terminated and info["observer_diverged"] is True


def test_an_extreme_noise_burst_ends_the_vector_envs_episode_and_not_the_others():
    envs = FlexarmVectorEnv(
        num_envs=2, scenario=[BURST, Scenario()], duration=1.0, monitor=OBSERVER_MONITOR
    )
    envs.reset(seed=[2, 3])
    for step in range(1, 500):
        obs, rewards, terminated, truncated, info = envs.step(np.zeros((2, 2)))
        assert non_finite(info, obs, rewards) == [], step
        if terminated[0]:
            break
    assert step == 451 and info["observer_diverged"].tolist() == [True, False]
    assert not terminated[1]
    envs.close()


# ------------------------------------------------- issue item 6: bounds that keep numbers finite


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"torque_limit": (1e308, 1e308)}, "torque_limit"),
        ({"torque_limit": (MAX_TORQUE * 1.01, 1.0)}, "torque_limit"),
        ({"effort_weight": 1e308}, "effort_weight"),
        ({"tracking_weight": 1e31}, "tracking_weight"),
        ({"termination_penalty": 1e308}, "termination_penalty"),
        ({"initial_state_noise": 1e308}, "initial_state_noise"),
        ({"render_deflection_gain": 1e308}, "render_deflection_gain"),
    ],
)
def test_arguments_beyond_their_bound_are_refused_by_name(kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make("Flexarm-v0", **kwargs)
    with pytest.raises(ValueError, match=name):
        gym.make_vec("Flexarm-v0", num_envs=2, **kwargs)


def test_a_beam_of_absurd_density_is_refused_by_name():
    with pytest.raises(ValueError, match="not finite"):
        FlexarmModel.from_beam(rho=1e308)


def test_a_contact_beyond_the_force_bound_is_refused_by_name():
    with pytest.raises(ValueError, match="Contact.force"):
        Contact(link=2, position=0.7, start=0.0, end=1.0, force=(0.0, 1e308))
    with pytest.raises(ValueError, match="force_range"):
        ScenarioDistribution(force_range=(1.0, 1e308))


@pytest.mark.parametrize("action_repeat", [1, 20])
def test_at_the_bounds_the_episode_ends_terminated_with_finite_numbers(action_repeat):
    # The largest torques, the largest push on the tip and the largest reward weights at
    # once: the arm runs away within a step; the engine ends the episode before overflow.
    push = Contact(link=2, position=0.7, start=0.0, end=1.0, force=(0.0, MAX_CONTACT_FORCE))
    kwargs = {
        "scenario": Scenario(contacts=(push,)),
        "torque_limit": (MAX_TORQUE, MAX_TORQUE),
        "tracking_weight": MAX_REWARD_WEIGHT,
        "effort_weight": MAX_REWARD_WEIGHT,
        "termination_penalty": MAX_REWARD_WEIGHT,
        "action_repeat": action_repeat,
        "sim_dt": 0.005,  # a long substep: the RK4 stages grow the most
    }
    env = FlexarmEnv(**kwargs)
    env.reset(seed=0)
    obs, reward, terminated, _, info = env.step(np.ones(2))
    assert terminated and non_finite(info, obs, reward) == []
    # float32 too (SB3's buffers).
    assert np.isfinite(np.float32(reward))
    envs = FlexarmVectorEnv(num_envs=2, **kwargs)
    envs.reset(seed=0)
    obs, rewards, terminated, _, info = envs.step(np.ones((2, 2)))
    assert terminated.all() and non_finite(info, obs, rewards) == []
    envs.close()


# ---------------------------------------------------- issue item 7: distribution sizes bounded


def test_a_distribution_longer_than_the_longest_episode_is_refused():
    with pytest.raises(ValueError, match="duration"):
        ScenarioDistribution(duration=1e308)
    # At the bound, every draw is a valid scenario an env resets to.
    longest = ScenarioDistribution(duration=MAX_DURATION, p_fault_free=0.0)
    for scenario in longest.sample_many(50, 0):
        assert all(f.end is None or f.end > f.start for f in scenario.faults)
    env = FlexarmEnv(scenario=longest, duration=0.01)
    for seed in range(5):
        env.reset(seed=seed)


def test_sample_many_refuses_a_list_that_would_exhaust_memory_at_once():
    with pytest.raises(ValueError, match=r"sample_many n=100000000 .* GiB"):
        ScenarioDistribution().sample_many(10**8, 0)
    with pytest.raises(ValueError, match="sample_many n"):
        ScenarioDistribution().sample_many(True, 0)
    assert len(ScenarioDistribution().sample_many(3, 0)) == 3


@pytest.mark.parametrize("name", ["max_faults", "max_contacts", "max_sensor_faults"])
def test_event_counts_are_bounded(name):
    with pytest.raises(ValueError, match=name):
        ScenarioDistribution(**{name: 10**9})
    assert getattr(ScenarioDistribution(**{name: MAX_EVENTS}), name) == MAX_EVENTS


# --------------------------------------------------------- monitor arguments of absurd size


@pytest.mark.parametrize("name", ["uncertainty_scale", "blanking", "sensor_threshold"])
def test_monitor_arguments_beyond_their_bound_are_refused(name):
    with pytest.raises(ValueError, match=name):
        ResidualMonitor(gym.make("Flexarm-v0"), **{name: 1e308})
    with pytest.raises(ValueError, match=name):
        gym.make_vec("Flexarm-v0", num_envs=2, monitor={name: 1e308})


# -------------------------------- a property test over the public constructors (not the env's)

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from flexarm_gym import ActuatorFault  # noqa: E402
from flexarm_gym.agents import PDController, PDResidualAction  # noqa: E402
from flexarm_gym.monitor.observer import FlexarmEKF  # noqa: E402
from flexarm_gym.wrappers import StateObserver  # noqa: E402

#: What a user might pass by mistake, extreme sizes included.
MISTAKES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e-308, 0.0, 0.5, 2.0]),
    st.text(max_size=4),
    st.sampled_from(["0.01", b"1", [0.1, 0.2], (1.0, True), [], {}, {"x": 1}]),
)


def _env() -> gym.Env:
    return FlexarmEnv(duration=0.02)


#: (constructor, its required arguments, the arguments drawn).
CONSTRUCTORS = {
    "FlexarmModel": (FlexarmModel, {}, ["l1", "l2", "J1t", "J2t", "h3", "h", "omega", "zeta"]),
    "from_beam": (
        FlexarmModel.from_beam, {}, ["rho", "EI", "hub_inertia", "payload_mass", "l1", "l2"],
    ),
    "ScenarioDistribution": (
        ScenarioDistribution, {},
        ["duration", "max_faults", "force_range", "bias_range", "p_fault_free", "earliest_onset"],
    ),
    "ActuatorFault": (
        ActuatorFault, {"joint": 1, "start": 0.0},
        ["start", "end", "effectiveness", "bias", "period", "duty"],
    ),
    "SensorFault": (
        SensorFault, {"sensor": "theta_1", "start": 0.0, "bias": 0.01}, ["start", "end", "bias"],
    ),
    "Contact": (
        Contact, {"link": 2, "position": 0.5, "start": 0.0, "end": 1.0, "force": (0.0, 1.0)},
        ["position", "start", "end", "force"],
    ),
    "FlexarmEKF": (
        FlexarmEKF, {"model": FlexarmModel()},
        ["dt", "process_noise", "measurement_noise", "jacobian_step"],
    ),
    "PDController": (lambda **kw: PDController(_env(), **kw), {}, ["kp", "kd"]),
    "PDResidualAction": (
        lambda **kw: PDResidualAction(_env(), **kw), {},
        ["inner_steps", "correction_limit", "kp", "kd", "compensation"],
    ),
    "StateObserver": (
        lambda **kw: StateObserver(_env(), **kw), {}, ["process_noise", "measurement_noise"],
    ),
}  # fmt: skip


@given(data=st.data())
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_public_constructors_take_their_arguments_or_refuse_them_by_name(data):
    name = data.draw(st.sampled_from(sorted(CONSTRUCTORS)), label="constructor")
    make, required, drawn = CONSTRUCTORS[name]
    argument = data.draw(st.sampled_from(drawn), label="argument")
    value = data.draw(MISTAKES, label="value")
    try:
        built = make(**{**required, argument: value})
    except ValueError as error:
        assert argument.split("_")[0].lower() in str(error).lower(), (name, argument, error)
        return
    # Accepted: what it makes is usable with finite numbers.
    if isinstance(built, ScenarioDistribution):
        for scenario in built.sample_many(3, 0):
            assert isinstance(scenario, Scenario)
    elif isinstance(built, FlexarmModel):
        assert np.all(np.isfinite(built.mass_matrix(np.zeros(built.nq))))
    elif isinstance(built, gym.Env):
        obs, _ = built.reset(seed=0)
        obs, reward, *_ = built.step(np.zeros(2))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
