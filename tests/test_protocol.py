"""Tests of the evaluation protocol (flexarm_gym.agents.experiments.protocol) and of the held-out suite."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from rliable import metrics
from roundoff import gap

from flexarm_gym.agents.experiments import evaluation as ev
from flexarm_gym.agents.experiments import protocol as pr
from flexarm_gym.scenario import ActuatorFault, Contact, Scenario

# --------------------------------------------------------------------------------------------
# The statistics, against rliable and against direct computations
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (3, 5), (5, 55), (10, 4)])
def test_fast_iqm_and_improvement_equal_rliables(shape):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    x = rng.random(shape)
    y = np.round(rng.random((shape[0] + 1, shape[1])), 1)  # ties with a rounded x below
    # The same kept scores summed in another order, then one division: the scores are >= 0, so
    # each mean is within gamma(kept + 1) of the exact one, relatively.
    kept = x.size - 2 * int(0.25 * x.size)
    assert pr.iqm(x) == pytest.approx(metrics.aggregate_iqm(x), rel=gap(kept + 1, 1.0), abs=0)
    for a, b in ((x, y), (np.round(x, 1), y), (x, x)):
        expected = metrics.probability_of_improvement(a, b)
        # Per scenario an exact count of halves and one division; the mean over the scenarios
        # of values in [0, 1] adds a sum and a division.
        bound = gap(a.shape[1] + 2, 1.0)
        assert pr.improvement_probability(a, b) == pytest.approx(expected, abs=bound)


def test_one_run_gives_zero_width_run_intervals_and_several_runs_do_not():
    rng = np.random.default_rng(0)
    single = {"one": rng.random((1, 20))}
    several = {"five": rng.random((5, 20))}
    a = pr.aggregate_intervals(single, reps=200)["one"]
    for stat in ("iqm", "mean"):
        assert a[stat]["low"] == a[stat]["point"] == a[stat]["high"]
    assert a["iqm"]["point"] == pytest.approx(metrics.aggregate_iqm(single["one"]))
    assert a["mean"]["point"] == pytest.approx(single["one"].mean())
    b = pr.aggregate_intervals(several, reps=200)["five"]
    for stat in ("iqm", "mean"):
        assert b[stat]["low"] < b[stat]["point"] < b[stat]["high"]
    # resampling the scenarios too widens the single run's interval
    c = pr.aggregate_intervals(single, reps=200, task_bootstrap=True)["one"]
    assert c["mean"]["low"] < c["mean"]["point"] < c["mean"]["high"]


def test_the_bootstrap_is_seeded_independent_of_the_other_methods_and_restores_numpy():
    rng = np.random.default_rng(1)
    scores = {"a": rng.random((4, 10)), "b": rng.random((3, 10))}
    np.random.seed(123)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    both = pr.aggregate_intervals(scores, reps=100, seed=5)
    alone = pr.aggregate_intervals({"b": scores["b"]}, reps=100, seed=5)
    assert both["b"] == alone["b"]
    assert pr.aggregate_intervals(scores, reps=100, seed=5) == both
    assert pr.aggregate_intervals(scores, reps=100, seed=6) != both
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002


def test_improvement_probability_of_a_method_that_is_always_better():
    low = np.full((2, 6), 0.1)
    high = np.full((3, 6), 0.2)
    out = pr.improvement_probabilities({"x": low, "y": high}, [("x", "y"), ("y", "x")], reps=50)
    assert out["x>y"] == {"point": 1.0, "low": 1.0, "high": 1.0}  # lower scores are better
    assert out["y>x"]["point"] == 0.0
    same = pr.improvement_probabilities({"x": low, "z": low.copy()}, [("x", "z")], reps=50)
    assert same["x>z"]["point"] == 0.5


def test_performance_profiles_count_the_scores_at_most_tau():
    rng = np.random.default_rng(2)
    scores = {"a": rng.random((3, 8))}
    taus = np.linspace(0.0, 1.0, 11)
    p = pr.performance_profiles(scores, taus, reps=100)["a"]
    direct = [np.mean(scores["a"] <= t) for t in taus]
    np.testing.assert_allclose(p["profile"], direct)
    assert np.all(np.diff(p["profile"]) >= 0.0)
    assert all(lo <= v <= hi for lo, v, hi in zip(p["low"], p["profile"], p["high"], strict=True))


def test_paired_differences_are_those_of_the_run_means():
    x = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    y = np.array([[2.0, 1.0, 2.5]])
    p = pr.paired_differences({"x": x, "y": y}, "x", "y", ["s0", "s1", "s2"], reps=100)
    assert p["per_scenario"] == {"s0": 0.0, "s1": 1.0, "s2": -0.5}
    assert p["mean"]["point"] == pytest.approx(0.5 / 3)
    assert p["mean"]["low"] <= p["mean"]["point"] <= p["mean"]["high"]
    assert p["median"] == 0.0 and p["x_better"] == pytest.approx(1 / 3) and p["n"] == 3


def test_bad_reps_are_refused():
    for bad in (0, 9, 2.5, True):
        with pytest.raises(ValueError, match="reps"):
            pr.aggregate_intervals({"a": np.ones((1, 2))}, reps=bad)


# --------------------------------------------------------------------------------------------
# Groups, score matrices and the report
# --------------------------------------------------------------------------------------------


def _suite():
    return [
        Scenario(
            name="paper_case_1", faults=(ActuatorFault(1, 5.0, "effectiveness", effectiveness=0.1),)
        ),
        Scenario(name="fault_free"),
        Scenario(
            name="random_000",
            faults=(ActuatorFault(2, 2.0, "bias", bias=0.5),),
            contacts=(Contact(2, 0.5, 1.0, 2.0, (1.0, 0.0)),),
        ),  # fmt: skip
        Scenario(name="random_001", faults=(ActuatorFault(1, 2.0, "total_loss"),)),
    ]


def _rows(scores_by_run):
    """Rows from {(method, run): [score per scenario of _suite()]}."""
    rows = []
    for (method, run), scores in scores_by_run.items():
        for s, score in zip(_suite(), scores, strict=True):
            onset = s.onset_time()
            rows.append({
                "policy": method, "run": run, "scenario": s.name, "onset_time": onset,
                "rmse": 9.0 if onset is not None else score,
                "rmse_post_onset": score if onset is not None else None,
                "terminated": score > 1.0,
            })  # fmt: skip
    return rows


def test_scenario_groups():
    groups = pr.scenario_groups(_suite())
    assert groups == {
        "all": ["paper_case_1", "fault_free", "random_000", "random_001"],
        "fault_free": ["fault_free"],
        "faulted": ["paper_case_1", "random_000", "random_001"],
        "kind:bias": ["random_000"],
        "kind:effectiveness": ["paper_case_1"],
        "kind:total_loss": ["random_001"],
        "kind:contact": ["random_000"],
        "paper_case_1": ["paper_case_1"],
    }
    suite = ev.build_suite(20, 0, 30.0)
    groups = pr.scenario_groups(suite)
    # random_018 is an event-free draw: fault_free's episode again, scored once.
    assert pr.duplicate_scenarios(suite) == {"random_018": "fault_free"}
    assert groups["all"] == [s.name for s in suite if s.name != "random_018"]
    assert groups["fault_free"] == ["fault_free"]
    assert sorted(groups["fault_free"] + groups["faulted"]) == sorted(groups["all"])
    assert [g for g in groups if g.startswith("paper_case_")] == [f"paper_case_{k}" for k in
                                                                 (1, 2, 3, 4)]  # fmt: skip


def test_score_matrices_use_post_onset_rmse_with_events_and_refuse_gaps():
    rows = _rows({("m", "m_s1"): [0.1, 0.2, 0.3, 0.4], ("m", "m_s0"): [0.5, 0.6, 0.7, 0.8]})
    names = [s.name for s in _suite()]
    m = pr.score_matrices(rows, ["m"], names)["m"]
    np.testing.assert_array_equal(m, [[0.5, 0.6, 0.7, 0.8], [0.1, 0.2, 0.3, 0.4]])  # by run
    with pytest.raises(ValueError, match="no rows for"):
        pr.score_matrices(rows[1:], ["m"], names)
    with pytest.raises(ValueError, match="two rows"):
        pr.score_matrices(rows + rows[:1], ["m"], names)
    with pytest.raises(ValueError, match="no rows of method"):
        pr.score_matrices(rows, ["other"], names)


def test_the_report_says_how_many_runs_and_what_single_runs_mean():
    rows = _rows({
        ("comp_pd", "comp_pd"): [0.2, 0.1, 0.3, 0.4],
        ("a_fault_aware", "a1"): [0.1, 0.05, 0.2, 2.0],
        ("a_fault_aware", "a2"): [0.15, 0.06, 0.1, 0.3],
        ("a_blind", "b1"): [0.3, 0.05, 0.3, 0.5],
    })  # fmt: skip
    pairs = pr.default_pairs({"a_fault_aware": ("a", "fault_aware"), "a_blind": ("a", "blind")})
    assert pairs == [("a_fault_aware", "a_blind"), ("a_fault_aware", "comp_pd"),
                     ("a_blind", "comp_pd")]  # fmt: skip
    methods = ["comp_pd", "a_blind", "a_fault_aware"]
    report = pr.evaluation_report(rows, _suite(), methods, pairs, reps=50, n_taus=11)
    json.dumps(report, allow_nan=False)
    assert report["runs"] == {"comp_pd": ["comp_pd"], "a_blind": ["b1"],
                              "a_fault_aware": ["a1", "a2"]}  # fmt: skip
    assert report["terminated"]["a_fault_aware"]["faulted"] == 1
    assert report["terminated"]["a_fault_aware"]["kind:total_loss"] == 1
    faulted = report["aggregates"]["faulted"]
    assert faulted["a_fault_aware"]["mean"]["point"] == pytest.approx(
        np.mean([0.1, 0.2, 2.0, 0.15, 0.1, 0.3])
    )
    assert report["paired"]["a_fault_aware-a_blind"]["per_scenario"]["random_001"] == (
        pytest.approx(1.15 - 0.5)
    )
    assert len(report["profiles"]["taus"]) == 11
    text = pr.report_markdown(report)
    assert "Runs (training seeds) per method: comp_pd 1, a_blind 1, a_fault_aware 2" in text
    assert "2 of 3 methods have a single run (comp_pd, a_blind)" in text
    assert "a_fault_aware > a_blind" in text


def test_headline_checks_judge_each_criterion_and_pick_the_best_residual_method():
    flavours = {"a_blind": ("a", "blind"), "a_comp": ("a", "compensated_fault_aware"),
                "a_obs": ("a", "fault_aware")}  # fmt: skip
    pairs = pr.default_pairs(flavours)
    assert ("a_comp", "a_obs") in pairs and ("a_comp", "a_blind") in pairs
    gated = {"p_blind": ("p", "blind"), "p_ci": ("p", "compensated_identified"),
             "p_gi": ("p", "gated_identified"), "p_ge": ("p", "gated_estimate"),
             "p_c": ("p", "compensated"), "q_gi": ("q", "gated_identified")}  # fmt: skip
    ablations = [pair for pair in pr.default_pairs(gated) if "comp_pd" not in pair
                 and "p_blind" not in pair]  # fmt: skip
    # Within one algorithm only: q_gi has no q_ci to be compared with.
    assert ablations == [("p_gi", "p_ci"), ("p_ge", "p_gi"), ("p_ge", "p_c")]
    # A longer-trained method is paired with the blind method of its own budget.
    from flexarm_gym.agents.experiments.evaluation import training_group

    short, long = ({"algo": "ppo", "training": {"timesteps": n}} for n in (300_000, 10**6))
    assert training_group(short) == "ppo, 300000 steps"
    assert training_group({"algo": "sac"}) == "sac"
    budgets = {"b": (training_group(short), "blind"), "g": (training_group(short), "gated_estimate"),
               "b1m": (training_group(long), "blind"), "g1m": (training_group(long), "gated_estimate")}  # fmt: skip
    by_budget = pr.default_pairs(budgets)
    assert ("g1m", "b1m") in by_budget and ("g", "b") in by_budget
    assert ("g1m", "b") not in by_budget and ("g", "b1m") not in by_budget
    # Two methods of one flavour in one group (other hyperparameters): both are paired.
    twins = {"b": ("p", "blind"), "b_long": ("p", "blind"), "c": ("p", "compensated"),
             "ge": ("p", "gated_estimate")}  # fmt: skip
    twin_pairs = pr.default_pairs(twins)
    for pair in [("ge", "b"), ("ge", "b_long"), ("b", "comp_pd"), ("b_long", "comp_pd"),
                 ("ge", "c")]:  # fmt: skip
        assert pair in twin_pairs
    # Scenarios: paper_case_1, fault_free, random_000, random_001 (see _suite).
    good = {
        ("comp_pd", "comp_pd"): [0.2, 0.3, 0.3, 0.4],
        ("a_blind", "b1"): [0.5, 0.08, 0.6, 0.9], ("a_blind", "b2"): [0.6, 0.09, 0.7, 0.8],
        ("a_comp", "c1"): [0.1, 0.05, 0.1, 0.2], ("a_comp", "c2"): [0.12, 0.06, 0.12, 0.15],
        ("a_obs", "o1"): [0.4, 0.07, 0.5, 0.6], ("a_obs", "o2"): [0.45, 0.07, 0.5, 0.6],
    }  # fmt: skip
    methods = ["comp_pd", "a_blind", "a_obs", "a_comp"]
    report = pr.evaluation_report(_rows(good), _suite(), methods, pairs, reps=200, n_taus=5)
    assert pr.headline_method(report, flavours) == ("a_comp", "a_blind")
    checks = pr.headline_checks(report, "a_comp", "a_blind")
    assert len(checks) == 6 and all(c["passed"] for c in checks), checks
    # Worse than comp_pd on the paper case, a termination (comp_pd has none), much worse than
    # comp_pd on random_001 (mean 0.825 > 1.5 x 0.4 + 0.1), worse fault-free tracking: each
    # criterion fails on its own.
    bad = dict(good)
    bad[("a_comp", "c1")] = [0.35, 0.2, 0.1, 1.5]  # case 1 above comp_pd, terminated (> 1)
    report = pr.evaluation_report(_rows(bad), _suite(), methods, pairs, reps=200, n_taus=5)
    passed = [c["passed"] for c in pr.headline_checks(report, "a_comp", "a_blind")]
    assert passed[2:] == [False, False, False, False]
    assert [e["scenario"] for e in report["regret"]["a_comp"]] == ["random_001"]
    text = pr.checks_markdown("a_comp", pr.headline_checks(report, "a_comp", "a_blind"))
    assert "| **no** |" in text and "The headline claim's criteria for a_comp" in text
    # No blind method of that algorithm: no headline.
    assert pr.headline_method(report, {"a_comp": ("a", "compensated_fault_aware")}) is None


# --------------------------------------------------------------------------------------------
# Several runs of one method through the comparison
# --------------------------------------------------------------------------------------------


def test_runs_of_a_method_are_grouped_and_each_is_scored(tmp_path):
    from stable_baselines3 import PPO

    from flexarm_gym.agents.learned import make_policy_env

    env = make_policy_env("blind", "paper_case_1", duration=0.5)
    for seed in (0, 1):
        folder = tmp_path / f"tiny_s{seed}"
        folder.mkdir()
        PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, n_steps=8, batch_size=8,
            seed=seed).save(folder / "model.zip")  # fmt: skip
        config = {"name": f"tiny_s{seed}", "method": "tiny", "algo": "ppo", "flavour": "blind",
                  "training": {"seed": seed}}  # fmt: skip
        (folder / "config.json").write_text(json.dumps(config))
    env.close()
    methods = ev.available_methods([tmp_path / "tiny_s1", tmp_path / "tiny_s0"])
    assert [(r.name, r.seed) for r in methods["tiny"]] == [("tiny_s0", 0), ("tiny_s1", 1)]
    assert methods["pd"] == [ev.PolicyRun("pd", None)]
    suite = [s for s in ev.build_suite(1, 0, 0.5) if s.name in ("fault_free", "random_000")]
    jobs = ev.comparison_jobs(suite, {m: methods[m] for m in ("pd", "tiny")}, 0.5)
    assert [(j.scenario.name, j.policy, j.run) for j in jobs] == [
        (s, m, r) for s in ("fault_free", "random_000")
        for m, r in (("pd", "pd"), ("tiny", "tiny_s0"), ("tiny", "tiny_s1"))
    ]  # fmt: skip
    assert len({j.key() for j in jobs}) == len(jobs)
    rows = ev.run_comparison(jobs)
    assert [(r["policy"], r["run"]) for r in rows[:3]] == [
        ("pd", "pd"), ("tiny", "tiny_s0"), ("tiny", "tiny_s1")
    ]  # fmt: skip
    assert rows[1]["rmse"] != rows[2]["rmse"]  # two seeds, two policies
    report = pr.evaluation_report(rows, suite, ["pd", "tiny"], reps=20, n_taus=5)
    assert report["runs"]["tiny"] == ["tiny_s0", "tiny_s1"]
    assert report["aggregates"]["all"]["tiny"]["mean"]["point"] == pytest.approx(
        np.mean([pr.scenario_score(r) for r in rows if r["policy"] == "tiny"])
    )


def test_a_job_key_changes_with_the_model_file(tmp_path):
    folder = tmp_path / "p"
    folder.mkdir()
    (folder / "model.zip").write_bytes(b"one")
    (folder / "config.json").write_text("{}")
    scenario = Scenario(name="fault_free")
    job = ev.ComparisonJob("m", str(folder), scenario, 1.0, run="m_s0")
    key = job.key()
    assert key.startswith("m_s0.fault_free.")
    assert ev.ComparisonJob("m", str(folder), scenario, 2.0, run="m_s0").key() != key
    ev._folder_digest.cache_clear()
    (folder / "model.zip").write_bytes(b"two")
    assert job.key() != key


def test_a_job_key_changes_with_what_the_method_means(tmp_path, monkeypatch):
    """The key hashes a shield's settings and the package's code, not only the names.

    A variant (``m+shield``) whose settings change, or a baseline whose law's code changes,
    is another method under the same name: ``--resume`` must not reuse its old results.
    """
    folder = tmp_path / "p"
    folder.mkdir()
    (folder / "model.zip").write_bytes(b"one")
    (folder / "config.json").write_text("{}")
    scenario = Scenario(name="fault_free")
    job = ev.ComparisonJob("m+shield", str(folder), scenario, 1.0, run="m_s0+shield")
    chunk = ev.ComparisonChunk("m+shield", str(folder), (scenario,), 1.0, run="m_s0+shield")
    baseline = ev.ComparisonJob("comp_pd", None, scenario, 1.0)
    keys = (job.key(), chunk.key(), baseline.key())
    definition = ev.method_definition("m+shield", str(folder))
    assert definition["shield"] == dataclasses.asdict(ev.SHIELD_VARIANTS["shield"])
    assert ev.method_definition("m", str(folder))["shield"] is None
    # The same name, other settings behind it.
    settings = dataclasses.replace(ev.SHIELD_VARIANTS["shield"], error_bound=2.0)
    monkeypatch.setitem(ev.SHIELD_VARIANTS, "shield", settings)
    assert job.key() != keys[0] and chunk.key() != keys[1]
    assert baseline.key() == keys[2]  # no shield: unchanged
    monkeypatch.undo()
    assert (job.key(), chunk.key(), baseline.key()) == keys
    # The same files and settings, other code (the code digest is computed once per process).
    monkeypatch.setattr(ev, "_code_digest", lambda: "0" * 64)
    assert all(a != b for a, b in zip((job.key(), chunk.key(), baseline.key()), keys, strict=True))


# --------------------------------------------------------------------------------------------
# The held-out suite: disjoint from training's draws by construction
# --------------------------------------------------------------------------------------------


def _state(seed_sequence):
    return tuple(np.random.PCG64(seed_sequence).state["state"].values())


def test_the_suites_generators_are_seeded_apart_from_every_training_generator():
    """Training seeds its env generators as gymnasium does, PCG64(SeedSequence(int)); the
    suite's come from spawned children. No state is shared, over a range of both."""
    from gymnasium.utils import seeding

    training = set()
    for seed in range(0, 64):
        for offset in (*range(8), 10_000):  # the ranks of n_envs <= 8 and the eval env
            rng, _ = seeding.np_random(seed + offset)
            assert rng.bit_generator.seed_seq.spawn_key == ()
            training.add(tuple(rng.bit_generator.state["state"].values()))
    held_out = set()
    for seed in range(0, 64):
        for child in np.random.SeedSequence(seed).spawn(50):
            assert child.spawn_key != ()
            held_out.add(_state(child))
    assert len(held_out) == 64 * 50
    assert not training & held_out
    # Why the training seeds are bounded: a root int seed of 2**128 or more can spell a
    # child's input (entropy words padded to four, then the spawn key), and so its stream.
    child = np.random.SeedSequence(5).spawn(2)[1]
    assert _state(np.random.SeedSequence(5 + (1 << 128))) == _state(child)
    assert ev.MAX_TRAINING_SEED + 10_000 + 8 < 2**32
    # the suite's draws are those children's
    suite = ev.build_suite(3, 7, 30.0)[5:]
    children = np.random.SeedSequence(7).spawn(3)
    dist = ev.ScenarioDistribution.for_duration(30.0)
    for s, child in zip(suite, children, strict=True):
        assert s.faults == dist._sample(np.random.default_rng(child), "x").faults


def test_no_held_out_scenario_is_drawn_by_the_training_envs():
    """The training envs themselves (train.make_vec_env), over several resets each."""
    from flexarm_gym.agents.experiments.train import make_vec_env

    def events(scenario):
        d = scenario.to_dict()
        return json.dumps([d["faults"], d["contacts"]], sort_keys=True)

    held_out = {events(s) for s in ev.build_suite(50, 0, 30.0)[5:] if s.faults or s.contacts}
    assert len(held_out) > 30
    drawn = set()
    for seed in (0, 1):
        vec = make_vec_env("blind", 2, 30.0, seed, None)
        for env in vec.envs:
            for _ in range(15):
                scenario = env.unwrapped.scenario
                if scenario.faults or scenario.contacts:
                    drawn.add(events(scenario))
                env.reset()
        vec.close()
    assert len(drawn) > 30
    assert not drawn & held_out


def test_training_refuses_seeds_beyond_the_held_out_guarantee(tmp_path):
    from flexarm_gym.agents.experiments.train import train

    with pytest.raises(ValueError, match="seed must be an int in"):
        train("ppo", "blind", seed=ev.MAX_TRAINING_SEED + 1, out=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_scenario_repeating_another_ones_events_is_scored_once():
    base = _suite()
    copy = Scenario(name="random_002", faults=base[2].faults, contacts=base[2].contacts)
    other = Scenario(name="random_003", faults=(ActuatorFault(2, 2.0, "bias", bias=0.6),))
    suite = [*base, copy, Scenario(name="random_004"), other]
    assert pr.duplicate_scenarios(suite) == {"random_002": "random_000", "random_004": "fault_free"}
    groups = pr.scenario_groups(suite)
    assert groups["all"] == [s.name for s in base] + ["random_003"]
    assert "random_002" not in groups["kind:contact"] and groups["fault_free"] == ["fault_free"]
    # The report on the suite with the copies equals the one without them.
    scores = {("m", "m_s0"): [0.1, 0.2, 0.3, 0.4, 0.3, 0.2, 0.5],
              ("m", "m_s1"): [0.2, 0.1, 0.5, 0.6, 0.5, 0.1, 0.4]}  # fmt: skip
    rows = []
    for (method, run), values in scores.items():
        for sc, score in zip(suite, values, strict=True):
            onset = sc.onset_time()
            rows.append({
                "policy": method, "run": run, "scenario": sc.name, "onset_time": onset,
                "rmse": score, "rmse_post_onset": score if onset is not None else None,
                "terminated": False,
            })  # fmt: skip
    with_copies = pr.evaluation_report(rows, suite, ["m"], [], reps=50)
    kept = [sc for sc in suite if sc.name not in ("random_002", "random_004")]
    names = {sc.name for sc in kept}
    without = pr.evaluation_report([r for r in rows if r["scenario"] in names], kept, ["m"], [],
                                   reps=50)  # fmt: skip
    assert with_copies["aggregates"] == without["aggregates"]
    assert with_copies["duplicates"] == {"random_002": "random_000", "random_004": "fault_free"}
    assert "random_002 repeats random_000's events" in pr.report_markdown(with_copies)


def test_residual_methods_pair_with_every_blind_method_of_their_group():
    report = {"aggregates": {"faulted": {"b": {}, "b2": {}, "e": {}, "x": {}}}}
    flavours = {"b": ("p", "blind"), "b2": ("p", "blind"), "e": ("p", "compensated_estimate"),
                "x": ("q", "compensated_estimate")}  # fmt: skip
    assert pr.residual_methods(report, flavours) == [("e", "b"), ("e", "b2")]


# --------------------------------------------------------------------------------------------
# The one-pass bootstrap gives rliable's intervals, bit for bit
# --------------------------------------------------------------------------------------------


def _rliable_interval(data, func, reps, seed, task_bootstrap=False):
    """rliable's own interval (its loop over the replications), seeded as the protocol seeds."""
    from rliable import library

    np.random.seed(seed)  # noqa: NPY002  (rliable draws from the global generator)
    _, ci = library.get_interval_estimates(
        {"m": data}, func, reps=reps, task_bootstrap=task_bootstrap, confidence_interval_size=0.95
    )
    return ci["m"]


@pytest.mark.parametrize("task_bootstrap", [False, True])
@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (3, 1), (5, 53), (10, 12)])
def test_aggregate_intervals_equal_rliables_exactly(shape, task_bootstrap):
    rng = np.random.default_rng(shape[0] * 31 + shape[1])
    matrix = rng.lognormal(-2.0, 1.0, size=shape)
    matrix[0, 0] = matrix[-1, -1]  # a tie

    def both(x):
        return np.array([pr.iqm(x), metrics.aggregate_mean(x)])

    ci = _rliable_interval(matrix, both, 300, 7, task_bootstrap)
    got = pr.aggregate_intervals({"m": matrix}, reps=300, seed=7, task_bootstrap=task_bootstrap)
    assert (got["m"]["iqm"]["low"], got["m"]["iqm"]["high"]) == tuple(ci[:, 0])
    assert (got["m"]["mean"]["low"], got["m"]["mean"]["high"]) == tuple(ci[:, 1])
    assert got["m"]["iqm"]["point"] == metrics.aggregate_iqm(matrix)
    assert got["m"]["mean"]["point"] == metrics.aggregate_mean(matrix)


@pytest.mark.parametrize("shapes", [((1, 4), (1, 4)), ((5, 53), (5, 53)), ((3, 7), (5, 7)),
                                    ((10, 3), (1, 3))])  # fmt: skip
def test_improvement_intervals_equal_rliables_exactly(shapes):
    rng = np.random.default_rng(sum(shapes[0]) + 7 * sum(shapes[1]))
    x = np.round(rng.random(shapes[0]), 1)  # ties
    y = np.round(rng.random(shapes[1]), 1)
    ci = _rliable_interval([-x, -y], pr.improvement_probability, 300, 3)
    got = pr.improvement_probabilities({"x": x, "y": y}, [("x", "y")], reps=300, seed=3)["x>y"]
    assert (got["low"], got["high"]) == tuple(np.ravel(ci))
    assert got["point"] == metrics.probability_of_improvement(-x, -y)  # the same float


@pytest.mark.parametrize("shape", [(1, 6), (5, 53), (3, 2)])
def test_performance_profile_intervals_equal_rliables_exactly(shape):
    from rliable import library

    rng = np.random.default_rng(shape[0] + shape[1])
    matrix = np.round(rng.lognormal(-2.0, 1.0, size=shape), 2)
    taus = np.geomspace(0.01, 2.0, 17)
    taus[3] = matrix[0, 0]  # a score exactly at a threshold counts

    def at_most(x, tau_list):
        return np.mean(x[..., None] <= np.asarray(tau_list)[None, None, :], axis=(0, 1))

    np.random.seed(11)  # noqa: NPY002
    profile, ci = library.create_performance_profile(
        {"m": matrix}, taus, custom_profile_func=at_most, reps=300, confidence_interval_size=0.95
    )
    got = pr.performance_profiles({"m": matrix}, taus, reps=300, seed=11)["m"]
    assert got["profile"] == profile["m"].tolist()
    assert got["low"] == ci["m"][0].tolist() and got["high"] == ci["m"][1].tolist()


def test_the_report_is_the_one_rliables_loops_give(monkeypatch):
    """The whole report, with every interval computed by rliable itself: the same JSON."""
    from rliable import library

    def slow_aggregates(scores, reps=pr.DEFAULT_REPS, seed=0, task_bootstrap=False):
        def both(x):
            return np.array([pr.iqm(x), metrics.aggregate_mean(x)])

        out = {}
        for method, matrix in scores.items():
            ci = _rliable_interval(matrix, both, reps, seed, task_bootstrap)
            out[method] = {
                "iqm": pr._interval(metrics.aggregate_iqm(matrix), ci[:, 0]),
                "mean": pr._interval(metrics.aggregate_mean(matrix), ci[:, 1]),
            }
        return out

    def slow_improvement(scores, pairs, reps=pr.DEFAULT_REPS, seed=0):
        out = {}
        for x, y in pairs:
            data = [-scores[x], -scores[y]]
            ci = _rliable_interval(data, pr.improvement_probability, reps, seed)
            out[f"{x}>{y}"] = pr._interval(metrics.probability_of_improvement(*data), ci.ravel())
        return out

    def slow_profiles(scores, taus, reps=pr.DEFAULT_REPS, seed=0):
        def at_most(x, tau_list):
            return np.mean(x[..., None] <= np.asarray(tau_list)[None, None, :], axis=(0, 1))

        out = {}
        for method, matrix in scores.items():
            np.random.seed(seed)  # noqa: NPY002
            profile, ci = library.create_performance_profile(
                {method: matrix}, taus, custom_profile_func=at_most, reps=reps
            )
            out[method] = {"profile": profile[method].tolist(), "low": ci[method][0].tolist(),
                           "high": ci[method][1].tolist()}  # fmt: skip
        return out

    rng = np.random.default_rng(5)
    scores = {("comp_pd", "comp_pd"): rng.random(4)}
    for run in range(3):
        scores[("a_blind", f"b{run}")] = rng.random(4)
        scores[("a_comp", f"c{run}")] = np.round(rng.random(4), 1)
    scores[("a_obs", "o0")] = rng.random(4)
    flavours = {"a_blind": ("a", "blind"), "a_comp": ("a", "compensated_fault_aware"),
                "a_obs": ("a", "fault_aware")}  # fmt: skip
    args = (_rows(scores), _suite(), ["comp_pd", "a_blind", "a_obs", "a_comp"],
            pr.default_pairs(flavours))  # fmt: skip
    fast = json.dumps(pr.evaluation_report(*args, reps=120, seed=4, n_taus=9))
    monkeypatch.setattr(pr, "aggregate_intervals", slow_aggregates)
    monkeypatch.setattr(pr, "improvement_probabilities", slow_improvement)
    monkeypatch.setattr(pr, "performance_profiles", slow_profiles)
    assert json.dumps(pr.evaluation_report(*args, reps=120, seed=4, n_taus=9)) == fast


def test_the_provisional_headline_is_the_reports():
    """provisional_headline (no bootstrap) picks what headline_method picks from the report."""
    suite = ev.build_suite(6, 0, 30.0)
    flavours = {
        "b": ("ppo, 1000000 steps", "blind"),
        "c": ("ppo, 1000000 steps", "compensated"),
        "e": ("ppo, 1000000 steps", "compensated_estimate"),
        "f": ("ppo", "compensated"),  # no blind method in its group: no candidate
    }
    rng = np.random.default_rng(3)
    runs = {"comp_pd": ["comp_pd"], **{m: [f"{m}_s0", f"{m}_s1"] for m in flavours}}
    for trial in range(5):
        shift = {m: rng.uniform(0.0, 0.5) for m in runs}
        rows = [
            {"policy": m, "run": run, "scenario": s.name, "onset_time": 1.0,
             "rmse": 0.1 + shift[m] + rng.uniform(0, 1), "rmse_post_onset": None,
             "terminated": False}
            for m, names in runs.items() for run in names for s in suite
        ]  # fmt: skip
        for r in rows:
            r["rmse_post_onset"] = r["rmse"]
        report = pr.evaluation_report(rows, suite, list(runs), reps=10)
        assert pr.provisional_headline(rows, suite, flavours) == pr.headline_method(
            report, flavours
        ), trial
    assert pr.provisional_headline(rows, suite, {"b": flavours["b"]}) is None
