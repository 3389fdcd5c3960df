"""Compiled (numba) kernels of the Flexarm dynamics, for the single and the vector env.

Same physics as :class:`flexarm_gym.dynamics.model.FlexarmModel` and
:func:`flexarm_gym.numpy_reference.integrators.rk4_step`, which stay the reference
(``tests/test_kernels.py`` cross-checks the two to 1e-12). The kernels exploit the structure of the
mass matrix (11),

    M = [[A(q), B(q)], [B(q)^T, I]],   B = [[h^T cos th2], [0]],

so the forward dynamics is a closed-form 2x2 Schur-complement solve, and the Coriolis vector
c(q, qd) and the momentum term S^T qd are written out in closed form from the only nonzero
partial derivatives dM/dtheta2 and dM/ddelta_k. Nothing is allocated per derivative
evaluation; an RK4 call allocates one small scratch array (once per call, shared by all envs
of a batch).

Every kernel takes the model's constants as a tuple of plain arrays, in the order of
:attr:`KernelModel.args` (numba cannot take the dataclass itself), then the state and the
contact slots, each a tuple. One step from rest with a push on the forearm, against the numpy
reference:

>>> import numpy as np
>>> from flexarm_gym.dynamics.kernels import pack_loads, pack_model, rk4_step
>>> from flexarm_gym.dynamics.model import FlexarmModel
>>> from flexarm_gym.numpy_reference.integrators import rk4_step as reference_step
>>> model = FlexarmModel()
>>> km = pack_model(model)
>>> u, push = np.array([0.5, -0.2]), [(2, 0.3, np.array([1.0, 0.0]))]
>>> link, s, phi, force = pack_loads(model, push)
>>> q, qd = np.zeros(model.nq), np.zeros(model.nq)
>>> rk4_step(km.args, (q, qd, u), (link, s, phi, force), 1e-3)  # in place on q and qd
>>> q_ref, qd_ref = reference_step(model, np.zeros(model.nq), np.zeros(model.nq), u, 1e-3, push)
>>> scale = np.abs(qd_ref).max()  # the same scheme: equal to round-off (tests/test_kernels.py)
>>> bool(scale > 0), bool(np.abs(qd - qd_ref).max() <= 1e-12 * scale)
(True, True)

Contacts are padded slots (C of them, C may be 0): ``link`` (C,) int64, 1 for the upper link
and 2 for the forearm (any other value, e.g. 0, marks an unused slot); ``s`` (C,) arc length
(m) on that link; ``phi`` (C, n) the forearm mode shapes phi_i(s) (``model.mode_shapes(s)``,
precomputed by the caller since s does not move; ignored for link 1); ``force`` (C, 2) the
world-frame force (N), held over the step. A zero force is an inactive slot and costs
nothing. The batched kernels take the same arrays with a leading env axis N.

Arrays must be float64 (int64 for ``link``) and C-contiguous: other dtypes or layouts make
numba compile another specialization (slow, once per process without cache) rather than fail.
Shapes are not checked inside the kernels (there is no bounds checking in compiled code);
:func:`pack_loads` builds consistent contact arrays.

Speed: measured figures are in the docs' speed guide (the tables ``flexarm-benchmark`` and
``speed_ab`` write). A single ``rk4_step`` call from Python costs mostly the unboxing of its
arguments, so the single env calls the engine with preallocated arrays and nothing else in
the way. The engine's step (``flexarm_gym.sim.engine.advance_rows``) integrates with
``series_trig`` (one libm sincos per step, not per stage) and skips the contact slots when
none acts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexarm_gym.dynamics.model import FlexarmModel

__all__ = [
    "KernelModel",
    "accelerations",
    "run_rows",
    "pack_loads",
    "model_views",
    "pack_model",
    "pack_models",
    "plant_tail",
    "PLANT_TAIL",
    "row_size",
    "rk4_step",
    "rk4_step_batch",
]

#: The one threshold of the batched kernels (the engine's, the task's, the monitor's and
#: the fused step's, all called through :func:`run_rows`): from this much work on, counted
#: in envs times the kernel's relative cost per env, they run the envs on numba's threads in
#: chunks; each env's arithmetic is the same as in one serial call, so the numbers do not
#: depend on the number of threads. Below, one serial call: a parallel region costs
#: microseconds to start on a quiet machine, and up to a scheduler time slice on a loaded one,
#: while waiting for the other thread (at load average 6 on 2 cores, N = 64 ran at 37k
#: env-steps/s in chunks on 2 threads and at about 100k in one serial call), more than what
#: sharing out 64 envs gains.
PARALLEL_MIN_ENVS = 256
#: Envs per chunk of a cost-1 kernel: large enough that a chunk's bookkeeping costs nothing
#: next to its work, small enough that the chunks share out evenly over the threads.
CHUNK_ENVS = 32


def run_rows(
    rows: Callable[..., None],
    chunked: Callable[..., None],
    n_envs: int,
    *args: object,
    cost: int = 1,
) -> None:
    """Run a batched kernel over envs 0 .. n_envs - 1: serially, or in chunks over threads.

    The one driver of every batched kernel. ``rows(a, b, *args)`` computes the envs a .. b - 1
    (called directly for the serial case: ``rows(0, n_envs, *args)``); ``chunked(n_envs,
    chunk, *args)`` is its small ``numba.prange`` wrapper, which calls ``rows`` on consecutive
    chunks of ``chunk`` envs. numba neither caches a kernel passed as an argument nor a closure
    factory's, so each row kernel has its own wrapper, compiled only when a batch first
    reaches the threshold.

    Args:
        rows: The row kernel.
        chunked: Its prange wrapper.
        n_envs: N.
        *args: The kernels' arguments after the row range (or the chunk size).
        cost: The kernel's work per env relative to the engine's step (the filter's is about
            8 times more: it goes parallel from 32 envs on, in chunks of 4).
    """
    if n_envs * cost >= PARALLEL_MIN_ENVS:
        chunked(n_envs, max(1, CHUNK_ENVS // cost), *args)
    else:
        rows(0, n_envs, *args)


# How numba's OpenMP threads wait between parallel regions is the user's choice
# (OMP_WAIT_POLICY, read when the thread pool starts). OpenMP's default spins a while, which
# is what a step's short regions want on a quiet machine: at load average 1.2 on 2 cores,
# N = 1024 on 2 threads ran at 1.50M env-steps/s spinning and 0.88M with PASSIVE (asleep
# between regions). On a loaded machine the spinning thread takes the core the main thread
# needs: at load average 7, 81k spinning, 505k PASSIVE, 389k on one thread.

# Below this |offset| (rad) _integrate takes a stage's cos and sin of theta2 from the step's by
# the angle sum (series of the offset to its 9th/10th power: the next term is under 1e-19 of
# it); a stage's offset is dt/2 or dt times a joint rate, far below for the env's rates.
_SMALL_ANGLE = 0.1
_I6, _I12, _I20, _I30, _I42, _I56, _I72, _I90 = (
    1.0 / 6.0,
    1.0 / 12.0,
    1.0 / 20.0,
    1.0 / 30.0,
    1.0 / 42.0,
    1.0 / 56.0,
    1.0 / 72.0,
    1.0 / 90.0,
)

# Indices into KernelModel.scalars.
_L1, _L2, _J1T, _J2T, _H3, _JD1, _JD2 = range(7)


# The one packing of a model's constants (the "model" of a model/data pair): a flat float64
# row, [scalars (7), h (n), stiffness (n), damping (n), phi0p (n), N (n n), tip_output (n)].
# The engine, the monitor and the filter all take a stack of these rows (P, row_size(n)) and
# view the fields with model_views; KernelModel names them for the six-array public kernels.
# A flat buffer because numba unboxes it cheapest (scripts/kernel_args_benchmark.py: 0.9 us
# against 1.4 us for a record array and 19-23 us for a NamedTuple of arrays).


def row_size(n_modes: int) -> int:
    """Length of a packed model row of ``n_modes`` assumed modes: 7 + 5 n + n^2."""
    return 7 + 5 * n_modes + n_modes * n_modes


@register_jitable
def model_views(models, plant, n):
    """The fields of row ``plant`` of packed models (P, row_size(n)), as views.

    Returns:
        ``(scalars, h, stiffness, damping, phi0p, N, tip_output)``: (7,), (n,) x 4, (n, n),
        (n,).
    """
    row = models[plant]
    o = 7 + 4 * n
    return (
        row[0:7],
        row[7 : 7 + n],
        row[7 + n : 7 + 2 * n],
        row[7 + 2 * n : 7 + 3 * n],
        row[7 + 3 * n : o],
        row[o : o + n * n].reshape((n, n)),
        row[o + n * n : o + n * n + n],
    )


class KernelModel:
    """The constants of a :class:`FlexarmModel` packed for the compiled kernels.

    One flat row (:attr:`row`, the layout of :func:`row_size`) and read-only views of its
    fields. The arrays are shared by every call and must not drift from the model they were
    packed from.

    Attributes:
        row: The packed row, float64 (row_size(n),), read-only.
        scalars: ``[l1, l2, J1t, J2t, h3, joint_damping1, joint_damping2]``, float64 (7,).
        h: Couplings h_i of theta1 with the modes, (n,).
        stiffness: Modal stiffnesses omega_i^2, (n,).
        damping: Modal damping 2 zeta_i omega_i, (n,).
        phi0p: Mode slopes at the hub phi_i'(0), (n,) (input matrix G of the motor 2 torque).
        N: Deflection mass matrix of the exact-kinematics term, (n, n); zeros unless the model
            has ``exact_kinetic_energy``.
        tip_output: y_tip = tip_output . delta, (n,).
    """

    def __init__(self, row: np.ndarray, n_modes: int) -> None:
        self.row = row
        n = n_modes
        o = 7 + 4 * n
        self.scalars = row[0:7]
        self.h = row[7 : 7 + n]
        self.stiffness = row[7 + n : 7 + 2 * n]
        self.damping = row[7 + 2 * n : 7 + 3 * n]
        self.phi0p = row[7 + 3 * n : o]
        self.N = row[o : o + n * n].reshape(n, n)
        self.tip_output = row[o + n * n :]

    @property
    def n_modes(self) -> int:
        """Number of assumed modes n."""
        return self.h.shape[0]

    @property
    def nq(self) -> int:
        """Number of generalized coordinates, 2 + n."""
        return 2 + self.h.shape[0]

    @property
    def args(self) -> tuple[np.ndarray, ...]:
        """The leading arguments of every kernel: (scalars, h, stiffness, damping, phi0p, N)."""
        return (self.scalars, self.h, self.stiffness, self.damping, self.phi0p, self.N)


def pack_model(model: FlexarmModel) -> KernelModel:
    """Copy the constants of ``model`` into the one packed row the kernels take.

    Args:
        model: The model; its K, D, G and deflection_mass define the kernel physics.

    Returns:
        The packed constants (a read-only, C-contiguous float64 row and views of it).
    """
    n = model.n_modes
    row = np.concatenate(
        [
            [model.l1, model.l2, model.J1t, model.J2t, model.h3, *model.joint_damping],
            np.ravel(model.h),
            # Taken from the model's matrices, not recomputed, so the two cannot disagree.
            np.diag(model.K)[2:],
            np.diag(model.D)[2:],
            model.G[2:, 1],
            np.ravel(model.deflection_mass),
            np.array(model.phil) / model.l2 - np.array(model.phi0p),
        ]
    ).astype(np.float64)
    assert row.shape == (row_size(n),)
    row = np.ascontiguousarray(row)
    row.setflags(write=False)
    return KernelModel(row, n)


def pack_models(models: Sequence[FlexarmModel]) -> np.ndarray:
    """The packed rows of ``models`` stacked, (P, row_size(n)) float64.

    Writable: a plant's row may be replaced at a reset.
    """
    return np.ascontiguousarray(np.stack([pack_model(m).row for m in models]))


# The plant's realism after its model row in the engine's rows (EngineModel.models): what
# the plant has and no monitor's model knows of (flexarm_gym.dynamics.plant_realism). The
# monitor's and the filter's rows stop at row_size(n).
#: Offsets in the tail: friction (2, 5) joint-major (b, F_c, F_s, v_s, eps), its on flag, the
#: lag's on flag, its coefficients a = exp(-omega_a dt) (2,), the delay in substeps.
T_FRICTION, T_HAS_FRICTION, T_HAS_LAG, T_LAG, T_DELAY = 0, 10, 11, 12, 14
#: Length of the tail.
PLANT_TAIL = 15


def plant_tail(friction: np.ndarray | None, lag: np.ndarray | None, delay: int) -> np.ndarray:
    """The realism tail of a plant's engine row, (:data:`PLANT_TAIL`,) float64.

    Args:
        friction: :meth:`JointFriction.packed` (2, 5), or None (no friction).
        lag: The lag coefficients a = exp(-omega_a dt) (2,), or None (no lag).
        delay: The transport delay (substeps), >= 0.

    Returns:
        The tail; all zeros when every option is off.
    """
    tail = np.zeros(PLANT_TAIL)
    if friction is not None:
        tail[T_FRICTION:T_HAS_FRICTION] = np.asarray(friction, dtype=float).reshape(10)
        tail[T_HAS_FRICTION] = 1.0
    if lag is not None:
        tail[T_HAS_LAG] = 1.0
        tail[T_LAG : T_LAG + 2] = np.asarray(lag, dtype=float).reshape(2)
    tail[T_DELAY] = float(delay)
    return tail


def pack_loads(
    model: FlexarmModel,
    loads: Sequence[tuple[int, float, np.ndarray]],
    slots: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Build the padded contact arrays (link, s, phi, force) of ``loads`` for the kernels.

    Args:
        model: The model (for its mode shapes).
        loads: ``(link, s, force)`` triples, as
            :data:`flexarm_gym.numpy_reference.integrators.Load`.
        slots: Number of slots C (default ``len(loads)``); unused slots get link 0 and a zero
            force.

    Returns:
        ``link`` (C,) int64, ``s`` (C,), ``phi`` (C, n) and ``force`` (C, 2) float64.

    Raises:
        ValueError: If there are more loads than slots, or a link or arc length is invalid.
    """
    slots = len(loads) if slots is None else slots
    if len(loads) > slots:
        raise ValueError(f"pack_loads: {len(loads)} loads do not fit in {slots} slots")
    link = np.zeros(slots, dtype=np.int64)
    s = np.zeros(slots)
    phi = np.zeros((slots, model.n_modes))
    force = np.zeros((slots, 2))
    for i, (link_i, s_i, force_i) in enumerate(loads):
        model.jacobian(np.zeros(model.nq), link_i, s_i)  # validates link and arc length
        link[i] = link_i
        s[i] = s_i
        if link_i == 2:
            phi[i] = model.mode_shapes(s_i)
        force[i] = np.asarray(force_i, dtype=float).reshape(2)
    return link, s, phi, force


# ---------------------------------------------------------------------------- compiled core
#
# Why one flat loop per kernel rather than small composable functions: numba reference-counts
# every array view it creates (q[e], work[0]) and every array handed to another function,
# even an inlined one, with an atomic increment and decrement each. At ~15 arrays per
# derivative evaluation that cost a third of the run time, so the private kernels below
# loop over all rows of whole arrays with no calls and no views inside; the callers call
# them once per batch of rows (a substep of the engine, a sample of the filter), and the
# single-env ones view their 1-D arguments as a batch of one (``q[None]``, cheaper than
# reshape), so the reference counting happens once per call.
#
# Why compiled functions of their own, not inlined at numba's level (``inline="always"``):
# numba inlines by copying the callee's untyped IR into every caller and typing it there
# again, which cost more compile time than the callee's own compilation (the integrator
# inlined into the engine's step: 1.4 s of inlining on top of typing and lowering it again);
# called, it is compiled once per signature, and LLVM may still inline a small callee.


# Inlined at numba's level: its joint offset is a literal at each call site, which would
# compile it once per joint as a function of its own.
@nb.njit(cache=True, inline="always")
def _friction_torque(friction, o, rate):
    """tau_f(rate) of the joint whose constants b, F_c, F_s, v_s, eps start at friction[o].

    The compiled form of :meth:`flexarm_gym.dynamics.plant_realism.JointFriction.torque`, in
    the same order of operations.
    """
    ratio = rate / friction[o + 3]
    level = friction[o + 1] + friction[o + 2] * math.exp(-(ratio * ratio))
    return friction[o] * rate + level * math.tanh(rate / friction[o + 4])


@register_jitable
def lag_update(a, x, u):
    """The first-order actuator lag's next state over one sample of the input ``u`` held.

    Exact for the held input, with ``a = exp(-bandwidth dt)``
    (:func:`flexarm_gym.dynamics.plant_realism.lag_coefficient`): the one law of the plant's
    actuator in the engine and of the monitor's nominal actuator.
    """
    return a * x + (1.0 - a) * u


@nb.njit(cache=True, inline="always")
def _integrate(model, state, loads, dt, work, rk4, series_trig):
    """:func:`_integrate_plant` without joint friction (the models of the monitor and filter)."""
    _integrate_plant(model, state, loads, dt, work, rk4, series_trig, None)


@nb.njit(cache=True)
def _integrate_plant(model, state, loads, dt, work, rk4, series_trig, friction):
    """One RK4 step of every row of Q, V in place; with ``rk4`` False, qdd into work[4].

    The arguments, by group: ``model`` is a packed model's arrays in the order of
    :func:`model_views` (``scalars, h, stiffness, damping, phi0p, N``; a trailing tip output
    is not read); ``state`` is ``(Q, V, U)``, the configurations and velocities (N, nq),
    advanced in place, and the motor torques (N, 2) held over the step; ``loads`` is the
    contact slots ``(link, s, phi, force)``, (N, C) int64, (N, C), (N, C, n) and (N, C, 2)
    (:func:`pack_loads` of each env; a zero force is an inactive slot).

    With ``friction`` (the plant's joint friction: the 10 constants of :data:`PLANT_TAIL`'s
    friction block) the friction torques are re-evaluated at every stage from the stage's joint
    rates, ``theta1dot`` and ``G[:, 1] . qd``, and enter where the motor torques do. With
    ``friction`` None the arithmetic is exactly the frictionless one, and numba prunes the
    friction branch before typing it (``friction is not None`` on an argument of type none), so
    a frictionless caller does not compile it.

    With ``series_trig`` the later stages' cos and sin of theta2 come from the step's by the
    angle sum and a series, and the 2x2 solve takes one division (the engine's step, almost
    twice as fast, the same to about 1e-16); without, from libm at every stage (the filter's
    prediction, whose central-difference Jacobian divides each rounding by its 1e-6 step:
    the numpy filter it is held to, to 1e-12, evaluates libm's values).

    ``work`` (5, nq) is scratch, by row: 0 the stage configuration, 1 the stage velocity (the
    stage's dq/dt), 2 and 3 the sums k1 + 2 k2 + 2 k3 (+ k4) of dq/dt and qdd, accumulated in
    the reference's order, and 4 the stage acceleration. Without ``rk4`` Q must have one row.
    """
    scalars, h, stiffness, damping, phi0p, N = model[:6]
    Q, V, U = state
    link, s, phi, force = loads
    n_env = Q.shape[0]
    nq = Q.shape[1]
    n = nq - 2
    half = 0.5 * dt
    sixth = dt / 6.0
    l1 = scalars[_L1]
    J1t = scalars[_J1T]
    J2t = scalars[_J2T]
    h3 = scalars[_H3]
    jd1 = scalars[_JD1]
    jd2 = scalars[_JD2]
    hh = 0.0
    for k in range(n):
        hh += h[k] * h[k]
    n_stages = 4 if rk4 else 1
    for e in range(n_env):
        u0 = U[e, 0]
        u1 = U[e, 1]
        for i in range(nq):
            work[0, i] = Q[e, i]
            work[1, i] = V[e, i]
        # Whether a contact slot acts (the forces are held over the step): most envs have
        # none, and skipping the slots' loop in every stage then made the step 1.5x faster.
        loaded = False
        for c in range(link.shape[1]):
            lk = link[e, c]
            if (force[e, c, 0] != 0.0 or force[e, c, 1] != 0.0) and (lk == 1 or lk == 2):
                loaded = True
        offset = 0.0  # the stage's theta2 minus the step's: 0, then half V, half k2, dt k3
        for stage in range(n_stages):
            # ---- qdd of (work[0], work[1]) into work[4]
            th1 = work[0, 0]
            th2 = work[0, 1]
            if stage == 0:
                c2_step = math.cos(th2)
                s2_step = math.sin(th2)
                c2 = c2_step
                s2 = s2_step
            elif series_trig and abs(offset) <= _SMALL_ANGLE:
                # The later stages' theta2 is the step's plus a small offset: its cosine and
                # sine by the angle sum, those of the offset by their series (exact to
                # rounding below _SMALL_ANGLE), without the libm calls that were a third of
                # the step. The same to 1e-15 of the libm values (tests/test_kernels.py).
                d2 = offset * offset
                sin_d = offset * (
                    1.0 - d2 * _I6 * (1.0 - d2 * _I20 * (1.0 - d2 * _I42 * (1.0 - d2 * _I72)))
                )
                cos_d = 1.0 - d2 * 0.5 * (
                    1.0 - d2 * _I12 * (1.0 - d2 * _I30 * (1.0 - d2 * _I56 * (1.0 - d2 * _I90)))
                )
                c2 = c2_step * cos_d - s2_step * sin_d
                s2 = s2_step * cos_d + c2_step * sin_d
            else:
                c2 = math.cos(th2)
                s2 = math.sin(th2)
            w1 = work[1, 0]
            w2 = work[1, 1]
            W = w1 + w2  # absolute rotation rate of the forearm root

            # Generalized force G u + sum J^T F; its modal part accumulates in work[4, 2:].
            tau0 = u0
            tau1 = u1
            if friction is not None:
                # Friction acts where the motors do: on joint 1's rate and on the rate motor 2
                # works at (the hub's relative rotation, G[:, 1] . qd).
                rate2 = w2
                for i in range(n):
                    rate2 += phi0p[i] * work[1, 2 + i]
                tau0 -= _friction_torque(friction, 0, w1)
                tau1 -= _friction_torque(friction, 5, rate2)
            for i in range(n):
                work[4, 2 + i] = phi0p[i] * tau1
            have_trig = False
            s1 = c1 = sa = ca = 0.0
            for c in range(link.shape[1] if loaded else 0):
                fx = force[e, c, 0]
                fy = force[e, c, 1]
                lk = link[e, c]
                if (fx == 0.0 and fy == 0.0) or (lk != 1 and lk != 2):
                    continue
                if not have_trig:
                    # Only with an active contact: most steps of most envs have none.
                    s1 = math.sin(th1)
                    c1 = math.cos(th1)
                    sa = math.sin(th1 + th2)
                    ca = math.cos(th1 + th2)
                    have_trig = True
                if lk == 1:
                    tau0 += s[e, c] * (-s1 * fx + c1 * fy)
                    continue
                w = 0.0  # forearm deflection at the contact
                for i in range(n):
                    w += phi[e, c, i] * work[0, 2 + i]
                sc = s[e, c]
                g1 = (-sc * sa - w * ca) * fx + (sc * ca - w * sa) * fy
                tau1 += g1
                tau0 += g1 + l1 * (-s1 * fx + c1 * fy)
                normal = -sa * fx + ca * fy  # force across the forearm
                for i in range(n):
                    work[4, 2 + i] += phi[e, c, i] * normal

            # One pass over the modes: H = h.delta, Hd = h.deltad, E = delta^T N delta,
            # Ed = 2 deltad^T N delta, and the modal right-hand side, which (M_deltadelta = I)
            # needs nothing from the other modes but (N delta)_k:
            #   c_k = h_k s2 th1d^2 - (N delta)_k (th1d + th2d)^2.
            H = Hd = E = Ed = h_rhs = 0.0
            for k in range(n):
                dk = work[0, 2 + k]
                ddk = work[1, 2 + k]
                Nd_k = 0.0
                for j in range(n):
                    Nd_k += N[k, j] * work[0, 2 + j]
                H += h[k] * dk
                Hd += h[k] * ddk
                E += dk * Nd_k
                Ed += 2.0 * ddk * Nd_k
                c_k = h[k] * s2 * w1 * w1 - Nd_k * W * W
                rhs_k = work[4, 2 + k] - c_k - stiffness[k] * dk - damping[k] * ddk
                work[4, 2 + k] = rhs_k
                h_rhs += h[k] * rhs_k

            # Joint Coriolis terms, from Mdot qd - (1/2)[qd^T dM/dq_k qd]_k with
            # P = h3 s2 + H c2:  c0 = -P th2d (2 th1d + th2d) + W (Ed - 2 s2 Hd),
            # c1 = P th1d^2 + Ed W.
            P = h3 * s2 + H * c2
            cor0 = -P * w2 * (2.0 * w1 + w2) + W * (Ed - 2.0 * s2 * Hd)
            cor1 = P * w1 * w1 + Ed * W
            rhs0 = tau0 - cor0 - jd1 * w1
            rhs1 = tau1 - cor1 - jd2 * w2
            m01 = J2t + h3 * c2 - H * s2 + E
            m11 = J2t + E
            m00 = J1t + J2t + 2.0 * h3 * c2 - 2.0 * H * s2 + E
            # Schur complement A - B B^T of M_deltadelta = I: only its (0, 0) entry differs
            # from A, then a 2x2 solve and back-substitution for the modes.
            s00 = m00 - c2 * c2 * hh
            r0 = rhs0 - c2 * h_rhs
            det = s00 * m11 - m01 * m01
            if series_trig:
                inv_det = 1.0 / det  # one division for both
                a0 = (m11 * r0 - m01 * rhs1) * inv_det
                a1 = (s00 * rhs1 - m01 * r0) * inv_det
            else:
                a0 = (m11 * r0 - m01 * rhs1) / det
                a1 = (s00 * rhs1 - m01 * r0) / det
            work[4, 0] = a0
            work[4, 1] = a1
            for k in range(n):
                work[4, 2 + k] -= h[k] * c2 * a0
            if not rk4:
                break

            # ---- RK4 bookkeeping: stages 2 and 3 have weight 2, stage 3 feeds a full step
            if stage == 0:
                offset = half * V[e, 1]
                for i in range(nq):
                    work[2, i] = V[e, i]
                    work[3, i] = work[4, i]
                    work[0, i] = Q[e, i] + half * V[e, i]
                    work[1, i] = V[e, i] + half * work[4, i]
            elif stage < 3:
                step = half if stage == 1 else dt
                offset = step * work[1, 1]
                for i in range(nq):
                    work[2, i] += 2.0 * work[1, i]
                    work[3, i] += 2.0 * work[4, i]
                    work[0, i] = Q[e, i] + step * work[1, i]  # this stage's velocity...
                    work[1, i] = V[e, i] + step * work[4, i]  # ...before it is overwritten
            else:
                for i in range(nq):
                    Q[e, i] += sixth * (work[2, i] + work[1, i])
                    V[e, i] += sixth * (work[3, i] + work[4, i])


@nb.njit(cache=True)
def _momentum_rows(scalars, h, N, Q, V, beta, p):
    """S^T qd into beta and M qd into p, row by row; either may have no rows (then skipped)."""
    n = Q.shape[1] - 2
    J1t = scalars[_J1T]
    J2t = scalars[_J2T]
    h3 = scalars[_H3]
    want_beta = beta.shape[0] > 0
    want_p = p.shape[0] > 0
    for e in range(Q.shape[0]):
        c2 = math.cos(Q[e, 1])
        s2 = math.sin(Q[e, 1])
        w1 = V[e, 0]
        w2 = V[e, 1]
        W = w1 + w2
        H = Hd = E = 0.0
        for k in range(n):
            Nd_k = 0.0
            for j in range(n):
                Nd_k += N[k, j] * Q[e, 2 + j]
            H += h[k] * Q[e, 2 + k]
            Hd += h[k] * V[e, 2 + k]
            E += Q[e, 2 + k] * Nd_k
            if want_beta:
                # (1/2) qd^T dM/ddelta_k qd
                beta[e, 2 + k] = -h[k] * s2 * w1 * W + Nd_k * W * W
            if want_p:
                p[e, 2 + k] = h[k] * c2 * w1 + V[e, 2 + k]
        if want_beta:
            beta[e, 0] = 0.0  # M does not depend on theta1
            beta[e, 1] = -w1 * ((h3 * s2 + H * c2) * W + s2 * Hd)
        if want_p:
            m01 = J2t + h3 * c2 - H * s2 + E
            m00 = J1t + J2t + 2.0 * h3 * c2 - 2.0 * H * s2 + E
            p[e, 0] = m00 * w1 + m01 * w2 + c2 * Hd
            p[e, 1] = m01 * w1 + (J2t + E) * w2


# ---------------------------------------------------------------------------- public kernels
#
# Each takes the three groups of the integrator (D1): the model's arrays (KernelModel.args),
# the state (q, qd, u) and the contact slots (pack_loads), not their 13 arrays one by one.
_Model = tuple[np.ndarray, ...]
_State = tuple[np.ndarray, np.ndarray, np.ndarray]
_Loads = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@nb.njit(cache=True)
def accelerations(model: _Model, state: _State, loads: _Loads, out_qdd: np.ndarray) -> None:
    """Write qdd = M^-1 (G u + sum J^T F - c - K q - D qd) into ``out_qdd`` (nq,).

    The arguments are :func:`rk4_step`'s (``qd`` is not changed).
    """
    q, qd, u = state
    link, s, phi, force = loads
    work = np.empty((5, q.shape[0]))
    one_env = (link[None], s[None], phi[None], force[None])
    _integrate(model, (q[None], qd[None], u[None]), one_env, 0.0, work, False, False)
    out_qdd[:] = work[4]


@nb.njit(cache=True)
def rk4_step(model: _Model, state: _State, loads: _Loads, dt: float) -> None:
    """Advance one classical RK4 step of length ``dt``, **in place** on ``q`` and ``qd``.

    Same scheme as :func:`flexarm_gym.numpy_reference.integrators.rk4_step`: ``u`` and the contact
    forces are held over the step; their generalized force J(q)^T F is re-evaluated at every stage.

    Args:
        model: ``KernelModel.args``: ``(scalars, h, stiffness, damping, phi0p, N)``, (7,),
            (n,) x 4 and (n, n).
        state: ``(q, qd, u)``: the configuration and the velocity (nq,), overwritten with
            those at t + dt, and the motor torques (2,) (N m).
        loads: The contact slots ``(link, s, phi, force)`` of :func:`pack_loads`: links (C,)
            int64 (1, 2, or anything else for an unused slot), arc lengths on their links (m)
            (C,), forearm mode shapes phi_i(s) (C, n), world-frame forces (N) (C, 2), held
            over the step (zero: inactive).
        dt: Step length (s).
    """
    q, qd, u = state
    link, s, phi, force = loads
    work = np.empty((5, q.shape[0]))
    one_env = (link[None], s[None], phi[None], force[None])
    _integrate(model, (q[None], qd[None], u[None]), one_env, dt, work, True, False)


@nb.njit(cache=True)
def rk4_step_batch(model: _Model, state: _State, loads: _Loads, dt: float) -> None:
    """:func:`rk4_step` of N envs at once: ``state`` and ``loads`` with a leading env axis.

    A serial loop over the envs (one core); each env gets exactly :func:`rk4_step`, with the
    same ``model`` and ``dt``.
    """
    work = np.empty((5, state[0].shape[1]))
    _integrate(model, state, loads, dt, work, True, False)
