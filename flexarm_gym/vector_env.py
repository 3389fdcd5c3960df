"""A natively batched Flexarm vector env: N arms stepped by one compiled call.

Registered as the ``vector_entry_point`` of Flexarm-v0::

    envs = gym.make_vec("Flexarm-v0", num_envs=1024, scenario="random", monitor=True)

It computes exactly what N :class:`~flexarm_gym.env.FlexarmEnv` (each wrapped in a
:class:`flexarm_gym.wrappers.ResidualMonitor` when ``monitor`` is on) would, with the same compiled
engine (:mod:`flexarm_gym.engine`) and the same task code (:mod:`flexarm_gym.task`); the
tests compare the two side by side to 1e-9.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from flexarm_gym.engine import ScenarioSlots, advance
from flexarm_gym.env import FlexarmEnv, _resolve_scenario, parse_reset_options
from flexarm_gym.monitor import MonitorCore, MonitorSettings
from flexarm_gym.scenario import Scenario, ScenarioDistribution
from flexarm_gym.task import output_matrix, reference_batch

#: FlexarmEnv options the vector env does not implement (see the class docstring).
_SINGLE_ENV_ONLY = ("model_error", "quantization")


class FlexarmVectorEnv(VectorEnv):
    """N Flexarm-v0 envs in one batch, with per-env scenarios and an optional batched monitor.

    Arguments are those of :class:`~flexarm_gym.env.FlexarmEnv` (validated by it), plus:

    * ``num_envs``: N.
    * ``scenario``: one scenario spec for every env (a ScenarioDistribution or ``"random"``
      draws one per env and episode, from that env's generator), or a list of N specs.
    * ``monitor``: False, True, or a dict of :class:`flexarm_gym.wrappers.ResidualMonitor`
      arguments, all of them (``gain``, ``threshold`` (one or one per joint), ``model``,
      ``observation``, ``state_source``, ``observer``, ``blanking``, ``uncertainty``, ...),
      validated by the same :class:`flexarm_gym.monitor.MonitorSettings` (the same
      ValueErrors) and computed by the same :class:`flexarm_gym.monitor.MonitorCore`, for the N
      envs at once. Infos then carry the wrapper's keys batched: ``residual`` (N, 2),
      ``residual_full``, ``detected``, ``residual_exceeds``, ``isolation`` and ``diagnosis``
      (string arrays), ``first_detection_time`` (N,) and ``joint_detection_times`` (N, 2)
      (floats, +inf until a detection), ``threshold``, ``residual_uncertainty``,
      ``residual_peak``; ``contact_estimate`` is an object array (None or the wrapper's
      dict). The observer (``state_source="observer"``) reads the noise-free sensor outputs
      of every sample; with ``sensor_noise`` it is refused for now (the single env's reads
      noisy ones).
    * ``autoreset_mode``: NEXT_STEP (default, as gymnasium's vector envs) or SAME_STEP (what
      SB3 needs; see :class:`flexarm_gym.sb3_adapter.SB3VecEnvAdapter`).
    * ``max_episode_steps``: optional step limit per episode (``make_vec`` passes the spec's);
      the env also truncates at ``duration`` by itself.
    * ``inner_pd``: None, or a dict (``inner_steps`` = 10, ``correction_limit`` = (15, 10) N m,
      ``kp``, ``kd`` = the paper's gains) for the two-rate loop of
      :class:`flexarm_gym.agents.PDResidualAction`, batched: each step runs the PD every control
      period for ``inner_steps`` periods, and the action is the normalized correction added to it.

    Measurement model: ``sensor_noise`` acts on the observation exactly as in the single env
    (its per-sample readings are not exposed here: the vector env has no ``last_samples``).
    ``model_error`` and ``quantization`` are supported by the single env only for now and
    raise ValueError here.

    Seeding: ``reset(seed=s)`` seeds env i with ``s + i`` (a list seeds each env), exactly as
    N single envs reset with those seeds; autoresets continue each env's generator.
    :attr:`np_random_seed` and :attr:`np_random` are the per-env tuples SyncVectorEnv gives.

    Infos are what gymnasium's ``SyncVectorEnv`` over N single envs gives (the tests compare
    the two step for step): dicts of arrays with ``_key`` masks, all True for the keys every
    env reports; in SAME_STEP mode ``final_obs`` and ``final_info`` hold the finished envs'
    entries only (``final_info`` built by gymnasium's own ``_add_info``: zeros or None where
    an env did not finish, masks True for the finished ones). No array is changed after it
    was returned.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: Any = None,
        monitor: bool | dict[str, Any] = False,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        inner_pd: dict[str, Any] | None = None,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if env_kwargs.get("render_mode") is not None:
            raise ValueError(
                f"FlexarmVectorEnv does not render, got render_mode={env_kwargs['render_mode']!r}"
            )
        for key in _SINGLE_ENV_ONLY:
            if env_kwargs.get(key) is not None:
                raise ValueError(
                    f"FlexarmVectorEnv does not support {key}={env_kwargs[key]!r} yet: it is "
                    "supported by the single FlexarmEnv only for now (the vector env does not "
                    "expose per-sample sensor outputs, nor a plant per env)"
                )
        self.num_envs = int(num_envs)
        specs = list(scenario) if isinstance(scenario, list | tuple) else [scenario] * self.num_envs
        if len(specs) != self.num_envs:
            raise ValueError(f"scenario list has {len(specs)} entries for {self.num_envs} envs")
        self._sources = [_resolve_scenario(s, "FlexarmVectorEnv") for s in specs]
        # A single env validates every other argument and holds the settings.
        self.proto = FlexarmEnv(scenario=None, **env_kwargs)
        for src in self._sources:
            if isinstance(src, Scenario):
                src.validate_for_arm((self.proto.model.l1, self.proto.model.l2))
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}"
            ) from None
        if self.autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}"
            )
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int | np.integer)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or a positive integer, got {max_episode_steps!r}"
            )
        self.max_episode_steps = max_episode_steps
        self.model = self.proto.model
        self._sensor_map = np.ascontiguousarray(
            output_matrix(self.model)[[0, 1, 4], : self.model.nq]
        )
        self._setup_monitor(monitor, env_kwargs.get("sensor_noise"))
        self._inner = _inner_pd_settings(inner_pd)

        self.single_action_space = self.proto.action_space
        obs_space = self.proto.observation_space
        if self._monitor_observation is not None:
            extra = 2 if self._monitor_observation == "residual" else self.model.nq
            low = np.concatenate([obs_space.low, np.full(extra, -1e3, np.float32)])
            high = np.concatenate([obs_space.high, np.full(extra, 1e3, np.float32)])
            obs_space = spaces.Box(low, high, dtype=np.float32)
        self.single_observation_space = obs_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n, nq = self.num_envs, self.model.nq
        p = self.proto
        self._km = p._kernel_model
        self._slots = ScenarioSlots.empty(n, self.model.n_modes, 0, 0)
        self._Q = np.zeros((n, nq))
        self._V = np.zeros((n, nq))
        self._substeps = np.zeros(n, dtype=np.int64)
        self._steps = np.zeros(n, dtype=np.int64)
        self._n_done = np.zeros(n, dtype=np.int64)
        self._u_cmd = np.zeros((n, 2))
        self._u_del = np.zeros((n, 2))
        self._fault_flags = np.zeros((n, 2), dtype=np.bool_)
        self._contact_flags = np.zeros((n, 2), dtype=np.bool_)
        self._tau = np.zeros((n, nq))
        self._terminated = np.zeros(n, dtype=np.bool_)
        self._U = np.zeros((n, 2))
        self._saved = np.zeros((n, 2, nq))
        self._force = np.zeros((n, 0, 2))
        self._samples_q = np.zeros((n, p.action_repeat + 1, nq))
        self._samples_qd = np.zeros((n, p.action_repeat + 1, nq))
        # The sensor readings at every sample, for the monitor's observer (noise-free here).
        self._readings = np.zeros((n, p.action_repeat + 1, 3))
        self._needs_reset = np.zeros(n, dtype=np.bool_)
        # Each env's generator and the seed it came from, as a single env keeps them.
        self._rngs: list[np.random.Generator] = []
        self._seeds: list[int | None] = []
        for _ in range(n):
            rng, seed = seeding.np_random(None)
            self._rngs.append(rng)
            self._seeds.append(seed)
        # Reset-only info entries of envs reset since the last returned info, (env, dict).
        self._reset_extras: list[tuple[int, dict[str, Any]]] = []
        self.scenarios: list[Scenario] = [Scenario() for _ in range(n)]
        self._scenario_names = np.array([""] * n, dtype=object)
        self._outputs = np.zeros((n, 5))
        self._ref = np.zeros((n, 2))
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), dtype=np.float32)
        self._inner_done = np.zeros(n, dtype=np.int64)
        if self._monitor:
            #: The monitor core of the N envs (:class:`flexarm_gym.monitor.MonitorCore`).
            self.monitor_core = MonitorCore(self.monitor_settings, n)

    # ------------------------------------------------------------------ monitor

    def _setup_monitor(self, monitor: bool | dict[str, Any], sensor_noise: Any) -> None:
        """Validate the monitor options: the same settings, checks and messages as the wrapper."""
        if monitor is False or monitor is None:
            self._monitor = False
            self._monitor_observation = None
            return
        if not isinstance(monitor, bool | dict):
            raise ValueError(f"monitor must be a bool or a dict, got {monitor!r}")
        options = {} if monitor is True else monitor
        p = self.proto
        #: The monitor's validated options (:class:`flexarm_gym.monitor.MonitorSettings`).
        self.monitor_settings = settings = MonitorSettings.create(p.model, p.sim_dt, options)
        if settings.state_source == "observer" and p.sensor_noise is not None:
            raise ValueError(
                "FlexarmVectorEnv does not support monitor state_source='observer' with "
                f"sensor_noise={sensor_noise!r} yet: its observer would read noise-free "
                "samples where the single env's reads noisy ones (the vector env has no "
                "per-sample sensor readings yet)"
            )
        self._monitor = True
        self._monitor_observation = settings.observation
        self.monitor_model = settings.model
        self.gain = settings.gain
        self.threshold = settings.threshold
        self.isolator = settings.isolator

    def _sample_readings(self, samples_q: np.ndarray) -> np.ndarray:
        """Noise-free sensor readings (theta_c1, theta_c2, y_tip) of samples (..., nq).

        The plant's output map, as the single env reads its samples without sensor noise
        (``StepSamples.outputs``); the vector env has no per-sample noise or quantization yet.
        """
        return samples_q @ self._sensor_map.T

    def _reset_monitor(self, mask: np.ndarray) -> None:
        self.monitor_core.reset(mask, self._Q, self._sample_readings(self._Q))

    # ------------------------------------------------------------------ API

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env; ``options`` as :meth:`FlexarmEnv.reset` (applied to all envs)."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset seed list has {len(seeds)} entries for {n} envs")
        options = {} if options is None else dict(options)
        source, initial = parse_reset_options(options, self.model.nq)
        sources = self._sources if source is None else [source] * n
        for i, s in enumerate(seeds):
            if s is not None:
                self._rngs[i], self._seeds[i] = seeding.np_random(s)
        self._reset_envs(np.ones(n, dtype=bool), sources, initial)
        self._needs_reset[:] = False
        obs, _ = self._observe(np.zeros((n, 2)))
        self._obs = obs
        self._inner_done = np.zeros(n, dtype=np.int64)
        info = self._infos(np.zeros(n), np.zeros(n))
        if self._inner is not None:
            info["u_correction"] = np.zeros((n, 2))
            info["inner_steps"] = np.zeros(n, dtype=np.int64)
            info["_u_correction"] = info["_inner_steps"] = np.ones(n, dtype=bool)
        self._add_reset_infos(info)
        return obs, info

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        """The seed of each env's generator, as gymnasium's SyncVectorEnv reports them."""
        return tuple(self._seeds)

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Each env's generator (scenario draws, initial states, noise), as SyncVectorEnv."""
        return tuple(self._rngs)

    def _add_reset_infos(self, info: dict[str, Any]) -> None:
        """Add the reset-only entries of the envs reset since the last info, masked to them."""
        for i, extra in self._reset_extras:
            self._add_info(info, extra, i)
        self._reset_extras = []

    def _reset_envs(
        self, mask: np.ndarray, sources: list[Any] | None = None, initial: np.ndarray | None = None
    ) -> None:
        """Start a new episode in the envs of ``mask``, drawing from each env's generator."""
        sources = self._sources if sources is None else sources
        nq = self.model.nq
        indices = np.flatnonzero(mask)
        for i in indices:
            src = sources[i]
            scenario = src.sample(self._rngs[i]) if isinstance(src, ScenarioDistribution) else src
            scenario.validate_for_arm((self.model.l1, self.model.l2))
            self.scenarios[i] = scenario
            self._scenario_names[i] = scenario.name
            self._slots.write(i, scenario, self.model)
        if self._force.shape[1] != self._slots.contact_int.shape[1]:
            self._force = np.zeros((self.num_envs, self._slots.contact_int.shape[1], 2))
        self._substeps[mask] = 0
        self._steps[mask] = 0
        ref0, _ = reference_batch(self.proto.reference, np.zeros(1))
        for i in indices:
            if initial is not None:
                self._Q[i], self._V[i] = initial[:nq], initial[nq:]
            else:
                self._Q[i] = 0.0
                self._V[i] = 0.0
                self._Q[i, :2] = ref0[0]
                if self.proto.initial_state_noise > 0:
                    self._Q[i, :2] += self._rngs[i].normal(0.0, self.proto.initial_state_noise, 2)
            self._fault_flags[i] = self.scenarios[i].fault_active(0.0)
            self._contact_flags[i] = self.scenarios[i].contact_active(0.0)
        self._u_cmd[mask] = 0.0
        self._u_del[mask] = 0.0
        self._tau[mask] = 0.0
        if self._monitor:
            self._reset_monitor(mask)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; see the class docstring for autoreset."""
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
            raise ValueError(f"actions must be finite; env(s) {bad.tolist()} got {a[bad].tolist()}")
        a = np.clip(a, -1.0, 1.0)
        p = self.proto
        n = self.num_envs
        resetting = self._needs_reset.copy()  # NEXT_STEP: these envs reset instead of stepping
        if resetting.any():
            self._reset_envs(resetting)
        stepping = ~resetting
        if self._inner is None:
            obs, tracking, effort, terminated, truncated = self._control_step(a, stepping, None)
            rewards = tracking + effort - p.termination_penalty * terminated
        else:
            if resetting.any():
                rows = np.flatnonzero(resetting)
                # A fresh array: the previous step returned self._obs, which must not change.
                self._obs = self._obs.copy()
                self._obs[rows] = self._observe(np.zeros((len(rows), 2)), rows)[0]
            obs, rewards, tracking, effort, terminated, truncated = self._inner_loop(a, stepping)
        self._steps[stepping] += 1
        if self.max_episode_steps is not None:
            truncated |= stepping & ~terminated & (self._steps >= self.max_episode_steps)
        for arr in (rewards, tracking, effort):
            arr[resetting] = 0.0
        infos = self._infos(tracking, effort)
        if self._inner is not None:
            infos["u_correction"] = a * self._inner["correction_limit"]
            infos["inner_steps"] = self._inner_done.copy()
            infos["_u_correction"] = infos["_inner_steps"] = np.ones(n, dtype=bool)
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._needs_reset = done
        elif done.any():
            # SAME_STEP: the finished envs start over now; what they ended with goes into
            # final_obs and final_info, and obs and infos carry their first step. final_info
            # is built as gymnasium's SyncVectorEnv builds it from the finished envs' own
            # infos: their entries only, masks True for them alone.
            rows = np.flatnonzero(done)
            final: dict[str, Any] = {}
            for i in rows:
                final = self._add_info(
                    final, {"final_obs": obs[i].copy(), "final_info": _env_info(infos, i)}, i
                )
            for key, value in infos.items():
                if isinstance(value, np.ndarray) and value.dtype == object:
                    # Kept whole (a dict entry such as contact_estimate is not split into
                    # a nested info), where _add_info would stumble on None-or-dict values.
                    entries = np.full(n, None, dtype=object)
                    entries[rows] = value[rows]
                    final["final_info"][key] = entries
                    final["final_info"]["_" + key] = done.copy()
            self._reset_envs(done)
            obs = obs.copy()
            obs[rows] = self._observe(np.zeros((len(rows), 2)), rows)[0]
            self._obs = obs.copy()
            fresh = self._infos(np.zeros(n), np.zeros(n))
            for key, value in list(infos.items()):
                if not key.startswith("_"):
                    # Keys of the two-rate loop have no reset value: a new episode starts at 0.
                    value[rows] = fresh[key][rows] if key in fresh else 0
            infos.update(final)
        self._add_reset_infos(infos)
        return obs, rewards, terminated, truncated, infos

    def _control_step(
        self, a: np.ndarray, stepping: np.ndarray, rows: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One control period of the envs ``stepping`` under normalized actions ``a``.

        Observes all envs (``rows`` None) or only ``rows``; returns the full observation and
        the reward terms, terminated and time-truncated flags (meaningful where stepping).
        """
        p = self.proto
        n = self.num_envs
        self._u_cmd[stepping] = (a * p.torque_limit)[stepping]
        first = self._substeps.copy()
        # Every env steps action_repeat substeps unless its episode ends sooner (only when
        # duration is not a multiple of the control period): one engine call per length.
        lengths = np.maximum(1, np.minimum(p.action_repeat, p._max_substeps - self._substeps))
        n_done = np.zeros(n, dtype=np.int64)
        terminated = np.zeros(n, dtype=bool)
        for length in np.unique(lengths[stepping]):
            group = stepping & (lengths == length)
            self._advance(group, int(length))
            n_done[group] = self._n_done[group]
            terminated[group] = self._terminated[group]
        self._n_done = n_done
        if self._monitor:
            if self.monitor_core.nz:
                self._readings = self._sample_readings(self._samples_q)
            self.monitor_core.update(
                self._samples_q, self._samples_qd, self._readings, self._n_done, first,
                self._u_cmd,
            )  # fmt: skip
        if rows is None:
            obs, terms = self._observe(a)
            self._obs = obs
        else:
            obs_rows, terms_rows = self._observe(a[rows], rows)
            self._obs = obs = self._obs.copy()
            obs[rows] = obs_rows
            terms = np.zeros((n, 2))
            terms[rows] = terms_rows
        if p.max_tracking_error is not None:
            lost = np.abs(obs[:, :2]).max(axis=1) > p.max_tracking_error
            terminated |= stepping & lost
        truncated = stepping & ~terminated & (self._substeps >= p._max_substeps)
        return obs, terms[:, 0].copy(), terms[:, 1].copy(), terminated, truncated

    def _inner_loop(self, a: np.ndarray, stepping: np.ndarray) -> tuple[np.ndarray, ...]:
        """The two-rate loop: the PD every control period plus the held correction ``a``.

        The same arithmetic as :class:`flexarm_gym.agents.PDResidualAction` on a single env: reward
        is the mean of the inner rewards; an env whose episode ends inside stops there.
        """
        p = self.proto
        n = self.num_envs
        inner = self._inner
        correction = a * inner["correction_limit"]
        limit = p.torque_limit
        running = stepping.copy()
        total = np.zeros(n)
        count = np.zeros(n, dtype=np.int64)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        tracking = np.zeros(n)
        effort = np.zeros(n)
        obs = self._obs
        for _ in range(inner["inner_steps"]):
            state = obs.astype(float)
            u = inner["kp"] * state[:, 0:2] + inner["kd"] * state[:, 2:4] + correction
            a_env = np.clip(u / limit, -1.0, 1.0)
            rows = None if running.all() else np.flatnonzero(running)
            obs, tr, ef, te, tc = self._control_step(a_env, running, rows)
            reward = tr + ef - p.termination_penalty * te
            total[running] += reward[running]
            count[running] += 1
            tracking[running] = tr[running]
            effort[running] = ef[running]
            terminated |= te & running
            truncated |= tc & running
            running &= ~(te | tc)
            if not running.any():
                break
        self._inner_done = count
        rewards = np.where(count > 0, total / np.maximum(count, 1), 0.0)
        return obs, rewards, tracking, effort, terminated, truncated

    def _advance(self, active: np.ndarray, repeat: int) -> None:
        p = self.proto
        advance(
            *self._km.args, p._tip_output, p.torque_limit, p._bounds, p.sim_dt, repeat, active,
            self._substeps, self._Q, self._V, self._u_cmd, *self._slots.arrays(), self._samples_q,
            self._samples_qd, self._n_done, self._u_del, self._fault_flags, self._contact_flags,
            self._tau, self._terminated, self._U, self._force, self._saved,
        )  # fmt: skip

    # ------------------------------------------------------------------ outputs

    def _observe(
        self, action: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observations and reward terms of all envs, or of the envs ``rows`` only."""
        p = self.proto
        if rows is None:
            Q, V, t, rngs = self._Q, self._V, self._substeps * p.sim_dt, self._rngs
        else:
            Q, V, t = self._Q[rows], self._V[rows], self._substeps[rows] * p.sim_dt
            rngs = [self._rngs[i] for i in rows]
        obs, outputs, ref, rewards = p.task.evaluate(Q, V, t, action, rngs)
        if rows is None:
            self._outputs, self._ref = outputs, ref
        else:
            self._outputs[rows], self._ref[rows] = outputs, ref
        if self._monitor_observation is not None:
            extra = self.monitor_core.observation(rows)
            obs = np.concatenate([obs, extra], axis=1).astype(np.float32)
        return obs, rewards

    def _infos(self, tracking: np.ndarray, effort: np.ndarray) -> dict[str, Any]:
        n = self.num_envs
        info: dict[str, Any] = {
            "time": self._substeps * self.proto.sim_dt,
            "q": self._Q.copy(),
            "qd": self._V.copy(),
            "theta_c": self._outputs[:, 0:2].copy(),
            "theta_c_ref": np.array(self._ref, copy=True),
            "y_tip": self._outputs[:, 4].copy(),
            "u_commanded": self._u_cmd.copy(),
            "u_delivered": self._u_del.copy(),
            "tau_ext": self._tau.copy(),
            "fault_active": self._fault_flags.copy(),
            "contact_active": self._contact_flags.copy(),
            "reward_tracking": np.array(tracking, dtype=float),
            "reward_effort": np.array(effort, dtype=float),
            "scenario": self._scenario_names.copy(),
        }
        if self._monitor:
            info.update(self.monitor_core.infos())
        mask = np.ones(n, dtype=bool)
        for key in list(info):
            info["_" + key] = mask
        return info


def _env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s entries of batched infos, with the Python types a single env gives.

    Object-array entries (strings, None-or-dict) are left out: the caller keeps them whole.
    """
    out = {}
    for key, value in infos.items():
        if key.startswith("_") or not infos.get("_" + key, np.ones(1, bool))[i]:
            continue
        if isinstance(value, np.ndarray) and value.dtype == object:
            continue  # added whole by the caller
        if isinstance(value, dict):
            out[key] = _env_info(value, i)
            continue
        entry = value[i]
        out[key] = entry.item() if isinstance(entry, np.generic) else entry
    return out


def _inner_pd_settings(spec: dict[str, Any] | None) -> dict[str, Any] | None:
    """Validated settings of the batched two-rate loop (see the class docstring)."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ValueError(f"inner_pd must be None or a dict, got {spec!r}")
    unknown = set(spec) - {"inner_steps", "correction_limit", "kp", "kd"}
    if unknown:
        raise ValueError(
            f"unknown inner_pd keys {sorted(unknown)}; known: correction_limit, inner_steps, kd, kp"
        )
    steps = spec.get("inner_steps", 10)
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise ValueError(f"inner_pd inner_steps must be a positive integer, got {steps!r}")
    out: dict[str, Any] = {"inner_steps": int(steps)}
    for key, default, positive in (
        ("correction_limit", (15.0, 10.0), True),
        ("kp", (3.0, 1.0), False),
        ("kd", (1.5, 1.0), False),
    ):
        value = np.asarray(spec.get(key, default), dtype=float)
        bad = value.shape != (2,) or not np.all(np.isfinite(value))
        if bad or np.any(value <= 0 if positive else value < 0):
            raise ValueError(f"inner_pd {key} must be two finite numbers, got {spec.get(key)!r}")
        out[key] = value
    return out
