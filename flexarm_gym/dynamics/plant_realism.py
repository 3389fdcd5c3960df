"""What the plant has and the monitor's model does not: joint friction and actuator dynamics.

Both act on the simulated plant only; the nominal :class:`~flexarm_gym.dynamics.model.FlexarmModel`
(what a monitor, an observer or a controller is given) knows nothing of them, so they are
what a residual's threshold has to live with on a real arm.

* :class:`JointFriction`: per joint, a viscous term, a Coulomb term with a smooth sign
  ``tanh(omega / eps)`` and optionally a Stribeck term that raises the breakaway torque at
  low speed,

      tau_f(omega) = b omega + (F_c + F_s exp(-(omega / v_s)^2)) tanh(omega / eps),

  where ``omega`` is the joint's rate: theta1dot for joint 1 and, for joint 2, the rate at
  which the forearm's hub turns relative to link 1, ``G[:, 1] . qd`` (the rate motor 2
  works at). The generalized force is ``-G tau_f(G^T qd)``: it acts where the motors act,
  and it only dissipates (``omega tau_f(omega) >= 0``). Its numpy form here is the reference
  the compiled kernel is tested against.
* The actuator dynamics (:func:`lag_coefficient`): a transport delay of whole sensor samples
  (substeps of ``sim_dt``) and a first-order lag of bandwidth ``omega_a`` (rad/s) between the
  commanded torque (what a controller and the monitor see) and the motor's torque, which the
  actuator faults and the torque limit then act on. The lag is discretized exactly for a
  torque held over a substep: ``x_{k+1} = a x_k + (1 - a) u_k``, ``a = exp(-omega_a dt)``,
  and the torque held over substep k is ``x_k``, the lag's output at the substep's start.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexarm_gym.validation import int_in_range, number_entries

__all__ = [
    "DEFAULT_SMOOTHING_VELOCITY",
    "DEFAULT_STRIBECK_VELOCITY",
    "MAX_ACTUATOR_DELAY",
    "MAX_FRICTION_STEP",
    "MAX_FRICTION_TORQUE",
    "FRICTION_KEYS",
    "JointFriction",
    "actuator_delay",
    "check_friction_step",
    "lag_coefficient",
]

#: eps of the smooth sign tanh(omega / eps) (rad/s): the Coulomb torque is at 76 % of its
#: value at 0.01 rad/s. Its slope at rest, (F_c + F_s) / eps, acts as a stiff damper on the
#: joint: motor 2's hub turns with the modes (G[:, 1] = (0, 1, phi'(0))) and has an effective
#: inertia of only 1 / max(G^T M^-1 G)_22 = 3.3e-3 kg m^2 on the published arm, so F_c = 0.05
#: N m gives slope dt / inertia = 1.5 at the 1 ms substep, inside RK4's stability bound of 2.78
#: on the real axis (:func:`check_friction_step` refuses more than :data:`MAX_FRICTION_STEP`).
DEFAULT_SMOOTHING_VELOCITY = 0.01
#: v_s of the Stribeck term (rad/s) when not given.
DEFAULT_STRIBECK_VELOCITY = 0.1
#: Largest friction coefficient or torque accepted (N m or N m s/rad), far above the motors'.
MAX_FRICTION_TORQUE = 1e3
#: Largest friction slope times substep over effective inertia accepted: RK4 is stable on the
#: real axis up to 2.785; the margin covers a plant with model error (inertias 15 % lower).
MAX_FRICTION_STEP = 2.0
#: Longest transport delay (sensor samples).
MAX_ACTUATOR_DELAY = 1000

#: The keys of a ``joint_friction`` dict.
FRICTION_KEYS = ("viscous", "coulomb", "stribeck", "stribeck_velocity", "smoothing_velocity")


@dataclass(frozen=True)
class JointFriction:
    """Joint friction of the plant, per joint (each attribute a (2,) float array).

    Attributes:
        viscous: b (N m s/rad).
        coulomb: F_c (N m).
        stribeck: F_s, the extra breakaway torque at rest (N m).
        stribeck_velocity: v_s (rad/s).
        smoothing_velocity: eps of the smooth sign (rad/s).
    """

    viscous: np.ndarray
    coulomb: np.ndarray
    stribeck: np.ndarray
    stribeck_velocity: np.ndarray
    smoothing_velocity: np.ndarray

    @classmethod
    def from_spec(cls, name: str, spec: Any) -> JointFriction | None:
        """The friction of a ``joint_friction`` setting (None: none).

        Args:
            name: The argument's name, for the messages.
            spec: None, or a dict over :data:`FRICTION_KEYS`, each one number for both joints
                or two: ``viscous`` (N m s/rad), ``coulomb`` and ``stribeck`` (N m, >= 0,
                default 0), ``stribeck_velocity`` and ``smoothing_velocity`` (rad/s, > 0,
                defaults :data:`DEFAULT_STRIBECK_VELOCITY`, :data:`DEFAULT_SMOOTHING_VELOCITY`).

        Returns:
            The friction, or None when ``spec`` is None.

        Raises:
            ValueError: For a non-dict, an unknown key or a bad entry, naming it and its value.
        """
        if spec is None:
            return None
        if not isinstance(spec, Mapping):
            raise ValueError(f"{name} must be None or a dict, got {spec!r}")
        unknown = sorted(str(k) for k in spec if k not in FRICTION_KEYS)
        if unknown:
            raise ValueError(f"unknown {name} keys {unknown}; known: {', '.join(FRICTION_KEYS)}")
        defaults = {
            "viscous": 0.0,
            "coulomb": 0.0,
            "stribeck": 0.0,
            "stribeck_velocity": DEFAULT_STRIBECK_VELOCITY,
            "smoothing_velocity": DEFAULT_SMOOTHING_VELOCITY,
        }
        values = {}
        for key, default in defaults.items():
            positive = key.endswith("velocity")
            values[key] = number_entries(
                f"{name}[{key!r}]",
                spec.get(key, default),
                2,
                positive=positive,
                upper=MAX_FRICTION_TORQUE,
            )
        return cls(**values)

    def torque(self, rate: np.ndarray) -> np.ndarray:
        """tau_f of the joints at joint rates ``rate`` (..., 2) (rad/s), (..., 2) N m."""
        rate = np.asarray(rate, dtype=float)
        level = self.coulomb + self.stribeck * np.exp(-((rate / self.stribeck_velocity) ** 2))
        return self.viscous * rate + level * np.tanh(rate / self.smoothing_velocity)

    def generalized_force(self, G: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The friction's generalized force ``-G tau_f(G^T qd)``, (..., nq).

        Args:
            G: The model's input matrix (nq, 2).
            qd: Velocities (..., nq).
        """
        return -self.torque(np.asarray(qd, dtype=float) @ G) @ G.T

    def packed(self) -> np.ndarray:
        """The constants joint-major, (2, 5): b, F_c, F_s, v_s, eps of each joint."""
        return np.stack(
            [
                self.viscous,
                self.coulomb,
                self.stribeck,
                self.stribeck_velocity,
                self.smoothing_velocity,
            ],
            axis=1,
        )

    def to_spec(self) -> dict[str, tuple[float, float]]:
        """The dict :meth:`from_spec` takes back."""
        return {k: tuple(float(x) for x in getattr(self, k)) for k in FRICTION_KEYS}


def check_friction_step(friction: JointFriction | None, model: Any, sim_dt: float) -> None:
    """Refuse friction too stiff for the RK4 substep on ``model``.

    Near rest the friction is a damper of slope b + (F_c + F_s) / eps on the joint's rate;
    with the joint's smallest effective inertia 1 / max over theta2 of (G^T M^-1 G)_jj
    (at zero deflection), RK4 at ``sim_dt`` is stable while slope * sim_dt / inertia stays
    below 2.785; :data:`MAX_FRICTION_STEP` is the limit with a margin.

    Args:
        friction: The friction, or None (nothing to check).
        model: The nominal :class:`~flexarm_gym.dynamics.model.FlexarmModel`.
        sim_dt: The substep (s).

    Raises:
        ValueError: Naming ``joint_friction``, the joint, its slope and the smallest
            ``smoothing_velocity`` the substep allows.
    """
    if friction is None:
        return
    q = np.zeros((16, model.nq))
    q[:, 1] = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    mobility = np.einsum(
        "ij,...jk,kl->...il", model.G.T, np.linalg.inv(model.mass_matrix(q)), model.G
    )
    worst = np.max(np.diagonal(mobility, axis1=-2, axis2=-1), axis=0)
    level = friction.coulomb + friction.stribeck
    for j in range(2):
        slope = friction.viscous[j] + level[j] / friction.smoothing_velocity[j]
        if slope * sim_dt * worst[j] > MAX_FRICTION_STEP:
            room = MAX_FRICTION_STEP / (sim_dt * worst[j]) - friction.viscous[j]
            need = (
                "a smaller sim_dt"
                if room <= 0
                else (f"smoothing_velocity >= {level[j] / room:.3g} rad/s or a smaller sim_dt")
            )
            raise ValueError(
                f"joint_friction on joint {j + 1} is too stiff for sim_dt={sim_dt:g}: its slope "
                f"at rest b + (F_c + F_s) / eps = {slope:.4g} N m s/rad on an effective inertia "
                f"of {1.0 / worst[j]:.3g} kg m^2 makes RK4 unstable; use {need} (got "
                f"joint_friction smoothing_velocity={float(friction.smoothing_velocity[j])!r})"
            )


def lag_coefficient(name: str, bandwidth: Any, sim_dt: float) -> np.ndarray:
    """The lag coefficients a = exp(-omega_a dt) per joint of an ``actuator_bandwidth``.

    ``bandwidth`` is omega_a (rad/s), one or two numbers > 0.


    Raises:
        ValueError: Naming ``name`` and the value if it is not one or two positive numbers.
    """
    omega = number_entries(name, bandwidth, 2, positive=True, upper=1e12)
    return np.exp(-omega * sim_dt)


def actuator_delay(name: str, value: Any) -> int:
    """A transport delay in whole samples, an int in [0, :data:`MAX_ACTUATOR_DELAY`].

    Raises:
        ValueError: Naming ``name`` and the value.
    """
    return int_in_range(name, value, 0, MAX_ACTUATOR_DELAY)
