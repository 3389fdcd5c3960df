"""The one closed-loop episode runner and the one job runner of the project.

:func:`run_episode` runs a policy (anything with an SB3-style ``predict``: the PD, a learned
model) on an env until the episode ends, and collects what its recorders saw. Recorders are
gymnasium wrappers in the env's chain, so each sits where it must see the steps: directly
above the monitor it records every control period even below a two-rate
:class:`flexarm_gym.agents.PDResidualAction`. :class:`TraceRecorder` keeps info entries step by
step; the comparison's metrics (:class:`flexarm_gym.agents.evaluation.ComparisonMetrics`) are
another. :func:`run_vector_episodes` is the same for the N envs of a vector env side by side
(one episode each, the policy on the batched observations), recording info entries into
(N, steps, ...) arrays.

:func:`run_jobs` runs one function over a list of jobs, in this process or in a pool of
worker processes, and returns the results in job order. A job is a picklable description
(a dataclass or a tuple of plain values and scenarios), never a live env, so any backend that
ships jobs to workers can run it; ``backend`` names the one used (``"process"`` today).

The comparison (:mod:`flexarm_gym.agents.evaluation`) and the case studies
(:mod:`flexarm_gym.agents.case_studies`) run through :func:`run_episode` and :func:`run_jobs`,
the calibration's episodes (:mod:`flexarm_gym.agents.calibration`) through
:func:`run_vector_episodes` and :func:`run_jobs`.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np

__all__ = [
    "BACKENDS",
    "Episode",
    "Policy",
    "Recorder",
    "TraceRecorder",
    "VectorEpisodes",
    "run_episode",
    "run_jobs",
    "run_vector_episodes",
]

#: The job runner's backends.
BACKENDS = ("process",)


class Policy(Protocol):
    """What :func:`run_episode` drives: an SB3-style ``predict``."""

    def predict(self, observation: Any, *args: Any, **kwargs: Any) -> tuple[Any, Any]:
        """The action for an observation, and the policy's state."""
        ...


class Recorder(Protocol):
    """What :func:`run_episode` collects: a wrapper of the env's chain with a ``result()``."""

    def result(self) -> Any:
        """What the recorder saw since the last reset."""
        ...


class Episode(NamedTuple):
    """What :func:`run_episode` returns.

    Attributes:
        steps: Steps of the outer env (policy steps).
        terminated: Whether the episode terminated.
        truncated: Whether it was truncated (by the env, not by ``max_steps``).
        info: The last info of the outer env (the reset's if no step ran).
        records: ``recorder.result()`` of each recorder, in the order given.
    """

    steps: int
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    records: tuple[Any, ...]


def _chain(env: gym.Env) -> list[gym.Env]:
    """The env and every env it wraps, outermost first."""
    out = [env]
    while isinstance(out[-1], gym.Wrapper):
        out.append(out[-1].env)
    return out


def run_episode(
    env: gym.Env,
    policy: Policy,
    recorders: Sequence[Recorder] = (),
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    deterministic: bool = True,
) -> Episode:
    """Run one closed-loop episode: reset, then ``policy.predict`` and step until it ends.

    The env is not closed (it can run further episodes).

    Args:
        env: The env, with the recorders somewhere in its wrapper chain.
        policy: Anything with ``predict(obs, deterministic=...) -> (action, state)``.
        recorders: Wrappers of ``env``'s chain with a ``result()``; collected at the end.
        seed: Seed of the reset.
        options: Options of the reset (e.g. ``{"scenario": ...}``).
        max_steps: Stop after this many steps even if the episode goes on (None: no limit).
        deterministic: Passed to ``predict``.

    Returns:
        The episode (steps, termination, last info, the recorders' results).

    Raises:
        TypeError: If ``policy`` has no ``predict``.
        ValueError: If a recorder is not in ``env``'s chain or ``max_steps`` is not a
            positive int.
    """
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy must have a predict method, got {type(policy).__name__}")
    recorders = tuple(recorders)
    chain = _chain(env)
    for recorder in recorders:
        if not any(recorder is e for e in chain):
            raise ValueError(f"recorder {recorder!r} is not in the env's wrapper chain")
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, numbers.Integral) or max_steps < 1
    ):
        raise ValueError(f"max_steps must be None or a positive int, got {max_steps!r}")
    obs, info = env.reset(seed=seed, options=options)
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated) and (max_steps is None or steps < max_steps):
        action, _ = policy.predict(obs, deterministic=deterministic)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
    records = tuple(recorder.result() for recorder in recorders)
    return Episode(steps, bool(terminated), bool(truncated), info, records)


class VectorEpisodes(NamedTuple):
    """What :func:`run_vector_episodes` returns.

    Attributes:
        steps: (N,) steps of each env's episode (up to ``max_steps``).
        terminated: (N,) whether each episode terminated.
        truncated: (N,) whether it was truncated (by the env, not by ``max_steps``).
        records: Per recorded info key, a float array (N, T, ...) with T the steps run (the
            longest episode's): row i, column k is env i's entry after its step k, NaN once
            its episode has ended.
    """

    steps: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    records: dict[str, np.ndarray]


def run_vector_episodes(
    envs: gym.vector.VectorEnv,
    policy: Policy,
    keys: Sequence[str] = (),
    seed: int | list[int | None] | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    deterministic: bool = True,
) -> VectorEpisodes:
    """Run one episode in each env of a vector env, side by side, recording info entries.

    The batched counterpart of :func:`run_episode` with a :class:`TraceRecorder`: reset (a
    seed list seeds each env), then ``policy.predict`` on the batched observations and step
    until every env's episode has ended (or ``max_steps``). An env whose episode ended is
    reset by the vector env's autoreset and stepped on with the others, but nothing of it is
    recorded from then on. The env is not closed.

    Args:
        envs: The vector env (gymnasium's API, dict-of-arrays infos).
        policy: Anything with ``predict(obs, deterministic=...) -> (actions, state)`` that
            takes a batch of observations.
        keys: Info keys to record, numeric entries with the env axis first.
        seed: Seed of the reset (an int, or one per env).
        options: Options of the reset.
        max_steps: Stop after this many steps (None: when every episode has ended).
        deterministic: Passed to ``predict``.

    Returns:
        The episodes (steps, terminations, the recorded entries).

    Raises:
        TypeError: If ``policy`` has no ``predict``.
        ValueError: If ``max_steps`` is not None or a positive int, or a key is missing.
    """
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"policy must have a predict method, got {type(policy).__name__}")
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, numbers.Integral) or max_steps < 1
    ):
        raise ValueError(f"max_steps must be None or a positive int, got {max_steps!r}")
    n = envs.num_envs
    obs, info = envs.reset(seed=seed, options=options)
    running = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    terminated = np.zeros(n, dtype=bool)
    truncated = np.zeros(n, dtype=bool)
    rows: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    k = 0
    while running.any() and (max_steps is None or k < max_steps):
        actions, _ = policy.predict(obs, deterministic=deterministic)
        obs, _, term, trunc, info = envs.step(actions)
        k += 1
        missing = [key for key in keys if key not in info]
        if missing:
            raise ValueError(f"run_vector_episodes: the info has no {missing}")
        for key in keys:
            value = np.asarray(info[key], dtype=float)
            mask = running.reshape((n,) + (1,) * (value.ndim - 1))
            rows[key].append(np.where(mask, value, np.nan))
        steps[running] += 1
        terminated |= running & term
        truncated |= running & trunc & ~term
        running &= ~(term | trunc)
    records = {key: np.stack(values, axis=1) for key, values in rows.items() if values}
    return VectorEpisodes(steps, terminated, truncated, records)


def _snapshot(value: Any) -> Any:
    """A copy of an array (an env may reuse its buffers); other values as they are."""
    return np.array(value) if isinstance(value, np.ndarray) else value


class TraceRecorder(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Record info entries at the reset and every step of the env it wraps.

    ``result()`` gives, per key, the values since the last reset stacked into an array
    (one row per step, the reset's first if ``include_reset``); values that are not numbers
    (a dict, None) give an object array.

    Args:
        env: The env whose info carries the keys.
        keys: The info keys to record.
        include_reset: Also record the reset's info (row 0).

    Raises:
        ValueError: If ``keys`` is empty or not a sequence of strings.
    """

    def __init__(self, env: gym.Env, keys: Sequence[str], include_reset: bool = True) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, keys=keys, include_reset=include_reset)
        gym.Wrapper.__init__(self, env)
        if isinstance(keys, str) or not all(isinstance(k, str) for k in keys) or not keys:
            raise ValueError(f"keys must be a non-empty sequence of info keys, got {keys!r}")
        self.keys = tuple(keys)
        self.include_reset = bool(include_reset)
        self._rows: dict[str, list[Any]] = {key: [] for key in self.keys}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env and start a new trace."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._rows = {key: [] for key in self.keys}
        if self.include_reset:
            self._record(info)
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env and record its info."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._record(info)
        return obs, reward, terminated, truncated, info

    def _record(self, info: dict[str, Any]) -> None:
        missing = [key for key in self.keys if key not in info]
        if missing:
            raise KeyError(f"TraceRecorder: the info has no {missing} (has {sorted(info)})")
        for key in self.keys:
            self._rows[key].append(_snapshot(info[key]))

    def result(self) -> dict[str, np.ndarray]:
        """The trace since the last reset: key -> array with one row per recorded step."""
        return {key: _stack(values) for key, values in self._rows.items()}


def _stack(values: list[Any]) -> np.ndarray:
    if any(v is None or isinstance(v, dict) for v in values):
        out = np.empty(len(values), dtype=object)
        out[:] = values
        return out
    return np.asarray(values)


def run_jobs(
    function: Callable[[Any], Any],
    jobs: Iterable[Any],
    workers: int = 1,
    *,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
    progress: bool = False,
    desc: str = "jobs",
    backend: str = "process",
) -> list[Any]:
    """Run ``function(job)`` for every job and return the results in job order.

    With ``workers == 1`` (or a single job) everything runs in this process, the
    ``initializer`` included; otherwise in a pool of ``min(workers, len(jobs))`` worker
    processes, each run through ``initializer(*initargs)`` first. ``function`` must then be
    a module-level function and the jobs and results picklable.

    Args:
        function: Runs one job.
        jobs: The job descriptions.
        workers: Worker processes (1: in this process).
        initializer: Called once per worker (e.g. to set torch's thread count).
        initargs: Its arguments.
        progress: Show a tqdm progress bar (needs tqdm, of the ``rl`` extra).
        desc: The bar's label.
        backend: ``"process"`` (a local process pool); see :data:`BACKENDS`.

    Returns:
        ``[function(job) for job in jobs]``, however they were run.

    Raises:
        ValueError: If ``workers`` is not a positive int or ``backend`` is unknown.
        TypeError: If ``function`` is not callable.
    """
    if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not callable(function):
        raise TypeError(f"function must be callable, got {type(function).__name__}")
    jobs = list(jobs)
    bar = _progress_bar(len(jobs), desc) if progress else None
    results: list[Any] = [None] * len(jobs)
    try:
        if workers == 1 or len(jobs) <= 1:
            if initializer is not None:
                initializer(*initargs)
            for i, job in enumerate(jobs):
                results[i] = function(job)
                if bar is not None:
                    bar.update()
        else:
            with ProcessPoolExecutor(
                max_workers=min(int(workers), len(jobs)), initializer=initializer, initargs=initargs
            ) as pool:
                futures = {pool.submit(function, job): i for i, job in enumerate(jobs)}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    if bar is not None:
                        bar.update()
    finally:
        if bar is not None:
            bar.close()
    return results


def _progress_bar(total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="job")
