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

import functools
import math
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from flexarm_gym.dynamics import kernels
from flexarm_gym.dynamics.kernels import KernelModel, _integrate, pack_model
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


@dataclass
class ScenarioSlots:
    """The scenarios of N envs as padded arrays for the compiled step.

    Attributes:
        fault_int: (N, F, 2) int64: kind code, joint index (0 or 1).
        fault_float: (N, F, 8): start, end (inf: permanent), effectiveness, bias, rate, stuck
            value (NaN: latch the torque at onset), period, duty.
        latch: (N, F, 2): latched flag and latched stuck torque (runtime state).
        contact_int: (N, C, 2) int64: link (1 or 2), profile code.
        contact_float: (N, C, 5): arc length, peak force x and y, start, end.
        contact_phi: (N, C, n): forearm mode shapes at the contact point (zeros on link 1).
    """

    fault_int: np.ndarray
    fault_float: np.ndarray
    latch: np.ndarray
    contact_int: np.ndarray
    contact_float: np.ndarray
    contact_phi: np.ndarray

    @classmethod
    def empty(
        cls, n_envs: int, n_modes: int, fault_slots: int, contact_slots: int
    ) -> ScenarioSlots:
        """Slots for ``n_envs`` envs with no faults and no contacts."""
        return cls(
            fault_int=np.zeros((n_envs, fault_slots, 2), dtype=np.int64),
            fault_float=np.zeros((n_envs, fault_slots, 8)),
            latch=np.zeros((n_envs, fault_slots, 2)),
            contact_int=np.zeros((n_envs, contact_slots, 2), dtype=np.int64),
            contact_float=np.zeros((n_envs, contact_slots, 5)),
            contact_phi=np.zeros((n_envs, contact_slots, n_modes)),
        )

    @property
    def n_envs(self) -> int:
        """Number of envs N."""
        return self.fault_int.shape[0]

    def ensure_capacity(self, n_faults: int, n_contacts: int) -> None:
        """Grow the slot arrays (keeping their contents) to hold that many events per env."""
        n, f, c = self.n_envs, self.fault_int.shape[1], self.contact_int.shape[1]
        if n_faults > f:
            pad = ((0, 0), (0, n_faults - f), (0, 0))
            self.fault_int = np.pad(self.fault_int, pad)
            self.fault_float = np.pad(self.fault_float, pad)
            self.latch = np.pad(self.latch, pad)
        if n_contacts > c:
            pad = ((0, 0), (0, n_contacts - c), (0, 0))
            self.contact_int = np.pad(self.contact_int, pad)
            self.contact_float = np.pad(self.contact_float, pad)
            self.contact_phi = np.pad(self.contact_phi, pad)
        assert self.fault_int.shape[0] == n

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

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays in the order :func:`advance` takes them."""
        return (
            self.fault_int,
            self.fault_float,
            self.latch,
            self.contact_int,
            self.contact_float,
            self.contact_phi,
        )


#: Bounds whose crossing ends an episode as terminated (the state has diverged).
MAX_JOINT_RATE = 50.0  # rad/s, |theta_dot_i|
MAX_TIP_DEFLECTION = 1.0  # |y_tip| (rad): far outside the small-deflection model's validity
MAX_JOINT_ANGLE = 100.0  # rad, |theta_i|: the arm has spun away


@dataclass(frozen=True)
class EngineModel:
    """The constants of the simulation of N envs: the model half of a model/data pair.

    Everything :func:`advance` needs that is not per-env state: the plant constants (as
    :func:`~flexarm_gym.dynamics.kernels.pack_model` packs them, stacked along a leading plant axis
    P), the tip and sensor maps of each plant, the torque limit, the state bounds and the
    time step. P is 1 when every env simulates the same plant (the nominal model, or the
    single env's plant of the episode) and N when each env has its own (the vector env with
    ``model_error``); :meth:`set_plant` writes one plant's rows (at a reset), the arrays are
    never replaced.

    Attributes:
        scalars, h, stiffness, damping, phi0p, N: The kernel constants, (P, ...) each.
        tip_output: y_tip = tip_output . delta, (P, n).
        sensor_maps: Rows theta_c1, theta_c2, y_tip of the output map on q, (P, 3, nq).
        torque_limit: Motor torque limits (2,) (N m).
        bounds: max |theta_dot|, max |theta|, max |y_tip| (3,): beyond, the env terminates.
        sim_dt: The substep (s).
        max_substeps: Substeps of an episode (duration / sim_dt).
    """

    scalars: np.ndarray
    h: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    phi0p: np.ndarray
    N: np.ndarray
    tip_output: np.ndarray
    sensor_maps: np.ndarray
    torque_limit: np.ndarray
    bounds: np.ndarray
    sim_dt: float
    max_substeps: int

    @classmethod
    def build(
        cls,
        plant: FlexarmModel,
        n_plants: int,
        torque_limit: np.ndarray,
        sim_dt: float,
        max_substeps: int,
    ) -> EngineModel:
        """``n_plants`` copies of ``plant`` (1: shared by every env, or one per env)."""
        km = pack_model(plant)
        n, nq = plant.n_modes, plant.nq

        def stacked(shape: tuple[int, ...]) -> np.ndarray:
            return np.zeros((n_plants, *shape))

        model = cls(
            scalars=stacked((7,)),
            h=stacked((n,)),
            stiffness=stacked((n,)),
            damping=stacked((n,)),
            phi0p=stacked((n,)),
            N=stacked((n, n)),
            tip_output=stacked((n,)),
            sensor_maps=stacked((3, nq)),
            torque_limit=np.array(torque_limit, dtype=float),
            bounds=np.array([MAX_JOINT_RATE, MAX_JOINT_ANGLE, MAX_TIP_DEFLECTION]),
            sim_dt=float(sim_dt),
            max_substeps=int(max_substeps),
        )
        for index in range(n_plants):
            model._write(index, km, plant)
        return model

    @property
    def n_plants(self) -> int:
        """P: 1 (one plant for every env) or the number of envs."""
        return self.scalars.shape[0]

    def set_plant(self, index: int, plant: FlexarmModel) -> None:
        """Make ``plant`` the plant of row ``index`` (an env, or 0 when shared)."""
        self._write(index, pack_model(plant), plant)

    def _write(self, index: int, km: KernelModel, plant: FlexarmModel) -> None:
        for name, value in zip(
            ("scalars", "h", "stiffness", "damping", "phi0p", "N"), km.args, strict=True
        ):
            getattr(self, name)[index] = value
        self.tip_output[index] = np.array(plant.phil) / plant.l2 - np.array(plant.phi0p)
        self.sensor_maps[index] = sensor_map(plant)

    @functools.cached_property
    def kernel_args(self) -> tuple[Any, ...]:
        """The leading arguments of :func:`advance`, in its order (the arrays, not copies)."""
        return (
            self.scalars, self.h, self.stiffness, self.damping, self.phi0p, self.N,
            self.tip_output, self.torque_limit, self.bounds, self.sim_dt,
        )  # fmt: skip


class EngineData:
    """The per-env state of N simulated envs: the data half of a model/data pair.

    Args:
        n_envs: N.
        n_modes: Assumed modes n of the plant.
        max_repeat: Most substeps one call of :func:`step` advances (sizes the samples).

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
    """

    def __init__(self, n_envs: int, n_modes: int, max_repeat: int) -> None:
        nq = 2 + n_modes
        self.Q = np.zeros((n_envs, nq))
        self.V = np.zeros((n_envs, nq))
        self.substeps = np.zeros(n_envs, dtype=np.int64)
        self.u_commanded = np.zeros((n_envs, 2))
        self.slots = ScenarioSlots.empty(n_envs, n_modes, 0, 0)
        self.samples_q = np.zeros((n_envs, max_repeat + 1, nq))
        self.samples_qd = np.zeros((n_envs, max_repeat + 1, nq))
        self.n_done = np.zeros(n_envs, dtype=np.int64)
        self.u_delivered = np.zeros((n_envs, 2))
        self.fault_active = np.zeros((n_envs, 2), dtype=np.bool_)
        self.contact_active = np.zeros((n_envs, 2), dtype=np.bool_)
        self.tau_ext = np.zeros((n_envs, nq))
        self.terminated = np.zeros(n_envs, dtype=np.bool_)
        # Scratch of advance: held torques, contact forces, the state of masked envs.
        self._U = np.zeros((n_envs, 2))
        self._force = np.zeros((n_envs, 0, 2))
        self._saved = np.zeros((n_envs, 2, nq))
        self._args = self._kernel_args()

    @property
    def n_envs(self) -> int:
        """N."""
        return self.Q.shape[0]

    def write_scenario(self, index: int, scenario: Scenario, plant: FlexarmModel) -> None:
        """Compile ``scenario`` into env ``index``'s slots (contacts on ``plant``'s modes)."""
        self.slots.write(index, scenario, plant)
        if self._force.shape[1] != self.slots.contact_int.shape[1]:
            self._force = np.zeros((self.n_envs, self.slots.contact_int.shape[1], 2))
        self._args = self._kernel_args()

    def start(self, mask: np.ndarray) -> None:
        """Zero the clock, the torques and the contact force of the envs of ``mask``."""
        self.substeps[mask] = 0
        self.u_commanded[mask] = 0.0
        self.u_delivered[mask] = 0.0
        self.tau_ext[mask] = 0.0

    def _kernel_args(self) -> tuple[np.ndarray, ...]:
        """The per-env arguments of :func:`advance`, in its order (the arrays, not copies)."""
        return (
            self.substeps, self.Q, self.V, self.u_commanded, *self.slots.arrays(),
            self.samples_q, self.samples_qd, self.n_done, self.u_delivered, self.fault_active,
            self.contact_active, self.tau_ext, self.terminated, self._U, self._force,
            self._saved,
        )  # fmt: skip


def step(model: EngineModel, data: EngineData, active: np.ndarray, repeat: int) -> None:
    """Advance the envs of ``active`` by up to ``repeat`` substeps under ``data.u_commanded``.

    The one call of the compiled :func:`advance`, for both envs (over numba's threads
    from :data:`flexarm_gym.dynamics.kernels.PARALLEL_MIN_ENVS` envs on: the same numbers, see
    :func:`advance_parallel`). Writes ``data``'s state, samples (rows 0 .. n_done of each
    active env) and ground truth.
    """
    if data.n_envs >= kernels.PARALLEL_MIN_ENVS:
        advance_parallel(*model.kernel_args, *data._args, repeat, active, kernels.CHUNK_ENVS)
    else:
        advance(*model.kernel_args, *data._args, repeat, active)


@nb.njit(cache=True, inline="always")
def _intermittent_on(t, start, period, duty):
    if duty >= 1.0:
        return True
    cycles = (t - start) / period
    frac = cycles - math.floor(cycles + _PHASE_TOL)
    return frac < duty - _PHASE_TOL


@nb.njit(cache=True)
def advance(
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
    substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved, repeat, active,
):  # fmt: skip
    """Advance every active env by up to ``repeat`` substeps of ``dt`` with its action held.

    Called by :func:`step` only, with the arrays of an :class:`EngineModel` (the plant
    constants stacked (P, ...): P = 1, one plant for every env, or P = N, one per env) and of
    an :class:`EngineData`, in that order.

    Per substep and env: the time is ``substep * dt``; the delivered torque is the env's
    faults composed in slot order on the commanded torque, clipped to ``limit``; contact
    forces follow their profiles at that time and are held over the substep; one RK4 step;
    then the state bounds (``bounds`` = max |theta_dot|, max |theta|, max |y_tip|; non-finite
    always) end the env's step as terminated. Writes the sensor samples (index 0 the state
    before the step), the number of substeps done, and the ground truth of the last substep.
    """
    n_env, nq = Q.shape
    n = nq - 2
    n_fault = fault_int.shape[1]
    n_contact = contact_int.shape[1]
    n_plant = scalars.shape[0]
    work = np.empty((5, nq))
    for e in range(n_env):
        n_substeps[e] = 0
        terminated[e] = False
        if not active[e]:
            continue  # its samples may hold another call's: leave them
        for i in range(nq):
            samples_q[e, 0, i] = Q[e, i]
            samples_qd[e, 0, i] = V[e, i]
    for j in range(repeat):
        for e in range(n_env):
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
            U[e, 0] = min(max(u0, -limit[0]), limit[0])
            U[e, 1] = min(max(u1, -limit[1]), limit[1])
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

        if n_plant == 1:
            _integrate(
                scalars[0], h[0], stiffness[0], damping[0], phi0p[0], N[0], Q, V, U,
                contact_int[:, :, 0], contact_float[:, :, _C_S], contact_phi, force, dt,
                work, True, True,
            )  # fmt: skip
        else:
            # One plant per env: each env is a batch of one with its own constants.
            for e in range(n_env):
                if not active[e] or terminated[e]:
                    continue
                _integrate(
                    scalars[e], h[e], stiffness[e], damping[e], phi0p[e], N[e], Q[e : e + 1],
                    V[e : e + 1], U[e : e + 1], contact_int[e : e + 1, :, 0],
                    contact_float[e : e + 1, :, _C_S], contact_phi[e : e + 1],
                    force[e : e + 1], dt, work, True, True,
                )  # fmt: skip

        for e in range(n_env):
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
            if abs(V[e, 0]) > bounds[0] or abs(V[e, 1]) > bounds[0]:
                ok = False
            if abs(Q[e, 0]) > bounds[1] or abs(Q[e, 1]) > bounds[1]:
                ok = False
            y_tip = 0.0
            plant = 0 if n_plant == 1 else e
            for i in range(n):
                y_tip += tip_output[plant, i] * Q[e, 2 + i]
            if not abs(y_tip) <= bounds[2]:
                ok = False
            if not ok:
                terminated[e] = True

    # Generalized force of the contacts held over the last substep, at the final configuration.
    for e in range(n_env):
        for i in range(nq):
            tau_ext[e, i] = 0.0
        if not active[e]:
            continue
        l1 = scalars[0 if n_plant == 1 else e, 0]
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
                a = Q[e, 0] + Q[e, 1]
                s1, c1, sa, ca = math.sin(th1), math.cos(th1), math.sin(a), math.cos(a)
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
def advance_parallel(
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
    substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved, repeat, active, chunk,
):  # fmt: skip
    """:func:`advance` of chunks of ``chunk`` envs, the chunks over numba's threads.

    The envs are independent and each chunk is :func:`advance` on the envs' own rows (of the
    plant constants too, with one plant per env), so every env gets the same arithmetic in
    the same order as in one serial call: the results are the same bit for bit whatever
    the number of threads or the chunk size.
    """
    n_env = Q.shape[0]
    per_env = scalars.shape[0] > 1  # one plant per env: its constants are rows of the chunk
    for c in nb.prange((n_env + chunk - 1) // chunk):
        a = c * chunk
        b = min(n_env, a + chunk)
        pa = a if per_env else 0
        pb = b if per_env else 1
        advance(
            scalars[pa:pb], h[pa:pb], stiffness[pa:pb], damping[pa:pb], phi0p[pa:pb],
            N[pa:pb], tip_output[pa:pb], limit, bounds, dt,
            substep[a:b], Q[a:b], V[a:b], u_commanded[a:b],
            fault_int[a:b], fault_float[a:b], latch[a:b], contact_int[a:b],
            contact_float[a:b], contact_phi[a:b],
            samples_q[a:b], samples_qd[a:b], n_substeps[a:b], u_delivered[a:b],
            fault_active[a:b], contact_active[a:b], tau_ext[a:b],
            terminated[a:b], U[a:b], force[a:b], saved[a:b], repeat, active[a:b],
        )  # fmt: skip
