"""The one closed-loop episode runner and the one job runner of the project.

:func:`run_episode` runs a policy (anything with an SB3-style ``predict``: the PD, a learned
model) on an env until the episode ends, and collects what its recorders saw. Recorders are
gymnasium wrappers in the env's chain, so each sits where it must see the steps: directly
above the monitor it records every control period even below a two-rate
:class:`flexarm_gym.agents.PDResidualAction`. :class:`TraceRecorder` keeps info entries step by
step; the comparison's metrics
(:class:`flexarm_gym.agents.experiments.evaluation.ComparisonMetrics`) are another.
:func:`run_vector_episodes` is the same for the N envs of a vector env side by side (one episode
each, the policy on the batched observations), recording info entries into (N, steps, ...) arrays;
its ``on_end`` reads what the vector env kept of an episode when it ends (the comparison's metrics,
batched).

:func:`run_jobs` runs one function over a list of jobs, in this process or in a pool of
worker processes, and returns the results in job order. A job is a picklable description
(a dataclass or a tuple of plain values and scenarios), never a live env, so any backend that
ships jobs to workers can run it. Two backends (:data:`BACKENDS`): ``"process"``, a local
process pool (the default), and ``"ray"``, tasks of a Ray cluster (the ``ray`` extra), local or
joined by address. :func:`job_backend` chooses the backend of every :func:`run_jobs` call made
inside it (so a script sets it once from ``--ray`` / ``--address``, and Ray starts once); a
``store`` folder keeps each finished job's result in its own file, written atomically, so a
killed sweep run again skips the jobs that finished.

The comparison (:mod:`flexarm_gym.agents.experiments.evaluation`: its chunks through
:func:`run_vector_episodes`, its time-series episodes through :func:`run_episode`) and the
case studies (:mod:`flexarm_gym.agents.experiments.case_studies`) run through :func:`run_jobs`,
the calibration's episodes (:mod:`flexarm_gym.agents.experiments.calibration_study`) through
:func:`run_vector_episodes` and :func:`run_jobs`, and the FDI benchmark's episodes and rows
(:mod:`flexarm_gym.agents.experiments.fdi_benchmark`) through :func:`run_jobs`.
"""

from __future__ import annotations

import contextlib
import ctypes
import numbers
import os
import pickle
import re
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import gymnasium as gym
import numpy as np

from flexarm_gym.agents.experiments.outputs import atomic_write

#: prctl option: the signal the kernel sends this process when its parent dies (Linux).
_PR_SET_PDEATHSIG = 1

__all__ = [
    "BACKENDS",
    "Episode",
    "Policy",
    "Recorder",
    "TraceRecorder",
    "VectorEpisodes",
    "job_backend",
    "job_result_path",
    "run_episode",
    "run_jobs",
    "run_vector_episodes",
]

#: The job runner's backends.
BACKENDS = ("process", "ray")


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
            its episode has ended (labels: an object array, None once ended; a dict entry
            ``"key.entry"`` per entry).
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
    on_end: Callable[[int], None] | None = None,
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
        keys: Info keys to record, entries with the env axis first: numeric ones, label
            arrays (object or str dtype: recorded as an object array, None once ended) or a
            dict of such arrays (``fault_estimate``: each entry recorded as
            ``"key.entry"``).
        seed: Seed of the reset (an int, or one per env).
        options: Options of the reset.
        max_steps: Stop after this many steps (None: when every episode has ended).
        deterministic: Passed to ``predict``.
        on_end: Called with env i right after the step that ended its episode, before any
            other step (so a NEXT_STEP vector env has not reset it yet: what it kept of the
            episode, e.g. ``envs.metrics.result(i)``, can be read there).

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
    rows: dict[str, list[np.ndarray]] = {}
    k = 0
    while running.any() and (max_steps is None or k < max_steps):
        actions, _ = policy.predict(obs, deterministic=deterministic)
        obs, _, term, trunc, info = envs.step(actions)
        k += 1
        missing = [key for key in keys if key not in info]
        if missing:
            raise ValueError(f"run_vector_episodes: the info has no {missing}")
        for key in keys:
            entry = info[key]
            entries = entry.items() if isinstance(entry, dict) else ((None, entry),)
            for sub, item in entries:
                name = key if sub is None else f"{key}.{sub}"
                value = np.asarray(item)
                mask = running.reshape((n,) + (1,) * (value.ndim - 1))
                if value.dtype.kind in "OUS":
                    rows.setdefault(name, []).append(np.where(mask, value.astype(object), None))
                else:
                    rows.setdefault(name, []).append(np.where(mask, value.astype(float), np.nan))
        steps[running] += 1
        terminated |= running & term
        truncated |= running & trunc & ~term
        ended = running & (term | trunc)
        running &= ~ended
        if on_end is not None:
            for i in np.flatnonzero(ended):
                on_end(int(i))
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


#: The backend run_jobs uses when none is given: set by :func:`job_backend`.
_current_backend: dict[str, Any] = {"backend": "process", "address": None}

#: A job key: also a file name in a store folder.
_KEY = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.=+-]{0,199}")


def _check_backend(backend: Any) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return str(backend)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as err:  # pragma: no cover - depends on the installed extras
        raise ImportError("the ray backend needs Ray: pip install 'flexarm-gym[ray]'") from err
    return ray


def _start_ray(address: str | None, num_cpus: int | None) -> bool:
    """Connect to Ray (a cluster at ``address``, else a new local one); True if started here."""
    ray = _import_ray()
    if ray.is_initialized():
        return False
    if address is not None:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    return True


@contextlib.contextmanager
def job_backend(
    backend: str = "process", address: str | None = None, num_cpus: int | None = None
) -> Iterator[None]:
    """Run every :func:`run_jobs` call inside the block on ``backend``.

    For ``"ray"``, Ray is started once on entering (unless this process is already connected):
    a local Ray with ``num_cpus`` CPUs (None: all of the machine's), or the running cluster
    whose head is at ``address`` (``"HOST:PORT"``, as ``ray start --head`` prints it, or
    ``"auto"``); it is shut down on leaving if it was started here, so no Ray process stays
    behind.

    Args:
        backend: ``"process"`` or ``"ray"``.
        address: The Ray cluster to join (``"ray"`` only; None: start a local Ray).
        num_cpus: CPUs of a local Ray.

    Raises:
        ValueError: If the backend is unknown, an address is given for ``"process"``, or
            ``num_cpus`` is not None or a positive int.
    """
    backend = _check_backend(backend)
    if address is not None and backend != "ray":
        raise ValueError(f"an address ({address!r}) needs the ray backend, got {backend!r}")
    if num_cpus is not None and (
        isinstance(num_cpus, bool) or not isinstance(num_cpus, numbers.Integral) or num_cpus < 1
    ):
        raise ValueError(f"num_cpus must be None or a positive int, got {num_cpus!r}")
    started = _start_ray(address, num_cpus) if backend == "ray" else False
    previous = dict(_current_backend)
    _current_backend.update(backend=backend, address=address)
    try:
        yield
    finally:
        _current_backend.clear()
        _current_backend.update(previous)
        if started:
            _import_ray().shutdown()


def job_result_path(store: str | Path, key: str) -> Path:
    """Where :func:`run_jobs` keeps the result of the job ``key`` in the folder ``store``.

    A file there is a finished result (it is written to another name and renamed): a
    program can see which jobs a resumed run will not run again, or delete one to rerun it.

    Raises:
        ValueError: If ``key`` is not file-name safe (letters, digits, ``_.=+-``).
    """
    return Path(store) / f"{_check_keys([key], 1)[0]}.pkl"


class _JobStore:
    """One file per finished job, ``<folder>/<key>.pkl``, written atomically."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        return job_result_path(self.folder, key)

    def load(self, key: str) -> tuple[bool, Any]:
        path = self.path(key)
        if not path.is_file():
            return False, None
        with open(path, "rb") as f:
            return True, pickle.load(f)

    def save(self, key: str, result: Any) -> None:
        # Through a temporary name no key can have (keys start with a letter or a digit),
        # renamed onto the result: a kill leaves no file that looks finished.
        atomic_write(self.path(key), lambda f: pickle.dump(result, f, pickle.HIGHEST_PROTOCOL))


#: Initializers already run in this process (a Ray worker runs many tasks).
_initialized: set[str] = set()


def _run_initialized(
    function: Callable[[Any], Any],
    initializer: Callable[..., None] | None,
    initargs: tuple[Any, ...],
    job: Any,
) -> Any:
    """A Ray task: the initializer once per worker process, then ``function(job)``."""
    if initializer is not None:
        tag = f"{initializer.__module__}.{initializer.__qualname__}{initargs!r}"
        if tag not in _initialized:
            initializer(*initargs)
            _initialized.add(tag)
    return function(job)


def run_jobs(
    function: Callable[[Any], Any],
    jobs: Iterable[Any],
    workers: int = 1,
    *,
    initializer: Callable[..., None] | None = None,
    initargs: tuple[Any, ...] = (),
    progress: bool = False,
    desc: str = "jobs",
    backend: str | None = None,
    store: str | Path | None = None,
    keys: Sequence[str] | None = None,
) -> list[Any]:
    """Run ``function(job)`` for every job and return the results in job order.

    On the ``"process"`` backend, with ``workers == 1`` (or a single job) everything runs in
    this process, the ``initializer`` included; otherwise in a pool of
    ``min(workers, len(jobs))`` worker processes, each run through ``initializer(*initargs)``
    first. On ``"ray"``, every job is a Ray task of one CPU, at most ``workers`` in flight,
    and each Ray worker process runs the initializer before its first job. ``function`` must
    then be a module-level function and the jobs and results picklable. The results do not
    depend on the backend or the number of workers as long as ``function`` depends only on
    its job (the initializer is where a worker pins its thread count).

    With ``store``, each job's result is kept in ``<store>/<key>.pkl`` as soon as it finishes
    (written to a temporary name and renamed, so a file there is a finished result); a job
    whose file exists is not run again, its stored result is returned. When a job raises,
    the jobs not started yet are cancelled, those running finish (and are stored), and the
    first error is raised.

    Args:
        function: Runs one job.
        jobs: The job descriptions.
        workers: Worker processes (1: in this process, on the process backend), or Ray tasks
            in flight.
        initializer: Called once per worker (e.g. to set torch's thread count).
        initargs: Its arguments.
        progress: Show a tqdm progress bar (needs tqdm, of the ``rl`` extra).
        desc: The bar's label.
        backend: ``"process"`` or ``"ray"`` (see :data:`BACKENDS`); None: that of the
            enclosing :func:`job_backend` (``"process"`` outside one). Ray is started for the
            call, and shut down after it, if this process is not connected to it yet.
        store: Folder of the per-job results (None: keep nothing).
        keys: One unique key per job (letters, digits, ``_.=+-``), its file name in the
            store; required with ``store``. A key must change when the job does.

    Returns:
        ``[function(job) for job in jobs]``, however they were run.

    Raises:
        ValueError: If ``workers`` is not a positive int, ``backend`` is unknown, or the keys
            are missing, not unique, of the wrong count or not file-name safe.
        TypeError: If ``function`` is not callable.
    """
    if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise ValueError(f"workers must be a positive int, got {workers!r}")
    backend = _current_backend["backend"] if backend is None else _check_backend(backend)
    if not callable(function):
        raise TypeError(f"function must be callable, got {type(function).__name__}")
    jobs = list(jobs)
    results: list[Any] = [None] * len(jobs)
    todo = list(range(len(jobs)))
    saved: _JobStore | None = None
    if store is not None or keys is not None:
        keys = _check_keys(keys, len(jobs))
        if store is None:
            raise ValueError("keys are given but no store folder")
        saved = _JobStore(store)
        todo = []
        for i, key in enumerate(keys):
            found, result = saved.load(key)
            if found:
                results[i] = result
            else:
                todo.append(i)

    def finish(i: int, result: Any) -> None:
        results[i] = result
        if saved is not None:
            saved.save(keys[i], result)
        if bar is not None:
            bar.update()

    bar = _progress_bar(len(jobs), desc, len(jobs) - len(todo)) if progress else None
    try:
        if backend == "ray":
            _run_on_ray(function, jobs, todo, workers, initializer, initargs, finish)
        elif workers == 1 or len(todo) <= 1:
            if initializer is not None:
                initializer(*initargs)
            for i in todo:
                finish(i, function(jobs[i]))
        else:
            pool = ProcessPoolExecutor(
                max_workers=min(int(workers), len(todo)),
                initializer=_worker_start, initargs=(os.getpid(), initializer, initargs),
            )  # fmt: skip
            try:
                futures = {pool.submit(function, jobs[i]): i for i in todo}
                failure: BaseException | None = None
                for future in as_completed(futures):
                    try:
                        result = future.result()
                    except BaseException as err:  # re-raised below
                        if failure is None:  # cancel the jobs not started, keep the others'
                            failure = err
                            for other in futures:
                                other.cancel()
                        continue
                    finish(futures[future], result)
                if failure is not None:
                    raise failure
            except BaseException:  # an error, Ctrl-C or SIGTERM: no worker outlives the call
                _stop_pool(pool)
                raise
            pool.shutdown()
    finally:
        if bar is not None:
            bar.close()
    return results


def _worker_start(
    parent: int, initializer: Callable[..., None] | None, initargs: tuple[Any, ...]
) -> None:
    """A pool worker's start: die with the parent, leave Ctrl-C to it, then ``initializer``.

    On Linux the kernel sends the worker SIGKILL when its parent dies, however it dies (a
    ``kill -9`` included), so no worker is left running a killed program's jobs. Ctrl-C at a
    terminal reaches the whole process group; the parent handles it (and stops the pool),
    so the workers ignore SIGINT rather than each printing a traceback.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the death signal was armed
        os._exit(1)
    if initializer is not None:
        initializer(*initargs)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Kill a pool's workers now (the jobs running are abandoned) and release the pool."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        try:
            process.kill()
        except (OSError, ValueError):
            pass
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        try:
            process.join(timeout=5)
        except (OSError, ValueError, AssertionError):
            pass


def _check_keys(keys: Sequence[str] | None, n: int) -> list[str]:
    if keys is None:
        raise ValueError("a store needs keys, one per job")
    keys = list(keys)
    if len(keys) != n:
        raise ValueError(f"keys must be one per job: {len(keys)} keys for {n} jobs")
    bad = [k for k in keys if not isinstance(k, str) or not _KEY.fullmatch(k)]
    if bad:
        raise ValueError(f"keys must be file-name safe (letters, digits, _.=+-), got {bad[:3]}")
    if len(set(keys)) != n:
        twice = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"keys must be unique, got {twice[:3]} more than once")
    return keys


def _run_on_ray(
    function: Callable[[Any], Any],
    jobs: list[Any],
    todo: list[int],
    workers: int,
    initializer: Callable[..., None] | None,
    initargs: tuple[Any, ...],
    finish: Callable[[int, Any], None],
) -> None:
    """Run the jobs ``todo`` as Ray tasks, at most ``workers`` in flight."""
    if not todo:
        return
    started = _start_ray(None, workers)
    ray = _import_ray()
    running: dict[Any, int] = {}
    try:
        task = ray.remote(num_cpus=1)(_run_initialized)
        waiting = list(todo)
        failure: BaseException | None = None
        while waiting or running:
            while waiting and len(running) < workers:
                i = waiting.pop(0)
                running[task.remote(function, initializer, initargs, jobs[i])] = i
            done, _ = ray.wait(list(running), num_returns=1)
            for ref in done:
                i = running.pop(ref)
                try:
                    result = ray.get(ref)
                except BaseException as err:  # re-raised below
                    if failure is None:  # start no other job, keep those running
                        failure, waiting = err, []
                    continue
                finish(i, result)
        if failure is not None:
            raise failure
    finally:
        for ref in running:  # the driver was interrupted: stop the tasks
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _progress_bar(total: int, desc: str, initial: int = 0) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="job", initial=initial)
