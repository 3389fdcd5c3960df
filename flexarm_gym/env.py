"""The Flexarm-v0 Gymnasium environment: tracking with a flexible forearm under faults."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from flexarm_gym.engine import ScenarioSlots, advance
from flexarm_gym.kernels import pack_model
from flexarm_gym.model import FlexarmModel
from flexarm_gym.reference import make_reference
from flexarm_gym.scenario import Scenario, ScenarioDistribution, paper_case
from flexarm_gym.task import (
    OBSERVATION_BOUND,
    OBSERVATION_MODES,
    Task,
)
from flexarm_gym.validation import nonnegative_number, positive_number, relative_std_spec

#: Torque limits of the motors (N m). Above what the paper's PD asks in the paper's four
#: scenarios (about 11 N m on joint 1 after the 90 % fault of case 1, see the README).
DEFAULT_TORQUE_LIMIT = (15.0, 10.0)

#: Bounds whose crossing ends an episode as terminated (the state has diverged).
MAX_JOINT_RATE = 50.0  # rad/s, |theta_dot_i|
MAX_TIP_DEFLECTION = 1.0  # |y_tip| (rad): far outside the small-deflection model's validity
MAX_JOINT_ANGLE = 100.0  # rad, |theta_i|: the arm has spun away

#: The lumped constants of :class:`FlexarmModel` that ``model_error`` perturbs (the lengths
#: l1, l2 are geometry the contacts and the drawing rely on, and stay nominal).
MODEL_ERROR_PARAMETERS = ("J1t", "J2t", "h3", "h", "omega", "zeta", "phi0p", "phil")

#: Largest relative std of ``model_error``: with the draws clipped to +-3 std, every factor
#: 1 + eps stays positive, so no constant changes sign (omega, J1t, J2t must stay > 0).
MAX_MODEL_ERROR = 1.0 / 3.0


@dataclass(frozen=True)
class StepSamples:
    """Sensor samples of the last step, one per physics substep boundary.

    ``time`` has k + 1 entries for a step of k substeps: the first sample is the state at the
    start of the step (the last sample of the previous step), the last the state at its end.

    Attributes:
        first_substep: Index of the physics substep at sample 0 (its time is
            ``first_substep * sim_dt``).
        time: Sample times (s), (k+1,).
        q: Measured generalized coordinates, (k+1, 2+n).
        qd: Measured generalized velocities, (k+1, 2+n).
        u_commanded: Commanded motor torque held over each substep (N m), (k, 2).
        outputs: What the Flexarm's sensors read at each sample: theta_c1, theta_c2 (motor
            encoders, rad) and y_tip (tip sensor, rad), (k+1, 3), for observers. With the
            env's ``sensor_noise`` and ``quantization`` these are the noisy, quantized
            readings (one reading per sample time: sample 0 repeats the previous step's last
            reading); ``q`` and ``qd`` stay the true state of the plant.
    """

    first_substep: int
    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    u_commanded: np.ndarray
    outputs: np.ndarray


def parse_reset_options(
    options: dict[str, Any], nq: int
) -> tuple[Scenario | ScenarioDistribution | None, np.ndarray | None]:
    """The validated reset options: a scenario source (or None) and an initial state (or None).

    Known options: ``scenario`` (any scenario spec) and ``state`` (q then qd, 2 nq numbers).
    """
    unknown = set(options) - {"scenario", "state"}
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; known: scenario, state")
    source = _resolve_scenario(options["scenario"], "reset") if "scenario" in options else None
    initial = None
    if "state" in options:
        initial = np.asarray(options["state"], dtype=float)
        if initial.shape != (2 * nq,) or not np.all(np.isfinite(initial)):
            raise ValueError(
                f"reset option 'state' must be {2 * nq} finite numbers (q then qd), "
                f"got {options['state']!r}"
            )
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
        if spec.startswith("paper_case_") and spec[len("paper_case_") :].isdigit():
            return paper_case(int(spec[len("paper_case_") :]))
        if spec.lstrip().startswith("{"):
            try:
                d = json.loads(spec)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{where}: scenario is not valid JSON ({exc}): {spec!r}") from exc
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
    observation is the true state, free of noise and quantization, whatever those options say.

    A PD on the clamped angles acts from entries 0-3 alone: ``u = Kp e + Kd e_dot``.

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
    terms, and ``scenario`` (its name). ``theta_c`` and ``y_tip`` are the true (noise-free)
    outputs of the plant. The sensor samples of the last step are in :attr:`last_samples`
    (for monitors and observers that run at the sensor rate), with the readings of the
    measurement model in ``last_samples.outputs``.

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
    * ``model``: a FlexarmModel (default: the published Flexarm, 2 modes): the nominal
      model, :attr:`model`, which a :class:`flexarm_gym.wrappers.ResidualMonitor` uses by default.
    * ``model_error``: None (the plant is ``model``), a float (the relative std of every
      lumped constant of :data:`MODEL_ERROR_PARAMETERS`) or a dict ``{name: relative std}``
      over those names, each std in [0, 1/3). At every reset each perturbed constant (each
      entry of a per-mode vector independently) is multiplied by 1 + eps, eps ~ N(0, std)
      clipped to +-3 std, drawn from the env's generator after the scenario and the initial
      state (so a seed gives the same scenario and start with or without model error). The
      result, :attr:`plant_model`, is the true plant: the physics, the contact mode shapes
      and the sensor readings follow it, while :attr:`model` stays nominal, so the residual
      of a nominal-model monitor sees the model error. Large errors on ``h`` can make the
      plant's mass matrix indefinite (the episode then diverges and terminates).
    * ``reference``: a reference object, a dict ``{"kind": "sinusoid", ...}``, or None for the
      paper's trajectory (21).
    * ``sim_dt``, ``action_repeat``, ``duration``: timing, see above.
    * ``torque_limit``: (2,) N m.
    * ``observation_mode``, ``sensor_noise``: ``sensor_noise`` is None or a dict with keys
      ``theta_c`` (rad), ``theta_c_rate`` (rad/s), ``y_tip`` (rad): standard deviations of
      white Gaussian noise. The ``theta_c`` and ``y_tip`` noise is on every sensor reading of
      ``last_samples.outputs`` (in both observation modes), one independent draw per sample
      time; ``theta_c_rate`` noise is on the observation's rate entries (``"outputs"`` mode).
      All noise comes from the env's generator, so ``reset(seed=...)`` reproduces it: in
      ``"outputs"`` mode the observation's draw of 5 normals per step is unchanged, and the
      last reading of the step takes its theta_c and y_tip noise from it; the other readings
      (all of them in ``"full_state"`` mode) come from a child generator spawned from the
      env's at every reset, which draws nothing from it (the env's own sequence of draws,
      hence its scenarios and initial states, is the same as without the option).
    * ``quantization``: None or a dict with keys ``theta_c`` (encoder resolution, rad, e.g.
      ``2 * pi / 2**16``) and ``y_tip`` (tip sensor resolution, rad): every reading is rounded
      to the nearest multiple of its resolution, after the noise (0: no rounding).
    * ``tracking_weight``, ``effort_weight``, ``termination_penalty``: reward.
    * ``initial_state_noise``: std of a random initial offset of the joint angles (rad).
    * ``max_tracking_error``: None, or a clamped-angle error (rad) that ends the episode.

    Bad arguments raise ValueError naming the value (unknown keys, negative or non-finite
    numbers) before the env is built.
    * ``render_mode``: ``"rgb_array"`` draws the arm with its deflected forearm, active
      contacts and faulty joints; ``render_deflection_gain`` magnifies the deflection drawn.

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
      objects; a ``model`` argument does not: Gymnasium's ``to_json`` cannot write the
      mode-shape arrays a FlexarmModel holds). Episodes are unchanged.
    """

    #: ``render_fps`` of the default timing; each instance sets its own, 1 / control period.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 500.0}
    _spec: EnvSpec | None = None

    def __init__(
        self,
        scenario: Any = None,
        model: FlexarmModel | None = None,
        reference: Any = None,
        sim_dt: float = 0.001,
        action_repeat: int = 2,
        duration: float = 30.0,
        torque_limit: tuple[float, float] = DEFAULT_TORQUE_LIMIT,
        observation_mode: str = "full_state",
        sensor_noise: dict[str, float] | None = None,
        quantization: dict[str, float] | None = None,
        model_error: float | dict[str, float] | None = None,
        tracking_weight: float = 1.0,
        effort_weight: float = 0.01,
        termination_penalty: float = 100.0,
        initial_state_noise: float = 0.0,
        max_tracking_error: float | None = None,
        render_mode: str | None = None,
        render_deflection_gain: float = 3.0,
    ) -> None:
        self.model = FlexarmModel() if model is None else model
        if not isinstance(self.model, FlexarmModel):
            raise ValueError(f"model must be a FlexarmModel, got {type(self.model).__name__}")
        self.reference = make_reference(reference)
        self._scenario_source = _resolve_scenario(scenario, "FlexarmEnv")
        if isinstance(self._scenario_source, Scenario):
            self._scenario_source.validate_for_arm((self.model.l1, self.model.l2))
        self.sim_dt = positive_number("sim_dt", sim_dt)
        if isinstance(action_repeat, bool) or not isinstance(action_repeat, int | np.integer):
            raise ValueError(f"action_repeat must be a positive integer, got {action_repeat!r}")
        if action_repeat < 1:
            raise ValueError(f"action_repeat must be a positive integer, got {action_repeat!r}")
        self.action_repeat = int(action_repeat)
        self.duration = positive_number("duration", duration)
        # Episode length in substeps, rounded so that 30 s / 1 ms is exactly 30000.
        self._max_substeps = int(round(self.duration / self.sim_dt))
        # One frame per step: RecordVideo plays an episode in simulated time.
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / self.control_period}
        limit = np.asarray(torque_limit, dtype=float)
        if limit.shape != (2,) or not np.all(np.isfinite(limit)) or np.any(limit <= 0):
            raise ValueError(f"torque_limit must be two positive numbers, got {torque_limit!r}")
        self.torque_limit = limit
        if observation_mode not in OBSERVATION_MODES:
            raise ValueError(
                f"observation_mode must be one of {OBSERVATION_MODES}, got {observation_mode!r}"
            )
        self.observation_mode = observation_mode
        self.sensor_noise = _noise_spec(sensor_noise)
        self.quantization = _quantization_spec(quantization)
        self.model_error = _model_error_spec(model_error)
        self.tracking_weight = nonnegative_number("tracking_weight", tracking_weight)
        self.effort_weight = nonnegative_number("effort_weight", effort_weight)
        self.termination_penalty = nonnegative_number("termination_penalty", termination_penalty)
        self.initial_state_noise = nonnegative_number("initial_state_noise", initial_state_noise)
        self.max_tracking_error = (
            None
            if max_tracking_error is None
            else positive_number("max_tracking_error", max_tracking_error)
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.render_deflection_gain = positive_number(
            "render_deflection_gain", render_deflection_gain
        )

        n = self.model.n_modes
        obs_size = 8 + 2 * n if observation_mode == "full_state" else 9
        self.observation_space = spaces.Box(
            -OBSERVATION_BOUND, OBSERVATION_BOUND, (obs_size,), np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

        # The true plant: the nominal model until a reset draws a model error.
        self.plant_model = self.model
        self._use_plant(self.model)
        # Per-sample measurement model (noise, quantization of the readings): off by default,
        # and then step() takes the path it always took, at no cost.
        self._measuring = self.sensor_noise is not None or self.quantization is not None
        self._sample_std = (
            np.zeros(3) if self.sensor_noise is None else self.sensor_noise[[0, 1, 4]].copy()
        )
        self._resolution = (
            None if self.quantization is None else self.quantization[[0, 0, 1]].copy()
        )
        self._sample_rng: np.random.Generator | None = None
        self._last_reading = np.zeros(3)
        self._bounds = np.array([MAX_JOINT_RATE, MAX_JOINT_ANGLE, MAX_TIP_DEFLECTION])
        nq = self.model.nq
        self._slots = ScenarioSlots.empty(1, self.model.n_modes, 0, 0)
        self._active = np.ones(1, dtype=np.bool_)
        self._substeps = np.zeros(1, dtype=np.int64)
        self._Q = np.zeros((1, nq))
        self._V = np.zeros((1, nq))
        self._n_done = np.zeros(1, dtype=np.int64)
        self._u_del = np.zeros((1, 2))
        self._fault_flags = np.zeros((1, 2), dtype=np.bool_)
        self._contact_flags = np.zeros((1, 2), dtype=np.bool_)
        self._tau = np.zeros((1, nq))
        self._terminated = np.zeros(1, dtype=np.bool_)
        self._U = np.zeros((1, 2))
        self._saved = np.zeros((1, 2, nq))
        self._force = np.zeros((1, 0, 2))
        self._sample_offsets = np.arange(self.action_repeat + 1)

        # Episode state, set by reset().
        self.scenario: Scenario = Scenario()
        self._u_commanded = np.zeros(2)
        self._outputs = np.zeros((1, 5))
        self._ref = np.zeros((1, 2))
        self.last_samples: StepSamples | None = None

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
        return max(1, -(-self._max_substeps // self.action_repeat))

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
        self._spec = value

    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return int(self._substeps[0]) * self.sim_dt

    @property
    def q(self) -> np.ndarray:
        """True generalized coordinates (a copy)."""
        return self._Q[0].copy()

    @property
    def qd(self) -> np.ndarray:
        """True generalized velocities (a copy)."""
        return self._V[0].copy()

    # ------------------------------------------------------------------ gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at rest on the reference (see the class docstring)."""
        options = {} if options is None else dict(options)
        # Validate everything before changing any state, so a bad option changes nothing.
        source, initial = parse_reset_options(options, self.model.nq)
        source = self._scenario_source if source is None else source
        super().reset(seed=seed)
        if isinstance(source, ScenarioDistribution):
            scenario = source.sample(self.np_random)
        else:
            scenario = source
        scenario.validate_for_arm((self.model.l1, self.model.l2))
        # Draws in the order the env always made them (scenario, initial offset), and the
        # model error last, so that a seed gives the same episode start with and without it.
        start_noise = None
        if self.initial_state_noise > 0 and initial is None:
            start_noise = self.np_random.normal(0.0, self.initial_state_noise, 2)
        plant_error = None
        if self.model_error is not None:
            plant_error = self._draw_model_error()
            self.plant_model = dataclasses.replace(
                self.model,
                **{
                    name: _scaled(getattr(self.model, name), eps)
                    for name, eps in plant_error.items()
                },
            )
            self._use_plant(self.plant_model)
        if self._measuring:
            # Readings inside a step come from a child generator: spawning draws nothing from
            # the env's generator, so its sequence (observation noise, scenarios, initial
            # states) is that of an env without per-sample noise, as the vector env's.
            self._sample_rng = _spawn(self.np_random)

        self.scenario = scenario
        # The contacts act on the true plant's mode shapes.
        self._slots.write(0, scenario, self.plant_model)
        self._force = np.zeros((1, self._slots.contact_int.shape[1], 2))
        self._substeps[0] = 0
        nq = self.model.nq
        if initial is not None:
            self._Q[0], self._V[0] = initial[:nq], initial[nq:]
        else:
            ref, _ = self.reference(0.0)
            self._Q[0] = 0.0
            self._V[0] = 0.0
            # At rest and undeflected on the reference: theta = theta_c when delta = 0.
            self._Q[0, :2] = ref
            if start_noise is not None:
                self._Q[0, :2] += start_noise
        self._u_commanded = np.zeros(2)
        self._u_del[:] = 0.0
        self._tau[:] = 0.0
        self._fault_flags[0] = self.scenario.fault_active(0.0)
        self._contact_flags[0] = self.scenario.contact_active(0.0)
        outputs = self._sensor_outputs(self._Q)
        noise = None
        if self._measuring:
            outputs, noise = self._read_sensors(outputs, first_is_previous=False)
        self.last_samples = StepSamples(
            first_substep=0,
            time=np.zeros(1),
            q=self._Q.copy(),
            qd=self._V.copy(),
            u_commanded=np.zeros((0, 2)),
            outputs=outputs,
        )
        obs, _ = self._observe(np.zeros((1, 2)), noise)
        info = self._info(0.0, 0.0)
        if plant_error is not None:
            # Plain floats and lists: the info may be logged or serialized.
            info["plant_model_error"] = {name: eps.tolist() for name, eps in plant_error.items()}
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the action for ``action_repeat`` substeps and advance the simulation."""
        a = np.asarray(action, dtype=float)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {a.shape}: {action!r}")
        a0, a1 = float(a[0]), float(a[1])
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {action!r}")
        if self.last_samples is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        # Scalar clipping: numpy's clip costs microseconds on a 2-vector (this is the hot path).
        a = np.array([min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)])
        u_commanded = a * self.torque_limit
        first = int(self._substeps[0])
        steps = max(1, min(self.action_repeat, self._max_substeps - first))
        nq = self.model.nq
        # Fresh sample arrays every step: last_samples must not change under its reader.
        samples_q = np.empty((1, steps + 1, nq))
        samples_qd = np.empty((1, steps + 1, nq))
        advance(
            *self._kernel_model.args, self._tip_output, self.torque_limit, self._bounds,
            self.sim_dt, steps, self._active, self._substeps, self._Q, self._V,
            u_commanded[None], *self._slots.arrays(), samples_q, samples_qd, self._n_done,
            self._u_del, self._fault_flags, self._contact_flags, self._tau, self._terminated,
            self._U, self._force, self._saved,
        )  # fmt: skip
        terminated = bool(self._terminated[0])
        done = int(self._n_done[0])
        self._u_commanded = u_commanded
        if done != steps:
            samples_q, samples_qd = samples_q[:, : done + 1], samples_qd[:, : done + 1]
        u_held = np.empty((done, 2))
        u_held[:] = u_commanded
        outputs = self._sensor_outputs(samples_q[0])
        noise = None
        if self._measuring:
            outputs, noise = self._read_sensors(outputs, first_is_previous=True)
        self.last_samples = StepSamples(
            first_substep=first,
            time=(first + self._sample_offsets[: done + 1]) * self.sim_dt,
            q=samples_q[0],
            qd=samples_qd[0],
            u_commanded=u_held,
            outputs=outputs,
        )
        obs, terms = self._observe(a[None], noise)
        if self.max_tracking_error is not None and not terminated:
            terminated = max(abs(float(obs[0])), abs(float(obs[1]))) > self.max_tracking_error
        tracking, effort = float(terms[0]), float(terms[1])
        reward = tracking + effort
        if terminated:
            reward -= self.termination_penalty
        truncated = (not terminated) and int(self._substeps[0]) >= self._max_substeps
        info = self._info(tracking, effort)
        return obs, reward, terminated, bool(truncated), info

    def render(self) -> np.ndarray | None:
        """An RGB frame of the arm (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        from flexarm_gym.render import render_arm

        ref, _ = self.reference(self.time)
        return render_arm(
            self.plant_model,
            self._Q[0],
            reference_angles=ref,
            contacts=self.scenario.contact_loads(max(self.time - self.sim_dt, 0.0)),
            faulty_joints=self._fault_flags[0],
            deflection_gain=self.render_deflection_gain,
            time=self.time,
            duration=self.duration,
        )

    # ------------------------------------------------------------------ internals

    def _use_plant(self, plant: FlexarmModel) -> None:
        """Pack the engine, the task's output map and the sensor map from the true plant."""
        # The compiled engine, run as a batch of one env: the same code as the vector env.
        self._kernel_model = pack_model(plant)
        self.task = Task(
            plant,
            self.reference,
            self.observation_mode,
            self.sensor_noise,
            self.tracking_weight,
            self.effort_weight,
        )
        self._tip_output = np.ascontiguousarray(
            np.array(plant.phil) / plant.l2 - np.array(plant.phi0p)
        )
        # Rows theta_c1, theta_c2, y_tip of the output map, on q only (eqs. (7), (8)).
        self._sensor_map = np.ascontiguousarray(self.task.C[[0, 1, 4], : plant.nq])

    def _draw_model_error(self) -> dict[str, np.ndarray]:
        """Relative errors eps of every lumped constant (0-d or (n,) arrays; 0: nominal)."""
        errors = {}
        for name in MODEL_ERROR_PARAMETERS:
            shape = np.shape(getattr(self.model, name))
            std = self.model_error.get(name, 0.0)
            if std > 0:
                # In the fixed order of MODEL_ERROR_PARAMETERS: a seed gives the same plant.
                eps = np.clip(self.np_random.normal(0.0, std, shape), -3 * std, 3 * std)
            else:
                eps = np.zeros(shape)  # no draw: adding a zero std changes no other draw
            errors[name] = eps
        return errors

    def _sensor_outputs(self, q: np.ndarray) -> np.ndarray:
        """Noise-free sensor outputs (theta_c1, theta_c2, y_tip) of samples q (k, nq)."""
        return q @ self._sensor_map.T

    def _read_sensors(
        self, outputs: np.ndarray, first_is_previous: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The readings of noise-free outputs (k+1, 3), and the observation's noise (1, 5).

        Sample 0 of a step is the previous step's last sample: it keeps that reading
        (``first_is_previous``), so an observer sees one reading per sample time. In
        ``"outputs"`` mode the last reading takes its noise from the observation's draw of 5
        normals (the draw :class:`Task` makes without per-sample noise), and the observation's
        theta_c and y_tip noise is made what turns the true outputs into that reading; the
        noise is None in ``"full_state"`` mode (the observation stays noise-free).
        """
        readings = outputs.copy()
        start = 1 if first_is_previous else 0
        if first_is_previous:
            readings[0] = self._last_reading
        draw = None
        if self.observation_mode == "outputs":
            draw = np.zeros((1, 5))
            if self.sensor_noise is not None:
                draw[0] = self.np_random.normal(0.0, 1.0, 5) * self.sensor_noise
        fresh = len(readings) - start
        if fresh > 0:
            # The last reading takes the observation's draw; the others the child generator's.
            from_child = fresh - 1 if draw is not None else fresh
            if self.sensor_noise is not None and from_child > 0:
                readings[start : start + from_child] += (
                    self._sample_rng.normal(0.0, 1.0, (from_child, 3)) * self._sample_std
                )
            if draw is not None:
                readings[-1] += draw[0, [0, 1, 4]]
            if self._resolution is not None:
                readings[start:] = _quantize(readings[start:], self._resolution)
        self._last_reading = readings[-1].copy()
        if draw is not None and (self._resolution is not None or fresh == 0):
            # The observation reads exactly the last reading: with rounding (or no new sample
            # in the step) that is not the drawn noise, so use what turns truth into reading.
            draw[0, [0, 1, 4]] = readings[-1] - outputs[-1]
        return readings, draw

    def _observe(
        self, action: np.ndarray, noise: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Observation and reward terms now (the shared, compiled task code).

        ``noise`` (1, 5), from :meth:`_read_sensors`, replaces the task's own noise draw.
        """
        obs, self._outputs, self._ref, rewards = self.task.evaluate(
            self._Q, self._V, self._substeps * self.sim_dt, action, [self.np_random], noise
        )
        return obs[0], rewards[0]

    def _info(self, reward_tracking: float, reward_effort: float) -> dict[str, Any]:
        return {
            "time": self.time,
            "q": self._Q[0].copy(),
            "qd": self._V[0].copy(),
            "theta_c": self._outputs[0, 0:2].copy(),
            "theta_c_ref": self._ref[0].copy(),
            "y_tip": float(self._outputs[0, 4]),
            "u_commanded": self._u_commanded.copy(),
            "u_delivered": self._u_del[0].copy(),
            "tau_ext": self._tau[0].copy(),
            "fault_active": self._fault_flags[0].copy(),
            "contact_active": self._contact_flags[0].copy(),
            "reward_tracking": reward_tracking,
            "reward_effort": reward_effort,
            "scenario": self.scenario.name,
        }


def _scaled(nominal: float | tuple[float, ...], eps: np.ndarray) -> float | tuple[float, ...]:
    """A lumped constant times 1 + eps, in the form FlexarmModel stores it."""
    value = np.asarray(nominal, dtype=float) * (1.0 + eps)
    return float(value) if value.ndim == 0 else tuple(float(x) for x in value)


def _spawn(rng: np.random.Generator) -> np.random.Generator:
    """An independent child generator of ``rng`` that draws nothing from it."""
    try:
        return rng.spawn(1)[0]
    except TypeError:
        # A generator made without a SeedSequence cannot spawn; a jumped copy of its bit
        # generator is as independent, and jumped() leaves rng's state alone too.
        return np.random.Generator(rng.bit_generator.jumped())


def _quantize(readings: np.ndarray, resolution: np.ndarray) -> np.ndarray:
    """Readings rounded to the nearest multiple of their resolution (0: not rounded)."""
    step = np.where(resolution > 0, resolution, 1.0)
    return np.where(resolution > 0, np.round(readings / step) * step, readings)


def _quantization_spec(spec: dict[str, float] | None) -> np.ndarray | None:
    """Resolutions (theta_c, y_tip) of the sensors, or None."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ValueError(f"quantization must be None or a dict, got {spec!r}")
    unknown = set(spec) - {"theta_c", "y_tip"}
    if unknown:
        raise ValueError(f"unknown quantization keys {sorted(unknown)}; known: theta_c, y_tip")
    return np.array(
        [nonnegative_number(f"quantization[{key!r}]", spec.get(key, 0.0)) for key in
         ("theta_c", "y_tip")]
    )  # fmt: skip


def _model_error_spec(spec: float | dict[str, float] | None) -> dict[str, float] | None:
    """Relative std per lumped constant (every name of MODEL_ERROR_PARAMETERS), or None."""
    return relative_std_spec(
        "model_error", spec, MODEL_ERROR_PARAMETERS, MAX_MODEL_ERROR,
        "a relative std; +-3 std must keep every factor 1 + eps positive",
    )  # fmt: skip


def _noise_spec(spec: dict[str, float] | None) -> np.ndarray | None:
    """Per-measurement noise std in the order (theta_c1, theta_c2, rate1, rate2, y_tip)."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        raise ValueError(f"sensor_noise must be None or a dict, got {spec!r}")
    unknown = set(spec) - {"theta_c", "theta_c_rate", "y_tip"}
    if unknown:
        raise ValueError(
            f"unknown sensor_noise keys {sorted(unknown)}; known: theta_c, theta_c_rate, y_tip"
        )
    std = np.zeros(5)
    for key, sl in (("theta_c", slice(0, 2)), ("theta_c_rate", slice(2, 4)), ("y_tip", 4)):
        if key in spec:
            std[sl] = nonnegative_number(f"sensor_noise[{key!r}]", spec[key])
    return std
