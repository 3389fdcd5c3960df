"""The compiled kernels against the reference numpy model and integrator.

Every kernel is called with one argument signature only (read-only packed model, 1-D or
batched C-contiguous arrays; C and n vary without recompiling), so with numba's cache the
suite compiles once per kernel on a fresh checkout and not at all afterwards.
"""

import numpy as np
import pytest
from roundoff import (
    acceleration_gap,
    assert_within,
    coriolis_magnitude,
    force_magnitude,
    gamma,
    gap,
    mass_magnitude,
    rk4_gap,
)

from flexarm_gym import FlexarmModel
from flexarm_gym.dynamics import kernels as K
from flexarm_gym.numpy_reference.integrators import generalized_force, rk4_step

MODELS = {
    "published": FlexarmModel(),
    "physical": FlexarmModel.from_beam(n_modes=4, payload_mass=0.1, payload_inertia=2e-4),
    "exact": FlexarmModel.from_beam(n_modes=3, exact_kinetic_energy=True),
}
PACKED = {name: K.pack_model(model) for name, model in MODELS.items()}
DT = 1e-3


@pytest.fixture(params=list(MODELS))
def name(request):
    return request.param


def random_state(model, rng):
    q = rng.uniform(-np.pi, np.pi, model.nq)
    q[2:] = rng.normal(0.0, 0.02, model.n_modes)
    qd = rng.normal(0.0, 2.0, model.nq)
    return q, qd


def contact_sets(model, rng):
    """0, 1 and 2 contacts: upper link, interior forearm point, tip, and pairs of them."""

    def force():
        return rng.normal(0.0, 5.0, 2)

    upper = (1, 0.6 * model.l1, force())
    interior = (2, 0.37 * model.l2, force())
    tip = (2, model.l2, force())
    return [[], [upper], [interior], [tip], [upper, tip], [interior, tip], [upper, interior]]


def run_gap(model, Q, V, U, loads, n_steps):
    """rk4_gap (q_gap, v_gap) of n_steps RK4 steps through the states Q, V (k, nq) visited."""
    rows = list(zip(Q, U, loads, strict=True))
    tau = np.stack([generalized_force(model, q, u, lo) for q, u, lo in rows])
    size = np.array([force_magnitude(model, q, u, lo) for q, u, lo in rows])
    accel = acceleration_gap(model, Q, V, tau, tau_magnitude=size).max()
    qdd = np.abs(model.forward_dynamics(Q, V, tau)).max()
    return rk4_gap(n_steps, DT, np.abs(Q).max(), np.abs(V).max(), qdd, accel, max(model.omega))


def test_pack_model(name):
    model, km = MODELS[name], PACKED[name]
    assert km.nq == model.nq and km.n_modes == model.n_modes
    s = km.scalars
    assert list(s) == [model.l1, model.l2, model.J1t, model.J2t, model.h3, *model.joint_damping]
    # Exact by construction: pack_model copies the model's arrays, whose K and D diagonals are
    # these same expressions.
    np.testing.assert_array_equal(km.h, model.h)
    np.testing.assert_array_equal(km.stiffness, np.square(model.omega))
    np.testing.assert_allclose(km.damping, 2 * np.array(model.zeta) * model.omega, rtol=1e-15)
    np.testing.assert_array_equal(km.phi0p, model.phi0p)
    np.testing.assert_array_equal(km.N, model.deflection_mass)
    assert np.any(km.N != 0) == model.exact_kinetic_energy
    for arr in km.args:
        assert arr.dtype == np.float64 and arr.flags.c_contiguous and not arr.flags.writeable


def test_accelerations_match_forward_dynamics(name):
    model, km = MODELS[name], PACKED[name]
    rng = np.random.default_rng(10)
    out = np.empty(model.nq)
    for loads in contact_sets(model, rng):
        contacts = K.pack_loads(model, loads)
        for _ in range(10):
            q, qd = random_state(model, rng)
            u = rng.normal(0.0, 2.0, 2)
            K.accelerations(km.args, (q, qd, u), contacts, out)
            tau = generalized_force(model, q, u, loads)
            # Closed form against the model's einsums and solve: their round-off only.
            size = force_magnitude(model, q, u, loads)
            bound = acceleration_gap(model, q, qd, tau, tau_magnitude=size)
            np.testing.assert_allclose(out, model.forward_dynamics(q, qd, tau), rtol=0, atol=bound)


def test_padding_and_zero_forces_are_ignored():
    model, km = MODELS["physical"], PACKED["physical"]
    rng = np.random.default_rng(11)
    q, qd = random_state(model, rng)
    u = np.array([0.3, -0.2])
    loads = [(2, 0.5, np.array([2.0, -1.0]))]
    expected = np.empty(model.nq)
    K.accelerations(km.args, (q, qd, u), K.pack_loads(model, loads), expected)
    link, s, phi, force = K.pack_loads(model, loads + [(1, 0.1, np.zeros(2))], slots=4)
    force[3] = [7.0, 7.0]  # a force in an unused slot (link 0) does nothing
    out = np.empty(model.nq)
    K.accelerations(km.args, (q, qd, u), (link, s, phi, force), out)
    np.testing.assert_array_equal(out, expected)


def test_rk4_step_matches_reference_integrator(name):
    model, km = MODELS[name], PACKED[name]
    rng = np.random.default_rng(12)
    for loads in contact_sets(model, rng):
        contacts = K.pack_loads(model, loads)
        q, qd = random_state(model, rng)
        u = rng.normal(0.0, 2.0, 2)
        q_ref, qd_ref = q.copy(), qd.copy()
        visited = [(q_ref, qd_ref)]
        for step in range(1, 6):
            q_ref, qd_ref = rk4_step(model, q_ref, qd_ref, u, DT, loads)
            K.rk4_step(km.args, (q, qd, u), contacts, DT)  # in place
            visited.append((q_ref, qd_ref))
            Q, V = (np.array(x) for x in zip(*visited, strict=True))
            q_gap, v_gap = run_gap(model, Q, V, [u] * len(Q), [loads] * len(Q), step)
            np.testing.assert_allclose(q, q_ref, rtol=0, atol=q_gap)
            np.testing.assert_allclose(qd, qd_ref, rtol=0, atol=v_gap)


def batch_inputs(model, rng, n_envs=17, slots=2):
    q = np.empty((n_envs, model.nq))
    qd = np.empty((n_envs, model.nq))
    u = rng.normal(0.0, 2.0, (n_envs, 2))
    link = np.empty((n_envs, slots), np.int64)
    s = np.empty((n_envs, slots))
    phi = np.empty((n_envs, slots, model.n_modes))
    force = np.empty((n_envs, slots, 2))
    sets = contact_sets(model, rng)
    loads = []
    for e in range(n_envs):
        q[e], qd[e] = random_state(model, rng)
        loads.append(sets[e % len(sets)])
        link[e], s[e], phi[e], force[e] = K.pack_loads(model, loads[-1], slots)
    return q, qd, u, (link, s, phi, force), loads


def test_batch_matches_single_and_reference(name):
    model, km = MODELS[name], PACKED[name]
    rng = np.random.default_rng(13)
    q, qd, u, contacts, loads = batch_inputs(model, rng)
    q_single, qd_single = q.copy(), qd.copy()
    q_ref, qd_ref = q.copy(), qd.copy()
    visited = [(q.copy(), qd.copy())]
    for _ in range(3):
        K.rk4_step_batch(km.args, (q, qd, u), contacts, DT)
        for e in range(q.shape[0]):
            K.rk4_step(
                km.args, (q_single[e], qd_single[e], u[e]), tuple(c[e] for c in contacts), DT
            )
            q_ref[e], qd_ref[e] = rk4_step(model, q_ref[e], qd_ref[e], u[e], DT, loads[e])
        visited.append((q_ref.copy(), qd_ref.copy()))
    # Exact by construction: the batch runs the single step's compiled code (_integrate,
    # inlined in both) on each env's row in turn, the same operations in the same order.
    np.testing.assert_allclose(q, q_single, rtol=1e-15, atol=0)
    np.testing.assert_allclose(qd, qd_single, rtol=1e-15, atol=0)
    for e in range(q.shape[0]):
        Q, V = (np.array([x[e] for x in states]) for states in zip(*visited, strict=True))
        q_gap, v_gap = run_gap(model, Q, V, [u[e]] * len(Q), [loads[e]] * len(Q), 3)
        np.testing.assert_allclose(q[e], q_ref[e], rtol=0, atol=q_gap)
        np.testing.assert_allclose(qd[e], qd_ref[e], rtol=0, atol=v_gap)


def test_momentum_terms_match_model(name):
    """The monitor's momentum rows (beta = S^T qd and p = M qd) against the numpy model."""
    model, km = MODELS[name], PACKED[name]
    rng = np.random.default_rng(14)
    q, qd, *_ = batch_inputs(model, rng)
    beta = np.empty_like(q)
    p = np.empty_like(q)
    K._momentum_rows(km.scalars, km.h, km.N, q, qd, beta, p)
    # Closed forms against the model's einsums: their round-off only (beta = qd^T dM qd / 2 is
    # within c's bound, p = M qd sums nq entries of M times qd).
    nq = model.nq
    beta_gap = gap(nq * nq + 8, coriolis_magnitude(model, q, qd))
    p_gap = gap(2 * nq + 8, mass_magnitude(model, q) * np.abs(qd).sum(axis=-1))
    assert_within(beta, model.momentum_coriolis_term(q, qd), beta_gap[:, None])
    assert_within(p, model.generalized_momentum(q, qd), p_gap[:, None])
    # Either output may be skipped (no rows): the other is the same bit for bit.
    beta_only = np.empty_like(q)
    K._momentum_rows(km.scalars, km.h, km.N, q, qd, beta_only, beta_only[:0])
    np.testing.assert_array_equal(beta_only, beta)
    p_only = np.empty_like(q)
    K._momentum_rows(km.scalars, km.h, km.N, q, qd, p_only[:0], p_only)
    np.testing.assert_array_equal(p_only, p)


def test_pack_loads_validates():
    model = MODELS["published"]
    link, s, phi, force = K.pack_loads(model, [(2, model.l2, [1.0, 2.0])], slots=3)
    np.testing.assert_array_equal(link, [2, 0, 0])
    # mode_shapes(l2) = phi(l2) * (phil / phi(l2)), phi(l2) one evaluation: 2 roundings of phil.
    np.testing.assert_allclose(phi[0], model.phil, rtol=gamma(2), atol=0)
    np.testing.assert_array_equal(force, [[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]])
    assert link.dtype == np.int64 and phi.shape == (3, 2)
    with pytest.raises(ValueError, match="slots"):
        K.pack_loads(model, [(1, 0.1, [0.0, 1.0])] * 2, slots=1)
    with pytest.raises(ValueError, match="link"):
        K.pack_loads(model, [(3, 0.1, [0.0, 1.0])])
    with pytest.raises(ValueError, match="arc length"):
        K.pack_loads(model, [(1, 0.5, [0.0, 1.0])])
