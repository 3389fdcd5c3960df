"""The paper's decentralized PD on the clamped joint angles, eqs. (19)-(20)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from flexarm_gym.sim.control import PAPER_KD, PAPER_KP, pd_gains, pd_torque
from flexarm_gym.validation import fraction


class PDController:
    """u = Kp (theta_c,des - theta_c) + Kd (theta_c,des_dot - theta_c_dot), eq. (19).

    Acts from the observation alone (its first four entries are the clamped-angle error and
    its rate) and returns the normalized action of Flexarm-v0. ``predict`` has the signature
    of a stable-baselines3 policy, so the PD runs wherever a learned policy does. The law and
    the gains are :mod:`flexarm_gym.sim.control`'s (the vector env's ``inner_pd`` loop uses them
    too).

    Args:
        env: The Flexarm env (possibly wrapped); its torque limits scale the action.
        kp: Proportional gains (N m/rad), default the paper's (3, 1).
        kd: Derivative gains (N m s/rad), default the paper's (1.5, 1).
    """

    def __init__(
        self,
        env: gym.Env,
        kp: tuple[float, float] = PAPER_KP,
        kd: tuple[float, float] = PAPER_KD,
    ) -> None:
        self.kp = pd_gains("kp", kp)
        self.kd = pd_gains("kd", kd)
        self.torque_limit = np.asarray(env.unwrapped.torque_limit, dtype=float)

    def torque(self, obs: np.ndarray) -> np.ndarray:
        """Commanded torque (N m) for an observation (..., obs_dim)."""
        return pd_torque(obs, self.kp, self.kd)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style: the normalized action (float32, clipped to [-1, 1]) and ``state``."""
        action = np.clip(self.torque(observation) / self.torque_limit, -1.0, 1.0)
        return action.astype(np.float32), state


class ResidualCompensatingPD(PDController):
    """The PD plus the monitor's torque estimate fed back: u = u_PD - r.

    The cheapest fault accommodation: the residual estimates the extra joint torque (delivered
    minus commanded, or the joint rows of J^T F), so subtracting it makes the delivered torque
    approach the PD's. A loss of effectiveness e then needs u = u_PD / e, reached through the
    filter of the residual (gain 1 - e < 1 per round, so it converges). It needs the residual in
    the observation: wrap the env in ``ResidualMonitor(env, observation="residual")`` (or build
    a ``FlexarmVectorEnv`` with ``monitor={"observation": "residual"}``, whose batch of
    observations it acts on alike); r is then the last two entries.

    Args:
        env: The monitored env (its observation ends with r_theta).
        kp: Proportional gains (N m/rad).
        kd: Derivative gains (N m s/rad).
        compensation: Fraction of the residual fed back, in [0, 1].
    """

    def __init__(
        self,
        env: gym.Env,
        kp: tuple[float, float] = PAPER_KP,
        kd: tuple[float, float] = PAPER_KD,
        compensation: float = 1.0,
    ) -> None:
        super().__init__(env, kp, kd)
        if isinstance(env, gym.vector.VectorEnv):
            # A FlexarmVectorEnv: its per-env observation against the env's own.
            size = env.single_observation_space.shape[0]
            base_size = env.settings.observation_space().shape[0]
        else:
            size = env.observation_space.shape[0]
            base_size = env.unwrapped.observation_space.shape[0]
        if size != base_size + 2:
            raise ValueError(
                "ResidualCompensatingPD needs the residual in the observation: wrap the env in "
                "ResidualMonitor(env, observation='residual') (a vector env: "
                "monitor={'observation': 'residual'}); got an observation of size "
                f"{size} for an env of {base_size}"
            )
        self.compensation = fraction("compensation", compensation)

    def torque(self, obs: np.ndarray) -> np.ndarray:
        """Commanded torque (N m): the PD's minus the residual."""
        obs = np.asarray(obs, dtype=float)
        return super().torque(obs) - self.compensation * obs[..., -2:]
