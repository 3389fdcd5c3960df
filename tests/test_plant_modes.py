"""A plant with more modes than the nominal model (``plant_modes``), in both envs, each
property against an independent computation."""

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from helpers import step_in_lockstep
from scipy.integrate import solve_ivp

import flexarm_gym  # noqa: F401
from flexarm_gym import FlexarmModel
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.envs.settings import FlexarmSettings
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.numpy_reference.integrators import state_derivative
from flexarm_gym.scenario import ActuatorFault, Contact, Scenario, SensorFault
from flexarm_gym.wrappers import ResidualMonitor

# An actuator fault, a contact on the forearm and a tip-sensor fault, all inside 0.2 s.
EVENTS = Scenario(
    faults=(ActuatorFault(joint=1, start=0.03, effectiveness=0.5),),
    contacts=(Contact(link=2, position=0.5, start=0.05, end=0.15, force=(1.0, -0.5)),),
    sensor_faults=(SensorFault(sensor="y_tip", start=0.08, kind="bias", bias=0.01),),
    name="events",
)


def tip_row(model):
    """d y_tip / d delta of eq. (8), from the model's constants: phi_i(l2) / l2 - phi_i'(0)."""
    return np.array(model.phil) / model.l2 - np.array(model.phi0p)


def test_with_modes_is_the_beam_model_with_more_modes():
    # A beam model given more modes is the beam model built with them: its constants, the
    # mode shapes along the forearm and the mass matrix (from_beam solves it afresh).
    two, four = FlexarmModel.from_beam(n_modes=2), FlexarmModel.from_beam(n_modes=4)
    grown = two.with_modes(4)
    for name in ("J1t", "J2t", "h3", "h", "omega", "zeta", "phi0p", "phil"):
        np.testing.assert_allclose(getattr(grown, name), getattr(four, name), rtol=1e-12)
    s = np.linspace(0.0, two.l2, 9)
    np.testing.assert_allclose(grown.mode_shapes(s), four.mode_shapes(s), rtol=0, atol=1e-12)
    assert two.with_modes(2) is two
    # The published preset keeps its own constants for its two modes: it is the truncation.
    published = FlexarmModel()
    plant = published.with_modes(4)
    for name in ("h", "omega", "zeta", "phi0p", "phil"):
        assert getattr(plant, name)[:2] == getattr(published, name)
    assert (plant.J1t, plant.J2t, plant.h3) == (published.J1t, published.J2t, published.h3)
    np.testing.assert_array_equal(plant.mode_shapes(s)[:, :2], published.mode_shapes(s))
    assert plant.omega[2] > plant.omega[1] and plant.zeta[2:] == (0.03, 0.03)


def free_response(dt, duration, q0):
    """The env's free motion (zero torque, no scenario) of the 4-mode plant: q at the end."""
    env = FlexarmEnv(scenario="none", plant_modes=4, sim_dt=dt, action_repeat=1, duration=duration)
    env.reset(seed=0, options={"state": np.concatenate([q0, np.zeros(6)])})
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(2))
        done = terminated or truncated
    assert not terminated
    return env.q, env.plant_model


def test_four_mode_plant_free_response_matches_solve_ivp():
    # Released from a deflection of every mode, modes 3 and 4 included: the env (RK4 in the
    # compiled engine) against an adaptive solve of the 4-mode reference ODE, within twice
    # RK4's own error estimate (16/15 of the difference from a run at half the step).
    q0 = np.array([0.0, 0.0, 4e-3, -2e-3, 1e-3, -5e-4])
    duration = 0.3
    q, plant = free_response(1e-3, duration, q0)
    q_half, _ = free_response(5e-4, duration, q0)
    assert plant.n_modes == 4
    nq = plant.nq

    def rhs(_, x):
        dq, dqd = state_derivative(plant, x[:nq], x[nq:], np.zeros(2))
        return np.concatenate([dq, dqd])

    x = solve_ivp(rhs, (0, duration), np.concatenate([q0, np.zeros(nq)]), "DOP853",
                  rtol=1e-12, atol=1e-14)  # fmt: skip
    exact = x.y[:nq, -1]
    bound = 2 * 16 / 15 * np.max(np.abs(q - q_half)) + 1e-12
    assert np.max(np.abs(exact - q)) <= bound, (exact - q, bound)
    # The higher modes are there: they moved, and the 2-mode truncation moves otherwise.
    assert np.all(np.abs(exact[4:]) > 1e-5)
    two = FlexarmEnv(scenario="none", sim_dt=1e-3, action_repeat=1)
    two.reset(seed=0, options={"state": np.concatenate([q0[:4], np.zeros(4)])})
    for _ in range(int(round(duration / 1e-3))):
        two.step(np.zeros(2))
    assert np.max(np.abs(two.q - q[:4])) > 100 * bound


@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_the_tip_sensor_reads_all_four_modes(mode):
    env = FlexarmEnv(scenario="paper_case_1", plant_modes=4, observation_mode=mode, duration=0.2)
    obs, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    plant = env.plant_model
    row, nominal_row = tip_row(plant), tip_row(env.model)
    seen_higher = 0.0
    for _ in range(60):
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, 2))
        q = env.q
        # The plant's tip deflection, the sum over its 4 modes (eq. (8) by hand), is what
        # the sensor reads: the info, the last reading and the observation's entry.
        y = float(q[2:] @ row)
        assert info["y_tip"] == pytest.approx(y, rel=1e-12, abs=1e-15)
        assert env.last_samples.outputs[-1, 2] == pytest.approx(y, rel=1e-12, abs=1e-15)
        samples = env.last_samples
        assert samples.q.shape[1] == 4  # the nominal model's coordinates
        # The encoders read the joints, the clamped angle with all 4 slopes phi_i'(0).
        theta_c2 = q[1] + q[2:] @ np.array(plant.phi0p)
        assert info["theta_c"][1] == pytest.approx(theta_c2, rel=1e-12, abs=1e-15)
        if mode == "outputs":
            assert obs[8] == np.float32(info["sensor_readings"][4])
        else:
            # The full state: the first two modes, which are the nominal model's.
            np.testing.assert_array_equal(obs[8:], np.float32(np.r_[q[2:4], env.qd[2:4]]))
        seen_higher = max(seen_higher, abs(y - float(q[2:4] @ nominal_row)))
    assert env.observation_space.shape == (12 if mode == "full_state" else 9,)
    assert seen_higher > 1e-6  # modes 3 and 4 added to the reading


def test_contacts_act_through_the_plants_mode_shapes():
    env = FlexarmEnv(scenario=EVENTS, plant_modes=4, duration=0.2)
    env.reset(seed=0)
    for _ in range(40):  # into the contact (0.05 .. 0.15 s)
        env.step(np.zeros(2))
    plant, q, c = env.plant_model, env.q, EVENTS.contacts[0]
    force = np.array(c.force)
    # The engine's generalized force (all 6 coordinates) is J(q)^T F of the 4-mode model.
    expected = plant.contact_generalized_force(q, 2, c.position, force)
    np.testing.assert_allclose(env._data.tau_ext[0], expected, rtol=1e-12, atol=1e-15)
    assert np.all(np.abs(expected[4:]) > 1e-3)


def test_plant_modes_equal_to_the_model_is_the_default_env():
    kwargs = {"model_error": 0.05, "joint_friction": {"viscous": 0.05}, "duration": 0.2}
    assert FlexarmSettings(plant_modes=2).plant == FlexarmSettings().model
    envs = [
        ResidualMonitor(FlexarmEnv(scenario=EVENTS, plant_modes=p, **kwargs)) for p in (None, 2)
    ]
    first = [env.reset(seed=3) for env in envs]
    assert np.array_equal(first[0][0], first[1][0])
    rng = np.random.default_rng(1)
    for _ in range(80):
        a = rng.uniform(-1, 1, 2)
        (o0, r0, *_, i0), (o1, r1, *_, i1) = (env.step(a) for env in envs)
        assert np.array_equal(o0, o1) and r0 == r1
        for key in ("q", "qd", "y_tip", "tau_ext", "residual", "sensor_readings"):
            assert np.array_equal(i0[key], i1[key]), key


SETTINGS = {
    "measured state + monitor": (
        {"model_error": 0.05, "actuator_bandwidth": 300.0,
         "joint_friction": {"viscous": 0.05, "coulomb": 0.05, "smoothing_velocity": 0.02}},
        {"threshold": 0.01, "observation": "residual"},
    ),
    "no monitor (fused step)": ({}, None),
    "observer": (
        {"observation_mode": "outputs", "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3},
         "quantization": {"theta_c": 2 * np.pi / 2**16}, "model_error": 0.05},
        {"state_source": "observer", "observation": "residual_full", "threshold": 0.05},
    ),
}  # fmt: skip


@pytest.mark.parametrize("name", SETTINGS)
def test_single_and_vector_env_agree_bit_for_bit_with_a_four_mode_plant(name):
    kwargs, monitor = SETTINGS[name]
    n, steps = 3, 95
    common = {"duration": 0.2, "plant_modes": 4, **kwargs}
    vec = FlexarmVectorEnv(num_envs=n, scenario=EVENTS, monitor=monitor or False, **common)

    def single():
        env = FlexarmEnv(scenario=EVENTS, **common)
        return env if monitor is None else ResidualMonitor(env, **monitor)

    singles = [single() for _ in range(n)]
    keys = ["q", "qd", "y_tip", "tau_ext", "u_delivered", "sensor_readings"]
    keys += [] if monitor is None else ["residual", "residual_full"]

    def samples_are_the_measured_state(i, env):
        samples = env.unwrapped.last_samples
        assert np.array_equal(vec.last_measured_state[0][i, : len(samples.q)], samples.q)

    info = step_in_lockstep(vec, singles, 7, steps, 2, keys, check=samples_are_the_measured_state)
    assert vec.get_attr("q")[0].shape == (6,) and info["q"].shape == (n, 4)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"plant_modes": 1}, r"plant_modes=1.*\[2, 20\]"),
        ({"plant_modes": 0}, "plant_modes must be a positive int, got 0"),
        ({"plant_modes": 2.5}, "plant_modes must be a positive int, got 2.5"),
        ({"plant_modes": "4"}, "plant_modes must be a positive int, got '4'"),
        ({"plant_modes": True}, "plant_modes must be a positive int, got True"),
        ({"plant_modes": 21}, r"plant_modes=21.*\[2, 20\]"),
        ({"plant_modes": 4, "model": FlexarmModel(beam=None)}, r"plant_modes=4.*no beam"),
        ({"plant_modes": 6, "sim_dt": 2e-3}, r"plant_modes=6.*fastest mode.*sim_dt=0.002"),
    ],
)
def test_bad_plant_modes_are_named_by_both_envs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("Flexarm-v0", **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec("Flexarm-v0", num_envs=2, **kwargs)


def test_plant_modes_round_trips_through_the_spec_json():
    env = gym.make("Flexarm-v0", plant_modes=4, duration=0.1)
    again = gym.make(EnvSpec.from_json(env.spec.to_json()))
    assert json.loads(env.spec.to_json())["kwargs"]["plant_modes"] == 4
    assert again.unwrapped.settings.to_dict() == env.unwrapped.settings.to_dict()
    assert again.unwrapped.plant_model == env.unwrapped.plant_model
    for e in (env, again):
        e.reset(seed=0)
    for _ in range(10):
        assert np.array_equal(env.step(np.ones(2))[0], again.step(np.ones(2))[0])
    vec = gym.make_vec("Flexarm-v0", num_envs=2, plant_modes=4, duration=0.1)
    vec_again = gym.make_vec(EnvSpec.from_json(vec.spec.to_json()), num_envs=2)
    assert vec_again.unwrapped.settings.plant_modes == 4
    again = FlexarmSettings.create(FlexarmSettings(plant_modes=4).to_dict(), "test")
    assert again.plant == FlexarmSettings(plant_modes=4).plant


def test_model_error_perturbs_the_four_mode_plant():
    env = FlexarmEnv(plant_modes=4, model_error=0.05, duration=0.1)
    _, info = env.reset(seed=4)
    eps = info["plant_model_error"]
    assert len(eps["omega"]) == 4 and len(eps["h"]) == 4
    nominal_plant = FlexarmModel().with_modes(4)
    np.testing.assert_allclose(
        env.plant_model.omega, np.array(nominal_plant.omega) * (1 + np.array(eps["omega"])),
        rtol=1e-15,
    )  # fmt: skip
    assert env.model == FlexarmModel()  # the monitor's model stays the nominal 2-mode one


def test_the_reset_state_is_the_plants_or_the_models():
    env = FlexarmEnv(plant_modes=4, duration=0.1)
    q = np.array([0.1, -0.2, 1e-3, 2e-3, 3e-4, 4e-4])
    env.reset(options={"state": np.concatenate([q, 0.5 * q])})
    np.testing.assert_array_equal(env.q, q)
    np.testing.assert_array_equal(env.qd, 0.5 * q)
    # The nominal model's state: the plant's higher modes start at rest.
    env.reset(options={"state": np.concatenate([q[:4], q[:4]])})
    np.testing.assert_array_equal(env.q, np.r_[q[:4], 0.0, 0.0])
    np.testing.assert_array_equal(env.qd, np.r_[q[:4], 0.0, 0.0])
    for bad in (np.zeros(10), "state", [[0.0] * 6] * 2):
        with pytest.raises(ValueError, match=r"reset option 'state' \(8 or 12 numbers"):
            env.reset(options={"state": bad})


def test_every_case_of_the_plant_realism_table_is_a_valid_env():
    # flexarm-plant-realism runs them all: a case the settings refuse (friction too stiff for
    # RK4 on the plant, the 4-mode one's lighter hub) stops the whole table.
    from flexarm_gym.agents.experiments.plant_realism import REALISM_CASES

    assert any(kwargs.get("plant_modes") == 4 for kwargs in REALISM_CASES.values())
    for kwargs in REALISM_CASES.values():
        FlexarmSettings(**kwargs)


def test_a_tip_sensor_fault_moves_only_the_nominal_modes_of_the_measured_state():
    from flexarm_gym.sim.measurement import READING_ROWS, measured_state_map
    from flexarm_gym.sim.task import output_matrix

    plant = FlexarmModel().with_modes(4)
    C = output_matrix(plant)
    moved = measured_state_map(C, measured_modes=2)
    # Still a right inverse of the plant's sensor rows (theta_c1, theta_c2, y_tip): the
    # measured state reads exactly the faulty readings through the plant's output map...
    np.testing.assert_allclose(C[READING_ROWS, : plant.nq] @ moved, np.eye(3), atol=1e-12)
    # ... by the least change of the nominal model's two modes; modes 3 and 4 keep their
    # true values.
    assert np.all(moved[4:] == 0.0)
    c = C[4, 2:4]
    np.testing.assert_allclose(moved[2:4, 2], c / (c @ c), rtol=1e-15)
    np.testing.assert_array_equal(measured_state_map(C), measured_state_map(C, 4))
