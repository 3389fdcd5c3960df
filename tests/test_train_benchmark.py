"""The training benchmark runs on a tiny budget and reports every field (no timing is asserted)."""

from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("stable_baselines3")

from flexarm_gym.agents.experiments import train_benchmark as tb  # noqa: E402
from flexarm_gym.agents.experiments.train import (  # noqa: E402
    HYPERPARAM_DIR,
    check_hyperparams,
    load_hyperparams,
    training_settings,
)
from flexarm_gym.agents.learned import FLAVOURS  # noqa: E402
from flexarm_gym.scripts import train_benchmark as script  # noqa: E402

# Tiny runs: 2 envs x 8 steps, 0.2 s episodes (10 policy steps), so episodes end and reset
# inside the budget and one evaluation takes three short episodes.
TINY = "n_envs=2,n_steps=8,batch_size=8,n_epochs=1,episode_duration=0.2,eval_freq=100"


def _settings():
    return [
        f"small={HYPERPARAM_DIR / 'ppo.yml'},{TINY}",
        f"large={HYPERPARAM_DIR / 'ppo_large_batch.yml'},{TINY.replace('n_envs=2', 'n_envs=4')}",
    ]


def test_the_large_batch_file_passes_its_checks_and_keeps_the_shipped_task():
    shipped = load_hyperparams("ppo", "compensated_estimate")
    for flavour in FLAVOURS:
        entry = load_hyperparams("ppo", flavour, HYPERPARAM_DIR / "ppo_large_batch.yml")
        check_hyperparams("ppo", entry)
        # Only the learner's settings change: the task trained on is the shipped one.
        for key in ("episode_duration", "env_kwargs", "gamma", "gae_lambda", "policy_kwargs"):
            assert entry[key] == shipped[key], key


def test_settings_parse_and_bad_ones_are_refused_naming_them():
    setting = tb.parse_setting(f"x={HYPERPARAM_DIR / 'ppo.yml'},n_envs=16,learning_rate=1e-3")
    assert setting.name == "x" and setting.overrides == {"n_envs": 16, "learning_rate": 1e-3}
    run, params = training_settings("ppo", "blind", setting.path, setting.overrides)
    assert run["n_envs"] == 16 and params["learning_rate"] == 1e-3 and "n_envs" not in params
    for text, message in [
        ("nofile", "NAME=FILE"),
        ("x=/no/such.yml", "no hyperparameter file"),
        (f"x={HYPERPARAM_DIR / 'ppo.yml'},n_envs", "'n_envs' is not key=value"),
    ]:
        with pytest.raises(ValueError, match=message):
            tb.parse_setting(text)
    with pytest.raises(ValueError, match="n_envs must be an int in"):
        training_settings("ppo", "blind", None, {"n_envs": 0})
    with pytest.raises(ValueError, match="distinct"):
        tb.run_benchmark([setting, setting], timesteps=10)


def test_the_benchmark_writes_and_prints_every_field(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["--settings", *_settings(), "--timesteps", "48", "--rounds", "2", "--out", str(out),
            "--table", str(tmp_path / "table.md")]  # fmt: skip
    results = script.main(argv)
    printed = capsys.readouterr().out
    data = json.loads((out / "train_benchmark.json").read_text())
    assert data["results"] == json.loads(json.dumps(results))
    assert [r["setting"] for r in results] == ["small", "large"]
    for r in results:
        assert set(r) == set(tb.RESULT_FIELDS)
        # Whole rollouts: the budget, rounded up to the rollout per round.
        assert r["timesteps"] >= 48 and r["timesteps"] % r["rollout"] == 0
        assert r["rollout"] == r["n_envs"] * r["n_steps"] and r["updates"] >= 1
        for key in ("env_s", "rollout_overhead_s", "gradient_s", "eval_s"):
            assert r[key] >= 0, key
        assert r["policy_steps_per_s"] > 0 and r["extrapolated"]
        assert r["evals_per_1m"] == 10_000 and math.isfinite(r["s_per_1m"])
        # The CPU column is its fields' sum: the training's CPU per 1M steps (from cpu_s over
        # the steps trained) plus the evaluations' (eval_cpu_s each), as the wall column adds
        # the evaluations' wall time.
        assert r["cpu_s"] > 0 and r["eval_cpu_s"] > 0
        assert r["train_cpu_s_per_1m"] == pytest.approx(1e6 * r["cpu_s"] / r["timesteps"])
        assert r["cpu_s_per_1m"] == pytest.approx(
            r["train_cpu_s_per_1m"] + r["evals_per_1m"] * r["eval_cpu_s"]
        )
    assert results[0]["speedup"] == 1.0
    assert (results[0]["n_envs"], results[1]["n_envs"]) == (2, 4)
    table = (out / "train_benchmark.md").read_text()
    assert table in printed and "extrapolated" in table and "loaded machine" in table
    assert (tmp_path / "table.md").read_text() == table
    for r in results:
        assert f"| {r['setting']} | {r['n_envs']} x {r['n_steps']} ({r['rollout']}) |" in table
        cpu = (
            f"| {r['train_cpu_s_per_1m']:.0f} + {r['evals_per_1m'] * r['eval_cpu_s']:.0f} = "
            f"{r['cpu_s_per_1m']:.0f} |"
        )
        assert cpu in table
    assert json.loads((out / "manifest.json").read_text())["finished"]


def test_the_benchmark_is_seeded():
    setting = tb.parse_setting(f"s={HYPERPARAM_DIR / 'ppo.yml'},{TINY}")

    def parameters():
        trainee = tb._build(setting, "blind", seed=3)
        trainee.model.learn(16)
        return [p.detach().clone() for p in trainee.model.policy.parameters()]

    first, second = parameters(), parameters()
    assert all((a == b).all() for a, b in zip(first, second, strict=True))


def test_a_bad_setting_on_the_command_line_is_one_line_and_writes_nothing(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr("sys.argv", ["train_benchmark"])
    status = script._cli.run(
        script.main, ["--settings", "x=/no/such.yml", "--out", str(tmp_path / "o")]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "no hyperparameter file" in err[0], err
    assert not (tmp_path / "o").exists()


def test_the_tuning_files_pass_their_checks_and_keep_the_shipped_task():
    shipped = load_hyperparams("ppo", "compensated_estimate")
    for path in sorted((HYPERPARAM_DIR / "large_batch").glob("*.yml")):
        for flavour in ("blind", "compensated_estimate"):
            entry = load_hyperparams("ppo", flavour, path)
            for key in ("episode_duration", "env_kwargs", "gamma", "gae_lambda", "policy_kwargs"):
                assert entry[key] == shipped[key], (path.name, key)


def test_a_linear_learning_rate_schedule_decays_to_zero_and_is_reported_as_written():
    from flexarm_gym.agents.experiments.train import algorithm_arguments

    schedule = algorithm_arguments({"learning_rate": "lin_0.001", "n_epochs": 3})
    assert schedule["n_epochs"] == 3
    rate = schedule["learning_rate"]
    assert [rate(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([1e-3, 5e-4, 0.0])
    for bad in ("lin_", "lin_2", "lin_-1e-3", "exp_0.001"):
        with pytest.raises(ValueError, match=f"learning_rate must be .*got '{bad}'"):
            check_hyperparams("ppo", {"learning_rate": bad})
    setting = tb.parse_setting(f"s={HYPERPARAM_DIR / 'ppo.yml'},{TINY},learning_rate=lin_0.001")
    (result,) = tb.run_benchmark([setting], "blind", timesteps=16, rounds=1, evaluate=False)
    assert result["learning_rate"] == "lin_0.001"
    meta = tb.machine_meta("c", None, "blind")
    assert "| lin_0.001 |" in tb.results_markdown([result], meta)
