"""The compiled engine against the pure-Python references it replaces on the hot path."""

import numpy as np
import pytest
from roundoff import ELEMENTARY, acceleration_gap, assert_within, force_magnitude, gap, rk4_gap

from flexarm_gym import (
    ActuatorFault,
    Contact,
    FaultRuntime,
    FlexarmModel,
    Scenario,
    ScenarioDistribution,
)
from flexarm_gym.numpy_reference.integrators import (
    contact_generalized_force,
    generalized_force,
    rk4_step,
)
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
    """The env's step as the pure-Python references compute it.

    Returns a row per step and the states, torques and loads of every substep (its start).
    """
    faults = FaultRuntime(scenario)
    q, qd = np.zeros(model.nq), np.zeros(model.nq)
    substep = 0
    rows, substeps = [], []
    for u_cmd in torques:
        for _ in range(repeat):
            t = substep * DT
            u = np.clip(faults.delivered_torque(t, u_cmd), -LIMIT, LIMIT)
            loads = scenario.contact_loads(t)
            substeps.append((q, qd, u, loads))
            q, qd = rk4_step(model, q, qd, u, DT, loads)
            substep += 1
            flags = (scenario.fault_active(t), scenario.contact_active(t))
        tau = contact_generalized_force(model, q, loads)
        rows.append((q.copy(), qd.copy(), u, flags[0], flags[1], tau))
    return rows, substeps


def run_gaps(model, substeps, dt=DT):
    """rk4_gap (q_gap, v_gap) after each substep of a reference run, from the states visited.

    The largest |q|, |qd|, |qdd| and acceleration_gap over the substeps' starts up to the next
    one's (the end of the last substep is the next start; the run's last end is left out).
    """
    Q = np.array([q for q, _, _, _ in substeps])
    V = np.array([qd for _, qd, _, _ in substeps])
    tau = np.array([generalized_force(model, q, u, lo) for q, _, u, lo in substeps])
    size = np.array([force_magnitude(model, q, u, lo) for q, _, u, lo in substeps])
    largest = [
        np.maximum.accumulate(x)
        for x in (
            np.abs(Q).max(axis=1),
            np.abs(V).max(axis=1),
            np.abs(model.forward_dynamics(Q, V, tau)).max(axis=1),
            acceleration_gap(model, Q, V, tau, tau_magnitude=size),
        )
    ]
    last = len(Q) - 1
    omega = max(model.omega)
    return [
        rk4_gap(n + 1, dt, *(x[min(n + 1, last)] for x in largest), omega) for n in range(len(Q))
    ]


def contact_force_gap(model, q, loads, q_gap):
    """Bound of the difference of two J(q)^T F (over the loads) at configurations q_gap apart.

    Their round-off (the Jacobian's sums of nq terms, sin and cos) and J's change over q_gap
    in every coordinate: |dJ/dq| |F| <= (l1 + l2 + max |phi|) |F|_1.
    """
    phi = np.abs(model.mode_shapes(np.linspace(0.0, model.l2, 50))).max()
    spread = sum(np.abs(np.asarray(f)).sum() for _, _, f in loads)
    return gap(model.nq + 8, force_magnitude(model, q, np.zeros(2), loads)) + (
        model.nq * q_gap * spread * (model.l1 + model.l2 + phi)
    )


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
    runs = [reference_episode(model, sc, torques[:, i], repeat) for i, sc in enumerate(scenarios)]
    refs = [rows for rows, _ in runs]
    # The compiled step against the numpy RK4: round-off only (roundoff.rk4_gap).
    gaps = [run_gaps(model, substeps) for _, substeps in runs]
    active = np.ones(n_env, dtype=bool)
    for k in range(steps):
        data.u_commanded[:] = torques[k]
        step(engine, data, active, repeat)
        assert not data.terminated.any() and (data.n_done == repeat).all()
        for i in range(n_env):
            q, qd, u, fa, ca, tau = refs[i][k]
            q_gap, v_gap = gaps[i][(k + 1) * repeat - 1]
            np.testing.assert_allclose(data.Q[i], q, rtol=0, atol=q_gap)
            np.testing.assert_allclose(data.V[i], qd, rtol=0, atol=v_gap)
            # Exact by construction: the fault laws are one multiply or add, and the clip, in
            # the same order in both (the 1e-14 is slack).
            np.testing.assert_allclose(data.u_delivered[i], u, rtol=1e-14, atol=1e-14)
            np.testing.assert_array_equal(data.fault_active[i], fa)
            np.testing.assert_array_equal(data.contact_active[i], ca)
            loads = runs[i][1][(k + 1) * repeat - 1][3]
            tau_gap = contact_force_gap(model, q, loads, q_gap)
            np.testing.assert_allclose(data.tau_ext[i], tau, rtol=0, atol=tau_gap)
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
        u = data.u_commanded[i]
        q, qd = rk4_step(MODEL, q0[i], qd0[i], u, dt, [])
        # Round-off only; the series' cos and sin round ~14 times more than libm's, and its
        # stage angle theta2 + offset is not rounded first (|theta2| U more): 20 roundings.
        tau = generalized_force(MODEL, q0[i], u)
        accel = acceleration_gap(MODEL, q0[i], qd0[i], tau, extra=20)
        qdd = np.abs(MODEL.forward_dynamics(q0[i], qd0[i], tau)).max()
        q_max, v_max = (
            max(np.abs(q0[i]).max(), np.abs(q).max()),
            max(np.abs(qd0[i]).max(), np.abs(qd).max()),
        )
        q_gap, v_gap = rk4_gap(1, dt, q_max, v_max, qdd, accel, max(MODEL.omega))
        np.testing.assert_allclose(data.Q[i], q, rtol=0, atol=q_gap)
        np.testing.assert_allclose(data.V[i], qd, rtol=0, atol=v_gap)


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


def test_every_plant_row_must_carry_the_same_realism_tail():
    # The engine reads one realism (friction, lag, delay) for all plants, from row 0's tail.
    from flexarm_gym.dynamics.kernels import plant_tail

    lag = np.array([0.9, 0.8])
    engine = EngineModel.build(MODEL, 3, LIMIT, DT, 10**6, plant_tail(None, lag, 2))
    assert engine.realism[0] is None and engine.realism[2] == 2
    np.testing.assert_array_equal(engine.realism[1], lag)
    for row in (1, 2):
        models = engine.models.copy()
        models[row, -1] = 3.0  # another delay in one row's tail
        with pytest.raises(ValueError, match=f"plant row {row}'s realism tail"):
            EngineModel(models, engine.consts, engine.sensor_maps, engine.max_substeps)
    # set_plant writes the model part of a row only: the tails stay equal.
    engine.set_plant(1, FlexarmModel(J1t=1.1))
    EngineModel(engine.models, engine.consts, engine.sensor_maps, engine.max_substeps)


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
    from flexarm_gym.sim.task import (
        Task,
        measure,
        observe,
        reference_batch,
        reference_parameters,
        reward_terms,
    )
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
        # Round-off only. The outputs C [q, qd] sum 2 nq terms in either order (the finite
        # envs 2-5); the reference offset + amplitude sin(w t + phase) takes a multiply, two
        # sums and a sin (2 roundings), the argument's rounding times the amplitude too.
        x = np.concatenate([Q, V], axis=1)[2:]
        assert_within(outputs[2:], m_true[2:], gap(2 * MODEL.nq, np.abs(x) @ np.abs(task.C[0]).T))
        params = reference_parameters(reference)
        if params is None:  # a user reference: its values are computed once and copied
            ref_size = np.abs(r_ref)
        else:
            offset, amplitude, w, phase = np.abs(params)
            ref_size = offset + amplitude * (1.0 + w * t[:, None] + phase)
        assert_within(ref, r_ref, gap(4 + ELEMENTARY, ref_size))
        np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=1e-6)
        tracking, effort = reward_terms(obs, action, 1.5, 0.02)
        # -w (e1^2 + e2^2): two squares, a sum and a product of terms of one sign.
        np.testing.assert_allclose(rewards[:, 0], tracking, rtol=gap(4, 1.0))
        np.testing.assert_allclose(rewards[:, 1], effort, rtol=gap(4, 1.0))
        assert np.all(np.abs(obs) <= 1e3)
