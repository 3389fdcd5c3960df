"""One compiled call per vector-env step: engine, monitor and task, chunk by chunk.

The vector env's usual control period (every env a whole period left, the measured state
fed to the monitor, no sensor noise or sensor faults, a built-in reference) needs three
batched kernels in a row: the engine's :func:`flexarm_gym.engine.advance`, the monitor's
residual and sensor check (:func:`flexarm_gym.monitor.monitor_rows`) and the task's
measurements, observation and reward (what :func:`flexarm_gym.task.task_step` runs). Run
one after the other over numba's threads, each is a parallel region of its own, with the threads
started and joined three times per step and the Python calls in between. Here each chunk of
envs runs the three in turn, then writes its rows of the step's info record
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

from flexarm_gym.engine import advance
from flexarm_gym.monitor import monitor_rows
from flexarm_gym.task import _task_rows

__all__ = ["INFO_BOOL_KEYS", "fused_step", "info_float_keys", "write_info"]


def info_float_keys(nq: int, monitor: bool) -> list[tuple[str, int]]:
    """The float keys of the vector env's step info and their widths, in record order.

    :func:`write_info_rows` writes each env's row of one (N, K) record in this order (the
    reward terms are left to the caller), and the info's arrays are views of its columns:
    one fresh record per step, so nothing returned is changed afterwards.
    """
    keys = [
        ("time", 0), ("q", nq), ("qd", nq), ("theta_c", 2), ("theta_c_ref", 2), ("y_tip", 0),
        ("u_commanded", 2), ("u_delivered", 2), ("tau_ext", nq), ("reward_tracking", 0),
        ("reward_effort", 0), ("sensor_readings", 5), ("sensor_readings_true", 5),
    ]  # fmt: skip
    if monitor:
        # The monitor core's record (MonitorCore._record_columns), then the sensor check's.
        keys += [
            ("residual_full", nq), ("threshold", 2), ("residual_uncertainty", 2),
            ("residual_peak", 2), ("joint_detection_times", 2), ("first_detection_time", 0),
            ("sensor_residual", 3), ("sensor_detection_time", 0),
        ]  # fmt: skip
    return keys


#: The bool keys of the step info and their widths (0: one column, a 1-D entry), in order;
#: the last three only with the monitor.
INFO_BOOL_KEYS = (
    ("fault_active", 2), ("contact_active", 2), ("sensor_fault_active", 5),
    ("residual_exceeds", 2), ("detected", 0), ("observer_diverged", 0),
)  # fmt: skip


@nb.njit(cache=True)
def write_info_rows(
    a, b, dt, substep, Q, V, outputs, measured, ref, u_commanded, u_delivered, tau_ext,
    fault_active, contact_active, sensor_active, monitor_on, m_state, m_cols, m_status,
    s_state, record, flags,
):  # fmt: skip
    """Rows ``a`` .. ``b - 1`` of the step info's float ``record`` and bool ``flags``.

    In the order of :func:`info_float_keys` and :data:`INFO_BOOL_KEYS` (the reward columns
    are not written). ``m_cols`` are the monitor state's record columns (the complete
    residual, thresholds, sigma, peak, detection times, first detection), ``m_status`` its
    status column; the sensor check's state row is residuals (3), code, detection time.
    """
    nq = Q.shape[1]
    for e in range(a, b):
        record[e, 0] = substep[e] * dt
        o = 1
        for i in range(nq):
            record[e, o + i] = Q[e, i]
            record[e, o + nq + i] = V[e, i]
        o += 2 * nq
        record[e, o] = outputs[e, 0]
        record[e, o + 1] = outputs[e, 1]
        record[e, o + 2] = ref[e, 0]
        record[e, o + 3] = ref[e, 1]
        record[e, o + 4] = outputs[e, 4]
        record[e, o + 5] = u_commanded[e, 0]
        record[e, o + 6] = u_commanded[e, 1]
        record[e, o + 7] = u_delivered[e, 0]
        record[e, o + 8] = u_delivered[e, 1]
        o += 9
        for i in range(nq):
            record[e, o + i] = tau_ext[e, i]
        o += nq + 2  # the reward terms: the caller's
        for i in range(5):
            record[e, o + i] = measured[e, i]
            record[e, o + 5 + i] = outputs[e, i]
        o += 10
        for i in range(2):
            flags[e, i] = fault_active[e, i]
            flags[e, 2 + i] = contact_active[e, i]
        for i in range(sensor_active.shape[1]):
            flags[e, 4 + i] = sensor_active[e, i]
        if monitor_on:
            for j in range(m_cols.shape[0]):
                record[e, o + j] = m_state[e, m_cols[j]]
            # |r| against the thresholds (the record's residual, then its thresholds).
            e0 = abs(record[e, o]) >= record[e, o + nq]
            e1 = abs(record[e, o + 1]) >= record[e, o + nq + 1]
            o += m_cols.shape[0]
            for i in range(3):
                record[e, o + i] = s_state[e, i]
            record[e, o + 3] = s_state[e, 4]
            f = 4 + sensor_active.shape[1]
            flags[e, f] = e0
            flags[e, f + 1] = e1
            flags[e, f + 2] = e0 or e1
            flags[e, f + 3] = m_state[e, m_status] != 0.0


@nb.njit(cache=True)
def write_info(
    dt, substep, Q, V, outputs, measured, ref, u_commanded, u_delivered, tau_ext,
    fault_active, contact_active, sensor_active, monitor_on, m_state, m_cols, m_status,
    s_state, record, flags,
):  # fmt: skip
    """:func:`write_info_rows` of every env (the info of a step not taken fused)."""
    write_info_rows(
        0, Q.shape[0], dt, substep, Q, V, outputs, measured, ref, u_commanded, u_delivered,
        tau_ext, fault_active, contact_active, sensor_active, monitor_on, m_state, m_cols,
        m_status, s_state, record, flags,
    )  # fmt: skip


@nb.njit(cache=True)
def _chunk(
    a, b,
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
    substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved, repeat, active, first,
    monitor_on, models, m_params, m_flags, m_state, absr, s_maps, s_params, s_state,
    C, has_reference, reference, ref, ref_rate, noise, full_state, action,
    tracking_weight, effort_weight, obs, outputs, rewards, t,
    sensor_active, m_cols, m_status, record, flags,
):  # fmt: skip
    """The step of the envs ``a`` .. ``b - 1``: engine, monitor, task (see the module)."""
    per_env = scalars.shape[0] > 1  # one plant per env: its constants are rows of the chunk
    pa = a if per_env else 0
    pb = b if per_env else 1
    for e in range(a, b):
        first[e] = substep[e]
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
    if monitor_on:
        monitor_rows(
            models, m_params, m_flags, samples_q[a:b], samples_qd[a:b], n_substeps[a:b],
            first[a:b], u_commanded[a:b], m_state[a:b], absr[a:b], s_maps, s_params,
            s_state[a:b],
        )  # fmt: skip
    for e in range(a, b):
        t[e] = substep[e] * dt
    _task_rows(
        a, b, C, Q, V, t, has_reference, reference, ref, ref_rate, noise, full_state, action,
        tracking_weight, effort_weight, obs, outputs, rewards,
    )  # fmt: skip
    write_info_rows(
        a, b, dt, substep, Q, V, outputs, outputs, ref, u_commanded, u_delivered, tau_ext,
        fault_active, contact_active, sensor_active, monitor_on, m_state, m_cols, m_status,
        s_state, record, flags,
    )  # fmt: skip


@nb.njit(cache=True)
def _fused_serial(
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
    substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved, repeat, active, first,
    monitor_on, models, m_params, m_flags, m_state, absr, s_maps, s_params, s_state,
    C, has_reference, reference, ref, ref_rate, noise, full_state, action,
    tracking_weight, effort_weight, obs, outputs, rewards, t,
    sensor_active, m_cols, m_status, record, flags, chunk,
):  # fmt: skip
    """:func:`_chunk` of all envs at once (``chunk`` is ignored: one serial call)."""
    _chunk(
        0, Q.shape[0],
        scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
        substep, Q, V, u_commanded,
        fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
        samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
        terminated, U, force, saved, repeat, active, first,
        monitor_on, models, m_params, m_flags, m_state, absr, s_maps, s_params, s_state,
        C, has_reference, reference, ref, ref_rate, noise, full_state, action,
        tracking_weight, effort_weight, obs, outputs, rewards, t,
        sensor_active, m_cols, m_status, record, flags,
    )  # fmt: skip


@nb.njit(cache=True, parallel=True)
def _fused_parallel(
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
    substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved, repeat, active, first,
    monitor_on, models, m_params, m_flags, m_state, absr, s_maps, s_params, s_state,
    C, has_reference, reference, ref, ref_rate, noise, full_state, action,
    tracking_weight, effort_weight, obs, outputs, rewards, t,
    sensor_active, m_cols, m_status, record, flags, chunk,
):  # fmt: skip
    """:func:`_chunk` of chunks of ``chunk`` envs, the chunks over numba's threads."""
    n_env = Q.shape[0]
    for c in nb.prange((n_env + chunk - 1) // chunk):
        _chunk(
            c * chunk, min(n_env, (c + 1) * chunk),
            scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
            substep, Q, V, u_commanded,
            fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
            samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active,
            tau_ext, terminated, U, force, saved, repeat, active, first,
            monitor_on, models, m_params, m_flags, m_state, absr, s_maps, s_params, s_state,
            C, has_reference, reference, ref, ref_rate, noise, full_state, action,
            tracking_weight, effort_weight, obs, outputs, rewards, t,
            sensor_active, m_cols, m_status, record, flags,
        )  # fmt: skip


def fused_step(parallel: bool, *args) -> None:  # noqa: ANN002 (the kernel's arguments)
    """Run the fused step: over numba's threads in chunks with ``parallel``, else serially.

    ``args`` are :func:`_fused_parallel`'s, in its order (built by the vector env).
    """
    (_fused_parallel if parallel else _fused_serial)(*args)
