"""State observer wrapper: the Flexarm's full state estimated from its measured outputs.

A real Flexarm measures the two motor angles and the tip deflection (theta_c1, theta_c2,
y_tip), not the modal coordinates or any rate. :class:`StateObserver` runs the extended Kalman
filter :class:`flexarm_gym.monitor.observer.FlexarmEKF` (the module docstring there has the model,
the tuning and why an EKF) at every sensor sample of every step, on those readings
(``last_samples.outputs``, noisy and quantized as the env's measurement model says) and the
commanded torque, and reports the estimate. It is what
``ResidualMonitor(state_source="observer")`` runs internally; this wrapper is for everything
else that needs the state: a policy acting on estimates, plots, a monitor of one's own. The
filter runs in the compiled sample loop of the monitor core
(:class:`flexarm_gym.monitor.core.MonitorCore`, one env), with FlexarmEKF's constants.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.monitor.core import EstimateView, MonitorCore, MonitorSettings
from flexarm_gym.validation import choice
from flexarm_gym.wrappers._common import flexarm_base

__all__ = ["StateObserver"]

OBSERVATION_OPTIONS = (None, "estimate")


class StateObserver(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Estimate (q, qd) (and the joint-torque disturbance d) from theta_c, y_tip and u.

    Info keys added at reset and every step (estimates at the step's last sample):

    * ``q_estimate`` (2+n,): (theta1, theta2, delta_1..n) (rad, kg^1/2 m).
    * ``qd_estimate`` (2+n,): their rates.
    * ``disturbance_estimate`` (2,): the filter's joint-torque disturbance d (N m), with
      ``disturbance=True``; None otherwise. With a correct model it converges to the
      delivered minus the commanded torque of a faulty actuator.
    * ``innovation`` (3,): reading minus prediction at the last sample (rad).
    * ``observer_diverged``: True once the filter has diverged (a non-finite estimate, e.g.
      a motor running away behind a frozen encoder). The episode then ends there
      (``terminated``, with the env's ``termination_penalty``), as with
      :class:`ResidualMonitor`'s observer, and the appended estimate is zeroed.

    The filter starts at every reset where the env starts: at rest, forearm straight, the
    joint angles read from the encoders.

    Args:
        env: A Flexarm env (possibly wrapped) whose ``unwrapped`` exposes ``last_samples``.
        model: The observer's model (default: the env's nominal one; with the env's
            ``model_error`` the plant differs from it, as on a real arm).
        observation: None (the env's observation unchanged) or ``"estimate"``: append
            ``(q_estimate, qd_estimate)`` to it, so that a policy on ``observation_mode=
            "outputs"`` sees the estimated deflection state.
        **observer: Arguments of FlexarmEKF (``disturbance``, ``disturbance_std``,
            ``process_noise``, ``measurement_noise``, ``initial_covariance``, ...).
    """

    def __init__(
        self,
        env: gym.Env,
        model: FlexarmModel | None = None,
        observation: str | None = None,
        **observer: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, model=model, observation=observation, **observer
        )
        gym.Wrapper.__init__(self, env)
        base = flexarm_base(env, "StateObserver")
        self.observation = choice("observation", observation, OBSERVATION_OPTIONS)
        # The monitor core runs the filter (its residual is not reported here); FlexarmEKF's
        # own default is the plain filter, so disturbance=False unless asked for.
        settings = MonitorSettings.create(
            base.model,
            base.sim_dt,
            {"model": model, "state_source": "observer", "observer": dict(observer)},
            observer_defaults={"disturbance": False},
        )
        self.model = settings.model
        self.core = MonitorCore(settings, 1)
        #: The filter's state at the end of the last step (a read-only view, as FlexarmEKF).
        self.observer = EstimateView(self.core, 0)
        if observation == "estimate":
            extra = 2 * self.model.nq
            low = np.concatenate([env.observation_space.low, np.full(extra, -1e3, np.float32)])
            high = np.concatenate([env.observation_space.high, np.full(extra, 1e3, np.float32)])
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._all = np.ones(1, dtype=bool)
        self._base = base
        self._started = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and restart the filter from its first reading."""
        obs, info = self.env.reset(seed=seed, options=options)
        samples = self.env.unwrapped.last_samples
        self.core.reset(self._all, samples.q[-1:], samples.outputs[-1:])
        self._started = True
        return self._observe(obs), self._annotate(info)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step the env and run the filter over every sensor sample of the step."""
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.core.update_from_env(self._base)
        if not terminated and self.core.diverged[0]:
            # The filter diverged: the episode ends here, as ResidualMonitor's ends it.
            terminated = True
            reward -= self._base.termination_penalty
        return self._observe(obs), reward, terminated, truncated, self._annotate(info)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        if self.observation is None:
            return obs
        x = self.core.Z[0, : 2 * self.model.nq]
        # A diverged filter's estimate is not finite: the last observation stays finite.
        x = np.zeros_like(x) if self.core.diverged[0] else np.clip(x, -1e3, 1e3)
        return np.concatenate([obs, x]).astype(np.float32)

    def _annotate(self, info: dict[str, Any]) -> dict[str, Any]:
        z, nq = self.core.Z[0], self.model.nq
        info.update(
            q_estimate=z[:nq].copy(),
            qd_estimate=z[nq : 2 * nq].copy(),
            disturbance_estimate=z[2 * nq :].copy() if self.observer.disturbance else None,
            innovation=self.core.innovation[0].copy(),
            observer_diverged=bool(self.core.diverged[0]),
        )
        return info
