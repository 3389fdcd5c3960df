"""What several test modules share: the env's documented info keys, loading and running a
script."""

from __future__ import annotations

import importlib
import sys
from types import ModuleType

import numpy as np
import yaml

#: The info keys the env documents at reset and every step (its docstring's "Info").
ENV_INFO_KEYS = (
    "time",
    "q",
    "qd",
    "theta_c",
    "theta_c_ref",
    "y_tip",
    "u_commanded",
    "u_delivered",
    "tau_ext",
    "fault_active",
    "contact_active",
    "reward_tracking",
    "reward_effort",
)


def load_script(name: str) -> ModuleType:
    """The script ``scripts/<name>.py``, imported as installed: ``flexarm_gym.scripts.<name>``."""
    return importlib.import_module(f"flexarm_gym.scripts.{name}")


def run_cli(module, argv, monkeypatch, capsys, name):
    """``module.cli()`` as the console script ``name``: its exit status and its stderr lines."""
    monkeypatch.setattr(sys, "argv", [name, *argv])
    try:
        status = module.cli()
    except SystemExit as exit_:  # argparse's own refusals
        status = exit_.code
    err = capsys.readouterr().err.strip().splitlines()
    return status, err


def tiny_hyperparams(tmp_path, algo):
    """A hyperparameter file for a training run of seconds (every flavour), in tmp_path."""
    from flexarm_gym.agents.learned import FLAVOURS

    common = {
        "n_timesteps": 64,
        "episode_duration": 0.4,
        "policy": "MlpPolicy",
        "eval_freq": 40,
        "checkpoint_freq": 20,
        "policy_kwargs": {"net_arch": [16, 16]},
    }
    if algo == "sac":
        entry = {
            **common,
            "n_envs": 1,
            "learning_starts": 10,
            "batch_size": 16,
            "buffer_size": 1000,
        }
    else:
        entry = {**common, "n_envs": 2, "n_steps": 16, "batch_size": 16, "n_epochs": 1}
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({f"Flexarm-v0-{flavour}": entry for flavour in FLAVOURS}))
    return path


def step_in_lockstep(vec, singles, seed, steps, rng_seed, keys, rewards=True, check=None):
    """Step the vector env and its N single envs with the same actions, asserting bit for bit.

    Resets ``vec`` with ``seed`` and single env i with ``seed + i`` (the vector env's seeding),
    then for ``steps`` steps draws actions uniform in [-0.5, 0.5) from ``rng_seed`` and
    asserts, for each env whose episode has not ended, the same observation, reward (with
    ``rewards``) and info ``keys``; ``check(i, env)``, if given, runs after env i's step. No
    autoreset is emulated: an ended env is no longer compared. Returns the last vector info.
    """
    n = len(singles)
    obs, info = vec.reset(seed=seed)
    for i, env in enumerate(singles):
        assert np.array_equal(obs[i], env.reset(seed=seed + i)[0])
    rng = np.random.default_rng(rng_seed)
    for _ in range(steps):
        actions = rng.uniform(-0.5, 0.5, (n, 2)).astype(np.float32)
        obs, reward, term, trunc, info = vec.step(actions)
        for i, env in enumerate(singles):
            if term[i] or trunc[i]:
                continue
            o, r, _, _, inf = env.step(actions[i])
            assert np.array_equal(obs[i], o)
            if rewards:
                assert reward[i] == r
            for key in keys:
                assert np.array_equal(info[key][i], inf[key]), key
            if check is not None:
                check(i, env)
    return info
