"""Physics of FlexarmModel, each algorithm checked against an independent computation."""

import dataclasses

import numpy as np
import pytest
import sympy as sp
from roundoff import (
    acceleration_gap,
    assert_within,
    christoffel_magnitude,
    coriolis_magnitude,
    gap,
    mass_magnitude,
    solve_gap,
)
from scipy.integrate import solve_ivp

from flexarm_gym import FlexarmModel
from flexarm_gym.numpy_reference.integrators import rk4_step, state_derivative

PUBLISHED = FlexarmModel()
PHYSICAL = FlexarmModel.from_beam(n_modes=4, payload_mass=0.1, payload_inertia=2e-4)
PHYSICAL_EXACT = FlexarmModel.from_beam(
    n_modes=3, payload_mass=0.1, payload_inertia=2e-4, exact_kinetic_energy=True
)
MODELS = {"published": PUBLISHED, "physical": PHYSICAL, "physical_exact": PHYSICAL_EXACT}


def random_state(model, rng, size=None):
    shape = (model.nq,) if size is None else (size, model.nq)
    q = rng.uniform(-np.pi, np.pi, shape)
    q[..., 2:] = rng.normal(0.0, 0.02, q[..., 2:].shape)
    qd = rng.normal(0.0, 2.0, shape)
    return q, qd


@pytest.fixture(params=list(MODELS))
def model(request):
    return MODELS[request.param]


def test_published_constants_match_design_table():
    m = PUBLISHED
    assert m.n_modes == 2
    np.testing.assert_allclose(np.array(m.omega) / (2 * np.pi), [4.716, 14.395])
    np.testing.assert_allclose(m.G, [[1, 0], [0, 1], [0, 5.74], [0, 11.64]])
    np.testing.assert_allclose(
        np.diag(m.K), [0, 0, (2 * np.pi * 4.716) ** 2, (2 * np.pi * 14.395) ** 2]
    )
    np.testing.assert_allclose(
        np.diag(m.D), [0, 0, 2 * 0.07 * 2 * np.pi * 4.716, 2 * 0.03 * 2 * np.pi * 14.395]
    )


def test_from_beam_reproduces_published_constants_within_one_percent():
    fit = FlexarmModel.from_beam()
    pub = PUBLISHED
    for name in ("omega", "phi0p", "phil"):
        np.testing.assert_allclose(getattr(fit, name), getattr(pub, name), rtol=0.01, err_msg=name)
    assert fit.J2t == pytest.approx(pub.J2t, rel=0.01)
    assert fit.h3 == pytest.approx(pub.h3, rel=0.01)
    assert fit.J1t == pytest.approx(pub.J1t, rel=1e-9)
    # The published h_i are l2/l1 times the beam's (unresolved in the source, docs/design.md).
    np.testing.assert_allclose(np.array(pub.h) * pub.l1 / pub.l2, fit.h, rtol=0.02)


def test_mass_matrix_symmetric_positive_definite(model):
    rng = np.random.default_rng(0)
    q, _ = random_state(model, rng, 500)
    M = model.mass_matrix(q)
    # Exact by construction: each off-diagonal pair is assigned one computed value.
    np.testing.assert_allclose(M, np.swapaxes(M, -1, -2), atol=0)
    assert np.linalg.eigvalsh(M).min() > 0
    # Structure (11): identity modal block, no theta2-delta coupling (assigned, not computed).
    np.testing.assert_array_equal(
        M[:, 2:, 2:], np.broadcast_to(np.eye(model.n_modes), M[:, 2:, 2:].shape)
    )
    np.testing.assert_array_equal(M[:, 1, 2:], 0)


def test_batched_matches_scalar(model):
    # The same numpy expressions; a stacked operand may take another reduction order (matmul,
    # einsum) or another ufunc loop (SIMD or scalar, each within 1 ulp): each output differs
    # by its own round-off at most, the accelerations by the solve's too.
    rng = np.random.default_rng(1)
    q, qd = random_state(model, rng, 7)
    tau = rng.normal(size=(7, model.nq))
    batched = [
        model.mass_matrix(q),
        model.coriolis(q, qd),
        model.coriolis_matrix(q, qd),
        model.forward_dynamics(q, qd, tau),
        model.jacobian(q, 2, model.l2 / 3),
    ]
    nq = model.nq
    phi = np.abs(model.mode_shapes(model.l2 / 3))
    jacobian_magnitude = model.l1 + model.l2 / 3 + np.abs(q[:, 2:]) @ phi + phi.max()
    # Roundings: the sums over nq (nq^2) terms, plus 8 for sin or cos and a few products.
    gaps = [
        gap(nq + 8, mass_magnitude(model, q)),
        gap(nq * nq + 8, coriolis_magnitude(model, q, qd)),
        gap(nq + 8, christoffel_magnitude(model, q) * np.abs(qd).sum(-1)),
        acceleration_gap(model, q, qd, tau),
        gap(nq + 8, jacobian_magnitude),
    ]
    for i in range(7):
        single = [
            model.mass_matrix(q[i]),
            model.coriolis(q[i], qd[i]),
            model.coriolis_matrix(q[i], qd[i]),
            model.forward_dynamics(q[i], qd[i], tau[i]),
            model.jacobian(q[i], 2, model.l2 / 3),
        ]
        for b, s, g in zip(batched, single, gaps, strict=True):
            np.testing.assert_allclose(b[i], s, rtol=0, atol=g[i])


def test_mass_matrix_derivatives_match_finite_differences(model):
    rng = np.random.default_rng(2)
    q, _ = random_state(model, rng)
    dM = model.mass_matrix_derivatives(q)
    eps = 1e-6
    for k in range(model.nq):
        e = np.zeros(model.nq)
        e[k] = eps
        fd = (model.mass_matrix(q + e) - model.mass_matrix(q - e)) / (2 * eps)
        np.testing.assert_allclose(dM[k], fd, atol=1e-8)


def test_mdot_minus_2s_is_skew_and_mdot_from_finite_differences(model):
    rng = np.random.default_rng(3)
    for _ in range(20):
        q, qd = random_state(model, rng)
        S = model.coriolis_matrix(q, qd)
        eps = 1e-6
        Mdot_fd = (model.mass_matrix(q + eps * qd) - model.mass_matrix(q - eps * qd)) / (2 * eps)
        N = Mdot_fd - 2 * S
        np.testing.assert_allclose(N, -N.T, atol=1e-7)
        np.testing.assert_allclose(S + S.T, Mdot_fd, atol=1e-7)
        # c = S qd two ways (S then a product, or one einsum): their round-off only.
        c_gap = gap(model.nq**2 + 2 * model.nq + 8, coriolis_magnitude(model, q, qd))
        np.testing.assert_allclose(S @ qd, model.coriolis(q, qd), atol=c_gap)


def test_coriolis_from_lagrangian_by_finite_differences(model):
    """c_i = (Mdot qd)_i - d/dq_i (qd^T M qd / 2), both by finite differences of M."""
    rng = np.random.default_rng(4)
    q, qd = random_state(model, rng)
    eps = 1e-6
    Mdot = (model.mass_matrix(q + eps * qd) - model.mass_matrix(q - eps * qd)) / (2 * eps)
    dT = np.empty(model.nq)
    for i in range(model.nq):
        e = np.zeros(model.nq)
        e[i] = eps
        dT[i] = (model.kinetic_energy(q + e, qd) - model.kinetic_energy(q - e, qd)) / (2 * eps)
    np.testing.assert_allclose(model.coriolis(q, qd), Mdot @ qd - dT, atol=1e-7)
    np.testing.assert_allclose(model.momentum_coriolis_term(q, qd), dT, atol=1e-7)


def test_christoffel_symbols_against_sympy():
    """S from the closed-form published M differentiated symbolically (independent of dM)."""
    th2, d1, d2 = sp.symbols("th2 d1 d2")
    qs = sp.symbols("th1 th2 d1 d2")
    qds = sp.symbols("w1:5")
    m = PUBLISHED
    H = m.h[0] * d1 + m.h[1] * d2
    c, s = sp.cos(th2), sp.sin(th2)
    M = sp.Matrix(
        [
            [
                m.J1t + m.J2t + 2 * m.h3 * c - 2 * H * s,
                m.J2t + m.h3 * c - H * s,
                m.h[0] * c,
                m.h[1] * c,
            ],
            [m.J2t + m.h3 * c - H * s, m.J2t, 0, 0],
            [m.h[0] * c, 0, 1, 0],
            [m.h[1] * c, 0, 0, 1],
        ]
    )
    S = sp.zeros(4, 4)
    for i in range(4):
        for j in range(4):
            S[i, j] = sum(
                sp.Rational(1, 2)
                * (sp.diff(M[i, j], qs[k]) + sp.diff(M[i, k], qs[j]) - sp.diff(M[j, k], qs[i]))
                * qds[k]
                for k in range(4)
            )
    S_fn = sp.lambdify([qs, qds], S, "numpy")
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, qd = random_state(m, rng)
        # Round-off only: each S_ij sums at most 3 nq Christoffel terms times qd_k, each term
        # a product of at most 4 factors (sin, cos: 2 roundings each), in either form.
        S_gap = gap(3 * m.nq + 8, christoffel_magnitude(m, q) * np.abs(qd).sum())
        np.testing.assert_allclose(
            m.coriolis_matrix(q, qd), np.array(S_fn(q, qd), float), atol=S_gap
        )


def _quadrature_kinetic_energy(model, q, qd, link1_inertia):
    """T from the kinematics of every mass element of the arm, by Gauss-Legendre quadrature."""
    beam = model.beam
    x, wq = np.polynomial.legendre.leggauss(200)
    s = 0.5 * model.l2 * (x + 1)
    ds = 0.5 * model.l2 * wq
    eps = 1e-7
    # Velocities of forearm points from the positions (finite differences along qd).
    vel = (model.point(q + eps * qd, 2, s) - model.point(q - eps * qd, 2, s)) / (2 * eps)
    T = 0.5 * link1_inertia * qd[0] ** 2
    T += 0.5 * beam.rho * np.sum(ds * np.sum(vel**2, axis=-1))
    tip_vel = (model.point(q + eps * qd, 2, model.l2) - model.point(q - eps * qd, 2, model.l2)) / (
        2 * eps
    )
    T += 0.5 * beam.payload_mass * tip_vel @ tip_vel
    # Rotations of the hub (at s = 0) and the payload (at s = l2): th1 + th2 + w'(s).
    a_dot = qd[0] + qd[1]
    T += 0.5 * beam.hub_inertia * (a_dot + beam.slope(0.0)[: model.n_modes] @ qd[2:]) ** 2
    T += 0.5 * beam.payload_inertia * (a_dot + beam.slope(model.l2)[: model.n_modes] @ qd[2:]) ** 2
    return T


@pytest.mark.parametrize("n_modes", [1, 2, 4])
def test_mass_matrix_against_kinetic_energy_quadrature(n_modes):
    kw = dict(n_modes=n_modes, payload_mass=0.15, payload_inertia=3e-4, link1_inertia=0.25)
    exact = FlexarmModel.from_beam(exact_kinetic_energy=True, **kw)
    published_style = FlexarmModel.from_beam(**kw)
    rng = np.random.default_rng(6)
    for _ in range(5):
        q, qd = random_state(exact, rng)
        T_quad = _quadrature_kinetic_energy(exact, q, qd, 0.25)
        assert exact.kinetic_energy(q, qd) == pytest.approx(T_quad, rel=1e-8)
        # The published form drops exactly (th1d + th2d)^2 delta^T N delta / 2.
        N = exact.beam.deflection_mass_matrix()[:n_modes, :n_modes]
        dropped = 0.5 * (qd[0] + qd[1]) ** 2 * q[2:] @ N @ q[2:]
        assert published_style.kinetic_energy(q, qd) == pytest.approx(T_quad - dropped, rel=1e-8)


def test_forward_dynamics_matches_dense_solve(model):
    rng = np.random.default_rng(7)
    q, qd = random_state(model, rng, 20)
    tau = rng.normal(size=(20, model.nq))
    qdd = model.forward_dynamics(q, qd, tau)
    rhs = tau - model.coriolis(q, qd) - q @ model.K.T - qd @ model.D.T
    M = model.mass_matrix(q)
    dense = np.linalg.solve(M, rhs[..., None])[..., 0]
    # M and rhs are forward_dynamics' own (the same expressions): only the solves differ,
    # the Schur complement's and LAPACK's, each backward stable (inf-norm, per state).
    bound = solve_gap(model.nq, np.linalg.cond(M, np.inf)) * np.abs(dense).max(axis=-1)
    assert_within(qdd, dense, bound[:, None])


def test_jacobian_matches_finite_differences_of_point(model):
    rng = np.random.default_rng(8)
    q, _ = random_state(model, rng)
    eps = 1e-7
    for link, s in [(1, model.l1), (1, 0.1), (2, 0.0), (2, 0.3), (2, model.l2)]:
        J = model.jacobian(q, link, s)
        for k in range(model.nq):
            e = np.zeros(model.nq)
            e[k] = eps
            fd = (model.point(q + e, link, s) - model.point(q - e, link, s)) / (2 * eps)
            np.testing.assert_allclose(J[:, k], fd, atol=1e-7)


def test_outputs_eq_7_and_8():
    m = PUBLISHED
    q = np.array([0.3, -0.2, 0.01, -0.004])
    np.testing.assert_allclose(m.clamped_angles(q), [0.3, -0.2 + 5.74 * 0.01 - 11.64 * 0.004])
    y = (-1.446 / 0.7 - 5.74) * 0.01 + (1.369 / 0.7 - 11.64) * -0.004
    assert m.tip_deflection(q) == pytest.approx(y)
    # Tip of the forearm: p1 + R(a) (l2, w(l2)) with w(l2) = phi(l2) . delta (published).
    w = -1.446 * 0.01 + 1.369 * -0.004
    a = 0.1
    p = [
        0.3 * np.cos(0.3) + 0.7 * np.cos(a) - w * np.sin(a),
        0.3 * np.sin(0.3) + 0.7 * np.sin(a) + w * np.cos(a),
    ]
    # Round-off only: three terms of at most l1, l2 and |w| (sin, cos: 2 roundings each, a
    # product, two sums), w of two products and a sum with the shapes phil / phi(l2) * phi(l2)
    # (2 roundings), and a = th1 + th2 (1 rounding of |th1| + |th2|, times l2 + |w|).
    magnitude = m.l1 + m.l2 + abs(w) + (abs(q[0]) + abs(q[1])) * (m.l2 + abs(w))
    np.testing.assert_allclose(m.point(q, 2, 0.7), p, atol=gap(10, magnitude))
    # y_tip is the tip deflection angle w(l2)/l2 seen from the clamped direction.
    assert m.tip_deflection(q) == pytest.approx(w / 0.7 + q[1] - m.clamped_angles(q)[1])


def _energy(model, q, qd):
    return model.kinetic_energy(q, qd) + model.potential_energy(q)


@pytest.mark.parametrize("name", ["published", "physical_exact"])
def test_energy_conserved_without_damping_and_input(name):
    base = MODELS[name]
    model = dataclasses.replace(base, zeta=(0.0,) * base.n_modes)
    rng = np.random.default_rng(9)
    q, qd = random_state(model, rng)
    E0 = _energy(model, q, qd)
    u = np.zeros(2)
    for _ in range(2000):
        q, qd = rk4_step(model, q, qd, u, 2e-4)
    assert abs(_energy(model, q, qd) - E0) < 1e-7 * E0


def test_energy_rate_equals_input_power():
    """dE/dt = qd^T (G u + J^T F) - qd^T D qd, along a simulated trajectory (trapezoid)."""
    model = PHYSICAL
    rng = np.random.default_rng(10)
    q, qd = random_state(model, rng)
    dt = 2e-4
    load = [(2, 0.4, np.array([0.7, -1.2]))]
    E_prev = _energy(model, q, qd)
    work = 0.0

    def power(q, qd, u):
        tau = u @ model.G.T + model.contact_generalized_force(q, 2, 0.4, load[0][2])
        return qd @ tau - qd @ model.D @ qd

    for k in range(2500):
        u = np.array([np.sin(3 * k * dt), 0.5 * np.cos(5 * k * dt)])
        p0 = power(q, qd, u)
        q, qd = rk4_step(model, q, qd, u, dt, load)
        work += 0.5 * dt * (p0 + power(q, qd, u))
    E = _energy(model, q, qd)
    assert abs(E - E_prev) > 0.01  # the inputs did work
    assert E - E_prev == pytest.approx(work, rel=1e-4, abs=1e-6)


def test_fixed_step_rk4_agrees_with_tight_scipy_integration():
    """RK4 against DOP853 at rtol 1e-11, torque and a forearm contact held (as in the env).

    At the env's 1 ms the error is ~1e-7; halving the step divides it by ~16 (fourth order).
    """
    model = PUBLISHED
    x0 = np.array([0.2, -0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    u = np.array([0.8, -0.4])
    loads = [(2, 0.5, np.array([0.3, -0.6]))]
    horizon = 1.0

    def rhs(t, x):
        return np.concatenate(state_derivative(model, x[:4], x[4:], u, loads))

    sol = solve_ivp(rhs, (0.0, horizon), x0, method="DOP853", rtol=1e-11, atol=1e-12)
    assert sol.success
    errors = []
    for dt in (1e-3, 5e-4):
        q, qd = x0[:4].copy(), x0[4:].copy()
        for _ in range(round(horizon / dt)):
            q, qd = rk4_step(model, q, qd, u, dt, loads)
        errors.append(np.max(np.abs(np.concatenate([q, qd]) - sol.y[:, -1])))
    assert abs(q[2]) > 1e-4  # the modes were excited
    assert errors[0] < 1e-6
    assert 10 < errors[0] / errors[1] < 20


def test_bad_inputs_raise_with_the_value():
    with pytest.raises(ValueError, match="link must be 1 or 2, got 3"):
        PUBLISHED.point(np.zeros(4), 3, 0.1)
    with pytest.raises(ValueError, match="0.9"):
        PUBLISHED.jacobian(np.zeros(4), 2, 0.9)
    with pytest.raises(ValueError, match="-0.1"):
        PUBLISHED.point(np.zeros(4), 1, -0.1)
    with pytest.raises(ValueError, match="last dimension 4"):
        PUBLISHED.mass_matrix(np.zeros(3))
    with pytest.raises(ValueError, match="J2t"):
        FlexarmModel(J2t=-1.0)
    with pytest.raises(ValueError, match="omega"):
        FlexarmModel(omega=(1.0, float("nan")))
    with pytest.raises(ValueError, match="3 entries"):
        FlexarmModel(omega=(1.0, 2.0, 3.0))


def test_model_is_hashable_comparable_and_picklable():
    import pickle

    m2 = pickle.loads(pickle.dumps(PHYSICAL))
    assert m2 == PHYSICAL
    np.testing.assert_array_equal(
        m2.mass_matrix(np.ones(6) * 0.1), PHYSICAL.mass_matrix(np.ones(6) * 0.1)
    )
    assert hash(FlexarmModel()) == hash(FlexarmModel())
