"""The settings of a Flexarm env: one frozen dataclass, the single source of its arguments.

Each field of :class:`FlexarmSettings` declares an argument once: its default, its entry in
the env's docstring (:func:`flexarm_gym.validation.settings_doc`) and its check (through
:mod:`flexarm_gym.validation`). :class:`~flexarm_gym.envs.flexarm_env.FlexarmEnv` and
:class:`~flexarm_gym.envs.vector_env.FlexarmVectorEnv` take the same settings object (or its
fields as keyword arguments) and read their attributes from it, as Gymnasium's phys2d envs
read theirs from a params dataclass.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from flexarm_gym.dynamics.kernels import plant_tail
from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.dynamics.plant_realism import (
    DEFAULT_SMOOTHING_VELOCITY,
    DEFAULT_STRIBECK_VELOCITY,
    MAX_ACTUATOR_DELAY,
    JointFriction,
    actuator_delay,
    check_friction_step,
    lag_coefficient,
)
from flexarm_gym.sim.engine import MAX_JOINT_ANGLE, EngineModel
from flexarm_gym.sim.measurement import MeasurementModel
from flexarm_gym.sim.task import OBSERVATION_BOUND, Task
from flexarm_gym.sim.trajectories import make_reference
from flexarm_gym.validation import (
    MAX_ACTION_REPEAT,
    bounded_array,
    check_fields,
    choice,
    control_timing,
    in_range,
    int_range,
    known_arguments,
    optional,
    plant_with_modes,
    positive_int,
    positive_number,
    setting,
    value_object,
)

__all__ = [
    "DEFAULT_TORQUE_LIMIT",
    "MAX_RENDER_GAIN",
    "MAX_REWARD_WEIGHT",
    "MAX_TORQUE",
    "RENDER_MODES",
    "FlexarmSettings",
    "RenderModes",
    "SettingAttribute",
    "settings_signature",
]

#: Torque limits of the motors (N m). Above what the paper's PD asks in the paper's four
#: scenarios (about 11 N m on joint 1 after the 90 % fault of case 1, see the README).
DEFAULT_TORQUE_LIMIT = (15.0, 10.0)

#: Largest torque limit (N m). A direct-drive motor of an arm this size gives tens of N m;
#: 1e6 N m on the published arm (J1t = 0.447 kg m^2) reaches the 50 rad/s rate bound within
#: 25 us, so the engine still ends such an episode (terminated) with finite numbers, where
#: 1e308 N m overflows the state to inf and NaN within one substep.
MAX_TORQUE = 1e6

#: Largest reward weight or termination penalty. A step's reward terms are at most
#: |e|^2 <= 2 (2 * 100 rad)^2 (the angle bound ends the episode) and |a|^2 <= 2: with weights
#: up to 1e30 every reward stays finite, and within float32 (SB3's buffers hold float32).
MAX_REWARD_WEIGHT = 1e30

#: Largest ``render_deflection_gain``: 1000 draws a 1 mm tip deflection 1 m long already.
MAX_RENDER_GAIN = 1000.0


class RenderModes(list):
    """The env's ``metadata["render_modes"]``: a list that refuses a non-string mode.

    ``gym.make`` reads this list before it calls the env (``render_mode not in
    render_modes``, then ``render_mode.endswith("_list")``, an AttributeError for
    ``render_mode=5``); the membership test is the first thing it does with the mode, so the
    ValueError naming the value is raised here, before gymnasium uses it. Strings behave as
    in a plain list (``"human"`` and ``"rgb_array_list"`` still get gymnasium's wrappers).
    """

    def __contains__(self, mode: object) -> bool:
        if mode is not None and not isinstance(mode, str):
            raise ValueError(
                f"render_mode must be None or one of {list(self)!r}, got {mode!r} "
                f"({type(mode).__name__})"
            )
        return super().__contains__(mode)


#: The render modes of both envs.
RENDER_MODES = RenderModes(["rgb_array"])


def _model(name: str, value: Any) -> FlexarmModel:
    return value_object(name, value, FlexarmModel, FlexarmModel)


def _reference(name: str, value: Any) -> Any:
    return make_reference(value)


def _torque_limit(name: str, value: Any) -> np.ndarray:
    return bounded_array(name, value, (2,), 0.0, MAX_TORQUE, "MAX_TORQUE, N m")


def _joint_friction(name: str, value: Any) -> dict[str, tuple[float, float]] | None:
    friction = JointFriction.from_spec(name, value)
    return None if friction is None else friction.to_spec()


def _bandwidth(name: str, value: Any) -> tuple[float, float]:
    lag_coefficient(name, value, 1.0)  # checks one or two positive numbers
    return tuple(float(x) for x in np.broadcast_to(np.asarray(value, dtype=float), (2,)))


def _render_mode(name: str, value: Any) -> str | None:
    return choice(name, value, (None, *RENDER_MODES))


_WEIGHT = in_range(0.0, MAX_REWARD_WEIGHT)


@dataclass(frozen=True)
class FlexarmSettings:
    """The arguments of a Flexarm env (all but the scenario), checked at construction.

    The one source of both envs' arguments: ``FlexarmEnv(settings=...)``,
    ``FlexarmEnv(**fields)`` and ``gym.make("Flexarm-v0", **fields)`` build the same env
    (the same bad argument gets the same ValueError from ``gym.make`` and ``gym.make_vec``).
    Frozen: :func:`dataclasses.replace` makes a changed copy, checked again. Every field is
    also an attribute of the env (``env.sim_dt``); ``sensor_noise``, ``quantization`` and
    ``model_error`` are read there in the checked form of :attr:`measurement`.

    Raises:
        ValueError: Naming the bad argument and its value, before anything is built.
    """

    model: FlexarmModel | Mapping[str, Any] | None = setting(
        None,
        "a FlexarmModel, or its ``to_dict()`` form (what a spec stores); None for the "
        "published Flexarm, 2 modes: the nominal model, :attr:`model`, which a "
        ":class:`flexarm_gym.wrappers.ResidualMonitor` uses by default.",
        _model,
    )
    reference: Any = setting(
        None,
        'a reference object, a dict ``{"kind": "sinusoid", ...}``, or None for the paper\'s '
        "trajectory (21).",
        _reference,
    )
    sim_dt: float = setting(
        0.001,
        "the physics substep and sensor period (s); at most 1 / omega of the arm's fastest "
        "mode (RK4).",
        positive_number,
    )
    action_repeat: int = setting(
        2,
        f"substeps an action is held, in [1, {MAX_ACTION_REPEAT}]: the control period is "
        "``action_repeat * sim_dt``.",
        int_range(1, MAX_ACTION_REPEAT),
    )
    duration: float = setting(
        30.0,
        "episode length (s), at least one control period: the env truncates there.",
        positive_number,
    )
    torque_limit: Any = setting(
        DEFAULT_TORQUE_LIMIT,
        f"the motors' limits (2,), N m, each in (0, {MAX_TORQUE:g}] "
        "(:data:`flexarm_gym.envs.settings.MAX_TORQUE`).",
        _torque_limit,
    )
    observation_mode: str = setting(
        "full_state",
        '``"full_state"`` (the true state, the paper\'s assumption) or ``"outputs"`` (what the '
        "sensors measure), see above.",
    )
    sensor_noise: Mapping[str, float] | None = setting(
        None,
        "None or a dict with keys ``theta_c`` (rad), ``theta_c_rate`` (rad/s), ``y_tip`` "
        "(rad): standard deviations of white Gaussian noise. The ``theta_c`` and ``y_tip`` "
        "noise is on every sensor reading of ``last_samples.outputs`` (in both observation "
        "modes), one independent draw per sample time; ``theta_c_rate`` noise is on the "
        "observation's rate entries (``\"outputs\"`` mode). All noise comes from the env's "
        'generator, so ``reset(seed=...)`` reproduces it: in ``"outputs"`` mode the '
        "observation's draw of 5 normals per step is unchanged, and the last reading of the "
        "step takes its theta_c and y_tip noise from it; the other readings (all of them in "
        '``"full_state"`` mode) come from a child generator spawned from the env\'s at every '
        "reset, which draws nothing from it (the env's own sequence of draws, hence its "
        "scenarios and initial states, is the same as without the option).",
    )
    quantization: Mapping[str, float] | None = setting(
        None,
        "None or a dict with keys ``theta_c`` (encoder resolution, rad, e.g. "
        "``2 * pi / 2**16``) and ``y_tip`` (tip sensor resolution, rad): every reading is "
        "rounded to the nearest multiple of its resolution, after the noise (0: no rounding).",
    )
    model_error: float | Mapping[str, float] | None = setting(
        None,
        "None (the plant is ``model``), a float (the relative std of every lumped constant "
        "of :data:`MODEL_ERROR_PARAMETERS`) or a dict ``{name: relative std}`` over those "
        "names, each std in [0, 1/3). At every reset each perturbed constant (each entry of a "
        "per-mode vector independently) is multiplied by 1 + eps, eps ~ N(0, std) clipped to "
        "+-3 std, drawn from the env's generator after the scenario and the initial state (so "
        "a seed gives the same scenario and start with or without model error). The result, "
        ":attr:`plant_model`, is the true plant: the physics, the contact mode shapes and the "
        "sensor readings follow it, while :attr:`model` stays nominal, so the residual of a "
        "nominal-model monitor sees the model error. Large errors on ``h`` can make the "
        "plant's mass matrix indefinite (the episode then diverges and terminates).",
    )
    joint_friction: Mapping[str, Any] | None = setting(
        None,
        "None or a dict of the plant's joint friction, each entry one number for both joints "
        "or two: ``viscous`` b (N m s/rad), ``coulomb`` F_c (N m), ``stribeck`` F_s (N m, the "
        "extra breakaway torque at rest), ``stribeck_velocity`` v_s (rad/s, default "
        f"{DEFAULT_STRIBECK_VELOCITY:g}) and ``smoothing_velocity`` eps (rad/s, default "
        f"{DEFAULT_SMOOTHING_VELOCITY:g}), e.g. "
        '``{"viscous": (0.05, 0.05), "coulomb": (0.05, 0.05)}``. The torque '
        "-(b w + (F_c + F_s exp(-(w/v_s)^2)) tanh(w/eps)) acts at each joint, w its rate "
        "(for joint 2 the rate motor 2 works at), re-evaluated at every RK4 stage; friction "
        "too stiff for ``sim_dt`` (a small eps) is refused. On the plant only: the nominal "
        ":attr:`model` (a monitor's) has none of it.",
        _joint_friction,
    )
    actuator_bandwidth: Any = setting(
        None,
        "None (the motors give their torque at once) or the bandwidth omega_a (rad/s, one "
        "number or one per motor, > 0) of a first-order lag between the commanded torque (what "
        "a controller and a monitor see) and the motor's torque, which the actuator faults and "
        "the torque limit then act on. Discretized exactly for a torque held over a substep: "
        "the torque of substep k is x_k, x_{k+1} = a x_k + (1 - a) u_k, a = exp(-omega_a "
        "sim_dt).",
        optional(_bandwidth),
    )
    actuator_delay: int = setting(
        0,
        f"transport delay of the commanded torque, in whole sensor samples (substeps of "
        f"``sim_dt``), an int in [0, {MAX_ACTUATOR_DELAY}]: the motor (its lag, if any) gets "
        "at substep k the command of substep k - delay (0 before the episode's start).",
        actuator_delay,
    )
    plant_modes: int | None = setting(
        None,
        "None (the plant has the modes of ``model``) or the number of assumed modes of the "
        "true plant, at least the model's (e.g. 4 for a 2-mode ``model``): the plant is "
        "``model.with_modes(plant_modes)`` (:meth:`flexarm_gym.FlexarmModel.with_modes`), the "
        "same forearm whose first modes are the model's own and whose higher ones come from "
        "the model's beam, so the model is the truncation of the plant (what a control "
        "engineer's design model is). The physics and every sensor follow the plant: the "
        "encoders read the joints, the tip sensor the tip deflection of all its modes, the "
        "contacts act through its mode shapes; ``model_error`` perturbs it. What a controller "
        "or a monitor is given of the state has the model's size: the full-state observation, "
        "``last_samples.q``/``qd``, the monitor's input and ``info`` (``q``, ``qd``, "
        "``tau_ext``) hold the plant's first 2 + n coordinates (the model's modes: the same "
        "shapes, so these are what the model's coordinates mean), the spaces are unchanged; "
        "the plant's whole state is ``env.q``/``env.qd``. Its fastest mode must suit "
        "``sim_dt`` (RK4), as the model's.",
        optional(positive_int),
    )
    tracking_weight: float = setting(
        1.0, f"reward weight of |e|^2, in [0, {MAX_REWARD_WEIGHT:g}].", _WEIGHT
    )
    effort_weight: float = setting(
        0.01, f"reward weight of |a|^2, in [0, {MAX_REWARD_WEIGHT:g}].", _WEIGHT
    )
    termination_penalty: float = setting(
        100.0, f"reward subtracted on a terminating step, in [0, {MAX_REWARD_WEIGHT:g}].", _WEIGHT
    )
    initial_state_noise: float = setting(
        0.0,
        "std of a random initial offset of the joint angles (rad), in [0, "
        f"{MAX_JOINT_ANGLE:g}] (the angle that ends an episode).",
        in_range(0.0, MAX_JOINT_ANGLE),
    )
    max_tracking_error: float | None = setting(
        None,
        "None, or a clamped-angle error (rad) that ends the episode.",
        optional(positive_number),
    )
    render_mode: str | None = setting(
        None,
        '``"rgb_array"`` draws the arm with its deflected forearm, active contacts and faulty '
        "joints.",
        _render_mode,
    )
    render_deflection_gain: float = setting(
        3.0,
        f"how much the drawing magnifies the deflection, in (0, {MAX_RENDER_GAIN:g}].",
        in_range(0.0, MAX_RENDER_GAIN, open_low=True),
    )
    #: The measurement model of ``observation_mode``, ``sensor_noise``, ``quantization`` and
    #: ``model_error`` (checked together).
    measurement: MeasurementModel = field(init=False, repr=False, compare=False)
    #: Episode length in substeps, rounded so that 30 s / 1 ms is exactly 30000.
    max_substeps: int = field(init=False, repr=False, compare=False)
    #: The true plant before any ``model_error``: ``model``, or ``model`` with
    #: ``plant_modes`` modes (:meth:`FlexarmModel.with_modes`).
    plant: FlexarmModel = field(init=False, repr=False, compare=False)
    #: The plant's realism (``joint_friction``, ``actuator_bandwidth``, ``actuator_delay``)
    #: packed for the engine (:func:`flexarm_gym.dynamics.kernels.plant_tail`).
    plant_realism: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_fields(self)
        control_timing(self.sim_dt, self.action_repeat, self.duration, max(self.model.omega))
        set_ = object.__setattr__  # frozen: the checked and derived values go in through object
        plant = plant_with_modes(self.model, self.plant_modes, self.sim_dt)
        set_(self, "plant", plant)
        set_(
            self,
            "measurement",
            MeasurementModel.from_specs(
                self.observation_mode, self.sensor_noise, self.quantization, self.model_error
            ),
        )
        set_(self, "max_substeps", int(round(self.duration / self.sim_dt)))
        friction = JointFriction.from_spec("joint_friction", self.joint_friction)
        check_friction_step(friction, plant, self.sim_dt)
        lag = (
            None
            if self.actuator_bandwidth is None
            else lag_coefficient("actuator_bandwidth", self.actuator_bandwidth, self.sim_dt)
        )
        packed = None if friction is None else friction.packed()
        set_(self, "plant_realism", plant_tail(packed, lag, self.actuator_delay))

    @classmethod
    def create(
        cls, settings: FlexarmSettings | Mapping[str, Any] | None, owner: str, **kwargs: Any
    ) -> FlexarmSettings:
        """The settings an env gets from ``settings`` and keyword arguments over them.

        Args:
            settings: None (the defaults), settings, or their :meth:`to_dict` form (what a
                saved spec holds).
            owner: The env's name, for the message about unknown arguments.
            **kwargs: Fields, which replace those of ``settings``.

        Returns:
            Checked settings.

        Raises:
            ValueError: For an unknown argument or a bad value, naming it.
        """
        known_arguments(owner, kwargs, cls)
        if settings is None:
            return cls(**kwargs)
        if isinstance(settings, Mapping):
            known_arguments(f"{owner}: settings", settings, cls)
            return cls(**{**settings, **kwargs})
        if not isinstance(settings, cls):
            raise ValueError(
                f"{owner}: settings must be FlexarmSettings, its to_dict form or None, got "
                f"{type(settings).__name__}: {settings!r}"
            )
        return dataclasses.replace(settings, **kwargs) if kwargs else settings

    @classmethod
    def from_args(cls, **kwargs: Any) -> FlexarmSettings:
        """Settings from keyword arguments (the fields); ValueError for an unknown one."""
        return cls.create(None, "FlexarmSettings", **kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The fields as given (the model as its ``to_dict``, arrays as lists), for a spec.

        Returns:
            ``{field: value}`` over the init fields, which :meth:`create` takes back.
        """
        out = {}
        for f in dataclasses.fields(self):
            if not f.init:
                continue
            value = getattr(self, f.name)
            if isinstance(value, FlexarmModel):
                value = value.to_dict()
            elif isinstance(value, np.ndarray):
                value = value.tolist()
            out[f.name] = value
        return out

    def observation_space(self) -> spaces.Box:
        """The observation space of one env (see :class:`FlexarmEnv`)."""
        size = 8 + 2 * self.model.n_modes if self.observation_mode == "full_state" else 9
        return spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, (size,), np.float32)

    def task(self, plant: FlexarmModel, n_plants: int = 1) -> Task:
        """The tracking task (observation, reward) on ``plant``'s output map.

        The full-state observation holds the plant's first :attr:`model` modes.
        """
        return Task(
            plant, self.reference, self.observation_mode, self.measurement.sensor_noise,
            self.tracking_weight, self.effort_weight, n_plants, self.model.n_modes,
        )  # fmt: skip

    def engine_model(self, n_plants: int = 1) -> EngineModel:
        """The engine's constants, ``n_plants`` copies of the true plant :attr:`plant`."""
        return EngineModel.build(
            self.plant,
            n_plants,
            self.torque_limit,
            self.sim_dt,
            self.max_substeps,
            self.plant_realism,
        )


class SettingAttribute:
    """An env attribute read from the env's :class:`FlexarmSettings` (read-only).

    The settings are the one home of the env's arguments; the env's attributes of the same
    names read them (``env.sim_dt`` is ``env.settings.sim_dt``), and ``path`` reaches into a
    derived value (``"measurement.sensor_noise"``: the checked form).
    """

    def __init__(self, path: str | None = None) -> None:
        self.path = path

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.parts = (self.path or name).split(".")

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:
            return self
        value = obj.settings
        for part in self.parts:
            value = getattr(value, part)
        return value

    def __set__(self, obj: Any, value: Any) -> None:
        raise AttributeError(
            f"{self.name} is a setting, fixed at construction: make a new env with "
            f"{self.name}={value!r} (or dataclasses.replace(env.settings, ...))"
        )


def settings_signature(init: Callable[..., None]) -> Callable[..., None]:
    """Give an env's ``__init__(..., settings, **kwargs)`` the signature of its settings' fields.

    ``help(FlexarmEnv)``, ``inspect.signature`` and the API docs then show every argument
    with its default, read from :class:`FlexarmSettings` (not written out a second time).
    """
    params = [p for p in inspect.signature(init).parameters.values() if p.kind is not p.VAR_KEYWORD]
    keyword = inspect.Parameter.KEYWORD_ONLY
    params += [
        inspect.Parameter(f.name, keyword, default=f.default, annotation=f.type)
        for f in dataclasses.fields(FlexarmSettings)
        if f.init
    ]
    init.__signature__ = inspect.Signature(params, return_annotation=None)
    return init
