"""The Flexarm-v0 Gymnasium environment: tracking with a flexible forearm under faults."""

from __future__ import annotations

import dataclasses
import json
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.envs.settings import (
    DEFAULT_TORQUE_LIMIT,
    RENDER_MODES,
    FlexarmSettings,
    SettingAttribute,
    settings_signature,
)
from flexarm_gym.scenario import Scenario, ScenarioDistribution, paper_case
from flexarm_gym.sim.engine import (
    MAX_JOINT_ANGLE,
    MAX_JOINT_RATE,
    MAX_TIP_DEFLECTION,
    EngineData,
)
from flexarm_gym.sim.engine import kernel_args as engine_kernel_args
from flexarm_gym.sim.engine import step as engine_step
from flexarm_gym.sim.measurement import (
    MAX_MODEL_ERROR,
    MODEL_ERROR_PARAMETERS,
    FaultyReadings,
    SensorFaultRuntime,
    StepSamples,
    apply_sensor_faults,
    rate_outputs,
    sensor_outputs,
    spawn,
)
from flexarm_gym.sim.task import TaskData, measure
from flexarm_gym.validation import (
    MAX_ACTION_REPEAT,
    MAX_EPISODE_SUBSTEPS,
    MAX_STEP_TIMES_OMEGA,
    real_array,
    seed_value,
    settings_doc,
)

__all__ = [
    "DEFAULT_TORQUE_LIMIT",
    "MAX_ACTION_REPEAT",
    "MAX_EPISODE_SUBSTEPS",
    "MAX_JOINT_ANGLE",
    "MAX_JOINT_RATE",
    "MAX_MODEL_ERROR",
    "MAX_STEP_TIMES_OMEGA",
    "MAX_TIP_DEFLECTION",
    "MODEL_ERROR_PARAMETERS",
    "FlexarmEnv",
    "FlexarmSettings",
    "StepSamples",
    "parse_reset_options",
]


def scenario_code(name: str) -> int:
    """The numeric code ``info["scenario"]`` gives for a scenario named ``name``.

    Infos hold numbers only (gymnasium's vector wrappers, ``NumpyToTorch`` among them, batch
    no strings): the CRC-32 of the name, the same in the single and the vector env and from
    run to run. Compare with ``info["scenario"] == scenario_code("paper_case_1")``; the name
    itself is ``env.unwrapped.scenario.name`` (``envs.get_attr("scenario")`` for a vector env).

    Args:
        name: A scenario name.

    Returns:
        An int in [0, 2**32).
    """
    return zlib.crc32(str(name).encode("utf-8"))


def spec_kwargs(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """Env kwargs as JSON-compatible values, so ``EnvSpec.to_json()`` writes any spec.

    numpy arrays become lists and numpy scalars Python numbers; a FlexarmModel becomes its
    :meth:`~flexarm_gym.dynamics.model.FlexarmModel.to_dict` (which the env takes back);
    scenario and reference objects keep the forms ``to_json`` already writes. Other values
    are left as they are (``to_json`` names the one it cannot write).

    Args:
        kwargs: The spec's kwargs.

    Returns:
        A new dict.
    """
    return {key: _json_value(value) for key, value in kwargs.items()}


def _json_value(value: Any) -> Any:
    if isinstance(value, FlexarmSettings):
        return _json_value(value.to_dict())
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, FlexarmModel):
        return value.to_dict()
    if isinstance(value, dict):
        return {k: _json_value(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_json_value(v) for v in value)
    return value


def parse_reset_options(
    options: dict[str, Any], nq: int, plant_nq: int | None = None
) -> tuple[Scenario | ScenarioDistribution | None, np.ndarray | None]:
    """The validated reset options: a scenario source (or None) and an initial state (or None).

    Known options: ``scenario`` (any scenario spec) and ``state`` (q then qd, 2 nq numbers of
    the nominal model; with a plant of ``plant_nq`` coordinates, 2 plant_nq numbers too).
    """
    if options is None:
        return None, None
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options must be None or a dict, got {options!r}")
    unknown = set(options) - {"scenario", "state"}
    if unknown:
        raise ValueError(
            f"unknown reset options {sorted(map(repr, unknown))}; known: scenario, state"
        )
    source = _resolve_scenario(options["scenario"], "reset") if "scenario" in options else None
    initial = None
    if "state" in options:
        state = options["state"]
        sizes = sorted({2 * nq, 2 * (nq if plant_nq is None else plant_nq)})
        size = 2 * nq
        if len(sizes) > 1 and hasattr(state, "__len__") and len(state) == sizes[1]:
            size = sizes[1]  # the plant's own state (its higher modes too)
        counts = " or ".join(str(k) for k in sizes)
        initial = real_array(f"reset option 'state' ({counts} numbers, q then qd)", state, (size,))
    return source, initial


def _resolve_scenario(spec: Any, where: str) -> Scenario | ScenarioDistribution:
    if spec is None:
        return Scenario()
    if isinstance(spec, Scenario | ScenarioDistribution):
        return spec
    if isinstance(spec, dict):
        return _scenario_from_dict(spec)
    if isinstance(spec, str):
        if spec in ("none", "fault_free"):
            return Scenario(name="fault_free")
        if spec == "random":
            return ScenarioDistribution()
        number = spec[len("paper_case_") :] if spec.startswith("paper_case_") else ""
        # Exactly "paper_case_N": not "paper_case_01" or other digits int() would also read.
        if number.isascii() and number.isdigit() and str(int(number)) == number:
            return paper_case(int(number))
        if spec.lstrip().startswith("{"):
            try:
                d = json.loads(spec)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{where}: scenario is not valid JSON ({exc}): {spec!r}") from exc
            except RecursionError:
                raise ValueError(
                    f"{where}: scenario is not valid JSON (nested too deeply)"
                ) from None
            if isinstance(d, dict):
                return _scenario_from_dict(d)
    raise ValueError(
        f"{where}: scenario must be a Scenario, a ScenarioDistribution, a dict, a JSON string, "
        f"'none', 'random' or 'paper_case_N', got {spec!r}"
    )


def _scenario_from_dict(d: dict[str, Any]) -> Scenario | ScenarioDistribution:
    """A Scenario from its dict form, or a ScenarioDistribution from the dict of its fields.

    ``EnvSpec.to_json`` writes a ScenarioDistribution argument as the dict of its fields (and
    a Scenario as ``{"faults", "contacts", "name"}``): both are read back here, so that a
    spec round-trips through JSON.
    """
    if ScenarioDistribution.is_dict_form(d):
        return ScenarioDistribution.from_dict(d)
    return Scenario.from_dict(d)


class FlexarmEnv(gym.Env):
    """Track a clamped-angle reference with the Flexarm under actuator faults and contacts.

    A planar two-link arm, rigid upper link and flexible forearm (n assumed modes), driven by
    two direct-drive motors (Gaz, Cristofaro, De Luca). The physics is
    :class:`flexarm_gym.FlexarmModel` integrated with fixed-step RK4; the disturbances are a
    :class:`flexarm_gym.Scenario` of actuator faults and contact forces.

    ## Timing

    The physics runs with substeps of ``sim_dt`` (default 1 ms, which is also the sensor
    period: measurements are taken at every substep). An action is held for
    ``action_repeat`` substeps, so the control period is ``action_repeat * sim_dt``
    (default 2 ms). The paper's PD tracks as in continuous time when held for 1-5 ms and
    chatters into saturation when held for 10 ms (the second mode is at 90 rad/s); slower
    policy rates (e.g. ``action_repeat=20``, 20 ms) suit a learned policy on top of a fast
    inner loop.

    ## Action space

    ``Box(-1, 1, (2,), float32)``: motor torques normalized by ``torque_limit`` (default
    (15, 10) N m). Actions outside [-1, 1] are clipped; non-finite actions raise ValueError.
    The torque delivered to the arm is the scenario's fault model applied to the commanded
    torque, clipped to the same limits.

    ## Observation space

    ``Box(-1000, 1000, float32)`` (entries are clipped there). With
    ``observation_mode="full_state"`` (default, the paper's assumption), size 8 + 2n:

    ====  =====================================================  =====
    idx   quantity                                               unit
    ====  =====================================================  =====
    0-1   clamped-angle error  theta_c,ref - theta_c             rad
    2-3   its rate             theta_c,ref_dot - theta_c_dot     rad/s
    4-5   reference            theta_c,ref                       rad
    6-7   reference rate       theta_c,ref_dot                   rad/s
    8..   modal coordinates    delta_1..n                        kg^1/2 m
    ..    modal rates          delta_dot_1..n                    kg^1/2 m/s
    ====  =====================================================  =====

    With ``observation_mode="outputs"`` (only what the Flexarm's sensors measure: motor
    encoders and the tip-deflection sensor), size 9: entries 0-7 as above computed from the
    measured theta_c and its rate, and entry 8 the measured y_tip (rad). The measured
    theta_c and y_tip are exactly the last sensor reading of the step
    (``last_samples.outputs[-1]``, noisy and quantized as set by ``sensor_noise`` and
    ``quantization``); the rate gets its own white noise of std ``sensor_noise["theta_c_rate"]``
    (no quantization: it stands for a separately filtered rate). In ``"full_state"`` mode the
    observation is the true state, free of noise and quantization, whatever those options say
    (but not of sensor faults, see below).

    A PD on the clamped angles acts from entries 0-3 alone: ``u = Kp e + Kd e_dot``.

    Sensor faults (the scenario's ``sensor_faults``, :class:`flexarm_gym.SensorFault`) act in
    both modes, on what the sensors deliver (after noise and quantization): the readings of
    ``last_samples.outputs`` and the observation's measured entries are the faulty ones. In
    ``"full_state"`` mode the state is measured through the same sensors: a fault's change of
    the encoder and tip readings moves the measured state (``last_samples.q``, the
    observation's theta_c entries and modal coordinates, see
    :func:`flexarm_gym.sim.measurement.measured_state_map`), and one of a velocity reading moves
    the measured motor rate; ``info["q"]`` and ``info["qd"]`` stay the true state. The reward
    is computed from the observation's error, as with noise.

    ## Reward

    ``-(tracking_weight * |e|^2 + effort_weight * |a|^2)`` per step, with e the clamped-angle
    error (rad) and a the normalized action; ``-termination_penalty`` more on a terminating
    step. The terms are in info as ``reward_tracking`` and ``reward_effort``.

    ## Episode end

    Terminated when the state is not finite, a joint rate exceeds 50 rad/s, a joint angle
    exceeds 100 rad, or |y_tip| exceeds 1 rad; also, with ``max_tracking_error`` set (rad),
    when a clamped-angle error exceeds it (for training: it bounds what a diverging episode
    costs). Truncated when the simulated time reaches ``duration`` (default 30 s, the length
    of the paper's scenarios): after :attr:`max_episode_steps` = ceil(duration / control
    period) steps (15,000 by default; the last step is shorter when ``duration`` is not a
    whole number of control periods).

    The env truncates by itself, so the episode length follows its ``duration``, ``sim_dt``
    and ``action_repeat``: Flexarm-v0 registers no ``max_episode_steps`` (a registered
    15,000-step TimeLimit would cut a 60 s episode at 30 s). Instead the env's spec carries
    its own limit: ``gym.make("Flexarm-v0", duration=60).spec.max_episode_steps`` is 30,000,
    which is what ``gymnasium.wrappers.TimeAwareObservation`` reads. A spec saved with
    ``spec.to_json()`` and made again with ``gym.make(EnvSpec.from_json(...))`` therefore
    gets a TimeLimit at that same step (the same episodes). ``gym.make(...,
    max_episode_steps=k)`` adds a TimeLimit as for any env: with k below the env's limit it
    truncates earlier; to lengthen episodes, pass ``duration``.

    ## Info

    Fresh arrays at reset and every step: ``time`` (s), ``q``, ``qd``, ``theta_c``,
    ``theta_c_ref``, ``y_tip``, ``u_commanded`` and ``u_delivered`` (N m, during the last
    substep), ``tau_ext`` (generalized force of the contacts, J^T F, during the last substep),
    ``fault_active`` (per joint) and ``contact_active`` (per link) as ground truth, the reward
    terms, and ``scenario``: a number, :func:`scenario_code` of the scenario's name (infos
    hold numbers only, so that gymnasium's vector wrappers batch them; the name is
    ``env.unwrapped.scenario.name``). ``theta_c`` and ``y_tip`` are the true (noise-free)
    outputs of the plant. The sensor samples of the last step are in :attr:`last_samples`
    (for monitors and observers that run at the sensor rate), with the readings of the
    measurement model in ``last_samples.outputs``. For evaluation (never in the
    observation): ``sensor_readings`` (5,), what the sensors read at the step's end
    (theta_c1, theta_c2, rate1, rate2, y_tip: noise and sensor faults included),
    ``sensor_readings_true`` (5,), the true values of the same, and ``sensor_fault_active``
    (5,) bool, the sensors (:data:`flexarm_gym.scenario.SENSORS` order) with a sensor
    fault acting at the step's end.

    With ``model_error`` set, the reset info also has ``plant_model_error``: the relative
    errors drawn for this episode, ``{name: eps}`` for every name in
    :data:`MODEL_ERROR_PARAMETERS` (floats for the scalars J1t, J2t, h3, lists of n floats for
    the per-mode h, omega, zeta, phi0p, phil; 0 where not perturbed), so that
    ``plant = nominal * (1 + eps)``.

    ## Arguments

    * ``scenario``: a Scenario, dict or JSON string; ``"paper_case_1"`` .. ``"paper_case_4"``;
      ``"none"``; ``"random"`` or a ScenarioDistribution (a new draw at every reset). A dict
      (or JSON object) is a Scenario's ``to_dict`` form, or a ScenarioDistribution's fields
      (its ``to_dict`` form, which ``spec.to_json()`` writes).
      ``reset(options={"scenario": ...})`` sets the scenario of that episode only.
    * ``settings``: a :class:`~flexarm_gym.envs.settings.FlexarmSettings` (or its
      ``to_dict()`` form, what a saved spec holds), whose fields are the arguments below;
      keyword arguments given too replace its fields. Each argument is also an attribute of
      the env (read-only: ``env.sim_dt``; ``sensor_noise``, ``quantization`` and
      ``model_error`` in their checked form).

    {settings}

    Bad arguments raise ValueError naming the value (unknown arguments or keys, negative,
    non-finite or out-of-range numbers) before the env is built.

    ## Rendering

    ``metadata["render_fps"]`` of an instance is 1 / control period (500 by default): one
    frame per step, so ``gymnasium.wrappers.RecordVideo`` plays an episode in simulated time
    (a frame at reset and one per step). For shorter videos record a slower loop, e.g.
    :class:`flexarm_gym.agents.PDResidualAction` (50 fps).

    ## Version history

    * v0: initial version. Within v0 (package 0.1.0): ``render_fps`` became 1 / control
      period (it was a fixed 50 for a 2 ms step), the spec carries ``max_episode_steps``
      (the env's own truncation step; it was None), and every scenario spec, including a
      ScenarioDistribution, round-trips through ``spec.to_json()`` (so do reference
      objects, and since then every argument: the spec stores numpy arrays and scalars as
      lists and numbers and a ``model`` as ``FlexarmModel.to_dict()``, which the env takes
      back, so ``gym.make(EnvSpec.from_json(spec.to_json()))`` makes the same env).
      ``info["scenario"]`` became a number (:func:`scenario_code`, it was the name) and
      ``reset`` takes numpy integer seeds. Episodes are unchanged.
      Breaking: the monitored vector env's ``info["isolation"]`` and ``info["diagnosis"]``
      became int64 codes (``flexarm_gym.monitor.residual.ISOLATION_CODES`` and
      ``DIAGNOSIS_CODES``; they were object arrays of the labels) and
      ``info["contact_estimate"]`` a dict of arrays (``valid``, ``link``, ``position``,
      ``force``; it was an object array of None or dicts), so ``NumpyToTorch`` takes a
      monitored vector env; the single env's labels are unchanged. Breaking, later: with
      the monitor's ``identification``, the vector env's ``info["fault_estimate"]["kind"]``
      became int64 codes too (``flexarm_gym.monitor.identification.FAULT_ESTIMATE_CODES``;
      it was an object array of the names).
    """

    #: ``render_fps`` of the default timing; each instance sets its own, 1 / control period.
    metadata = {"render_modes": RENDER_MODES, "render_fps": 500.0}
    _spec: EnvSpec | None = None

    # The settings' fields, as attributes of the env (read from :attr:`settings`).
    model = SettingAttribute()
    reference = SettingAttribute()
    sim_dt = SettingAttribute()
    action_repeat = SettingAttribute()
    duration = SettingAttribute()
    torque_limit = SettingAttribute()
    observation_mode = SettingAttribute()
    measurement = SettingAttribute()
    sensor_noise = SettingAttribute("measurement.sensor_noise")
    quantization = SettingAttribute("measurement.quantization")
    model_error = SettingAttribute("measurement.model_error")
    joint_friction = SettingAttribute()
    actuator_bandwidth = SettingAttribute()
    actuator_delay = SettingAttribute()
    tracking_weight = SettingAttribute()
    effort_weight = SettingAttribute()
    termination_penalty = SettingAttribute()
    initial_state_noise = SettingAttribute()
    max_tracking_error = SettingAttribute()
    render_mode = SettingAttribute()
    render_deflection_gain = SettingAttribute()

    @settings_signature
    def __init__(
        self,
        scenario: Any = None,
        settings: FlexarmSettings | Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        """Build the env; see the class docstring for the arguments.

        Args:
            scenario: The scenario spec (see "Arguments").
            settings: The env's settings, or None for the defaults.
            **kwargs: Fields of :class:`~flexarm_gym.envs.settings.FlexarmSettings`, which
                replace those of ``settings``.

        Raises:
            ValueError: Naming an unknown argument or a bad value, before anything is built.
        """
        self.settings = settings = FlexarmSettings.create(settings, "FlexarmEnv", **kwargs)
        self._scenario_source = _resolve_scenario(scenario, "FlexarmEnv")
        self._scenario_source.validate_for_arm((self.model.l1, self.model.l2))
        # One frame per step: RecordVideo plays an episode in simulated time.
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.control_period}

        self.observation_space = settings.observation_space()
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

        # The compiled engine, run as a batch of one env: the same code as the vector env.
        # The true plant is settings.plant (the nominal model, or it with plant_modes modes)
        # until a reset draws a model error; the engine runs the plant's state, what the env
        # gives a controller or a monitor of it is the nominal model's first nq coordinates.
        self.plant_model = settings.plant
        self._engine = settings.engine_model()
        self._data = EngineData(
            1, settings.plant.n_modes, self.action_repeat, settings.actuator_delay,
            self.model.n_modes,
        )  # fmt: skip
        self._measured_nq = self.model.nq
        self._projected = settings.plant.nq != self.model.nq
        self.task = settings.task(settings.plant)
        # Per-sample measurement model (noise, quantization of the readings): off by default,
        # and then step() takes the path it always took, at no cost.
        self._measuring = self.measurement.measuring
        self._sample_rngs: list[np.random.Generator | None] = [None]
        self._rate_rngs: list[np.random.Generator | None] = [None]
        self._last_reading = np.zeros((1, 3))
        self._last_rate = np.zeros((1, 2))
        self._active = np.ones(1, dtype=np.bool_)
        self._limit = (float(self.torque_limit[0]), float(self.torque_limit[1]))
        self._sample_offsets = np.arange(self.action_repeat + 1)
        # The episode's sensor faults (None without any) and the last step's faulty readings.
        self._sensor_runtime: SensorFaultRuntime | None = None
        self._faulty: FaultyReadings | None = None
        self._noise: np.ndarray | None = None
        self._measured_outputs = np.zeros((1, 5))
        # Scratch of the hot path, allocated once: the task's outputs (copied into the info),
        # the clipped action and the time as the task reads them, and no sensor fault.
        self._task_out = TaskData(1)
        self._action = np.zeros((1, 2))
        self._action_row = self._action[0]
        self._t = self._task_out.t  # (after a copy, evaluate copies it in)
        self._no_sensor_fault = np.zeros(5, dtype=bool)
        self._rows: tuple[np.ndarray, ...] = ()
        # The engine kernel's arguments (engine.kernel_args), built at the first step of an
        # episode: a reset may replace the scenario slots' buffers.
        self._engine_args: tuple[object, ...] | None = None

        # Episode state, set by reset().
        self.scenario: Scenario = Scenario()
        self._scenario_code = scenario_code(self.scenario.name)
        self._outputs = np.zeros((1, 5))
        self._ref = np.zeros((1, 2))
        # The last step's (or reset's) samples: built from the engine's buffers when first
        # read (most steps nobody reads them, or a monitor reads the buffers directly, see
        # sample_batch); the readings are drawn at the step, when measuring.
        self._samples: StepSamples | None = None
        self._have_samples = False
        self._sample_count = 1
        self._first_substep = np.zeros(1, dtype=np.int64)
        self._readings: np.ndarray | None = None
        self._rates: np.ndarray | None = None

    # ------------------------------------------------------------------ properties

    @property
    def control_period(self) -> float:
        """Time an action is held, ``action_repeat * sim_dt`` (s)."""
        return self.action_repeat * self.sim_dt

    @property
    def max_episode_steps(self) -> int:
        """Steps of an episode that ends by truncation: ``ceil(duration / control period)``.

        The last step is shorter when ``duration`` is not a whole number of control periods.
        """
        return max(1, -(-self.settings.max_substeps // self.action_repeat))

    @property
    def spec(self) -> EnvSpec | None:
        """The env's :class:`~gymnasium.envs.registration.EnvSpec` (None unless by ``gym.make``).

        ``gym.make`` sets it with ``max_episode_steps=None`` (Flexarm-v0 registers no step
        limit, see "Episode end"); the env fills in its own :attr:`max_episode_steps`, so that
        wrappers that read the limit from the spec (``TimeAwareObservation``) see the step at
        which this env truncates, whatever its ``duration``, ``sim_dt`` and ``action_repeat``.
        """
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.max_episode_steps)
        if value is not None:
            # What the user passed, as JSON: to_json() writes it, and gym.make of the spec
            # read back makes the same env.
            value = dataclasses.replace(value, kwargs=spec_kwargs(value.kwargs))
        self._spec = value

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return int(self._data.substeps[0]) * self.sim_dt

    @property
    def q(self) -> np.ndarray:
        """True generalized coordinates of the plant, 2 + its modes (a copy)."""
        return self._data.Q[0].copy()

    @property
    def qd(self) -> np.ndarray:
        """True generalized velocities of the plant, 2 + its modes (a copy)."""
        return self._data.V[0].copy()

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at rest on the reference (see the class docstring).

        Args:
            seed: None, or an int >= 0 (a numpy integer too) that seeds the env's generator.
            options: None or a dict: ``scenario`` (this episode's), ``state`` (q then qd).

        Returns:
            The first observation and the info.

        Raises:
            ValueError: For a bad seed or option, before anything changes.
        """
        # Validate everything before changing any state, so a bad option changes nothing.
        source, initial = parse_reset_options(options, self.model.nq, self.plant_model.nq)
        if source is None:
            source = self._scenario_source
        else:
            source.validate_for_arm((self.model.l1, self.model.l2))
        # A numpy integer is a valid seed; gymnasium's np_random takes Python ints only.
        seed = seed_value("reset seed", seed)
        super().reset(seed=seed)
        episode = start_episode(self.settings, source, initial, self.np_random)
        self.scenario = episode.scenario
        self._scenario_code = scenario_code(episode.scenario.name)
        if episode.model_error is not None:
            self.plant_model = episode.plant
            self._engine.set_plant(0, episode.plant)
            self.task = self.settings.task(episode.plant)
        self._sample_rngs[0] = episode.sample_rng
        self._rate_rngs[0] = episode.rate_rng
        sensor_faults = episode.scenario.sensor_faults
        self._sensor_runtime = SensorFaultRuntime(sensor_faults) if sensor_faults else None
        self._faulty = None
        data = self._data
        # The contacts act on the true plant's mode shapes.
        data.write_scenario(0, episode.scenario, self.plant_model)
        self._engine_args = None
        data.start(self._active)
        data.Q[0], data.V[0] = episode.q, episode.qd
        data.fault_active[0] = self.scenario.fault_active(0.0)
        data.contact_active[0] = self.scenario.contact_active(0.0)
        data.samples_q[0, 0], data.samples_qd[0, 0] = data.Q[0], data.V[0]
        self._rows = self._row_views()
        noise = self._read(0, None)
        self._action[:] = 0.0
        obs, _ = self._observe(self._action, noise, 0.0)
        info = self._info(0.0, 0.0, 0.0)
        if episode.model_error is not None:
            info["plant_model_error"] = episode.model_error_info()
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the action for ``action_repeat`` substeps and advance the simulation."""
        # Numbers only: asarray(..., dtype=float) would take ["0.5", "0.5"] (7.5, 5 N m). An
        # array (what agents pass) needs one dtype test; anything else the full check.
        a = action if isinstance(action, np.ndarray) else real_array("action", action, (2,))
        if a.dtype.kind not in "iuf" or a.shape != (2,):
            raise ValueError(f"action must be two real numbers (shape (2,)), got {action!r}")
        a0, a1 = a.tolist()  # Python numbers (one call, not two numpy scalars)
        a0, a1 = float(a0), float(a1)
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {action!r}")
        if not self._have_samples:
            raise gym.error.ResetNeeded("call reset() before step()")
        # Scalar clipping (finite numbers): numpy's clip costs microseconds on a 2-vector, and
        # min(max(...)) two builtin calls each; this is the hot path.
        a0 = -1.0 if a0 < -1.0 else (1.0 if a0 > 1.0 else a0)
        a1 = -1.0 if a1 < -1.0 else (1.0 if a1 > 1.0 else a1)
        # Written through 1-D views of the rows (half the cost of a 2-D index).
        action = self._action_row
        action[0] = a0
        action[1] = a1
        data = self._data
        first = data.substeps.item(0)
        max_substeps = self._engine.max_substeps
        steps = max(1, min(self.action_repeat, max_substeps - first))
        u, limit = self._rows[2], self._limit
        u[0] = a0 * limit[0]
        u[1] = a1 * limit[1]
        args = self._engine_args
        if args is None or args[3] != steps:
            # Kept per episode: only the repeat changes, at an episode's shorter last step.
            args = self._engine_args = engine_kernel_args(self._engine, data, self._active, steps)
        engine_step(self._engine, data, self._active, steps, args)
        terminated = data.terminated.item(0)
        done = data.n_done.item(0)
        noise = self._read(first, u)
        # The time as numpy's int64 * float64 gives it, in Python (the same double).
        time = (first + done) * self.sim_dt
        obs, terms = self._observe(self._action, noise, time)
        if self.max_tracking_error is not None and not terminated:
            terminated = max(abs(float(obs[0])), abs(float(obs[1]))) > self.max_tracking_error
        tracking, effort = terms.tolist()
        reward = tracking + effort
        if terminated:
            reward -= self.termination_penalty
        truncated = (not terminated) and first + done >= max_substeps
        return obs, reward, terminated, truncated, self._info(tracking, effort, time)

    def render(self) -> np.ndarray | None:
        """An RGB frame of the arm (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        from flexarm_gym.envs.render import render_arm

        ref, _ = self.reference(self.time)
        return render_arm(
            self.plant_model,
            self._data.Q[0],
            reference_angles=ref,
            contacts=self.scenario.contact_loads(max(self.time - self.sim_dt, 0.0)),
            faulty_joints=self._data.fault_active[0],
            deflection_gain=self.render_deflection_gain,
            time=self.time,
            duration=self.duration,
        )

    # ------------------------------------------------------------------ internals

    def _row_views(self) -> tuple[np.ndarray, ...]:
        """Views of the rows step() writes and the info copies (1-D: cheaper to index)."""
        data, nq = self._data, self._measured_nq
        # The state as the nominal model's coordinates (the plant's first).
        return (
            data.Q[0, :nq], data.V[0, :nq], data.u_commanded[0], data.u_delivered[0],
            data.tau_ext[0, :nq], data.fault_active[0], data.contact_active[0],
        )  # fmt: skip

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Pickling and deep copies bring views back as arrays of their own: view again.
        self.__dict__.update(state)
        self._action_row = self._action[0]
        self._engine_args = None
        if self._rows:
            self._rows = self._row_views()

    def _read(self, first: int, u_commanded: np.ndarray | None) -> np.ndarray | None:
        """Take the step's sensor samples (the reset's when ``u_commanded`` is None).

        Draws the measurement model's readings now (their draws are the step's), leaves
        :attr:`last_samples` to be built when read, and returns the observation noise.
        """
        data = self._data
        count = 1 if u_commanded is None else data.n_done.item(0) + 1
        self._sample_count = count
        self._first_substep[0] = first
        self._samples = None
        self._have_samples = True
        self._readings = None
        self._rates = None
        if not self._measuring and self._sensor_runtime is None:
            return None
        # The readings are drawn, and the sensor faults applied, now: the step's draws.
        q = data.samples_q[0, :count].copy()
        qd = data.samples_qd[0, :count].copy()
        outputs = sensor_outputs(self._engine.sensor_maps, q[None])
        rates = rate_outputs(self._engine.sensor_maps, qd[None])
        noise = rate_noise = None
        if self._measuring:
            counts = np.array([count])
            previous = u_commanded is not None
            readings, noise = self.measurement.read(
                outputs, counts, [self.np_random], self._sample_rngs,
                self._last_reading if previous else None,
            )  # fmt: skip
            outputs = readings
            rates, rate_noise = self.measurement.read_rates(
                rates, counts, self._rate_rngs, noise, self._last_rate if previous else None
            )
        if self._sensor_runtime is not None:
            self._faulty = apply_sensor_faults(
                self._sensor_runtime, self.task.C[0], first, self.sim_dt, q, qd, outputs[0],
                None if noise is None else noise[0],
                None if u_commanded is None else self._faulty, self.model.n_modes,
                None if rate_noise is None else rate_noise[0],
            )  # fmt: skip
            outputs = self._faulty.readings[None]
            rates = self._faulty.rates[None]
        if self._measuring:
            self._last_reading = outputs[:, -1].copy()
            self._last_rate = rates[:, -1].copy()
        self._readings = outputs
        self._rates = rates
        return noise

    @property
    def last_samples(self) -> StepSamples | None:
        """The sensor samples of the last step (or of the reset), None before any reset.

        Fresh arrays every step (never changed afterwards): see :class:`StepSamples`.
        """
        if self._samples is None and self._have_samples:
            data, count, first = self._data, self._sample_count, int(self._first_substep[0])
            nq = self._measured_nq
            if self._faulty is not None:
                # The measured state through the faulty sensors (fresh arrays of the step).
                q, qd = self._faulty.q[:, :nq].copy(), self._faulty.qd[:, :nq].copy()
            else:
                q = data.samples_q[0, :count, :nq].copy()
                qd = data.samples_qd[0, :count, :nq].copy()
            outputs = self._readings
            if outputs is None:
                # The true outputs (no noise, no sensor fault), of the plant's whole state.
                outputs = sensor_outputs(
                    self._engine.sensor_maps, data.samples_q[0, :count].copy()[None]
                )
            rates = self._rates
            if rates is None:
                # The true rates likewise.
                rates = rate_outputs(
                    self._engine.sensor_maps, data.samples_qd[0, :count].copy()[None]
                )
            u_held = np.empty((count - 1, 2))
            u_held[:] = data.u_commanded[0]
            self._samples = StepSamples(
                first_substep=first,
                time=(first + self._sample_offsets[:count]) * self.sim_dt,
                q=q,
                qd=qd,
                u_commanded=u_held,
                outputs=outputs[0],
                rates=rates[0],
            )
        return self._samples

    def sample_batch(
        self, readings: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
        """The last step's samples as a batch of one, what MonitorCore.update takes.

        The engine's own buffers, not copies (valid until the next step or reset; read, do
        not keep or write; copies of their first nq columns for a plant with more modes than
        the nominal model): samples q and qd (1, S, nq) (the first ``n[0] + 1`` rows are
        the step's; under a sensor fault the measured state, as in :attr:`last_samples`),
        the readings (1, S', 3) (None unless ``readings``), the substeps done
        ``n`` (1,), the substep index of sample 0 (1,) and the torque commanded over the
        step (1, 2). The same numbers as :attr:`last_samples` (after a reset, n is 0).
        """
        data = self._data
        outputs = None
        if readings:
            outputs = self._readings
            if outputs is None:
                outputs = sensor_outputs(
                    self._engine.sensor_maps, data.samples_q[:, : self._sample_count]
                )
        n_done = data.n_done if self._sample_count > 1 else np.zeros(1, dtype=np.int64)
        samples_q, samples_qd = data.samples_q, data.samples_qd
        if self._faulty is not None:
            samples_q, samples_qd = self._faulty.q[None], self._faulty.qd[None]
        if self._projected:
            # A plant with more modes: the nominal model's coordinates, as fresh copies.
            samples_q, samples_qd = project_state(samples_q, samples_qd, self._measured_nq)
        return samples_q, samples_qd, outputs, n_done, self._first_substep, data.u_commanded

    def _observe(
        self, action: np.ndarray, noise: np.ndarray | None, time: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observation (fresh) and reward terms (a view of scratch) at ``time``, the env's.

        The shared, compiled task code on the action (1, 2). ``noise`` (1, 5), from the
        measurement model, replaces the task's own noise draw.
        """
        data = self._data
        Q, V = data.Q, data.V
        if self._faulty is not None:
            # Measured through the faulty sensors; the info keeps the true outputs.
            Q, V = self._faulty.q[-1:], self._faulty.qd[-1:]
        self._t[0] = time
        task = self.task
        # The generator only where the task draws its own noise (the property costs).
        rngs = [self.np_random] if task.noise_std is not None and noise is None else []
        obs, outputs, self._ref, rewards = task.evaluate(
            Q, V, self._t, action, rngs, noise, out=self._task_out
        )
        self._measured_outputs = outputs
        self._noise = noise
        self._outputs = (
            outputs if self._faulty is None else measure(self.task.C[0], data.Q, data.V, None, [])
        )
        return obs[0], rewards[0]

    def _info(self, reward_tracking: float, reward_effort: float, time: float) -> dict[str, Any]:
        # Every step: fresh arrays in every key, copied from views of the rows taken at the
        # reset, and few other numpy calls (each costs ~0.1-0.3 us on these tiny arrays).
        q, qd, u_commanded, u_delivered, tau_ext, fault_active, contact_active = self._rows
        outputs = self._outputs[0]
        measured = self._measured_outputs[0]
        # What the sensors read: the (faulty) measured outputs plus the step's noise.
        readings = measured.copy() if self._noise is None else measured + self._noise[0]
        faulty = self._faulty
        return {
            "time": time,
            "q": q.copy(),
            "qd": qd.copy(),
            "theta_c": outputs[0:2].copy(),
            "theta_c_ref": self._ref[0].copy(),
            "y_tip": outputs.item(4),
            "u_commanded": u_commanded.copy(),
            "u_delivered": u_delivered.copy(),
            "tau_ext": tau_ext.copy(),
            "fault_active": fault_active.copy(),
            "contact_active": contact_active.copy(),
            "reward_tracking": reward_tracking,
            "reward_effort": reward_effort,
            "scenario": self._scenario_code,
            # The info's sensor readings (faulty and true) and active sensor faults.
            "sensor_readings": readings,
            "sensor_readings_true": outputs.copy(),
            "sensor_fault_active": (
                self._no_sensor_fault.copy() if faulty is None else faulty.active.copy()
            ),
        }


# The argument list of the docstring, from the settings' field declarations (one source).
FlexarmEnv.__doc__ = FlexarmEnv.__doc__.replace("{settings}", settings_doc(FlexarmSettings, 4))


@dataclass(frozen=True)
class EpisodeStart:
    """What a reset draws for one env: scenario, initial state, plant, reading generator."""

    scenario: Scenario
    q: np.ndarray
    qd: np.ndarray
    model_error: dict[str, np.ndarray] | None
    plant: FlexarmModel
    sample_rng: np.random.Generator | None
    rate_rng: np.random.Generator | None = None

    def model_error_info(self) -> dict[str, Any]:
        """The reset info's ``plant_model_error``: plain floats and lists (for logs)."""
        return {name: eps.tolist() for name, eps in self.model_error.items()}


def project_state(q: np.ndarray, qd: np.ndarray, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """The nominal model's coordinates of plant states (..., plant nq): the first ``nq``.

    The projection of both envs for a plant with more modes than the nominal model
    (``plant_modes``): its first modes are the model's (the same mode shapes,
    :meth:`~flexarm_gym.dynamics.model.FlexarmModel.with_modes`), so the first 2 + n
    coordinates are the model's own; the higher modes are left out. Fresh C-contiguous
    arrays (what the monitor's kernels take).
    """
    return np.ascontiguousarray(q[..., :nq]), np.ascontiguousarray(qd[..., :nq])


def start_episode(
    settings: FlexarmSettings,
    source: Scenario | ScenarioDistribution,
    initial: np.ndarray | None,
    rng: np.random.Generator,
) -> EpisodeStart:
    """Draw an env's episode start from its generator, as both envs do at a reset.

    The draws in the order the env always made them (scenario, initial offset), and the
    model error last, so that a seed gives the same episode start with and without it; the
    readings inside a step come from a child generator spawned last: spawning draws nothing
    from ``rng``, so its sequence (observation noise, scenarios, initial states) is that of
    an env without per-sample noise.
    """
    model = settings.plant  # the true plant, before any model error
    scenario = source.sample(rng) if isinstance(source, ScenarioDistribution) else source
    scenario.validate_for_arm((model.l1, model.l2))
    nq = model.nq
    if initial is not None:
        # The plant's state, or the nominal model's (the plant's higher modes at rest).
        given = len(initial) // 2
        q, qd = np.zeros(nq), np.zeros(nq)
        q[:given], qd[:given] = initial[:given], initial[given:]
    else:
        # At rest and undeflected on the reference: theta = theta_c when delta = 0.
        ref, _ = settings.reference(0.0)
        q, qd = np.zeros(nq), np.zeros(nq)
        q[:2] = ref
        if settings.initial_state_noise > 0:
            q[:2] += rng.normal(0.0, settings.initial_state_noise, 2)
    measurement = settings.measurement
    errors = measurement.draw_model_error(model, rng)
    plant = model if errors is None else measurement.plant(model, errors)
    sample_rng = spawn(rng) if measurement.measuring else None
    # The rate readings' noise: a child of the readings' child, so that neither the env's
    # generator nor the readings' draws move.
    rate_rng = spawn(sample_rng) if sample_rng is not None and measurement.rate_std.any() else None
    return EpisodeStart(scenario, q, qd, errors, plant, sample_rng, rate_rng)
