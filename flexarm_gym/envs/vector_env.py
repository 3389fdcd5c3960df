"""A natively batched Flexarm vector env: N arms stepped by one compiled call.

Registered as the ``vector_entry_point`` of Flexarm-v0, so ``gym.make_vec`` builds it (with
``num_envs=1024`` as well as 4):

>>> import gymnasium as gym
>>> import flexarm_gym  # registers Flexarm-v0
>>> envs = gym.make_vec("Flexarm-v0", num_envs=4, scenario="random", monitor=True)
>>> type(envs).__name__
'FlexarmVectorEnv'
>>> obs, info = envs.reset(seed=0)
>>> obs.shape, info["residual"].shape  # one row per env: observation, the monitor's residual
((4, 12), (4, 2))
>>> envs.close()

It computes exactly what N :class:`~flexarm_gym.envs.flexarm_env.FlexarmEnv` (each wrapped in a
:class:`flexarm_gym.wrappers.ResidualMonitor` when ``monitor`` is on) would, with the same
compiled engine (:mod:`flexarm_gym.sim.engine`), the same task code (:mod:`flexarm_gym.sim.task`)
and the same monitor core (:mod:`flexarm_gym.monitor.core`); the tests compare the two side by side
to 1e-9.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import error, spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from flexarm_gym.envs.episode_metrics import EpisodeMetrics
from flexarm_gym.envs.flexarm_env import (
    FlexarmSettings,
    _resolve_scenario,
    parse_reset_options,
    project_state,
    scenario_code,
    spec_kwargs,
    start_episode,
)
from flexarm_gym.envs.fused_step import NO_MONITOR, fused_step, info_blocks, write_info_rows
from flexarm_gym.envs.settings import settings_signature
from flexarm_gym.monitor.core import MonitorCore, MonitorSettings
from flexarm_gym.scenario import SENSORS, Scenario
from flexarm_gym.sim.control import TwoRateLoop
from flexarm_gym.sim.engine import EngineData
from flexarm_gym.sim.engine import kernel_args as engine_kernel_args
from flexarm_gym.sim.engine import step as engine_step
from flexarm_gym.sim.measurement import (
    FaultyReadings,
    SensorFaultRuntime,
    apply_sensor_faults,
    rate_outputs,
    sensor_outputs,
)
from flexarm_gym.sim.task import TaskData, measure
from flexarm_gym.validation import action_batch, choice, env_mask, options_dict, seed_list

#: Whether a control period that needs only the compiled kernels runs them in one call per
#: chunk of envs (:mod:`flexarm_gym.envs.fused_step`: one parallel region per period, the same
#: numbers). False makes every period take the separate calls (the tests compare the two).
FUSED_STEP = True


class FlexarmVectorEnv(VectorEnv):
    """N Flexarm-v0 envs in one batch, with per-env scenarios and an optional batched monitor.

    Arguments are those of :class:`~flexarm_gym.envs.flexarm_env.FlexarmEnv` (``settings``, a
    :class:`~flexarm_gym.envs.settings.FlexarmSettings`, and its fields as keywords, checked
    as there by the same settings dataclass), plus:

    * ``num_envs``: N.
    * ``scenario``: one scenario spec for every env (a ScenarioDistribution or ``"random"``
      draws one per env and episode, from that env's generator), or a list of N specs.
    * ``monitor``: False, True, or a dict of :class:`flexarm_gym.wrappers.ResidualMonitor`
      arguments, all of them (``gain``, ``threshold`` (one or one per joint), ``model``,
      ``observation``, ``state_source``, ``observer``, ``blanking``, ``uncertainty``, ...),
      validated by the same :class:`flexarm_gym.monitor.core.MonitorSettings` (the same
      ValueErrors) and computed by the same :class:`flexarm_gym.monitor.core.MonitorCore`, for the N
      envs at once (the observer on :attr:`last_readings`). Infos then carry the wrapper's
      keys batched: ``residual`` (N, 2), ``residual_full``, ``detected``,
      ``residual_exceeds``, ``isolation`` and ``diagnosis`` (the labels' int64 codes, see
      "Infos" below), ``first_detection_time`` (N,) and ``joint_detection_times`` (N, 2)
      (floats, +inf until a detection), ``threshold``, ``residual_uncertainty``,
      ``residual_peak``; ``contact_estimate`` is a dict of arrays (``valid``, ``link``,
      ``position``, ``force``); with ``identification``, ``fault_estimate`` is a dict of
      (N, 2) arrays;
      ``observer_diverged`` (N,) bool: an env whose observer-fed monitor's filter diverges
      is terminated at that control period, the others run on (as the wrapper ends it).
    * ``autoreset_mode``: NEXT_STEP (default, as gymnasium's vector envs), SAME_STEP (what
      SB3 needs; see :class:`flexarm_gym.envs.sb3_adapter.SB3VecEnvAdapter`) or DISABLED (no
      autoreset, as gymnasium's SyncVectorEnv: the user resets the finished envs with
      ``reset(options={"reset_mask": terminations | truncations})``; stepping while an env
      still has to be reset raises ``gymnasium.error.ResetNeeded`` and changes nothing).
    * ``max_episode_steps``: optional step limit per episode (``make_vec`` passes the spec's);
      the env also truncates at ``duration`` by itself.
    * ``inner_pd``: None, or a dict (``inner_steps`` = 10, ``correction_limit`` = (15, 10) N m,
      ``kp``, ``kd`` = the paper's gains) for the two-rate loop of
      :class:`flexarm_gym.agents.PDResidualAction`, batched: each step runs the PD every control
      period for ``inner_steps`` periods, and the action is the normalized correction added to it.
      ``compensation`` (default 0, in [0, 1], needs ``monitor``) also subtracts that fraction
      of each env's joint residual at every control period, as ``PDResidualAction`` does.
      ``gated`` (default False; needs ``compensation`` and the monitor's ``identification``)
      feeds back no residual of a joint identified as stuck or lost, as there.
    * ``metrics``: False, or True (needs ``monitor``) to keep each env's tracking statistics of
      its episode in :attr:`metrics` (:class:`flexarm_gym.envs.episode_metrics.EpisodeMetrics`),
      updated at every control period (inside the ``inner_pd`` loop too) and started afresh
      at each env's reset: read env i's with ``metrics.result(i)`` after the step that ended
      its episode (NEXT_STEP autoreset resets it at the next step).
    * ``monitor_info``: True (default), or False to leave the monitor's keys out of the infos
      (the monitor still runs, its observation and ``metrics`` too): its diagnosis locates a
      contact for every env above threshold at every step, which costs more than the step
      when only the metrics are read. ``"record"`` keeps the monitor's keys its record holds
      (``first_detection_time``, ``residual_full``, ``detected``, ...) and leaves out those
      the diagnosis computes from them (``isolation``, ``diagnosis``, ``contact_estimate``,
      ``fault_estimate``, ``residual``): what a training run's Monitor logs, without the
      diagnosis.

    Measurement model: ``sensor_noise``, ``quantization`` and ``model_error`` take the single
    env's specs and act as there (one implementation, :mod:`flexarm_gym.sim.measurement`), with
    each env's draws from its own generator: env i of the vector env reset with seed s + i
    draws what a single env reset with that seed draws (its plant, its readings, its
    observation noise). With ``model_error`` each env has its own plant,
    :attr:`plant_models` [i], and the reset infos carry ``plant_model_error`` for the envs
    that reset (masked to them, as gymnasium's vector envs batch a key that only some envs
    give).

    Per-sample readings, for observers and monitors: after every control period,
    :attr:`last_readings` (N, action_repeat + 1, 3) holds what each env's sensors read at
    each sample, theta_c1, theta_c2 (encoders, rad) and y_tip (tip sensor, rad), noisy and
    quantized: row j of env i is the single env's ``last_samples.outputs[j]``, for the
    ``last_reading_counts[i]`` valid rows (the substeps the env did + 1, row 0 repeating the
    previous reading; 1 after a reset, its reading at t = 0; NaN padding after). A fresh
    array every control period (never changed afterwards).

    Seeding: ``reset(seed=s)`` seeds env i with ``s + i`` (a list seeds each env), exactly as
    N single envs reset with those seeds; autoresets continue each env's generator. Seeds are
    None or ints >= 0, numpy's integers too (as the single env takes them).
    :attr:`np_random_seed` and :attr:`np_random` are the per-env tuples SyncVectorEnv gives.

    Partial reset (Gymnasium's ``reset_mask``): ``reset(seed=..., options={"reset_mask":
    mask})`` with a (N,) bool array resets the envs of ``mask`` only (env i with seed
    ``s + i`` or the list's entry, the other envs' seeds ignored, as SyncVectorEnv); the other
    envs keep their state, generator and observation row; the infos hold the reset envs'
    entries (zeros elsewhere, ``_key`` masks True for them only).

    Strict arguments, as the single env: actions must be real numbers (strings, bools and
    complex numbers raise ValueError, as non-finite ones do), ``options`` None or a dict,
    seeds as above, a ScenarioDistribution whose links are longer than the arm's is refused at
    construction; every check runs before anything changes (a refused ``reset`` has reseeded
    no env).

    Sub-env access, as SyncVectorEnv: :meth:`get_attr` (a tuple of N values: per env for
    :attr:`PER_ENV_ATTRIBUTES`, such as ``"scenario"``, else the shared value), :meth:`set_attr`
    and :meth:`call` (``call("render")``).

    Rendering: ``render_mode="rgb_array"`` makes :meth:`render` return a tuple of N frames,
    one per env (the single env's drawing), at ``metadata["render_fps"]`` = 1 / control
    period, so ``gymnasium.wrappers.vector.RecordVideo`` records it.

    Infos are what gymnasium's ``SyncVectorEnv`` over N single envs gives (the tests compare the
    two step for step), but of numeric dtypes only, so gymnasium's vector wrappers
    (``NumpyToTorch`` too) take them, with the monitor on as well: ``scenario`` is each env's
    :func:`~flexarm_gym.envs.flexarm_env.scenario_code` (the names are
    ``get_attr("scenario")``), the monitor's ``isolation`` and ``diagnosis`` are the codes of
    the single env's labels (:data:`flexarm_gym.monitor.residual.ISOLATION_CODES` and
    ``DIAGNOSIS_CODES``; ``ISOLATION_BY_CODE[code]`` and ``DIAGNOSIS_BY_CODE[code]`` name
    them) and ``contact_estimate`` a dict of arrays, ``valid`` (N,) bool, ``link`` (N,) int
    (0 where none), ``position`` (N,) and ``force`` (N, 2), NaN where none
    (:meth:`flexarm_gym.monitor.core.MonitorCore.infos`); with the monitor's
    ``identification``, ``fault_estimate["kind"]`` is the (N, 2) int64 code of each joint's
    kind (:data:`flexarm_gym.monitor.identification.FAULT_ESTIMATE_CODES`;
    ``FAULT_ESTIMATE_KINDS[code]`` names it).
    ``monitor_info=False`` leaves the monitor's keys out (the monitor still runs, its
    observation too; the diagnosis costs). Dicts of arrays with ``_key`` masks, all True for
    the keys every env reports; in SAME_STEP mode ``final_obs`` and ``final_info`` hold the
    finished envs' entries only (``final_info`` built by gymnasium's own ``_add_info``: zeros
    or None where an env did not finish, masks True for the finished ones). No array is
    changed after it was returned.
    """

    metadata = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array"],
        "render_fps": 500.0,
    }

    _spec: EnvSpec | None = None

    @settings_signature
    def __init__(
        self,
        num_envs: int = 1,
        scenario: Any = None,
        monitor: bool | dict[str, Any] = False,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        inner_pd: dict[str, Any] | None = None,
        metrics: bool = False,
        monitor_info: bool | str = True,
        settings: FlexarmSettings | Mapping[str, Any] | None = None,
        **env_kwargs: Any,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.num_envs = int(num_envs)
        # The single env's validation: the same bad argument, the same ValueError.
        self.settings = settings = FlexarmSettings.create(
            settings, "FlexarmVectorEnv", **env_kwargs
        )
        self.model = settings.model
        check_batch_size(self.num_envs, settings.action_repeat, settings.plant.nq)
        specs = list(scenario) if isinstance(scenario, list | tuple) else [scenario] * self.num_envs
        if len(specs) != self.num_envs:
            raise ValueError(f"scenario list has {len(specs)} entries for {self.num_envs} envs")
        self._sources = [_resolve_scenario(s, "FlexarmVectorEnv") for s in specs]
        # A distribution's draws too, as the single env refuses them: a contact drawn beyond
        # a link would otherwise stop the batch at some later autoreset.
        for src in self._sources:
            src.validate_for_arm((self.model.l1, self.model.l2))
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be NEXT_STEP, SAME_STEP or DISABLED, got {autoreset_mode!r}"
            ) from None
        self.render_mode = settings.render_mode
        # One frame per step, as the single env (RecordVideo plays in simulated time).
        self.metadata = {
            **self.metadata,
            "autoreset_mode": self.autoreset_mode,
            "render_fps": 1.0 / (settings.action_repeat * settings.sim_dt),
        }
        self.max_episode_steps = _max_episode_steps(max_episode_steps)
        self._setup_monitor(monitor)
        self._inner = _inner_pd_settings(inner_pd)
        if self._inner is not None and self._inner.compensation and not self._monitor:
            raise ValueError(
                f"inner_pd compensation={self._inner.compensation!r} needs the monitor's "
                "residual: pass monitor=True or a dict of monitor options"
            )
        if (
            self._inner is not None
            and self._inner.gated
            and self.monitor_settings.identification is None
        ):
            raise ValueError(
                "inner_pd gated=True needs the monitor's fault identification: pass "
                "monitor={'identification': True, ...}"
            )
        if not isinstance(metrics, bool | np.bool_):
            raise ValueError(f"metrics must be True or False, got {metrics!r}")
        if metrics and not self._monitor:
            raise ValueError(
                "metrics=True needs the monitor (its detection and isolation are tracked): "
                "pass monitor=True or a dict of monitor options"
            )
        if isinstance(monitor_info, bool | np.bool_):
            monitor_info = bool(monitor_info)
        self._monitor_info = choice("monitor_info", monitor_info, (True, False, "record"))
        #: The episodes' tracking statistics (``metrics=True``), else None.
        self.metrics = EpisodeMetrics(self.num_envs, settings.torque_limit) if metrics else None

        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        obs_space = settings.observation_space()
        if self._monitor_observation is not None:
            extra = self.monitor_settings.observation_size
            low = np.concatenate([obs_space.low, np.full(extra, -1e3, np.float32)])
            high = np.concatenate([obs_space.high, np.full(extra, 1e3, np.float32)])
            obs_space = spaces.Box(low, high, dtype=np.float32)
        self.single_observation_space = obs_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

        n = self.num_envs
        # One plant for all envs, or one per env when each episode draws its own.
        self.measurement = settings.measurement
        n_plants = n if self.measurement.model_error is not None else 1
        self._engine = settings.engine_model(n_plants)
        # The engine runs the true plant's state (settings.plant: more modes than the model
        # with plant_modes); a controller and the monitor get the model's first nq of it.
        plant = settings.plant
        self._data = EngineData(
            n, plant.n_modes, settings.action_repeat, settings.actuator_delay,
            self.model.n_modes,
        )  # fmt: skip
        self._projected = plant.nq != self.model.nq
        self.task = settings.task(plant, n_plants)
        self.plant_models = [plant] * n
        self._measuring = self.measurement.measuring
        self._sample_rngs: list[np.random.Generator | None] = [None] * n
        self._rate_rngs: list[np.random.Generator | None] = [None] * n
        self._last_reading = np.zeros((n, 3))
        self._last_rate = np.zeros((n, 2))
        # The observation noise each env's last reading decided (outputs mode, measuring).
        self._obs_noise = (
            np.zeros((n, 5)) if self._measuring and settings.observation_mode == "outputs" else None
        )
        self._readings: np.ndarray | None = np.full((n, settings.action_repeat + 1, 3), np.nan)
        self._rates: np.ndarray | None = np.full((n, settings.action_repeat + 1, 2), np.nan)
        self.last_reading_counts = np.zeros(n, dtype=np.int64)
        self._steps = np.zeros(n, dtype=np.int64)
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
        self._scenario_codes = np.zeros(n, dtype=np.int64)
        # The task's per-env data (times, noise, reference, outputs, reward terms) of every
        # step: _observe and the fused step write it, the step's info record reads it.
        self._task_data = TaskData(n)
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), dtype=np.float32)
        self._inner_done = np.zeros(n, dtype=np.int64)
        # Per env: its episode's sensor faults (None without any), its last step's faulty
        # readings, and the measured state of the samples where some env has sensor faults.
        self._sensor_runtimes: list[SensorFaultRuntime | None] = [None] * n
        self._n_sensor_fault_envs = 0  # how many runtimes are set (a per-step test, not a scan)
        self._faulty: list[FaultyReadings | None] = [None] * n
        self._measured_samples: tuple[np.ndarray, np.ndarray] | None = None
        self._measured_outputs = np.zeros((n, 5))
        self._sensor_active = np.zeros((n, len(SENSORS)), dtype=bool)
        if self._monitor:
            #: The monitor core of the N envs (:class:`flexarm_gym.monitor.core.MonitorCore`).
            self.monitor_core = MonitorCore(self.monitor_settings, n)
        # The fused step (one compiled call per control period) needs the measured state,
        # noise-free readings without sensor faults (checked per period), a built-in
        # reference and a monitor without the observer that reads the plant's state as it is
        # (not a projection of a plant with more modes).
        self._fusable = (
            not self._measuring
            and self.task.reference_params is not None
            and self.task.noise_std is None
            and (not self._monitor or (self.monitor_core.fusable and not self._projected))
        )
        # The step info's record layout (flexarm_gym.envs.fused_step): (key, start, end, width)
        # of each key's block in the flat float record and in the flat bool flags.
        self._info_float, self._info_bool = info_blocks(n, self.model.nq, self._monitor)
        self._info_sizes = (self._info_float[-1][2], self._info_bool[-1][2])
        # The record and flags the last fused period wrote, until something else changes
        # what they hold (None: _infos writes them).
        self._pending_info: tuple[np.ndarray, np.ndarray] | None = None
        self._no_sensor_fault = np.zeros((n, len(SENSORS)), dtype=bool)  # never written
        self._first_substep = np.zeros(n, dtype=np.int64)  # each env's before a fused period

    @property
    def _outputs(self) -> np.ndarray:
        """The envs' noise-free outputs (N, 5) of the last observation (the task data's)."""
        return self._task_data.outputs

    @property
    def _ref(self) -> np.ndarray:
        """The envs' reference (N, 2) of the last observation (the task data's)."""
        return self._task_data.ref

    # ------------------------------------------------------------------ monitor

    def _setup_monitor(self, monitor: bool | dict[str, Any]) -> None:
        """Validate the monitor options: the same settings, checks and messages as the wrapper."""
        if monitor is False or monitor is None:
            self._monitor = False
            self._monitor_observation = None
            return
        if not isinstance(monitor, bool | dict):
            raise ValueError(f"monitor must be a bool or a dict, got {monitor!r}")
        options = {} if monitor is True else monitor
        #: The monitor's validated options (:class:`flexarm_gym.monitor.core.MonitorSettings`).
        self.monitor_settings = settings = MonitorSettings.create(
            self.model, self.settings.sim_dt, options
        )
        self._monitor = True
        self._monitor_observation = settings.observation
        self.monitor_model = settings.model
        self.gain = settings.gain
        self.threshold = settings.threshold
        self.isolator = settings.isolator

    def _reset_monitor(self, mask: np.ndarray) -> None:
        # The filter starts from each env's first reading, as the wrapper's from outputs[-1].
        Q = self._data.Q
        if self._measured_samples is not None:
            Q = self._measured_samples[0][:, 0]
        if self._projected:
            Q = np.ascontiguousarray(Q[:, : self.model.nq])
        self.monitor_core.reset(mask, Q, self.last_readings[:, 0])

    # ------------------------------------------------------------------ API

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env, or the envs of ``options["reset_mask"]`` only.

        Args:
            seed: None, a seed ``s`` (env i gets ``s + i``) or a list of one seed per env
                (None or an int >= 0, numpy's integers too).
            options: As :meth:`FlexarmEnv.reset` (applied to every env reset), plus
                ``reset_mask``: a (N,) bool array; only those envs reset (their seeds taken
                from ``seed``, the others' ignored), the others keep their state.

        Returns:
            The observations of all envs and the infos of the envs reset (masked to them).

        Raises:
            ValueError: For a bad seed or option; checked before anything changes.
        """
        n = self.num_envs
        # Everything is checked before any generator or env changes (a refused call changes
        # nothing).
        seeds = seed_list(seed, n)
        options = options_dict("reset options", options)
        mask = np.ones(n, dtype=bool)
        partial = "reset_mask" in options
        if partial:
            mask = env_mask("reset option 'reset_mask'", options.pop("reset_mask"), n)
        source, initial = parse_reset_options(options, self.model.nq, self.settings.plant.nq)
        if source is not None:
            source.validate_for_arm((self.model.l1, self.model.l2))
        sources = self._sources if source is None else [source] * n
        for i, s in enumerate(seeds):
            if s is not None and mask[i]:
                self._rngs[i], self._seeds[i] = seeding.np_random(s)
        self._reset_envs(mask, sources, initial)
        self._needs_reset[mask] = False
        if partial:
            rows = np.flatnonzero(mask)
            # A fresh array: the previous call returned self._obs, which must not change.
            obs = self._obs.copy()
            obs[rows] = self._observe(np.zeros((len(rows), 2)), rows)[0]
            self._inner_done = self._inner_done.copy()
            self._inner_done[rows] = 0
        else:
            obs, _ = self._observe(np.zeros((n, 2)))
            self._inner_done = np.zeros(n, dtype=np.int64)
        self._obs = obs
        info = self._infos(np.zeros(n), np.zeros(n))
        if self._inner is not None:
            info["u_correction"] = np.zeros((n, 2))
            info["inner_steps"] = np.zeros(n, dtype=np.int64)
            info["_u_correction"] = info["_inner_steps"] = np.ones(n, dtype=bool)
        if partial:
            info = _masked_info(info, mask)
        self._add_reset_infos(info)
        return obs, info

    @property
    def spec(self) -> EnvSpec | None:
        """The vector env's spec (``gym.make_vec`` sets it), kwargs written as JSON values.

        numpy arrays and scalars as lists and numbers and a ``model`` as its ``to_dict()``, as
        the single env's spec, so ``spec.to_json()`` writes whatever the user passed and
        ``gym.make_vec(EnvSpec.from_json(...))`` makes the same vector env.
        """
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        if value is not None:
            value = dataclasses.replace(value, kwargs=spec_kwargs(value.kwargs))
        self._spec = value

    @property
    def torque_limit(self) -> np.ndarray:
        """(2,) N m: the torque at action 1 of every env, as ``FlexarmEnv.torque_limit``.

        So a controller built on ``env.unwrapped.torque_limit`` (``agents.PDController``)
        drives the vector env as it drives a single env: a batch of observations in, a batch
        of actions out.
        """
        return self.settings.torque_limit.copy()

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        """The seed of each env's generator, as gymnasium's SyncVectorEnv reports them."""
        return tuple(self._seeds)

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Each env's generator (scenario draws, initial states, noise), as SyncVectorEnv."""
        return tuple(self._rngs)

    # ------------------------------------------------------------------ sub-env access

    #: The attributes with one value per env (the others are shared by the N envs).
    PER_ENV_ATTRIBUTES = ("np_random", "np_random_seed", "plant_model", "q", "qd", "scenario",
                          "time")  # fmt: skip

    def _per_env(self, name: str) -> tuple[Any, ...]:
        data, dt = self._data, self.settings.sim_dt
        values = {
            "np_random": lambda: self.np_random,
            "np_random_seed": lambda: self.np_random_seed,
            "plant_model": lambda: self.plant_models,
            "q": lambda: data.Q.copy(),
            "qd": lambda: data.V.copy(),
            "scenario": lambda: self.scenarios,
            "time": lambda: (data.substeps * dt).tolist(),
        }[name]()
        return tuple(values)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Each env's value of the single env's attribute ``name``, as SyncVectorEnv gives it.

        Per env for :attr:`PER_ENV_ATTRIBUTES` (``get_attr("scenario")`` gives each env's
        episode scenario, whose name ``info["scenario"]`` codes); the N envs share every other
        attribute (``sim_dt``, ``torque_limit``, ...: the vector env's or its settings'), which
        is repeated N times.

        Args:
            name: An attribute of the single env.

        Returns:
            A tuple of N values.

        Raises:
            ValueError: If neither env has an attribute ``name``.
        """
        if name in self.PER_ENV_ATTRIBUTES:
            return self._per_env(name)
        if not isinstance(name, str) or name.startswith("_"):
            raise ValueError(f"get_attr takes a public attribute name, got {name!r}")
        if hasattr(self, name):
            value = getattr(self, name)
        elif hasattr(self.settings, name):
            value = getattr(self.settings, name)
        else:
            raise ValueError(f"FlexarmVectorEnv's envs have no attribute {name!r}")
        return (value,) * self.num_envs

    def set_attr(self, name: str, values: Any) -> None:
        """Set an attribute of the envs, as SyncVectorEnv (a list or tuple: one value per env).

        ``np_random`` takes one generator per env; ``max_episode_steps``, shared by the N envs
        (one compiled batch), one value (or N equal ones), checked as at construction. The
        settings the batch is built from (``sim_dt``, ``max_tracking_error``, ...) are fixed
        at construction.

        Args:
            name: The attribute.
            values: One value for all envs, or a list or tuple of N values.

        Raises:
            ValueError: For a list of the wrong length, different values of a shared attribute,
                a per-env attribute other than ``np_random``, or an unknown or private name;
                nothing is set then.
        """
        n = self.num_envs
        if not isinstance(values, list | tuple):
            values = [values] * n
        if len(values) != n:
            raise ValueError(
                f"set_attr({name!r}) takes one value or a list of {n} values, got {len(values)}"
            )
        if name == "np_random":
            for i, rng in enumerate(values):
                if not isinstance(rng, np.random.Generator):
                    raise ValueError(f"set_attr('np_random') value {i} is not a Generator: {rng!r}")
            self._rngs = list(values)
            self._seeds = [None] * n  # as gymnasium's Env.np_random setter: seed unknown
            return
        if name in self.PER_ENV_ATTRIBUTES:
            raise ValueError(f"set_attr cannot set the per-env attribute {name!r}")
        if name != "max_episode_steps":
            # The settings (sim_dt, max_tracking_error, ...) are fixed at construction: the
            # compiled batch is built from them, so setting one could change nothing.
            raise ValueError(
                f"set_attr takes np_random or max_episode_steps, got {name!r}: the env's "
                "settings are fixed at construction"
            )
        first = values[0]
        if any(v is not first and not _same_value(v, first) for v in values[1:]):
            raise ValueError(
                f"the envs of FlexarmVectorEnv share {name!r} (one compiled batch): set_attr takes "
                f"one value for all, got {values!r}"
            )
        self.max_episode_steps = _max_episode_steps(first)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call the single env's method ``name`` in every env, as SyncVectorEnv.

        The per-env methods are ``render`` (each env's frame); a non-callable attribute gives
        :meth:`get_attr`'s values, as SyncVectorEnv does.

        Args:
            name: ``"render"`` or an attribute name.
            *args: Arguments of the method.
            **kwargs: Keyword arguments of the method.

        Returns:
            A tuple of N results.

        Raises:
            ValueError: For a method the native batch has no per-env form of (``reset``,
                ``step``: call the vector env's own).
        """
        if name == "render":
            frames = self.render(*args, **kwargs)
            return (None,) * self.num_envs if frames is None else frames
        values = self.get_attr(name)
        if callable(values[0]):
            raise ValueError(
                f"FlexarmVectorEnv has no per-env method {name!r}; call('render') is the one "
                "(reset and step are the vector env's own)"
            )
        return values

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each env's RGB frame (``render_mode="rgb_array"``), else None.

        The single env's frame (:func:`flexarm_gym.envs.render.render_arm`) of each env's true
        plant, state, reference, contacts and faults: a tuple of N (H, W, 3) uint8 arrays, as
        gymnasium's vector envs render (so ``gymnasium.wrappers.vector.RecordVideo`` takes it).
        """
        if self.render_mode != "rgb_array":
            return None
        from flexarm_gym.envs.render import render_arm

        data, dt, settings = self._data, self.settings.sim_dt, self.settings
        frames = []
        for i in range(self.num_envs):
            time = int(data.substeps[i]) * dt
            ref, _ = settings.reference(time)
            frames.append(
                render_arm(
                    self.plant_models[i],
                    data.Q[i],
                    reference_angles=ref,
                    contacts=self.scenarios[i].contact_loads(max(time - dt, 0.0)),
                    faulty_joints=data.fault_active[i],
                    deflection_gain=settings.render_deflection_gain,
                    time=time,
                    duration=settings.duration,
                )
            )
        return tuple(frames)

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
        data = self._data
        self._pending_info = None
        indices = np.flatnonzero(mask)
        for i in indices:
            episode = start_episode(self.settings, sources[i], initial, self._rngs[i])
            self.scenarios[i] = episode.scenario
            self._scenario_codes[i] = scenario_code(episode.scenario.name)
            if episode.model_error is not None:
                self.plant_models[i] = episode.plant
                self._engine.set_plant(i, episode.plant)
                self.task.set_plant(i, episode.plant)
                self._reset_extras.append(
                    (int(i), {"plant_model_error": episode.model_error_info()})
                )
            self._sample_rngs[i] = episode.sample_rng
            self._rate_rngs[i] = episode.rate_rng
            faults = episode.scenario.sensor_faults
            self._n_sensor_fault_envs += bool(faults) - (self._sensor_runtimes[i] is not None)
            self._sensor_runtimes[i] = SensorFaultRuntime(faults) if faults else None
            self._faulty[i] = None
            # The contacts act on the true plant's mode shapes.
            data.write_scenario(i, episode.scenario, episode.plant)
            data.Q[i], data.V[i] = episode.q, episode.qd
            data.fault_active[i] = episode.scenario.fault_active(0.0)
            data.contact_active[i] = episode.scenario.contact_active(0.0)
        data.start(mask)
        self._steps[mask] = 0
        data.samples_q[indices, 0] = data.Q[indices]
        data.samples_qd[indices, 0] = data.V[indices]  # the measured state at t = 0 reads it
        self._take_readings(indices, reset=True)
        if self._monitor:
            self._reset_monitor(mask)
        if self.metrics is not None:
            self.metrics.reset(
                mask, [self.scenarios[i].onset_time() for i in indices],
                data.substeps * self.settings.sim_dt, self.monitor_core.first_detection,
            )  # fmt: skip

    @property
    def last_readings(self) -> np.ndarray:
        """Per-sample sensor readings (N, action_repeat + 1, 3) (see the class docstring)."""
        if self._readings is None:
            # Without noise or quantization the readings are the true outputs: computed when
            # asked for, from the samples the engine keeps (each env's last step or reset).
            self._readings = sensor_outputs(
                self._engine.sensor_maps, self._data.samples_q, self.last_reading_counts
            )
        return self._readings

    @property
    def last_rate_readings(self) -> np.ndarray:
        """Per-sample motor-rate readings (N, action_repeat + 1, 2) (theta_c1, theta_c2 rate).

        Rows as :attr:`last_readings`: noisy (``sensor_noise``'s ``theta_c_rate``) and faulty
        as the settings and the scenario say, the last valid row the rate the ``"outputs"``
        observation reads (:meth:`flexarm_gym.sim.measurement.MeasurementModel.read_rates`).
        """
        if self._rates is None:
            # Without noise or sensor faults: the true rates, computed when asked for.
            self._rates = rate_outputs(
                self._engine.sensor_maps, self._data.samples_qd, self.last_reading_counts
            )
        return self._rates

    @property
    def last_measured_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured state of every sample of each env's last step or reset.

        What the env's own monitor reads when fed the full state: the true samples where no
        sensor fault acts, the faulty sensors' values where one does. Rows as
        :attr:`last_readings` (sample 0 the step's start, then its new samples); only the
        first :attr:`last_reading_counts` rows of an env are valid.

        Returns:
            ``(q, qd)``, each (N, action_repeat + 1, nq), nq the nominal model's (the plant's
            first, with ``plant_modes``). Read-only views, valid until the next step or
            reset: copy them to keep them.
        """
        q, qd = self._measured()
        q, qd = q.view(), qd.view()
        q.flags.writeable = qd.flags.writeable = False
        return q, qd

    def _measured(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured samples (N, K, nq) of the nominal model's coordinates (see above)."""
        if self._measured_samples is not None:
            q, qd = self._measured_samples
        else:
            q, qd = self._data.samples_q, self._data.samples_qd
        if self._projected:
            q, qd = project_state(q, qd, self.model.nq)
        return q, qd

    def _take_readings(self, rows: np.ndarray | None, reset: bool) -> None:
        """The sensor readings of the envs ``rows`` (None: all) after a step or a reset.

        Writes a fresh :attr:`last_reading_counts` and :attr:`last_readings` (the other envs
        keep theirs) and, when measuring in ``"outputs"`` mode, the observation noise of
        those envs. Without noise or quantization the readings are left to the property.
        """
        if rows is not None and len(rows) == 0:
            return
        data = self._data
        n_done = data.n_done if rows is None else data.n_done[rows]
        counts = np.ones_like(n_done) if reset else n_done + 1
        if rows is None:
            all_counts = counts
        else:
            all_counts = self.last_reading_counts.copy()
            all_counts[rows] = counts
        faulty_envs = self._n_sensor_fault_envs > 0
        if not self._measuring and not faulty_envs:
            self.last_reading_counts, self._readings, self._rates = all_counts, None, None
            self._measured_samples = None
            return
        samples = data.samples_q if rows is None else data.samples_q[rows]
        samples_qd = data.samples_qd if rows is None else data.samples_qd[rows]
        maps = self._engine.sensor_maps
        if rows is not None and maps.shape[0] > 1:
            maps = maps[rows]
        # NaN after each env's valid samples (sample 0 only, after a reset).
        outputs = sensor_outputs(maps, samples, counts)
        rates = rate_outputs(maps, samples_qd, counts)
        take = slice(None) if rows is None else rows
        envs = range(self.num_envs) if rows is None else rows
        noise = rate_noise = None
        if self._measuring:
            outputs, noise = self.measurement.read(
                outputs, counts, [self._rngs[i] for i in envs],
                [self._sample_rngs[i] for i in envs],
                None if reset else self._last_reading[take],
            )  # fmt: skip
            rates, rate_noise = self.measurement.read_rates(
                rates, counts, [self._rate_rngs[i] for i in envs], noise,
                None if reset else self._last_rate[take],
            )  # fmt: skip
        if faulty_envs:
            self._apply_sensor_faults(envs, outputs, counts, noise, reset, rates, rate_noise)
        else:
            self._measured_samples = None
        if self._measuring:
            last = (np.arange(len(counts)), counts - 1)
            self._last_reading[take] = outputs[last]
            self._last_rate[take] = rates[last]
        if self._obs_noise is not None:
            self._obs_noise[take] = noise
        if rows is None:
            readings, rate_readings = outputs, rates
        else:
            readings = self.last_readings.copy()
            readings[rows] = outputs
            rate_readings = self.last_rate_readings.copy()
            rate_readings[rows] = rates
        self.last_reading_counts, self._readings = all_counts, readings
        self._rates = rate_readings

    def _apply_sensor_faults(
        self,
        envs: Any,
        outputs: np.ndarray,
        counts: np.ndarray,
        noise: np.ndarray | None,
        reset: bool,
        rates: np.ndarray,
        rate_noise: np.ndarray | None,
    ) -> None:
        """The sensor faults of the envs ``envs`` on their readings ``outputs`` and ``rates``.

        The one implementation of both envs
        (:func:`flexarm_gym.sim.measurement.apply_sensor_faults`), env by env; the measured samples
        (what a monitor fed with the full state reads) are the true ones where no sensor fault is
        set.
        """
        data = self._data
        # Fresh arrays every time: the true samples, then the faulty envs' measured ones.
        self._measured_samples = (data.samples_q.copy(), data.samples_qd.copy())
        mq, mqd = self._measured_samples
        C = self.task.C
        for m, i in enumerate(envs):
            runtime = self._sensor_runtimes[i]
            if runtime is None:
                self._faulty[i] = None
                continue
            c = int(counts[m])
            result = apply_sensor_faults(
                runtime, C[0 if C.shape[0] == 1 else i], int(data.substeps[i]) - (0 if reset
                else int(data.n_done[i])), self.settings.sim_dt, data.samples_q[i, :c],
                data.samples_qd[i, :c], outputs[m, :c], None if noise is None else noise[m],
                None if reset else self._faulty[i], self.model.n_modes,
                None if rate_noise is None else rate_noise[m, :c],
            )  # fmt: skip
            self._faulty[i] = result
            outputs[m, :c] = result.readings
            rates[m, :c] = result.rates
            mq[i, :c], mqd[i, :c] = result.q, result.qd

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; see the class docstring for autoreset."""
        # Numbers only, as the single env: strings, bools and complex numbers are refused.
        a = action_batch("actions", actions, (self.num_envs, 2))
        if self.autoreset_mode == AutoresetMode.DISABLED and self._needs_reset.any():
            raise error.ResetNeeded(
                f"env(s) {np.flatnonzero(self._needs_reset).tolist()} ended their episode and "
                "autoreset_mode is DISABLED: reset them first, e.g. "
                "reset(options={'reset_mask': terminations | truncations})"
            )
        a = np.minimum(np.maximum(a, -1.0), 1.0)  # np.clip's values, without its overhead
        termination_penalty = self.settings.termination_penalty
        n = self.num_envs
        # NEXT_STEP: these envs reset instead of stepping (none in DISABLED: refused above).
        resetting = self._needs_reset.copy()
        any_reset = bool(resetting.any())
        if any_reset:
            self._reset_envs(resetting)
        stepping = ~resetting
        if self._inner is None:
            obs, tracking, effort, terminated, truncated = self._control_step(a, stepping, None)
            if self.metrics is not None:
                self._update_metrics(stepping)
            rewards = tracking + effort - termination_penalty * terminated
        else:
            if any_reset:
                rows = np.flatnonzero(resetting)
                # A fresh array: the previous step returned self._obs, which must not change.
                self._obs = self._obs.copy()
                self._obs[rows] = self._observe(np.zeros((len(rows), 2)), rows)[0]
            obs, rewards, tracking, effort, terminated, truncated = self._inner_loop(a, stepping)
        if any_reset:
            self._steps[stepping] += 1
            for arr in (rewards, tracking, effort):
                arr[resetting] = 0.0
        else:
            self._steps += 1
        if self.max_episode_steps is not None:
            truncated |= stepping & ~terminated & (self._steps >= self.max_episode_steps)
        infos = self._infos(tracking, effort)
        if self._inner is not None:
            infos["u_correction"] = a * self._inner.correction_limit
            infos["inner_steps"] = self._inner_done.copy()
            infos["_u_correction"] = infos["_inner_steps"] = np.ones(n, dtype=bool)
        done = terminated | truncated
        if self.autoreset_mode != AutoresetMode.SAME_STEP:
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
                elif isinstance(value, dict):  # the label entries of a nested info, likewise
                    for entry, array in value.items():
                        if isinstance(array, np.ndarray) and array.dtype == object:
                            # gymnasium's _add_info zero-fills an array entry's other envs.
                            entries = np.zeros(array.shape, dtype=object)
                            entries[rows] = array[rows]
                            final["final_info"][key][entry] = entries
                            final["final_info"][key]["_" + entry] = done.copy()
            self._reset_envs(done)
            obs = obs.copy()
            obs[rows] = self._observe(np.zeros((len(rows), 2)), rows)[0]
            self._obs = obs.copy()
            fresh = self._infos(np.zeros(n), np.zeros(n))
            for key, value in list(infos.items()):
                if key.startswith("_"):
                    continue
                if isinstance(value, dict):  # fault_estimate: a dict of arrays
                    for entry, array in value.items():
                        if not entry.startswith("_"):
                            array[rows] = fresh[key][entry][rows]
                else:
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
        settings, data, n = self.settings, self._data, self.num_envs
        all_stepping = rows is None and bool(stepping.all())
        if all_stepping:
            np.multiply(a, settings.torque_limit, out=data.u_commanded)
        else:
            data.u_commanded[stepping] = (a * settings.torque_limit)[stepping]
        repeat = settings.action_repeat
        whole = settings.max_substeps - int(data.substeps.max()) >= repeat
        if (
            whole and rows is None and self._fusable and FUSED_STEP
            and not self._n_sensor_fault_envs
        ):  # fmt: skip
            return self._fused_control_step(a, stepping, all_stepping)
        self._pending_info = None
        first = data.substeps.copy()
        # Every env steps action_repeat substeps unless its episode ends sooner (only when
        # duration is not a multiple of the control period): one engine call per length.
        if whole:
            # The usual step: every env has a whole control period left, one engine call
            # (which writes every env's n_done and terminated, 0 and False where masked).
            engine_step(self._engine, data, stepping, repeat)
            terminated = data.terminated.copy()
        else:
            lengths = np.maximum(1, np.minimum(repeat, settings.max_substeps - data.substeps))
            n_done = np.zeros(n, dtype=np.int64)
            terminated = np.zeros(n, dtype=bool)
            for length in np.unique(lengths[stepping]):
                group = stepping & (lengths == length)
                engine_step(self._engine, data, group, int(length))
                n_done[group] = data.n_done[group]
                terminated[group] = data.terminated[group]
            data.n_done[:] = n_done
            data.terminated[:] = terminated
        if rows is None and not all_stepping:
            rows_stepped = np.flatnonzero(stepping)
        else:
            rows_stepped = rows  # the observed envs are the stepped ones
        self._take_readings(rows_stepped, reset=False)
        if self._monitor:
            samples_q, samples_qd = self._measured()
            core = self.monitor_core
            core.update(
                samples_q, samples_qd, self.last_readings if core.needs_readings else None,
                data.n_done, first,
                data.u_commanded,
            )  # fmt: skip
            if core.nz:
                # A diverged filter ends its env's episode (ResidualMonitor does the same).
                terminated |= stepping & core.diverged
        if rows is None:
            obs, terms = self._observe(a)
            self._obs = obs
        else:
            obs_rows, terms_rows = self._observe(a[rows], rows)
            self._obs = obs = self._obs.copy()
            obs[rows] = obs_rows
            terms = np.zeros((n, 2))
            terms[rows] = terms_rows
        if settings.max_tracking_error is not None:
            lost = np.abs(obs[:, :2]).max(axis=1) > settings.max_tracking_error
            terminated |= stepping & lost
        truncated = stepping & ~terminated & (data.substeps >= settings.max_substeps)
        return obs, terms[:, 0].copy(), terms[:, 1].copy(), terminated, truncated

    def _update_metrics(self, stepping: np.ndarray) -> None:
        """Add the control period just run to the tracking statistics of the envs stepped.

        Called after every :meth:`_control_step` (by :meth:`step` and :meth:`_inner_loop`).
        """
        data, core = self._data, self.monitor_core
        self.metrics.update(
            None if stepping.all() else stepping, data.substeps * self.settings.sim_dt,
            self._outputs[:, 0:2], self._ref, data.u_commanded, data.fault_active,
            data.contact_active, core.isolation_codes(), core.first_detection,
        )  # fmt: skip

    def _fused_control_step(
        self, a: np.ndarray, stepping: np.ndarray, all_stepping: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_control_step` of every env in one compiled call (``fused_step``).

        Only when the env is :attr:`_fusable`, no env has sensor faults, every env has a
        whole control period left and all envs are observed; the same numbers as the
        separate calls.
        """
        settings, data, n, task = self.settings, self._data, self.num_envs, self.task
        first, task_data = self._first_substep, self._task_data
        obs = np.empty((n, task.obs_size), dtype=np.float32)  # returned: a fresh array
        # The step's info record: fresh, its info arrays are views of it.
        record = np.empty(self._info_sizes[0])
        flags = np.empty(self._info_sizes[1], dtype=bool)
        if not task_data.noise_is_zero:  # no measurement noise in a fused period
            task_data.noise.fill(0.0)
            task_data.noise_is_zero = True
        engine = self._engine
        fused_step(
            n,
            engine_kernel_args(engine, data, stepping, settings.action_repeat),
            first,
            self.monitor_core.kernel_arrays if self._monitor else NO_MONITOR,
            (task.C, task.consts, True, task.full_state, a, task_data.floats, obs),
            self._no_sensor_fault,
            record,
            flags,
        )
        rewards = task_data.rewards
        terminated = data.terminated.copy()
        self._take_readings(None if all_stepping else np.flatnonzero(stepping), reset=False)
        if self._monitor:
            self.monitor_core.after_fused_update(data.u_commanded, data.n_done, first)
        # What _observe keeps of the envs' outputs (no noise, no sensor fault); the
        # buffers are never handed out (the infos copy them).
        np.copyto(self._measured_outputs, self._outputs)
        self._sensor_active.fill(False)
        if self._monitor_observation is not None:
            obs = np.concatenate([obs, self.monitor_core.observation()], axis=1).astype(np.float32)
        self._obs = obs
        self._pending_info = (record, flags)
        if settings.max_tracking_error is not None:
            lost = np.abs(obs[:, :2]).max(axis=1) > settings.max_tracking_error
            terminated |= stepping & lost
        truncated = stepping & ~terminated & (data.substeps >= settings.max_substeps)
        return obs, rewards[:, 0].copy(), rewards[:, 1].copy(), terminated, truncated

    def _inner_loop(self, a: np.ndarray, stepping: np.ndarray) -> tuple[np.ndarray, ...]:
        """The two-rate loop: the PD every control period plus the held correction ``a``.

        The same arithmetic as :class:`flexarm_gym.agents.PDResidualAction` on a single env: reward
        is the mean of the inner rewards; an env whose episode ends inside stops there.
        """
        n = self.num_envs
        inner = self._inner
        correction = a * inner.correction_limit
        limit = self.settings.torque_limit
        running = stepping.copy()
        total = np.zeros(n)
        count = np.zeros(n, dtype=np.int64)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        tracking = np.zeros(n)
        effort = np.zeros(n)
        obs = self._obs
        core = self.monitor_core if inner.compensation else None
        for _ in range(inner.inner_steps):
            residual = None if core is None else core.joint_residual(gated=inner.gated)
            a_env = inner.action(obs, correction, limit, residual)
            rows = None if running.all() else np.flatnonzero(running)
            obs, tr, ef, te, tc = self._control_step(a_env, running, rows)
            if self.metrics is not None:
                self._update_metrics(running)
            reward = tr + ef - self.settings.termination_penalty * te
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

    # ------------------------------------------------------------------ outputs

    def _observe(
        self, action: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observations and reward terms of all envs, or of the envs ``rows`` only."""
        data, dt = self._data, self.settings.sim_dt
        self._pending_info = None
        noise = self._obs_noise
        if rows is None:
            Q, V, t, rngs = data.Q, data.V, data.substeps * dt, self._rngs
        else:
            Q, V, t = data.Q[rows], data.V[rows], data.substeps[rows] * dt
            rngs = [self._rngs[i] for i in rows]
            noise = None if noise is None else noise[rows]
        faulty = []
        if self._n_sensor_fault_envs:
            faulty = [
                (k, i)
                for k, i in enumerate(range(self.num_envs) if rows is None else rows)
                if self._faulty[i] is not None
            ]
        if faulty:
            # Measured through the faulty sensors; the info keeps the true outputs.
            Q_true, V_true = Q, V
            Q, V = Q.copy(), V.copy()
            for k, i in faulty:
                Q[k], V[k] = self._faulty[i].q[-1], self._faulty[i].qd[-1]
        # All envs: straight into the env's task data (_outputs and _ref view it).
        out = self._task_data if rows is None else None
        obs, outputs, ref, rewards = self.task.evaluate(Q, V, t, action, rngs, noise, rows, out)
        measured = outputs.copy() if noise is None else outputs + noise
        active = np.zeros((len(outputs), len(SENSORS)), dtype=bool)
        if faulty:
            C = self.task.C
            for k, i in faulty:
                c = C[0 if C.shape[0] == 1 else i]
                outputs[k] = measure(c, Q_true[k : k + 1], V_true[k : k + 1], None, [])[0]
                active[k] = self._faulty[i].active
        if rows is None:
            self._measured_outputs, self._sensor_active = measured, active
        else:
            self._outputs[rows], self._ref[rows] = outputs, ref
            self._measured_outputs[rows], self._sensor_active[rows] = measured, active
        if self._monitor_observation is not None:
            extra = self.monitor_core.observation(rows)
            obs = np.concatenate([obs, extra], axis=1).astype(np.float32)
        return obs, rewards

    def _infos(self, tracking: np.ndarray, effort: np.ndarray) -> dict[str, Any]:
        """The step's infos, all envs: views of one fresh record (never changed afterwards).

        The record is the one the fused period wrote, else written here by the same kernel.
        """
        n, data = self.num_envs, self._data
        pending, self._pending_info = self._pending_info, None
        if pending is None:
            record = np.empty(self._info_sizes[0])
            flags = np.empty(self._info_sizes[1], dtype=bool)
            write_info_rows(
                0,
                n,
                self._engine.consts,
                data.buffers,
                self._task_data.floats,
                self._measured_outputs,
                self._sensor_active,
                self.monitor_core.kernel_arrays if self._monitor else NO_MONITOR,
                record,
                flags,
            )
        else:
            record, flags = pending
        info: dict[str, Any] = {}
        for key, a, b, width in self._info_float[:_N_ENV_FLOAT_KEYS]:
            info[key] = record[a:b] if width == 0 else record[a:b].reshape(n, width)
        info["reward_tracking"][:] = tracking
        info["reward_effort"][:] = effort
        info["scenario"] = self._scenario_codes.copy()
        for key, a, b, width in self._info_bool[:_N_ENV_BOOL_KEYS]:
            info[key] = flags[a:b] if width == 0 else flags[a:b].reshape(n, width)
        if self._monitor and self._monitor_info:
            # The monitor's keys: its record's views, and those it computes from them
            # (monitor_info=False leaves them out: the diagnosis they run costs).
            for key, a, b, width in self._info_float[_N_ENV_FLOAT_KEYS:]:
                info[key] = record[a:b] if width == 0 else record[a:b].reshape(n, width)
            for key, a, b, width in self._info_bool[_N_ENV_BOOL_KEYS:]:
                info[key] = flags[a:b] if width == 0 else flags[a:b].reshape(n, width)
            if self._monitor_info is True:  # "record": the record's keys only
                self.monitor_core.infos(info)
        mask = np.ones(n, dtype=bool)
        for key in list(info):
            info["_" + key] = mask
            if isinstance(info[key], dict):  # a nested info (fault_estimate): masks inside too
                for entry in list(info[key]):
                    info[key]["_" + entry] = mask
        return info


# How many of the info record's keys are the env's own (the monitor's follow).
_N_ENV_FLOAT_KEYS = len(info_blocks(1, 3, False)[0])
_N_ENV_BOOL_KEYS = len(info_blocks(1, 3, False)[1])


def _max_episode_steps(value: Any) -> int | None:
    """None or a positive int (the step limit), else ValueError naming the value."""
    if value is not None and (
        isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1
    ):
        raise ValueError(f"max_episode_steps must be None or a positive integer, got {value!r}")
    return None if value is None else int(value)


def _same_value(a: Any, b: Any) -> bool:
    """Whether two attribute values are equal (arrays element-wise)."""
    try:
        return bool(np.array_equal(a, b)) if isinstance(a, np.ndarray) else bool(a == b)
    except (TypeError, ValueError):
        return False


def _masked_info(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """The entries of the envs of ``mask`` only, as gymnasium's ``_add_info`` batches them.

    Zeros (None in object arrays) where an env is not in ``mask``, ``_key`` masks True for
    the envs in it: what SyncVectorEnv gives for a partial reset.
    """
    out: dict[str, Any] = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            out[key] = _masked_info(value, mask)
        else:
            entries = np.asarray(value)
            if entries.dtype.kind in "OUS":
                # Strings and objects as _add_info batches them: an object array, None where
                # an env did not reset for a per-env string or object, 0 in an entry that is
                # an array per env (the labels of fault_estimate); not the "0" of a str array.
                entries = entries.astype(object)
                entries[~mask] = None if entries.ndim == 1 else 0
            else:
                entries = entries.copy()
                entries[~mask] = 0
            out[key] = entries
        out["_" + key] = mask.copy()
    return out


def _env_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s entries of batched infos, with the Python types a single env gives.

    Object-array entries (strings, None-or-dict) are left out: the caller keeps them whole.
    """
    out = {}
    for key, value in infos.items():
        mask = infos.get("_" + key)  # a nested dict's entries (fault_estimate) have none
        if key.startswith("_") or (mask is not None and not mask[i]):
            continue
        if isinstance(value, np.ndarray) and value.dtype == object:
            continue  # added whole by the caller
        if isinstance(value, dict):
            out[key] = _env_info(value, i)
            continue
        entry = value[i]
        out[key] = entry.item() if isinstance(entry, np.generic) else entry
    return out


def _inner_pd_settings(spec: dict[str, Any] | None) -> TwoRateLoop | None:
    """Validated settings of the batched two-rate loop (see the class docstring)."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ValueError(f"inner_pd must be None or a dict, got {spec!r}")
    known = {"inner_steps", "correction_limit", "kp", "kd", "compensation", "gated"}
    unknown = set(spec) - known
    if unknown:
        raise ValueError(
            f"unknown inner_pd keys {sorted(unknown)}; known: {', '.join(sorted(known))}"
        )
    return TwoRateLoop.from_args(**spec, prefix="inner_pd ")


#: Largest memory (bytes) the per-env arrays of one vector env may take: a clear error
#: instead of an allocation that exhausts the machine (``num_envs=10**9``).
MAX_BATCH_BYTES = 8 * 2**30


def check_batch_size(num_envs: int, action_repeat: int, nq: int) -> None:
    """Refuse a batch whose per-env arrays would exceed :data:`MAX_BATCH_BYTES`.

    The vector env checks itself; a program that will build vector envs later (a benchmark
    over sizes) calls this first, so a size too large is refused before any work.

    Args:
        num_envs: The number of envs.
        action_repeat: Sensor samples per control step.
        nq: Generalized coordinates of the model.

    Raises:
        ValueError: If the arrays would exceed the limit; the message names ``num_envs``.
    """
    # Per env and sample: q, qd, their momentum scratch, 3 readings; per env, a monitor
    # state of the order of the observer's covariance and the sigma(t) residuals.
    per_env = 8 * ((action_repeat + 1) * (4 * nq + 3) + 64 * nq * nq)
    if num_envs * per_env > MAX_BATCH_BYTES:
        raise ValueError(
            f"num_envs={num_envs} with action_repeat={action_repeat} needs about "
            f"{num_envs * per_env / 2**30:.3g} GiB of per-env arrays; at most "
            f"{MAX_BATCH_BYTES / 2**30:.0f} GiB (fewer envs, or a shorter action_repeat)"
        )
