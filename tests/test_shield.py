"""Tests of the supervisor of the learned correction (agents.residual_policy's shield)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flexarm_gym.agents.experiments import evaluation as ev
from flexarm_gym.agents.experiments import protocol as pr
from flexarm_gym.agents.learned import make_policy_env, make_policy_vector_env
from flexarm_gym.agents.residual_policy import (
    SHIELD_OPTIONS,
    CorrectionShield,
    ShieldedVectorEnv,
    ShieldSettings,
)
from flexarm_gym.scenario import ActuatorFault, Scenario

LIMIT = np.array([15.0, 10.0])


def test_settings_specs_and_defaults():
    assert ShieldSettings.from_args(None) is None
    assert ShieldSettings.from_args(False) is None
    default = ShieldSettings.from_args(True)
    assert default == ShieldSettings()
    assert {k: getattr(default, k) for k in SHIELD_OPTIONS} == SHIELD_OPTIONS
    assert ShieldSettings.from_args({"error_bound": 2}) == ShieldSettings(error_bound=2.0)
    assert ShieldSettings.from_args(ShieldSettings(rate_limit=5.0)).rate_limit == 5.0


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"bound": 1.0}, "unknown shield options"),
        ({"hold_time": -1.0}, "hold_time must be a number >= 0, got -1.0"),
        ({"error_bound": 0.0}, "error_bound must be a positive number, got 0.0"),
        ({"error_bound": "1"}, "error_bound"),
        ({"reengage_error": 2.0}, "reengage_error must be <= error_bound"),
        ({"error_bound": None, "unactuated": False}, "checks nothing"),
        ({"unactuated": 1}, "unactuated"),
        ({"rate_limit": float("nan")}, "rate_limit"),
        ("yes", "must be None, a bool or a dict, got 'yes'"),
    ],
)
def test_settings_refuse_bad_values(spec, message):
    with pytest.raises(ValueError, match=message):
        ShieldSettings.from_args(spec)


def _steps(shield, errors, unactuated=None, correction=(1.0, 1.0)):
    """Apply the shield over a sequence of (N=1) errors; the scales after each step."""
    out = []
    for k, e in enumerate(errors):
        stuck = None if unactuated is None else np.array([unactuated[k]])
        shield.apply(np.array([correction]), np.array([e]), stuck)
        out.append(shield.scale[0].copy())
    return np.array(out)


def test_release_ramps_down_and_reengagement_waits_then_ramps_up():
    settings = ShieldSettings(
        error_bound=1.0, unactuated=False, reengage_error=0.3, hold_time=0.1,
        release_time=0.04, reengage_time=0.1,
    )  # fmt: skip
    shield = CorrectionShield(settings, 1, 0.02, LIMIT)
    errors = [(0.5, 0.0)] + [(1.5, 0.0)] * 3 + [(0.5, 0.0)] * 3 + [(0.1, 0.0)] * 12
    scale = _steps(shield, errors)
    # Joint 2 never left its bound: its correction is the policy's throughout.
    np.testing.assert_array_equal(scale[:, 1], 1.0)
    # Joint 1: full, then down by dt / release_time = 0.5 per step, to 0.
    np.testing.assert_allclose(scale[:4, 0], [1.0, 0.5, 0.0, 0.0])
    # Below the bound but above reengage_error: still released.
    np.testing.assert_array_equal(scale[4:7, 0], 0.0)
    # Calm for hold_time (5 steps of 0.02 s) before re-engaging, then +0.2 per step.
    np.testing.assert_array_equal(scale[7:11, 0], 0.0)
    np.testing.assert_allclose(scale[11:17, 0], [0.2, 0.4, 0.6, 0.8, 1.0, 1.0], atol=1e-12)


def test_an_unactuated_joint_is_released_until_it_responds():
    settings = ShieldSettings(error_bound=None, release_time=0.0, reengage_time=0.0, hold_time=0.04)
    shield = CorrectionShield(settings, 1, 0.02, LIMIT)
    stuck = [(False, False), (False, True), (False, True), (False, False), (False, False),
             (False, False)]  # fmt: skip
    scale = _steps(shield, [(0.0, 0.0)] * 6, stuck)
    np.testing.assert_array_equal(scale[:, 0], 1.0)
    np.testing.assert_array_equal(scale[:, 1], [1, 0, 0, 0, 1, 1])
    with pytest.raises(ValueError, match="needs the fault identification"):
        shield.apply(np.zeros((1, 2)), np.zeros((1, 2)), None)


def test_rate_limit_bounds_the_change_of_the_applied_correction():
    shield = CorrectionShield(ShieldSettings(rate_limit=50.0), 1, 0.02, LIMIT)
    applied = [
        shield.apply(np.array([[c, -c]]), np.zeros((1, 2)), np.zeros((1, 2), bool))[0]
        for c in (10.0, 10.0, 10.0, -10.0)
    ]
    np.testing.assert_allclose(applied, [[1, -1], [2, -2], [3, -3], [2, -2]])
    shield.reset()
    np.testing.assert_array_equal(shield.applied, 0.0)


class _Constant:
    """A policy of one constant normalized correction, for single and batched observations."""

    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)

    def predict(self, obs, deterministic=True):
        obs = np.asarray(obs)
        return (np.broadcast_to(self.action, obs.shape[:-1] + (2,)).copy(), None)


STUCK = Scenario(name="stuck", faults=(ActuatorFault(joint=2, start=0.3, kind="stuck", end=0.8),))


def test_single_and_vector_env_shield_alike_and_the_shield_reads_no_ground_truth():
    """PDResidualAction's shield and ShieldedVectorEnv apply the same law to the same loop.

    Motor 2 stuck from 0.3 s to 0.8 s; a policy that always asks for a large correction on
    both joints. The shield releases joint 2 once the identification reads it stuck (its
    applied correction goes to 0), and the single env and the vector env agree step by step.
    """
    shield = {"error_bound": 0.5, "reengage_error": 0.1, "release_time": 0.04}
    policy = _Constant([0.8, 0.8])
    single = make_policy_env("compensated", STUCK, duration=1.2, shield=shield)
    obs, _ = single.reset(seed=0)
    vec = make_policy_vector_env("compensated", [STUCK, STUCK], duration=1.2, shield=shield)
    assert isinstance(vec, ShieldedVectorEnv) and vec.unwrapped.monitor_settings.identification
    vobs, _ = vec.reset(seed=[0, 0])
    scales, corrections = [], []
    for _ in range(55):
        obs, _, term, trunc, info = single.step(policy.predict(obs)[0])
        vobs, _, vterm, vtrunc, vinfo = vec.step(policy.predict(vobs)[0])
        np.testing.assert_allclose(vobs[0], obs, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(vinfo["shield_scale"][0], info["shield_scale"])
        scales.append(info["shield_scale"])
        corrections.append(info["u_correction"])
        if term or trunc:
            break
    scales = np.array(scales)
    assert scales[:15].min() == 1.0  # before the fault, the policy's correction
    assert scales[:, 1].min() == 0.0  # joint 2 handed back to the compensating PD
    assert np.abs(np.array(corrections)[scales[:, 1] == 0.0, 1]).max() == 0.0
    single.close()
    vec.close()


DRIFT = Scenario(name="drift", faults=(ActuatorFault(joint=1, start=0.3, kind="drift", rate=8.0),))


def test_a_drifting_joint_is_released_once_the_identification_reads_the_drift():
    """With ``drifting``, the identification's drift reading (not the scenario) releases.

    Motor 1 drifts from 0.3 s at 8 N m/s; the policy asks for a constant correction. The
    shield reads only the drift (no error bound): joint 1 keeps the policy's correction until
    the identification reads the drift, then it goes to 0, and the single and the vector env
    agree step by step. Without ``drifting`` the same shield would check nothing.
    """
    shield = {"error_bound": None, "unactuated": False, "drifting": True, "release_time": 0.0}
    assert ShieldSettings.from_args(shield).reads_identification
    policy = _Constant([0.5, 0.5])
    single = make_policy_env("compensated", DRIFT, duration=1.5, shield=shield)
    vec = make_policy_vector_env("compensated", [DRIFT, DRIFT], duration=1.5, shield=shield)
    obs, _ = single.reset(seed=0)
    vobs, _ = vec.reset(seed=[0, 0])
    scales, kinds = [], []
    for _ in range(75):
        obs, _, term, trunc, info = single.step(policy.predict(obs)[0])
        vobs, _, vterm, vtrunc, vinfo = vec.step(policy.predict(vobs)[0])
        np.testing.assert_allclose(vobs[0], obs, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(vinfo["shield_scale"][0], info["shield_scale"])
        scales.append(info["shield_scale"])
        kinds.append(info["fault_estimate"]["kind"][0])
        if term or trunc:
            break
    scales = np.array(scales)
    read = [k == "drift" for k in kinds]
    assert any(read), kinds  # the identification reads the drift within the episode
    first = read.index(True)  # read at the end of that policy step ...
    assert first >= 15  # (not before the onset: 0.3 s = 15 policy steps)
    np.testing.assert_array_equal(scales[: first + 1, 0], 1.0)
    assert scales[first + 1, 0] == 0.0  # ... so released from the next one on
    np.testing.assert_array_equal(scales[:, 1], 1.0)  # joint 2 never drifted
    with pytest.raises(ValueError, match="checks nothing"):
        ShieldSettings.from_args({**shield, "drifting": False})
    single.close()
    vec.close()


def test_a_transparent_shield_changes_nothing():
    """A shield that never trips applies the policy's correction: the same episode."""
    transparent = {"error_bound": 1e6, "reengage_error": 1.0, "unactuated": False}
    policy = _Constant([0.3, -0.2])
    plain = make_policy_env("blind", STUCK, duration=0.4)
    shielded = make_policy_env("blind", STUCK, duration=0.4, shield=transparent)
    a, _ = plain.reset(seed=0)
    b, _ = shielded.reset(seed=0)
    for _ in range(20):
        a, *_ = plain.step(policy.predict(a)[0])
        b, *_ = shielded.step(policy.predict(b)[0])
        np.testing.assert_array_equal(a, b)


def test_a_shield_that_reads_the_identification_needs_it():
    from flexarm_gym.agents.residual_policy import PDResidualAction
    from flexarm_gym.envs.flexarm_env import FlexarmEnv
    from flexarm_gym.wrappers import ResidualMonitor

    with pytest.raises(ValueError, match="identification"):
        PDResidualAction(ResidualMonitor(FlexarmEnv(duration=0.2)), shield=True)
    PDResidualAction(FlexarmEnv(duration=0.2), shield={"unactuated": False})


def test_method_names_with_a_shield():
    assert ev.split_method("ppo_blind_1m") == ("ppo_blind_1m", None)
    assert ev.split_method("ppo_blind_1m+shield_error")[1] == ShieldSettings(unactuated=False)
    with pytest.raises(ValueError, match="unknown shield 'shieldx'"):
        ev.split_method("ppo_blind_1m+shieldx")
    with pytest.raises(ValueError, match="baselines"):
        ev.split_method("comp_pd+shield")
    available = ev.available_methods()
    runs = ev.shielded_methods(["pd", "ppo_blind_1m+shield"], available)
    assert [r.name for r in runs["ppo_blind_1m+shield"]] == [
        f"{r.name}+shield" for r in available["ppo_blind_1m"]
    ]
    with pytest.raises(ValueError, match="unknown policies"):
        ev.shielded_methods(["nope+shield"], available)


def test_recovery_group_is_apart_and_leaves_the_other_groups_unchanged():
    plain = ev.build_suite(3, 0, 30.0)
    with_recovery = ev.build_suite(3, 0, 30.0, recovery=True)
    assert with_recovery[: len(plain)] == plain
    recovery = with_recovery[len(plain) :]
    assert len(recovery) == len(ev.RECOVERY_EVENTS)
    for s in recovery:
        (fault,) = s.faults
        assert fault.kind in ("stuck", "total_loss") and fault.end < 30.0
    groups, before = pr.scenario_groups(with_recovery), pr.scenario_groups(plain)
    assert groups.pop("recovery") == [s.name for s in recovery]
    assert groups == before
    # scaled with the duration: every fault recovers inside a short episode too
    assert all(s.faults[0].end < 3.0 for s in ev.recovery_scenarios(3.0))


def _row(policy, run, scenario, score, terminated=False):
    return {"policy": policy, "run": run, "scenario": scenario, "onset_time": 1.0,
            "rmse": score, "rmse_post_onset": score, "terminated": terminated}  # fmt: skip


def test_regret_list_and_terminations_per_run():
    rows = [
        _row("comp_pd", "comp_pd", "a", 1.0), _row("comp_pd", "comp_pd", "b", 0.2),
        _row("comp_pd", "comp_pd", "c", 5.0, True),
        _row("m", "m0", "a", 1.5), _row("m", "m1", "a", 1.8),  # mean 1.65 > 1.6
        _row("m", "m0", "b", 0.3), _row("m", "m1", "b", 0.3, True),
        _row("m", "m0", "c", 5.0, True), _row("m", "m1", "c", 5.0, True),
    ]  # fmt: skip
    over = pr.regret_scenarios(rows, "m", ["a", "b", "c"])
    assert [e["scenario"] for e in over] == ["a"]  # 1.65 > 1.5 x 1.0 + 0.1
    assert over[0]["runs_over"] == 1 and over[0]["bound"] == pytest.approx(1.6)
    assert pr.unavoidable_terminations(rows, ["a", "b", "c"]) == ["c"]
    report = {
        "runs": {"m": ["m0", "m1"], "comp_pd": ["comp_pd"]},
        "groups": {"all": ["a", "b", "c"]},
        "terminated_by_scenario": {"m": {"a": 0, "b": 1, "c": 2}, "comp_pd": {"c": 1}},
        "unavoidable_terminations": ["c"],
    }
    assert pr.terminations_per_run(report, "m") == 0.5
    assert pr.terminations_per_run(report, "comp_pd") == 0.0


def test_whole_arm_releases_and_reengages_both_joints_together():
    settings = ShieldSettings(
        unactuated=False, whole_arm=True, hold_time=0.02, release_time=0.0, reengage_time=0.0
    )
    shield = CorrectionShield(settings, 2, 0.02, LIMIT)
    errors = [[(1.5, 0.0), (0.0, 0.0)], [(0.1, 0.5), (0.0, 0.0)], [(0.1, 0.1), (0.0, 0.0)]]
    scales = []
    for e in errors:
        shield.apply(np.ones((2, 2)), np.array(e), None)
        scales.append(shield.scale.copy())
    # env 0: joint 1 trips, both joints go; joint 2 above reengage_error keeps both out
    np.testing.assert_array_equal([s[0] for s in scales], [[0, 0], [0, 0], [1, 1]])
    np.testing.assert_array_equal([s[1] for s in scales], [[1, 1]] * 3)  # env 1 untouched


def test_report_scores_the_recovery_group_apart_and_leaves_the_others_unchanged():
    suite = ev.build_suite(2, 0, 30.0, recovery=True)
    plain = [s for s in suite if not s.name.startswith("recovery_")]
    rng = np.random.default_rng(0)
    rows = [
        _row(m, run, s.name, float(rng.uniform(0.1, 2.0)), terminated=s.name == "recovery_lost1_16s_4s")
        for m, runs in (("comp_pd", ["comp_pd"]), ("m", ["m0", "m1"]))
        for run in runs
        for s in suite
    ]  # fmt: skip
    report = pr.evaluation_report(rows, suite, ["comp_pd", "m"], [("m", "comp_pd")], reps=50)
    before = pr.evaluation_report(
        [r for r in rows if not r["scenario"].startswith("recovery_")], plain, ["comp_pd", "m"],
        [("m", "comp_pd")], reps=50,
    )  # fmt: skip
    assert "## Recovery group" in pr.safety_markdown(report)
    for key in ("aggregates", "improvement"):
        recovery = report[key].pop("recovery")
        assert set(recovery) and report[key] == before[key]
    assert report["profiles"] == before["profiles"] and report["paired"] == before["paired"]
    # every run of every method terminated there: unavoidable, it counts for neither
    assert report["unavoidable_terminations"] == ["recovery_lost1_16s_4s"]
    assert pr.terminations_per_run(report, "m", "recovery") == 0.0


def test_set_before_onset_leaves_out_what_the_handed_back_runs_repeat():
    rows = [
        _row("comp_pd", "comp_pd", "a", 1.0), _row("comp_pd", "comp_pd", "b", 1.0),
        _row("comp_pd", "comp_pd", "c", 1.0),
        _row("m", "m0", "a", 9.0, True), _row("m", "m1", "a", 9.0, True),  # set before
        _row("m", "m0", "b", 9.0, True), _row("m", "m1", "b", 1.0),  # the response's
        _row("m", "m0", "c", 4.0), _row("m", "m1", "c", 4.0),  # regret, set before
    ]  # fmt: skip
    handback = [
        _row("m", "m0", "a", 8.0, True), _row("m", "m1", "a", 8.0, True),
        _row("m", "m0", "b", 1.0), _row("m", "m1", "b", 1.0),
        _row("m", "m0", "c", 3.0), _row("m", "m1", "c", 3.0),
    ]  # fmt: skip
    suite = [
        Scenario(name=n, faults=(ActuatorFault(joint=1, start=t),))
        for n, t in zip("abc", (0.5, 0.6, 0.7), strict=True)
    ]
    assert pr.handback_candidates(rows, suite, ["comp_pd", "m"]) == {"m": ["a", "b", "c"]}
    early = pr.set_before_onset(rows, handback, ["a", "b", "c"])
    assert early == {"m": {"terminations": {"a": 2}, "regret": ["a", "c"]}}
    report = pr.evaluation_report(rows, suite, ["comp_pd", "m"], reps=10, handback=handback)
    assert report["set_before_onset"] == early
    # b's termination and b's regret are the response's: they stay.
    assert pr.terminations_per_run(report, "m") == 0.5
    assert [e["scenario"] for e in report["regret"]["m"]] == ["b"]
    assert pr.evaluation_report(rows, suite, ["comp_pd", "m"], reps=10)["set_before_onset"] == {}


def test_the_leaderboards_terminations_are_the_criterions_count():
    # a: every run of every method terminates (unavoidable); b: m's two terminations, one of
    # which its handed-back run repeats (set before the onset); c: the response's, counted.
    rows = [
        _row("comp_pd", "comp_pd", "ok", 0.1), _row("comp_pd", "comp_pd", "a", 1.0, True),
        _row("comp_pd", "comp_pd", "b", 1.0), _row("comp_pd", "comp_pd", "c", 1.0),
        _row("m", "m0", "ok", 0.1), _row("m", "m1", "ok", 0.1),
        _row("m", "m0", "a", 1.0, True), _row("m", "m1", "a", 1.0, True),
        _row("m", "m0", "b", 1.0, True), _row("m", "m1", "b", 1.0, True),
        _row("m", "m0", "c", 1.0, True), _row("m", "m1", "c", 1.0),
    ]  # fmt: skip
    handback = [_row("m", "m0", "b", 1.0, True), _row("m", "m1", "b", 1.0)]
    suite = [Scenario(name="ok")] + [
        Scenario(name=n, faults=(ActuatorFault(joint=1, start=t),))
        for n, t in zip("abc", (0.5, 0.6, 0.7), strict=True)
    ]
    report = pr.evaluation_report(rows, suite, ["comp_pd", "m"], reps=10, handback=handback)
    assert report["terminated"]["m"]["all"] == 5  # every terminated episode
    assert pr.counted_terminations(report, "m") == 2  # b's m1 and c's m0
    assert pr.terminations_per_run(report, "m") == 1.0
    assert pr.counted_terminations(report, "comp_pd") == 0
    board = {r["method"]: r for r in pr.leaderboard(report, {})}
    for method in ("m", "comp_pd"):
        assert board[method]["terminated"] == pr.counted_terminations(report, method)
        assert board[method]["terminated_per_run"] == pr.terminations_per_run(report, method)
    table = pr.leaderboard_markdown(list(board.values()), "caption")
    assert pr.LEADERBOARD_TERMINATIONS in table.splitlines()[2]
    (m_row,) = [line for line in table.splitlines() if line.startswith("| m |")]
    assert m_row.endswith("| 1 |")  # not 2.5, the count of every terminated episode


def test_handback_policy_zeroes_the_correction_from_the_first_step_after_the_onset():
    policy = ev.HandbackPolicy(_Constant((0.5, -0.5)), [0.05, None], 0.02)
    actions = [policy.predict(np.zeros((2, 8)))[0] for _ in range(5)]
    # Steps start at 0, 0.02, 0.04 (holds 0.05: the policy's), 0.06, ...: env 0 handed back
    # from the fourth on.
    np.testing.assert_array_equal([a[0] for a in actions], [[0.5, -0.5]] * 3 + [[0, 0]] * 2)
    np.testing.assert_array_equal([a[1] for a in actions], [[0.5, -0.5]] * 5)


def test_a_compensated_run_handed_back_at_once_is_comp_pd(tmp_path):
    """With the correction 0 from t = 0 the compensated loop is comp_pd's law: the same episode.

    The two-rate loop's inner law and ResidualCompensatingPD are one law (one home), so the
    handed-back row equals comp_pd's batched row up to the rounding of the two code paths
    (the same arithmetic in another order: about 1e-8 relative after 0.6 s, so 1e-6).
    """
    import json

    from stable_baselines3 import PPO

    env = make_policy_env("compensated", "paper_case_1", duration=0.5)
    folder = tmp_path / "tinyc_s0"
    folder.mkdir()
    PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, n_steps=8, batch_size=8,
        seed=0).save(folder / "model.zip")  # fmt: skip
    env.close()
    config = {"name": "tinyc_s0", "method": "tinyc", "algo": "ppo", "flavour": "compensated"}
    (folder / "config.json").write_text(json.dumps(config))
    at_once = Scenario(
        name="at_once", faults=(ActuatorFault(joint=2, start=0.0, kind="stuck", end=0.3),)
    )
    run = ev.PolicyRun("tinyc_s0", str(folder))
    (handed,) = ev.handback_rows("tinyc", [run], [at_once], 0.6)
    (comp,) = ev.compare_chunk("comp_pd", [at_once], 0.6)
    (plain,) = ev.compare_chunk("tinyc", [at_once], 0.6, str(folder))
    for key in ("rmse", "max_error", "rms_torque"):
        assert handed[key] == pytest.approx(comp[key], rel=1e-6), key
    assert plain["rmse"] != pytest.approx(comp["rmse"], rel=1e-4)  # the correction acts
    with pytest.raises(ValueError, match="baseline"):
        ev.handback_rows("comp_pd", [run], [at_once], 0.6)
    with pytest.raises(ValueError, match="baseline"):
        ev.compare_chunk("comp_pd", [at_once], 0.6, handback=True)
    (job,) = ev.handback_jobs("tinyc", [run], [at_once], 0.6)
    assert job.handback and job.key() != dataclasses.replace(job, handback=False).key()
