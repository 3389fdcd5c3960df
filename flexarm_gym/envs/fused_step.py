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

import numba as nb

from flexarm_gym.dynamics import kernels
from flexarm_gym.monitor.core import residual_rows, state_layout
from flexarm_gym.sim.engine import advance_rows, data_views, flag_views
from flexarm_gym.sim.task import task_rows

__all__ = ["INFO_BOOL_KEYS", "fused_step", "info_float_keys", "write_info"]


def info_float_keys(nq: int, monitor: bool) -> list[tuple[str, int]]:
    """The float keys of the vector env's step info and their widths, in record order.

    The step's info arrays are views of one fresh flat record, a block per key in this
    order, each block an (N, width) C-contiguous array (width 0: an (N,) one; the block of
    the key at column c, counting the widths before it, starts at N c).
    :func:`write_info_rows` writes each env's entries (the reward terms are left to the
    caller). One fresh record per step, so nothing returned is changed afterwards.
    """
    keys = [
        ("time", 0),
        ("q", nq),
        ("qd", nq),
        ("theta_c", 2),
        ("theta_c_ref", 2),
        ("y_tip", 0),
        ("u_commanded", 2),
        ("u_delivered", 2),
        ("tau_ext", nq),
        ("reward_tracking", 0),
        ("reward_effort", 0),
        ("sensor_readings", 5),
        ("sensor_readings_true", 5),
    ]
    if monitor:
        # The monitor core's state fields (StateLayout: residual .. first_detection), then
        # the sensor check's.
        keys += [
            ("residual_full", nq),
            ("threshold", 2),
            ("residual_uncertainty", 2),
            ("residual_peak", 2),
            ("joint_detection_times", 2),
            ("first_detection_time", 0),
            ("sensor_residual", 3),
            ("sensor_detection_time", 0),
        ]
    return keys


#: The bool keys of the step info and their widths (0: an (N,) entry), in record order
#: (a flat bool record, as the float one); the last three only with the monitor.
INFO_BOOL_KEYS = (
    ("fault_active", 2),
    ("contact_active", 2),
    ("sensor_fault_active", 5),
    ("residual_exceeds", 2),
    ("detected", 0),
    ("observer_diverged", 0),
)


@nb.njit(cache=True, inline="always")
def _copy_rows(src, a, b, record, base):
    """Rows a .. b - 1 of the C-contiguous (N, w) ``src`` into its block at ``base``."""
    flat = src.reshape(-1)
    w = flat.shape[0] // src.shape[0]
    record[base + a * w : base + b * w] = flat[a * w : b * w]


@nb.njit(cache=True)
def write_info_rows(
    a,
    b,
    dt,
    substep,
    Q,
    V,
    outputs,
    measured,
    ref,
    u_commanded,
    u_delivered,
    tau_ext,
    fault_active,
    contact_active,
    sensor_active,
    monitor_on,
    m_state,
    m_models,
    m_nz,
    s_state,
    record,
    flags,
):
    """Envs ``a`` .. ``b - 1``'s entries of the step info's flat ``record`` and ``flags``.

    In the blocks of :func:`info_float_keys` and :data:`INFO_BOOL_KEYS` (the reward blocks
    are not written). ``m_state`` is the monitor's per-env state, its fields placed by
    :func:`flexarm_gym.monitor.core.state_layout` of ``m_models`` models and an ``m_nz``-state
    filter; ``s_state`` is the sensor check's state (columns of the monitor's state, read
    entry by entry), a row residuals (3), code, detection time. The other source arrays are
    C-contiguous (the blocks of whole rows are copied flat).
    """
    n = Q.shape[0]
    nq = Q.shape[1]
    for e in range(a, b):
        record[e] = substep[e] * dt
    col = 1
    _copy_rows(Q, a, b, record, n * col)
    col += nq
    _copy_rows(V, a, b, record, n * col)
    col += nq
    base_c, base_r, base_y = n * col, n * (col + 2), n * (col + 4)
    for e in range(a, b):
        record[base_c + 2 * e] = outputs[e, 0]
        record[base_c + 2 * e + 1] = outputs[e, 1]
        record[base_r + 2 * e] = ref[e, 0]
        record[base_r + 2 * e + 1] = ref[e, 1]
        record[base_y + e] = outputs[e, 4]
    col += 5
    _copy_rows(u_commanded, a, b, record, n * col)
    col += 2
    _copy_rows(u_delivered, a, b, record, n * col)
    col += 2
    _copy_rows(tau_ext, a, b, record, n * col)
    col += nq + 2  # the reward terms: the caller's
    _copy_rows(measured, a, b, record, n * col)
    col += 5
    _copy_rows(outputs, a, b, record, n * col)
    col += 5
    _copy_rows(fault_active, a, b, flags, 0)
    _copy_rows(contact_active, a, b, flags, n * 2)
    _copy_rows(sensor_active, a, b, flags, n * 4)
    if not monitor_on:
        return
    # The monitor's fields: blocks of nq, 2, 2, 2, 2 and 1 (the complete residual, thresholds,
    # sigma, peak, detection times, first detection).
    layout = state_layout(m_models, nq, m_nz)
    r0 = layout.residual
    base_r = n * col
    base_th = n * (col + nq)
    base_sg = base_th + 2 * n
    base_pk = base_sg + 2 * n
    base_dt = base_pk + 2 * n
    base_fd = base_dt + 2 * n
    base_s = base_fd + n
    base_t = base_s + 3 * n
    fb = n * (4 + sensor_active.shape[1])
    for e in range(a, b):
        for i in range(nq):
            record[base_r + nq * e + i] = m_state[e, r0 + i]
        for i in range(2):
            record[base_th + 2 * e + i] = m_state[e, layout.threshold + i]
            record[base_sg + 2 * e + i] = m_state[e, layout.sigma + i]
            record[base_pk + 2 * e + i] = m_state[e, layout.peak + i]
            record[base_dt + 2 * e + i] = m_state[e, layout.detection + i]
        record[base_fd + e] = m_state[e, layout.first_detection]
        for i in range(3):
            record[base_s + 3 * e + i] = s_state[e, i]
        record[base_t + e] = s_state[e, 4]
        # |r| against the thresholds.
        e0 = abs(m_state[e, r0]) >= m_state[e, layout.threshold]
        e1 = abs(m_state[e, r0 + 1]) >= m_state[e, layout.threshold + 1]
        flags[fb + 2 * e] = e0
        flags[fb + 2 * e + 1] = e1
        flags[fb + 2 * n + e] = e0 or e1
        flags[fb + 3 * n + e] = m_state[e, layout.status] != 0.0


@nb.njit(cache=True)
def write_info(
    dt,
    substep,
    Q,
    V,
    outputs,
    measured,
    ref,
    u_commanded,
    u_delivered,
    tau_ext,
    fault_active,
    contact_active,
    sensor_active,
    monitor_on,
    m_state,
    m_models,
    m_nz,
    s_state,
    record,
    flags,
):
    """:func:`write_info_rows` of every env (the info of a step not taken fused)."""
    write_info_rows(
        0,
        Q.shape[0],
        dt,
        substep,
        Q,
        V,
        outputs,
        measured,
        ref,
        u_commanded,
        u_delivered,
        tau_ext,
        fault_active,
        contact_active,
        sensor_active,
        monitor_on,
        m_state,
        m_models,
        m_nz,
        s_state,
        record,
        flags,
    )


@nb.njit(cache=True)
def _chunk(
    a,
    b,
    e_models,
    e_consts,
    floats,
    ints,
    flags_e,
    slot_floats,
    slot_ints,
    sizes,
    repeat,
    active,
    first,
    monitor_on,
    models,
    m_params,
    m_switches,
    m_state,
    s_state,
    C,
    has_reference,
    reference,
    ref,
    ref_rate,
    noise,
    full_state,
    action,
    tracking_weight,
    effort_weight,
    obs,
    outputs,
    rewards,
    t,
    sensor_active,
    m_models,
    m_nz,
    record,
    flags,
):
    """The step of the envs ``a`` .. ``b - 1``: engine, monitor, task (see the module).

    The arguments, by group: the engine's model and data (:func:`advance_rows`' after its
    row range), the monitor's (:meth:`flexarm_gym.monitor.core.MonitorCore.fused_arrays`,
    after its on/off switch; ``first`` gets each env's first substep), the task's
    (:func:`flexarm_gym.sim.task.task_rows`' after its row range and the engine's Q, V; ``t``
    gets the times), and the info record's (:func:`write_info_rows`' own).
    """
    substep, Q, V, u_commanded, u_delivered, tau_ext, samples_q, samples_qd, n_substeps = (
        data_views(floats, ints, sizes)
    )
    _, fault_active, contact_active = flag_views(flags_e, sizes)
    for e in range(a, b):
        first[e] = substep[e]
    advance_rows(
        a,
        b,
        e_models,
        e_consts,
        floats,
        ints,
        flags_e,
        slot_floats,
        slot_ints,
        sizes,
        repeat,
        active,
    )
    dt = e_consts[-1]
    if monitor_on:
        residual_rows(
            a,
            b,
            models,
            m_params,
            m_switches,
            samples_q,
            samples_qd,
            n_substeps,
            first,
            u_commanded,
            m_state,
        )
    for e in range(a, b):
        t[e] = substep[e] * dt
    task_rows(
        a,
        b,
        C,
        Q,
        V,
        t,
        has_reference,
        reference,
        ref,
        ref_rate,
        noise,
        full_state,
        action,
        tracking_weight,
        effort_weight,
        obs,
        outputs,
        rewards,
    )
    write_info_rows(
        a,
        b,
        dt,
        substep,
        Q,
        V,
        outputs,
        outputs,
        ref,
        u_commanded,
        u_delivered,
        tau_ext,
        fault_active,
        contact_active,
        sensor_active,
        monitor_on,
        m_state,
        m_models,
        m_nz,
        s_state,
        record,
        flags,
    )


@nb.njit(cache=True, parallel=True)
def _fused_chunks(n_envs, chunk, *args):
    """:func:`_chunk` of chunks of ``chunk`` envs, the chunks over numba's threads."""
    for c in nb.prange((n_envs + chunk - 1) // chunk):
        _chunk(c * chunk, min(n_envs, (c + 1) * chunk), *args)


def fused_step(n_envs: int, *args: object) -> None:
    """Run the fused step of ``n_envs`` envs, serially or in chunks over numba's threads.

    ``args`` are :func:`_chunk`'s after its row range, in its order (built by the vector
    env); :func:`flexarm_gym.dynamics.kernels.run_rows` chooses.
    """
    kernels.run_rows(_chunk, _fused_chunks, n_envs, *args)
