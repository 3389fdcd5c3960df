"""How fast PPO trains under named hyperparameter settings, and where the time goes.

    python -m flexarm_gym.scripts.train_benchmark --timesteps 200000 --rounds 4

Each *setting* is a hyperparameter file of :mod:`flexarm_gym.agents.experiments.train` (an entry
``Flexarm-v0-<flavour>``), optionally with keys replaced (``NAME=FILE,key=value,...``). Every
setting gets the env and the model :func:`~flexarm_gym.agents.experiments.train.train` builds
from it (the natively batched vector env behind the SB3 adapter and a VecMonitor, the same
torch thread count, the same seed), and trains for ``timesteps`` policy steps. The settings
take turns: the budget is cut into ``rounds`` slices of whole rollouts, and each round trains
every setting for one slice, so a load that other work puts on the machine falls on all of
them alike and the *relative* figures hold even when the absolute ones do not.

Measured per setting (wall clock, :func:`time.perf_counter`):

* **env stepping**: the VecEnv's ``reset`` and ``step`` (vector env, SB3 adapter, VecMonitor);
* **rollout overhead**: the rest of SB3's rollout collection (policy forward, observation and
  action conversions, the rollout buffer, GAE);
* **gradient updates**: SB3's ``train()`` on each rollout (the epochs of minibatch updates);
* **evaluation**: one evaluation as a training run does it every ``eval_freq`` steps
  (:class:`~flexarm_gym.agents.experiments.train.ResumableEval`'s 3 deterministic episodes on
  ``eval_envs`` envs), timed after each round's training (the mean of the rounds) and
  multiplied by the evaluations of a 1M-step run.

Policy steps/s is the trained steps over the first three; seconds per 1M steps is 1M over
that rate plus the evaluations, *extrapolated* from the measured budget when it is shorter
(the output says so). The process's CPU time (:func:`time.process_time`, every thread of the
process) is measured over the same phases: ``cpu_s`` over the trained steps (rollouts and
updates), ``eval_cpu_s`` per evaluation, and per 1M steps ``train_cpu_s_per_1m`` (the
training alone) and ``cpu_s_per_1m`` (that plus the evaluations of a 1M-step run, as
``s_per_1m`` adds their wall time). On a machine other work loads, CPU time is what the run
would take on a core of its own, the wall time what it took beside that work. Training is
seeded (SB3 on CPU is deterministic for a seed); timings are not, so a benchmark is a
measurement of one machine at one time, never a test.
"""

from __future__ import annotations

import dataclasses
import math
import platform
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from flexarm_gym.agents.experiments import cli as _cli

try:  # the optional dependencies: one line naming the extra when one is missing
    import yaml
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecEnvWrapper
except ModuleNotFoundError as _err:
    _cli.exit_missing_extras("train_benchmark", ("rl",), _err)

from flexarm_gym.agents.experiments.train import (
    EVAL_EPISODES,
    HYPERPARAM_DIR,
    algorithm_arguments,
    make_vector_training_env,
    training_settings,
)

#: Policy steps the seconds-per-run figure is given for.
REFERENCE_STEPS = 1_000_000
#: The settings benchmarked by default: today's shipped PPO file and the large-batch one.
DEFAULT_SETTINGS = (
    f"shipped={HYPERPARAM_DIR / 'ppo.yml'}",
    f"large_batch={HYPERPARAM_DIR / 'ppo_large_batch.yml'}",
)
#: The fields of a setting's result, in the order of the printed table.
RESULT_FIELDS = (
    "setting", "n_envs", "n_steps", "rollout", "batch_size", "n_epochs", "learning_rate",
    "clip_range", "torch_threads", "timesteps", "updates", "env_s", "rollout_overhead_s",
    "gradient_s", "cpu_s", "train_cpu_s_per_1m", "policy_steps_per_s", "eval_s", "eval_cpu_s",
    "evals_per_1m", "s_per_1m", "cpu_s_per_1m", "extrapolated", "speedup",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Setting:
    """A named hyperparameter setting: a file's entry with some keys replaced.

    Attributes:
        name: What the output calls it.
        path: The hyperparameter file.
        overrides: Keys replacing the entry's.
    """

    name: str
    path: Path
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)


def parse_setting(text: str) -> Setting:
    """``NAME=FILE[,key=value,...]`` as a :class:`Setting` (values: numbers, else YAML).

    Raises:
        ValueError: Naming the text, if it has no name or file or a key without a value.
    """
    name, sep, rest = text.partition("=")
    parts = rest.split(",")
    if not sep or not name.strip() or not parts[0].strip():
        raise ValueError(f"a setting is NAME=FILE[,key=value,...], got {text!r}")
    overrides: dict[str, Any] = {}
    for part in parts[1:]:
        key, eq, value = part.partition("=")
        if not eq or not key.strip():
            raise ValueError(f"setting {text!r}: {part!r} is not key=value")
        overrides[key.strip()] = _scalar(value)
    path = Path(parts[0].strip())
    if not path.is_file():
        raise ValueError(f"setting {name!r}: no hyperparameter file {path}")
    return Setting(name.strip(), path, overrides)


def _scalar(text: str) -> Any:
    """An int, a float (``1e-3`` too, which YAML 1.1 reads as a string), else YAML's reading."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return yaml.safe_load(text)


class _TimedVecEnv(VecEnvWrapper):
    """A VecEnv that adds up the wall time of its ``reset`` and ``step`` calls."""

    def __init__(self, venv: Any) -> None:
        super().__init__(venv)
        self.seconds = 0.0

    def reset(self) -> Any:
        start = time.perf_counter()
        obs = self.venv.reset()
        self.seconds += time.perf_counter() - start
        return obs

    def step_async(self, actions: Any) -> None:
        start = time.perf_counter()
        self.venv.step_async(actions)
        self.seconds += time.perf_counter() - start

    def step_wait(self) -> Any:
        start = time.perf_counter()
        result = self.venv.step_wait()
        self.seconds += time.perf_counter() - start
        return result


class _PhaseTimer(BaseCallback):
    """Wall time of SB3's rollout collection and of its updates, from the callback hooks.

    SB3 calls ``on_rollout_start`` and ``on_rollout_end`` around each rollout's collection
    and runs ``train()`` (the updates) between a rollout's end and the next one's start, or
    the end of ``learn()``. The env's time is counted inside rollouts only (``learn()``'s
    first reset is set-up).

    Args:
        env: The timed training env.
    """

    def __init__(self, env: _TimedVecEnv) -> None:
        super().__init__()
        self.timed_env = env
        self.rollout_s = 0.0
        self.gradient_s = 0.0
        self.env_s = 0.0
        self.cpu_s = 0.0
        self._mark: float | None = None
        self._env_mark = 0.0
        self._cpu_mark = 0.0

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        if self._mark is not None:  # the update on the previous rollout just ended
            self.gradient_s += now - self._mark
            self.cpu_s += time.process_time() - self._cpu_mark
        self._mark = now
        self._env_mark = self.timed_env.seconds
        self._cpu_mark = time.process_time()

    def _on_rollout_end(self) -> None:
        now = time.perf_counter()
        self.rollout_s += now - self._mark
        self.env_s += self.timed_env.seconds - self._env_mark
        self._mark = now

    def _on_training_end(self) -> None:
        if self._mark is not None:
            self.gradient_s += time.perf_counter() - self._mark
            self.cpu_s += time.process_time() - self._cpu_mark
        self._mark = None

    def _on_step(self) -> bool:
        return True


@dataclasses.dataclass
class _Trainee:
    """One setting's model, envs and timers during a benchmark."""

    setting: Setting
    run: dict[str, Any]
    params: dict[str, Any]
    model: Any
    env: _TimedVecEnv
    eval_env: Any
    timer: _PhaseTimer
    threads: int


def _build(setting: Setting, flavour: str, seed: int) -> _Trainee:
    """The env and the PPO model train() builds from ``setting`` (no files written)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    run, params = training_settings("ppo", flavour, setting.path, setting.overrides)
    if not run.get("vector_env", False):
        raise ValueError(f"setting {setting.name!r}: the benchmark trains on the vector env "
                         "(vector_env: true)")  # fmt: skip
    threads = int(run.get("torch_threads", 1))
    torch.set_num_threads(threads)
    n_envs = int(run.get("n_envs", 1))
    duration = float(run.get("episode_duration", 30.0))
    env_kwargs = dict(run.get("env_kwargs") or {})
    env = _TimedVecEnv(make_vector_training_env(flavour, n_envs, duration, seed, None, env_kwargs))
    eval_envs = int(run.get("eval_envs", 1))
    eval_env = make_vector_training_env(
        flavour, eval_envs, duration, seed + 10_000, None, env_kwargs
    )
    arguments = algorithm_arguments(params)
    model = PPO(
        run.get("policy", "MlpPolicy"), env, seed=seed, device="cpu", verbose=0, **arguments
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    return _Trainee(setting, run, params, model, env, eval_env, _PhaseTimer(env), threads)


def _rate(value: Any) -> float | str:
    """A learning rate as the results keep it: a float, or a schedule's string as written."""
    return value if isinstance(value, str) else float(value)


def _rate_text(value: float | str) -> str:
    return value if isinstance(value, str) else f"{value:g}"


def run_benchmark(
    settings: Sequence[Setting],
    flavour: str = "compensated_estimate",
    timesteps: int = 100_000,
    rounds: int = 2,
    seed: int = 0,
    evaluate: bool = True,
) -> list[dict[str, Any]]:
    """Train every setting for ``timesteps`` policy steps, interleaved, and time the phases.

    Args:
        settings: The settings; the first is the reference of the speed-ups.
        flavour: The policy flavour (the headline method's by default).
        timesteps: Policy steps per setting (each setting trains whole rollouts, so at least
            one rollout and possibly up to one more than this per round).
        rounds: Turns the settings take (>= 1).
        seed: Seed of the models and the training envs (the evaluation env's is +10000).
        evaluate: Time one evaluation per setting and round (else ``eval_s`` is 0).

    Returns:
        One dict per setting with :data:`RESULT_FIELDS`.

    Raises:
        ValueError: For no settings, repeated names, a bad file or override, or a
            non-positive ``timesteps`` or ``rounds``.
    """
    if not settings:
        raise ValueError("at least one setting is needed")
    names = [s.name for s in settings]
    if len(set(names)) != len(names):
        raise ValueError(f"setting names must be distinct, got {names}")
    for name, value in (("timesteps", timesteps), ("rounds", rounds)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    import torch

    trainees = [_build(s, flavour, seed) for s in settings]
    evaluations: dict[str, list[tuple[float, float]]] = {s.name: [] for s in settings}
    for _ in range(rounds):
        for t in trainees:
            rollout = t.model.n_steps * t.model.n_envs
            remaining = timesteps - t.model.num_timesteps
            if remaining <= 0:
                continue
            rollouts = max(1, math.ceil(min(remaining, math.ceil(timesteps / rounds)) / rollout))
            torch.set_num_threads(t.threads)
            # learn(n) collects whole rollouts until n more steps are done (SB3 adds the
            # model's steps so far when reset_num_timesteps is False).
            t.model.learn(
                rollouts * rollout, callback=t.timer,
                reset_num_timesteps=t.model.num_timesteps == 0,
            )  # fmt: skip
            if evaluate:  # in the round too, so the evaluations share the load alike
                start, cpu_start = time.perf_counter(), time.process_time()
                evaluate_policy(
                    t.model, t.eval_env, deterministic=True, warn=False,
                    n_eval_episodes=int(t.run.get("eval_episodes", EVAL_EPISODES)),
                )  # fmt: skip
                evaluations[t.setting.name].append(
                    (time.perf_counter() - start, time.process_time() - cpu_start)
                )
    results = []
    for t in trainees:
        timed = evaluations[t.setting.name]
        eval_s = sum(w for w, _ in timed) / len(timed) if timed else 0.0
        eval_cpu_s = sum(c for _, c in timed) / len(timed) if timed else 0.0
        results.append(_result(t, eval_s, eval_cpu_s))
        t.env.close()
        t.eval_env.close()
    reference = results[0]["s_per_1m"]
    for r in results:
        r["speedup"] = reference / r["s_per_1m"] if r["s_per_1m"] > 0 else math.nan
    return results


def _result(t: _Trainee, eval_s: float, eval_cpu_s: float) -> dict[str, Any]:
    """A setting's measured figures (the speed-up is filled in by the caller)."""
    steps = int(t.model.num_timesteps)
    env_s = t.timer.env_s
    train_s = t.timer.rollout_s + t.timer.gradient_s
    rate = steps / train_s if train_s > 0 else math.nan
    evals = REFERENCE_STEPS // int(t.run.get("eval_freq", 10_000)) if eval_s else 0
    clip = t.params.get("clip_range", 0.2)
    return {
        "setting": t.setting.name,
        "n_envs": int(t.model.n_envs),
        "n_steps": int(t.model.n_steps),
        "rollout": int(t.model.n_steps * t.model.n_envs),
        "batch_size": int(t.model.batch_size),
        "n_epochs": int(t.model.n_epochs),
        # A number, or a schedule's spelling ("lin_<rate>", train.algorithm_arguments).
        "learning_rate": _rate(t.params.get("learning_rate", 3e-4)),
        "clip_range": float(clip),
        "torch_threads": t.threads,
        "timesteps": steps,
        "updates": int(t.model._n_updates),
        "env_s": env_s,
        "rollout_overhead_s": t.timer.rollout_s - env_s,
        "gradient_s": t.timer.gradient_s,
        "cpu_s": t.timer.cpu_s,
        "train_cpu_s_per_1m": REFERENCE_STEPS * t.timer.cpu_s / steps,
        "policy_steps_per_s": rate,
        "eval_s": eval_s,
        "eval_cpu_s": eval_cpu_s,
        "evals_per_1m": evals,
        "s_per_1m": REFERENCE_STEPS / rate + evals * eval_s,
        "cpu_s_per_1m": REFERENCE_STEPS * t.timer.cpu_s / steps + evals * eval_cpu_s,
        "extrapolated": steps < REFERENCE_STEPS,
        "speedup": math.nan,
    }


def results_markdown(results: Sequence[Mapping[str, Any]], meta: Mapping[str, Any]) -> str:
    """The benchmark's results as a markdown table with a line saying how they were measured.

    Args:
        results: :func:`run_benchmark`'s results.
        meta: ``command``, ``commit``, ``cores``, ``load`` (the 1-minute load average at the
            start, or None) and ``flavour``.

    Returns:
        The markdown text.
    """
    load = meta.get("load")
    load_text = "" if load is None else f", load average {load:.1f} at the start"
    extrapolated = any(r["extrapolated"] for r in results)
    lines = [
        f"*Measured by `{meta['command']}` at commit `{meta['commit']}` on "
        f"{meta['cores']} cores shared with other work{load_text}: absolute times are of a "
        "loaded machine, the speed-up (settings interleaved) is the figure to compare."
        + (
            " Seconds per 1M steps are extrapolated from the measured steps."
            if extrapolated
            else ""
        )
        + "*",  # fmt: skip
        "",
        "| setting | envs x steps (rollout) | minibatch | epochs | lr | clip | torch threads "
        "| steps measured | env stepping | rollout overhead | gradient updates "
        "| policy steps/s | evaluation (s per 1M) | s per 1M steps "
        "| CPU s per 1M steps (training + evaluations) | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        total = r["env_s"] + r["rollout_overhead_s"] + r["gradient_s"]

        def share(seconds: float, total: float = total) -> str:
            return f"{seconds:.1f} s ({100 * seconds / total:.0f} %)" if total > 0 else "-"

        lines.append(
            f"| {r['setting']} | {r['n_envs']} x {r['n_steps']} ({r['rollout']}) "
            f"| {r['batch_size']} | {r['n_epochs']} | {_rate_text(r['learning_rate'])} "
            f"| {r['clip_range']:g} | {r['torch_threads']} | {r['timesteps']} "
            f"| {share(r['env_s'])} | {share(r['rollout_overhead_s'])} "
            f"| {share(r['gradient_s'])} | {r['policy_steps_per_s']:.0f} "
            f"| {r['evals_per_1m'] * r['eval_s']:.1f} ({r['evals_per_1m']} x {r['eval_s']:.2f}) "
            f"| {r['s_per_1m']:.0f} | {r['train_cpu_s_per_1m']:.0f} + "
            f"{r['evals_per_1m'] * r['eval_cpu_s']:.0f} = {r['cpu_s_per_1m']:.0f} "
            f"| {r['speedup']:.1f}x |"
        )
    return "\n".join(lines) + "\n"


def machine_meta(command: str, commit: str | None, flavour: str) -> dict[str, Any]:
    """The ``meta`` of :func:`results_markdown` for this machine, now."""
    import os

    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        load = None
    return {
        "command": command,
        "commit": commit or "unknown",
        "cores": os.cpu_count(),
        "load": load,
        "flavour": flavour,
        "python": platform.python_version(),
    }
