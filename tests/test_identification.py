"""Online fault identification (flexarm_gym.monitor.identification) through the monitor, both envs."""

import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers import load_script

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym import ActuatorFault, FlexarmEnv, FlexarmVectorEnv, Scenario
from flexarm_gym.agents.experiments.case_studies import (
    EFFECTIVENESS_TOLERANCE,
    run_case,
    summarize_identification,
)
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode
from flexarm_gym.agents.pd import PDController
from flexarm_gym.monitor.identification import (
    FAULT_ESTIMATE_CODES,
    FAULT_ESTIMATE_KINDS,
    FaultIdentifier,
    IdentificationSettings,
    identify_step,
    rls_update,
)
from flexarm_gym.wrappers import ResidualMonitor

ESTIMATE_KEYS = ("kind", "effectiveness", "bias", "drift_rate", "confidence")


# ---------------------------------------------------------------------------- the RLS itself


def weighted_lstsq(phi, y, lam, p0, theta0=None):
    """The minimizer of sum_k lam^(n-1-k) (y_k - phi_k theta)^2 + lam^n |theta - theta0|^2 / p0."""
    n, p = phi.shape
    theta0 = np.zeros(p) if theta0 is None else theta0
    w = np.sqrt(lam ** (n - 1 - np.arange(n)))
    prior = math.sqrt(lam**n / p0) * np.eye(p)
    a = np.vstack([phi * w[:, None], prior])
    b = np.concatenate([y * w, prior @ theta0])
    return np.linalg.lstsq(a, b, rcond=None)[0], a, b


def test_rls_with_forgetting_equals_the_batch_weighted_least_squares_fit():
    rng = np.random.default_rng(3)
    n, p, lam, p0 = 400, 3, 0.99, 10.0
    phi = rng.normal(size=(n, p)) * np.array([3.0, 1.0, 0.2])
    y = phi @ np.array([-0.7, 0.4, 2.0]) + 0.05 * rng.normal(size=n)
    theta, P, work = np.zeros(p), p0 * np.eye(p), np.zeros(p)
    cost = 0.0
    for k in range(n):
        prior, posterior = rls_update(theta, P, phi[k], y[k], lam, work)
        cost = lam * cost + prior * posterior
        if k in (2, 50, n - 1):
            expected, a, b = weighted_lstsq(phi[: k + 1], y[: k + 1], lam, p0)
            np.testing.assert_allclose(theta, expected, rtol=1e-9, atol=1e-11)
            # P is the inverse of the weighted information, and the recursive cost is the
            # fit's weighted squared error (its prior term included).
            np.testing.assert_allclose(P, np.linalg.inv(a.T @ a), rtol=1e-8)
            assert cost == pytest.approx(float(np.sum((a @ expected - b) ** 2)), rel=1e-8)


def test_the_compiled_step_fits_the_residual_model_as_a_batch_fit_on_the_same_data():
    # A residual made by the monitor's sampled filter from u_delivered = e u + b + c tau, after
    # an unknown residual at the start: the estimator's filtered regressors make the fit
    # exact; against numpy's lstsq on the same regressors, weighted as the forgetting does.
    dt, gain, memory = 1e-3, 100.0, 0.3
    a = math.exp(-gain * dt)
    settings = IdentificationSettings.create({"memory": memory}, np.array([0.01, 0.01]))
    ident = FaultIdentifier(settings, 1, dt, gain)
    rng = np.random.default_rng(0)
    e_true, b_true, c_true = 0.6, 0.3, -0.2
    steps, k = 600, 2
    u_steps = np.cumsum(rng.normal(scale=0.3, size=(steps, 2)), axis=0)
    r = np.array([0.05, 0.0])  # the residual already built up at the detection
    R = np.zeros((1, 1, 4))
    count, first = np.array([k]), np.zeros(1, dtype=np.int64)
    detection = np.array([[0.0, math.inf]])
    rows, ys, t0 = [], [], None
    phi = np.zeros(3)
    z = 0.0
    for s in range(steps):
        first[0] = s * k
        t_start = s * k * dt
        if s > 0:
            for j in range(k):
                t = (s * k + j) * dt
                tau = t - t0
                fault = (e_true - 1.0) * u_steps[s, 0] + b_true + c_true * tau
                r[0] = a * r[0] + (1.0 - a) * fault
                phi = a * phi + (1.0 - a) * np.array([u_steps[s, 0], 1.0, tau])
                z *= a
            rows.append(phi.copy())
            ys.append(r[0] - z)
        R[0, 0, :2] = r
        ident.update(R, u_steps[s : s + 1], count, first, detection)
        if s == 0:
            t0 = t_start + k * dt
            z = r[0]
    est = ident.estimates(0)
    lam_step = math.exp(-dt / memory) ** k
    expected, _, _ = weighted_lstsq(np.array(rows), np.array(ys), lam_step, 1e6)
    theta = ident.state[0, 0, 6:9]
    np.testing.assert_allclose(theta, expected, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(theta, [e_true - 1.0, b_true, c_true], atol=1e-6)
    assert est["kind"][0] == "effectiveness" and est["effectiveness"][0] == pytest.approx(0.6)
    assert est["confidence"][0] == pytest.approx(1.0, abs=1e-9)
    # The joint never detected keeps the healthy actuator's estimate.
    assert est["kind"][1] == "none" and est["effectiveness"][1] == 1.0
    assert est["bias"][1] == 0.0 and est["confidence"][1] == 0.0
    # identify_step skips envs without samples.
    before = ident.state.copy()
    identify_step(ident._params, ident.state, R, u_steps[:1], np.array([0]), first, detection)
    np.testing.assert_array_equal(ident.state, before)


# ---------------------------------------------------------------------------- the paper's cases


@pytest.mark.parametrize(("case", "duration"), [(1, 5.6), (2, 5.6), (3, 11.6)])
def test_paper_cases_effectiveness_within_002_within_half_a_second_of_detection(case, duration):
    # Full state, noise-free: the estimate is within 0.02 of the truth within 0.5 s of the
    # joint's detection and stays there (to the run's end), and the kind is right from then on.
    series = run_case(case, duration=duration, identification=True)
    rows = summarize_identification(case, series)
    assert len(rows) == (2 if case == 3 else 1)
    for row in rows:
        assert row["met"], row
        assert row["effectiveness_delay"] <= 0.5 and row["kind_delay"] <= 0.5
        assert row["final_kind"] == "effectiveness"
        assert abs(row["final_effectiveness"] - row["effectiveness_true"]) < 0.005
    # The other joint of cases 1 and 2 is never detected: its estimate stays the healthy one.
    if case in (1, 2):
        other = 2 - case
        assert set(series["estimate_kind"][:, other]) == {"none"}
        assert np.all(series["estimate_effectiveness"][:, other] == 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2, 3])
def test_paper_cases_estimate_stays_right_over_the_whole_episode(case):
    rows = summarize_identification(case, run_case(case, identification=True))
    for row in rows:
        assert row["met"], row
        assert row["max_error_after"] <= EFFECTIVENESS_TOLERANCE


def run_fault(fault, duration, **monitor):
    env = TraceRecorder(
        ResidualMonitor(
            gym.make("Flexarm-v0", scenario=Scenario(faults=[fault]), duration=duration),
            identification=True,
            **monitor,
        ),
        ("time", "fault_estimate"),
    )
    episode = run_episode(env, PDController(env), [env], seed=0)
    return episode.records[0]["fault_estimate"]


@pytest.mark.parametrize(
    ("fault", "kind", "effectiveness", "bias"),
    [
        (ActuatorFault(joint=1, start=0.3, kind="bias", bias=0.4), "bias", 1.0, 0.4),
        (ActuatorFault(joint=2, start=0.3, kind="stuck", value=0.5), "stuck", 0.0, 0.5),
        (ActuatorFault(joint=1, start=0.3, kind="total_loss"), "total_loss", 0.0, 0.0),
        (ActuatorFault(joint=2, start=0.3, kind="drift", rate=1.0), "drift", 1.0, None),
        (ActuatorFault(joint=1, start=0.3, effectiveness=0.5), "effectiveness", 0.5, 0.0),
    ],
)
def test_each_actuator_kind_is_named_and_sized(fault, kind, effectiveness, bias):
    estimates = run_fault(fault, 1.2)
    last = estimates[-1]
    i = fault.joint - 1
    assert last["kind"][i] == kind
    assert last["effectiveness"][i] == pytest.approx(effectiveness, abs=0.01)
    if bias is not None:
        assert last["bias"][i] == pytest.approx(bias, abs=0.01)
    else:  # the drift's added torque now: rate * (t - start)
        assert last["drift_rate"][i] == pytest.approx(fault.rate, rel=0.02)
        assert last["bias"][i] == pytest.approx(fault.rate * (1.2 - fault.start), rel=0.02)
    assert last["confidence"][i] > 0.99
    assert last["kind"][1 - i] == "none"


def test_the_observer_fed_monitor_estimates_too():
    # Case 1, noise-free, the residual on the disturbance-augmented EKF's estimates: the
    # observer's own transient at the fault makes it slower (about 1.5 s), not wrong.
    fault = ActuatorFault(joint=1, start=0.3, effectiveness=0.1)
    estimates = run_fault(fault, 2.5, state_source="observer")
    assert estimates[-1]["kind"][0] == "effectiveness"
    assert estimates[-1]["effectiveness"][0] == pytest.approx(0.1, abs=EFFECTIVENESS_TOLERANCE)


# ---------------------------------------------------------------------------- the info contract


def test_off_by_default_and_one_dtype_per_key_when_on():
    env = ResidualMonitor(gym.make("Flexarm-v0"))
    _, info = env.reset(seed=0)
    assert "fault_estimate" not in info and env.core.identifier is None
    fault = ActuatorFault(joint=1, start=0.01, kind="bias", bias=0.5)
    env = ResidualMonitor(
        gym.make("Flexarm-v0", scenario=Scenario(faults=[fault])), identification=True
    )
    _, info = env.reset(seed=0)
    seen = [info["fault_estimate"]]
    for _ in range(30):
        seen.append(env.step(np.zeros(2, dtype=np.float32))[4]["fault_estimate"])
    assert seen[0]["kind"].tolist() == ["none", "none"]
    assert seen[-1]["kind"][0] == "bias"
    for estimate in seen:
        assert sorted(estimate) == sorted(ESTIMATE_KEYS)
        for key in ESTIMATE_KEYS:
            value = estimate[key]
            assert value.shape == (2,) and value.dtype == seen[0][key].dtype, key
            if key == "kind":
                assert all(type(x) is str for x in value)
            else:
                assert np.all(np.isfinite(value)), key
        assert set(estimate["kind"]) <= set(FAULT_ESTIMATE_KINDS)
        assert np.all((estimate["confidence"] >= 0) & (estimate["confidence"] <= 1))
    # Reset forgets the estimate.
    _, info = env.reset(seed=0)
    assert info["fault_estimate"]["kind"].tolist() == ["none", "none"]


def test_gymnasium_checker_passes_with_identification():
    env = ResidualMonitor(gym.make("Flexarm-v0", scenario="paper_case_1"), identification=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env, skip_render_check=True)
    assert all("unwrapped" in str(w.message) for w in caught), [str(w.message) for w in caught]


def early_faults():
    return [
        Scenario(faults=[ActuatorFault(joint=1, start=0.02, effectiveness=0.3)]),
        Scenario(faults=[ActuatorFault(joint=2, start=0.05, kind="bias", bias=-0.3)]),
        Scenario(),
    ]


@pytest.mark.parametrize(
    ("state_source", "observation"),
    [
        ("measured", "residual_identification"),
        ("observer", "residual_identification"),
        ("measured", "fault_estimate"),
    ],
)
def test_vector_env_gives_the_single_envs_estimates(state_source, observation):
    # Over an episode boundary (0.1 s episodes, autoreset) the batched estimates equal N
    # single wrapped envs' to 1e-9, dtypes too; the vector env's kinds are the codes of the
    # single env's names.
    options = {
        "identification": {"memory": 0.2},
        "state_source": state_source,
        "observation": observation,
    }
    scenarios = early_faults()
    n = len(scenarios)
    vec = FlexarmVectorEnv(num_envs=n, scenario=scenarios, duration=0.1, monitor=options)
    singles = [ResidualMonitor(FlexarmEnv(scenario=s, duration=0.1), **options) for s in scenarios]
    vobs, vinfo = vec.reset(seed=4)
    sinfos = [env.reset(seed=4 + i)[1] for i, env in enumerate(singles)]
    rng = np.random.default_rng(1)
    pending = [False] * n
    for _ in range(70):
        actions = rng.uniform(-0.3, 0.3, (n, 2)).astype(np.float32)
        vobs, _, _, _, vinfo = vec.step(actions)
        for i, env in enumerate(singles):
            if pending[i]:
                sobs, sinfos[i] = env.reset()
                pending[i] = False
            else:
                sobs, _, term, trunc, sinfos[i] = env.step(actions[i])
                pending[i] = term or trunc
            # The observation ends with r_theta (not with fault_estimate), the identified
            # effectiveness and added torque. Equal to the last bit: the single env runs the
            # same compiled monitor and identification as a batch of one.
            np.testing.assert_array_equal(vobs[i], sobs)
            estimate = sinfos[i]["fault_estimate"]
            appended = [estimate["effectiveness"], estimate["bias"]]
            if observation == "residual_identification":
                appended.insert(0, sinfos[i]["residual"][:2])
            else:
                assert sobs.shape == (16,)
            np.testing.assert_allclose(
                sobs[-2 * len(appended):], np.concatenate(appended).astype(np.float32),
                rtol=1e-6, atol=1e-7,
            )  # fmt: skip
            for key in ESTIMATE_KEYS:
                v, s = vinfo["fault_estimate"][key][i], sinfos[i]["fault_estimate"][key]
                if key == "kind":
                    assert v.dtype == np.int64 and s.dtype == object
                    assert [FAULT_ESTIMATE_KINDS[c] for c in v] == s.tolist()
                    assert v.tolist() == [FAULT_ESTIMATE_CODES[name] for name in s]
                else:
                    assert v.dtype == s.dtype, key
                    np.testing.assert_allclose(v, s, rtol=1e-9, atol=1e-12, err_msg=key)
    kinds = vinfo["fault_estimate"]["kind"]
    assert kinds.shape == (n, 2)


@pytest.mark.parametrize(("observation", "size"), [("residual_identification", 18),
                                                  ("fault_estimate", 16)])  # fmt: skip
def test_the_identification_observation_needs_the_identification(observation, size):
    for make in (
        lambda: ResidualMonitor(FlexarmEnv(), observation=observation),
        lambda: FlexarmVectorEnv(num_envs=2, monitor={"observation": observation}),
    ):
        with pytest.raises(
            ValueError, match=f"observation='{observation}'.*needs identification=True"
        ):
            make()
    env = ResidualMonitor(FlexarmEnv(), observation=observation, identification=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (size,) and env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs[-4:], [1.0, 1.0, 0.0, 0.0])  # healthy until detected


@pytest.mark.parametrize(
    ("identification", "match"),
    [
        ("yes", "identification must be None, a bool or a dict"),
        ({"memroy": 1.0}, "unknown identification options"),
        ({"memory": 0.0}, r"identification\['memory'\]"),
        ({"effectiveness_tolerance": 0.7}, r"identification\['effectiveness_tolerance'\]"),
        ({"bias_tolerance": -1.0}, r"identification\['bias_tolerance'\]"),
        ({"bias_tolerance": (0.1, 0.2, 0.3)}, r"identification\['bias_tolerance'\]"),
        ({"min_confidence": 1.5}, r"identification\['min_confidence'\]"),
        ({"initial_covariance": float("nan")}, r"identification\['initial_covariance'\]"),
        ({"drift": 1}, r"identification\['drift'\]"),
    ],
)
def test_bad_identification_options_give_the_same_error_from_both_envs(identification, match):
    with pytest.raises(ValueError, match=match) as single:
        ResidualMonitor(FlexarmEnv(), identification=identification)
    with pytest.raises(ValueError) as vector:
        FlexarmVectorEnv(num_envs=2, monitor={"identification": identification})
    assert str(vector.value) == str(single.value)


# ---------------------------------------------------------------------------- the script


def test_case_studies_script_draws_the_identification(tmp_path):
    script = load_script("case_studies")
    out = tmp_path / "cs"
    argv = ["--cases", "2", "--duration", "5.6", "--identification", "--out", str(out)]
    assert script.main([*argv, "--jobs", "1"]) == 0
    path = out / "case2_identification.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (out / "case_studies.md").read_text()
    assert "## Fault identification" in table and "Met (both within 0.5 s" in table
    report = json.loads((out / "case_studies.json").read_text())
    (run,) = report["identification"]
    assert run["case"] == 2 and run["faults"][0]["met"]
    for bad in (["--sensing", "telepathy"], ["--draws", "0"], ["--memory", "0"]):
        with pytest.raises(SystemExit):
            script.main([*bad, "--out", str(tmp_path)])


@pytest.mark.slow
def test_noisy_observer_sensing_runs_and_estimates():
    # The README's measured-output sensing (noise, 5 % model error, the slow EKF, Kr = 5):
    # case 2's estimate ends near the truth (the README's table has the numbers).
    series = run_case(2, duration=10.0, identification={"memory": 2.0}, sensing="noisy-observer")
    (row,) = summarize_identification(2, series)
    assert row["detection"] is not None and row["final_kind"] == "effectiveness"
    assert abs(row["final_effectiveness"] - 0.1) < 0.05


def test_same_step_autoreset_carries_the_estimates_into_final_info():
    from gymnasium.vector import AutoresetMode

    n = 8
    scenarios = early_faults() + [Scenario()] * (n - 3)
    vec = FlexarmVectorEnv(
        num_envs=n, scenario=scenarios, duration=0.1,
        monitor={"identification": True}, autoreset_mode=AutoresetMode.SAME_STEP,
    )  # fmt: skip
    singles = [ResidualMonitor(FlexarmEnv(scenario=s, duration=0.1), identification=True)
               for s in scenarios]  # fmt: skip
    vec.reset(seed=1)
    for i, env in enumerate(singles):
        env.reset(seed=1 + i)
    for _ in range(50):
        _, _, term, trunc, info = vec.step(np.zeros((n, 2)))
        ended = [env.step(np.zeros(2)) for env in singles]
        if (term | trunc).any():
            final = info["final_info"]["fault_estimate"]
            assert [FAULT_ESTIMATE_KINDS[c] for c in final["kind"][1]] == ["none", "bias"]
            for i, (*_, s_info) in enumerate(ended):
                assert final["_effectiveness"][i]
                names = [FAULT_ESTIMATE_KINDS[c] for c in final["kind"][i]]
                assert names == s_info["fault_estimate"]["kind"].tolist()
                np.testing.assert_allclose(final["effectiveness"][i],
                                           s_info["fault_estimate"]["effectiveness"])  # fmt: skip
            # and the first step of the new episodes: the healthy estimate
            assert (
                info["fault_estimate"]["kind"].tolist() == [[FAULT_ESTIMATE_CODES["none"]] * 2] * n
            )
            return
    raise AssertionError("no episode ended")
