"""Identification of the joint friction from fault-free data: least squares on the residual.

A monitor whose nominal model has no friction sees, in a fault-free episode, the friction's
torque in its joint residuals: the residual is a first-order filter of the torque its
nominal model does not explain, ``r_{k+1} = a r_k + (1 - a) m_k / dt`` with
``a = exp(-Kr dt)``, and with the plant's law (:class:`~flexarm_gym.dynamics.plant_realism.
JointFriction`, viscous plus smooth Coulomb) that torque is ``-tau_f(omega) = -(b omega +
F_c tanh(omega / eps))``, linear in (b, F_c). The same filter applied to the features
``omega`` and ``tanh(omega / eps)`` (sample by sample, by the trapezoid as the residual
integrates, and restarted where the residual restarts, at the end of its blanking window)
makes the relation exact in the filtered features:

    r_j(t) = -b_j F[omega_j](t) - F_c,j F[tanh(omega_j / eps)](t),

one linear regression per joint (joint 1: theta1dot; joint 2: the rate motor 2 works at,
``G[:, 1] . qd``, whose residual row sees only that joint's friction since G's joint rows are
the identity). :class:`FrictionFit` accumulates its normal equations over the steps a
caller marks as fault-free while a monitor without friction (its actuator lag included, if
any) runs, and :meth:`FrictionFit.solve` gives the coefficients as a ``friction`` option of
the monitor. The features are the law's own terms (:meth:`JointFriction.torque` with unit
coefficients), so the fit and the plant cannot use different laws. The Stribeck term is not
fitted (it is not linear in its velocity).

Model error and noise act as an error in the regression; its size, not the friction's, is
what the fitted coefficients are accurate to (``tests/test_monitor_friction.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from flexarm_gym.dynamics.plant_realism import DEFAULT_SMOOTHING_VELOCITY, JointFriction
from flexarm_gym.validation import number_entries

if TYPE_CHECKING:
    from flexarm_gym.monitor.core import MonitorCore

__all__ = ["FrictionFit"]


def _unit_law(smoothing_velocity: np.ndarray, viscous: float, coulomb: float) -> JointFriction:
    """The plant's law with unit (or zero) coefficients: one regression feature."""
    zeros = np.zeros(2)
    return JointFriction(
        viscous=np.full(2, viscous),
        coulomb=np.full(2, coulomb),
        stribeck=zeros,
        stribeck_velocity=np.ones(2),
        smoothing_velocity=smoothing_velocity,
    )


class FrictionFit:
    """The normal equations of the friction regression over N envs (see the module).

    Args:
        core: The monitor the residuals come from, with ``friction`` off (its options'
            ``actuator_bandwidth`` on if the plant has a lag: the residual must see the torque
            the motors give).
        smoothing_velocity: eps of the smooth sign the Coulomb feature uses (rad/s), one or
            two numbers > 0 (the plant's law's default).

    Raises:
        ValueError: If the monitor already compensates a friction, or for a bad
            ``smoothing_velocity``.
    """

    def __init__(
        self, core: MonitorCore, smoothing_velocity: Any = DEFAULT_SMOOTHING_VELOCITY
    ) -> None:
        if core.settings.friction is not None:
            raise ValueError(
                "FrictionFit needs a monitor without friction (its residual then holds the "
                f"friction to fit), got friction={core.settings.friction.to_spec()!r}"
            )
        self.core = core
        self.smoothing_velocity = number_entries(
            "smoothing_velocity", smoothing_velocity, 2, positive=True, upper=1e3
        )
        self._viscous = _unit_law(self.smoothing_velocity, 1.0, 0.0)
        self._coulomb = _unit_law(self.smoothing_velocity, 0.0, 1.0)
        n = core.n_envs
        self._decay = float(np.exp(-core.settings.gain * core.settings.dt))
        #: The filtered features of each env, (N, 2 joints, 2 features).
        self.features = np.zeros((n, 2, 2))
        # The normal equations of each joint: sum phi phi^T (2, 2, 2) and sum phi r (2, 2).
        self._gram = np.zeros((2, 2, 2))
        self._moment = np.zeros((2, 2))
        self.n_steps = 0

    def reset(self, mask: np.ndarray) -> None:
        """Restart the features of the envs of ``mask`` (with the monitor's reset)."""
        self.features[np.asarray(mask, dtype=bool)] = 0.0

    def observe(
        self,
        samples_qd: np.ndarray,
        n_substeps: np.ndarray,
        was_armed: np.ndarray,
        use: np.ndarray,
    ) -> None:
        """Add the step the monitor has just run (:meth:`MonitorCore.update`).

        Args:
            samples_qd: (N, K+1, nq) the velocities the monitor's residual used this step
                (the measured ones, or its filter's estimates: :attr:`MonitorCore.estimates`).
            n_substeps: (N,) the new samples of each env.
            was_armed: (N,) bool, each env's :attr:`MonitorCore.armed` before the step.
            use: (N,) bool, the envs whose step is fault-free and is to be fitted.
        """
        core = self.core
        G = core.settings.model.G
        a = self._decay
        rates = np.asarray(samples_qd, dtype=float) @ G  # (N, K+1, 2) the joints' rates
        stacked = np.stack(
            [self._viscous.torque(rates), self._coulomb.torque(rates)], axis=-1
        )  # (N, K+1, 2 joints, 2 features)
        for e in np.flatnonzero(np.asarray(n_substeps) > 0):
            phi = self.features[e]
            for j in range(int(n_substeps[e])):
                phi *= a
                phi += (1.0 - a) * 0.5 * (stacked[e, j] + stacked[e, j + 1])
        armed_now = core.armed
        # Where the monitor armed at this step's end its residual restarts from zero: so do
        # the features (the relation then holds from zero on both sides).
        self.features[armed_now & ~np.asarray(was_armed, dtype=bool)] = 0.0
        fitted = np.asarray(use, dtype=bool) & np.asarray(was_armed, dtype=bool) & ~core.diverged
        if not fitted.any():
            return
        phi = self.features[fitted]  # (n, 2 joints, 2 features)
        r = core.R[fitted, 0, :2]  # (n, 2 joints)
        self._gram += np.einsum("njf,njg->jfg", phi, phi)
        self._moment += np.einsum("njf,nj->jf", phi, -r)
        self.n_steps += int(fitted.sum())

    def solve(self) -> dict[str, tuple[float, float]]:
        """The fitted ``friction`` option: viscous and coulomb per joint, clipped at 0.

        A negative coefficient (friction only dissipates) is what the regression's error gives
        when the plant has less friction than that error resolves: it is read as none.

        Raises:
            ValueError: Before any fault-free step, or when the steps do not excite both
                features of a joint (the arm at rest: the regression is singular).
        """
        if self.n_steps == 0:
            raise ValueError("FrictionFit.solve: no fault-free step was observed")
        coefficients = np.zeros((2, 2))
        for j in range(2):
            gram = self._gram[j]
            if np.linalg.cond(gram) > 1e12:
                raise ValueError(
                    f"FrictionFit.solve: joint {j + 1}'s rates do not tell viscous from Coulomb "
                    f"friction (condition number {np.linalg.cond(gram):.3g}): the arm barely moved"
                )
            coefficients[j] = np.linalg.solve(gram, self._moment[j])
        coefficients = np.maximum(coefficients, 0.0)
        return {
            "viscous": (float(coefficients[0, 0]), float(coefficients[1, 0])),
            "coulomb": (float(coefficients[0, 1]), float(coefficients[1, 1])),
            "smoothing_velocity": tuple(float(x) for x in self.smoothing_velocity),
        }
