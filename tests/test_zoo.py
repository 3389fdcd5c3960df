"""RL Baselines3 Zoo: the shipped Flexarm-v0 file trains through the Zoo's own command."""

from __future__ import annotations

import importlib
import importlib.util
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import yaml

import flexarm_gym  # noqa: F401  (registers Flexarm-v0)
from flexarm_gym.agents import PDResidualAction
from flexarm_gym.agents.experiments.train import RUN_KEYS, load_hyperparams
from flexarm_gym.agents.experiments.zoo import ZOO_HYPERPARAM_DIR, main, zoo_conf_file
from flexarm_gym.wrappers import ResidualMonitor

# Importing rl_zoo3 replaces gymnasium's TimeLimit by its own for the whole process (its
# gym_patches), which changes other tests' infos: the Zoo runs in subprocesses only.
if importlib.util.find_spec("rl_zoo3") is None:
    pytest.skip("rl_zoo3 is not installed (the zoo extra)", allow_module_level=True)
pytest.importorskip("stable_baselines3")


def _entry():
    return yaml.safe_load(zoo_conf_file("ppo").read_text())["Flexarm-v0"]


def test_zoo_file_is_keyed_by_the_env_id_with_the_wrappers():
    table = yaml.safe_load(zoo_conf_file("ppo").read_text())
    assert list(table) == ["Flexarm-v0"]
    # The stack the Zoo's get_wrapper_class builds from the names and arguments the file gives
    # (the Zoo itself runs in the train test below, whose model sees the same 14 entries).
    env = gym.make("Flexarm-v0", duration=0.1)
    for item in _entry()["env_wrapper"]:
        ((name, kwargs),) = item.items()
        module, cls = name.rsplit(".", 1)
        env = getattr(importlib.import_module(module), cls)(env, **kwargs)
    assert isinstance(env, PDResidualAction)
    assert isinstance(env.env, ResidualMonitor)
    assert env.env.observation == "residual"
    assert env.observation_space.shape == (14,)  # 12 + the joint residual


def test_zoo_algorithm_keys_are_those_of_agents_train():
    # The Zoo passes every key it does not consume to PPO: only PPO's arguments may be left.
    zoo_keys = {"n_timesteps", "n_envs", "env_kwargs", "env_wrapper", "policy"}
    entry = _entry()
    ours = load_hyperparams("ppo", "fault_aware")
    algorithm = {k: v for k, v in entry.items() if k not in zoo_keys}
    assert algorithm == {k: v for k, v in ours.items() if k not in RUN_KEYS}
    assert entry["env_kwargs"] == ours["env_kwargs"]
    assert entry["policy"] == ours["policy"]


def test_zoo_conf_file_helper(capsys):
    assert zoo_conf_file("ppo") == ZOO_HYPERPARAM_DIR / "ppo.yml"
    with pytest.raises(ValueError, match="no Zoo hyperparameters"):
        zoo_conf_file("dqn")
    assert main(["ppo"]) == 0
    assert capsys.readouterr().out.strip() == str(ZOO_HYPERPARAM_DIR / "ppo.yml")
    assert main(["dqn"]) == 2


def test_zoo_train_command_runs_and_saves_a_loadable_model(tmp_path):
    from stable_baselines3 import PPO

    # The README's command, shortened: a few hundred timesteps, small rollouts, 1 s episodes.
    command = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "Flexarm-v0",
        "--gym-packages", "flexarm_gym", "--conf-file", str(zoo_conf_file("ppo")),
        "-n", "256", "-f", str(tmp_path), "--seed", "0", "--eval-freq", "-1",
        "--env-kwargs", "duration:1.0",
        "--hyperparams", "n_envs:2", "n_steps:64", "batch_size:64", "n_epochs:2",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    run = tmp_path / "ppo" / "Flexarm-v0_1"
    model = PPO.load(run / "Flexarm-v0.zip", device="cpu")
    assert model.num_timesteps == 256
    assert model.observation_space.shape == (14,)  # the monitor's residual appended
    # The Zoo writes its config with python tags (an OrderedDict): its own file, trusted.
    saved = yaml.load((run / "Flexarm-v0" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(saved)["env_wrapper"] == _entry()["env_wrapper"]
    env = PDResidualAction(
        ResidualMonitor(gym.make("Flexarm-v0", duration=0.1), observation="residual")
    )
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1)
    env.step(action)
