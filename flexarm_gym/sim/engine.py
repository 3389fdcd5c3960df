"""The compiled simulation engine shared by the single and the vector Flexarm env.

One implementation of the physics step (fault model, contact forces, RK4 substeps, state
bounds) for N envs at once (the single env is N = 1); the monitor's compiled loop is in
:mod:`flexarm_gym.monitor.core`. The pure-Python reference of each part stays where it was written
first, and the tests cross-check the two: :class:`flexarm_gym.scenario.FaultRuntime` and
:meth:`Scenario.contact_loads` for the disturbances,
:func:`flexarm_gym.numpy_reference.integrators.rk4_step` for the integrator.

Scenarios are compiled into padded slot arrays (:class:`ScenarioSlots`): F fault slots and C
contact slots per env, in list order (list order is the composition order of the faults of a
joint). Kind 0 marks an empty slot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexarm_gym.dynamics import kernels
from flexarm_gym.dynamics.kernels import (
    PLANT_TAIL,
    T_DELAY,
    T_FRICTION,
    T_HAS_FRICTION,
    T_HAS_LAG,
    T_LAG,
    _integrate_plant,
    model_views,
    pack_model,
    pack_models,
    row_size,
)
from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.scenario import CONTACT_PROFILES, FAULT_KINDS, Scenario
from flexarm_gym.sim.measurement import sensor_map

#: Codes of the fault kinds in the slot arrays (0: empty slot).
FAULT_CODES = {kind: i + 1 for i, kind in enumerate(FAULT_KINDS)}
#: Codes of the contact profiles (0: empty slot).
PROFILE_CODES = {profile: i + 1 for i, profile in enumerate(CONTACT_PROFILES)}

_EFFECTIVENESS, _BIAS, _STUCK, _TOTAL_LOSS, _DRIFT, _INTERMITTENT = (
    FAULT_CODES[k]
    for k in ("effectiveness", "bias", "stuck", "total_loss", "drift", "intermittent")
)
_CONSTANT, _RAMP, _HALF_SINE = (PROFILE_CODES[p] for p in ("constant", "ramp", "half_sine"))
# The intermittent on/off test of the reference (ActuatorFault._intermittent_on).
_PHASE_TOL = 1e-9

# Columns of the float fault parameters and of the contact parameters.
_F_START, _F_END, _F_EFF, _F_BIAS, _F_RATE, _F_VALUE, _F_PERIOD, _F_DUTY = range(8)
_C_S, _C_FX, _C_FY, _C_START, _C_END = range(5)


class SlotLayout(NamedTuple):
    """Where each slot array of N envs starts in :class:`ScenarioSlots`' two buffers.

    Attributes:
        fault_float, latch, contact_float, contact_phi, force: Starts in the float buffer of
            the (N, F, 8), (N, F, 2), (N, C, 5), (N, C, n) and (N, C, 2) blocks.
        float_size: The float buffer's length.
        fault_int, contact_int: Starts in the int64 buffer of the (N, F, 2) and (N, C, 2)
            blocks.
        int_size: The int64 buffer's length.
    """

    fault_float: int
    latch: int
    contact_float: int
    contact_phi: int
    force: int
    float_size: int
    fault_int: int
    contact_int: int
    int_size: int


@register_jitable
def slot_layout(n_envs: int, n_modes: int, fault_slots: int, contact_slots: int) -> SlotLayout:
    """The :class:`SlotLayout` of N envs with F fault and C contact slots each."""
    nf = n_envs * fault_slots
    nc = n_envs * contact_slots
    fault_float = 0
    latch = fault_float + 8 * nf
    contact_float = latch + 2 * nf
    contact_phi = contact_float + 5 * nc
    force = contact_phi + n_modes * nc
    float_size = force + 2 * nc
    return SlotLayout(
        fault_float,
        latch,
        contact_float,
        contact_phi,
        force,
        float_size,
        0,
        2 * nf,
        2 * nf + 2 * nc,
    )


@register_jitable
def slot_views(floats, ints, n_envs, n_modes, fault_slots, contact_slots):
    """The slot arrays of :class:`ScenarioSlots` as views of its two buffers.

    Returns:
        ``(fault_int, fault_float, latch, contact_int, contact_float, contact_phi, force)``,
        placed by :func:`slot_layout`.
    """
    n, f, c = n_envs, fault_slots, contact_slots
    at = slot_layout(n, n_modes, f, c)
    return (
        ints[at.fault_int : at.fault_int + 2 * n * f].reshape((n, f, 2)),
        floats[at.fault_float : at.fault_float + 8 * n * f].reshape((n, f, 8)),
        floats[at.latch : at.latch + 2 * n * f].reshape((n, f, 2)),
        ints[at.contact_int : at.contact_int + 2 * n * c].reshape((n, c, 2)),
        floats[at.contact_float : at.contact_float + 5 * n * c].reshape((n, c, 5)),
        floats[at.contact_phi : at.contact_phi + n_modes * n * c].reshape((n, c, n_modes)),
        floats[at.force : at.force + 2 * n * c].reshape((n, c, 2)),
    )


class ScenarioSlots:
    """The scenarios of N envs as padded slot arrays for the compiled step.

    Every array is a C-contiguous block of one of two flat buffers (:attr:`floats`,
    :attr:`ints`, placed by :func:`slot_layout`), which is what the compiled step takes.
    Growing the slots (:meth:`ensure_capacity`) replaces the buffers and the arrays.

    Args:
        n_envs: N.
        n_modes: Assumed modes n of the plant.
        fault_slots: F.
        contact_slots: C.

    Attributes:
        fault_int: (N, F, 2) int64: kind code, joint index (0 or 1).
        fault_float: (N, F, 8): start, end (inf: permanent), effectiveness, bias, rate, stuck
            value (NaN: latch the torque at onset), period, duty.
        latch: (N, F, 2): latched flag and latched stuck torque (runtime state).
        contact_int: (N, C, 2) int64: link (1 or 2), profile code.
        contact_float: (N, C, 5): arc length, peak force x and y, start, end.
        contact_phi: (N, C, n): forearm mode shapes at the contact point (zeros on link 1).
        force: (N, C, 2): scratch of the step, the contact forces held over a substep.
    """

    def __init__(self, n_envs: int, n_modes: int, fault_slots: int, contact_slots: int) -> None:
        self.n_envs, self.n_modes = n_envs, n_modes
        self._allocate(fault_slots, contact_slots)

    def _allocate(self, fault_slots: int, contact_slots: int) -> None:
        n, nm, f, c = self.n_envs, self.n_modes, fault_slots, contact_slots
        at = slot_layout(n, nm, f, c)
        self.fault_slots, self.contact_slots = f, c
        self.floats = np.zeros(at.float_size)
        self.ints = np.zeros(at.int_size, dtype=np.int64)
        self._bind_views()

    def _bind_views(self) -> None:
        n, nm, f, c = self.n_envs, self.n_modes, self.fault_slots, self.contact_slots
        (
            self.fault_int,
            self.fault_float,
            self.latch,
            self.contact_int,
            self.contact_float,
            self.contact_phi,
            self.force,
        ) = slot_views(self.floats, self.ints, n, nm, f, c)

    # The arrays are views of the buffers, and the compiled step writes the buffers: a pickle
    # or deep copy would make them independent copies, so only the buffers travel and the
    # views are bound again.
    def __getstate__(self) -> dict[str, object]:
        return {k: v for k, v in self.__dict__.items() if k not in _SLOT_ARRAYS}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._bind_views()

    @classmethod
    def empty(
        cls, n_envs: int, n_modes: int, fault_slots: int, contact_slots: int
    ) -> ScenarioSlots:
        """Slots for ``n_envs`` envs with no faults and no contacts."""
        return cls(n_envs, n_modes, fault_slots, contact_slots)

    def ensure_capacity(self, n_faults: int, n_contacts: int) -> None:
        """Grow the slot arrays (keeping their contents) to hold that many events per env."""
        f, c = self.fault_slots, self.contact_slots
        if n_faults <= f and n_contacts <= c:
            return
        old = {name: getattr(self, name) for name in _SLOT_ARRAYS}
        self._allocate(max(f, n_faults), max(c, n_contacts))
        for name, values in old.items():
            getattr(self, name)[:, : values.shape[1]] = values

    def write(self, index: int, scenario: Scenario, model: FlexarmModel) -> None:
        """Compile ``scenario`` into the slots of env ``index`` and clear its latches."""
        self.ensure_capacity(len(scenario.faults), len(scenario.contacts))
        self.fault_int[index] = 0
        self.fault_float[index] = 0.0
        self.latch[index] = 0.0
        for k, f in enumerate(scenario.faults):
            self.fault_int[index, k] = (FAULT_CODES[f.kind], f.joint - 1)
            self.fault_float[index, k] = (
                f.start,
                math.inf if f.end is None else f.end,
                f.effectiveness,
                f.bias,
                f.rate,
                math.nan if f.value is None else f.value,
                f.period,
                f.duty,
            )
        self.contact_int[index] = 0
        self.contact_float[index] = 0.0
        self.contact_phi[index] = 0.0
        for k, c in enumerate(scenario.contacts):
            self.contact_int[index, k] = (c.link, PROFILE_CODES[c.profile])
            self.contact_float[index, k] = (c.position, c.force[0], c.force[1], c.start, c.end)
            if c.link == 2:
                self.contact_phi[index, k] = model.mode_shapes(c.position)


# The slot arrays (ScenarioSlots' attributes), each (N, slots, width).
_SLOT_ARRAYS = (
    "fault_float",
    "latch",
    "contact_float",
    "contact_phi",
    "force",
    "fault_int",
    "contact_int",
)


#: Bounds whose crossing ends an episode as terminated (the state has diverged).
MAX_JOINT_RATE = 50.0  # rad/s, |theta_dot_i|
MAX_TIP_DEFLECTION = 1.0  # |y_tip| (rad): far outside the small-deflection model's validity
MAX_JOINT_ANGLE = 100.0  # rad, |theta_i|: the arm has spun away


# The engine's constants besides the plants' (EngineModel.consts).
_LIMIT0, _LIMIT1, _MAX_RATE, _MAX_ANGLE, _MAX_TIP, _DT = range(6)


@dataclass(frozen=True)
class EngineModel:
    """The constants of the simulation of N envs: the model half of a model/data pair.

    Everything :func:`advance_rows` needs that is not per-env state: the plants' constants
    (the one packing of :func:`flexarm_gym.dynamics.kernels.pack_models`, P rows, the tip
    output included, each followed by the plant's realism,
    :func:`flexarm_gym.dynamics.kernels.plant_tail`: joint friction and actuator dynamics,
    all zeros when off), the torque limit, the state bounds and the time step (one float
    array), and the sensor maps of the Python side. P is 1 when every env simulates the same
    plant (the nominal model, or the single env's plant of the episode) and N when each env
    has its own (the vector env with ``model_error``); :meth:`set_plant` writes one plant's
    row (at a reset), the arrays are never replaced.

    Attributes:
        models: The packed plants and their realism tails, (P, row_size(n) + PLANT_TAIL).
        consts: Torque limits (2,) (N m), max |theta_dot|, max |theta|, max |y_tip|, sim_dt.
        sensor_maps: Rows theta_c1, theta_c2, y_tip of the output map on q, (P, 3, nq).
        max_substeps: Substeps of an episode (duration / sim_dt).
        realism: What :func:`advance_rows` takes of the tail (the same in every row, fixed
            at construction): ``(friction, lag, delay)``, the joint friction's constants
            (10,), the lag's coefficients (2,) and the delay (substeps, an int), each None
            when the plants do not have it.

    Raises:
        ValueError: If the plants' rows do not all carry the same realism tail.
    """

    models: np.ndarray
    consts: np.ndarray
    sensor_maps: np.ndarray
    max_substeps: int
    realism: tuple[np.ndarray | None, np.ndarray | None, int | None] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        tails = self.models[:, self.models.shape[1] - PLANT_TAIL :]
        # advance_rows takes one realism for every plant (its None arguments are what a whole
        # batch compiles for), read here from row 0: another row's tail would go unread.
        differ = np.flatnonzero((tails != tails[0]).any(axis=1))
        if differ.size:
            index = int(differ[0])
            raise ValueError(
                f"EngineModel: plant row {index}'s realism tail {tails[index].tolist()} "
                f"differs from row 0's {tails[0].tolist()}; every plant has the same one"
            )
        tail = tails[0]
        friction = tail[T_FRICTION:T_HAS_FRICTION].copy() if tail[T_HAS_FRICTION] else None
        lag = tail[T_LAG : T_LAG + 2].copy() if tail[T_HAS_LAG] else None
        delay = int(tail[T_DELAY]) if tail[T_DELAY] > 0 else None
        object.__setattr__(self, "realism", (friction, lag, delay))

    @classmethod
    def build(
        cls,
        plant: FlexarmModel,
        n_plants: int,
        torque_limit: np.ndarray,
        sim_dt: float,
        max_substeps: int,
        realism: np.ndarray | None = None,
    ) -> EngineModel:
        """``n_plants`` copies of ``plant`` (1: shared by every env, or one per env).

        ``realism`` is the plants' tail (:func:`~flexarm_gym.dynamics.kernels.plant_tail`,
        the same for every plant; None: none).
        """
        limit = np.asarray(torque_limit, dtype=float).reshape(2)
        bounds = [MAX_JOINT_RATE, MAX_JOINT_ANGLE, MAX_TIP_DEFLECTION]
        tail = np.zeros(PLANT_TAIL) if realism is None else np.asarray(realism, dtype=float)
        rows = pack_models([plant] * n_plants)
        return cls(
            models=np.ascontiguousarray(np.hstack([rows, np.tile(tail, (n_plants, 1))])),
            consts=np.array([*limit, *bounds, sim_dt], dtype=float),
            sensor_maps=np.ascontiguousarray(np.stack([sensor_map(plant)] * n_plants)),
            max_substeps=int(max_substeps),
        )

    @property
    def n_plants(self) -> int:
        """P: 1 (one plant for every env) or the number of envs."""
        return self.models.shape[0]

    @property
    def torque_limit(self) -> np.ndarray:
        """Motor torque limits (2,) (N m) (a view)."""
        return self.consts[_LIMIT0 : _LIMIT1 + 1]

    @property
    def bounds(self) -> np.ndarray:
        """The bounds max |theta_dot|, max |theta|, max |y_tip| (3,): beyond, it terminates."""
        return self.consts[_MAX_RATE : _MAX_TIP + 1]

    @property
    def sim_dt(self) -> float:
        """The substep (s)."""
        return float(self.consts[_DT])

    def set_plant(self, index: int, plant: FlexarmModel) -> None:
        """Make ``plant`` the plant of row ``index`` (an env, or 0 when shared), tail kept."""
        self.models[index, : row_size(plant.n_modes)] = pack_model(plant).row
        self.sensor_maps[index] = sensor_map(plant)


class DataLayout(NamedTuple):
    """Where each per-env array of :class:`EngineData` starts in its three flat buffers.

    Attributes:
        Q, V, u_commanded, u_delivered, tau_ext, U, saved, samples_q, samples_qd: Starts in
            the float buffer of the (N, nq), (N, nq), (N, 2), (N, 2), (N, nq), (N, 2),
            (N, 2, nq), (N, K, nq) and (N, K, nq) blocks.
        float_size: The float buffer's length.
        substeps, n_done: Starts in the int64 buffer ((N,) each); its length is 2 N.
        terminated, fault_active, contact_active: Starts in the bool buffer of the (N,),
            (N, 2) and (N, 2) blocks; its length is 5 N.
    """

    Q: int
    V: int
    u_commanded: int
    u_delivered: int
    tau_ext: int
    U: int
    saved: int
    samples_q: int
    samples_qd: int
    float_size: int
    substeps: int
    n_done: int
    terminated: int
    fault_active: int
    contact_active: int


@register_jitable
def data_layout(n_envs: int, nq: int, n_samples: int) -> DataLayout:
    """The :class:`DataLayout` of N envs, nq coordinates and K samples a step (K - 1 substeps)."""
    Q = 0
    V = Q + n_envs * nq
    u_commanded = V + n_envs * nq
    u_delivered = u_commanded + 2 * n_envs
    tau_ext = u_delivered + 2 * n_envs
    U = tau_ext + n_envs * nq
    saved = U + 2 * n_envs
    samples_q = saved + 2 * n_envs * nq
    samples_qd = samples_q + n_envs * n_samples * nq
    float_size = samples_qd + n_envs * n_samples * nq
    return DataLayout(
        Q,
        V,
        u_commanded,
        u_delivered,
        tau_ext,
        U,
        saved,
        samples_q,
        samples_qd,
        float_size,
        0,
        n_envs,
        0,
        n_envs,
        3 * n_envs,
    )


#: The attributes of :class:`EngineData` that are views of its buffers (and the buffer
#: tuple the step takes), rebuilt after a pickle or copy.
_DATA_VIEWS = (
    "substeps",
    "Q",
    "V",
    "u_commanded",
    "u_delivered",
    "tau_ext",
    "samples_q",
    "samples_qd",
    "n_done",
    "terminated",
    "fault_active",
    "contact_active",
    "lag",
    "delay_line",
    "buffers",
)


class EngineData:
    """The per-env state of N simulated envs: the data half of a model/data pair.

    Every array below is a C-contiguous block of one of a few flat buffers, which are what
    the compiled step takes (:attr:`buffers`): numba unboxes each array argument of every
    call, and one flat buffer costs a tenth of 33 arrays and a twentieth of a NamedTuple of
    arrays (``scripts/kernel_args_benchmark.py``). The buffers of the state
    (:func:`data_layout`) are never replaced; the scenario slots' (:class:`ScenarioSlots`)
    are when they grow.

    Args:
        n_envs: N.
        n_modes: Assumed modes n of the plant.
        max_repeat: Most substeps one call of :func:`step` advances (sizes the samples).
        delay_slots: D, the longest transport delay of the plants (substeps): the commands
            of the last D substeps are kept.
        measured_modes: The modes of the nominal model, what the info record holds of the
            state (the plant's first; None: all n).

    Attributes:
        Q, V: Generalized coordinates and velocities (N, nq).
        substeps: Substeps done in the episode (N,) int64 (the time is substeps * sim_dt).
        u_commanded: Commanded torque held over the next step (N, 2) (N m).
        slots: The envs' scenarios (:class:`ScenarioSlots`).
        samples_q, samples_qd: Sensor samples of the last step (N, max_repeat + 1, nq),
            sample 0 the state before the step (buffers, overwritten by the next step).
        n_done: Substeps done by the last step (N,).
        u_delivered, fault_active, contact_active, tau_ext: Ground truth of the last
            substep: delivered torque (N, 2), active faults (N, 2) and contacts (N, 2) bool,
            contact generalized force (N, nq).
        terminated: Whether the last step crossed a state bound (N,) bool.
        lag: The actuator lag's state, the motor torque at the next substep's start (N, 2).
        delay_line: The commands of the last D substeps (N, D, 2), at substep k % D.
    """

    def __init__(
        self,
        n_envs: int,
        n_modes: int,
        max_repeat: int,
        delay_slots: int = 0,
        measured_modes: int | None = None,
    ) -> None:
        nq = 2 + n_modes
        measured_nq = nq if measured_modes is None else 2 + measured_modes
        k = max_repeat + 1
        at = data_layout(n_envs, nq, k)
        # The actuator's state goes after the blocks of data_layout, which keep their places.
        self.floats = np.zeros(at.float_size + 2 * n_envs * (1 + delay_slots))
        self.ints = np.zeros(2 * n_envs, dtype=np.int64)
        self.flags = np.zeros(5 * n_envs, dtype=np.bool_)
        #: int64 (N, nq, F, C, K, D, nq measured): the sizes the compiled step places the
        #: blocks by, and the coordinates of the state the info record holds (the nominal
        #: model's, the plant's first).
        self.sizes = np.array([n_envs, nq, 0, 0, k, delay_slots, measured_nq], dtype=np.int64)
        self.slots = ScenarioSlots.empty(n_envs, n_modes, 0, 0)
        self._bind_views()

    def _bind_views(self) -> None:
        # The arrays are the kernels' own views (data_views, flag_views: register_jitable, so
        # plain Python here and compiled into the kernels), one placement for both sides.
        (
            self.substeps,
            self.Q,
            self.V,
            self.u_commanded,
            self.u_delivered,
            self.tau_ext,
            self.samples_q,
            self.samples_qd,
            self.n_done,
        ) = data_views(self.floats, self.ints, self.sizes)
        self.terminated, self.fault_active, self.contact_active = flag_views(self.flags, self.sizes)
        self.lag, self.delay_line = actuator_views(self.floats, self.sizes)
        self.buffers = self._buffers()

    # As ScenarioSlots: only the buffers travel in a pickle or deep copy, the views are bound
    # again (else the compiled step would write buffers the arrays no longer view).
    def __getstate__(self) -> dict[str, object]:
        return {k: v for k, v in self.__dict__.items() if k not in _DATA_VIEWS}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._bind_views()

    @property
    def n_envs(self) -> int:
        """N."""
        return self.Q.shape[0]

    def write_scenario(self, index: int, scenario: Scenario, plant: FlexarmModel) -> None:
        """Compile ``scenario`` into env ``index``'s slots (contacts on ``plant``'s modes)."""
        self.slots.write(index, scenario, plant)
        self.sizes[2] = self.slots.fault_slots
        self.sizes[3] = self.slots.contact_slots
        self.buffers = self._buffers()

    def start(self, mask: np.ndarray) -> None:
        """Zero the clock, the torques, the actuator and the contact force of ``mask``'s envs."""
        self.substeps[mask] = 0
        self.u_commanded[mask] = 0.0
        self.u_delivered[mask] = 0.0
        self.tau_ext[mask] = 0.0
        self.lag[mask] = 0.0
        self.delay_line[mask] = 0.0

    def _buffers(self) -> tuple[np.ndarray, ...]:
        """What :func:`advance_rows` takes of the data: the buffers and their sizes."""
        return (self.floats, self.ints, self.flags, self.slots.floats, self.slots.ints, self.sizes)


def kernel_args(
    model: EngineModel, data: EngineData, active: np.ndarray, repeat: int
) -> tuple[object, ...]:
    """The arguments of :func:`advance_rows` after its row range (also the fused step's)."""
    return (model.models, model.consts, data.buffers, repeat, active, *model.realism)


def step(
    model: EngineModel,
    data: EngineData,
    active: np.ndarray,
    repeat: int,
    args: tuple[object, ...] | None = None,
) -> None:
    """Advance the envs of ``active`` by up to ``repeat`` substeps under ``data.u_commanded``.

    The one call of the compiled :func:`advance_rows`, for both envs, through
    :func:`flexarm_gym.dynamics.kernels.run_rows` (serially, or over numba's threads in
    chunks: the same numbers). Writes ``data``'s state, samples (rows 0 .. n_done of each
    active env) and ground truth.

    ``args`` is :func:`kernel_args` of the same ``model``, ``data``, ``active`` and
    ``repeat``, when the caller keeps it (the single env, whose only changing argument is
    the repeat: building the tuple is a measurable part of its step); it is valid until
    the data's scenario slots grow (:meth:`EngineData.write_scenario`).
    """
    if args is None:
        args = kernel_args(model, data, active, repeat)
    kernels.run_rows(advance_rows, advance_chunks, data.n_envs, *args)


@nb.njit(cache=True)
def _intermittent_on(t, start, period, duty):
    if duty >= 1.0:
        return True
    cycles = (t - start) / period
    frac = cycles - math.floor(cycles + _PHASE_TOL)
    return frac < duty - _PHASE_TOL


@register_jitable
def data_views(floats, ints, sizes):
    """The state arrays of :class:`EngineData` as views of its float and int buffers.

    Returns:
        ``(substeps, Q, V, u_commanded, u_delivered, tau_ext, samples_q, samples_qd,
        n_done)``, placed by :func:`data_layout` of ``sizes``.
    """
    n_env, nq, n_samples = sizes[0], sizes[1], sizes[4]
    at = data_layout(n_env, nq, n_samples)
    size = n_env * n_samples * nq
    return (
        ints[at.substeps : at.substeps + n_env],
        floats[at.Q : at.Q + n_env * nq].reshape((n_env, nq)),
        floats[at.V : at.V + n_env * nq].reshape((n_env, nq)),
        floats[at.u_commanded : at.u_commanded + 2 * n_env].reshape((n_env, 2)),
        floats[at.u_delivered : at.u_delivered + 2 * n_env].reshape((n_env, 2)),
        floats[at.tau_ext : at.tau_ext + n_env * nq].reshape((n_env, nq)),
        floats[at.samples_q : at.samples_q + size].reshape((n_env, n_samples, nq)),
        floats[at.samples_qd : at.samples_qd + size].reshape((n_env, n_samples, nq)),
        ints[at.n_done : at.n_done + n_env],
    )


@register_jitable
def actuator_views(floats, sizes):
    """``(lag, delay_line)`` of :class:`EngineData`, (N, 2) and (N, D, 2), as views.

    Placed after the blocks of :func:`data_layout` in the float buffer.
    """
    n_env, n_ring = sizes[0], sizes[5]
    o = data_layout(n_env, sizes[1], sizes[4]).float_size
    return (
        floats[o : o + 2 * n_env].reshape((n_env, 2)),
        floats[o + 2 * n_env : o + 2 * n_env * (1 + n_ring)].reshape((n_env, n_ring, 2)),
    )


@register_jitable
def flag_views(flags, sizes):
    """``(terminated, fault_active, contact_active)`` of :class:`EngineData` as views."""
    n_env = sizes[0]
    at = data_layout(n_env, sizes[1], sizes[4])
    return (
        flags[at.terminated : at.terminated + n_env],
        flags[at.fault_active : at.fault_active + 2 * n_env].reshape((n_env, 2)),
        flags[at.contact_active : at.contact_active + 2 * n_env].reshape((n_env, 2)),
    )


@nb.njit(cache=True)
def advance_rows(a, b, models, consts, data, repeat, active, friction, lag, delay):
    """Advance the active envs ``a`` .. ``b - 1`` by up to ``repeat`` substeps, action held.

    Called through :func:`step` only (its arguments after the row range:
    :func:`kernel_args`), with an :class:`EngineModel`'s ``models`` (P = 1, one plant for
    every env, or P = N, one per env) and ``consts``, an :class:`EngineData`'s buffers
    (:attr:`EngineData.buffers`: ``floats, ints, flags, slot_floats, slot_ints, sizes``),
    whose arrays are placed by :func:`data_layout` and :func:`slot_layout` of ``sizes``, and
    the plants' realism (:attr:`EngineModel.realism`): ``friction`` the joint friction's
    constants, ``lag`` the actuator lag's coefficients, ``delay`` the transport delay
    (substeps), each None when the plants do not have it. A None is pruned by numba before
    typing (``x is not None`` on an argument of type none), so the default plant compiles
    none of the three.

    Per substep and env: the time is ``substep * dt``; the motor's torque is the commanded
    torque through the plant's actuator (its transport delay, then its first-order lag, when
    its realism tail has them); the delivered torque is the env's faults composed in slot
    order on the motor's torque, clipped to the torque limit;
    contact forces follow their profiles at that time and are held over the substep; one RK4
    step; then the state bounds (max |theta_dot|, max |theta|, max |y_tip|; non-finite
    always) end the env's step as terminated. Writes the sensor samples (index 0 the state
    before the step), the number of substeps done, and the ground truth of the last substep.
    Each env's arithmetic does not depend on the row range it is advanced in.
    """
    floats, ints, flags, slot_floats, slot_ints, sizes = data
    n_env, nq, n_fault, n_contact, n_samples = sizes[0], sizes[1], sizes[2], sizes[3], sizes[4]
    n = nq - 2
    at = data_layout(n_env, nq, n_samples)
    substep, Q, V, u_commanded, u_delivered, tau_ext, samples_q, samples_qd, n_substeps = (
        data_views(floats, ints, sizes)
    )
    terminated, fault_active, contact_active = flag_views(flags, sizes)
    U = floats[at.U : at.U + 2 * n_env].reshape((n_env, 2))
    saved = floats[at.saved : at.saved + 2 * n_env * nq].reshape((n_env, 2, nq))
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi, force = slot_views(
        slot_floats, slot_ints, n_env, n, n_fault, n_contact
    )
    lag_state, delay_line = actuator_views(floats, sizes)
    n_ring = sizes[5]
    limit0, limit1, dt = consts[_LIMIT0], consts[_LIMIT1], consts[_DT]
    max_rate, max_angle, max_tip = consts[_MAX_RATE], consts[_MAX_ANGLE], consts[_MAX_TIP]
    n_plant = models.shape[0]
    tip = 7 + 4 * n + n * n  # the tip output's column in a packed model row (row_size)
    work = np.empty((5, nq))
    for e in range(a, b):
        n_substeps[e] = 0
        terminated[e] = False
        if not active[e]:
            continue  # its samples may hold another call's: leave them
        for i in range(nq):
            samples_q[e, 0, i] = Q[e, i]
            samples_qd[e, 0, i] = V[e, i]
    for j in range(repeat):
        for e in range(a, b):
            if not active[e] or terminated[e]:
                # Integrated with the others, then put back: the batch kernel has no mask.
                for i in range(nq):
                    saved[e, 0, i] = Q[e, i]
                    saved[e, 1, i] = V[e, i]
                U[e, 0] = 0.0
                U[e, 1] = 0.0
                for c in range(n_contact):
                    force[e, c, 0] = 0.0
                    force[e, c, 1] = 0.0
                continue
            t = substep[e] * dt
            u0 = u_commanded[e, 0]
            u1 = u_commanded[e, 1]
            if delay is not None:
                # The command of substep k - delay (0 before the episode's first), read from
                # the delay line before this substep's command overwrites its slot.
                k = substep[e]
                slot = k % n_ring
                late0 = late1 = 0.0
                if k >= delay:
                    late0 = delay_line[e, (k - delay) % n_ring, 0]
                    late1 = delay_line[e, (k - delay) % n_ring, 1]
                delay_line[e, slot, 0] = u0
                delay_line[e, slot, 1] = u1
                u0 = late0
                u1 = late1
            if lag is not None:
                # Exact for the input held over the substep; the motor gives the lag's output
                # at the substep's start.
                x0 = lag_state[e, 0]
                x1 = lag_state[e, 1]
                lag_state[e, 0] = kernels.lag_update(lag[0], x0, u0)
                lag_state[e, 1] = kernels.lag_update(lag[1], x1, u1)
                u0 = x0
                u1 = x1
            active0 = False
            active1 = False
            for k in range(n_fault):
                kind = fault_int[e, k, 0]
                if kind == 0:
                    continue
                start = fault_float[e, k, _F_START]
                if not (start <= t and t < fault_float[e, k, _F_END]):
                    continue
                joint = fault_int[e, k, 1]
                u = u0 if joint == 0 else u1
                on = True
                if kind == _EFFECTIVENESS:
                    u = fault_float[e, k, _F_EFF] * u
                elif kind == _BIAS:
                    u = u + fault_float[e, k, _F_BIAS]
                elif kind == _STUCK:
                    value = fault_float[e, k, _F_VALUE]
                    if math.isnan(value):
                        if latch[e, k, 0] == 0.0:
                            latch[e, k, 0] = 1.0
                            latch[e, k, 1] = u
                        value = latch[e, k, 1]
                    u = value
                elif kind == _TOTAL_LOSS:
                    u = 0.0
                elif kind == _DRIFT:
                    extra = fault_float[e, k, _F_RATE] * (t - start)
                    cap = abs(fault_float[e, k, _F_BIAS])
                    if cap != 0.0:
                        extra = min(max(extra, -cap), cap)
                    u = u + extra
                else:  # intermittent
                    on = _intermittent_on(
                        t, start, fault_float[e, k, _F_PERIOD], fault_float[e, k, _F_DUTY]
                    )
                    if on:
                        u = fault_float[e, k, _F_EFF] * u
                if joint == 0:
                    u0 = u
                    active0 = active0 or on
                else:
                    u1 = u
                    active1 = active1 or on
            U[e, 0] = min(max(u0, -limit0), limit0)
            U[e, 1] = min(max(u1, -limit1), limit1)
            u_delivered[e, 0] = U[e, 0]
            u_delivered[e, 1] = U[e, 1]
            fault_active[e, 0] = active0
            fault_active[e, 1] = active1
            contact_active[e, 0] = False
            contact_active[e, 1] = False
            for c in range(n_contact):
                g = 0.0
                profile = contact_int[e, c, 1]
                start = contact_float[e, c, _C_START]
                end = contact_float[e, c, _C_END]
                if profile != 0 and start <= t and t < end:
                    contact_active[e, contact_int[e, c, 0] - 1] = True
                    if profile == _CONSTANT:
                        g = 1.0
                    elif profile == _RAMP:
                        g = (t - start) / (end - start)
                    else:
                        g = math.sin(math.pi * ((t - start) / (end - start)))
                force[e, c, 0] = g * contact_float[e, c, _C_FX]
                force[e, c, 1] = g * contact_float[e, c, _C_FY]

        # One RK4 step of the batch a .. b - 1 with the shared plant, or (one plant per env)
        # of each active env as a batch of one with its own constants: one call site, one
        # signature of the integrator to compile.
        for g in range(1 if n_plant == 1 else b - a):
            ga, gb, plant = a, b, 0
            if n_plant > 1:
                ga, gb, plant = a + g, a + g + 1, a + g
                if not active[plant] or terminated[plant]:
                    continue
            loads = (
                contact_int[ga:gb, :, 0],
                contact_float[ga:gb, :, _C_S],
                contact_phi[ga:gb],
                force[ga:gb],
            )
            _integrate_plant(
                model_views(models, plant, n),
                (Q[ga:gb], V[ga:gb], U[ga:gb]),
                loads,
                dt,
                work,
                True,
                True,
                friction,
            )

        for e in range(a, b):
            if not active[e] or terminated[e]:
                for i in range(nq):
                    Q[e, i] = saved[e, 0, i]
                    V[e, i] = saved[e, 1, i]
                continue
            substep[e] += 1
            n_substeps[e] = j + 1
            for i in range(nq):
                samples_q[e, j + 1, i] = Q[e, i]
                samples_qd[e, j + 1, i] = V[e, i]
            ok = True
            for i in range(nq):
                if not (math.isfinite(Q[e, i]) and math.isfinite(V[e, i])):
                    ok = False
            if abs(V[e, 0]) > max_rate or abs(V[e, 1]) > max_rate:
                ok = False
            if abs(Q[e, 0]) > max_angle or abs(Q[e, 1]) > max_angle:
                ok = False
            y_tip = 0.0
            plant = 0 if n_plant == 1 else e
            for i in range(n):
                y_tip += models[plant, tip + i] * Q[e, 2 + i]
            if not abs(y_tip) <= max_tip:
                ok = False
            if not ok:
                terminated[e] = True

    # Generalized force of the contacts held over the last substep, at the final configuration.
    for e in range(a, b):
        for i in range(nq):
            tau_ext[e, i] = 0.0
        if not active[e]:
            continue
        l1 = models[0 if n_plant == 1 else e, 0]
        have_trig = False
        s1 = c1 = sa = ca = 0.0
        for c in range(n_contact):
            fx = force[e, c, 0]
            fy = force[e, c, 1]
            link = contact_int[e, c, 0]
            if (fx == 0.0 and fy == 0.0) or link == 0:
                continue
            if not have_trig:
                # Only with an acting contact (most envs have none at most times).
                th1 = Q[e, 0]
                th12 = Q[e, 0] + Q[e, 1]
                s1, c1, sa, ca = math.sin(th1), math.cos(th1), math.sin(th12), math.cos(th12)
                have_trig = True
            s = contact_float[e, c, _C_S]
            if link == 1:
                tau_ext[e, 0] += s * (-s1 * fx + c1 * fy)
                continue
            w = 0.0
            for i in range(n):
                w += contact_phi[e, c, i] * Q[e, 2 + i]
            g1 = (-s * sa - w * ca) * fx + (s * ca - w * sa) * fy
            tau_ext[e, 1] += g1
            tau_ext[e, 0] += g1 + l1 * (-s1 * fx + c1 * fy)
            normal = -sa * fx + ca * fy
            for i in range(n):
                tau_ext[e, 2 + i] += contact_phi[e, c, i] * normal


@nb.njit(cache=True, parallel=True)
def advance_chunks(n_envs, chunk, models, consts, data, repeat, active, friction, lag, delay):
    """:func:`advance_rows` in chunks of ``chunk`` envs over numba's threads.

    Its arguments after the row range, by name: a parallel loop takes a tuple of arrays
    (``data``) as an argument of its own, not nested in a star-args tuple. Each env gets the
    same numbers as in one serial call.
    """
    for c in nb.prange((n_envs + chunk - 1) // chunk):
        a, b = c * chunk, min(n_envs, (c + 1) * chunk)
        advance_rows(a, b, models, consts, data, repeat, active, friction, lag, delay)
