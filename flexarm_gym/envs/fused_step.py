"""One compiled call per vector-env step: engine, monitor and task, chunk by chunk.

The vector env's usual control period (every env a whole period left, the measured state
fed to the monitor, no sensor noise or sensor faults, a built-in reference) needs three
batched kernels in a row: the engine's :func:`flexarm_gym.sim.engine.advance_rows`, the monitor's
residual and sensor check (:func:`flexarm_gym.monitor.core.residual_rows`) and the task's
measurements, observation and reward (:func:`flexarm_gym.sim.task.task_rows`). Run
one after the other over numba's threads, each is a parallel region of its own, with the threads
started and joined three times per step and the Python calls in between. Here each chunk of
envs runs the three in turn, then writes its entries of the step's info record
(:func:`write_info_rows`: the info's arrays are views of one fresh record, not a copy each),
and the chunks run over the threads in one parallel region.

Nothing is computed differently: every env gets the same kernels on its own rows, in the
same order as in the separate calls, so the numbers are the same bit for bit (the tests
compare the two, on 1 and 2 threads). What is not in the usual case (sensor noise, sensor
faults, the observer, a user's reference, an episode end inside a control period) goes
through the separate calls, which compute it.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexarm_gym.dynamics import kernels
from flexarm_gym.monitor.core import monitor_layout, residual_rows
from flexarm_gym.sim.engine import advance_rows, data_views, flag_views
from flexarm_gym.sim.task import task_rows, task_views

__all__ = [
    "INFO_BOOL_KEYS",
    "NO_MONITOR",
    "InfoLayout",
    "fused_step",
    "info_float_keys",
    "info_layout",
    "write_info_rows",
]


class InfoLayout(NamedTuple):
    """Where each key's block of the vector env's step info starts in its two flat records.

    The step's info arrays are views of one fresh float record and one fresh bool record,
    a block per key in this order: a key of width w >= 2 is an (N, w) C-contiguous block, a
    key of width 1 an (N,) one. The float keys (``time`` .. ``sensor_detection_time``, the
    monitor's from ``residual_full`` on) end at ``float_size``, the bool keys at
    ``bool_size`` (without the monitor the records end at ``residual_full`` and
    ``residual_exceeds``). Placed by :func:`info_layout`, which both the kernels and the
    vector env read.
    """

    time: int
    q: int
    qd: int
    theta_c: int
    theta_c_ref: int
    y_tip: int
    u_commanded: int
    u_delivered: int
    tau_ext: int
    reward_tracking: int
    reward_effort: int
    sensor_readings: int
    sensor_readings_true: int
    residual_full: int
    threshold: int
    residual_uncertainty: int
    residual_peak: int
    joint_detection_times: int
    first_detection_time: int
    sensor_residual: int
    sensor_detection_time: int
    float_size: int
    fault_active: int
    contact_active: int
    sensor_fault_active: int
    residual_exceeds: int
    detected: int
    observer_diverged: int
    bool_size: int


#: The float keys of the info record and the bool keys (the fields of :class:`InfoLayout`
#: before ``float_size`` and between it and ``bool_size``), and where the monitor's begin.
_FLOAT_KEYS = InfoLayout._fields[: InfoLayout._fields.index("float_size")]
_BOOL_KEYS = InfoLayout._fields[len(_FLOAT_KEYS) + 1 : -1]
_MONITOR_FLOAT, _MONITOR_BOOL = (
    _FLOAT_KEYS.index("residual_full"),
    _BOOL_KEYS.index("residual_exceeds"),
)


@register_jitable
def info_layout(n_envs: int, nq: int) -> InfoLayout:
    """The :class:`InfoLayout` of N envs with nq coordinates (the monitor's keys included)."""
    n = n_envs
    time = 0
    q = time + n
    qd = q + n * nq
    theta_c = qd + n * nq
    theta_c_ref = theta_c + 2 * n
    y_tip = theta_c_ref + 2 * n
    u_commanded = y_tip + n
    u_delivered = u_commanded + 2 * n
    tau_ext = u_delivered + 2 * n
    reward_tracking = tau_ext + n * nq
    reward_effort = reward_tracking + n
    sensor_readings = reward_effort + n
    sensor_readings_true = sensor_readings + 5 * n
    # The monitor core's fields (its StateLayout: residual .. first_detection), then the
    # sensor check's.
    residual_full = sensor_readings_true + 5 * n
    threshold = residual_full + n * nq
    residual_uncertainty = threshold + 2 * n
    residual_peak = residual_uncertainty + 2 * n
    joint_detection_times = residual_peak + 2 * n
    first_detection_time = joint_detection_times + 2 * n
    sensor_residual = first_detection_time + n
    sensor_detection_time = sensor_residual + 3 * n
    float_size = sensor_detection_time + n
    fault_active = 0
    contact_active = fault_active + 2 * n
    sensor_fault_active = contact_active + 2 * n
    residual_exceeds = sensor_fault_active + 5 * n
    detected = residual_exceeds + 2 * n
    observer_diverged = detected + n
    bool_size = observer_diverged + n
    return InfoLayout(
        time,
        q,
        qd,
        theta_c,
        theta_c_ref,
        y_tip,
        u_commanded,
        u_delivered,
        tau_ext,
        reward_tracking,
        reward_effort,
        sensor_readings,
        sensor_readings_true,
        residual_full,
        threshold,
        residual_uncertainty,
        residual_peak,
        joint_detection_times,
        first_detection_time,
        sensor_residual,
        sensor_detection_time,
        float_size,
        fault_active,
        contact_active,
        sensor_fault_active,
        residual_exceeds,
        detected,
        observer_diverged,
        bool_size,
    )


def _blocks(keys: tuple[str, ...], n_envs: int, nq: int, end: int) -> list[tuple[str, int, int]]:
    """(key, start, end) of each of ``keys`` (consecutive fields of the layout), then ``end``."""
    at = info_layout(n_envs, nq)
    starts = [getattr(at, key) for key in keys] + [end]
    return [(key, starts[i], starts[i + 1]) for i, key in enumerate(keys)]


def info_blocks(
    n_envs: int, nq: int, monitor: bool
) -> tuple[list[tuple[str, int, int, int]], list[tuple[str, int, int, int]]]:
    """(key, start, end, width) of each float and each bool key's block, in record order.

    Width 0 marks an (N,) entry. Without the monitor the records hold the env's keys only.
    """
    at = info_layout(n_envs, nq)
    floats = _FLOAT_KEYS if monitor else _FLOAT_KEYS[:_MONITOR_FLOAT]
    bools = _BOOL_KEYS if monitor else _BOOL_KEYS[:_MONITOR_BOOL]
    float_end = at.float_size if monitor else at.residual_full
    bool_end = at.bool_size if monitor else at.residual_exceeds
    out = []
    for keys, end in ((floats, float_end), (bools, bool_end)):
        blocks = _blocks(keys, n_envs, nq, end)
        out.append([(k, a, b, 0 if b - a == n_envs else (b - a) // n_envs) for k, a, b in blocks])
    return out[0], out[1]


def info_float_keys(nq: int, monitor: bool) -> list[tuple[str, int]]:
    """The float keys of the vector env's step info and their widths (0: (N,)), in order.

    From :func:`info_layout` (:func:`write_info_rows` writes each env's entries; the reward
    terms are left to the caller). One fresh record per step, so nothing returned is
    changed afterwards.
    """
    return [(key, width) for key, _, _, width in info_blocks(1, nq, monitor)[0]]


#: The bool keys of the step info and their widths (0: an (N,) entry), in record order
#: (a flat bool record, as the float one); the last three only with the monitor.
INFO_BOOL_KEYS = tuple((key, width) for key, _, _, width in info_blocks(1, 3, True)[1])

#: The monitor arguments (:meth:`flexarm_gym.monitor.core.MonitorCore.kernel_arrays`) of a
#: vector env without a monitor: typed as a monitor's, never read (its state has no column).
NO_MONITOR = (np.zeros((1, 1)), np.zeros(1), np.zeros(5, dtype=np.int64), None, np.zeros((1, 0)))


@nb.njit(cache=True)
def _copy_rows(src, a, b, record, base):
    """Rows a .. b - 1 of the C-contiguous (N, w) ``src`` into its block at ``base``.

    An element loop, not a slice assignment: that one would compile numba's shape-mismatch
    error message (its string formatting), seconds of a cold start for nothing.
    """
    flat = src.reshape(-1)
    w = flat.shape[0] // src.shape[0]
    for i in range(a * w, b * w):
        record[base + i] = flat[i]


@nb.njit(cache=True)
def _copy_columns(src, a, b, width, record, base):
    """The first ``width`` columns of rows a .. b - 1 of ``src`` (N, w) into an (N, width) block."""
    for e in range(a, b):
        for i in range(width):
            record[base + e * width + i] = src[e, i]


@nb.njit(cache=True)
def write_info_rows(a, b, e_consts, e_data, task, measured, sensor_active, monitor, record, flags):
    """Envs ``a`` .. ``b - 1``'s entries of the step info's ``record`` and ``flags``.

    In the blocks of :func:`info_layout` (the reward blocks are not written). ``e_consts``
    and ``e_data`` are the engine's constants and buffers
    (:attr:`flexarm_gym.sim.engine.EngineData.buffers`), ``task`` a
    :class:`flexarm_gym.sim.task.TaskData` buffer (the outputs and reference), ``measured``
    (N, 5) the sensor readings and ``sensor_active`` (N, 5) the sensor faults acting;
    ``monitor`` is :meth:`flexarm_gym.monitor.core.MonitorCore.kernel_arrays` (or
    :data:`NO_MONITOR`: then the monitor's keys are not written). A step not taken fused
    calls it from Python on (0, N): the row range as plain ints (a literal 0 in a compiled
    caller would compile it once more).
    """
    floats, ints, e_flags, _, _, sizes = e_data
    substep, Q, V, u_commanded, u_delivered, tau_ext, _, _, _ = data_views(floats, ints, sizes)
    _, fault_active, contact_active = flag_views(e_flags, sizes)
    n = Q.shape[0]
    # The nominal model's coordinates, the plant's first (all of them unless the plant has
    # more modes than the model): the state the info and the monitor's fields hold.
    nq = sizes[6]
    _, ref, _, _, outputs, _ = task_views(task, n)
    at = info_layout(n, nq)
    dt = e_consts[-1]
    for e in range(a, b):
        record[at.time + e] = substep[e] * dt
        record[at.theta_c + 2 * e] = outputs[e, 0]
        record[at.theta_c + 2 * e + 1] = outputs[e, 1]
        record[at.theta_c_ref + 2 * e] = ref[e, 0]
        record[at.theta_c_ref + 2 * e + 1] = ref[e, 1]
        record[at.y_tip + e] = outputs[e, 4]
    _copy_columns(Q, a, b, nq, record, at.q)
    _copy_columns(V, a, b, nq, record, at.qd)
    _copy_rows(u_commanded, a, b, record, at.u_commanded)
    _copy_rows(u_delivered, a, b, record, at.u_delivered)
    _copy_columns(tau_ext, a, b, nq, record, at.tau_ext)
    _copy_rows(measured, a, b, record, at.sensor_readings)
    _copy_rows(outputs, a, b, record, at.sensor_readings_true)
    _copy_rows(fault_active, a, b, flags, at.fault_active)
    _copy_rows(contact_active, a, b, flags, at.contact_active)
    _copy_rows(sensor_active, a, b, flags, at.sensor_fault_active)
    m_models, _, m_switches, _, m_state = monitor
    if m_state.shape[1] == 0:
        return
    # The monitor's fields, from its state (their columns: state_layout).
    m = monitor_layout(m_models, m_switches, nq)
    for e in range(a, b):
        st = m_state[e]
        for i in range(nq):
            record[at.residual_full + nq * e + i] = st[m.residual + i]
        for i in range(2):
            record[at.threshold + 2 * e + i] = st[m.threshold + i]
            record[at.residual_uncertainty + 2 * e + i] = st[m.sigma + i]
            record[at.residual_peak + 2 * e + i] = st[m.peak + i]
            record[at.joint_detection_times + 2 * e + i] = st[m.detection + i]
        record[at.first_detection_time + e] = st[m.first_detection]
        for i in range(3):
            record[at.sensor_residual + 3 * e + i] = st[m.sensor_residual + i]
        record[at.sensor_detection_time + e] = st[m.sensor_time]
        # |r| against the thresholds.
        e0 = abs(st[m.residual]) >= st[m.threshold]
        e1 = abs(st[m.residual + 1]) >= st[m.threshold + 1]
        flags[at.residual_exceeds + 2 * e] = e0
        flags[at.residual_exceeds + 2 * e + 1] = e1
        flags[at.detected + e] = e0 or e1
        flags[at.observer_diverged + e] = st[m.status] != 0.0


@nb.njit(cache=True)
def _chunk(a, b, engine, e_data, first, monitor, task, sensor_active, record, flags):
    """The step of the envs ``a`` .. ``b - 1``: engine, monitor, task (see the module).

    The arguments, by group: ``engine`` and ``e_data`` are :func:`advance_rows`' after its
    row range (:func:`flexarm_gym.sim.engine.kernel_args`), its data's buffers ``e_data``
    apart (a parallel loop does not take a tuple nested in a tuple): ``engine`` is its
    model's constants, the repeat, the active envs and the plants' realism; ``first``
    gets each env's first substep; ``monitor`` is
    :meth:`flexarm_gym.monitor.core.MonitorCore.kernel_arrays` (or :data:`NO_MONITOR`);
    ``task`` is the task's (its output maps, constants, the reference and observation
    switches, the action, a :class:`flexarm_gym.sim.task.TaskData` buffer whose ``t``
    gets the times, and the observation); then the info record's.
    """
    e_models, e_consts, repeat, active, friction, lag, delay = engine
    floats, ints, _, _, _, sizes = e_data
    substep, Q, V, u_commanded, _, _, samples_q, samples_qd, n_substeps = data_views(
        floats, ints, sizes
    )
    for e in range(a, b):
        first[e] = substep[e]
    advance_rows(a, b, e_models, e_consts, e_data, repeat, active, friction, lag, delay)
    m_models, m_params, m_switches, m_realism, m_state = monitor
    if m_state.shape[1] != 0:
        residual_rows(
            a,
            b,
            m_models,
            m_params,
            m_switches,
            m_realism,
            samples_q,
            samples_qd,
            n_substeps,
            first,
            u_commanded,
            m_state,
        )
    C, t_consts, has_reference, full_state, action, t_floats, obs = task
    t, _, _, _, outputs, _ = task_views(t_floats, Q.shape[0])
    dt = e_consts[-1]
    for e in range(a, b):
        t[e] = substep[e] * dt
    task_rows(a, b, C, t_consts, has_reference, full_state, Q, V, action, t_floats, obs)
    write_info_rows(
        a, b, e_consts, e_data, t_floats, outputs, sensor_active, monitor, record, flags
    )


@nb.njit(cache=True, parallel=True)
def _fused_chunks(
    n_envs, chunk, engine, e_data, first, monitor, task, sensor_active, record, flags
):
    """:func:`_chunk` of chunks of ``chunk`` envs, the chunks over numba's threads.

    Its arguments by name, not ``*args``: a parallel loop takes tuples of arrays as
    arguments of its own, but not nested in a star-args tuple.
    """
    for c in nb.prange((n_envs + chunk - 1) // chunk):
        a, b = c * chunk, min(n_envs, (c + 1) * chunk)
        _chunk(a, b, engine, e_data, first, monitor, task, sensor_active, record, flags)


def fused_step(
    n_envs: int,
    engine: tuple[object, ...],
    first: np.ndarray,
    monitor: tuple[np.ndarray, ...],
    task: tuple[object, ...],
    sensor_active: np.ndarray,
    record: np.ndarray,
    flags: np.ndarray,
) -> None:
    """Run the fused step of ``n_envs`` envs, serially or in chunks over numba's threads.

    ``engine`` is :func:`flexarm_gym.sim.engine.kernel_args`' tuple, the other arguments are
    :func:`_chunk`'s (built by the vector env); :func:`flexarm_gym.dynamics.kernels.run_rows`
    chooses.
    """
    # The engine's data buffers go apart (see _chunk).
    rest = engine[:2] + engine[3:]
    kernels.run_rows(
        _chunk,
        _fused_chunks,
        n_envs,
        rest,
        engine[2],
        first,
        monitor,
        task,
        sensor_active,
        record,
        flags,
    )
