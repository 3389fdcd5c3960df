"""The plant's realism options (joint friction, actuator lag and delay, more modes), each
against an independent computation, and the same in the single and the vector env."""

import gymnasium as gym
import numpy as np
import pytest
from helpers import step_in_lockstep
from scipy.integrate import simpson, solve_ivp

import flexarm_gym  # noqa: F401
from flexarm_gym import FlexarmModel
from flexarm_gym.dynamics import kernels
from flexarm_gym.dynamics.plant_realism import JointFriction
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.envs.settings import FlexarmSettings
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.numpy_reference.integrators import rk4_step, state_derivative
from flexarm_gym.sim import engine
from flexarm_gym.wrappers import ResidualMonitor

FRICTION = {"viscous": (0.05, 0.04), "coulomb": (0.05, 0.03), "stribeck": (0.02, 0.01)}


def simulate(plant, q0, qd0, u, steps, dt=1e-3, friction=None, lag=None, delay=0):
    """Run the engine on one env from (q0, qd0) under the per-substep commands ``u``.

    Returns the states (steps + 1, nq) x 2 and the delivered torque of every substep.
    """
    packed = None if friction is None else friction.packed()
    model = engine.EngineModel.build(
        plant, 1, (1e3, 1e3), dt, steps, kernels.plant_tail(packed, lag, delay)
    )
    data = engine.EngineData(1, plant.n_modes, 1, delay)
    active = np.ones(1, dtype=bool)
    data.start(active)
    data.Q[0], data.V[0] = q0, qd0
    qs, qds, delivered = [data.Q[0].copy()], [data.V[0].copy()], []
    for k in range(steps):
        data.u_commanded[0] = u[k]
        engine.step(model, data, active, 1)
        qs.append(data.Q[0].copy())
        qds.append(data.V[0].copy())
        delivered.append(data.u_delivered[0].copy())
    return np.array(qs), np.array(qds), np.array(delivered)


def energy(plant, q, qd):
    return plant.kinetic_energy(q, qd) + plant.potential_energy(q)


# ------------------------------------------------------------------------------ friction


def test_friction_dissipates_exactly_the_energy_its_torque_takes():
    # An undamped arm (zeta = 0, no joint damping) coasting with u = 0: all the energy it
    # loses is the friction's work, int (G^T qd) . tau_f dt, here by Simpson's rule on the
    # substeps. Both RK4 and the quadrature are 4th order in the step; the rates cross zero,
    # where tanh(w / eps) turns over within a few substeps, so the balance closes to a few
    # 1e-6 of the work at 1 ms and, being a discretization error, shrinks over 20 times
    # per halving of the step from there (measured 3.7e-6, 6.1e-7, 1.8e-8).
    plant = FlexarmModel(zeta=(0.0, 0.0))
    friction = JointFriction.from_spec("f", FRICTION)
    q0 = np.array([0.0, 0.3, 0.004, -0.001])
    qd0 = np.array([0.8, -1.2, 0.0, 0.0])
    mismatch = []
    for dt in (1e-3, 2.5e-4):
        steps = int(round(3.0 / dt))
        q, qd, _ = simulate(plant, q0, qd0, np.zeros((steps, 2)), steps, dt, friction=friction)
        rates = qd @ plant.G
        work = simpson(np.sum(rates * friction.torque(rates), axis=1), dx=dt)
        lost = energy(plant, q[0], qd[0]) - energy(plant, q[-1], qd[-1])
        assert work > 0.1  # friction took most of the 0.12 J
        mismatch.append(abs(lost - work) / work)
        assert np.any(np.diff(np.sign(rates[:, 1])))  # joint 2 crossed the smooth sign
    assert mismatch[0] < 1e-5 and mismatch[1] < mismatch[0] / 100
    # Without friction the undamped arm keeps its energy to the integrator's accuracy.
    q, qd, _ = simulate(plant, q0, qd0, np.zeros((3000, 2)), 3000)
    assert energy(plant, q[-1], qd[-1]) == pytest.approx(energy(plant, q[0], qd[0]), rel=1e-6)


def test_friction_matches_the_numpy_reference_and_solve_ivp():
    plant = FlexarmModel()
    # A smooth sign 5 times wider than the default, so that RK4 reaches its asymptotic
    # range at 0.25 ms even where the rates cross zero (with the default eps, up to 1e-7 rad
    # of pre-asymptotic error there at 0.25 ms, and ~2e-5 rad over the 1 s at 1 ms).
    friction = JointFriction.from_spec("f", {**FRICTION, "smoothing_velocity": 0.05})
    rng = np.random.default_rng(4)
    steps = 1000
    u = np.repeat(rng.uniform(-0.6, 0.6, (steps // 50, 2)), 50, axis=0)
    q0 = np.array([0.1, -0.2, 0.002, 0.0])
    qd0 = np.array([0.3, -0.1, 0.0, 0.0])
    q, qd, _ = simulate(plant, q0, qd0, u, steps, friction=friction)
    # Step by step the numpy RK4 of the reference with the friction term: the same scheme.
    for k in range(0, steps, 97):
        qn, qdn = rk4_step(plant, q[k], qd[k], u[k], 1e-3, friction=friction)
        np.testing.assert_allclose(qn, q[k + 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(qdn, qd[k + 1], rtol=0, atol=1e-11)

    # The whole 1 s against an adaptive solve of the reference ODE, piece by piece where u
    # is held: the engine at 0.25 ms within twice RK4's own error estimate (Richardson:
    # 16/15 of the difference from a run at half the step).
    fine = 4
    q, qd, _ = simulate(
        plant, q0, qd0, np.repeat(u, fine, axis=0), fine * steps, 1e-3 / fine, friction=friction
    )
    q_half, qd_half, _ = simulate(
        plant, q0, qd0, np.repeat(u, 2 * fine, axis=0), 2 * fine * steps, 5e-4 / fine,
        friction=friction,
    )  # fmt: skip
    q_env = simulate(plant, q0, qd0, u, steps, friction=friction)[0]
    nq = plant.nq
    x = np.concatenate([q0, qd0])
    for piece in range(steps // 50):

        def rhs(_, x, u=u[piece * 50]):
            dq, dqd = state_derivative(plant, x[:nq], x[nq:], u, friction=friction)
            return np.concatenate([dq, dqd])

        x = solve_ivp(rhs, (0, 0.05), x, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
        k = fine * (piece + 1) * 50
        for exact, coarse, half in ((x[:nq], q[k], q_half[2 * k]), (x[nq:], qd[k], qd_half[2 * k])):
            bound = 2 * 16 / 15 * np.max(np.abs(coarse - half)) + 1e-11
            assert np.max(np.abs(exact - coarse)) <= bound, (piece, exact - coarse, bound)
    # And friction changed the motion by far more than that.
    q_free, _, _ = simulate(plant, q0, qd0, u, steps)
    assert np.max(np.abs(q_free - q_env)) > 1e-3


def test_friction_torque_is_the_documented_law():
    f = JointFriction.from_spec("f", {**FRICTION, "smoothing_velocity": 0.02})
    w = np.array([[0.5, -0.25]])
    b, fc, fs = np.array([0.05, 0.04]), np.array([0.05, 0.03]), np.array([0.02, 0.01])
    expected = b * w + (fc + fs * np.exp(-((w / 0.1) ** 2))) * np.tanh(w / 0.02)
    np.testing.assert_allclose(f.torque(w), expected, rtol=1e-15)
    assert np.all(
        f.torque(np.linspace(-3, 3, 61)[:, None] * [1, 1]) * np.linspace(-3, 3, 61)[:, None] >= 0
    )


# ------------------------------------------------------------------------- actuator


def env_torques(steps, actions, **kwargs):
    """u_commanded and u_delivered of every substep (action_repeat 1) of a fault-free env."""
    env = FlexarmEnv(scenario="none", action_repeat=1, duration=steps * 1e-3, **kwargs)
    env.reset(seed=0)
    commanded, delivered = [], []
    for a in actions:
        info = env.step(a)[4]
        commanded.append(info["u_commanded"])
        delivered.append(info["u_delivered"])
    return np.array(commanded), np.array(delivered)


def test_actuator_lag_is_the_exact_discrete_first_order_step_response():
    bandwidth = (2 * np.pi * 20.0, 2 * np.pi * 5.0)  # 20 Hz and 5 Hz, in rad/s
    steps = 200
    actions = np.tile([0.4, -0.3], (steps, 1))
    commanded, delivered = env_torques(steps, actions, actuator_bandwidth=bandwidth)
    a = np.exp(-np.array(bandwidth) * 1e-3)
    k = np.arange(steps)[:, None]
    # The torque held over substep k is the lag's output at its start: u (1 - a^k).
    np.testing.assert_allclose(delivered, commanded * (1 - a**k), rtol=1e-13, atol=1e-15)
    assert np.all(delivered[0] == 0.0)


@pytest.mark.parametrize("delay", [1, 3, 17])
def test_actuator_delay_is_an_exact_shift_of_the_applied_torque(delay):
    steps = 60
    actions = np.random.default_rng(delay).uniform(-1, 1, (steps, 2))
    commanded, delivered = env_torques(steps, actions, actuator_delay=delay)
    assert np.array_equal(delivered[delay:], commanded[:-delay])
    assert np.all(delivered[:delay] == 0.0)
    # Delay then lag: the lag's recursion on the shifted command.
    commanded, delivered = env_torques(
        steps, actions, actuator_delay=delay, actuator_bandwidth=100.0
    )
    a = np.exp(-100.0 * 1e-3)
    x, expected = np.zeros(2), []
    late = np.vstack([np.zeros((delay, 2)), commanded[:-delay]])
    for k in range(steps):
        expected.append(x.copy())
        x = a * x + (1 - a) * late[k]
    np.testing.assert_allclose(delivered, expected, rtol=1e-14, atol=1e-15)


def test_actuator_faults_act_on_the_motor_torque():
    # A total loss of motor 1 from 20 ms: zero torque there, the lag's output elsewhere.
    scenario = {"faults": [{"kind": "total_loss", "joint": 1, "start": 0.02}]}
    env = FlexarmEnv(scenario=scenario, action_repeat=1, duration=0.05, actuator_bandwidth=50.0)
    env.reset(seed=0)
    delivered = np.array([env.step(np.array([0.5, 0.5]))[4]["u_delivered"] for _ in range(40)])
    assert np.all(delivered[21:, 0] == 0.0) and np.all(delivered[1:, 1] > 0.0)


# --------------------------------------------------------------------- a 4-mode plant


def test_engine_simulates_a_four_mode_plant_as_the_reference():
    plant = FlexarmModel.from_beam(n_modes=4)
    friction = JointFriction.from_spec("f", FRICTION)
    steps = 500
    u = np.tile([0.5, -0.2], (steps, 1))
    q0 = np.array([0.0, 0.1, 0.002, -0.001, 3e-4, -1e-4])
    qd0 = np.zeros(6)
    q, qd, _ = simulate(plant, q0, qd0, u, steps, friction=friction)
    for k in range(0, steps, 61):
        qn, qdn = rk4_step(plant, q[k], qd[k], u[k], 1e-3, friction=friction)
        np.testing.assert_allclose(qn, q[k + 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(qdn, qd[k + 1], rtol=0, atol=1e-10)
    nq = plant.nq

    def rhs(_, x):
        dq, dqd = state_derivative(plant, x[:nq], x[nq:], u[0], friction=friction)
        return np.concatenate([dq, dqd])

    x = solve_ivp(rhs, (0, 0.5), np.concatenate([q0, qd0]), "DOP853", rtol=1e-12, atol=1e-13)
    # The joints start at rest, in the smooth sign's turn: as in the 2-mode test, at 0.25 ms
    # (within twice RK4's error estimate from a run at half the step) and at 1 ms to 2e-5.
    assert np.all(np.abs(x.y[:nq, -1] - q[-1]) < 2e-5)
    q, _, _ = simulate(
        plant, q0, qd0, np.repeat(u, 4, axis=0), 4 * steps, 2.5e-4, friction=friction
    )
    q_half, _, _ = simulate(
        plant, q0, qd0, np.repeat(u, 8, axis=0), 8 * steps, 1.25e-4, friction=friction
    )
    bound = 2 * 16 / 15 * np.max(np.abs(q[-1] - q_half[-1])) + 1e-11
    assert np.max(np.abs(x.y[:nq, -1] - q[-1])) <= bound, (x.y[:nq, -1] - q[-1], bound)
    assert np.max(np.abs(plant.tip_deflection(q))) < 0.05


def linear_frequencies(plant):
    """Frequencies (rad/s) of the engine's plant linearized at rest, from its accelerations."""
    km = kernels.pack_model(plant)
    nq = plant.nq
    empty = kernels.pack_loads(plant, [], 0)
    out = np.empty(nq)
    stiffness = np.empty((nq, nq))
    for j in range(nq):
        q = np.zeros(nq)
        q[j] = 1e-7
        kernels.accelerations(km.args, (q, np.zeros(nq), np.zeros(2)), empty, out)
        stiffness[:, j] = -out / 1e-7
    eig = np.sort(np.linalg.eigvals(stiffness).real)
    return np.sqrt(eig[eig > 1e-6])


def test_four_mode_plant_keeps_the_first_two_modes_of_the_beam():
    two, four = FlexarmModel.from_beam(n_modes=2), FlexarmModel.from_beam(n_modes=4)
    # The assumed modes are the beam's own: the first two are the 2-mode model's.
    np.testing.assert_allclose(four.omega[:2], two.omega, rtol=1e-12)
    np.testing.assert_allclose(four.h[:2], two.h, rtol=1e-12)
    # The simulated arm's first two frequencies (joints free, from the compiled kernel's
    # accelerations) converge from above as modes are added (Rayleigh-Ritz), within 1 %.
    f2, f4 = linear_frequencies(two), linear_frequencies(four)
    assert len(f2) == 2 and len(f4) == 4
    assert np.all(f4[:2] <= f2 * (1 + 1e-9)) and np.all(f4[:2] > 0.99 * f2)
    # And the kernel's linearization is the reference's M^-1 K.
    M = four.mass_matrix(np.zeros(four.nq))
    ref = np.sort(np.linalg.eigvals(np.linalg.solve(M, four.K)).real)
    np.testing.assert_allclose(f4, np.sqrt(ref[ref > 1e-6]), rtol=1e-6)


# ----------------------------------------------------------------- settings and envs


def test_defaults_pack_no_realism():
    settings = FlexarmSettings()
    assert settings.joint_friction is None and settings.actuator_bandwidth is None
    assert settings.actuator_delay == 0
    assert np.all(settings.plant_realism == 0.0)
    assert np.all(settings.engine_model().models[:, kernels.row_size(2) :] == 0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"joint_friction": {"viscous": -0.1}}, r"joint_friction\['viscous'\].*-0.1"),
        ({"joint_friction": {"coulomb": (0.1, 0.2, 0.3)}}, r"joint_friction\['coulomb'\]"),
        ({"joint_friction": {"colomb": 0.1}}, "colomb"),
        ({"joint_friction": {"smoothing_velocity": 0.0}}, "smoothing_velocity"),
        ({"joint_friction": 0.05}, "joint_friction.*0.05"),
        ({"actuator_bandwidth": 0.0}, "actuator_bandwidth.*0.0"),
        ({"actuator_bandwidth": "fast"}, "actuator_bandwidth.*fast"),
        ({"actuator_delay": 1.5}, "actuator_delay.*1.5"),
        ({"actuator_delay": -1}, "actuator_delay.*-1"),
        ({"actuator_delay": True}, "actuator_delay.*True"),
    ],
)
def test_bad_realism_options_are_named_by_both_envs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("Flexarm-v0", **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec("Flexarm-v0", num_envs=2, **kwargs)


def test_realism_options_round_trip_through_the_spec():
    kwargs = {"joint_friction": FRICTION, "actuator_bandwidth": 80.0, "actuator_delay": 2}
    settings = FlexarmSettings(**kwargs)
    again = FlexarmSettings.create(settings.to_dict(), "test")
    np.testing.assert_array_equal(again.plant_realism, settings.plant_realism)


REALISM = [
    {"joint_friction": FRICTION},
    {"actuator_bandwidth": (120.0, 60.0)},
    {"actuator_delay": 3},
    {
        "joint_friction": FRICTION,
        "actuator_bandwidth": 80.0,
        "actuator_delay": 2,
        "model_error": 0.05,
        "sensor_noise": {"theta_c": 1e-3, "y_tip": 1e-3},
        "observation_mode": "outputs",
    },
]


@pytest.mark.parametrize("kwargs", REALISM)
def test_single_and_vector_env_agree_bit_for_bit(kwargs):
    n, steps = 3, 45  # within the 50 steps of an episode
    common = {"duration": 0.1, "action_repeat": 2, **kwargs}
    monitor = {"observation": "residual", "threshold": 0.01}
    vec = FlexarmVectorEnv(num_envs=n, scenario="paper_case_1", monitor=monitor, **common)
    singles = [
        ResidualMonitor(FlexarmEnv(scenario="paper_case_1", **common), **monitor) for _ in range(n)
    ]
    keys = ("q", "qd", "u_delivered", "u_commanded", "residual")
    step_in_lockstep(vec, singles, 5, steps, 3, keys)


def test_the_paper_monitor_reads_the_unmodelled_friction():
    # The momentum residual converges to the generalized force the nominal model misses:
    # with Coulomb friction alone and the joints moving fast against eps, that is F_c at each
    # joint, and nothing without it (the nominal plant is the monitor's model).
    from flexarm_gym.agents.experiments.plant_realism import residual_peak_table, residual_peaks

    cases = {"none": {}, "coulomb": {"joint_friction": {"coulomb": (0.05, 0.03)}}}
    rows = residual_peaks(cases, duration=1.5)
    # (Without it: the residual's own discretization error, 1.3e-7 N m measured.)
    assert np.all(rows[0]["peak"] < 1e-6) and rows[0]["first_alarm"] == np.inf
    np.testing.assert_allclose(rows[1]["peak"], [0.05, 0.03], rtol=0.02)
    assert rows[1]["first_alarm"] < 0.1  # above the default 0.01 N m at once
    assert "| coulomb |" in residual_peak_table(rows)


def test_friction_too_stiff_for_the_substep_is_refused():
    # Motor 2's hub has an effective inertia of 3.3e-3 kg m^2 (it turns with the modes), so
    # the Coulomb slope F_c / eps over it limits eps: at F_c = 0.1 N m, eps = 0.01 rad/s the
    # slope is 3.03 / dt, past RK4's 2.785, and the engine chatters at rest instead of
    # settling (its joint-2 rate stays 20 times larger); settings refuse it, naming the eps
    # that would do.
    plant = FlexarmModel()
    tails = {}
    for coulomb in (0.05, 0.1):
        friction = JointFriction.from_spec("f", {"coulomb": (0.0, coulomb)})
        _, qd, _ = simulate(
            plant, np.zeros(4), np.array([0, 0.02, 0, 0]), np.zeros((3000, 2)), 3000,
            friction=friction,
        )  # fmt: skip
        tails[coulomb] = np.max(np.abs((qd @ plant.G)[-200:, 1]))
    assert tails[0.1] > 10 * tails[0.05]
    FlexarmSettings(joint_friction={"coulomb": 0.05})
    with pytest.raises(ValueError, match=r"joint 2 is too stiff.*smoothing_velocity >= 0.015"):
        FlexarmSettings(joint_friction={"coulomb": 0.1})
    FlexarmSettings(joint_friction={"coulomb": 0.1, "smoothing_velocity": 0.016})
    FlexarmSettings(joint_friction={"coulomb": 0.1}, sim_dt=5e-4)
