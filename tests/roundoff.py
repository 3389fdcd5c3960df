"""Round-off bounds for the tests that compare two computations of the same numbers.

A compiled kernel against the numpy reference, a closed form against a LAPACK solve, a batch
against single calls: the two differ by rounding alone, and a test can only ask for what
floating point guarantees for both. The bounds are the standard worst-case ones (Higham,
*Accuracy and Stability of Numerical Algorithms*, 2nd ed., SIAM 2002), in terms of the unit
round-off ``U`` (half the machine epsilon):

* ``n`` roundings in a row give a relative error of at most ``gamma(n) = n U / (1 - n U)``
  (Lemma 3.1); a sum or dot product of ``n`` terms, in any order, is off by at most
  ``gamma(n) * sum |terms|`` (eqs. (3.4)-(3.5)). Two evaluations that each obey that differ by
  at most twice it (:func:`gap`).
* A backward-stable solve of an ``n x n`` system (LU, Cholesky, Cramer's rule for 2 x 2) is
  off by at most about ``gamma(3 n) cond(A)`` relative, in norm (Thms 7.2 and 9.4, growth
  factor of order one: the mass matrix and the filters' S are symmetric positive definite).
* numpy's float64 ``sin``, ``cos``, ``exp``, ``sinh``, ``cosh`` are within 1 ulp (its accuracy
  tests, ``numpy/_core/tests/data/umath-validation-set-*.csv``, hold them to that, as glibc
  does): a relative error of ``2 U``, two roundings each.

No bound here is taken from what one numpy, scipy or BLAS build happens to give.
"""

from __future__ import annotations

import numpy as np

#: Unit round-off of float64 and of float32 (round to nearest: |fl(x) - x| <= U |x|).
U = float(np.finfo(np.float64).eps) / 2
U32 = float(np.finfo(np.float32).eps) / 2

#: Roundings of one float64 sin, cos or exp (1 ulp: 2 U relative).
ELEMENTARY = 2


def gamma(n: float, u: float = U) -> float:
    """Higham's gamma_n = n u / (1 - n u): the relative error of n successive roundings."""
    return n * u / (1.0 - n * u)


def gap(n: float, magnitude: float | np.ndarray, u: float = U) -> float | np.ndarray:
    """Largest difference of two evaluations of the same expression, ordered differently.

    Each rounds ``n`` times along its longest chain of operations and sums terms whose
    absolute values add up to ``magnitude``, so each is within ``gamma(n) * magnitude`` of the
    exact value.
    """
    return 2.0 * gamma(n, u) * magnitude


def solve_gap(n: int, cond: float | np.ndarray) -> float | np.ndarray:
    """Largest relative (norm) difference of two backward-stable solves of one n x n system."""
    return 2.0 * gamma(3 * n) * cond


def acceleration_roundings(nq: int) -> int:
    """Roundings along one evaluation of qdd = M^-1 (G u + J^T F - c - K q - D qd).

    The Coriolis double sum (nq^2 terms of three factors), the right-hand side and the contact
    forces (about 8 more, sin and cos included) and the solve (3 nq).
    """
    return nq * nq + 3 * nq + 8


def rk4_gap(
    n_steps: int,
    dt: float,
    nq: int,
    cond: float,
    q: float,
    v: float,
    a: float,
    omega: float,
    extra: int = 0,
) -> tuple[float, float]:
    """How far two implementations of the same RK4 step map drift apart by round-off alone.

    Args:
        n_steps: Steps taken, each of ``dt`` (s).
        nq: Generalized coordinates.
        cond: The largest condition number of the mass matrix along the run.
        q, v, a: The largest |q|, |qd| and |qdd| along the run.
        omega: The stiffest mode's angular frequency (rad/s).
        extra: Roundings one implementation adds to each acceleration (e.g. a series for the
            stages' cos and sin).

    Returns:
        ``(q_gap, v_gap)``: bounds on the difference of q and of qd after the run.

    Per step each implementation rounds the update ``x + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` about
    8 times and its accelerations are off by ``gamma(m) cond a`` (m the roundings of
    :func:`acceleration_roundings`, the solve amplifying them by cond), so one step is off by
    ``dq = gamma(8) (q + dt v) + dt^2 gamma(m) cond a`` and ``dv = gamma(8) (v + dt a) +
    dt gamma(m) cond a``. Over the horizon T = n dt the errors add up at most linearly: a q
    error feeds the rates by at most ``omega min(1, omega T)`` (the modes are lightly damped
    oscillators), a rate error the angles by at most T. Two implementations: twice that.
    """
    m = acceleration_roundings(nq) + extra
    horizon = n_steps * dt
    accel = gamma(m) * cond * a
    dq = gamma(8) * (q + dt * v) + dt * dt * accel
    dv = gamma(8) * (v + dt * a) + dt * accel
    q_gap = 2.0 * n_steps * (dq + horizon * dv)
    v_gap = 2.0 * n_steps * (dv + omega * min(1.0, omega * horizon) * dq)
    return q_gap, v_gap
