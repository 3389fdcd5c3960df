"""The paper's decentralized PD on the clamped joint angles, eqs. (19)-(20)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class PDController:
    """u = Kp (theta_c,des - theta_c) + Kd (theta_c,des_dot - theta_c_dot), eq. (19).

    Acts from the observation alone (its first four entries are the clamped-angle error and
    its rate) and returns the normalized action of Flexarm-v0. ``predict`` has the signature
    of a stable-baselines3 policy, so the PD runs wherever a learned policy does.

    Args:
        env: The Flexarm env (possibly wrapped); its torque limits scale the action.
        kp: Proportional gains (N m/rad), default the paper's (3, 1).
        kd: Derivative gains (N m s/rad), default the paper's (1.5, 1).
    """

    def __init__(
        self,
        env: gym.Env,
        kp: tuple[float, float] = (3.0, 1.0),
        kd: tuple[float, float] = (1.5, 1.0),
    ) -> None:
        self.kp = _gains("kp", kp)
        self.kd = _gains("kd", kd)
        self.torque_limit = np.asarray(env.unwrapped.torque_limit, dtype=float)

    def torque(self, obs: np.ndarray) -> np.ndarray:
        """Commanded torque (N m) for an observation (..., obs_dim)."""
        obs = np.asarray(obs, dtype=float)
        return self.kp * obs[..., 0:2] + self.kd * obs[..., 2:4]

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


def _gains(name: str, value: Any) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be two finite gains >= 0, got {value!r}")
    return arr
