"""Unconstrained (pinned-hub) modes of a uniform Euler-Bernoulli forearm.

Physics
-------
The forearm is a uniform Euler-Bernoulli beam of length ``l`` [m], linear density
``rho`` [kg/m] and bending stiffness ``EI`` [N m^2]. It is pinned at ``s = 0`` to a hub
of inertia ``Jh`` [kg m^2] that is free to rotate, and carries a tip payload of mass
``mp`` [kg] and inertia ``Jp`` [kg m^2] at ``s = l``. Free vibration about the rigid
rotation is ``w(s, t) = phi(s) cos(omega t)`` with ``EI phi'''' = rho omega^2 phi``, so

    phi(s) = A sin(bs) + B (cos(bs) - cosh(bs)) + C sinh(bs),   b^4 = omega^2 rho / EI,

which satisfies ``phi(0) = 0``. The remaining boundary conditions are

    EI phi''(0)  = -Jh omega^2 phi'(0)     (hub inertia)
    EI phi''(l)  =  Jp omega^2 phi'(l)     (tip inertia)
    EI phi'''(l) = -mp omega^2 phi(l)      (tip mass)

With these signs every mode is orthogonal to the rigid rotation ``s`` under the whole
mass operator, and the modes are normalized to unit modal mass:

    int_0^l rho phi_i phi_j ds + mp phi_i(l) phi_j(l) + Jp phi_i'(l) phi_j'(l)
        + Jh phi_i'(0) phi_j'(0) = delta_ij,

with the sign chosen so that ``phi_i'(0) > 0``. Units: modal coordinates ``delta`` are in
kg^1/2 m, ``phi`` (and the coefficients A, B, C) in kg^-1/2, ``phi'`` in kg^-1/2 m^-1,
``phi''`` in kg^-1/2 m^-2, ``b`` in 1/m and ``omega`` in rad/s.

Numerics
--------
The eigenvalues are the nonzero roots ``x = b l`` of the 3x3 boundary-condition
determinant (the rigid mode ``x = 0`` is excluded). Two bases of the solutions with
``phi(0) = 0`` keep the determinant well scaled:

* ``x <= 2``: Krylov functions written as power series in ``lambda = x^4`` (regular at
  ``x = 0``; the first column is divided by ``lambda``, which removes the rigid root);
* ``x > 2``: ``sin(bs)``, ``exp(-b(l - s)) - exp(-bl) cos(bs)`` and ``exp(-bs) - cos(bs)``,
  all bounded by 2 on the beam, so nothing grows like ``cosh(bl)``.

Each row of the matrix is scaled to unit norm. The determinant is scanned on a fine
grid of ``x`` for sign changes, each bracket is refined with :func:`scipy.optimize.brentq`
and kept only if the matrix is numerically singular there (this rejects sign changes
that are not roots); the coefficients are the SVD null vector. Mode shapes are evaluated
in the basis they were found in, and integrals use Gauss-Legendre quadrature with
:data:`QUADRATURE_POINTS` nodes, exact to round-off for every supported mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq

from flexarm_gym.validation import is_real_number

__all__ = ["MAX_MODES", "QUADRATURE_POINTS", "BeamModes", "solve_beam_modes"]

MAX_MODES = 20
"""Largest ``n_modes`` accepted by :func:`solve_beam_modes`.

At this count the modal mass and stiffness matrices are I and diag(omega^2) to about
1e-13 and the boundary conditions hold to about 1e-10 relative (see tests/test_beam.py).
"""

QUADRATURE_POINTS = 256
"""Gauss-Legendre nodes used for the modal integrals."""

_SERIES_SWITCH = 2.0  # b l at and below which the power-series basis is used
_SERIES_TERMS = 12  # terms of the Krylov series; exact to round-off for x <= 3
_SCAN_STEP = 0.01  # grid step of the root scan in b l
_SINGULAR_TOL = 1e-8  # sigma_min / sigma_max accepted at a root
_S_TOL = 1e-9  # relative tolerance on 0 <= s <= l

_SERIES_COEFS = np.array(
    [[1.0 / math.factorial(4 * k + j) for k in range(_SERIES_TERMS)] for j in range(4)]
)


def _krylov_series(y: np.ndarray) -> np.ndarray:
    """Evaluate F_j(y) = sum_k y^k / (4k + j)! for j = 0..3.

    Args:
        y: Argument ``(b s)^4``, any shape.

    Returns:
        Array of shape ``(4,) + y.shape``.
    """
    y = np.asarray(y, dtype=float)
    out = np.empty((4,) + y.shape)
    for j in range(4):
        acc = np.full(y.shape, _SERIES_COEFS[j, -1])
        for k in range(_SERIES_TERMS - 2, -1, -1):
            acc = acc * y + _SERIES_COEFS[j, k]
        out[j] = acc
    return out


def _series_basis(x: ArrayLike, xi: ArrayLike, order: int) -> np.ndarray:
    """Evaluate d^k/dxi^k of the series basis (xi F1, xi^2 F2, xi^3 F3).

    Args:
        x: Dimensionless wavenumber ``b l``.
        xi: Dimensionless abscissa ``s / l``; broadcast against ``x``.
        order: Derivative order 0..3 with respect to ``xi``.

    Returns:
        Array of shape ``broadcast(x, xi).shape + (3,)``.
    """
    x, xi = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(xi, dtype=float))
    lam = x**4
    f0, f1, f2, f3 = _krylov_series(lam * xi**4)
    zero = np.zeros_like(xi)
    if order == 0:
        cols = (xi * f1, xi**2 * f2, xi**3 * f3)
    elif order == 1:
        cols = (f0, xi * f1, xi**2 * f2)
    elif order == 2:
        cols = (lam * xi**3 * f3, f0, xi * f1)
    elif order == 3:
        cols = (lam * xi**2 * f2, lam * xi**3 * f3, f0)
    else:
        raise ValueError(f"order must be 0, 1, 2 or 3, got {order!r}")
    return np.stack(cols, axis=-1) + zero[..., None]


def _exp_basis(x: ArrayLike, xi: ArrayLike, order: int) -> np.ndarray:
    """Evaluate d^k/dxi^k of the bounded basis used for ``b l > 2``.

    The basis is ``sin z``, ``exp(z - x) - exp(-x) cos z`` and ``exp(-z) - cos z`` with
    ``z = x xi``; each vanishes at ``xi = 0``.

    Args:
        x: Dimensionless wavenumber ``b l``.
        xi: Dimensionless abscissa ``s / l`` in [0, 1]; broadcast against ``x``.
        order: Derivative order 0..3 with respect to ``xi``.

    Returns:
        Array of shape ``broadcast(x, xi).shape + (3,)``.
    """
    x, xi = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(xi, dtype=float))
    z = x * xi
    sn, cs = np.sin(z), np.cos(z)
    ep, em, ex = np.exp(z - x), np.exp(-z), np.exp(-x)
    if order == 0:
        cols = (sn, ep - ex * cs, em - cs)
    elif order == 1:
        cols = (cs, ep + ex * sn, -em + sn)
    elif order == 2:
        cols = (-sn, ep + ex * cs, em + cs)
    elif order == 3:
        cols = (-cs, ep - ex * sn, -em - sn)
    else:
        raise ValueError(f"order must be 0, 1, 2 or 3, got {order!r}")
    return np.stack(cols, axis=-1) * (x**order)[..., None]


def _series_bc_matrix(x: np.ndarray, jh: float, jp: float, mu: float) -> np.ndarray:
    """Boundary-condition matrix in the series basis, first column divided by x^4.

    Args:
        x: Dimensionless wavenumbers ``b l``, shape ``(m,)``.
        jh: Hub inertia ratio ``Jh / (rho l^3)``.
        jp: Payload inertia ratio ``Jp / (rho l^3)``.
        mu: Payload mass ratio ``mp / (rho l)``.

    Returns:
        Row-normalized matrices, shape ``(m, 3, 3)``.
    """
    lam = np.asarray(x, dtype=float) ** 4
    f0, f1, f2, f3 = _krylov_series(lam)
    one, zero = np.ones_like(lam), np.zeros_like(lam)
    mat = np.stack(
        [
            np.stack([jh * one, one, zero], axis=-1),
            np.stack([f3 - jp * f0, f0 - jp * lam * f1, f1 - jp * lam * f2], axis=-1),
            np.stack([f2 + mu * f1, lam * (f3 + mu * f2), f0 + mu * lam * f3], axis=-1),
        ],
        axis=-2,
    )
    return mat / np.linalg.norm(mat, axis=-1, keepdims=True)


def _exp_bc_matrix(x: np.ndarray, jh: float, jp: float, mu: float) -> np.ndarray:
    """Boundary-condition matrix in the bounded exponential basis.

    Args:
        x: Dimensionless wavenumbers ``b l``, shape ``(m,)``.
        jh: Hub inertia ratio ``Jh / (rho l^3)``.
        jp: Payload inertia ratio ``Jp / (rho l^3)``.
        mu: Payload mass ratio ``mp / (rho l)``.

    Returns:
        Row-normalized matrices, shape ``(m, 3, 3)``.
    """
    x = np.asarray(x, dtype=float)
    lam = (x**4)[..., None]
    d0, d1, d2, d3 = (_exp_basis(x, 1.0, k) for k in range(4))
    hub = _exp_basis(x, 0.0, 2) + jh * lam * _exp_basis(x, 0.0, 1)
    mat = np.stack([hub, d2 - jp * lam * d1, d3 + mu * lam * d0], axis=-2)
    return mat / np.linalg.norm(mat, axis=-1, keepdims=True)


def _bc_matrix(x: np.ndarray, series: bool, ratios: tuple[float, float, float]) -> np.ndarray:
    """Dispatch to the boundary-condition matrix of the requested basis."""
    return (_series_bc_matrix if series else _exp_bc_matrix)(x, *ratios)


def _find_roots(n: int, ratios: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Find the first ``n`` nonzero roots ``x = b l`` of the frequency determinant.

    Args:
        n: Number of roots.
        ratios: ``(Jh / (rho l^3), Jp / (rho l^3), mp / (rho l))``.

    Returns:
        The roots (increasing) and, for each, whether it was found in the series basis.
    """
    # Every root satisfies x_i < (i + 1/2) pi + small (the clamped-clamped bound);
    # the scan is extended if fewer roots turn up anyway.
    upper = (n + 1.5) * math.pi
    lower = 0.0
    roots: list[tuple[float, bool]] = []
    while len(roots) < n:
        if upper > (n + 12) * math.pi:
            raise RuntimeError(f"found only {len(roots)} of {n} beam roots")
        segments = []
        if lower < _SERIES_SWITCH:
            segments.append((lower, _SERIES_SWITCH, True))
        segments.append((max(lower, _SERIES_SWITCH), upper, False))
        for lo, hi, series in segments:
            grid = np.linspace(lo, hi, max(2, math.ceil((hi - lo) / _SCAN_STEP) + 1))
            dets = np.linalg.det(_bc_matrix(grid, series, ratios))
            for k in range(grid.size - 1):
                if dets[k] == 0.0 and grid[k] > 0.0:
                    candidates = [grid[k]]
                elif dets[k] * dets[k + 1] < 0.0:

                    def func(xx: float, _series: bool = series) -> float:
                        return float(np.linalg.det(_bc_matrix(np.array([xx]), _series, ratios))[0])

                    candidates = [brentq(func, grid[k], grid[k + 1], xtol=1e-15, rtol=1e-15)]
                else:
                    continue
                for root in candidates:
                    mat = _bc_matrix(np.array([root]), series, ratios)[0]
                    sv = np.linalg.svd(mat, compute_uv=False)
                    if sv[-1] > _SINGULAR_TOL * sv[0]:
                        continue  # a sign change that is not a root (pole or noise)
                    if all(abs(root - r) > 1e-9 * max(1.0, root) for r, _ in roots):
                        roots.append((float(root), series))
        lower, upper = upper, upper + 4 * math.pi
    roots.sort()
    roots = roots[:n]
    return np.array([r for r, _ in roots]), np.array([s for _, s in roots])


def _null_vector(x: float, series: bool, ratios: tuple[float, float, float]) -> np.ndarray:
    """Basis coefficients of the mode at root ``x`` (unnormalized, unit 2-norm)."""
    _, _, vt = np.linalg.svd(_bc_matrix(np.array([x]), series, ratios)[0])
    vec = vt[-1].copy()
    if series:
        vec[0] /= x**4  # undo the column scaling of the series matrix
    return vec


@lru_cache(maxsize=4)
def _gauss_legendre(npts: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1]."""
    t, w = np.polynomial.legendre.leggauss(npts)
    return 0.5 * (t + 1.0), 0.5 * w


def _check_real(name: str, value: object, *, positive: bool) -> float:
    """Return ``value`` as a float, or raise ValueError naming it."""
    need = "finite and > 0" if positive else "finite and >= 0"
    if not is_real_number(value):  # float() would take "2.6" and True
        raise ValueError(f"{name} must be a real number ({need}), got {value!r}")
    out = float(value)  # type: ignore[arg-type]
    if not math.isfinite(out) or out < 0.0 or (positive and out == 0.0):
        raise ValueError(f"{name} must be {need}, got {value!r}")
    return out


def _frozen(a: ArrayLike, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Return a read-only float copy of ``a``."""
    out = np.array(a, dtype=float)
    if shape is not None and out.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class BeamModes:
    """Normalized unconstrained modes of the pinned-hub beam (see the module docstring).

    Built by :func:`solve_beam_modes`. All arrays are read-only.

    Attributes:
        rho: Linear density, kg/m.
        EI: Bending stiffness, N m^2.
        length: Beam length l, m.
        hub_inertia: Hub inertia Jh, kg m^2.
        payload_mass: Tip payload mass mp, kg.
        payload_inertia: Tip payload inertia Jp, kg m^2.
        wavenumber: b_i, 1/m, shape (n,).
        omega: Natural frequencies, rad/s, shape (n,).
        coefficients: Normalized (A, B, C) of each mode, kg^-1/2, shape (n, 3).
    """

    rho: float
    EI: float
    length: float
    hub_inertia: float
    payload_mass: float
    payload_inertia: float
    wavenumber: np.ndarray
    omega: np.ndarray
    coefficients: np.ndarray
    # Internal, numerically stable representation (filled by solve_beam_modes; derived
    # from ``coefficients`` when absent): per mode, whether the series basis is used and
    # its coefficients in that basis.
    _series: np.ndarray | None = field(default=None, repr=False)
    _basis_coefficients: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        """Freeze the arrays and build the stable representation if needed."""
        b = _frozen(self.wavenumber)
        if b.ndim != 1:
            raise ValueError(f"wavenumber must be 1-D, got shape {b.shape}")
        n = b.size
        object.__setattr__(self, "wavenumber", b)
        object.__setattr__(self, "omega", _frozen(self.omega, (n,)))
        object.__setattr__(self, "coefficients", _frozen(self.coefficients, (n, 3)))
        if self._basis_coefficients is None:
            x = b * self.length
            if np.any(x > 700.0):
                raise ValueError("wavenumber * length must be <= 700")
            a_, b_, c_ = self.coefficients.T
            basis = np.stack([a_, 0.5 * (c_ - b_) * np.exp(x), -0.5 * (b_ + c_)], axis=-1)
            series = np.zeros(n, dtype=bool)
        else:
            basis = self._basis_coefficients
            series = np.zeros(n, dtype=bool) if self._series is None else self._series
        object.__setattr__(self, "_basis_coefficients", _frozen(basis, (n, 3)))
        series = np.array(series, dtype=bool).reshape(n)
        series.setflags(write=False)
        object.__setattr__(self, "_series", series)

    @property
    def n_modes(self) -> int:
        """Number of modes n."""
        return int(self.wavenumber.size)

    def derivative(self, s: ArrayLike, order: int = 0) -> np.ndarray:
        """Evaluate d^k phi_i / ds^k at arc length ``s``.

        Args:
            s: Arc length(s) in [0, l], m; scalar or array of shape (...).
            order: Derivative order k in 0..3.

        Returns:
            Array of shape (n,) for scalar ``s``, else (..., n); units kg^-1/2 m^-k.

        Raises:
            ValueError: If ``order`` is not 0..3 or ``s`` lies outside [0, l].
        """
        if order not in (0, 1, 2, 3):
            raise ValueError(f"order must be 0, 1, 2 or 3, got {order!r}")
        xi = np.asarray(s, dtype=float) / self.length
        if not np.all(np.isfinite(xi)) or np.any(xi < -_S_TOL) or np.any(xi > 1.0 + _S_TOL):
            raise ValueError(f"s must lie in [0, length={self.length}], got {s!r}")
        xi = np.clip(xi, 0.0, 1.0)
        x = self.wavenumber * self.length
        out = np.empty(xi.shape + (self.n_modes,))
        for i in range(self.n_modes):
            basis = (_series_basis if self._series[i] else _exp_basis)(x[i], xi, order)
            out[..., i] = basis @ self._basis_coefficients[i]
        return out / self.length**order

    def shape(self, s: ArrayLike) -> np.ndarray:
        """Mode shapes phi_i(s), kg^-1/2.

        Args:
            s: Arc length(s) in [0, l], m; scalar or array of shape (...).

        Returns:
            Array of shape (n,) for scalar ``s``, else (..., n).
        """
        return self.derivative(s, 0)

    def slope(self, s: ArrayLike) -> np.ndarray:
        """Mode slopes phi_i'(s), kg^-1/2 m^-1.

        Args:
            s: Arc length(s) in [0, l], m; scalar or array of shape (...).

        Returns:
            Array of shape (n,) for scalar ``s``, else (..., n).
        """
        return self.derivative(s, 1)

    def curvature(self, s: ArrayLike) -> np.ndarray:
        """Mode curvatures phi_i''(s), kg^-1/2 m^-2.

        Args:
            s: Arc length(s) in [0, l], m; scalar or array of shape (...).

        Returns:
            Array of shape (n,) for scalar ``s``, else (..., n).
        """
        return self.derivative(s, 2)

    @property
    def slope_at_hub(self) -> np.ndarray:
        """phi_i'(0), kg^-1/2 m^-1, shape (n,); positive by convention."""
        return self.slope(0.0)

    @property
    def tip_shape(self) -> np.ndarray:
        """phi_i(l), kg^-1/2, shape (n,)."""
        return self.shape(self.length)

    @property
    def frequency_hz(self) -> np.ndarray:
        """Natural frequencies omega_i / (2 pi), Hz, shape (n,)."""
        return self.omega / (2.0 * math.pi)

    def _quadrature(self) -> tuple[np.ndarray, np.ndarray]:
        """Gauss-Legendre nodes (m) and weights (m) on [0, l]."""
        xi, w = _gauss_legendre(QUADRATURE_POINTS)
        return xi * self.length, w * self.length

    def mass_moments(self) -> np.ndarray:
        """First mass moments int rho phi_i ds + mp phi_i(l), kg^1/2, shape (n,).

        The arm's theta1-delta couplings are h_i = l1 times these.

        Returns:
            Array of shape (n,).
        """
        s, w = self._quadrature()
        return self.rho * (w @ self.shape(s)) + self.payload_mass * self.tip_shape

    def rotation_moments(self) -> np.ndarray:
        """Coupling of each mode with the rigid rotation about the hub, kg^1/2 m.

        ``int rho s phi_i ds + mp l phi_i(l) + Jp phi_i'(l) + Jh phi_i'(0)``; zero by
        orthogonality (exposed for tests). Round-off is about 1e-16 Jh / (rho l^3) for a
        nearly clamped hub, where ``Jh phi_i'(0)`` is a product of a huge and a tiny number.

        Returns:
            Array of shape (n,).
        """
        s, w = self._quadrature()
        return (
            self.rho * ((w * s) @ self.shape(s))
            + self.payload_mass * self.length * self.tip_shape
            + self.payload_inertia * self.slope(self.length)
            + self.hub_inertia * self.slope_at_hub
        )

    def deflection_mass_matrix(self) -> np.ndarray:
        """N_ij = int rho phi_i phi_j ds + mp phi_i(l) phi_j(l), dimensionless.

        Used by the (th1d + th2d)^2 delta^T N delta / 2 kinetic energy term of the exact
        kinematics.

        Returns:
            Array of shape (n, n).
        """
        s, w = self._quadrature()
        phi = self.shape(s)
        tip = self.tip_shape
        return self.rho * (phi.T * w) @ phi + self.payload_mass * np.outer(tip, tip)

    def modal_mass_matrix(self) -> np.ndarray:
        """Full modal mass matrix (the normalization integral); identity up to round-off.

        Returns:
            Array of shape (n, n).
        """
        tip_slope, hub_slope = self.slope(self.length), self.slope_at_hub
        return (
            self.deflection_mass_matrix()
            + self.payload_inertia * np.outer(tip_slope, tip_slope)
            + self.hub_inertia * np.outer(hub_slope, hub_slope)
        )

    def stiffness_matrix(self) -> np.ndarray:
        """Modal stiffness int EI phi_i'' phi_j'' ds, 1/s^2; equals diag(omega^2).

        Returns:
            Array of shape (n, n).
        """
        s, w = self._quadrature()
        curv = self.curvature(s)
        return self.EI * (curv.T * w) @ curv


def solve_beam_modes(
    rho: float,
    EI: float,
    length: float,
    hub_inertia: float = 0.0,
    payload_mass: float = 0.0,
    payload_inertia: float = 0.0,
    n_modes: int = 2,
) -> BeamModes:
    """Compute the first ``n_modes`` normalized unconstrained modes of the forearm.

    Args:
        rho: Linear density, kg/m (finite, > 0).
        EI: Bending stiffness, N m^2 (finite, > 0).
        length: Beam length, m (finite, > 0).
        hub_inertia: Hub inertia Jh about the pin, kg m^2 (finite, >= 0).
        payload_mass: Tip payload mass mp, kg (finite, >= 0).
        payload_inertia: Tip payload inertia Jp, kg m^2 (finite, >= 0).
        n_modes: Number of flexible modes, integer in 1..MAX_MODES.

    Returns:
        The modes, increasing in frequency, normalized to unit modal mass with
        phi_i'(0) > 0.

    Raises:
        ValueError: If an argument is out of range; the message names it.
    """
    rho = _check_real("rho", rho, positive=True)
    EI = _check_real("EI", EI, positive=True)
    length = _check_real("length", length, positive=True)
    hub_inertia = _check_real("hub_inertia", hub_inertia, positive=False)
    payload_mass = _check_real("payload_mass", payload_mass, positive=False)
    payload_inertia = _check_real("payload_inertia", payload_inertia, positive=False)
    if isinstance(n_modes, bool) or not isinstance(n_modes, int | np.integer):
        raise ValueError(f"n_modes must be an integer in 1..{MAX_MODES}, got {n_modes!r}")
    n = int(n_modes)
    if not 1 <= n <= MAX_MODES:
        raise ValueError(f"n_modes must be an integer in 1..{MAX_MODES}, got {n_modes!r}")

    ratios = (
        hub_inertia / (rho * length**3),
        payload_inertia / (rho * length**3),
        payload_mass / (rho * length),
    )
    x, series = _find_roots(n, ratios)
    basis = np.array([_null_vector(xi, si, ratios) for xi, si in zip(x, series, strict=True)])

    # Normalize with the whole mass operator, then fix the sign by phi'(0) > 0.
    raw = BeamModes(
        rho, EI, length, hub_inertia, payload_mass, payload_inertia,
        wavenumber=x / length, omega=np.zeros(n), coefficients=np.zeros((n, 3)),
        _series=series, _basis_coefficients=basis,
    )  # fmt: skip
    mass = np.diag(raw.modal_mass_matrix())
    hub_slope = raw.slope_at_hub
    sign = np.where(hub_slope != 0.0, np.sign(hub_slope), 1.0)
    # Degenerate phi'(0) == 0 (not met in practice): make phi(l) positive instead.
    tiny = np.abs(hub_slope) <= 1e-12 * np.abs(raw.slope(np.linspace(0.0, length, 33))).max(axis=0)
    sign = np.where(tiny, np.where(raw.tip_shape < 0.0, -1.0, 1.0), sign)
    basis = basis * (sign / np.sqrt(mass))[:, None]

    # Public (A, B, C) of phi = A sin(bs) + B (cos(bs) - cosh(bs)) + C sinh(bs).
    coefs = np.empty((n, 3))
    for i in range(n):
        if series[i]:
            a, c, d = basis[i]
            coefs[i] = (a / (2 * x[i]) - d / (2 * x[i] ** 3), -c / (2 * x[i] ** 2),
                        a / (2 * x[i]) + d / (2 * x[i] ** 3))  # fmt: skip
        else:
            amp, dd, ee = basis[i]
            d_small = dd * math.exp(-x[i])
            coefs[i] = (amp, -d_small - ee, d_small - ee)

    wavenumber = x / length
    return BeamModes(
        rho, EI, length, hub_inertia, payload_mass, payload_inertia,
        wavenumber=wavenumber, omega=np.sqrt(EI / rho) * wavenumber**2, coefficients=coefs,
        _series=series, _basis_coefficients=basis,
    )  # fmt: skip
