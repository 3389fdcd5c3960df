"""The paper's decentralized PD on the clamped joint angles, eqs. (19)-(20), and its two-rate loop.

One home for the PD law and the paper's gains: :class:`agents.PDController`,
:class:`agents.PDResidualAction` and the vector env's batched ``inner_pd`` loop all call
:func:`pd_action`, so the three cannot drift apart. Core code (the vector env's inner loop
cannot import the agents).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from flexarm_gym.validation import fraction, is_real_number, number_entries

#: The paper's PD gains on the clamped angles: Kp (N m/rad) and Kd (N m s/rad), eq. (19).
PAPER_KP = (3.0, 1.0)
PAPER_KD = (1.5, 1.0)

#: Defaults of the two-rate loop: control periods per policy step, largest correction (N m).
DEFAULT_INNER_STEPS = 10
DEFAULT_CORRECTION_LIMIT = (15.0, 10.0)


def pd_gains(name: str, value: Any) -> np.ndarray:
    """Two finite gains >= 0 as a float array, else ValueError naming ``name``.

    Strings and bools are refused, not converted (``["3", "1"]`` is not two gains).
    """
    if is_real_number(value):  # two gains, not one for both: as documented
        raise ValueError(f"{name} must be two finite gains >= 0, got {value!r}")
    return number_entries(name, value, 2, positive=False, what="two finite gains >= 0")


def pd_torque(obs: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """The PD torque (N m), (..., 2): Kp e + Kd e_dot, eq. (19).

    With e = theta_c,ref - theta_c and e_dot its rate, read from the observation alone (its
    entries 0-1 are the clamped-angle error, 2-3 its rate).
    """
    obs = np.asarray(obs, dtype=float)
    return kp * obs[..., 0:2] + kd * obs[..., 2:4]


def pd_action(
    obs: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    torque_limit: np.ndarray,
    correction: np.ndarray | None = None,
) -> np.ndarray:
    """The env's normalized action: (PD torque + ``correction``) / torque limit, in [-1, 1]."""
    u = pd_torque(obs, kp, kd)
    if correction is not None:
        u = u + correction
    return np.clip(u / torque_limit, -1.0, 1.0)


@dataclass(frozen=True)
class TwoRateLoop:
    """Validated settings of the two-rate loop: a held correction on top of the PD.

    With ``compensation`` c > 0 the inner law is the residual-compensating PD's,
    u = u_PD - c r + correction, with r the monitor's joint residual after the previous
    control period (read at every control period, not held): residual RL on top of
    :class:`flexarm_gym.agents.ResidualCompensatingPD`.

    With ``gated`` the residual of a joint whose actuator the monitor's fault identification
    reads as stuck or lost is not fed back (``MonitorCore.joint_residual(gated=True)``):
    compensating a motor that does not respond only winds its command up to the torque limit,
    and that wound-up command reaches the joint at full torque the moment the motor recovers.

    Attributes:
        inner_steps: Control periods per policy step (the PD runs at every one).
        correction_limit: Largest correction per joint (N m): the policy's action times it.
        kp: PD proportional gains (N m/rad).
        kd: PD derivative gains (N m s/rad).
        compensation: Fraction of the joint residual fed back at every control period, in
            [0, 1] (0: the plain PD).
        gated: Feed back no residual of a joint identified as stuck or lost (needs
            ``compensation`` > 0 and the monitor's ``identification``).
    """

    inner_steps: int
    correction_limit: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    compensation: float = 0.0
    gated: bool = False

    @classmethod
    def from_args(
        cls,
        inner_steps: Any = DEFAULT_INNER_STEPS,
        correction_limit: Any = DEFAULT_CORRECTION_LIMIT,
        kp: Any = PAPER_KP,
        kd: Any = PAPER_KD,
        compensation: Any = 0.0,
        gated: Any = False,
        prefix: str = "",
    ) -> TwoRateLoop:
        """Check the settings; ValueError naming the bad value (after ``prefix``)."""
        if isinstance(inner_steps, bool) or not isinstance(inner_steps, int | np.integer):
            raise ValueError(f"{prefix}inner_steps must be a positive integer, got {inner_steps!r}")
        if inner_steps < 1:
            raise ValueError(f"{prefix}inner_steps must be a positive integer, got {inner_steps!r}")
        if is_real_number(correction_limit):
            raise ValueError(
                f"{prefix}correction_limit must be two positive numbers, got {correction_limit!r}"
            )
        limit = number_entries(
            prefix + "correction_limit", correction_limit, 2, what="two positive numbers"
        )
        compensation = fraction(prefix + "compensation", compensation)
        if not isinstance(gated, bool | np.bool_):
            raise ValueError(f"{prefix}gated must be True or False, got {gated!r}")
        if gated and not compensation:
            raise ValueError(
                f"{prefix}gated=True gates the residual compensation: it needs compensation > 0, "
                f"got compensation={compensation!r}"
            )
        return cls(
            int(inner_steps),
            limit,
            pd_gains(prefix + "kp", kp),
            pd_gains(prefix + "kd", kd),
            compensation,
            bool(gated),
        )

    def action(
        self,
        obs: np.ndarray,
        correction: np.ndarray,
        torque_limit: np.ndarray,
        residual: np.ndarray | None = None,
    ) -> np.ndarray:
        """The env action of one inner step: the PD on ``obs`` plus the held correction (N m).

        Args:
            obs: The observation(s), (..., >= 4): the clamped-angle error and its rate first.
            correction: The held correction (N m), (..., 2).
            torque_limit: The env's torque limits (N m), (2,).
            residual: The monitor's joint residual r_theta now (N m), (..., 2), gated when
                :attr:`gated` (``MonitorCore.joint_residual(gated=loop.gated)``); needed when
                :attr:`compensation` > 0, ignored otherwise.

        Raises:
            ValueError: If the loop compensates and ``residual`` is None.
        """
        if self.compensation:
            if residual is None:
                raise ValueError("a compensating two-rate loop needs the monitor's residual")
            correction = correction - self.compensation * residual
        return pd_action(obs, self.kp, self.kd, torque_limit, correction)
