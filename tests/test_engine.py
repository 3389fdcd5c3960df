"""The compiled engine against the pure-Python references it replaces on the hot path."""

import numpy as np
import pytest

from flexarm_gym import (
    ActuatorFault,
    Contact,
    FaultRuntime,
    FlexarmModel,
    Scenario,
    ScenarioDistribution,
)
from flexarm_gym.numpy_reference.integrators import contact_generalized_force, rk4_step
from flexarm_gym.sim.engine import EngineData, EngineModel, step

MODEL = FlexarmModel()
LIMIT = np.array([15.0, 10.0])
BOUNDS = np.array([50.0, 100.0, 1.0])
DT = 1e-3


def every_kind_scenario():
    return Scenario(
        faults=[
            ActuatorFault(joint=1, start=0.01, kind="effectiveness", effectiveness=0.3, end=0.05),
            ActuatorFault(joint=1, start=0.03, kind="bias", bias=0.4),
            ActuatorFault(joint=2, start=0.02, kind="stuck"),
            ActuatorFault(joint=2, start=0.06, kind="drift", rate=20.0, bias=0.5),
            ActuatorFault(
                joint=1, start=0.07, kind="intermittent", effectiveness=0.2, period=0.01, duty=0.3
            ),
            ActuatorFault(joint=2, start=0.09, kind="total_loss", end=0.1),
            ActuatorFault(joint=1, start=0.1, kind="stuck", value=-0.7, end=0.11),
        ],
        contacts=[
            Contact(link=1, position=0.2, start=0.0, end=0.04, force=(1.0, -2.0)),
            Contact(link=2, position=0.45, start=0.02, end=0.08, force=(-1.5, 0.5), profile="ramp"),
            Contact(
                link=2, position=0.7, start=0.05, end=0.12, force=(0.5, 2.0), profile="half_sine"
            ),
        ],
    )


def reference_episode(model, scenario, torques, repeat):
    """The env's step as the pure-Python references compute it."""
    faults = FaultRuntime(scenario)
    q, qd = np.zeros(model.nq), np.zeros(model.nq)
    substep = 0
    rows = []
    for u_cmd in torques:
        for _ in range(repeat):
            t = substep * DT
            u = np.clip(faults.delivered_torque(t, u_cmd), -LIMIT, LIMIT)
            loads = scenario.contact_loads(t)
            q, qd = rk4_step(model, q, qd, u, DT, loads)
            substep += 1
            flags = (scenario.fault_active(t), scenario.contact_active(t))
        tau = contact_generalized_force(model, q, loads)
        rows.append((q.copy(), qd.copy(), u, flags[0], flags[1], tau))
    return rows


@pytest.mark.parametrize(
    "model", [MODEL, FlexarmModel.from_beam(n_modes=3, exact_kinetic_energy=True)]
)
def test_advance_matches_the_reference_step_for_many_scenarios(model):
    scenarios = [every_kind_scenario(), Scenario()] + ScenarioDistribution(
        duration=0.15, earliest_onset=0.0
    ).sample_many(6, seed=3)
    n_env, repeat, steps = len(scenarios), 3, 40
    rng = np.random.default_rng(0)
    torques = rng.uniform(-4, 4, (steps, n_env, 2))
    engine = EngineModel.build(model, 1, LIMIT, DT, 10**6)
    data = EngineData(n_env, model.n_modes, repeat)
    for i, sc in enumerate(scenarios):
        data.write_scenario(i, sc, model)
    refs = [reference_episode(model, sc, torques[:, i], repeat) for i, sc in enumerate(scenarios)]
    active = np.ones(n_env, dtype=bool)
    for k in range(steps):
        data.u_commanded[:] = torques[k]
        step(engine, data, active, repeat)
        assert not data.terminated.any() and (data.n_done == repeat).all()
        for i in range(n_env):
            q, qd, u, fa, ca, tau = refs[i][k]
            np.testing.assert_allclose(data.Q[i], q, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(data.V[i], qd, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(data.u_delivered[i], u, rtol=1e-14, atol=1e-14)
            np.testing.assert_array_equal(data.fault_active[i], fa)
            np.testing.assert_array_equal(data.contact_active[i], ca)
            np.testing.assert_allclose(data.tau_ext[i], tau, rtol=1e-12, atol=1e-14)
    assert (data.substeps == steps * repeat).all()


@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_the_engines_stage_trigonometry_matches_the_reference_at_any_rate(dt):
    # The engine's RK4 takes its later stages' cos and sin of theta2 from the step's by the
    # angle sum and a series while the stage's offset (dt/2 or dt times a rate) is small,
    # from libm above: both branches against the numpy RK4, rates up to 45 rad/s (offsets
    # from 1e-5 to 0.45 rad), one substep each.
    rng = np.random.default_rng(1)
    n_env = 64
    engine = EngineModel.build(MODEL, 1, LIMIT, dt, 10**6)
    data = EngineData(n_env, MODEL.n_modes, 1)
    data.Q[:] = rng.uniform(-3.0, 3.0, data.Q.shape) * [1, 1, 0.01, 0.01]
    data.V[:] = rng.uniform(-1.0, 1.0, data.V.shape) * np.geomspace(0.01, 45.0, n_env)[:, None]
    data.V[:, 2:] *= 0.01
    data.u_commanded[:] = rng.uniform(-4, 4, (n_env, 2))
    q0, qd0 = data.Q.copy(), data.V.copy()
    step(engine, data, np.ones(n_env, dtype=bool), 1)
    for i in range(n_env):
        q, qd = rk4_step(MODEL, q0[i], qd0[i], data.u_commanded[i], dt, [])
        np.testing.assert_allclose(data.Q[i], q, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(data.V[i], qd, rtol=1e-12, atol=1e-12)


def test_one_plant_per_env_steps_each_env_as_its_own_plant():
    # Envs with different plants in one batch: each as a batch of one with its plant, bitwise.
    scenarios = [every_kind_scenario(), Scenario(), every_kind_scenario()]
    plants = [MODEL, FlexarmModel(h=(0.4, 0.15)), FlexarmModel(J1t=1.1)]  # M(q) definite
    n_env, repeat = 3, 3
    rng = np.random.default_rng(1)
    torques = rng.uniform(-4, 4, (30, n_env, 2))
    engine = EngineModel.build(MODEL, n_env, LIMIT, DT, 10**6)
    data = EngineData(n_env, MODEL.n_modes, repeat)
    alone = []
    for i, (sc, plant) in enumerate(zip(scenarios, plants, strict=True)):
        engine.set_plant(i, plant)
        data.write_scenario(i, sc, plant)
        one = EngineData(1, MODEL.n_modes, repeat)
        one.write_scenario(0, sc, plant)
        alone.append((EngineModel.build(plant, 1, LIMIT, DT, 10**6), one))
    for k in range(30):
        data.u_commanded[:] = torques[k]
        step(engine, data, np.ones(n_env, bool), repeat)
        for i, (m, one) in enumerate(alone):
            one.u_commanded[0] = torques[k, i]
            step(m, one, np.ones(1, bool), repeat)
            np.testing.assert_array_equal(data.Q[i], one.Q[0])
            np.testing.assert_array_equal(data.tau_ext[i], one.tau_ext[0])
            np.testing.assert_array_equal(data.samples_q[i], one.samples_q[0])
    assert not np.allclose(data.Q[0], data.Q[2])  # the plants differ


def test_inactive_envs_do_not_move_and_bounds_terminate():
    engine = EngineModel.build(MODEL, 1, LIMIT, DT, 10**6)
    data = EngineData(3, MODEL.n_modes, 5)
    data.V[2, 0] = 60.0  # beyond the 50 rad/s bound: the env stops after one substep
    data.u_commanded[:] = 10.0
    step(engine, data, np.array([True, False, True]), 5)
    np.testing.assert_array_equal(data.Q[1], 0.0)
    assert list(data.n_done) == [5, 0, 1] and list(data.terminated) == [False, False, True]
    assert list(data.substeps) == [5, 0, 1]
    np.testing.assert_array_equal(BOUNDS, engine.bounds)


# The residual kernel is the monitor's: tests/test_monitor_core.py holds it to the reference.


@pytest.mark.parametrize("mode", ["full_state", "outputs"])
def test_task_kernel_matches_the_numpy_task_functions(mode):
    from flexarm_gym.sim.task import Task, measure, observe, reference_batch, reward_terms
    from flexarm_gym.sim.trajectories import ConstantReference, SinusoidReference

    rng = np.random.default_rng(5)
    n = 6
    Q = rng.normal(0, 0.3, (n, 4))
    V = rng.normal(0, 1.0, (n, 4))
    Q[0, 0] = np.nan  # a diverged env: its entries become 0 (NaN) or are clipped (inf)
    V[1, 2] = np.inf
    t = rng.uniform(0, 30, n)
    action = rng.uniform(-1, 1, (n, 2))
    noise = np.array([1e-3, 1e-3, 1e-2, 1e-2, 1e-3]) if mode == "outputs" else None

    def scalar_only(time):  # a user reference: scalar times only, so the Python fallback
        return np.array([np.cos(time), 0.5]), np.array([-np.sin(time), 0.0])

    for reference in (
        SinusoidReference(amplitude=(1.0, 0.5), frequency=(0.2, 0.3), phase=(0.1, 0.0)),
        ConstantReference((0.3, -0.2)),
        scalar_only,
    ):
        task = Task(MODEL, reference, mode, noise, 1.5, 0.02)
        rngs_a = [np.random.default_rng(i) for i in range(n)]
        rngs_b = [np.random.default_rng(i) for i in range(n)]
        obs, outputs, ref, rewards = task.evaluate(Q, V, t, action, rngs_a)
        m_true = measure(task.C[0], Q, V, None, [])
        m = measure(task.C[0], Q, V, task.noise_std, rngs_b)
        r_ref, r_rate = reference_batch(reference, t)
        expected = observe(mode, m, r_ref, r_rate, Q, V)
        np.testing.assert_allclose(outputs[2:], m_true[2:], rtol=1e-12)
        np.testing.assert_allclose(ref, r_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=1e-6)
        tracking, effort = reward_terms(obs, action, 1.5, 0.02)
        np.testing.assert_allclose(rewards[:, 0], tracking, rtol=1e-12)
        np.testing.assert_allclose(rewards[:, 1], effort, rtol=1e-12)
        assert np.all(np.abs(obs) <= 1e3)
