"""The compiled simulation engine shared by the single and the vector Flexarm env.

One implementation of the physics step (fault model, contact forces, RK4 substeps, state
bounds) for N envs at once (the single env is N = 1); the monitor's compiled loop is in
:mod:`flexarm_gym.monitor`. The pure-Python reference of each part stays where it was written
first, and the tests cross-check the two: :class:`flexarm_gym.scenario.FaultRuntime` and
:meth:`Scenario.contact_loads` for the disturbances, :func:`flexarm_gym.integrators.rk4_step`
for the integrator.

Scenarios are compiled into padded slot arrays (:class:`ScenarioSlots`): F fault slots and C
contact slots per env, in list order (list order is the composition order of the faults of a
joint). Kind 0 marks an empty slot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from flexarm_gym.kernels import _integrate
from flexarm_gym.model import FlexarmModel
from flexarm_gym.scenario import CONTACT_PROFILES, FAULT_KINDS, Scenario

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


@nb.njit(cache=True, inline="always")
def _intermittent_on(t, start, period, duty):
    if duty >= 1.0:
        return True
    cycles = (t - start) / period
    frac = cycles - math.floor(cycles + _PHASE_TOL)
    return frac < duty - _PHASE_TOL


@nb.njit(cache=True)
def advance(
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt, repeat,
    active, substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved,
):  # fmt: skip
    """Advance every active env by up to ``repeat`` substeps of ``dt`` with its action held.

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

        _integrate(
            scalars, h, stiffness, damping, phi0p, N, Q, V, U, contact_int[:, :, 0],
            contact_float[:, :, _C_S], contact_phi, force, dt, np.empty((5, nq)), True,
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
            for i in range(n):
                y_tip += tip_output[i] * Q[e, 2 + i]
            if not abs(y_tip) <= bounds[2]:
                ok = False
            if not ok:
                terminated[e] = True

    # Generalized force of the contacts held over the last substep, at the final configuration.
    l1 = scalars[0]
    for e in range(n_env):
        for i in range(nq):
            tau_ext[e, i] = 0.0
        if not active[e]:
            continue
        th1 = Q[e, 0]
        a = Q[e, 0] + Q[e, 1]
        s1, c1, sa, ca = math.sin(th1), math.cos(th1), math.sin(a), math.cos(a)
        for c in range(n_contact):
            fx = force[e, c, 0]
            fy = force[e, c, 1]
            link = contact_int[e, c, 0]
            if (fx == 0.0 and fy == 0.0) or link == 0:
                continue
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
