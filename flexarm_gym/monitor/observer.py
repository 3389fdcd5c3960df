"""Extended Kalman filter for the full Flexarm state from the measured outputs.

The momentum residual (:mod:`flexarm_gym.monitor.residual`) needs ``(q, qd)`` = (theta1, theta2,
delta_1..n and their rates) at every sample, but a real Flexarm measures only the motor
(clamped) angles ``theta_c = (theta1, theta2 + sum phi_i'(0) delta_i)`` and the tip
deflection ``y_tip = sum (phi_i(l2)/l2 - phi_i'(0)) delta_i`` (eqs. (7), (8)).
:class:`FlexarmEKF` reconstructs the state from these three outputs and the commanded torque.

Model used by the filter (discrete, sample period ``dt``):

    x = (q, qd),  x_{k+1} = f(x_k, u_k) + w_k,   y_k = H x_k + v_k,

with ``f`` one classical RK4 step of the nominal model with ``u`` held (the compiled
:func:`flexarm_gym.dynamics.kernels.rk4_step_batch`, identical to the numpy
:func:`flexarm_gym.numpy_reference.integrators.rk4_step`), ``H`` rows 0, 1 and 4 of
:func:`flexarm_gym.sim.task.output_matrix` (the output map is linear, so the update needs no
linearization) and ``v`` white with the standard deviations of the sensors.

This numpy filter is the reference of the compiled one that the monitors run
(:mod:`flexarm_gym.monitor.core`, the same update for N envs in one loop over the samples; the
tests hold each compiled update to :meth:`FlexarmEKF.step`).

**Jacobian.** ``F = df/dx`` is taken by central differences of the RK4 step itself, all
``2 * 2(2+n)`` perturbed states and the nominal one advanced in a single batched kernel call
(about 30 us for n = 2). This is the exact derivative of the map the filter propagates (up to
~1e-9 relative rounding), with no separate hand-derived linearization of M(q)^-1 (c + K q + D qd)
and RK4 to keep in step with the model when it changes (``exact_kinetic_energy``, joint
friction, any n). An analytic Jacobian would only pay off at much higher rates or many modes.

**Process noise** is modelled as an unknown *acceleration* ``a`` (rad/s^2 on the joint rows,
kg^1/2 m/s^2 on the modal rows), constant over a sample and white from sample to sample:
``w = (dt^2/2 a, dt a)`` per coordinate, ``Q = diag(sigma_a^2)`` in that shape. It covers
model error (lumped constants, truncated modes) and, on the joint rows, the unknown fault or
contact torque the residual is there to estimate.

**Fault torques and the joint-row tuning (a trade-off).** The plain filter has no disturbance
or bias state, so it can never attribute a persistent fault torque to something that then leaves
the estimated trajectory consistent with the nominal model: the only way the estimate follows
the measured motion is through the correction ``L (y - H f(x))``, and that correction is exactly
the momentum mismatch the residual computed from ``x_hat`` sees. In steady state under a
constant fault torque ``tau_F`` on a joint the estimation error goes constant, its velocity part
goes to zero (a constant rate error would make the position error grow), and since the joint
rows of K and D are zero (no joint friction) the joint row of the residual returns to
``tau_F`` whatever the tuning. What the tuning sets is *how fast and how cleanly*:

* ``sigma_a`` on the joint rows too **small** and the filter trusts the nominal model: its
  gain, and with it its bandwidth, shrinks, the estimate keeps obeying the nominal (fault-free)
  dynamics for a long time while the innovation grows, so the fault is "explained away" as a
  slowly absorbed position error and reaches the residual late and low-passed; in the limit
  ``sigma_a -> 0`` the gain vanishes and the residual stays at zero.
* ``sigma_a`` too **large** and the filter differentiates the encoders: the estimated rates,
  hence the momentum and the residual, carry the sensor noise amplified by the gain.
* The modal rows get *small* process noise on purpose: the modes are not measured directly
  and a large modal ``sigma_a`` lets the filter explain a joint fault as phantom modal motion
  (a step torque excites the modes in the model too), which bleeds into the joint residual.

The default (``DEFAULT_ACCELERATION_STD``: 0.2 rad/s^2 on the joints, 0.05 kg^1/2 m/s^2 on
the modes, with 1e-3 rad sensor noise) is a compromise measured on the published model with
a 0.5 N m step on joint 1 and a residual gain Kr = 50 1/s: noise-free, the joint-1 residual
from the estimate reaches the step within about 0.15-0.2 s and then stays within 15 % of it;
with 1e-3 rad white sensor noise its standard deviation is about 0.03 N m. Ten times more
joint noise (2 rad/s^2) settles in about 0.1 s but gives about 0.26 N m of residual noise;
ten times less (0.02) leaves the residual at 30 % of the step 0.2 s after it, 70 % after 0.5 s.

**Disturbance state (``disturbance=True``, what the monitor uses).** The filter state becomes
``z = (q, qd, d)``: ``d`` (2,) (N m) is an unknown joint torque that enters exactly like the
motor torque, generalized force ``G (u + d)`` held over the sample (so an actuator fault is
``d = delivered - commanded`` torque), and follows a random walk ``d_{k+1} = d_k + w_d`` with
``std(w_d) = disturbance_std sqrt(dt)`` (default 300 N m/s^0.5, i.e. 9.5 N m per 1 ms sample).
The fault torque is then explained as ``d`` and the estimated motion obeys the nominal model
driven by ``u + d``, instead of absorbing the fault as spurious motion of both joints; the
joint and modal acceleration noise can be small (defaults 1e-3 rad/s^2 and 1 kg^1/2 m/s^2).
The monitor still computes the momentum residual from the estimated (q, qd); once settled it
equals the Kr-filtered ``d``. Measured noise-free on the paper's four cases (PD, Kr = 100):
isolation as with the full state (the other joint's residual below 0.006 N m), detection
0-6 ms after the full-state monitor, fault-free floor 2e-7 N m. Limits: (i) a contact on the
forearm has modal components that ``G d`` cannot represent, so after the tip contact of case 4
the residual takes about 0.6 s to settle; (ii) the bandwidth amplifies sensor noise: with
1e-3 rad white noise on the three outputs the fault-free joint-1 residual has a std of about
6 N m (1 N m with ``disturbance_std=10``), against 0.04 N m for the plain filter's default.
For noisy sensors the README's measured-output study uses ``disturbance_std=0.3`` with a
residual gain Kr = 5: with 1e-3 rad noise and 5 % model error the fault-free joint-1 residual
then peaks at about 0.05 N m, and the paper's cases still isolate (the plain filter is quieter
but fires both joints on a single motor fault).

**Why an EKF.** The CDC 2022 follow-up of the paper pairs the residual with a nonlinear state
observer (the seed paper only announces it; its design is not reproduced here). We use an EKF
because (i) the output map is linear and the nonlinearity of the Flexarm (cos/sin theta2,
H = sum h_i delta_i) is mild, so a per-sample linearization is accurate at 1 kHz; (ii) it
weighs three sensors with different noise levels and the model uncertainty explicitly, which
is what sets the residual's noise floor; (iii) the same code serves any number of modes and
both kinetic-energy variants with no redesign of observer gains. The price is that
convergence is only local (the tests start it 0.05 rad off with the modes and rates at zero).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from flexarm_gym.dynamics.kernels import pack_model, rk4_step_batch
from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.numpy_reference.integrators import rk4_step as rk4_step_reference
from flexarm_gym.sim.task import output_matrix
from flexarm_gym.validation import (
    MAX_STEP_TIMES_OMEGA,
    is_real_number,
    number_entries,
    number_in_range,
    positive_number,
    real_array,
)

if TYPE_CHECKING:  # the env imports nothing from here; keep it that way at run time
    from flexarm_gym.sim.measurement import StepSamples

__all__ = [
    "DEFAULT_ACCELERATION_STD",
    "estimate_step",
    "start_at_rest",
    "DEFAULT_DISTURBANCE_STD",
    "DEFAULT_INITIAL_STD",
    "DEFAULT_MEASUREMENT_STD",
    "DISTURBANCE_ACCELERATION_STD",
    "FlexarmEKF",
]

#: Default process noise: acceleration std (joint rad/s^2, modal kg^1/2 m/s^2).
DEFAULT_ACCELERATION_STD = {"joint": 0.2, "mode": 0.05}

#: Default random-walk intensity of the joint-torque disturbance (N m/s^0.5): its increment
#: over a sample has std ``DEFAULT_DISTURBANCE_STD * sqrt(dt)`` (N m).
DEFAULT_DISTURBANCE_STD = 300.0

#: Default acceleration std with ``disturbance=True``: the joints' unknown torque is d's job,
#: so the joint rows only keep a small rest for model error.
DISTURBANCE_ACCELERATION_STD = {"joint": 1e-3, "mode": 1.0}

#: Default sensor noise std: theta_c (rad) and y_tip (rad).
DEFAULT_MEASUREMENT_STD = (1e-3, 1e-3)

#: Default initial std: angles (rad), modes (kg^1/2 m), joint rates (rad/s), modal rates.
DEFAULT_INITIAL_STD = {
    "angle": 0.1,
    "mode": 0.02,
    "angle_rate": 1.0,
    "mode_rate": 1.0,
    "disturbance": 1.0,
}

# Rows of task.output_matrix measured here: theta_c1, theta_c2 and y_tip (not the rates).
_MEASURED_ROWS = (0, 1, 4)


def _finite_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape``, else ValueError naming ``name`` and the value."""
    return real_array(name, value, shape)


#: Largest noise std the filter takes (process, measurement, disturbance, in their units):
#: 1e6 already says the filter trusts nothing; larger ones overflow the covariance's squares.
MAX_NOISE_STD = 1e6


def _per_coordinate(name: str, value: object, length: int) -> np.ndarray:
    """A scalar or (length,) array of positive values <= MAX_NOISE_STD, broadcast to (length,)."""
    return number_entries(
        name, value, length, upper=MAX_NOISE_STD,
        what=f"one or {length} positive numbers <= {MAX_NOISE_STD:g}",
    )  # fmt: skip


def _check_covariance(name: str, value: object, size: int) -> np.ndarray:
    """A symmetric positive definite (size, size) matrix, else ValueError naming ``name``."""
    P = _finite_array(name, value, (size, size))
    if not np.allclose(P, P.T, rtol=1e-10, atol=0.0):
        raise ValueError(f"{name} must be symmetric, got {value!r}")
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite, got {value!r}") from None
    return 0.5 * (P + P.T)


class FlexarmEKF:
    """Discrete EKF on x = (q, qd) (2(2+n)), measurement y = (theta_c1, theta_c2, y_tip).

    One :meth:`step` per sensor sample: predict over ``dt`` with the commanded torque held
    (RK4 of the nominal model), then update with the sample taken at the end of the interval.

    With ``disturbance=True`` the filter state is ``z = (q, qd, d)`` (2(2+n) + 2): ``d`` (2,)
    (N m) is an unknown joint-torque disturbance that enters like the motor torque, generalized
    force ``G (u + d)`` held over the sample, and follows a random walk
    ``d_{k+1} = d_k + w_d``, ``w_d ~ N(0, disturbance_std^2 dt)`` (see the module docstring).

    Args:
        model: The observer's nominal model.
        dt: Sample period (s).
        process_noise: Acceleration std per coordinate, (2+n,) or a scalar for all (joint rows
            rad/s^2, modal rows kg^1/2 m/s^2), held over a sample; default 0.2 on the joints,
            0.05 on the modes (see the module docstring for the trade-off), and
            :data:`DISTURBANCE_ACCELERATION_STD` (1e-3 on all) with ``disturbance=True``.
        measurement_noise: Sensor std, either ``(theta_c std, y_tip std)`` (rad) or one per
            measured output ``(theta_c1, theta_c2, y_tip)``; default 1e-3 rad each.
        initial_covariance: Covariance of the initial filter state, (m, m) symmetric positive
            definite, or a vector of standard deviations (m,), m = 2(2+n) (+2 with
            ``disturbance``); default 0.1 rad, 0.02 kg^1/2 m, 1 rad/s, 1 kg^1/2 m/s (and
            1 N m on d).
        jacobian_step: Relative step of the central differences of the RK4 map.
        disturbance: Augment the state with the joint-torque disturbance ``d``.
        disturbance_std: Random-walk intensity of ``d`` (N m/s^0.5), a scalar or one per joint
            (2,); the std of its increment over one sample is ``disturbance_std * sqrt(dt)``.
            Default :data:`DEFAULT_DISTURBANCE_STD`. Only with ``disturbance=True``.

    Raises:
        ValueError: If an argument has the wrong shape, is not finite or not positive.
    """

    def __init__(
        self,
        model: FlexarmModel,
        dt: float = 1e-3,
        process_noise: float | np.ndarray | None = None,
        measurement_noise: tuple[float, ...] | np.ndarray | None = None,
        initial_covariance: np.ndarray | None = None,
        jacobian_step: float = 1e-6,
        disturbance: bool = False,
        disturbance_std: float | np.ndarray | None = None,
    ) -> None:
        if not isinstance(model, FlexarmModel):
            raise ValueError(f"model must be a FlexarmModel, got {model!r}")
        if not isinstance(disturbance, bool | np.bool_):
            raise ValueError(f"disturbance must be a bool, got {disturbance!r}")
        self.model = model
        self.dt = positive_number("dt", dt)
        # The prediction is the env's RK4: the same bound on the step (MAX_STEP_TIMES_OMEGA).
        if self.dt * max(model.omega) > MAX_STEP_TIMES_OMEGA:
            raise ValueError(
                f"dt={dt!r} s is too long for the model's fastest mode: the filter's RK4 "
                f"prediction needs dt <= {MAX_STEP_TIMES_OMEGA / max(model.omega):.4g} s"
            )
        # A finite-difference step beyond 0.1 (rad, rad/s) no longer linearizes anything.
        self.jacobian_step = number_in_range("jacobian_step", jacobian_step, 0.0, 0.1, True)
        nq = model.nq
        self.nq = nq
        #: Size of the estimated motion (q, qd).
        self.nx = 2 * nq
        self.disturbance = bool(disturbance)
        #: Size of the filter state: (q, qd), plus d (2,) with ``disturbance``.
        self.nz = self.nx + (2 if self.disturbance else 0)

        if process_noise is None:
            default = DISTURBANCE_ACCELERATION_STD if self.disturbance else DEFAULT_ACCELERATION_STD
            process_noise = [default["joint"]] * 2 + [default["mode"]] * model.n_modes
        self.acceleration_std = _per_coordinate("process_noise", process_noise, nq)
        # Acceleration held over a sample: dq = dt^2/2 a, dqd = dt a (per coordinate).
        shape = np.vstack([0.5 * self.dt**2 * np.eye(nq), self.dt * np.eye(nq)])
        Q = np.zeros((self.nz, self.nz))
        Q[: self.nx, : self.nx] = shape @ np.diag(self.acceleration_std**2) @ shape.T
        if self.disturbance:
            if disturbance_std is None:
                disturbance_std = DEFAULT_DISTURBANCE_STD
            self.disturbance_std = _per_coordinate("disturbance_std", disturbance_std, 2)
            Q[self.nx :, self.nx :] = np.diag(self.disturbance_std**2 * self.dt)
        elif disturbance_std is not None:
            raise ValueError("disturbance_std needs disturbance=True")
        else:
            self.disturbance_std = None
        self.Q = Q

        if measurement_noise is None:
            measurement_noise = DEFAULT_MEASUREMENT_STD
        meas = measurement_noise
        if not is_real_number(meas):
            meas = real_array("measurement_noise", meas)
        meas = np.atleast_1d(np.asarray(meas, dtype=float))
        if meas.shape == (2,):
            meas = np.array([meas[0], meas[0], meas[1]])
        self.measurement_std = _per_coordinate("measurement_noise", meas, 3)
        self.R = np.diag(self.measurement_std**2)

        H = np.zeros((3, self.nz))
        H[:, : self.nx] = output_matrix(model)[list(_MEASURED_ROWS)]
        self.H = np.ascontiguousarray(H)

        if initial_covariance is None:
            std = np.concatenate(
                [
                    [DEFAULT_INITIAL_STD["angle"]] * 2,
                    [DEFAULT_INITIAL_STD["mode"]] * model.n_modes,
                    [DEFAULT_INITIAL_STD["angle_rate"]] * 2,
                    [DEFAULT_INITIAL_STD["mode_rate"]] * model.n_modes,
                    [DEFAULT_INITIAL_STD["disturbance"]] * (self.nz - self.nx),
                ]
            )
            initial_covariance = np.diag(std**2)
        self.initial_covariance = self._covariance_argument(
            "initial_covariance", initial_covariance
        )

        # Kernel arguments and scratch, allocated once: step() runs at the sensor rate.
        self._kernel_args = pack_model(model).args
        rows = 1 + 2 * self.nz
        self._Qb = np.empty((rows, nq))
        self._Vb = np.empty((rows, nq))
        self._Ub = np.empty((rows, 2))
        self._link = np.zeros((rows, 0), dtype=np.int64)
        self._s = np.zeros((rows, 0))
        self._phi = np.zeros((rows, 0, model.n_modes))
        self._force = np.zeros((rows, 0, 2))

        self._z = np.zeros(self.nz)
        self._P = self.initial_covariance.copy()
        #: Innovation y - H x_pred of the last update, (3,) (rad); for monitoring.
        self.last_innovation = np.zeros(3)

    def _covariance_argument(self, name: str, value: object) -> np.ndarray:
        arr = real_array(name, value)
        if np.ndim(arr) == 1:
            std = _per_coordinate(name, arr, self.nz)
            return np.diag(std**2)
        return _check_covariance(name, arr, self.nz)

    # ------------------------------------------------------------------ state

    def reset(
        self,
        q0: np.ndarray,
        qd0: np.ndarray | None = None,
        covariance: np.ndarray | None = None,
        d0: np.ndarray | None = None,
    ) -> None:
        """Restart the filter from the estimate ``(q0, qd0)`` (and ``d0``).

        Args:
            q0: Initial configuration estimate, (2+n,).
            qd0: Initial velocity estimate, (2+n,); default zero.
            covariance: Initial covariance of the filter state, (m, m) or standard deviations
                (m,), m = :attr:`nz`; default the ``initial_covariance`` given at construction.
            d0: Initial disturbance estimate (N m), (2,); default zero. Only with
                ``disturbance=True``.

        Raises:
            ValueError: If an argument has the wrong shape or is not finite.
        """
        q0 = _finite_array("q0", q0, (self.nq,))
        qd0 = np.zeros(self.nq) if qd0 is None else _finite_array("qd0", qd0, (self.nq,))
        if d0 is not None and not self.disturbance:
            raise ValueError("d0 needs disturbance=True")
        d0 = np.zeros(self.nz - self.nx) if d0 is None else _finite_array("d0", d0, (2,))
        if covariance is None:
            P = self.initial_covariance.copy()
        else:
            P = self._covariance_argument("covariance", covariance)
        self._z = np.concatenate([q0, qd0, d0])
        self._P = P

    @property
    def x(self) -> np.ndarray:
        """Current motion estimate (q, qd) (copy), (2(2+n),)."""
        return self._z[: self.nx].copy()

    @property
    def state(self) -> np.ndarray:
        """Current filter state (q, qd), or (q, qd, d) with ``disturbance`` (copy), (nz,)."""
        return self._z.copy()

    @property
    def q(self) -> np.ndarray:
        """Estimated configuration (copy), (2+n,)."""
        return self._z[: self.nq].copy()

    @property
    def qd(self) -> np.ndarray:
        """Estimated velocity (copy), (2+n,)."""
        return self._z[self.nq : self.nx].copy()

    @property
    def d(self) -> np.ndarray:
        """Estimated joint-torque disturbance (N m) (copy), (2,); zeros without ``disturbance``."""
        return self._z[self.nx :].copy() if self.disturbance else np.zeros(2)

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of the estimation error of the filter state (copy), (nz, nz)."""
        return self._P.copy()

    # ------------------------------------------------------------------ filter

    def predict_with_jacobian(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The RK4 map ``f(x, u)`` over ``dt`` and its Jacobian ``df/dx`` (central differences).

        Args:
            x: Filter state (q, qd) (2(2+n),), or (q, qd, d) (2(2+n) + 2,) with
                ``disturbance``; the motion is advanced with ``u + d`` held and d kept.
            u: Motor torques held over the step (N m), (2,).

        Returns:
            ``x_next`` (nz,) and ``F`` (nz, nz).
        """
        nq, nx, nz = self.nq, self.nx, self.nz
        # Per-state step: relative to the state's size, absolute near zero (modes ~1e-3).
        eps = self.jacobian_step * (1.0 + np.abs(x))
        X = np.empty((1 + 2 * nz, nz))
        X[:] = x
        idx = np.arange(nz)
        X[1 + idx, idx] += eps
        X[1 + nz + idx, idx] -= eps
        self._Qb[:] = X[:, :nq]
        self._Vb[:] = X[:, nq:nx]
        self._Ub[:] = u
        if self.disturbance:
            self._Ub += X[:, nx:]
        rk4_step_batch(
            self._kernel_args,
            (self._Qb, self._Vb, self._Ub),
            (self._link, self._s, self._phi, self._force),
            self.dt,
        )
        Xn = np.concatenate([self._Qb, self._Vb, X[:, nx:]], axis=1)
        F = (Xn[1 : 1 + nz] - Xn[1 + nz :]).T / (2.0 * eps)
        if self.disturbance:
            # d's rows: the random walk's identity, exactly (not rounded differences).
            F[nx:] = 0.0
            F[nx:, nx:] = np.eye(nz - nx)
        return Xn[0].copy(), F

    def predict_reference(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The same prediction with the numpy reference RK4 step (``numpy_reference``)."""
        nq, nx = self.nq, self.nx
        d = x[nx:] if self.disturbance else 0.0
        q, qd = rk4_step_reference(self.model, x[:nq], x[nq:nx], np.asarray(u) + d, self.dt)
        return np.concatenate([q, qd, x[nx:]])

    def step(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Predict over one sample with ``u`` held, then update with the sample ``y``.

        Args:
            u: Commanded motor torques over the interval (N m), (2,).
            y: Measurement at the end of the interval, ``(theta_c1, theta_c2, y_tip)`` (rad),
                (3,).

        Returns:
            The new motion estimate ``(q, qd)`` (copy), (2(2+n),); the disturbance estimate
            is :attr:`d`.

        Raises:
            ValueError: If ``u`` or ``y`` has the wrong shape or is not finite.
        """
        u = _finite_array("u", u, (2,))
        y = _finite_array("y", y, (3,))
        z_pred, F = self.predict_with_jacobian(self._z, u)
        P_pred = F @ self._P @ F.T + self.Q

        H, R = self.H, self.R
        S = H @ P_pred @ H.T + R
        # K = P H^T S^-1 via a solve with the symmetric S (3x3), not an explicit inverse.
        K = np.linalg.solve(S, H @ P_pred).T
        innovation = y - H @ z_pred
        z_new = z_pred + K @ innovation
        # Joseph form: stays symmetric positive (semi)definite for any gain and rounding.
        A = np.eye(self.nz) - K @ H
        P_new = A @ P_pred @ A.T + K @ R @ K.T
        P_new = 0.5 * (P_new + P_new.T)
        if not (np.all(np.isfinite(z_new)) and np.all(np.isfinite(P_new))):
            raise ValueError(
                f"FlexarmEKF diverged (non-finite estimate) with u={u!r}, y={y!r}; "
                "the state left the model's range"
            )
        self._z = z_new
        self._P = P_new
        self.last_innovation = innovation
        return z_new[: self.nx].copy()


def start_at_rest(observer: FlexarmEKF, outputs: np.ndarray) -> None:
    """Restart ``observer`` where a Flexarm episode starts: at rest, the forearm straight.

    Args:
        observer: The filter.
        outputs: The first sensor reading (theta_c1, theta_c2, y_tip) (rad); the joint angles
            are taken from the encoders, the modes and all rates are zero.
    """
    q0 = np.zeros(observer.nq)
    q0[:2] = outputs[:2]
    observer.reset(q0)


def estimate_step(observer: FlexarmEKF, samples: StepSamples) -> tuple[np.ndarray, np.ndarray]:
    """Run ``observer`` over one env step's sensor samples; the estimates at every sample.

    Sample 0 is the estimate at the end of the previous step (the filter's state now); each
    later one is the filter's update with that sample's reading (``samples.outputs[j]``) and
    the torque commanded over the interval before it.

    Args:
        observer: The filter, in the state it reached at the end of the previous step.
        samples: The env's ``last_samples``.

    Returns:
        ``(q, qd)``, each (k+1, 2+n): the estimated configurations and velocities.
    """
    k = len(samples.time) - 1
    nq = observer.nq
    q = np.empty((k + 1, nq))
    qd = np.empty((k + 1, nq))
    q[0], qd[0] = observer.q, observer.qd
    for j in range(k):
        x = observer.step(samples.u_commanded[j], samples.outputs[j + 1])
        q[j + 1], qd[j + 1] = x[:nq], x[nq:]
    return q, qd
