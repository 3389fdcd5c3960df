"""A learned correction on top of the paper's PD: a two-rate closed loop.

The PD runs at the env's control period (2 ms by default), which the flexible forearm needs
(held for 10 ms it chatters into saturation); the policy acts every ``inner_steps`` control
periods (20 ms by default) and adds a correction torque held in between. A policy acting at
the PD's rate would make 15000-step episodes for SB3; at 20 ms they are 1500.

With ``compensation`` the inner law is the residual-compensating PD's, u = u_PD - c r, read
from the monitor at every control period: the policy's correction is then residual RL on top
of :class:`flexarm_gym.agents.ResidualCompensatingPD`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flexarm_gym.sim.control import (
    DEFAULT_CORRECTION_LIMIT,
    DEFAULT_INNER_STEPS,
    PAPER_KD,
    PAPER_KP,
    TwoRateLoop,
)
from flexarm_gym.validation import real_array
from flexarm_gym.wrappers import ResidualMonitor


class PDResidualAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Policy action = a correction added to the PD torque; the PD runs every inner step.

    Action: ``Box(-1, 1, (2,))``, the correction normalized by ``correction_limit`` (N m).
    ``metadata["render_fps"]`` is 1 / :attr:`policy_period` (50 by default), one frame per
    policy step.
    Observation: the wrapped env's, at the end of the policy step. Reward: the mean of the
    inner rewards (the env's scale). Info: the last inner step's, plus ``u_correction``
    (N m) and ``inner_steps`` (how many ran: fewer when the episode ended inside).

    Args:
        env: A Flexarm env, possibly wrapped (e.g. by ResidualMonitor), whose observation
            starts with the clamped-angle error and its rate.
        inner_steps: Control periods per policy step (policy period = inner_steps x control
            period).
        correction_limit: Largest correction per joint (N m).
        kp: PD proportional gains (N m/rad).
        kd: PD derivative gains (N m s/rad).
        compensation: Fraction of the monitor's joint residual r_theta subtracted from the
            torque at every control period, in [0, 1] (0: the plain PD). Needs a
            :class:`flexarm_gym.wrappers.ResidualMonitor` in ``env``; its residual is fed
            back whatever it appends to the observation.
        gated: Feed back no residual of a joint that the monitor's fault identification
            reads as stuck or lost (:class:`flexarm_gym.sim.control.TwoRateLoop`); needs
            ``compensation`` > 0 and the monitor's ``identification``.
    """

    def __init__(
        self,
        env: gym.Env,
        inner_steps: int = DEFAULT_INNER_STEPS,
        correction_limit: tuple[float, float] = DEFAULT_CORRECTION_LIMIT,
        kp: tuple[float, float] = PAPER_KP,
        kd: tuple[float, float] = PAPER_KD,
        compensation: float = 0.0,
        gated: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            inner_steps=inner_steps,
            correction_limit=correction_limit,
            kp=kp,
            kd=kd,
            compensation=compensation,
            gated=gated,
        )
        gym.Wrapper.__init__(self, env)
        # The loop's law and checks are the core's, shared with the vector env's inner_pd.
        self.loop = TwoRateLoop.from_args(
            inner_steps, correction_limit, kp, kd, compensation, gated
        )
        self.inner_steps = self.loop.inner_steps
        self.correction_limit = self.loop.correction_limit
        self.compensation = self.loop.compensation
        self._core = None
        if self.compensation:
            monitor = _find_monitor(env)
            if monitor is None:
                raise ValueError(
                    "PDResidualAction with compensation needs a ResidualMonitor in the env "
                    f"(compensation={compensation!r}); wrap the env in ResidualMonitor first"
                )
            self._core = monitor.core
            if self.loop.gated and self._core.identifier is None:
                raise ValueError(
                    "PDResidualAction with gated=True needs the ResidualMonitor's fault "
                    "identification (ResidualMonitor(..., identification=True))"
                )
        self.torque_limit = np.asarray(env.unwrapped.torque_limit, dtype=float)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        # One frame per policy step: RecordVideo over this wrapper plays in simulated time.
        self.metadata = {**env.metadata, "render_fps": 1.0 / self.policy_period}
        self._obs: np.ndarray | None = None

    @property
    def policy_period(self) -> float:
        """Time between policy actions (s)."""
        return self.inner_steps * self.env.unwrapped.control_period

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env; the PD needs no state of its own."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Run ``inner_steps`` PD steps with the correction held."""
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = real_array("action", action, (2,))
        correction = np.clip(a, -1.0, 1.0) * self.correction_limit
        total = 0.0
        obs, terminated, truncated, info = self._obs, False, False, {}
        done = 0
        core = self._core
        for _ in range(self.inner_steps):
            residual = None if core is None else core.joint_residual(gated=self.loop.gated)[0]
            action = self.loop.action(obs, correction, self.torque_limit, residual)
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            done += 1
            if terminated or truncated:
                break
        self._obs = obs
        info["u_correction"] = correction
        info["inner_steps"] = done
        return obs, total / done, terminated, truncated, info


def _find_monitor(env: gym.Env) -> ResidualMonitor | None:
    """The ResidualMonitor in the wrapper chain of ``env``, or None."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, ResidualMonitor):
            return env
        env = env.env
    return None
