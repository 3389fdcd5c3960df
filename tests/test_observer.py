"""Tests of the EKF of flexarm_gym.monitor.observer against the reference numpy simulation."""

from __future__ import annotations

import numpy as np
import pytest
from roundoff import acceleration_gap, assert_within, rk4_gap

from flexarm_gym import FlexarmModel
from flexarm_gym.monitor.observer import FlexarmEKF
from flexarm_gym.monitor.residual import residual_update_reference
from flexarm_gym.numpy_reference.integrators import generalized_force, rk4_step
from flexarm_gym.sim.task import output_matrix

DT = 1e-3
T_END = 2.5
FAULT_TIME = 1.0
FAULT_TORQUE = 0.5
RESIDUAL_GAIN = 50.0

# The truth starts excited (modes deflected and moving); the EKF starts from rest with the
# modes at zero and a 0.05 rad offset on theta1.
Q0_TRUE = np.array([0.0, 0.5, 0.004, -0.001])
QD0_TRUE = np.array([0.2, -0.3, 0.05, 0.03])
Q0_GUESS = np.array([0.05, 0.5, 0.0, 0.0])


def torque(t: float) -> np.ndarray:
    return np.array([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t)])


def simulate(model: FlexarmModel, bias: float = 0.0) -> dict[str, np.ndarray]:
    """Truth from the numpy RK4; the plant gets u + a joint-1 bias from FAULT_TIME."""
    steps = int(round(T_END / DT))
    q, qd = Q0_TRUE.copy(), QD0_TRUE.copy()
    Q, V, U = [q], [qd], []
    for k in range(steps):
        t = k * DT
        u = torque(t)
        fault = np.array([bias if t >= FAULT_TIME - 1e-12 else 0.0, 0.0])
        q, qd = rk4_step(model, q, qd, u + fault, DT)
        Q.append(q)
        V.append(qd)
        U.append(u)
    Q, V = np.array(Q), np.array(V)
    H = output_matrix(model)[[0, 1, 4]]
    Y = np.concatenate([Q, V], axis=1) @ H.T
    return {"q": Q, "qd": V, "u": np.array(U), "y": Y, "t": np.arange(steps + 1) * DT}


def prediction_gap(model: FlexarmModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Bound (per entry of x) of the compiled RK4 step against the numpy one: round-off only."""
    nq = model.nq
    start = (x[:nq], x[nq : 2 * nq])
    states = np.array([start, rk4_step(model, *start, u, DT)])  # (2, 2, nq)
    Q, V = states[:, 0], states[:, 1]
    tau = generalized_force(model, Q, u)
    accel = acceleration_gap(model, Q, V, tau).max()
    qdd = np.abs(model.forward_dynamics(Q, V, tau)).max()
    q_gap, v_gap = rk4_gap(1, DT, np.abs(Q).max(), np.abs(V).max(), qdd, accel, max(model.omega))
    return np.repeat([q_gap, v_gap], nq)


def run_ekf(ekf: FlexarmEKF, run: dict[str, np.ndarray], y: np.ndarray | None = None):
    y = run["y"] if y is None else y
    ekf.reset(Q0_GUESS)
    X, P = [ekf.x], []
    for k in range(len(run["u"])):
        X.append(ekf.step(run["u"][k], y[k + 1]))
        if k % 100 == 0:
            P.append(ekf.covariance)
    return np.array(X), np.array(P)


@pytest.fixture(scope="module")
def model() -> FlexarmModel:
    return FlexarmModel()


@pytest.fixture(scope="module")
def clean_run(model):
    return simulate(model)


@pytest.fixture(scope="module")
def fault_run(model):
    return simulate(model, bias=FAULT_TORQUE)


def test_prediction_matches_numpy_rk4(model):
    ekf = FlexarmEKF(model)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = np.concatenate(
            [
                rng.normal(0, 1, 2),
                rng.normal(0, 5e-3, 2),
                rng.normal(0, 1, 2),
                rng.normal(0, 0.1, 2),
            ]
        )
        u = rng.normal(0, 1, 2)
        x_kernel, _ = ekf.predict_with_jacobian(x, u)
        assert_within(x_kernel, ekf.predict_reference(x, u), prediction_gap(model, x, u))


def test_jacobian_matches_central_differences_of_reference(model):
    ekf = FlexarmEKF(model)
    x = np.array([0.3, 1.1, 3e-3, -1e-3, 0.5, -0.7, 0.05, -0.08])
    u = np.array([0.4, -0.2])
    _, F = ekf.predict_with_jacobian(x, u)
    F_ref = np.empty((8, 8))
    for j in range(8):
        e = np.zeros(8)
        e[j] = 1e-6
        F_ref[:, j] = (ekf.predict_reference(x + e, u) - ekf.predict_reference(x - e, u)) / 2e-6
    np.testing.assert_allclose(F, F_ref, rtol=0, atol=1e-7)
    # Sanity: over 1 ms the positions move by dt times the rates, and the stiffness of the
    # second mode pulls its rate by -omega_2^2 dt.
    np.testing.assert_allclose(F[:4, 4:], DT * np.eye(4), atol=1e-5)
    assert F[7, 3] == pytest.approx(-(model.omega[1] ** 2) * DT, rel=0.01)


def assert_spd(P: np.ndarray) -> None:
    # Exact by construction: the filter keeps 0.5 (P + P^T), and a + b == b + a in floating point.
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0


def test_converges_noise_free(model, clean_run):
    X, P = run_ekf(FlexarmEKF(model), clean_run)
    err = X - np.concatenate([clean_run["q"], clean_run["qd"]], axis=1)
    after = clean_run["t"] >= 1.0
    amp_delta = np.abs(clean_run["q"][:, 2:]).max(axis=0)
    amp_rate = np.abs(clean_run["qd"][:, 2:]).max(axis=0)
    assert np.abs(err[after, :2]).max() < 1e-3
    assert np.all(np.abs(err[after, 2:4]).max(axis=0) < 0.02 * amp_delta)
    assert np.abs(err[after, 4:6]).max() < 1e-2
    assert np.all(np.abs(err[after, 6:]).max(axis=0) < 0.02 * amp_rate)
    # The initial error is large: the test is about convergence, not a good guess.
    assert np.abs(err[0, 2:4]).max() > 0.5 * amp_delta.min()
    for Pk in P:
        assert_spd(Pk)


def test_converges_with_sensor_noise(model, clean_run):
    rng = np.random.default_rng(7)
    y = clean_run["y"] + 1e-3 * rng.standard_normal(clean_run["y"].shape)
    X, P = run_ekf(FlexarmEKF(model, measurement_noise=(1e-3, 1e-3)), clean_run, y)
    err = X - np.concatenate([clean_run["q"], clean_run["qd"]], axis=1)
    after = clean_run["t"] >= 1.0
    amp_delta = np.abs(clean_run["q"][:, 2:]).max(axis=0)
    # Joint angles within the sensor noise; modes within a few percent of their amplitude.
    assert np.abs(err[after, :2]).max() < 3e-3
    assert np.sqrt(np.mean(err[after, :2] ** 2)) < 1e-3
    assert np.all(np.abs(err[after, 2:4]).max(axis=0) < 0.05 * amp_delta)
    for Pk in P:
        assert_spd(Pk)


def residual_from_estimate(model, run, process_noise=None):
    X, _ = run_ekf(FlexarmEKF(model, process_noise=process_noise), run)
    return residual_update_reference(
        model, X[:, :4], X[:, 4:], run["u"], DT, RESIDUAL_GAIN, np.zeros(4)
    )


def test_residual_from_estimate_sees_unknown_joint_torque(model, fault_run):
    r = residual_from_estimate(model, fault_run)
    t = fault_run["t"][1:]
    before = (t > 0.3) & (t < FAULT_TIME)  # after the EKF's own start-up transient
    after = t > FAULT_TIME + 0.2
    assert np.abs(r[before]).max() < 0.01
    assert np.abs(r[after, 0] - FAULT_TORQUE).max() < 0.2 * FAULT_TORQUE


def test_tiny_joint_process_noise_hides_the_fault(model, fault_run):
    # The trade-off of the module docstring: an EKF that trusts the nominal model keeps its
    # estimate on fault-free dynamics, and the residual sees the fault late and low-passed.
    r = residual_from_estimate(model, fault_run, process_noise=[0.02, 0.02, 0.01, 0.01])
    t = fault_run["t"][1:]
    assert r[np.searchsorted(t, FAULT_TIME + 0.2), 0] < 0.5 * FAULT_TORQUE


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"process_noise": [1.0, 1.0, 1.0]}, "process_noise"),
        ({"process_noise": -1.0}, "process_noise"),
        ({"measurement_noise": (1e-3, float("inf"))}, "measurement_noise"),
        ({"measurement_noise": (1e-3, 0.0)}, "measurement_noise"),
        ({"initial_covariance": np.eye(7)}, "initial_covariance"),
        ({"initial_covariance": -np.eye(8)}, "initial_covariance"),
        ({"initial_covariance": np.eye(8) + np.triu(np.ones((8, 8)), 1)}, "initial_covariance"),
    ],
)
def test_bad_construction_raises(model, kwargs, match):
    with pytest.raises(ValueError, match=match):
        FlexarmEKF(model, **kwargs)


def test_bad_step_and_reset_inputs_raise(model):
    ekf = FlexarmEKF(model)
    with pytest.raises(ValueError, match="model"):
        FlexarmEKF("flexarm")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="q0"):
        ekf.reset(np.zeros(3))
    with pytest.raises(ValueError, match="qd0"):
        ekf.reset(np.zeros(4), np.full(4, np.nan))
    with pytest.raises(ValueError, match="covariance"):
        ekf.reset(np.zeros(4), covariance=np.zeros((8, 8)))
    ekf.reset(np.zeros(4))
    with pytest.raises(ValueError, match="u"):
        ekf.step(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="y"):
        ekf.step(np.zeros(2), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="y"):
        ekf.step(np.zeros(2), np.zeros(5))
    # A rejected sample leaves the filter untouched.
    np.testing.assert_array_equal(ekf.x, np.zeros(8))


def test_properties_are_copies(model):
    ekf = FlexarmEKF(model)
    ekf.reset(np.ones(4), np.ones(4))
    ekf.q[:] = 5.0
    ekf.covariance[:] = 0.0
    np.testing.assert_array_equal(ekf.q, np.ones(4))
    np.testing.assert_array_equal(ekf.qd, np.ones(4))
    assert_spd(ekf.covariance)
    x = ekf.step(np.zeros(2), model.clamped_angles(np.ones(4)).tolist() + [0.0])
    x[:] = 0.0
    assert np.abs(ekf.x).max() > 0


# ---------------------------------------------------------------- disturbance-augmented filter


@pytest.fixture(scope="module")
def constant_bias_run(model):
    """A constant 0.5 N m unknown torque on joint 1 from t = 0."""
    steps = int(round(T_END / DT))
    q, qd = Q0_TRUE.copy(), QD0_TRUE.copy()
    Q, V, U = [q], [qd], []
    for k in range(steps):
        u = torque(k * DT)
        q, qd = rk4_step(model, q, qd, u + np.array([FAULT_TORQUE, 0.0]), DT)
        Q.append(q)
        V.append(qd)
        U.append(u)
    Q, V = np.array(Q), np.array(V)
    Y = np.concatenate([Q, V], axis=1) @ output_matrix(model)[[0, 1, 4]].T
    return {"q": Q, "qd": V, "u": np.array(U), "y": Y, "t": np.arange(steps + 1) * DT}


def run_disturbance_ekf(ekf: FlexarmEKF, run: dict[str, np.ndarray]):
    ekf.reset(Q0_GUESS)
    X, D, P = [ekf.x], [ekf.d], []
    for k in range(len(run["u"])):
        X.append(ekf.step(run["u"][k], run["y"][k + 1]))
        D.append(ekf.d)
        if k % 100 == 0:
            P.append(ekf.covariance)
    return np.array(X), np.array(D), np.array(P)


def test_disturbance_filter_shapes_and_prediction(model):
    ekf = FlexarmEKF(model, disturbance=True)
    assert (ekf.nx, ekf.nz) == (8, 10)
    assert ekf.covariance.shape == (10, 10)
    np.testing.assert_allclose(np.diag(ekf.Q)[8:], 300.0**2 * DT)
    # d enters like the motor torque: f(q, qd, d; u) = (f(q, qd; u + d), d).
    z = np.array([0.3, 1.1, 3e-3, -1e-3, 0.5, -0.7, 0.05, -0.08, 0.2, -0.1])
    u = np.array([0.4, -0.2])
    z_next, F = ekf.predict_with_jacobian(z, u)
    plain = FlexarmEKF(model).predict_reference(z[:8], u + z[8:])
    bound = prediction_gap(model, z[:8], u + z[8:])  # compiled against numpy RK4: round-off
    assert_within(z_next[:8], plain, bound)
    np.testing.assert_array_equal(z_next[8:], z[8:])  # d is copied
    assert_within(z_next, ekf.predict_reference(z, u), np.concatenate([bound, np.zeros(2)]))
    # df/dd is df/du, and d's rows are the random walk's identity.
    _, Fu = FlexarmEKF(model).predict_with_jacobian(z[:8], u + z[8:])
    e = 1e-6
    Fd = np.stack(
        [
            (ekf.predict_reference(z + e * np.eye(10)[8 + j], u)
             - ekf.predict_reference(z - e * np.eye(10)[8 + j], u))[:8] / (2 * e)
            for j in range(2)
        ],
        axis=1,
    )  # fmt: skip
    np.testing.assert_allclose(F[:8, 8:], Fd, rtol=0, atol=1e-8)
    np.testing.assert_allclose(F[:8, :8], Fu, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(F[8:], np.hstack([np.zeros((2, 8)), np.eye(2)]))


def test_disturbance_filter_converges_and_estimates_a_constant_joint_torque(
    model, constant_bias_run
):
    X, D, P = run_disturbance_ekf(FlexarmEKF(model, disturbance=True), constant_bias_run)
    run = constant_bias_run
    err = X - np.concatenate([run["q"], run["qd"]], axis=1)
    after = run["t"] >= 1.0
    amp_delta = np.abs(run["q"][:, 2:]).max(axis=0)
    assert np.abs(err[after, :2]).max() < 1e-3
    assert np.all(np.abs(err[after, 2:4]).max(axis=0) < 0.02 * amp_delta)
    # The unknown torque is explained as d, within 5 % after 1 s, on the right joint.
    assert np.abs(D[after, 0] - FAULT_TORQUE).max() < 0.05 * FAULT_TORQUE
    assert np.abs(D[after, 1]).max() < 0.05 * FAULT_TORQUE
    for Pk in P:
        assert_spd(Pk)


def test_residual_from_disturbance_estimate_follows_the_step_on_its_joint(model, fault_run):
    ekf = FlexarmEKF(model, disturbance=True)
    X, D, _ = run_disturbance_ekf(ekf, fault_run)
    r = residual_update_reference(
        model, X[:, :4], X[:, 4:], fault_run["u"], DT, RESIDUAL_GAIN, np.zeros(4)
    )
    t = fault_run["t"][1:]
    before = (t > 0.3) & (t < FAULT_TIME)
    after = t > FAULT_TIME + 0.1  # five residual time constants
    assert np.abs(r[before]).max() < 0.01
    assert np.abs(r[after, 0] - FAULT_TORQUE).max() < 0.02 * FAULT_TORQUE
    assert np.abs(r[t > FAULT_TIME, 1]).max() < 0.02 * FAULT_TORQUE
    # The momentum residual on the estimate and the filter's own d agree once settled.
    assert np.abs(r[after, :2] - D[1:][after]).max() < 0.02 * FAULT_TORQUE


def test_disturbance_arguments_are_checked(model):
    with pytest.raises(ValueError, match="disturbance_std"):
        FlexarmEKF(model, disturbance_std=10.0)
    with pytest.raises(ValueError, match="disturbance_std"):
        FlexarmEKF(model, disturbance=True, disturbance_std=[1.0, -1.0])
    with pytest.raises(ValueError, match="disturbance must be a bool"):
        FlexarmEKF(model, disturbance="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="initial_covariance"):
        FlexarmEKF(model, disturbance=True, initial_covariance=np.eye(8))
    with pytest.raises(ValueError, match="d0"):
        FlexarmEKF(model).reset(np.zeros(4), d0=np.zeros(2))
    ekf = FlexarmEKF(model, disturbance=True)
    with pytest.raises(ValueError, match="d0"):
        ekf.reset(np.zeros(4), d0=np.zeros(3))
    ekf.reset(np.zeros(4), d0=[0.1, -0.2])
    np.testing.assert_array_equal(ekf.d, [0.1, -0.2])
    np.testing.assert_array_equal(ekf.state[8:], [0.1, -0.2])
    np.testing.assert_array_equal(FlexarmEKF(model).d, np.zeros(2))
