"""The monitor core (flexarm_gym.monitor.core): compiled EKF and residual against the numpy references,
settings validation, per-env reset, and the same numbers on 1 or 2 numba threads."""

import dataclasses

import numba
import numpy as np
import pytest
from roundoff import assert_within, gap, residual_gaps, solve_gap

from flexarm_gym import FlexarmEnv, paper_case
from flexarm_gym.agents import PDController
from flexarm_gym.dynamics import kernels
from flexarm_gym.monitor.core import MonitorCore, MonitorSettings
from flexarm_gym.monitor.observer import FlexarmEKF, estimate_step, start_at_rest
from flexarm_gym.monitor.residual import residual_update_reference

NOISE = {"theta_c": 1e-3, "y_tip": 1e-3, "theta_c_rate": 1e-2}


def _step_args(samples):
    k = len(samples.time) - 1
    return (
        samples.q[None],
        samples.qd[None],
        samples.outputs[None],
        np.array([k], dtype=np.int64),
        np.array([samples.first_substep], dtype=np.int64),
        np.ascontiguousarray(samples.u_commanded[:1]),
    )


# The paper's cases up to a little after their first event (5 s; case 4's contact at 10 s).
PAPER_RUNS = [(1, 5.4), (2, 5.4), (3, 5.4), (4, 10.4)]


def _observer_run(case, duration, noise):
    env = FlexarmEnv(scenario=paper_case(case), duration=duration, sensor_noise=noise)
    settings = MonitorSettings.create(
        env.model, env.sim_dt, {"state_source": "observer", "observer": {"disturbance_std": 30.0}}
    )
    reference = FlexarmEKF(env.model, dt=env.sim_dt, disturbance=True, disturbance_std=30.0)
    return env, settings, MonitorCore(settings, 1), reference


def _update_gaps(ekf, u, y):
    """Bounds of the compiled update's state, covariance and innovation against ``ekf.step``.

    Both predict with the same compiled RK4 and the same central differences (z_pred and F
    are equal to the last bit); they differ in the order of the matrix products' sums and in
    the 3 x 3 solve (Cholesky against LAPACK's LU). Each product's round-off is bounded by
    the product of the magnitudes (Higham's |A||B| bound, the sums' roundings added up),
    errors carried forward to first order, the solve's through |S^-1| and its condition.
    """
    nz = ekf.nz
    z, P = ekf.state, ekf.covariance
    H, R, Q = ekf.H, ekf.R, ekf.Q
    z_pred, F = ekf.predict_with_jacobian(z, u)
    aF, aH, aR = np.abs(F), np.abs(H), np.abs(R)
    Pp = F @ P @ F.T + Q
    S = H @ Pp @ H.T + R
    K = np.linalg.solve(S, H @ Pp).T
    innovation = y - H @ z_pred
    size_P = aF @ np.abs(P) @ aF.T + np.abs(Q)
    gap_P = gap(2 * nz + 1, size_P)
    gap_S = aH @ gap_P @ aH.T + gap(2 * nz + 1, aH @ size_P @ aH.T + aR)
    gap_HP = aH @ gap_P + gap(nz, aH @ size_P)
    aK, S_inv = np.abs(K), np.abs(np.linalg.inv(S))
    gap_K = (S_inv @ (gap_HP + gap_S @ aK.T)).T + solve_gap(3, np.linalg.cond(S, np.inf)) * aK.max()
    gap_innovation = gap(nz + 1, np.abs(y) + aH @ np.abs(z_pred))
    a_inn = np.abs(innovation)
    gap_z = gap_K @ a_inn + aK @ gap_innovation + gap(4, np.abs(z_pred) + aK @ a_inn)
    A = np.eye(nz) - K @ H
    aA = np.abs(A)
    gap_A = gap_K @ aH + gap(4, np.eye(nz) + aK @ aH)
    gap_new = (
        gap_A @ size_P @ aA.T + aA @ size_P @ gap_A.T + aA @ gap_P @ aA.T
        + gap(2 * nz + 1, aA @ size_P @ aA.T)
        + gap_K @ aR @ aK.T + aK @ aR @ gap_K.T + gap(7, aK @ aR @ aK.T)
    )  # fmt: skip
    P_new = A @ Pp @ A.T + K @ R @ K.T
    gap_new = np.maximum(gap_new, gap_new.T) + gap(2, np.abs(P_new))  # 0.5 (P + P^T)
    return gap_z, gap_new, gap_innovation


@pytest.mark.parametrize("case, duration", PAPER_RUNS)
@pytest.mark.parametrize("noise", [None, NOISE], ids=["noise-free", "noisy"])
def test_compiled_ekf_equals_the_numpy_filter_on_the_paper_cases(case, duration, noise):
    # Sample by sample from the numpy filter's state: the compiled update is the same map up
    # to round-off (_update_gaps: only the order of the matrix products' sums and the 3 x 3
    # solve differ).
    env, settings, core, reference = _observer_run(case, duration, noise)
    pd = PDController(env)
    obs, _ = env.reset(seed=case)
    core.reset(np.ones(1, bool), env.last_samples.q[-1:], env.last_samples.outputs[-1:])
    start_at_rest(reference, env.last_samples.outputs[-1])
    # Exact by construction: both start from the encoders' angles (copied) and the same
    # initial covariance.
    np.testing.assert_array_equal(core.Z[0], reference.state)
    np.testing.assert_array_equal(core.P[0], reference.covariance)
    worst = 0.0
    while True:
        obs, _, terminated, truncated, info = env.step(pd.predict(obs)[0])
        s = env.last_samples
        for j in range(len(s.time) - 1):
            core.Z[0], core.P[0] = reference.state, reference.covariance
            core.update(
                s.q[None, j : j + 2], s.qd[None, j : j + 2], s.outputs[None, j : j + 2],
                np.array([1]), np.array([s.first_substep + j]), s.u_commanded[None, j],
            )  # fmt: skip
            gap_z, gap_P, gap_innovation = _update_gaps(
                reference, s.u_commanded[j], s.outputs[j + 1]
            )
            reference.step(s.u_commanded[j], s.outputs[j + 1])
            error = np.abs(core.Z[0] - reference.state) / (np.abs(reference.state) + 1.0)
            worst = max(worst, float(error.max()))
            assert_within(core.Z[0], reference.state, gap_z, "state")
            assert_within(core.P[0], reference.covariance, gap_P, "covariance")
            np.testing.assert_allclose(
                core.innovation[0], reference.last_innovation, atol=gap_innovation.max()
            )
        if terminated or truncated:
            break
    assert info["time"] == pytest.approx(duration)
    print(f"case {case}: largest relative difference of one update {worst:.1e}")


@pytest.mark.parametrize(
    "case, duration",
    [PAPER_RUNS[0], *(pytest.param(*run, marks=pytest.mark.slow) for run in PAPER_RUNS[1:])],
)
def test_compiled_and_numpy_filters_stay_together_over_the_paper_cases(case, duration):
    # Run freely, the two drift apart by round-off only, but that round-off is amplified: the
    # Jacobian by central differences (step 1e-6) turns a last-digit change of the state into
    # a 1e-10 change of F, and the covariance's disturbance rows (variance ~10 beside ~1e-7)
    # amplify that in the gain. Measured over these runs: q within 2e-10 rad, qd 1e-8 rad/s,
    # d 2e-7 N m noise-free (with 1e-3 rad sensor noise, 5e-9, 6e-7, 2e-5), against the
    # filter's own estimation error of order 1e-4 rad/s and 0.1 N m.
    env, settings, core, reference = _observer_run(case, duration, None)
    pd = PDController(env)
    obs, _ = env.reset(seed=case)
    core.reset(np.ones(1, bool), env.last_samples.q[-1:], env.last_samples.outputs[-1:])
    start_at_rest(reference, env.last_samples.outputs[-1])
    r = np.zeros(env.model.nq)
    nq = env.model.nq
    while True:
        obs, _, terminated, truncated, info = env.step(pd.predict(obs)[0])
        s = env.last_samples
        q_ref, qd_ref = estimate_step(reference, s)
        core.update(*_step_args(s))
        z, z_ref = core.Z[0], reference.state
        np.testing.assert_allclose(z[:nq], z_ref[:nq], rtol=0, atol=1e-9)
        np.testing.assert_allclose(z[nq : 2 * nq], z_ref[nq : 2 * nq], rtol=0, atol=1e-7)
        np.testing.assert_allclose(z[2 * nq :], z_ref[2 * nq :], rtol=0, atol=2e-6)
        # The residual runs on the estimates: the numpy residual of the numpy estimates.
        r = residual_update_reference(
            env.model, q_ref, qd_ref, s.u_commanded, env.sim_dt, settings.gain, r
        )[-1]
        np.testing.assert_allclose(core.R[0, 0], r, rtol=0, atol=1e-6)
        if terminated or truncated:
            break


def test_residual_kernel_matches_the_numpy_reference_and_skips_envs_without_samples():
    env = FlexarmEnv()
    rng = np.random.default_rng(4)
    for model in (env.model, dataclasses.replace(env.model, joint_damping=(0.01, 0.02))):
        settings = MonitorSettings.create(model, 1e-3, {"gain": 50.0, "threshold": 1e9})
        n, k = 4, 5
        core = MonitorCore(settings, n)
        q = rng.normal(0, 0.5, (n, k + 1, model.nq))
        qd = rng.normal(0, 1.0, (n, k + 1, model.nq))
        u = rng.normal(0, 1.0, (n, 2))
        R0 = rng.normal(0, 0.1, (n, model.nq))
        core.R[:, 0] = R0
        n_sub = np.array([5, 3, 0, 5], dtype=np.int64)
        core.update(q, qd, np.zeros((n, k + 1, 3)), n_sub, np.array([0, 10, 20, 30]), u)
        for e in range(n):
            m = n_sub[e]
            if m == 0:
                np.testing.assert_array_equal(core.R[e, 0], R0[e])
                assert np.all(core.step_peak[e] == 0.0)
                continue
            ref = residual_update_reference(
                model, q[e, : m + 1], qd[e, : m + 1], np.repeat(u[e][None], m, 0), 1e-3, 50.0,
                R0[e],
            )  # fmt: skip
            # Round-off only (roundoff.residual_gaps).
            bound = residual_gaps(model, q[e, : m + 1], qd[e, : m + 1], np.repeat(u[e][None], m, 0),
                                  1e-3, 50.0, R0[e], ref)[-1]  # fmt: skip
            np.testing.assert_allclose(core.R[e, 0], ref[-1], rtol=0, atol=bound)
            np.testing.assert_allclose(core.step_peak[e], np.abs(ref[:, :2]).max(axis=0))
        assert np.isinf(core.joint_detection).all() and np.isinf(core.first_detection).all()


def test_detection_times_have_the_sensor_resolution():
    env = FlexarmEnv()
    settings = MonitorSettings.create(env.model, 1e-3, {"threshold": 0.15})
    core = MonitorCore(settings, 1)
    # A constant unexplained torque of 1 N m on joint 1: the commanded torque is 1 N m but the
    # momentum does not change (as if the motor were dead).
    q = np.zeros((1, 4, 4))
    core.update(
        q, q.copy(), np.zeros((1, 4, 3)), np.array([3]), np.array([7]), np.array([[1.0, 0.0]])
    )
    # r1 = -(1 - e^{-0.1 j}): below 0.15 at j = 1 (0.095), above at j = 2 (0.181).
    assert core.R[0, 0, 0] == pytest.approx(-(1 - np.exp(-0.3)))
    assert core.joint_detection[0, 0] == pytest.approx(9e-3)
    assert core.joint_detection[0, 1] == np.inf and core.first_detection[0] == pytest.approx(9e-3)
    # r_3 = -(1 - a^3) by the recursion r <- a r - (1 - a) (2 roundings per sample, terms of
    # at most 1; the mismatch -dt / dt is exact), a = exp(-0.1) off by 3 roundings (the
    # product gain dt and exp), three times in a^3, and 1 - exp(-0.3) by 3: at most 15 in all.
    np.testing.assert_allclose(
        core.step_peak[0], [1 - np.exp(-0.3), 0.0], rtol=0, atol=gap(15, 1.0)
    )
    info = core.info(0)
    assert isinstance(info["first_detection_time"], float)
    assert info["isolation"] == "joint_1" and info["detected"]


def _faulted_batch(n, k=2, steps=300, seed=0):
    """Sensor samples of n envs running different paper cases (2 substeps per step)."""
    cases = [1, 2, 3, 4]
    envs = [FlexarmEnv(scenario=paper_case(cases[i % 4]), duration=steps * 2e-3, sensor_noise=NOISE)
            for i in range(n)]  # fmt: skip
    for i, env in enumerate(envs):
        env.reset(seed=seed + i)
    batches = []
    for step in range(steps):
        rows = []
        for i, env in enumerate(envs):
            env.step(np.array([0.3 * np.sin(0.01 * step + i), -0.2], np.float32))
            rows.append(env.last_samples)
        batches.append(rows)
    return envs, batches


def _run_core(settings, batches, parallel=None):
    n = len(batches[0])
    core = MonitorCore(settings, n)
    if parallel is not None:
        # Over numba's threads from one env on, or never (the one threshold of run_rows).
        threshold = kernels.PARALLEL_MIN_ENVS
        kernels.PARALLEL_MIN_ENVS = 1 if parallel else 10**9
        try:
            return _run_batches(core, batches)
        finally:
            kernels.PARALLEL_MIN_ENVS = threshold
    return _run_batches(core, batches)


def _run_batches(core, batches):
    n = len(batches[0])
    first = batches[0]
    core.reset(
        np.ones(n, bool),
        np.stack([s.q[0] for s in first]),
        np.stack([s.outputs[0] for s in first]),
    )
    history = []
    for rows in batches:
        core.update(
            np.stack([s.q for s in rows]),
            np.stack([s.qd for s in rows]),
            np.stack([s.outputs for s in rows]),
            np.array([len(s.time) - 1 for s in rows], dtype=np.int64),
            np.array([s.first_substep for s in rows], dtype=np.int64),
            np.stack([s.u_commanded[0] for s in rows]),
        )
        history.append((core.R.copy(), core.Z.copy(), core.P.copy(), core.reported.copy(),
                        core.step_peak.copy(), core.joint_detection.copy()))  # fmt: skip
    return history


def test_threads_and_batching_give_the_same_numbers_bit_for_bit():
    # Every env on its own (serial, N = 1) and all at once on 1 or 2 numba threads: equal.
    _, batches = _faulted_batch(40, steps=150)
    env = FlexarmEnv()
    settings = MonitorSettings.create(
        env.model, 1e-3, {"state_source": "observer", "uncertainty": 0.05, "blanking": 0.1}
    )
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _run_core(settings, batches, parallel=True)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = _run_core(settings, batches, parallel=True)
    finally:
        numba.set_num_threads(threads)
    serial = _run_core(settings, batches, parallel=False)
    alone = _run_core(settings, [rows[3:4] for rows in batches])
    for a, b, c, d in zip(one, two, serial, alone, strict=True):
        for x, y, z, w in zip(a, b, c, d, strict=True):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
            np.testing.assert_array_equal(x[3:4], w)


def test_reset_by_mask_touches_only_those_envs():
    env = FlexarmEnv()
    settings = MonitorSettings.create(
        env.model, 1e-3, {"state_source": "observer", "blanking": 0.2}
    )
    core = MonitorCore(settings, 3)
    q = np.zeros((3, 3, 4))
    q[:, :, 0] = 0.1
    out = np.zeros((3, 3, 3))
    out[:, :, 0] = 0.1
    core.update(q, q * 0, out, np.array([2, 2, 2]), np.array([0, 0, 0]), np.ones((3, 2)))
    before = core.R.copy(), core.Z.copy()
    mask = np.array([False, True, False])
    core.reset(mask, np.zeros((3, 4)), np.full((3, 3), 0.5))
    np.testing.assert_array_equal(core.R[~mask], before[0][~mask])
    np.testing.assert_array_equal(core.Z[~mask], before[1][~mask])
    assert np.all(core.R[1] == 0.0) and core.Z[1, 0] == 0.5 and core.Z[1, 2] == 0.0
    assert np.isinf(core.reported[1, :2]).all() and not core.armed[1]
    np.testing.assert_array_equal(core.P[1], settings.ekf.initial_covariance)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"gane": 1.0}, "gane"),
        ({"gain": -1.0}, "gain"),
        ({"threshold": (0.01, -1.0)}, "threshold"),
        ({"observation": "state"}, "observation"),
        ({"state_source": "telepathy"}, "state_source"),
        ({"observer": {"process_noise": 1.0}}, "state_source='observer'"),
        ({"state_source": "observer", "observer": {"disturbance_std": 0.0}}, "disturbance_std"),
        ({"state_source": "observer", "observer": "fast"}, "observer"),
        ({"blanking": -0.1}, "blanking"),
        ({"uncertainty": 2.0}, "uncertainty"),
        ({"uncertainty": {"mass": 0.1}}, "mass"),
        ({"uncertainty_scale": float("nan")}, "uncertainty_scale"),
        ({"model": "published"}, "model"),
        ({"contact_grid_step": 0.0}, "contact_grid_step"),
        ({"min_contact_position": 5.0}, "min_contact_position"),
        ({"contact_misfit_ratio": 2.0}, "contact_misfit_ratio"),
    ],
)
def test_bad_settings_name_the_bad_value(options, match):
    env = FlexarmEnv()
    with pytest.raises(ValueError, match=match):
        MonitorSettings.create(env.model, env.sim_dt, options)


@pytest.mark.parametrize(
    "options", [{}, {"state_source": "observer", "uncertainty": 0.05, "blanking": 0.02}]
)
@pytest.mark.parametrize("measuring", [False, True])
def test_feeding_from_the_env_buffers_equals_feeding_its_last_samples(options, measuring):
    # The wrappers feed the core from the env's own buffers (sample_batch), without building
    # last_samples: the same numbers, bit for bit, as from last_samples, over episode ends.
    kwargs = {"sensor_noise": NOISE, "quantization": {"theta_c": 1e-4}} if measuring else {}
    env = FlexarmEnv(scenario=paper_case(4), duration=0.105, **kwargs)
    settings = MonitorSettings.create(env.model, env.sim_dt, options)
    direct, built = MonitorCore(settings, 1), MonitorCore(settings, 1)
    one = np.ones(1, bool)
    for episode in range(2):
        env.reset(seed=episode)
        for core in (direct, built):
            core.reset(one, env.last_samples.q[-1:], env.last_samples.outputs[-1:])
        done = False
        while not done:
            _, _, te, tr, _ = env.step(np.array([0.4, -0.3], np.float32))
            done = te or tr
            direct.update_from_env(env)
            built.update_from_samples(env.last_samples)
            np.testing.assert_array_equal(direct.state, built.state)
            assert direct.info(0).keys() == built.info(0).keys()


def test_isolation_codes_are_the_codes_of_the_isolation_labels():
    from flexarm_gym import FlexarmVectorEnv, paper_case

    vec = FlexarmVectorEnv(num_envs=4, scenario=[paper_case(k) for k in (1, 2, 3, 4)],
                           duration=12.0, monitor=True)  # fmt: skip
    vec.reset(seed=0)
    seen = set()
    for _ in range(5990):  # to 12 s: case 4's contact at 10 s (a zero command hides a loss)
        _, _, _, _, info = vec.step(np.zeros((4, 2)))
        codes = vec.monitor_core.isolation_codes()
        assert codes.tolist() == info["isolation"].tolist()
        seen |= set(codes.tolist())
    assert len(seen) >= 2  # detections happened
