"""Number checks take numbers only: strings and bools are refused, naming the argument."""

import gymnasium as gym
import numpy as np
import pytest

import flexarm_gym  # noqa: F401
from flexarm_gym.validation import (
    nonnegative_int,
    nonnegative_number,
    optional_fraction,
    positive_int,
    positive_number,
    positive_pair,
    real_number,
)
from flexarm_gym.wrappers import ResidualMonitor


@pytest.mark.parametrize("bad", ["0.01", "1", True, False, np.bool_(True), None, [0.01], b"1"])
def test_number_checks_refuse_what_float_would_accept(bad):
    for check in (positive_number, nonnegative_number, real_number):
        with pytest.raises(ValueError, match="my_arg"):
            check("my_arg", bad)


@pytest.mark.parametrize("good", [2, 0.5, np.float32(0.5), np.int64(3), np.array(0.25)])
def test_number_checks_take_numbers(good):
    assert positive_number("x", good) == pytest.approx(float(good))


@pytest.mark.parametrize("bad", ["3", True, np.bool_(True), 2.0, 1.5, None, [1], -1])
def test_int_checks_take_ints_only(bad):
    for check in (positive_int, nonnegative_int):
        with pytest.raises(ValueError, match="my_count"):
            check("my_count", bad)


def test_int_checks_bounds_and_types():
    assert positive_int("n", np.int64(3)) == 3 and type(positive_int("n", np.int64(3))) is int
    assert nonnegative_int("n", 0) == 0
    with pytest.raises(ValueError, match="n must be a positive int, got 0"):
        positive_int("n", 0)
    with pytest.raises(ValueError, match="n must be an int >= 0, got -1"):
        nonnegative_int("n", -1)


def test_optional_fraction():
    assert optional_fraction("model_error", None, 1 / 3) is None
    assert optional_fraction("model_error", 0, 1 / 3) is None  # nothing to apply
    assert optional_fraction("model_error", np.float32(0.25), 1 / 3) == pytest.approx(0.25)
    for bad in (-0.01, 1 / 3, 0.5, np.nan, np.inf, "0.05", True, [0.05]):
        with pytest.raises(
            ValueError, match=r"model_error must be None or a number in \[0, 0.3333\)"
        ):
            optional_fraction("model_error", bad, 1 / 3)


def test_positive_pair():
    np.testing.assert_array_equal(positive_pair("thresholds", 0.1), [0.1, 0.1])
    np.testing.assert_array_equal(positive_pair("thresholds", (0.1, np.float32(0.5))), [0.1, 0.5])
    for bad in (0.0, -1.0, [0.1, -1.0], [0.1, 0.0], [0.1], [0.1, 0.2, 0.3], [0.1, np.inf],
                np.nan, "0.1", ["0.1", "0.2"], True, [True, 0.1], None):  # fmt: skip
        with pytest.raises(ValueError, match="thresholds must be one or two positive finite"):
            positive_pair("thresholds", bad)


@pytest.mark.parametrize(
    ("argument", "bad"),
    [
        ("sim_dt", "0.01"),
        ("sim_dt", True),
        ("duration", "30"),
        ("tracking_weight", "1"),
        ("effort_weight", True),
        ("termination_penalty", "100"),
        ("initial_state_noise", False),
        ("max_tracking_error", "1.0"),
        ("render_deflection_gain", "3"),
    ],
)
def test_env_refuses_strings_and_bools(argument, bad):
    with pytest.raises(ValueError, match=argument):
        gym.make("Flexarm-v0", **{argument: bad})


@pytest.mark.parametrize(
    ("spec", "key"),
    [
        ({"sensor_noise": {"theta_c": "1e-3"}}, "sensor_noise"),
        ({"quantization": {"y_tip": True}}, "quantization"),
        ({"model_error": "0.05"}, "model_error"),
        ({"model_error": {"J1t": True}}, "model_error"),
    ],
)
def test_measurement_specs_refuse_strings_and_bools(spec, key):
    with pytest.raises(ValueError, match=key):
        gym.make("Flexarm-v0", **spec)


@pytest.mark.parametrize(("argument", "bad"), [("gain", "100"), ("gain", True), ("blanking", "1")])
def test_monitor_refuses_strings_and_bools(argument, bad):
    with pytest.raises(ValueError, match=argument):
        ResidualMonitor(gym.make("Flexarm-v0"), **{argument: bad})


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"rho": "2.6"}, "rho"),
        ({"EI": True}, "EI"),
        ({"exact_kinetic_energy": "no"}, "exact_kinetic_energy"),
        ({"exact_kinetic_energy": 1}, "exact_kinetic_energy"),
        ({"l1": "0.3"}, "l1"),
        ({"zeta": ("0.07", "0.03")}, "zeta"),
    ],
)
def test_model_from_beam_refuses_strings_and_bools(kwargs, name):
    from flexarm_gym import FlexarmModel

    with pytest.raises(ValueError, match=name):
        FlexarmModel.from_beam(**kwargs)


def test_model_refuses_string_constants():
    from flexarm_gym import FlexarmModel

    with pytest.raises(ValueError, match="J1t"):
        FlexarmModel(J1t="0.447")
    with pytest.raises(ValueError, match="omega"):
        FlexarmModel(omega=(True, 2.0))


@pytest.mark.parametrize(
    "bad", [["0.5", "0.5"], [True, False], {}, [[1.0], [2.0, 3.0]], [np.nan, 0.0], "ab"]
)
def test_real_array_refuses_non_numbers(bad):
    from flexarm_gym.validation import real_array

    with pytest.raises(ValueError, match="thing"):
        real_array("thing", bad, (2,))


def test_real_array_takes_numbers():
    from flexarm_gym.validation import real_array

    assert real_array("x", [1, 2.5], (2,)).tolist() == [1.0, 2.5]
    assert real_array("x", np.float32([0.5, -1])).dtype == np.float64


@pytest.mark.parametrize(
    ("argument", "bad"),
    [
        ("min_contact_position", 0.0),
        ("min_contact_position", "0.1"),
        ("contact_misfit_ratio", True),
        ("contact_grid_step", 1e-10),
    ],
)
def test_isolator_arguments(argument, bad):
    with pytest.raises(ValueError, match=argument):
        ResidualMonitor(gym.make("Flexarm-v0"), **{argument: bad})


def test_deeply_nested_scenario_json_is_refused_clearly():
    from flexarm_gym import Scenario

    deep = '{"faults": ' + "[" * 100_000 + "]" * 100_000 + "}"
    with pytest.raises(ValueError, match="nested too deeply"):
        gym.make("Flexarm-v0", scenario=deep)
    with pytest.raises(ValueError, match="nested too deeply"):
        Scenario.from_json(deep)


@pytest.mark.parametrize(
    "name", ["paper_case_01", "paper_case_1.0", "paper_case_\u00b9", "paper_case_"]
)
def test_paper_case_names_are_exact(name):
    with pytest.raises(ValueError, match="paper_case"):
        gym.make("Flexarm-v0", scenario=name)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"torque_limit": ("15", "10")}, "torque_limit"),
        ({"torque_limit": ""}, "torque_limit"),
        ({"torque_limit": (True, 1.0)}, "torque_limit"),
        ({"sim_dt": 100.0}, "sim_dt"),
        ({"sim_dt": 0.05}, "sim_dt"),
        ({"duration": 1e-6}, "duration"),
        ({"duration": 1e300}, "duration"),
        ({"action_repeat": 10**9}, "action_repeat"),
        ({"quantization": {"theta_c": 1e-320}}, "quantization"),
    ],
)
def test_env_arguments_out_of_physical_range(kwargs, argument):
    with pytest.raises(ValueError, match=argument):
        gym.make("Flexarm-v0", **kwargs)
    with pytest.raises(ValueError, match=argument):
        gym.make_vec("Flexarm-v0", num_envs=2, **kwargs)


@pytest.mark.parametrize(
    "action",
    [
        ["0.5", "0.5"], [True, False], {}, "ab", [[0.1], [0.2, 0.3]], None, [0.1, np.nan],
        # Arrays (what agents pass) take the step's short check: it still refuses these.
        np.array([0.1, np.nan]), np.array([np.inf, 0.0], dtype=np.float32),
        np.array([0.1, 0.2, 0.3]), np.array([True, False]), np.array(["0.5", "0.5"]),
    ],
)  # fmt: skip
def test_bad_actions_are_refused_and_change_nothing(action):
    from flexarm_gym.agents import PDResidualAction

    for env in (gym.make("Flexarm-v0"), PDResidualAction(gym.make("Flexarm-v0"))):
        env.reset(seed=0)
        base = env.unwrapped
        before = (base.time, base.q, base.qd)
        with pytest.raises(ValueError, match="action"):
            env.step(action)
        assert base.time == before[0]
        assert np.array_equal(base.q, before[1]) and np.array_equal(base.qd, before[2])


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"state": {}}, "state"),
        ({"state": ["0"] * 8}, "state"),
        ("abc", "options"),
        ([1], "options"),
    ],
)
def test_bad_reset_options_are_refused_and_change_nothing(options, needle):
    env = gym.make("Flexarm-v0", scenario="paper_case_1")
    env.reset(seed=0)
    env.step(np.array([0.2, 0.1]))
    base = env.unwrapped
    before = (base.time, base.q)
    with pytest.raises(ValueError, match=needle):
        env.reset(seed=1, options=options)
    assert base.time == before[0] and np.array_equal(base.q, before[1])


def test_scenario_distribution_longer_than_the_arm_is_refused_up_front():
    from flexarm_gym import ScenarioDistribution

    longer = ScenarioDistribution(link_lengths=(0.3, 5.0))
    with pytest.raises(ValueError, match="link_lengths"):
        gym.make("Flexarm-v0", scenario=longer)
    env = gym.make("Flexarm-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="link_lengths"):
        env.reset(seed=1, options={"scenario": longer})


def test_vector_env_refuses_batches_that_exhaust_memory():
    with pytest.raises(ValueError, match="num_envs=1000000000"):
        gym.make_vec("Flexarm-v0", num_envs=10**9)
    with pytest.raises(ValueError, match="action_repeat"):
        gym.make_vec("Flexarm-v0", num_envs=4096, action_repeat=100_000)
