"""The training's evaluation: a fixed validation set scores the same scenarios every time."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.logger import Logger  # noqa: E402

from flexarm_gym.agents.experiments.train import (  # noqa: E402
    HYPERPARAM_DIR,
    ResumableEval,
    check_hyperparams,
    load_hyperparams,
    make_vector_training_env,
)


def _two_evaluations(tmp_path, scenario_seed):
    """The rewards of two evaluations of one (untrained, deterministic) policy, 3 side by side."""
    env = make_vector_training_env("blind", 3, 1.0, 5, None, {})
    model = PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=16, batch_size=16)
    model.set_logger(Logger(folder=None, output_formats=[]))
    evaluation = ResumableEval(env, 1, 3, tmp_path, tmp_path, scenario_seed=scenario_seed)
    evaluation.init_callback(model)
    evaluation.evaluate()
    evaluation.evaluate()
    env.close()
    return evaluation.history["results"]


def test_a_fixed_validation_set_scores_the_same_scenarios_in_every_evaluation(tmp_path):
    # The same deterministic policy on the same scenarios: the same returns, bit for bit.
    first, second = _two_evaluations(tmp_path / "fixed", scenario_seed=123)
    np.testing.assert_array_equal(first, second)
    # Without it every evaluation draws new scenarios, so the same policy scores otherwise.
    first, second = _two_evaluations(tmp_path / "drawn", scenario_seed=None)
    assert not np.array_equal(first, second)


def test_evaluation_keys_are_checked_naming_the_bad_value():
    entry = load_hyperparams("ppo", "blind", HYPERPARAM_DIR / "large_batch" / "f.yml")
    assert entry["eval_envs"] == entry["eval_episodes"] == 16 and entry["eval_same_scenarios"]
    with pytest.raises(ValueError, match=r"eval_envs \(4\) must be at most eval_episodes \(3\)"):
        check_hyperparams("ppo", {"eval_envs": 4, "eval_episodes": 3})
    with pytest.raises(ValueError, match="eval_episodes must be an int in .*got 0"):
        check_hyperparams("ppo", {"eval_episodes": 0})
    with pytest.raises(ValueError, match="eval_same_scenarios.*'yes'"):
        check_hyperparams("ppo", {"eval_same_scenarios": "yes"})


def test_the_training_env_skips_only_the_diagnosis_keys():
    from flexarm_gym import FlexarmVectorEnv, ScenarioDistribution

    def rollout(monitor_info):
        env = FlexarmVectorEnv(
            num_envs=4, scenario=ScenarioDistribution.for_duration(2.0), duration=2.0,
            monitor={"identification": True}, monitor_info=monitor_info,
        )  # fmt: skip
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        steps = [env.step(rng.uniform(-1, 1, env.action_space.shape)) for _ in range(300)]
        env.close()
        return steps

    full, record = rollout(True), rollout("record")
    for (obs, rew, term, trunc, info), (obs_r, rew_r, term_r, trunc_r, info_r) in zip(
        full, record, strict=True
    ):
        np.testing.assert_array_equal(obs, obs_r)
        np.testing.assert_array_equal(rew, rew_r)
        np.testing.assert_array_equal(term | trunc, term_r | trunc_r)
        for key in ("first_detection_time", "residual_full", "detected", "scenario"):
            np.testing.assert_array_equal(info[key], info_r[key])
        assert {"isolation", "diagnosis", "contact_estimate", "fault_estimate"} <= set(info)
        assert not {"isolation", "diagnosis", "contact_estimate", "fault_estimate"} & set(info_r)
    # A fault is detected within the rollout, so the record's keys were compared while set.
    assert np.isfinite(full[-1][4]["first_detection_time"]).any()
