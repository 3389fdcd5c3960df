"""Tests of the pinned-hub Euler-Bernoulli beam eigenproblem (flexarm_gym.dynamics.beam)."""

import math

import numpy as np
import pytest
import scipy.linalg
from roundoff import gap
from scipy.integrate import quad_vec

from flexarm_gym.dynamics.beam import MAX_MODES, QUADRATURE_POINTS, BeamModes, solve_beam_modes

# The fit of the published Flexarm (docs/design.md, section 1).
RHO, EI, L2, JH = 2.637, 2.443, 0.7, 1.28e-3
L1 = 0.3

CASES = {
    "flexarm": dict(hub_inertia=JH),
    "pinned_free": dict(),
    "hub_payload": dict(hub_inertia=0.05, payload_mass=0.5, payload_inertia=0.01),
    "heavy_payload": dict(hub_inertia=2.0, payload_mass=8.0, payload_inertia=0.2),
    "inertia_only": dict(payload_inertia=0.03),
}


def modes_for(case, n):
    return solve_beam_modes(RHO, EI, L2, n_modes=n, **CASES[case])


@pytest.fixture(scope="module")
def flexarm():
    return solve_beam_modes(RHO, EI, L2, hub_inertia=JH, n_modes=2)


def fe_modes(rho, ei, length, jh, mp, jp, n_el=60):
    """Independent check: Hermite cubic finite elements of the same pinned beam.

    Returns the FE frequencies of the flexible modes and, per mode, a bound on the relative
    round-off of each computed frequency: the eigen-solve is backward stable, so to first
    order a computed eigenvalue lam of (K, M) with M-normalized eigenvector x is off by at
    most n * eps * (|K| + lam |M|) * |x|^2 (2-norms), and omega = sqrt(lam) halves it.
    """
    h = length / n_el
    k = ei / h**3 * np.array(
        [[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
         [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]]
    )  # fmt: skip
    m = rho * h / 420 * np.array(
        [[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
         [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]]
    )  # fmt: skip
    nd = 2 * (n_el + 1)
    kk, mm = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(n_el):
        sl = slice(2 * e, 2 * e + 4)
        kk[sl, sl] += k
        mm[sl, sl] += m
    mm[1, 1] += jh
    mm[-2, -2] += mp
    mm[-1, -1] += jp
    stiffness, mass = kk[1:, 1:], mm[1:, 1:]  # w(0) = 0 removed
    w2, x = scipy.linalg.eigh(stiffness, mass)
    eps = np.finfo(float).eps
    norm_k, norm_m = np.linalg.norm(stiffness, 2), np.linalg.norm(mass, 2)
    bound = stiffness.shape[0] * eps * (norm_k + np.abs(w2) * norm_m) * (x**2).sum(axis=0)
    rel_roundoff = bound / np.abs(w2) / 2
    return np.sqrt(np.abs(w2[1:])), rel_roundoff[1:]  # drop the rigid rotation


# --- the published fit ---------------------------------------------------------------


def test_published_fit(flexarm):
    assert flexarm.n_modes == 2
    np.testing.assert_allclose(flexarm.frequency_hz, [4.716, 14.395], rtol=6e-3)
    np.testing.assert_allclose(flexarm.slope_at_hub, [5.74, 11.64], rtol=6e-3)
    np.testing.assert_allclose(flexarm.tip_shape, [-1.446, 1.369], rtol=6e-3)
    # The physical model's own h1, h2 (DESIGN: 0.144 and 0.054).
    np.testing.assert_allclose(L1 * flexarm.mass_moments(), [0.144, 0.054], rtol=1e-2)


def test_published_rigid_parameters():
    j2t = RHO * L2**3 / 3 + JH
    h3 = L1 * RHO * L2**2 / 2
    assert j2t == pytest.approx(0.303, rel=1e-2)
    assert h3 == pytest.approx(0.195, rel=1e-2)


def test_deflection_mass_matrix(flexarm):
    n = flexarm.deflection_mass_matrix()
    assert n.shape == (2, 2)
    np.testing.assert_allclose(n, n.T, atol=1e-14)
    # Full operator minus the hub term (no payload here).
    expected = np.eye(2) - JH * np.outer(flexarm.slope_at_hub, flexarm.slope_at_hub)
    np.testing.assert_allclose(n, expected, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(n) > 0)


# --- the eigenproblem ------------------------------------------------------------------


def bc_residuals(m):
    """Relative residuals of the three boundary conditions, shape (3, n)."""
    w2 = m.omega**2
    phi, d1, d2, d3 = (m.derivative(m.length, k) for k in range(4))
    h1, h2 = m.derivative(0.0, 1), m.derivative(0.0, 2)
    # Scale of each condition: its terms plus the natural size of EI phi'' (or phi''').
    grid = np.linspace(0.0, m.length, 201)
    phimax = np.abs(m.shape(grid)).max(axis=0)
    ref2, ref3 = m.EI * m.wavenumber**2 * phimax, m.EI * m.wavenumber**3 * phimax
    hub = m.EI * h2 + m.hub_inertia * w2 * h1
    tip_i = m.EI * d2 - m.payload_inertia * w2 * d1
    tip_m = m.EI * d3 + m.payload_mass * w2 * phi
    return np.array([
        np.abs(hub) / (abs(m.EI * h2) + abs(m.hub_inertia * w2 * h1) + ref2),
        np.abs(tip_i) / (abs(m.EI * d2) + abs(m.payload_inertia * w2 * d1) + ref2),
        np.abs(tip_m) / (abs(m.EI * d3) + abs(m.payload_mass * w2 * phi) + ref3),
    ])  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_boundary_conditions(case):
    m = modes_for(case, 6)
    assert bc_residuals(m).max() < 1e-8
    # Exact by construction: every basis function vanishes at s = 0 as a - a or 0 * a.
    np.testing.assert_allclose(m.shape(0.0), 0.0, atol=1e-12)


def test_boundary_conditions_max_modes():
    m = modes_for("hub_payload", MAX_MODES)
    assert m.n_modes == MAX_MODES
    assert bc_residuals(m).max() < 1e-8


@pytest.mark.parametrize("case", list(CASES))
def test_orthonormality(case):
    m = modes_for(case, 6)
    np.testing.assert_allclose(m.modal_mass_matrix(), np.eye(6), atol=1e-9)


def test_orthonormality_max_modes():
    m = modes_for("hub_payload", MAX_MODES)
    np.testing.assert_allclose(m.modal_mass_matrix(), np.eye(MAX_MODES), atol=1e-9)
    k = m.stiffness_matrix() / np.outer(m.omega, m.omega)
    np.testing.assert_allclose(k, np.eye(MAX_MODES), atol=1e-9)


@pytest.mark.parametrize("case", ["flexarm", "hub_payload"])
def test_stiffness_matrix_independent_quadrature(case):
    m = modes_for(case, 6)
    k_quad, _ = quad_vec(
        lambda s: m.EI * np.outer(m.curvature(s), m.curvature(s)), 0.0, m.length,
        epsabs=0.0, epsrel=1e-12, limit=200,
    )  # fmt: skip
    scale = np.outer(m.omega, m.omega)
    np.testing.assert_allclose(k_quad / scale, np.eye(6), atol=1e-7)
    np.testing.assert_allclose(m.stiffness_matrix() / scale, np.eye(6), atol=1e-7)
    np.testing.assert_allclose(m.stiffness_matrix(), k_quad, atol=1e-7 * scale.max())


def test_mass_moments_independent_quadrature():
    m = modes_for("hub_payload", 6)
    by_quad, _ = quad_vec(lambda s: m.rho * m.shape(s), 0.0, m.length, epsrel=1e-12)
    np.testing.assert_allclose(m.mass_moments(), by_quad + m.payload_mass * m.tip_shape,
                               rtol=1e-9, atol=1e-12)  # fmt: skip
    # Integrating EI phi'''' = rho w^2 phi once: the moment equals -EI phi'''(0) / w^2.
    np.testing.assert_allclose(m.mass_moments(), -m.EI * m.derivative(0.0, 3) / m.omega**2,
                               rtol=1e-8, atol=1e-12)  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_rotation_moments_vanish(case):
    m = modes_for(case, 6)
    scale = math.sqrt(m.rho * m.length**3 / 3 + m.payload_mass * m.length**2
                      + m.payload_inertia + m.hub_inertia)  # fmt: skip
    # A moment over scale is a mode's product with the normalized rigid rotation under the
    # mass operator: as small as the modes' orthonormality (1e-9, test_orthonormality), plus
    # the quadrature's round-off (sums of QUADRATURE_POINTS terms and three more).
    t, w = np.polynomial.legendre.leggauss(QUADRATURE_POINTS)
    s, w = 0.5 * m.length * (t + 1.0), 0.5 * m.length * w
    terms = (m.rho * (w * s) @ np.abs(m.shape(s)) + m.payload_mass * m.length * np.abs(m.tip_shape)
             + m.payload_inertia * np.abs(m.slope(m.length)) + m.hub_inertia * np.abs(m.slope_at_hub))  # fmt: skip
    bound = 1e-9 * scale + gap(QUADRATURE_POINTS + 4, terms)
    assert np.all(np.abs(m.rotation_moments()) < bound)


@pytest.mark.parametrize("case", list(CASES))
def test_frequencies_increase_and_dispersion(case):
    m = modes_for(case, 8)
    assert np.all(np.diff(m.omega) > 0)
    assert np.all(m.omega > 0)
    # Exact by construction: omega and frequency_hz are these same expressions.
    np.testing.assert_allclose(m.omega, np.sqrt(m.EI / m.rho) * m.wavenumber**2, rtol=1e-14)
    np.testing.assert_allclose(m.frequency_hz, m.omega / (2 * np.pi), rtol=1e-14)


@pytest.mark.parametrize("case", list(CASES))
def test_agrees_with_finite_elements(case):
    """No root is missed or duplicated: compare with an independent FE model."""
    kw = CASES[case]
    m = modes_for(case, 6)
    fe, fe_roundoff = fe_modes(RHO, EI, L2, kw.get("hub_inertia", 0.0), kw.get("payload_mass", 0.0),
                               kw.get("payload_inertia", 0.0))  # fmt: skip
    fe, fe_roundoff = fe[:6], fe_roundoff[:6]
    # 60 cubic elements: the discretisation error of the first six modes is below 2e-5.
    np.testing.assert_allclose(m.omega, fe, rtol=2e-5)
    # Consistent-mass FE frequencies are upper bounds (Rayleigh-Ritz). The bound is checked to
    # the FE solve's round-off (fe_modes) plus the analytic root's (brentq, rtol 1e-15): for
    # the low modes the discretisation gap (~1e-9) is below that round-off, and only the
    # higher modes, whose gap is ~1e-6, test the sign.
    analytic_roundoff = 1e-15 + 4 * np.finfo(float).eps
    assert np.all(m.omega <= fe * (1 + fe_roundoff + analytic_roundoff))


def test_slope_sign_convention():
    for case in CASES:
        assert np.all(modes_for(case, 6).slope_at_hub > 0)


# --- limits ----------------------------------------------------------------------------


def test_clamped_free_limit():
    m = solve_beam_modes(RHO, EI, L2, hub_inertia=1e8 * RHO * L2**3, n_modes=3)
    np.testing.assert_allclose(m.wavenumber * L2, [1.8751041, 4.6940911, 7.8547574], rtol=1e-6)


def test_pinned_free_limit():
    m = solve_beam_modes(RHO, EI, L2, hub_inertia=0.0, n_modes=3)
    np.testing.assert_allclose(m.wavenumber * L2, [3.9266023, 7.0685827, 10.2101761], rtol=1e-7)
    assert np.abs(m.curvature(0.0)).max() < 1e-9 * np.abs(m.curvature(L2 / 2)).max()


def test_hub_inertia_interpolates_limits():
    x1 = [solve_beam_modes(RHO, EI, L2, hub_inertia=j, n_modes=1).wavenumber[0] * L2
          for j in (0.0, 1e-3, 1e-2, 1e-1, 1.0, 1e3)]  # fmt: skip
    assert np.all(np.diff(x1) < 0)
    assert 1.8751 < x1[-1] < x1[0] < 3.9267


# --- evaluation ------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["flexarm", "hub_payload", "heavy_payload"])
def test_derivatives_by_finite_differences(case):
    m = modes_for(case, 6)
    s = np.linspace(0.01, m.length - 0.01, 37)
    h = 1e-5 * m.length
    pairs = [
        (m.shape, m.slope),
        (m.slope, m.curvature),
        (m.curvature, lambda t: m.derivative(t, 3)),
    ]
    for f, deriv in pairs:
        fd = (f(s + h) - f(s - h)) / (2 * h)
        exact = deriv(s)
        assert np.abs(fd - exact).max() < 1e-6 * np.abs(exact).max()


def test_output_shapes(flexarm):
    assert flexarm.shape(0.3).shape == (2,)
    assert flexarm.slope(np.float64(0.3)).shape == (2,)
    assert flexarm.curvature(np.zeros((4, 5))).shape == (4, 5, 2)
    assert flexarm.shape([0.0, 0.7]).shape == (2, 2)
    assert flexarm.mass_moments().shape == (2,)
    assert flexarm.rotation_moments().shape == (2,)
    for mat in (flexarm.deflection_mass_matrix(), flexarm.modal_mass_matrix(),
                flexarm.stiffness_matrix()):  # fmt: skip
        assert mat.shape == (2, 2)
    assert flexarm.coefficients.shape == (2, 3)
    s = np.array([0.1, 0.5])
    # The same arguments; an array may take numpy's SIMD sin and exp (each within 1 ulp) and
    # another order of the 3-term sum: ~10 roundings of basis functions bounded by 2 (both
    # modes use the exp basis) times the basis coefficients.
    bound = gap(10, 2 * np.abs(flexarm._basis_coefficients).sum(axis=1)).max()
    np.testing.assert_allclose(flexarm.shape(s)[1], flexarm.shape(0.5), rtol=0, atol=bound)


@pytest.mark.parametrize("case", ["flexarm", "heavy_payload"])
def test_public_coefficients_reproduce_shapes(case):
    m = modes_for(case, 4)
    s = np.linspace(0.0, m.length, 11)
    bs = s[:, None] * m.wavenumber
    a, b, c = m.coefficients.T
    phi = a * np.sin(bs) + b * (np.cos(bs) - np.cosh(bs)) + c * np.sinh(bs)
    np.testing.assert_allclose(phi, m.shape(s), atol=1e-9 * np.abs(phi).max())


def test_direct_construction_from_public_fields():
    m = modes_for("hub_payload", 4)
    again = BeamModes(m.rho, m.EI, m.length, m.hub_inertia, m.payload_mass, m.payload_inertia,
                      m.wavenumber, m.omega, m.coefficients)  # fmt: skip
    s = np.linspace(0.0, m.length, 9)
    np.testing.assert_allclose(again.shape(s), m.shape(s), atol=1e-10)
    np.testing.assert_allclose(again.modal_mass_matrix(), np.eye(4), atol=1e-9)


def test_arrays_are_read_only(flexarm):
    with pytest.raises(ValueError):
        flexarm.omega[0] = 1.0


def test_s_out_of_range(flexarm):
    with pytest.raises(ValueError, match="s must lie"):
        flexarm.shape(-0.01)
    with pytest.raises(ValueError, match="s must lie"):
        flexarm.slope(np.array([0.2, 0.71]))
    with pytest.raises(ValueError, match="order"):
        flexarm.derivative(0.2, 4)


# --- input validation -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("rho", 0.0), ("rho", -1.0), ("rho", math.nan), ("rho", "heavy"),
        ("EI", 0.0), ("EI", math.inf),
        ("length", -0.7), ("length", None),
        ("hub_inertia", -1e-3), ("hub_inertia", math.nan),
        ("payload_mass", -0.1), ("payload_mass", math.inf),
        ("payload_inertia", -1e-6), ("payload_inertia", True),
        ("n_modes", 0), ("n_modes", MAX_MODES + 1), ("n_modes", 2.0), ("n_modes", "2"),
        ("n_modes", True),
    ],
)  # fmt: skip
def test_bad_inputs(name, value):
    kwargs = dict(rho=RHO, EI=EI, length=L2, hub_inertia=JH, payload_mass=0.0,
                  payload_inertia=0.0, n_modes=2)  # fmt: skip
    kwargs[name] = value
    with pytest.raises(ValueError, match=name):
        solve_beam_modes(**kwargs)


def test_accepts_numpy_scalars():
    m = solve_beam_modes(np.float64(RHO), EI, L2, hub_inertia=np.float32(0.0), n_modes=np.int64(3))
    assert m.n_modes == 3
