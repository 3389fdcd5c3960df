"""A learned correction on top of the paper's PD: a two-rate closed loop.

The PD runs at the env's control period (2 ms by default), which the flexible forearm needs
(held for 10 ms it chatters into saturation); the policy acts every ``inner_steps`` control
periods (20 ms by default) and adds a correction torque held in between. A policy acting at
the PD's rate would make 15000-step episodes for SB3; at 20 ms they are 1500.

With ``compensation`` the inner law is the residual-compensating PD's, u = u_PD - c r, read
from the monitor at every control period: the policy's correction is then residual RL on top
of :class:`flexarm_gym.agents.ResidualCompensatingPD`.

With a ``shield`` (:class:`ShieldSettings`, off by default) a supervisor stands between the
policy and the loop: per joint it hands the joint back to the inner law (the compensating PD,
or the PD) when the measured tracking error or the monitor's fault identification says the
correction is not helping, and ramps the correction back in once the joint tracks again
(:class:`CorrectionShield`; :class:`ShieldedVectorEnv` for the vector env's loop).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flexarm_gym.monitor.identification import FAULT_ESTIMATE_CODES
from flexarm_gym.sim.control import (
    DEFAULT_CORRECTION_LIMIT,
    DEFAULT_INNER_STEPS,
    PAPER_KD,
    PAPER_KP,
    TwoRateLoop,
)
from flexarm_gym.validation import (
    action_batch,
    boolean,
    nonnegative_number,
    positive_number,
    real_array,
)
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
        shield: None (default: no supervisor), True (:class:`ShieldSettings`' defaults), a
            dict of :data:`SHIELD_OPTIONS` or a :class:`ShieldSettings`: the supervisor of the
            correction (:class:`CorrectionShield`); one that reads the identification needs a
            :class:`flexarm_gym.wrappers.ResidualMonitor` with ``identification``. Info then
            has ``shield_scale`` (2,), the fraction of the policy's correction applied.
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
        shield: Any = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            inner_steps=inner_steps,
            correction_limit=correction_limit,
            kp=kp,
            kd=kd,
            compensation=compensation,
            gated=gated,
            shield=shield,
        )
        gym.Wrapper.__init__(self, env)
        # The loop's law and checks are the core's, shared with the vector env's inner_pd.
        self.loop = TwoRateLoop.from_args(
            inner_steps, correction_limit, kp, kd, compensation, gated
        )
        self.inner_steps = self.loop.inner_steps
        self.correction_limit = self.loop.correction_limit
        self.compensation = self.loop.compensation
        shield_settings = ShieldSettings.from_args(shield)  # checked before anything is built
        self._core = None
        monitor = _find_monitor(env)
        if self.compensation:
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
        self.shield: CorrectionShield | None = None
        if shield_settings is not None:
            shield_reading(None if monitor is None else monitor.core, shield_settings)
            self._shield_core = None if monitor is None else monitor.core
            self.shield = CorrectionShield(
                shield_settings, 1, self.inner_steps * env.unwrapped.control_period,
                self.correction_limit,
            )  # fmt: skip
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
        """Reset the env; the PD needs no state of its own, the shield starts afresh."""
        obs, info = self.env.reset(seed=seed, options=options)
        if self.shield is not None:
            self.shield.reset()
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Run ``inner_steps`` PD steps with the correction held."""
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = real_array("action", action, (2,))
        correction = np.clip(a, -1.0, 1.0) * self.correction_limit
        if self.shield is not None:
            reading = shield_reading(self._shield_core, self.shield.settings)
            correction = self.shield.apply(
                correction[None], np.asarray(self._obs, dtype=float)[None, :2], reading
            )[0]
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
        if self.shield is not None:
            info["shield_scale"] = self.shield.scale[0].copy()
        return obs, total / done, terminated, truncated, info


def _find_monitor(env: gym.Env) -> ResidualMonitor | None:
    """The ResidualMonitor in the wrapper chain of ``env``, or None."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, ResidualMonitor):
            return env
        env = env.env
    return None


# --------------------------------------------------------------------------------------------
# The supervisor (shield) of the learned correction
# --------------------------------------------------------------------------------------------

#: The shield's options and their defaults (:class:`ShieldSettings`).
SHIELD_OPTIONS: dict[str, Any] = {
    "error_bound": 1.0,
    "unactuated": True,
    "reengage_error": 0.3,
    "hold_time": 0.5,
    "release_time": 0.1,
    "reengage_time": 2.0,
    "rate_limit": None,
    "whole_arm": False,
    "drifting": False,
}


@dataclass(frozen=True)
class ShieldSettings:
    """Validated settings of the supervisor of the learned correction (:class:`CorrectionShield`).

    The shield reads only what the closed loop has: the measured clamped-angle tracking error
    (the observation's first two entries) and the monitor's fault identification
    (:meth:`flexarm_gym.monitor.identification.FaultIdentifier.unactuated`), never the
    scenario. Per joint, at every policy step, it *releases* the joint (its correction ramps to
    0 within ``release_time``, leaving the inner law, the compensating PD or the PD, alone)
    when |error| exceeds ``error_bound`` or, with ``unactuated``, the identification reads the
    joint's actuator as stuck or lost; it *re-engages* the joint once |error| has stayed below
    ``reengage_error`` and the actuator has read as responding for ``hold_time``, ramping the
    correction back to the policy's within ``reengage_time``. ``rate_limit`` also bounds how
    fast the applied correction may change. With ``drifting`` a joint whose actuator the
    identification reads as drifting is released too, and re-engages only once it no longer
    reads so: the correction's torque during a drift is what a motor that then sticks locks
    in, which no release after the lock undoes.

    Why: the policies were trained on episodes that end at a 2 rad error, so none has seen a
    joint recover from a multi-rad error; at such states the correction is an extrapolation,
    and the PD is the law known to hold the arm (issue 25).

    Attributes:
        error_bound: |tracking error| per joint (rad) beyond which the joint is released;
            None: not checked.
        unactuated: Release a joint whose actuator the identification reads as stuck or lost
            (needs the monitor's ``identification``).
        reengage_error: |tracking error| (rad) below which a released joint may re-engage,
            <= ``error_bound``.
        hold_time: How long (s) the re-engagement conditions must hold, >= 0.
        release_time: Ramp time (s) of the correction from the policy's to 0, >= 0 (0: at
            once).
        reengage_time: Ramp time (s) from 0 back to the policy's, >= 0.
        rate_limit: Largest change of the applied correction (N m/s) per joint; None: no limit.
        whole_arm: Release both joints when either trips, and re-engage them together once
            both are calm: the loop is then the inner law alone while the arm is far off (the
            policy's correction of one joint is computed from the other joint's state too,
            which it never saw that far off).
        drifting: Release a joint whose actuator the identification reads as drifting (kind
            ``"drift"``), until it no longer does (needs the monitor's ``identification``).
    """

    error_bound: float | None = 1.0
    unactuated: bool = True
    reengage_error: float = 0.3
    hold_time: float = 0.5
    release_time: float = 0.1
    reengage_time: float = 2.0
    rate_limit: float | None = None
    whole_arm: bool = False
    drifting: bool = False

    @property
    def reads_identification(self) -> bool:
        """Whether the shield reads the monitor's fault identification."""
        return self.unactuated or self.drifting

    @classmethod
    def from_args(cls, spec: Any = True, prefix: str = "shield ") -> ShieldSettings | None:
        """The settings from a spec: None or False (no shield), True (the defaults), or a dict.

        Args:
            spec: None/False, True, a dict of :data:`SHIELD_OPTIONS` entries (the others keep
                their defaults) or a :class:`ShieldSettings`.
            prefix: Put before the option's name in the error messages.

        Returns:
            The settings, or None for no shield.

        Raises:
            ValueError: Naming the bad option and its value: an unknown key, a negative time,
                a bound that is not a positive number, ``reengage_error`` above
                ``error_bound``, or a shield that checks nothing.
        """
        if spec is None or spec is False:
            return None
        if isinstance(spec, ShieldSettings):
            spec = dataclasses.asdict(spec)
        elif spec is True:
            spec = {}
        if not isinstance(spec, Mapping):
            name = prefix.strip() or "shield"
            raise ValueError(f"{name} must be None, a bool or a dict, got {spec!r}")
        unknown = sorted(set(spec) - set(SHIELD_OPTIONS))
        if unknown:
            raise ValueError(
                f"unknown {prefix}options {unknown}; known: {', '.join(SHIELD_OPTIONS)}"
            )
        o = {**SHIELD_OPTIONS, **spec}
        bound = o["error_bound"]
        bound = None if bound is None else positive_number(prefix + "error_bound", bound)
        unactuated = boolean(prefix + "unactuated", o["unactuated"])
        drifting = boolean(prefix + "drifting", o["drifting"])
        if bound is None and not unactuated and not drifting:
            raise ValueError(
                f"{prefix}checks nothing: error_bound=None, unactuated=False and "
                "drifting=False (pass shield=None for no shield)"
            )
        reengage = positive_number(prefix + "reengage_error", o["reengage_error"])
        if bound is not None and reengage > bound:
            raise ValueError(
                f"{prefix}reengage_error must be <= error_bound ({bound!r}), got "
                f"{o['reengage_error']!r}"
            )
        rate = o["rate_limit"]
        return cls(
            error_bound=bound,
            unactuated=unactuated,
            reengage_error=reengage,
            hold_time=nonnegative_number(prefix + "hold_time", o["hold_time"]),
            release_time=nonnegative_number(prefix + "release_time", o["release_time"]),
            reengage_time=nonnegative_number(prefix + "reengage_time", o["reengage_time"]),
            rate_limit=None if rate is None else positive_number(prefix + "rate_limit", rate),
            whole_arm=boolean(prefix + "whole_arm", o["whole_arm"]),
            drifting=drifting,
        )


#: Named shields of the comparison (a method ``<method>+<variant>``): the full shield and the
#: ablation of its parts.
SHIELD_VARIANTS: dict[str, ShieldSettings] = {
    "shield": ShieldSettings(),
    "shield_error": ShieldSettings(unactuated=False),
    "shield_ident": ShieldSettings(error_bound=None),
    "shield_rate": ShieldSettings(rate_limit=100.0),
    "shield_arm": ShieldSettings(unactuated=False, whole_arm=True),
    # shield_arm, and both joints also released while the identification reads a drift.
    "shield_arm_drift": ShieldSettings(unactuated=False, whole_arm=True, drifting=True),
}


class CorrectionShield:
    """The shield's state for N closed loops side by side, and its law (one home).

    :class:`PDResidualAction` (one env) and :class:`ShieldedVectorEnv` (the vector env) both
    call :meth:`apply` once per policy step on the correction the policy asks for.

    Args:
        settings: The validated settings.
        num_envs: N.
        policy_period: Time between two :meth:`apply` calls (s).
        correction_limit: Largest correction per joint (N m), (2,): the rate limit's scale.
    """

    def __init__(
        self,
        settings: ShieldSettings,
        num_envs: int,
        policy_period: float,
        correction_limit: np.ndarray,
    ) -> None:
        self.settings = settings
        self.num_envs = int(num_envs)
        self.dt = float(policy_period)
        self.correction_limit = np.asarray(correction_limit, dtype=float)
        #: Per env and joint: the fraction of the policy's correction applied, in [0, 1].
        self.scale = np.ones((self.num_envs, 2))
        #: Per env and joint: whether the joint is engaged (False: released to the inner law).
        self.engaged = np.ones((self.num_envs, 2), dtype=bool)
        #: Per env and joint: how long (s) the re-engagement conditions have held.
        self.calm_time = np.zeros((self.num_envs, 2))
        #: Per env and joint: the correction applied at the last policy step (N m).
        self.applied = np.zeros((self.num_envs, 2))

    def reset(self, rows: np.ndarray | slice = slice(None)) -> None:
        """Start the envs ``rows`` afresh: engaged, full scale, no correction applied yet."""
        self.scale[rows] = 1.0
        self.engaged[rows] = True
        self.calm_time[rows] = 0.0
        self.applied[rows] = 0.0

    def apply(
        self, correction: np.ndarray, error: np.ndarray, unactuated: np.ndarray | None
    ) -> np.ndarray:
        """The correction to apply this policy step (N m), (N, 2), and the state advanced.

        Args:
            correction: The policy's correction (N m), (N, 2).
            error: The measured clamped-angle tracking error (rad), (N, 2): the observation's
                first two entries.
            unactuated: Per joint, (N, 2) bool, whether the identification reads the actuator
                as not responding the way the settings ask (:func:`shield_reading`: stuck or
                lost with ``unactuated``, drifting with ``drifting``); None when the monitor
                runs no identification (needs both off).

        Raises:
            ValueError: If the settings read the identification and ``unactuated`` is None.
        """
        s = self.settings
        error = np.abs(np.asarray(error, dtype=float))
        trip = np.zeros(error.shape, dtype=bool)
        if s.error_bound is not None:
            trip |= error > s.error_bound
        responding = np.ones(error.shape, dtype=bool)
        if s.reads_identification:
            if unactuated is None:
                raise ValueError(
                    "a shield with unactuated=True or drifting=True needs the fault identification"
                )
            stuck = np.asarray(unactuated, dtype=bool)
            trip |= stuck
            responding = ~stuck
        calm = ~trip & responding & (error < s.reengage_error)
        if s.whole_arm:  # one decision for both joints
            trip = np.broadcast_to(trip.any(axis=-1, keepdims=True), trip.shape)
            calm = np.broadcast_to(calm.all(axis=-1, keepdims=True), calm.shape)
        self.engaged &= ~trip
        self.calm_time = np.where(calm & ~self.engaged, self.calm_time + self.dt, 0.0)
        self.engaged |= self.calm_time >= s.hold_time
        down = 1.0 if s.release_time == 0 else self.dt / s.release_time
        up = 1.0 if s.reengage_time == 0 else self.dt / s.reengage_time
        self.scale = np.where(
            self.engaged, np.minimum(self.scale + up, 1.0), np.maximum(self.scale - down, 0.0)
        )
        out = self.scale * np.asarray(correction, dtype=float)
        if s.rate_limit is not None:
            step = s.rate_limit * self.dt
            out = np.clip(out, self.applied - step, self.applied + step)
        self.applied = out
        return out


def shield_reading(core: Any, settings: ShieldSettings) -> np.ndarray | None:
    """What the shield reads of a monitor core, (N, 2) bool, or None if it reads nothing.

    Per joint: the actuator reads as stuck or lost (with ``unactuated``) or as drifting (with
    ``drifting``), from the identification's current kind.
    """
    if not settings.reads_identification:
        return None
    if core is None or core.identifier is None:
        raise ValueError(
            "a shield with unactuated=True or drifting=True needs the monitor's fault "
            "identification (identification=True)"
        )
    identifier = core.identifier
    flags = np.zeros((identifier.n_envs, 2), dtype=bool)
    if settings.unactuated:
        flags |= identifier.unactuated()
    if settings.drifting:
        flags |= identifier.estimates(codes=True)["kind"] == FAULT_ESTIMATE_CODES["drift"]
    return flags


class ShieldedVectorEnv(gym.vector.VectorWrapper):
    """The shield on a vector env's two-rate loop: each action is the shielded correction.

    Wraps a :class:`flexarm_gym.envs.vector_env.FlexarmVectorEnv` with ``inner_pd`` (and, for a
    shield that reads the identification, the monitor's ``identification``): every step, the
    policy's normalized correction goes through :meth:`CorrectionShield.apply` with the
    observation's error and the monitor's reading, then to the env. An env's shield state
    starts afresh at its reset (at the step after its episode ended with NEXT_STEP autoreset,
    in that step with SAME_STEP).
    Infos gain ``shield_scale`` (N, 2), the fraction of the correction applied.

    Args:
        env: The vector env.
        shield: The shield's settings (or a spec :meth:`ShieldSettings.from_args` takes).

    Raises:
        ValueError: If the env has no ``inner_pd`` loop, the settings are bad, or they read the
            identification and the env's monitor runs none.
    """

    def __init__(self, env: gym.vector.VectorEnv, shield: Any = True) -> None:
        super().__init__(env)
        base = env.unwrapped
        inner = getattr(base, "_inner", None)
        if inner is None:
            raise ValueError("ShieldedVectorEnv needs a vector env with an inner_pd loop")
        settings = ShieldSettings.from_args(shield)
        if settings is None:
            raise ValueError(f"ShieldedVectorEnv needs a shield, got {shield!r}")
        self._core = getattr(base, "monitor_core", None)
        shield_reading(self._core, settings)  # refuses a missing identification now
        self._limit = inner.correction_limit
        period = inner.inner_steps * base.settings.action_repeat * base.settings.sim_dt
        self.shield = CorrectionShield(settings, self.num_envs, period, self._limit)
        self._obs: np.ndarray | None = None
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    def reset(
        self, *, seed: Any = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the envs (those of ``options["reset_mask"]``) and their shield state."""
        obs, info = self.env.reset(seed=seed, options=options)
        mask = None if options is None else options.get("reset_mask")
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.shield.reset(rows)
        self._needs_reset[rows] = False
        self._obs = obs
        return obs, info

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Shield the policy's corrections, then step the env."""
        if self._obs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = action_batch("actions", actions, (self.num_envs, 2))
        if self._needs_reset.any():  # NEXT_STEP: these envs reset in this step
            self.shield.reset(self._needs_reset)
        correction = np.clip(a, -1.0, 1.0) * self._limit
        reading = shield_reading(self._core, self.shield.settings)
        shielded = self.shield.apply(correction, self._obs[:, :2], reading)
        obs, rewards, terminated, truncated, info = self.env.step(shielded / self._limit)
        info["shield_scale"] = self.shield.scale.copy()
        info["_shield_scale"] = np.ones(self.num_envs, dtype=bool)
        done = terminated | truncated
        if self.env.unwrapped.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP:
            self.shield.reset(done)  # those envs have started over in this step
        else:  # NEXT_STEP resets them at the next step; DISABLED through reset(reset_mask)
            self._needs_reset = done
        self._obs = obs
        return obs, rewards, terminated, truncated, info
