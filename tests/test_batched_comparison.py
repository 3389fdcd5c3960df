"""The batched comparison: EpisodeMetrics against an independent computation, the vector env's
batched rows against the single env's, chunking independence, bad options."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from roundoff import gap

from flexarm_gym.agents.experiments import evaluation as ev
from flexarm_gym.agents.experiments.rollout import TraceRecorder, run_episode
from flexarm_gym.agents.learned import RowPolicy, load_policy, make_policy_env, shipped_policies
from flexarm_gym.agents.pd import PDController
from flexarm_gym.envs.episode_metrics import EpisodeMetrics, expected_isolation_codes
from flexarm_gym.envs.vector_env import FlexarmVectorEnv
from flexarm_gym.scenario import ActuatorFault, Scenario, paper_case
from flexarm_gym.wrappers import ResidualMonitor

#: Short episodes (s): the paper's cases are compressed in time to fit.
DURATION = 3.0

#: The torque limits of Flexarm-v0 (N m).
LIMIT = np.asarray(gym.make("Flexarm-v0").unwrapped.torque_limit, dtype=float)

#: What a row must reproduce exactly (all of it but the wall time).
COMPARED = [key for key in ev.ROW_KEYS if key != "wall_time"]


def _compressed(scenario: Scenario, factor: float) -> Scenario:
    """The scenario with every event time multiplied by ``factor`` (same name)."""
    d = scenario.to_dict()
    for event in (*d["faults"], *d["contacts"]):
        for key in ("start", "end"):
            if event.get(key) is not None:
                event[key] *= factor
    return Scenario.from_dict(d)


def _suite() -> list[Scenario]:
    """Paper cases 1-4 (events at a tenth of their times), fault-free, random scenarios with
    contacts on each link and a total loss, and stuck motors whose episodes terminate."""
    randoms = {s.name: s for s in ev.build_suite(12, 0, DURATION)}
    stuck = [
        Scenario(name=name, faults=[ActuatorFault(joint=2, start=0.5, kind="stuck", value=v)])
        for name, v in (("stuck_2", 5.0), ("stuck_2_hard", 10.0))
    ]
    return [
        *(_compressed(paper_case(k), 0.1) for k in (1, 2, 3, 4)),
        Scenario(name="fault_free"),
        *(randoms[name] for name in ("random_000", "random_001", "random_003", "random_008")),
        *stuck,
    ]


def _tiny_policy(tmp_path, name: str, algo: str, flavour: str) -> str:
    """An untrained policy folder (seeded): its actions are far from zero."""
    from stable_baselines3 import PPO, SAC

    folder = tmp_path / name
    folder.mkdir()
    env = make_policy_env(flavour, "paper_case_1", duration=1.0)
    if algo == "ppo":
        model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0,
                    policy_kwargs={"net_arch": [16, 16], "log_std_init": -1.0})  # fmt: skip
    else:
        model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [16]}, buffer_size=10, seed=0)
    model.save(folder / "model.zip")
    env.close()
    config = {"name": name, "algo": algo, "flavour": flavour, "inner_steps": 10,
              "correction_limit": [15.0, 10.0], "training": {"timesteps": 0}}  # fmt: skip
    (folder / "config.json").write_text(json.dumps(config))
    return str(folder)


@pytest.fixture(scope="module")
def tiny_policies(tmp_path_factory):
    """PPOs on the compensated fault-aware and identified flavours, a SAC on the compensated."""
    tmp = tmp_path_factory.mktemp("policies")
    return {
        "tiny_ppo": _tiny_policy(tmp, "tiny_ppo", "ppo", "compensated_fault_aware"),
        "tiny_sac": _tiny_policy(tmp, "tiny_sac", "sac", "compensated"),
        "tiny_ppo_identified": _tiny_policy(
            tmp, "tiny_ppo_identified", "ppo", "compensated_identified"
        ),
    }


# --------------------------------------------------------------------------------------------
# The accumulator
# --------------------------------------------------------------------------------------------

_TRACE_KEYS = ("time", "theta_c", "theta_c_ref", "u_commanded", "fault_active",
               "contact_active", "isolation", "first_detection_time")  # fmt: skip


def _independent_metrics(trace: dict[str, np.ndarray], onset: float | None) -> dict:
    """The comparison's metrics from a recorded trace, with numpy and the paper's rule
    written out (r1: motor-1 fault or any contact; r2: motor-2 fault or a link-2 contact)."""
    t = trace["time"]
    e = trace["theta_c_ref"] - trace["theta_c"]
    u = trace["u_commanded"]
    e2 = np.sum(e**2, axis=1)
    f, c = trace["fault_active"].astype(bool), trace["contact_active"].astype(bool)
    r1 = f[:, 0] | c[:, 0] | c[:, 1]
    r2 = f[:, 1] | c[:, 1]
    names = np.array(["none", "joint_1", "joint_2", "joints_1_2"])
    expected = names[r1 + 2 * r2]
    detail = {}
    for label in sorted(set(expected) - {"none"}):
        seen = trace["isolation"][(expected == label) & (trace["isolation"] != "none")]
        if len(seen) == 0:
            detail[label] = None
            continue
        values, counts = np.unique(seen.astype(str), return_counts=True)
        best = counts.max()
        detail[label] = max(v for v, n in zip(values, counts, strict=True) if n == best)
    judged = {k: v for k, v in detail.items() if v is not None}
    last = float(trace["first_detection_time"][-1])
    detection = last if math.isfinite(last) else None
    post = t >= onset if onset is not None else np.zeros(len(t), bool)
    return {
        "rmse": np.sqrt(np.mean(e2)),
        "rmse_post_onset": np.sqrt(np.mean(e2[post])) if post.any() else None,
        "max_error": np.max(np.abs(e)),
        "rms_torque": np.sqrt(np.mean(np.sum(u**2, axis=1))),
        "saturation_fraction": np.mean(np.any(np.abs(u) >= 0.999 * LIMIT, axis=1)),
        "detection_time": detection,
        "isolation_detail": detail,
        "isolation_correct": None
        if onset is None or not judged
        else all(k == v for k, v in judged.items()),
        "n_steps": len(t),
        "end_time": float(t[-1]),
    }


@pytest.fixture(scope="module")
def traced():
    """PD episodes recorded at every control period (with the one-env adapter's result)."""
    out = []
    for name in ("random_008", "random_000"):  # contacts on both links; faults and contacts
        scenario = next(s for s in ev.build_suite(12, 0, DURATION) if s.name == name)
        monitor = ResidualMonitor(gym.make("Flexarm-v0", scenario=scenario, duration=DURATION))
        metrics = ev.ComparisonMetrics(monitor)
        recorder = TraceRecorder(metrics, _TRACE_KEYS, include_reset=False)
        episode = run_episode(recorder, PDController(recorder), [metrics, recorder], seed=0)
        out.append((scenario, episode.records[0], episode.records[1]))
        recorder.close()
    return out


def _check(result: dict, expected: dict) -> None:
    # Running sums against numpy's: the same n steps' squares (2 per step, all >= 0) summed in
    # another order, then a division and a square root; counts, maxima and times are exact.
    rel = gap(2 * expected["n_steps"] + 4, 1.0)
    for key, value in expected.items():
        if isinstance(value, float | np.floating):
            assert result[key] == pytest.approx(value, rel=rel, abs=0), key
        else:
            assert result[key] == value, key


def test_episode_metrics_match_an_independent_computation_from_a_trace(traced):
    for scenario, adapter_result, trace in traced:
        assert len(set(trace["isolation"])) > 1  # the monitor did raise labels
        expected = _independent_metrics(trace, scenario.onset_time())
        _check(adapter_result, expected)
        assert adapter_result["onset_time"] == scenario.onset_time()

    # The N-env class fed the two traces side by side, env 1 ending at half its trace and
    # env 2 not stepped at all: each env's row is that of its own steps.
    (s0, _, a), (s1, _, b) = traced
    half = len(b["time"]) // 2
    acc = EpisodeMetrics(3, LIMIT)
    acc.reset(np.ones(3, bool), [s0.onset_time(), s1.onset_time(), None])
    codes = {"none": 0, "joint_1": 1, "joint_2": 2, "joints_1_2": 3}
    for k in range(len(a["time"])):
        mask = np.array([True, k < half, False])
        rows = [a, b if k < half else a, a]
        stack = {key: np.stack([r[key][min(k, len(r[key]) - 1)] for r in rows])
                 for key in _TRACE_KEYS if key != "isolation"}  # fmt: skip
        iso = np.array([codes[r["isolation"][min(k, len(r["isolation"]) - 1)]] for r in rows])
        acc.update(
            mask, stack["time"], stack["theta_c"], stack["theta_c_ref"], stack["u_commanded"],
            stack["fault_active"], stack["contact_active"], iso, stack["first_detection_time"],
        )  # fmt: skip
    _check(acc.result(0), _independent_metrics(a, s0.onset_time()))
    _check(acc.result(1), _independent_metrics({k: v[:half] for k, v in b.items()},
                                               s1.onset_time()))  # fmt: skip
    assert acc.result(2)["n_steps"] == 0 and acc.result(2)["end_time"] == 0.0


def test_a_non_finite_step_is_left_out_of_the_sums_but_its_time_is_kept():
    acc = EpisodeMetrics(2, [5.0, 2.0])
    acc.reset(np.ones(2, bool), [0.5, None])
    zeros = np.zeros((2, 2))
    for t, th in ((0.4, [[0.1, 0.0], [0.0, 0.0]]), (0.6, [[np.nan, 0.0], [0.2, 0.0]])):
        acc.update(None, np.full(2, t), np.array(th), zeros, zeros, zeros.astype(bool),
                   zeros.astype(bool), np.zeros(2, int), np.full(2, np.inf))  # fmt: skip
    first, second = acc.result(0), acc.result(1)
    assert first["n_steps"] == 1 and first["end_time"] == 0.6 and first["rmse"] == 0.1
    assert first["rmse_post_onset"] is None  # the only post-onset step was not finite
    assert second["n_steps"] == 2 and second["rmse"] == pytest.approx(math.sqrt(0.02))


def test_expected_isolation_codes_are_the_label_rule_batched():
    events = np.array([[f1, f2, c1, c2] for f1 in (0, 1) for f2 in (0, 1)
                       for c1 in (0, 1) for c2 in (0, 1)], dtype=bool)  # fmt: skip
    codes = expected_isolation_codes(events[:, :2], events[:, 2:])
    labels = [ev.expected_isolation_label(e[:2], e[2:]) for e in events]
    assert [ev.ISOLATION_CODES[label] for label in labels] == codes.tolist()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_envs": 0, "torque_limit": [5, 2]}, "n_envs must be a positive integer, got 0"),
        ({"n_envs": 2, "torque_limit": [5, -2]}, "torque_limit must be two positive"),
        ({"n_envs": 2, "torque_limit": [5]}, "torque_limit"),
        ({"n_envs": 2, "torque_limit": [5, 2], "saturation_ratio": 1.5}, "saturation_ratio"),
    ],
)
def test_bad_accumulator_options_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EpisodeMetrics(**kwargs)


def test_bad_vector_env_options_are_named():
    with pytest.raises(ValueError, match="metrics must be True or False, got 'yes'"):
        FlexarmVectorEnv(2, monitor=True, metrics="yes")
    with pytest.raises(ValueError, match="metrics=True needs the monitor"):
        FlexarmVectorEnv(2, metrics=True)
    with pytest.raises(
        ValueError, match="monitor_info must be one of True, False, 'record', got 0"
    ):
        FlexarmVectorEnv(2, monitor=True, monitor_info=0)
    with pytest.raises(ValueError, match="chunk_size must be a positive int, got 0"):
        ev.comparison_units([], chunk_size=0)
    with pytest.raises(ValueError, match="at least one scenario"):
        ev.closed_loop_batch("pd", [], 1.0)
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        ev.compare_chunk("nope", [Scenario()], 0.1)


def test_without_monitor_info_the_infos_leave_the_monitor_keys_out():
    envs = FlexarmVectorEnv(2, monitor=True, metrics=True, monitor_info=False, duration=0.1)
    _, info = envs.reset(seed=0)
    _, _, _, _, info = envs.step(np.zeros((2, 2)))
    assert "residual" not in info and "theta_c" in info
    assert envs.metrics.result(0)["n_steps"] == 1


# --------------------------------------------------------------------------------------------
# Batched rows against the single env's
# --------------------------------------------------------------------------------------------


def _assert_same_rows(batch: list[dict], single: list[dict]) -> None:
    assert [r["scenario"] for r in batch] == [r["scenario"] for r in single]
    for b, s in zip(batch, single, strict=True):
        for key in COMPARED:
            assert b[key] == s[key], (s["policy"], s["scenario"], key, b[key], s[key])


@pytest.mark.parametrize("policy", ["pd", "comp_pd"])
def test_batched_baseline_rows_equal_the_single_env_rows(policy):
    suite = _suite()
    batch = ev.compare_chunk(policy, suite, DURATION)
    single = [ev.compare_episode(policy, s, DURATION) for s in suite]
    _assert_same_rows(batch, single)
    by = {r["scenario"]: r for r in batch}
    assert by["stuck_2"]["terminated"] and by["stuck_2"]["end_time"] < 2.5  # ended early
    assert by["stuck_2"]["n_steps"] == round(by["stuck_2"]["end_time"] / 0.002)
    assert not by["fault_free"]["terminated"] and by["fault_free"]["n_steps"] == 1500
    assert by["paper_case_4"]["isolation_detail"]  # contacts judged, as on one env
    assert any(r["isolation_correct"] is not None for r in batch)


@pytest.mark.parametrize("name", ["tiny_ppo", "tiny_sac", "tiny_ppo_identified"])
def test_batched_learned_rows_equal_the_single_env_rows(tiny_policies, name):
    """Compensating two-rate loops: on the vector env's inner_pd, the policy row by row."""
    suite = [s for s in _suite() if s.name in ("paper_case_1", "paper_case_4", "random_000",
                                                "random_001", "stuck_2", "stuck_2_hard")]  # fmt: skip
    folder = tiny_policies[name]
    batch = ev.compare_chunk(name, suite, DURATION, folder)
    single = [ev.compare_episode(name, s, DURATION, folder) for s in suite]
    _assert_same_rows(batch, single)
    assert any(r["terminated"] for r in batch)


def test_batched_rows_of_a_shipped_policy_equal_the_single_env_rows():
    methods = ev.available_methods()
    run = methods["ppo_fault_aware"][0]
    suite = [s for s in _suite() if s.name in ("paper_case_2", "random_008", "stuck_2")]
    batch = ev.compare_chunk("ppo_fault_aware", suite, DURATION, run.folder, run=run.name)
    single = [ev.compare_episode("ppo_fault_aware", s, DURATION, run.folder, run=run.name)
              for s in suite]  # fmt: skip
    _assert_same_rows(batch, single)


def test_row_policy_acts_as_predict_on_each_row(tiny_policies):
    """A batched forward pass rounds differently; RowPolicy must not."""
    rng = np.random.default_rng(0)
    folders = [*tiny_policies.values(), *map(str, shipped_policies())]
    for folder in folders:
        model, _ = load_policy(folder)
        size = model.observation_space.shape[0]
        obs = (rng.standard_normal((64, size)) * 0.7).astype(np.float32)
        expected = np.stack([model.predict(o, deterministic=True)[0] for o in obs])
        actions, _ = RowPolicy(model).predict(obs)
        assert actions.dtype == expected.dtype
        np.testing.assert_array_equal(actions, expected, err_msg=folder)
    with pytest.raises(ValueError, match="deterministically"):
        RowPolicy(model).predict(obs, deterministic=False)
    with pytest.raises(ValueError, match=r"a batch \(n, obs_dim\)"):
        RowPolicy(model).predict(obs[0])


# --------------------------------------------------------------------------------------------
# Chunks
# --------------------------------------------------------------------------------------------


def test_the_chunks_depend_on_the_jobs_alone_and_give_the_same_rows(tiny_policies):
    """Chunks of 2 on 1 and on 2 workers, and one chunk per run: the same rows, in job order."""
    suite = [s for s in _suite() if s.name in ("paper_case_1", "fault_free", "random_000",
                                                "stuck_2", "random_003")]  # fmt: skip
    policies = {"pd": None, "comp_pd": None, "tiny_ppo": tiny_policies["tiny_ppo"]}
    jobs = ev.comparison_jobs(suite, policies, 1.0, series_for=["paper_case_1"])
    units = ev.comparison_units(jobs, chunk_size=2)
    # one series episode per run; the other 4 scenarios of each run in chunks of 2
    assert sum(isinstance(u, ev.ComparisonJob) for u, _ in units) == 3
    chunks = [u for u, _ in units if isinstance(u, ev.ComparisonChunk)]
    assert [len(c.scenarios) for c in chunks] == [2, 2] * 3
    assert sorted(i for _, indices in units for i in indices) == list(range(len(jobs)))
    assert len({c.key() for c in chunks}) == len(chunks)
    rows = {
        (workers, size): ev.run_comparison(jobs, workers, chunk_size=size)
        for workers, size in ((1, 2), (2, 2), (1, ev.CHUNK_SIZE))
    }
    reference = rows[(1, 2)]
    assert [(r["policy"], r["scenario"]) for r in reference] == [
        (j.policy, j.scenario.name) for j in jobs
    ]
    assert "series" in reference[0] and reference[0]["scenario"] == "paper_case_1"
    for other in rows.values():
        for a, b in zip(reference, other, strict=True):
            assert {k: a[k] for k in COMPARED} == {k: b[k] for k in COMPARED}
