"""Train SAC or PPO on Flexarm-v0 with randomized fault and contact scenarios.

    python -m flexarm_gym.agents.train --algo sac --flavour fault_aware --seed 0 \
        --ship sac_fault_aware

The policy adds a correction to the paper's PD every 20 ms (:mod:`flexarm_gym.agents.learned`); the
``fault_aware`` flavour also observes the monitor's residual. Hyperparameters come from
``agents/hyperparams/<algo>.yml``, keyed by ``Flexarm-v0-<flavour>``, with run keys of this
script (:data:`RUN_KEYS`): not loadable by the RL Zoo, whose file is
``agents/hyperparams/zoo/ppo.yml`` (:mod:`flexarm_gym.agents.zoo`).
Every episode draws a new scenario from :class:`flexarm_gym.ScenarioDistribution`. The run
folder (``--out``, default ``runs/<algo>_<flavour>_<seed>``) gets the SB3 Monitor logs (with
the scenario name and detection time per episode), EvalCallback results and best model,
checkpoints every ``checkpoint_freq`` steps (with SAC's replay buffer), and the final model.
``--resume`` continues from the newest checkpoint. ``--ship NAME`` copies the best model
into ``agents/policies/NAME`` with a ``config.json`` recording how it was trained.

Torch runs on one thread: small MLPs train fastest so on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flexarm_gym import ScenarioDistribution
from flexarm_gym.agents.learned import (
    ALGOS,
    DEFAULT_CORRECTION_LIMIT,
    DEFAULT_INNER_STEPS,
    FLAVOURS,
    POLICY_DIR,
    make_policy_env,
)

HYPERPARAM_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Keys of a hyperparameter entry that configure the run rather than the algorithm.
RUN_KEYS = (
    "n_timesteps",
    "n_envs",
    "episode_duration",
    "env_kwargs",
    "vector_env",
    "policy",
    "eval_freq",
    "checkpoint_freq",
)
#: Final-info keys the SB3 Monitor writes per episode.
MONITOR_INFO_KEYS = ("scenario", "first_detection_time")


def load_hyperparams(algo: str, flavour: str, path: str | Path | None = None) -> dict[str, Any]:
    """The hyperparameter entry ``Flexarm-v0-<flavour>`` of ``<algo>.yml``."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    path = Path(path) if path is not None else HYPERPARAM_DIR / f"{algo}.yml"
    table = yaml.safe_load(path.read_text())
    key = f"Flexarm-v0-{flavour}"
    if key not in table:
        raise ValueError(f"{path} has no entry {key!r} (has {sorted(table)})")
    return dict(table[key])


def training_distribution(duration: float) -> ScenarioDistribution:
    """Random fault/contact scenarios for episodes of ``duration`` s (onsets from 1 s on)."""
    return ScenarioDistribution(duration=duration, earliest_onset=min(1.0, 0.1 * duration))


def make_vec_env(
    flavour: str,
    n_envs: int,
    duration: float,
    seed: int,
    monitor_dir: Path | None,
    env_kwargs: dict[str, Any] | None = None,
):
    """DummyVecEnv of Monitor-wrapped policy envs drawing random scenarios."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    distribution = training_distribution(duration)

    def factory(rank: int):
        def make():
            env = make_policy_env(
                flavour, scenario=distribution, duration=duration, **(env_kwargs or {})
            )
            filename = None if monitor_dir is None else str(monitor_dir / f"env_{rank}")
            env = Monitor(env, filename=filename, info_keywords=MONITOR_INFO_KEYS)
            env.reset(seed=seed + rank)
            env.action_space.seed(seed + rank)
            return env

        return make

    return DummyVecEnv([factory(i) for i in range(n_envs)])


def make_vector_training_env(
    flavour: str,
    n_envs: int,
    duration: float,
    seed: int,
    monitor_dir: Path | None,
    env_kwargs: dict[str, Any] | None = None,
):
    """The envs of :func:`make_vec_env`, natively batched, behind the SB3 adapter.

    A FlexarmVectorEnv with the two-rate loop inside (``inner_pd``), SAME_STEP autoreset,
    seen by SB3 through :class:`flexarm_gym.SB3VecEnvAdapter` and a VecMonitor.
    """
    from gymnasium.vector import AutoresetMode
    from stable_baselines3.common.vec_env import VecMonitor

    from flexarm_gym import FlexarmVectorEnv, SB3VecEnvAdapter

    distribution = training_distribution(duration)
    vec = FlexarmVectorEnv(
        num_envs=n_envs,
        scenario=distribution,
        monitor={"observation": "residual" if flavour == "fault_aware" else None},
        autoreset_mode=AutoresetMode.SAME_STEP,
        inner_pd={
            "inner_steps": DEFAULT_INNER_STEPS,
            "correction_limit": DEFAULT_CORRECTION_LIMIT,
        },
        duration=duration,
        **(env_kwargs or {}),
    )
    adapter = SB3VecEnvAdapter(vec, info_keys=MONITOR_INFO_KEYS)
    adapter.seed(seed)
    filename = None if monitor_dir is None else str(monitor_dir / "vector")
    return VecMonitor(adapter, filename=filename, info_keywords=MONITOR_INFO_KEYS)


def latest_checkpoint(run_dir: Path) -> tuple[Path, int] | None:
    """The newest ``checkpoints/model_<steps>_steps.zip`` of a run, with its step count."""
    best = None
    for path in (run_dir / "checkpoints").glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if match and (best is None or int(match.group(1)) > best[1]):
            best = (path, int(match.group(1)))
    return best


def train(
    algo: str,
    flavour: str,
    seed: int = 0,
    timesteps: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    ship: str | None = None,
    hyperparams: str | Path | None = None,
    progress_bar: bool = True,
    command: str | None = None,
    vector: bool | None = None,
) -> dict[str, Any]:
    """Train one policy; return its training record.

    Args:
        algo: ``"sac"`` or ``"ppo"``.
        flavour: ``"blind"`` or ``"fault_aware"``.
        seed: Seed of the algorithm and the scenario draws.
        timesteps: Total policy steps (default: the YAML's ``n_timesteps``).
        out: Run folder.
        resume: Continue from the newest checkpoint in the run folder.
        ship: Copy the best model to ``agents/policies/<ship>`` with its config.
        hyperparams: Another YAML file.
        progress_bar: Show SB3's progress bar.
        command: The command line to record (default: this process's).
        vector: Train on the natively batched vector env through the SB3 adapter (default:
            the YAML's ``vector_env``, set where it is the faster path).

    Returns:
        The training record (also written to ``<out>/training.json``).
    """
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    torch.set_num_threads(1)
    params = load_hyperparams(algo, flavour, hyperparams)
    run = {key: params.pop(key) for key in RUN_KEYS if key in params}
    total = int(timesteps if timesteps is not None else run.get("n_timesteps", 100_000))
    if total < 1:
        raise ValueError(f"timesteps must be positive, got {total}")
    n_envs = int(run.get("n_envs", 1))
    duration = float(run.get("episode_duration", 30.0))
    run_dir = Path(out) if out is not None else Path("runs") / f"{algo}_{flavour}_{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "monitor").mkdir(exist_ok=True)

    env_kwargs = dict(run.get("env_kwargs") or {})
    vector = bool(run.get("vector_env", False)) if vector is None else vector
    make = make_vector_training_env if vector else make_vec_env
    env = make(flavour, n_envs, duration, seed, run_dir / "monitor", env_kwargs)
    eval_env = make(flavour, 1, duration, seed + 10_000, None, env_kwargs)
    cls = {"sac": SAC, "ppo": PPO}[algo]
    start_steps = 0
    checkpoint = latest_checkpoint(run_dir) if resume else None
    if checkpoint is not None:
        model = cls.load(checkpoint[0], env=env, device="cpu")
        start_steps = checkpoint[1]
        buffer = checkpoint[0].with_name(f"model_replay_buffer_{start_steps}_steps.pkl")
        if algo == "sac" and buffer.is_file():
            model.load_replay_buffer(buffer)
    else:
        model = cls(
            run.get("policy", "MlpPolicy"), env, seed=seed, device="cpu", verbose=0, **params
        )
    every = max(1, int(run.get("eval_freq", 10_000)) // n_envs)
    callbacks = [
        EvalCallback(
            eval_env,
            n_eval_episodes=3,
            eval_freq=every,
            best_model_save_path=str(run_dir),
            log_path=str(run_dir / "eval"),
            deterministic=True,
        ),
        CheckpointCallback(
            save_freq=max(1, int(run.get("checkpoint_freq", 10_000)) // n_envs),
            save_path=str(run_dir / "checkpoints"),
            name_prefix="model",
            save_replay_buffer=algo == "sac",
        ),
    ]
    wall = time.perf_counter()
    model.learn(
        total_timesteps=max(0, total - start_steps),
        callback=callbacks,
        progress_bar=progress_bar,
        reset_num_timesteps=checkpoint is None,
    )
    wall = time.perf_counter() - wall
    model.save(run_dir / "final_model.zip")
    best = run_dir / "best_model.zip"
    record = {
        "algo": algo,
        "flavour": flavour,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "resumed_from": start_steps,
        "wall_time_s": round(wall, 1),
        "vector_env": vector,
        "command": command
        or " ".join([Path(sys.executable).name, "-m", "flexarm_gym.agents.train", *sys.argv[1:]]),
        "hyperparameters": {**run, **params, "n_timesteps": total},
        "best_mean_eval_reward": float(callbacks[0].best_mean_reward)
        if np.isfinite(callbacks[0].best_mean_reward)
        else None,
        "shipped_model": "best_model.zip (EvalCallback)" if best.is_file() else "final_model.zip",
    }
    (run_dir / "training.json").write_text(json.dumps(record, indent=2))
    if ship is not None:
        ship_policy(run_dir, ship)
    return record


def ship_policy(run_dir: str | Path, name: str) -> Path:
    """Copy a finished run's best model (else final) to ``agents/policies/<name>``.

    The ``config.json`` written beside it carries the run's ``training.json`` record.

    Returns:
        The policy folder.
    """
    run_dir = Path(run_dir)
    record_path = run_dir / "training.json"
    if not record_path.is_file():
        raise ValueError(f"{run_dir} has no training.json: the run has not finished")
    record = json.loads(record_path.read_text())
    best = run_dir / "best_model.zip"
    target = POLICY_DIR / name
    target.mkdir(parents=True, exist_ok=True)
    source = best if best.is_file() else run_dir / "final_model.zip"
    shutil.copyfile(source, target / "model.zip")
    config = {
        "name": name,
        "algo": record["algo"],
        "flavour": record["flavour"],
        "inner_steps": DEFAULT_INNER_STEPS,
        "correction_limit": list(DEFAULT_CORRECTION_LIMIT),
        "training": record,
    }
    (target / "config.json").write_text(json.dumps(config, indent=2))
    return target


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", choices=ALGOS, required=True)
    parser.add_argument("--flavour", choices=FLAVOURS, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=None)
    parser.add_argument("--out", default=None)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--ship", default=None, help="copy the best model to agents/policies/NAME")
    parser.add_argument("--hyperparams", default=None)
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument(
        "--vector",
        choices=("yes", "no"),
        default=None,
        help="train on the batched vector env (default: the YAML's vector_env)",
    )
    args = parser.parse_args(argv)
    record = train(
        args.algo,
        args.flavour,
        seed=args.seed,
        timesteps=args.timesteps,
        out=args.out,
        resume=args.resume,
        ship=args.ship,
        hyperparams=args.hyperparams,
        progress_bar=not args.no_progress,
        vector=None if args.vector is None else args.vector == "yes",
    )
    print(json.dumps(record, indent=2))
    return record


def cli() -> int:
    """Console-script entry point: run :func:`main` on the command line, exit status 0."""
    main()
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
