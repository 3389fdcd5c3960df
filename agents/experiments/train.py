"""Train SAC or PPO on Flexarm-v0 with randomized fault and contact scenarios.

    python -m flexarm_gym.agents.experiments.train --algo sac --flavour fault_aware --seed 0 \
        --ship sac_compensated

The policy adds a correction to the paper's PD every 20 ms (:mod:`flexarm_gym.agents.learned`); the
``fault_aware`` flavour also observes the monitor's residual. Hyperparameters come from
``agents/hyperparams/<algo>.yml``, keyed by ``Flexarm-v0-<flavour>``, with run keys of this
script (:data:`RUN_KEYS`): not loadable by the RL Zoo, whose file is
``agents/hyperparams/zoo/ppo.yml`` (:mod:`flexarm_gym.agents.experiments.zoo`).
Every episode draws a new scenario from :class:`flexarm_gym.ScenarioDistribution`. The run
folder (``--out``, default ``runs/<algo>_<flavour>_<seed>``) gets the SB3 Monitor logs (with
the scenario name and detection time per episode), EvalCallback results and best model,
checkpoints every ``checkpoint_freq`` steps (with SAC's replay buffer), and the final model.
``--resume`` continues from the newest valid checkpoint. ``--ship NAME`` copies the best model
into ``agents/policies/NAME`` with a ``config.json`` recording how it was trained.

Nothing is lost when a run is killed (:class:`ResumableCheckpoint`, :class:`ResumableEval`):

* a checkpoint is taken *after* the update on the rollout it ends (at the start of the next
  rollout, and at the end of training), so a resumed run does the updates an uninterrupted
  one does;
* every file is written to a temporary name and renamed into place (:func:`atomic_write`),
  so a kill mid-write leaves the previous file, never a truncated one; a checkpoint is
  complete when its model file exists (its state file and SAC's replay buffer are written
  before it), and resume falls back past a corrupt one with a warning;
* the evaluation history (``eval/evaluations.npz``, SB3's layout plus a ``segments`` array)
  and the best model (``best_model.zip``, with its reward in ``best_model.json``) are carried
  across resumes: appended to, never reset; each run segment writes its own Monitor files
  (``monitor/seg<k>_...monitor.csv``, all read by SB3's ``load_results``), so no episode row
  is overwritten; the wall time in ``training.json`` adds up every segment's;
* the run folder's ``manifest.json`` (:class:`flexarm_gym.agents.experiments.outputs.OutputRun`)
  says ``"finished": false`` while a segment runs and ``true`` once it ended, with the command,
  arguments, seeds, git commit, times and the training record; a resume keeps the earlier
  segments' manifests under ``"history"``, and a fresh run into a used folder first moves
  the earlier run's files into ``previous/``.

Torch runs on ``torch_threads`` threads (a run key, default 1): the small MLPs of the shipped
settings train fastest on one on this 2-core machine; :mod:`flexarm_gym.agents.experiments.
train_benchmark` measures what another count does to large-batch settings.

Seeds of a method: ``flexarm-train-sweep --algo ppo --flavour fault_aware --seeds 0 1 2 3 4``
(:func:`train_sweep`) trains one run per seed through the project's job runner
(:func:`flexarm_gym.agents.experiments.rollout.run_jobs`): in local processes (``--jobs``), on a
local Ray (``--ray``) or on a Ray cluster (``--address HOST:PORT``). Run folders are
``<out>/<algo>_<flavour>_<seed>``; a finished run's record is kept in ``<out>/jobs/`` and
not trained again when the sweep is run again, and a killed run resumes from its newest
checkpoint. ``--ship NAME`` ships seed ``s`` as ``agents/policies/NAME_s<s>``, a run of the
method ``NAME`` for the comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import math
import re
import sys
import time
import warnings
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from flexarm_gym.agents.experiments import cli as _cli

try:  # the optional dependencies: one line naming the extra when one is missing
    import yaml
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.utils import LinearSchedule
except ModuleNotFoundError as _err:
    _cli.exit_missing_extras("flexarm-train", ("rl",), _err)

from flexarm_gym import ScenarioDistribution
from flexarm_gym import validation as V
from flexarm_gym.agents.experiments.evaluation import MAX_TRAINING_SEED as MAX_SEED
from flexarm_gym.agents.experiments.outputs import OutputRun, atomic_write
from flexarm_gym.agents.experiments.rollout import run_jobs
from flexarm_gym.agents.learned import (
    ALGOS,
    DEFAULT_CORRECTION_LIMIT,
    DEFAULT_INNER_STEPS,
    FLAVOUR_SPECS,
    FLAVOURS,
    POLICY_DIR,
    make_policy_env,
)

HYPERPARAM_DIR = Path(__file__).resolve().parents[1] / "hyperparams"
#: Deterministic episodes of each evaluation during training (:class:`ResumableEval`), unless
#: a hyperparameter entry sets ``eval_episodes``.
EVAL_EPISODES = 3
#: The most episodes an evaluation may run (``eval_episodes``; side by side at most as many).
MAX_EVAL_EPISODES = 64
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
    "torch_threads",
    "eval_envs",
    "eval_episodes",
    "eval_same_scenarios",
)
#: Final-info keys the SB3 Monitor writes per episode.
MONITOR_INFO_KEYS = ("scenario", "first_detection_time")
#: What a run folder holds (the manifest lists those present at the end of a run).
TRAINING_FILES = (
    "training.json", "final_model.zip", "best_model.zip", "best_model.json", "eval",
    "checkpoints", "monitor",
)  # fmt: skip


def load_hyperparams(algo: str, flavour: str, path: str | Path | None = None) -> dict[str, Any]:
    """The hyperparameter entry ``Flexarm-v0-<flavour>`` of ``<algo>.yml``."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if flavour not in FLAVOURS:
        raise ValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    path = Path(path) if path is not None else HYPERPARAM_DIR / f"{algo}.yml"
    try:
        table = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:  # its message spans lines: one line for the CLI
        raise ValueError(f"{path} is not valid YAML: {' '.join(str(err).split())}") from None
    key = f"Flexarm-v0-{flavour}"
    if not isinstance(table, dict) or key not in table:
        found = sorted(map(str, table)) if isinstance(table, dict) else type(table).__name__
        raise ValueError(f"{path} has no entry {key!r} (has {found})")
    if not isinstance(table[key], dict):
        raise ValueError(f"{path}: entry {key!r} must be a mapping, got {table[key]!r}")
    entry = dict(table[key])
    check_hyperparams(algo, entry, f"{path}: {key}")
    return entry


def training_settings(
    algo: str,
    flavour: str,
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A hyperparameter entry split into the run's settings and the algorithm's arguments.

    Args:
        algo: ``"ppo"`` or ``"sac"``.
        flavour: The policy flavour (its entry ``Flexarm-v0-<flavour>``).
        path: Another YAML file (None: ``agents/hyperparams/<algo>.yml``).
        overrides: Keys replacing the entry's (checked as the file's are).

    Returns:
        ``(run, params)``: the :data:`RUN_KEYS` present, and the rest (SB3's keyword
        arguments).

    Raises:
        ValueError: As :func:`load_hyperparams`, or for a bad override (naming it).
    """
    entry = load_hyperparams(algo, flavour, path)
    if overrides:
        entry.update(overrides)
        check_hyperparams(algo, entry, f"{path or algo + '.yml'} with overrides {dict(overrides)}")
    run = {key: entry.pop(key) for key in RUN_KEYS if key in entry}
    return run, entry


#: The largest sizes a hyperparameter file may ask for: far beyond any run of this project,
#: small enough that a typo (an extra zero or three) is refused before SB3 allocates.
_MAX_STEPS = 10**10
_MAX_ENVS = 4096
_MAX_BUFFER = 10**8
_MAX_WIDTH = 4096


def _ent_coef(name: str, value: Any) -> Any:
    """SAC's ``ent_coef``: a number > 0, ``"auto"`` or ``"auto_<initial value>"``."""
    if isinstance(value, str):
        if value == "auto":
            return value
        if value.startswith("auto_"):
            try:
                initial = float(value[5:])
            except ValueError:
                initial = math.nan
            if math.isfinite(initial) and initial > 0:
                return value
        raise ValueError(f"{name} must be a number > 0, 'auto' or 'auto_<number>', got {value!r}")
    return V.number_in_range(name, value, 0.0, 1e6, open_low=True)


def _net_arch(name: str, value: Any) -> Any:
    """``net_arch``: a list of layer widths, or ``{"pi": [...], "vf"/"qf": [...]}``."""
    if isinstance(value, dict):
        unknown = set(value) - {"pi", "vf", "qf"}
        if unknown:
            raise ValueError(f"{name} keys must be pi, vf, qf, got {sorted(unknown)}")
        return {k: _net_arch(f"{name}[{k!r}]", v) for k, v in value.items()}
    if not isinstance(value, list) or len(value) > 16:
        raise ValueError(f"{name} must be a list of up to 16 layer widths, got {value!r}")
    return [V.int_in_range(f"{name}[{i}]", w, 1, _MAX_WIDTH) for i, w in enumerate(value)]


def _policy_kwargs(name: str, value: Any) -> Any:
    checks = {
        "net_arch": _net_arch,
        "log_std_init": lambda n, v: V.number_in_range(n, v, -20.0, 5.0),
        "ortho_init": V.boolean,
        "squash_output": V.boolean,
        "share_features_extractor": V.boolean,
        "n_critics": lambda n, v: V.int_in_range(n, v, 1, 16),
    }
    return _checked_mapping(name, value, checks)


def _env_kwargs(name: str, value: Any) -> Any:
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"{name} must be a mapping of the env's keyword arguments, got {value!r}")
    return value  # the env checks its own arguments (through the validation layer)


def _checked_mapping(name: str, value: Any, checks: Mapping[str, Callable[[str, Any], Any]]) -> Any:
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be a mapping, got {value!r}")
    unknown = sorted(map(str, set(value) - set(checks)))
    if unknown:
        raise ValueError(f"{name}: unknown keys {unknown}; known: {', '.join(sorted(checks))}")
    for key, item in value.items():
        checks[key](f"{name}[{key!r}]", item)
    return value


#: A learning rate that decays linearly to 0 over the run: ``"lin_<initial rate>"`` (the RL
#: Zoo's spelling).
LINEAR_SCHEDULE_PREFIX = "lin_"


def _learning_rate(name: str, value: Any) -> Any:
    """A learning rate in (0, 1], or ``"lin_<rate>"`` (linear from that rate to 0)."""
    if isinstance(value, str):
        rate = math.nan
        if value.startswith(LINEAR_SCHEDULE_PREFIX):
            try:
                rate = float(value.removeprefix(LINEAR_SCHEDULE_PREFIX))
            except ValueError:
                pass
        if not (0.0 < rate <= 1.0):
            raise ValueError(
                f"{name} must be a number in (0, 1] or 'lin_<number in (0, 1]>', got {value!r}"
            )
        return value
    return V.number_in_range(name, value, 0.0, 1.0, open_low=True)


def algorithm_arguments(params: Mapping[str, Any]) -> dict[str, Any]:
    """The algorithm's keyword arguments from checked ``params``: a schedule made a callable.

    ``learning_rate: "lin_<rate>"`` becomes SB3's schedule of the remaining progress (1 at
    the start of the run, 0 at its end), ``rate * progress``; the training record keeps the
    string.
    """
    out = dict(params)
    rate = out.get("learning_rate")
    if isinstance(rate, str):
        initial = float(rate.removeprefix(LINEAR_SCHEDULE_PREFIX))
        out["learning_rate"] = LinearSchedule(initial, 0.0, 1.0)
    return out


def _steps(name: str, value: Any) -> int:
    return V.int_in_range(name, value, 1, _MAX_STEPS)


#: What each key of a hyperparameter entry may be, by algorithm (the run keys for both).
HYPERPARAM_CHECKS: dict[str, dict[str, Callable[[str, Any], Any]]] = {
    "run": {
        "n_timesteps": _steps,
        "n_envs": lambda n, v: V.int_in_range(n, v, 1, _MAX_ENVS),
        "episode_duration": lambda n, v: V.number_in_range(n, v, 0.0, 3600.0, open_low=True),
        "env_kwargs": _env_kwargs,
        "vector_env": V.boolean,
        "policy": lambda n, v: _one_of(n, v, ("MlpPolicy",)),
        "eval_freq": _steps,
        "checkpoint_freq": _steps,
        "torch_threads": lambda n, v: V.int_in_range(n, v, 1, 256),
        "eval_envs": lambda n, v: V.int_in_range(n, v, 1, MAX_EVAL_EPISODES),
        "eval_episodes": lambda n, v: V.int_in_range(n, v, 1, MAX_EVAL_EPISODES),
        "eval_same_scenarios": V.boolean,
    },
    "common": {
        "learning_rate": lambda n, v: _learning_rate(n, v),
        "batch_size": lambda n, v: V.int_in_range(n, v, 2, _MAX_BUFFER),
        "gamma": lambda n, v: V.number_in_range(n, v, 0.0, 1.0, open_low=True),
        "policy_kwargs": _policy_kwargs,
        "use_sde": V.boolean,
        "sde_sample_freq": lambda n, v: V.int_in_range(n, v, -1, _MAX_STEPS),
    },
    "ppo": {
        "n_steps": lambda n, v: V.int_in_range(n, v, 1, _MAX_BUFFER),
        "n_epochs": lambda n, v: V.int_in_range(n, v, 1, 10_000),
        "gae_lambda": V.fraction,
        "clip_range": lambda n, v: V.number_in_range(n, v, 0.0, 10.0, open_low=True),
        "ent_coef": lambda n, v: V.number_in_range(n, v, 0.0, 1e3),
        "vf_coef": lambda n, v: V.number_in_range(n, v, 0.0, 1e3),
        "max_grad_norm": lambda n, v: V.number_in_range(n, v, 0.0, 1e6, open_low=True),
        "normalize_advantage": V.boolean,
        "target_kl": lambda n, v: V.number_in_range(n, v, 0.0, 1e3, open_low=True),
    },
    "sac": {
        "buffer_size": lambda n, v: V.int_in_range(n, v, 1, _MAX_BUFFER),
        "tau": lambda n, v: V.number_in_range(n, v, 0.0, 1.0, open_low=True),
        "train_freq": lambda n, v: V.int_in_range(n, v, 1, _MAX_BUFFER),
        "gradient_steps": lambda n, v: V.int_in_range(n, v, -1, 10_000),
        "learning_starts": lambda n, v: V.int_in_range(n, v, 0, _MAX_STEPS),
        "ent_coef": _ent_coef,
        "target_update_interval": lambda n, v: V.int_in_range(n, v, 1, _MAX_STEPS),
        "target_entropy": lambda n, v: v if v == "auto" else V.real_number(n, v),
    },
}


def _one_of(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
    return value


def check_hyperparams(algo: str, entry: Mapping[str, Any], where: str = "hyperparams") -> None:
    """Refuse a hyperparameter entry SB3 would fail on deep inside (or train nonsense with).

    Every key must be known (a run key or the algorithm's), of its type and in its range;
    PPO's rollout (``n_steps * n_envs``) must hold at least one ``batch_size`` and more than
    one step (SB3 normalises advantages over it).

    Args:
        algo: ``"ppo"`` or ``"sac"``.
        entry: The entry, as loaded from the YAML.
        where: Where it comes from, for the messages.

    Raises:
        ValueError: Naming the key and its value (one line).
    """
    checks = {**HYPERPARAM_CHECKS["run"], **HYPERPARAM_CHECKS["common"], **HYPERPARAM_CHECKS[algo]}
    unknown = sorted(map(str, set(entry) - set(checks)))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; known for {algo}: "
                         f"{', '.join(sorted(checks))}")  # fmt: skip
    for key, value in entry.items():
        checks[key](f"{where}: {key}", value)
    episodes = int(entry.get("eval_episodes", EVAL_EPISODES))
    if int(entry.get("eval_envs", 1)) > episodes:
        raise ValueError(
            f"{where}: eval_envs ({entry['eval_envs']}) must be at most eval_episodes "
            f"({episodes}): an env beyond the episodes would only idle"
        )
    if algo == "ppo":
        rollout = int(entry.get("n_steps", 2048)) * int(entry.get("n_envs", 1))
        batch = int(entry.get("batch_size", 64))
        if rollout < 2 or batch > rollout:
            raise ValueError(
                f"{where}: n_steps * n_envs = {rollout} must be at least 2 and at least "
                f"batch_size ({batch})"
            )


#: What a shipped policy's name may be: a folder name of agents/policies, no path.
_POLICY_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


def policy_name(name: str) -> str:
    """``name`` if it can name a shipped policy's folder, else ValueError naming it.

    Letters, digits, ``_``, ``.`` and ``-``, not starting with ``.`` or ``-``: a folder
    directly in ``agents/policies`` (``""``, ``"../x"`` or ``"a/b"`` would write elsewhere).
    """
    if not isinstance(name, str) or not _POLICY_NAME.fullmatch(name):
        raise ValueError(
            f"a policy name is letters, digits, '_', '.' and '-' (a folder of "
            f"agents/policies), got {name!r}"
        )
    return name


def training_distribution(duration: float) -> ScenarioDistribution:
    """Random fault/contact scenarios for episodes of ``duration`` s (onsets from 1 s on)."""
    return ScenarioDistribution.for_duration(duration)


def make_vec_env(
    flavour: str,
    n_envs: int,
    duration: float,
    seed: int,
    monitor_prefix: str | None,
    env_kwargs: dict[str, Any] | None = None,
):
    """DummyVecEnv of Monitor-wrapped policy envs drawing random scenarios.

    ``monitor_prefix`` (a path prefix, or None for no files): env i logs its episodes to
    ``<prefix>env_<i>.monitor.csv``.
    """
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    distribution = training_distribution(duration)

    def factory(rank: int):
        def make():
            env = make_policy_env(
                flavour, scenario=distribution, duration=duration, **(env_kwargs or {})
            )
            filename = None if monitor_prefix is None else f"{monitor_prefix}env_{rank}"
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
    monitor_prefix: str | None,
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
        monitor=FLAVOUR_SPECS[flavour].monitor_options,
        autoreset_mode=AutoresetMode.SAME_STEP,
        # The flavour's loop, compensation and gate, as the evaluation's vector env has it.
        inner_pd=FLAVOUR_SPECS[flavour].inner_pd(DEFAULT_INNER_STEPS, DEFAULT_CORRECTION_LIMIT),
        duration=duration,
        # The Monitor logs the record's first_detection_time; the diagnosis the full infos
        # run at every step (contact location per detected env) was a fifth of the env's
        # time in training and is read by nothing here.
        monitor_info="record",
        **(env_kwargs or {}),
    )
    # The Monitor's keys are read at episode ends only: unbatched only then (less per step).
    adapter = SB3VecEnvAdapter(vec, info_keys=MONITOR_INFO_KEYS, only_at_episode_end=True)
    adapter.seed(seed)
    filename = None if monitor_prefix is None else f"{monitor_prefix}vector"
    return VecMonitor(adapter, filename=filename, info_keywords=MONITOR_INFO_KEYS)


# ---------------------------------------------------------------------------- durable files


def _write_json(path: Path, data: Any) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(data, indent=2).encode()))


_CHECKPOINT = re.compile(r"model_(\d+)_steps\.zip")


def _checkpoint_files(model_path: Path) -> tuple[Path, Path]:
    """The state file and the replay-buffer file of the checkpoint ``model_<n>_steps.zip``."""
    n = _CHECKPOINT.fullmatch(model_path.name).group(1)
    return (
        model_path.with_name(f"model_{n}_steps.json"),
        model_path.with_name(f"model_replay_buffer_{n}_steps.pkl"),
    )


def _checkpoint_problem(model_path: Path, needs_buffer: bool) -> str | None:
    """Why a checkpoint cannot be resumed from, or None if it can."""
    state, buffer = _checkpoint_files(model_path)
    try:
        with zipfile.ZipFile(model_path) as z:
            if "data" not in z.namelist() or z.testzip() is not None:
                return "its model file is incomplete"
    except (OSError, zipfile.BadZipFile) as err:
        return f"its model file is not a valid zip ({err})"
    try:
        json.loads(state.read_text())
    except (OSError, ValueError):
        return f"its state file {state.name} is missing or corrupt"
    if needs_buffer and not buffer.is_file():
        return f"its replay buffer {buffer.name} is missing"
    return None


def latest_checkpoint(run_dir: Path, needs_buffer: bool = False) -> tuple[Path, int] | None:
    """The newest valid ``checkpoints/model_<steps>_steps.zip`` of a run, with its step count.

    Newer checkpoints that are corrupt (a damaged file, a missing state file or, with
    ``needs_buffer``, a missing replay buffer) are skipped with a warning.
    """
    found = []
    for path in (Path(run_dir) / "checkpoints").glob("model_*_steps.zip"):
        match = _CHECKPOINT.fullmatch(path.name)
        if match:
            found.append((int(match.group(1)), path))
    for steps, path in sorted(found, reverse=True):
        problem = _checkpoint_problem(path, needs_buffer)
        if problem is None:
            return path, steps
        warnings.warn(f"skipping checkpoint {path}: {problem}; trying an older one", stacklevel=2)
    return None


class ResumableCheckpoint(BaseCallback):
    """Checkpoints taken after an update, written atomically, with the run's state.

    SB3 calls ``on_rollout_start`` after the update on the previous rollout (PPO's train,
    SAC's gradient steps), so a checkpoint taken there holds the model *after* that update
    (SB3's CheckpointCallback saves in ``on_step``, before it, so a resume redoes nothing and
    loses the update). One is taken there once ``save_freq`` timesteps have passed since
    the last one, and one at the end of training. Files, in write order: the replay buffer
    (SAC), the state (``model_<n>_steps.json``: timesteps, updates, cumulative wall time,
    segment) and last the model (``model_<n>_steps.zip``), whose presence marks the
    checkpoint complete.

    Args:
        save_path: The checkpoint folder.
        save_freq: Timesteps between checkpoints.
        save_replay_buffer: Save the replay buffer too (off-policy algorithms).
        wall_offset: Wall time (s) of the earlier segments of the run.
        segment: Index of this run segment (0 for a fresh run, +1 per resume).
    """

    def __init__(
        self,
        save_path: Path,
        save_freq: int,
        save_replay_buffer: bool,
        wall_offset: float = 0.0,
        segment: int = 0,
    ) -> None:
        super().__init__()
        self.save_path = Path(save_path)
        self.save_freq = int(save_freq)
        self.save_replay_buffer = save_replay_buffer
        self.wall_offset = float(wall_offset)
        self.segment = int(segment)
        self.last_saved = 0
        self._start = time.perf_counter()

    @property
    def wall_time(self) -> float:
        """Wall time of the run so far, every segment included (s)."""
        return self.wall_offset + time.perf_counter() - self._start

    def _on_training_start(self) -> None:
        self.save_path.mkdir(parents=True, exist_ok=True)
        self.last_saved = self.model.num_timesteps
        self._start = time.perf_counter()

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps - self.last_saved >= self.save_freq:
            self.save()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self.model.num_timesteps > self.last_saved:
            self.save()

    def save(self) -> Path:
        """Write a checkpoint of the model now; returns its model file."""
        n = self.model.num_timesteps
        path = self.save_path / f"model_{n}_steps.zip"
        state, buffer = _checkpoint_files(path)
        if self.save_replay_buffer:
            atomic_write(buffer, self.model.save_replay_buffer)
        _write_json(
            state,
            {
                "timesteps": int(n),
                "n_updates": int(getattr(self.model, "_n_updates", 0)),
                "wall_time_s": self.wall_time,
                "segment": self.segment,
            },
        )
        atomic_write(path, self.model.save)
        self.last_saved = n
        return path


class ResumableEval(BaseCallback):
    """Periodic deterministic evaluation whose history and best model survive resumes.

    Every ``eval_freq`` timesteps (counted on the model's timesteps, so the schedule is the
    same after a resume) it runs ``n_eval_episodes`` on ``eval_env``, appends the result to
    ``log_path/evaluations.npz`` (SB3's arrays ``timesteps``, ``results``, ``ep_lengths``,
    plus ``segments``: the run segment of each row) and, on a new best mean reward, saves
    ``best_model.zip`` and ``best_model.json`` (reward, timesteps). Both are read back at
    construction, so a resumed run appends to the history and keeps the best model unless
    it beats it. Rows after the checkpoint a run resumed from stay in the history: they
    are evaluations that happened (their timesteps then repeat in the next segment).

    Args:
        eval_env: The evaluation VecEnv.
        eval_freq: Timesteps between evaluations.
        n_eval_episodes: Episodes per evaluation.
        log_path: Folder of ``evaluations.npz``.
        best_model_save_path: Folder of ``best_model.zip``.
        segment: Index of this run segment.
        scenario_seed: Seed ``eval_env`` with it before every evaluation, so each one scores
            the same scenarios (the best model is then picked on one fixed validation set,
            not on whichever draws an evaluation got); None: every evaluation draws on.
    """

    def __init__(
        self,
        eval_env: Any,
        eval_freq: int,
        n_eval_episodes: int,
        log_path: Path,
        best_model_save_path: Path,
        segment: int = 0,
        scenario_seed: int | None = None,
    ) -> None:
        super().__init__()
        self.eval_env = eval_env
        self.eval_freq = int(eval_freq)
        self.n_eval_episodes = int(n_eval_episodes)
        self.log_file = Path(log_path) / "evaluations.npz"
        self.best_file = Path(best_model_save_path) / "best_model.zip"
        self.segment = int(segment)
        self.scenario_seed = scenario_seed
        self.history: dict[str, list[Any]] = {
            "timesteps": [], "results": [], "ep_lengths": [], "segments": []
        }  # fmt: skip
        if self.log_file.is_file():
            with np.load(self.log_file) as old:
                for key in self.history:
                    if key in old:
                        self.history[key] = list(old[key])
            if not self.history["segments"]:
                self.history["segments"] = [0] * len(self.history["timesteps"])
        best_json = self.best_file.with_suffix(".json")
        self.best_mean_reward = -np.inf
        if self.best_file.is_file() and best_json.is_file():
            self.best_mean_reward = float(json.loads(best_json.read_text())["mean_reward"])
        self.last_eval = int(self.history["timesteps"][-1]) if self.history["timesteps"] else 0

    def _on_step(self) -> bool:
        if self.model.num_timesteps - self.last_eval >= self.eval_freq:
            self.evaluate()
        return True

    def evaluate(self) -> float:
        """Evaluate now, record it, save a new best model; returns the mean reward."""
        if self.scenario_seed is not None:
            self.eval_env.seed(self.scenario_seed)  # used by evaluate_policy's reset
        rewards, lengths = evaluate_policy(
            self.model, self.eval_env, n_eval_episodes=self.n_eval_episodes,
            deterministic=True, return_episode_rewards=True, warn=False,
        )  # fmt: skip
        n = self.model.num_timesteps
        self.last_eval = n
        mean = float(np.mean(rewards))
        self.history["timesteps"].append(n)
        self.history["results"].append(np.asarray(rewards, dtype=float))
        self.history["ep_lengths"].append(np.asarray(lengths, dtype=int))
        self.history["segments"].append(self.segment)
        arrays = {key: np.asarray(value) for key, value in self.history.items()}

        def write_npz(f: BinaryIO) -> None:
            buffer = io.BytesIO()  # np.savez on a file object seeks; write it whole
            np.savez(buffer, **arrays)
            f.write(buffer.getvalue())

        atomic_write(self.log_file, write_npz)
        if mean > self.best_mean_reward:
            self.best_mean_reward = mean
            atomic_write(self.best_file, self.model.save)
            _write_json(
                self.best_file.with_suffix(".json"), {"mean_reward": mean, "timesteps": int(n)}
            )
        self.logger.record("eval/mean_reward", mean)
        return mean


def _segment_index(monitor_dir: Path) -> int:
    """The index of the next run segment: one more than the Monitor files already there."""
    taken = [-1]
    for path in monitor_dir.glob("*.monitor.csv"):
        match = re.match(r"seg(\d+)_", path.name)
        taken.append(int(match.group(1)) if match else 0)
    return max(taken) + 1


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
        resume: Continue from the newest valid checkpoint in the run folder (ValueError if
            there is none); see the module docstring for what carries over.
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

    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed must be an int in [0, {MAX_SEED}], got {seed!r}")
    if ship is not None:
        policy_name(ship)  # refused now, not after the training
    run, params = training_settings(algo, flavour, hyperparams)
    torch.set_num_threads(int(run.get("torch_threads", 1)))
    total = int(timesteps if timesteps is not None else run.get("n_timesteps", 100_000))
    if total < 1:
        raise ValueError(f"timesteps must be positive, got {total}")
    n_envs = int(run.get("n_envs", 1))
    duration = float(run.get("episode_duration", 30.0))
    run_dir = Path(out) if out is not None else Path("runs") / f"{algo}_{flavour}_{seed}"
    checkpoint = None
    if resume:
        checkpoint = latest_checkpoint(run_dir, needs_buffer=algo == "sac")
        if checkpoint is None:
            raise ValueError(
                f"--resume: {run_dir / 'checkpoints'} holds no valid checkpoint to resume from"
            )
    # The manifest says "unfinished" from here on; a fresh run moves an earlier run's files
    # into previous/ first (its history and best model must not mix with this one's).
    outputs = OutputRun(
        run_dir, "flexarm-train", resume=resume, results=TRAINING_FILES,
        arguments={
            "algo": algo, "flavour": flavour, "seed": seed, "timesteps": total,
            "resume": resume, "ship": ship, "hyperparams": hyperparams, "vector": vector,
        },
        seeds={"algorithm": seed, "training_envs": seed, "evaluation_env": seed + 10_000},
    ).start()  # fmt: skip
    # Written in place, not staged: listed now, so a killed run's files are known as its own.
    outputs.add_files(TRAINING_FILES)
    monitor_dir = run_dir / "monitor"
    monitor_dir.mkdir(exist_ok=True)
    # Each segment (the first run, every resume) logs to Monitor files of its own.
    segment = _segment_index(monitor_dir)

    env_kwargs = dict(run.get("env_kwargs") or {})
    vector = bool(run.get("vector_env", False)) if vector is None else vector
    make = make_vector_training_env if vector else make_vec_env
    env = make(flavour, n_envs, duration, seed, str(monitor_dir / f"seg{segment}_"), env_kwargs)
    # eval_envs > 1 runs the evaluation's episodes side by side (other scenario draws than
    # one env's back to back, so the default stays 1, the shipped runs' evaluation).
    eval_envs = int(run.get("eval_envs", 1))
    eval_seed = seed + 10_000
    eval_env = make(flavour, eval_envs, duration, eval_seed, None, env_kwargs)
    cls = {"sac": SAC, "ppo": PPO}[algo]
    start_steps = 0
    wall_offset = 0.0
    if checkpoint is not None:
        model = cls.load(checkpoint[0], env=env, device="cpu")
        start_steps = int(model.num_timesteps)
        state, buffer = _checkpoint_files(checkpoint[0])
        wall_offset = float(json.loads(state.read_text())["wall_time_s"])
        if algo == "sac":
            model.load_replay_buffer(buffer)
    else:
        arguments = algorithm_arguments(params)
        policy = run.get("policy", "MlpPolicy")
        model = cls(policy, env, seed=seed, device="cpu", verbose=0, **arguments)
    # SB3's default logger makes an empty SB3-<date> folder in the system's temp directory on
    # every learn(); this run records what it logs (evaluations, checkpoints) in run_dir.
    model.set_logger(Logger(folder=None, output_formats=[]))
    checkpoints = ResumableCheckpoint(
        run_dir / "checkpoints",
        save_freq=max(1, int(run.get("checkpoint_freq", 10_000))),
        save_replay_buffer=algo == "sac",
        wall_offset=wall_offset,
        segment=segment,
    )
    evaluation = ResumableEval(
        eval_env,
        eval_freq=max(1, int(run.get("eval_freq", 10_000))),
        n_eval_episodes=int(run.get("eval_episodes", EVAL_EPISODES)),
        log_path=run_dir / "eval",
        best_model_save_path=run_dir,
        segment=segment,
        scenario_seed=eval_seed if run.get("eval_same_scenarios", False) else None,
    )
    model.learn(
        total_timesteps=max(0, total - start_steps),
        callback=[evaluation, checkpoints],
        progress_bar=progress_bar,
        reset_num_timesteps=checkpoint is None,
    )
    wall = checkpoints.wall_time
    atomic_write(run_dir / "final_model.zip", model.save)
    best = run_dir / "best_model.zip"
    record = {
        "algo": algo,
        "flavour": flavour,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "n_updates": int(getattr(model, "_n_updates", 0)),
        "resumed_from": start_steps,
        "segments": segment + 1,
        "wall_time_s": round(wall, 1),
        "vector_env": vector,
        "command": command
        or " ".join(
            [Path(sys.executable).name, "-m", "flexarm_gym.agents.experiments.train", *sys.argv[1:]]
        ),
        "hyperparameters": {**run, **params, "n_timesteps": total},
        "best_mean_eval_reward": float(evaluation.best_mean_reward)
        if np.isfinite(evaluation.best_mean_reward)
        else None,
        "shipped_model": "best_model.zip (evaluation)" if best.is_file() else "final_model.zip",
    }
    _write_json(run_dir / "training.json", record)
    if ship is not None:
        ship_policy(run_dir, ship)
    outputs.add_files(name for name in TRAINING_FILES if (run_dir / name).exists())
    outputs.finish(record=record)
    return record


def ship_policy(
    run_dir: str | Path, name: str, method: str | None = None, policy_dir: str | Path | None = None
) -> Path:
    """Copy a finished run's best model (else final) to ``agents/policies/<name>``.

    The ``config.json`` written beside it carries the run's ``training.json`` record, with
    the git state of the code it was trained with (from the run's ``manifest.json``).

    Args:
        run_dir: The run folder.
        name: The policy's (run's) name.
        method: The method it is a run of (None: its own name).
        policy_dir: Where the policy folder goes (None: ``agents/policies``, the shipped
            ones; another folder for runs to compare with ``flexarm-compare --policy-dirs``).

    Returns:
        The policy folder.
    """
    name = policy_name(name)
    run_dir = Path(run_dir)
    record_path = run_dir / "training.json"
    if not record_path.is_file():
        raise ValueError(f"{run_dir} has no training.json: the run has not finished")
    record = json.loads(record_path.read_text())
    best = run_dir / "best_model.zip"
    target = (POLICY_DIR if policy_dir is None else Path(policy_dir)) / name
    target.mkdir(parents=True, exist_ok=True)
    source = best if best.is_file() else run_dir / "final_model.zip"
    atomic_write(target / "model.zip", lambda f: f.write(source.read_bytes()))
    # The code the run was trained with: the run manifest's git state (commit, dirty flag).
    git = None
    try:
        git = json.loads((run_dir / "manifest.json").read_text()).get("git")
    except (OSError, ValueError):
        pass
    config = {
        "name": name,
        **({} if method is None else {"method": method}),
        "algo": record["algo"],
        "flavour": record["flavour"],
        "inner_steps": DEFAULT_INNER_STEPS,
        "correction_limit": list(DEFAULT_CORRECTION_LIMIT),
        "training": {**record, "git": git},
    }
    _write_json(target / "config.json", config)
    return target


@dataclasses.dataclass(frozen=True)
class TrainingJob:
    """One training run of a sweep, as a picklable description.

    Attributes:
        algo: ``"sac"`` or ``"ppo"``.
        flavour: ``"blind"`` or ``"fault_aware"``.
        seed: The run's seed.
        out: Its run folder.
        timesteps: Total policy steps (None: the YAML's).
        hyperparams: Another YAML file (None: the shipped one).
        vector: Train on the batched vector env (None: the YAML's choice).
        command: The command line recorded in the run's record.
    """

    algo: str
    flavour: str
    seed: int
    out: str
    timesteps: int | None = None
    hyperparams: str | None = None
    vector: bool | None = None
    command: str | None = None

    def key(self) -> str:
        """The job's store key: the run's name and a hash of what it trains."""
        params = None if self.hyperparams is None else Path(self.hyperparams).read_bytes()
        description = json.dumps(
            [self.algo, self.flavour, self.seed, self.out, self.timesteps, self.vector,
             None if params is None else hashlib.sha256(params).hexdigest()]
        )  # fmt: skip
        digest = hashlib.sha256(description.encode()).hexdigest()[:20]
        return f"{self.algo}_{self.flavour}_{self.seed}.{digest}"


def run_training_job(job: TrainingJob) -> dict[str, Any]:
    """Worker entry: train one run of a sweep, resuming it if a killed sweep left checkpoints."""
    resume = latest_checkpoint(Path(job.out), needs_buffer=job.algo == "sac") is not None
    return train(
        job.algo, job.flavour, seed=job.seed, timesteps=job.timesteps, out=job.out,
        resume=resume, hyperparams=job.hyperparams, progress_bar=False, command=job.command,
        vector=job.vector,
    )  # fmt: skip


def _check_sweep(
    algo: str,
    flavour: str,
    seeds: Sequence[int],
    hyperparams: str | Path | None,
    ship: str | None,
) -> list[int]:
    """The sweep's seeds as a list, or ValueError for a bad seed, algo, flavour, file or name."""
    seeds = list(seeds)
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise ValueError(f"seeds must be ints in [0, {MAX_SEED}], got {seed!r}")
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ValueError(f"seeds must be distinct and at least one, got {seeds}")
    load_hyperparams(algo, flavour, hyperparams)  # refuse a bad algo / flavour / file now
    if ship is not None:
        policy_name(f"{ship}_s0")  # refused now, not after the trainings
    return seeds


def train_sweep(
    algo: str,
    flavour: str,
    seeds: Sequence[int],
    out: str | Path,
    workers: int = 1,
    timesteps: int | None = None,
    hyperparams: str | Path | None = None,
    vector: bool | None = None,
    ship: str | None = None,
    progress: bool = False,
    command: str | None = None,
) -> list[dict[str, Any]]:
    """Train one run per seed, through the job runner.

    The runs go to the backend of the enclosing
    :func:`flexarm_gym.agents.experiments.rollout.job_backend` (local processes outside one). Run
    ``s`` trains in ``<out>/<algo>_<flavour>_<s>``; its record is stored in ``<out>/jobs/`` when it
    finishes, so a sweep run again skips the finished runs, and a run that was killed resumes from
    its newest checkpoint.

    Args:
        algo: ``"sac"`` or ``"ppo"``.
        flavour: ``"blind"`` or ``"fault_aware"``.
        seeds: The seeds, distinct ints in [0, :data:`MAX_SEED`].
        out: The sweep's folder.
        workers: Trainings at once (1: in this process).
        timesteps: Total policy steps of each run (None: the YAML's).
        hyperparams: Another YAML file.
        vector: Train on the batched vector env (None: the YAML's choice).
        ship: Ship seed ``s`` as ``agents/policies/<ship>_s<s>``, a run of the method
            ``ship`` (None: ship nothing).
        progress: Show a progress bar over the runs.
        command: The command line recorded in every run's record.

    Returns:
        The runs' training records, in seed order.

    Raises:
        ValueError: If a seed is out of range or repeated, or algo / flavour is unknown.
    """
    seeds = _check_sweep(algo, flavour, seeds, hyperparams, ship)
    out = Path(out)
    jobs = [
        TrainingJob(
            algo,
            flavour,
            seed,
            str(out / f"{algo}_{flavour}_{seed}"),
            timesteps,
            None if hyperparams is None else str(Path(hyperparams).resolve()),
            vector,
            command,
        )  # fmt: skip
        for seed in seeds
    ]
    records = run_jobs(
        run_training_job, jobs, workers, store=out / "jobs", keys=[job.key() for job in jobs],
        progress=progress, desc="trainings",
    )  # fmt: skip
    if ship is not None:
        for job in jobs:
            ship_policy(job.out, f"{ship}_s{job.seed}", method=ship)
    return records


def sweep_main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Command-line entry point of the seed sweep (``flexarm-train-sweep``)."""
    parser = _cli.parser(__doc__, full=True)
    parser.add_argument("--algo", choices=ALGOS, required=True)
    parser.add_argument("--flavour", choices=FLAVOURS, required=True)
    parser.add_argument(
        "--seeds", nargs="+", type=_cli.nonnegative_int, required=True, help="one run per seed"
    )
    parser.add_argument("--timesteps", type=_cli.positive_int, default=None)
    _cli.add_out(parser, "runs/sweep", what="sweep folder")
    _cli.add_jobs(parser, 1)
    _cli.add_backend(parser)
    parser.add_argument("--hyperparams", default=None)
    parser.add_argument(
        "--vector", choices=("yes", "no"), default=None,
        help="train on the batched vector env (default: the YAML's vector_env)",
    )  # fmt: skip
    parser.add_argument(
        "--ship", type=_policy_name_arg, default=None,
        help="ship seed s as agents/policies/NAME_s<s>, a run of the method NAME",
    )  # fmt: skip
    _cli.add_no_progress(parser)
    args = parser.parse_args(argv)
    command = " ".join(["flexarm-train-sweep", *(sys.argv[1:] if argv is None else argv)])
    _check_sweep(args.algo, args.flavour, args.seeds, args.hyperparams, args.ship)  # before --out
    # The sweep folder's own manifest (each run folder has its run's): "finished" only once
    # every seed's run is. A sweep run again continues it, so nothing is moved aside.
    outputs = OutputRun(
        args.out, "flexarm-train-sweep", args, seeds={"training": list(args.seeds)},
        argv=["flexarm-train-sweep", *(sys.argv[1:] if argv is None else argv)], resume=True,
    ).start()  # fmt: skip
    with _cli.backend(args):
        records = train_sweep(
            args.algo, args.flavour, args.seeds, args.out, workers=args.jobs,
            timesteps=args.timesteps, hyperparams=args.hyperparams,
            vector=None if args.vector is None else args.vector == "yes", ship=args.ship,
            progress=not args.no_progress, command=command,
        )  # fmt: skip
    runs = [
        {"seed": seed, "folder": f"{args.algo}_{args.flavour}_{seed}", **{
            key: record.get(key) for key in ("timesteps", "wall_time_s", "best_mean_eval_reward")
        }}
        for seed, record in zip(args.seeds, records, strict=True)
    ]  # fmt: skip
    outputs.finish(record={"algo": args.algo, "flavour": args.flavour, "runs": runs})
    for seed, record in zip(args.seeds, records, strict=True):
        print(
            f"seed {seed}: {record['timesteps']} steps in {record['wall_time_s']} s, best eval "
            f"reward {record['best_mean_eval_reward']}"
        )
    return records


def sweep_cli() -> int:
    """Console-script entry point of the sweep: exit status 0, or one error line and 2."""
    return _cli.run(sweep_main)


def _policy_name_arg(text: str) -> str:
    """:func:`policy_name` as an argparse ``type``."""
    try:
        return policy_name(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Command-line entry point."""
    parser = _cli.parser(__doc__, full=True)
    parser.add_argument("--algo", choices=ALGOS, required=True)
    parser.add_argument("--flavour", choices=FLAVOURS, required=True)
    _cli.add_seed(parser)
    parser.add_argument("--timesteps", type=_cli.positive_int, default=None)
    _cli.add_out(parser, None, what="run folder (default: runs/<algo>_<flavour>_<seed>)")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument(
        "--ship", type=_policy_name_arg, default=None,
        help="copy the best model to agents/policies/NAME",
    )  # fmt: skip
    parser.add_argument("--hyperparams", default=None)
    _cli.add_no_progress(parser)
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
    """Console-script entry point: exit status 0, or one error line and 2 for bad input."""
    return _cli.run(main)


if __name__ == "__main__":
    raise SystemExit(cli())
