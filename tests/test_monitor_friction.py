"""The monitor's nominal plant realism: joint friction in its momentum balance, the actuator
lag on its torque, and the friction's identification from fault-free data.

Each against an independent computation: the numpy reference of the residual, the
quadrature error of the residual's own integration rule, and the least-squares error bound
of the fit; the single and the vector env agree bit for bit; bad options are refused by name.
"""

import numpy as np
import pytest
from helpers import step_in_lockstep
from roundoff import residual_gaps

from flexarm_gym.dynamics.plant_realism import JointFriction, lag_coefficient
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.monitor.core import MonitorCore, MonitorSettings
from flexarm_gym.monitor.friction_fit import FrictionFit
from flexarm_gym.monitor.residual import lagged_torque, residual_update_reference
from flexarm_gym.wrappers import ResidualMonitor

FRICTION = {"viscous": (0.05, 0.04), "coulomb": (0.05, 0.03)}
BANDWIDTH = 2 * np.pi * 50.0


def test_the_compiled_residual_with_friction_and_lag_matches_the_numpy_reference():
    env = FlexarmEnv()
    model = env.model
    rng = np.random.default_rng(7)
    options = {"gain": 50.0, "threshold": 1e9, "friction": FRICTION, "actuator_bandwidth": 80.0}
    settings = MonitorSettings.create(model, 1e-3, options)
    n, k = 3, 5
    core = MonitorCore(settings, n)
    friction = JointFriction.from_spec("friction", FRICTION)
    lag = lag_coefficient("actuator_bandwidth", 80.0, 1e-3)
    start = rng.normal(0, 0.5, (n, 2))
    core.lag_state[:] = start
    R0 = rng.normal(0, 0.1, (n, model.nq))
    core.R[:, 0] = R0
    q = rng.normal(0, 0.5, (n, k + 1, model.nq))
    qd = rng.normal(0, 1.0, (n, k + 1, model.nq))
    u = rng.normal(0, 1.0, (n, 2))
    n_sub = np.array([5, 2, 5], dtype=np.int64)
    core.update(q, qd, None, n_sub, np.array([0, 10, 20]), u)
    for e in range(n):
        m = n_sub[e]
        applied, end = lagged_torque(np.repeat(u[e][None], m, 0), lag, start[e])
        ref = residual_update_reference(
            model, q[e, : m + 1], qd[e, : m + 1], applied, 1e-3, 50.0, R0[e], friction
        )
        # Round-off only: the friction's torque joins the applied one, whose size the bound
        # rounds nq^2 + 16 times (more than the friction law's few operations need).
        sizes = np.abs(applied) + np.abs(friction.torque(qd[e, : m + 1] @ model.G)).max(axis=0)
        bound = residual_gaps(model, q[e, : m + 1], qd[e, : m + 1], sizes, 1e-3, 50.0, R0[e], ref)
        np.testing.assert_allclose(core.R[e, 0], ref[-1], rtol=0, atol=bound[-1])
        np.testing.assert_allclose(core.lag_state[e], end, rtol=1e-15)


def _episode(monitor_options, sim_dt=1e-3, action_repeat=2, steps=500, seed=3):
    """A 1 s episode of the realistic plant's friction and lag under random torques.

    Returns the monitor's per-step residual peak (steps, 2) and the measured samples.
    """
    plant = {"joint_friction": FRICTION, "actuator_bandwidth": BANDWIDTH}
    env = FlexarmEnv(duration=2.0, sim_dt=sim_dt, action_repeat=action_repeat, **plant)
    env = ResidualMonitor(env, threshold=1e9, **monitor_options)
    env.reset(seed=0)
    rng = np.random.default_rng(seed)
    peaks, q, qd = [], [], []
    for _ in range(steps):
        *_, info = env.step(rng.uniform(-0.5, 0.5, 2).astype(np.float32))
        samples = env.unwrapped.last_samples
        peaks.append(info["residual_peak"])
        q.append(samples.q[1:])
        qd.append(samples.qd[1:])
    return np.array(peaks), np.concatenate(q), np.concatenate(qd), env.unwrapped.model


def test_with_the_plants_friction_and_lag_the_residual_is_at_its_integration_error():
    # The residual is a first-order filter of the momentum mismatch per sample,
    # r <- a r + (1 - a) m / dt, so |r| <= max |m| / dt. With the plant's exact lag the held
    # torque is the plant's; q, qd are the plant's (full state, exact model); the damping
    # term is exact and the stiffness term 4th order, so m is the trapezoid's error on the
    # integrand f = S^T qd - G tau_f(G^T qd): |m| <= dt^3 / 12 max |f''|, and
    # |r| <= dt^2 / 12 max |f''|, f'' estimated by the samples' second differences. The
    # friction itself (0.05 N m of Coulomb alone) is far above that bound, and it is what
    # the residual reads without the compensation.
    friction = JointFriction.from_spec("friction", FRICTION)
    compensated = {"friction": FRICTION, "actuator_bandwidth": BANDWIDTH}
    for sim_dt, repeat in ((1e-3, 2), (5e-4, 4)):
        peaks, q, qd, model = _episode(compensated, sim_dt, repeat)
        f = model.momentum_coriolis_term(q, qd) + friction.generalized_force(model.G, qd)
        curvature = np.abs(np.diff(f[:, :2], 2, axis=0)).max(axis=0) / sim_dt**2
        bound = sim_dt**2 / 12.0 * curvature
        assert np.all(peaks.max(axis=0) <= bound), (sim_dt, peaks.max(axis=0), bound)
        assert np.all(bound < 0.5 * friction.coulomb)
    without, *_ = _episode({"actuator_bandwidth": BANDWIDTH})
    assert np.all(without.max(axis=0) > friction.coulomb)
    # The lag alone matters as much: the command steps every 2 ms, the motors follow at 50 Hz.
    lagging, *_ = _episode({"friction": FRICTION})
    assert np.all(lagging.max(axis=0) > 10 * friction.coulomb)


def test_the_fit_recovers_the_plants_friction_within_its_regression_error():
    # With the monitor friction-free the joint residual is r = -Phi theta + e, Phi the
    # friction law's features through the residual's filter, theta = (b, F_c) per joint,
    # and e exactly the residual of the same monitor given the true friction (the
    # compensated monitor subtracts Phi theta, the filter being linear). So the least-squares
    # error is |theta_hat - theta| <= ||e|| / sigma_min(Phi), whatever e holds (here the
    # integration error; with noise or model error, those too).
    plant = {"joint_friction": FRICTION, "actuator_bandwidth": BANDWIDTH}
    env = FlexarmEnv(duration=4.0, **plant)
    env.reset(seed=0)
    options = {"gain": 5.0, "threshold": 1e9, "actuator_bandwidth": BANDWIDTH}
    free = MonitorCore(MonitorSettings.create(env.model, env.sim_dt, options), 1)
    exact = MonitorCore(
        MonitorSettings.create(env.model, env.sim_dt, {**options, "friction": FRICTION}), 1
    )
    fit = FrictionFit(free)
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(1500):
        env.step(rng.uniform(-0.4, 0.4, 2).astype(np.float32))
        samples = env.unwrapped.last_samples
        was_armed = free.armed
        free.update_from_samples(samples)
        exact.update_from_samples(samples)
        fit.observe(samples.qd[None], np.array([len(samples.time) - 1]), was_armed, [True])
        errors.append(exact.R[0, 0, :2].copy())
    fitted = fit.solve()
    truth = np.array([FRICTION["viscous"], FRICTION["coulomb"]]).T  # (joint, feature)
    got = np.array([fitted["viscous"], fitted["coulomb"]]).T
    e = np.array(errors)
    for j in range(2):
        sigma_min = np.sqrt(np.linalg.eigvalsh(fit._gram[j]).min())
        bound = np.linalg.norm(e[:, j]) / sigma_min
        assert np.linalg.norm(got[j] - truth[j]) <= bound, (j, got[j], truth[j], bound)
        assert bound < 0.1 * np.abs(truth[j]).min()  # the bound is tight enough to mean it


def test_the_fit_refuses_a_monitor_that_already_has_friction_and_an_arm_at_rest():
    env = FlexarmEnv()
    given = MonitorSettings.create(env.model, env.sim_dt, {"friction": FRICTION})
    with pytest.raises(ValueError, match="without friction"):
        FrictionFit(MonitorCore(given, 1))
    with pytest.raises(ValueError, match="no fault-free step"):
        FrictionFit(MonitorCore(MonitorSettings.create(env.model, env.sim_dt), 1)).solve()


@pytest.mark.parametrize("state_source", ["measured", "observer"])
def test_single_and_vector_env_agree_bit_for_bit_with_the_compensation(state_source):
    n, steps = 3, 45
    common = {
        "duration": 0.1,
        "action_repeat": 2,
        "joint_friction": FRICTION,
        "actuator_bandwidth": BANDWIDTH,
    }
    monitor = {
        "observation": "residual",
        "threshold": 0.01,
        "state_source": state_source,
        "friction": FRICTION,
        "actuator_bandwidth": BANDWIDTH,
    }
    vec = FlexarmVectorEnv(num_envs=n, scenario="paper_case_1", monitor=monitor, **common)
    singles = [
        ResidualMonitor(FlexarmEnv(scenario="paper_case_1", **common), **monitor) for _ in range(n)
    ]
    keys = ("residual_full", "residual_peak", "threshold")
    step_in_lockstep(vec, singles, 5, steps, 3, keys, rewards=False)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"friction": {"viscus": 0.1}}, "viscus"),
        ({"friction": "high"}, "friction"),
        ({"friction": {"coulomb": (0.1, -0.1)}}, "friction\\['coulomb'\\]"),
        ({"friction": {"viscous": "0.1"}}, "friction\\['viscous'\\]"),
        ({"actuator_bandwidth": -1.0}, "actuator_bandwidth"),
        ({"actuator_bandwidth": "fast"}, "actuator_bandwidth"),
        ({"actuator_bandwidth": (10.0, 20.0, 30.0)}, "actuator_bandwidth"),
    ],
)
def test_bad_compensation_options_are_refused_by_name(options, match):
    env = FlexarmEnv()
    with pytest.raises(ValueError, match=match):
        MonitorSettings.create(env.model, env.sim_dt, options)
    with pytest.raises(ValueError, match=match):
        ResidualMonitor(FlexarmEnv(), **options)


def test_the_compensation_off_is_the_monitor_of_before():
    # Off by default, and given as None it is the same monitor: no constant, no state.
    env = FlexarmEnv()
    default = MonitorSettings.create(env.model, env.sim_dt)
    off = MonitorSettings.create(
        env.model, env.sim_dt, {"friction": None, "actuator_bandwidth": None}
    )
    assert default.friction is None and default.lag is None and off.friction is None
    a, b = MonitorCore(default, 2), MonitorCore(off, 2)
    np.testing.assert_array_equal(a.kernel_arrays[1], b.kernel_arrays[1])
    np.testing.assert_array_equal(a.kernel_arrays[2], b.kernel_arrays[2])
