"""One compiled call per vector-env step: engine, monitor and task, chunk by chunk.

The vector env's usual control period (every env a whole period left, the measured state
fed to the monitor, no sensor noise or sensor faults, a built-in reference) needs three
batched kernels in a row: the engine's :func:`flexarm_gym.engine.advance`, the monitor's
residual and sensor check (:func:`flexarm_gym.monitor.monitor_rows`) and the task's
measurements, observation and reward (what :func:`flexarm_gym.task.task_step` runs). Run
one after the other over numba's threads, each is a parallel region of its own, with the threads
started and joined three times per step and the Python calls in between. Here each chunk of
envs runs the three in turn, and the chunks run over the threads in one parallel region.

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

__all__ = ["fused_step"]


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


@nb.njit(cache=True)
def _fused_serial(
    scalars, h, stiffness, damping, phi0p, N, tip_output, limit, bounds, dt,
    substep, Q, V, u_commanded,
    fault_int, fault_float, latch, contact_int, contact_float, contact_phi,
    samples_q, samples_qd, n_substeps, u_delivered, fault_active, contact_active, tau_ext,
    terminated, U, force, saved, repeat, active, first,
    monitor_on, models, m_params, m_flags, m_state, absr, s_maps, s_params, s_state,
    C, has_reference, reference, ref, ref_rate, noise, full_state, action,
    tracking_weight, effort_weight, obs, outputs, rewards, t, chunk,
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
    tracking_weight, effort_weight, obs, outputs, rewards, t, chunk,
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
        )  # fmt: skip


def fused_step(parallel: bool, *args) -> None:  # noqa: ANN002 (the kernel's arguments)
    """Run the fused step: over numba's threads in chunks with ``parallel``, else serially.

    ``args`` are :func:`_fused_parallel`'s, in its order (built by the vector env).
    """
    (_fused_parallel if parallel else _fused_serial)(*args)
