"""Present a natively batched gymnasium ``VectorEnv`` to stable-baselines3 as an SB3 ``VecEnv``.

stable-baselines3 cannot train on a gymnasium ``VectorEnv``: its algorithms expect the SB3
``VecEnv`` API (autoreset inside ``step``, ``dones`` instead of terminated/truncated, and a
list of one info dict per env). :class:`SB3VecEnvAdapter` translates between the two without
touching the sub-environments one by one, so a natively batched env keeps its speed.

Mapping (gymnasium 1.x ``VectorEnv`` with ``AutoresetMode.SAME_STEP`` -> SB3 ``VecEnv``):

========================================  ==================================================
gymnasium ``VectorEnv``                   SB3 ``VecEnv`` (this adapter)
========================================  ==================================================
``single_observation_space``              ``observation_space``
``single_action_space``                   ``action_space``
``num_envs`` / ``render_mode``            ``num_envs`` / ``render_mode``
``reset(seed=..., options=...)``          ``reset()``: seeds from ``seed()``, options from
                                          ``set_options()``, both used once (as DummyVecEnv)
reset ``info`` (dict of arrays)           ``reset_infos`` (list of N dicts)
``step(actions)``                         ``step_async(actions)`` + ``step_wait()``
``obs`` (finished envs: already reset)    ``obs`` (copied, so env buffers may be reused)
``rewards``                               ``rewards`` as float32, shape (N,)
``terminated | truncated``                ``dones`` (bool, shape (N,))
``info["final_obs"][i]``                  ``infos[i]["terminal_observation"]`` (done envs)
``truncated[i] and not terminated[i]``    ``infos[i]["TimeLimit.truncated"]`` (every env)
``info["final_info"]`` (nested, masked)   ``infos[i]`` of a done env: the finished step's info
top-level ``info`` of a non-done env      ``infos[i]``: that step's info
top-level ``info`` of a done env          ``reset_infos[i]``: it is the autoreset's info
========================================  ==================================================

Info dicts follow gymnasium's batching convention: every ``info[key]`` holds one value per
env (an array of leading length N, or a nested dict batched the same way), and the boolean
array ``info["_" + key]``, when present, marks which envs actually carry the key. Env ``i``
gets ``value[i]`` for each key whose mask is True at ``i`` (or that has no mask). A value
that is not a length-N array is treated as shared by all envs and given to each one as is.
1-D numeric arrays are unpacked to Python scalars, rows of larger arrays are copied, so no
info shares memory with the vector env's buffers or with another step's info.

With SAME_STEP autoreset the top-level info of a finished env describes the *new* episode
(gymnasium's ``SyncVectorEnv`` merges the reset info there), and the finished step's info is
in ``final_info``; so the adapter sends the former to ``reset_infos`` and the latter to
``infos``, which is exactly what SB3's ``DummyVecEnv`` returns for the same sub-envs.

``info_keys`` restricts which (top-level) keys are unbatched. Unbatching costs Python work
per key and per env every step; ``info_keys=()`` skips it entirely, and then ``infos`` carry
only the keys SB3 itself needs (``terminal_observation`` and ``TimeLimit.truncated``).
``VecMonitor`` computes episode returns from rewards and dones, so it works with ``()``;
``EvalCallback``'s success rate needs ``info_keys=("is_success",)``. ``only_at_episode_end=True``
unbatches the keys only on the steps where some env finished, into the finished envs' infos
and reset infos (the others get SB3's keys alone): all that a ``VecMonitor``'s
``info_keywords`` read, for a fraction of the per-step work (what training uses).

The vector env has no sub-env objects SB3 could reach, so ``get_attr``, ``set_attr`` and
``env_method`` act on the vector env itself (see their docstrings), ``env_is_wrapped`` is
all False (wrap the vector env, not sub-envs), and ``get_images`` needs a vector env whose
``render()`` returns one frame per env.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from flexarm_gym import validation as V

__all__ = ["SB3VecEnvAdapter"]

# Top-level keys of a SAME_STEP step info that are autoreset bookkeeping, not env info.
_RESERVED_KEYS = frozenset({"final_obs", "_final_obs", "final_info", "_final_info"})


def _per_env(value: Any, n: int) -> list[Any] | None:
    """Split ``value`` into a list of N per-env values, or None if it is not batched.

    Only a numpy array of leading length N counts as batched: a list or tuple of length N
    would be ambiguous with an ordinary sequence-valued attribute.
    """
    if not isinstance(value, np.ndarray) or value.ndim == 0 or value.shape[0] != n:
        return None
    if value.dtype == object:
        return list(value)
    if value.ndim == 1:
        # tolist() is one C call and gives Python scalars, cheaper than N numpy indexings.
        return value.tolist()
    # One copy for the whole batch: the rows must not alias a buffer the env reuses.
    return list(value.copy())


def _scatter(
    info: dict[str, Any],
    targets: list[dict[str, Any] | None],
    keys: Iterable[str] | None = None,
    skip: frozenset[str] = frozenset(),
) -> None:
    """Unbatch a gymnasium vector info dict into per-env dicts, in place.

    Args:
        info: Dict of batched values with optional ``_key`` boolean masks.
        targets: One dict per env to write into, or None for envs to leave out.
        keys: Keys to unbatch (missing ones are ignored); None for every key.
        skip: Keys never to unbatch.
    """
    n = len(targets)
    for key in info if keys is None else keys:
        if key in skip or key not in info:
            continue
        if key.startswith("_") and key[1:] in info:
            continue  # a mask, consumed with its key
        value = info[key]
        mask = info.get("_" + key)
        envs = range(n) if mask is None else np.flatnonzero(mask).tolist()
        if isinstance(value, dict):
            nested: list[dict[str, Any] | None] = [None] * n
            for i in envs:
                target = targets[i]
                if target is not None:
                    target[key] = nested[i] = {}
            _scatter(value, nested)
            continue
        column = _per_env(value, n)
        for i in envs:
            target = targets[i]
            if target is not None:
                # A value that is not batched is shared by all envs (documented).
                target[key] = value if column is None else column[i]


def _copy_obs(obs: Any) -> Any:
    """Copy a (batched or single) observation so it cannot alias an env buffer."""
    if isinstance(obs, dict):
        return {key: _copy_obs(value) for key, value in obs.items()}
    if isinstance(obs, tuple):
        return tuple(_copy_obs(value) for value in obs)
    return np.array(obs, copy=True)


def _take(obs: Any, i: int) -> Any:
    """Observation of env ``i`` from a ``final_obs`` entry, as a fresh copy.

    ``final_obs`` is an object array of per-env observations in gymnasium's own vector envs
    and may be a batched array (or a dict/tuple of batched arrays) in a native one.
    """
    if isinstance(obs, dict):
        return {key: _take(value, i) for key, value in obs.items()}
    if isinstance(obs, tuple):
        return tuple(_take(value, i) for value in obs)
    return _copy_obs(obs[i])


class SB3VecEnvAdapter(VecEnv):
    """Present a natively batched gymnasium VectorEnv (SAME_STEP autoreset) to stable-baselines3.

    See the module docstring for how each part of the gymnasium API maps to SB3's.

    Args:
        vector_env: The vector env. Its ``metadata["autoreset_mode"]`` must be
            ``gymnasium.vector.AutoresetMode.SAME_STEP``, so that a finished env's
            ``obs`` is already the reset one and ``info["final_obs"]`` holds the last one.
        info_keys: Top-level info keys to copy into the per-env ``infos`` and
            ``reset_infos`` (nested dicts under a kept key are kept whole); None for all
            keys; ``()`` for none, the fastest, leaving only SB3's own keys.
        only_at_episode_end: Unbatch ``info_keys`` only for envs that finished on the step
            (their final info and reset info); the other envs' infos hold SB3's keys only.

    Raises:
        TypeError: If ``vector_env`` is not a ``gymnasium.vector.VectorEnv``.
        ValueError: If its autoreset mode is missing or not SAME_STEP, or
            ``only_at_episode_end`` is not a bool.

    Example:
        >>> import gymnasium as gym
        >>> from gymnasium.vector import AutoresetMode, SyncVectorEnv
        >>> venv = SyncVectorEnv(
        ...     [lambda: gym.make("Pendulum-v1")] * 4, autoreset_mode=AutoresetMode.SAME_STEP
        ... )
        >>> env = SB3VecEnvAdapter(venv, info_keys=())
        >>> env.reset().shape
        (4, 3)
    """

    def __init__(
        self,
        vector_env: VectorEnv,
        info_keys: Sequence[str] | None = None,
        only_at_episode_end: bool = False,
    ):
        if not isinstance(vector_env, VectorEnv):
            raise TypeError(
                f"SB3VecEnvAdapter needs a gymnasium.vector.VectorEnv, got {type(vector_env)}; "
                "wrap single envs with stable_baselines3's DummyVecEnv instead"
            )
        mode = vector_env.metadata.get("autoreset_mode")
        try:
            mode = AutoresetMode(mode) if isinstance(mode, str) else mode
        except ValueError:
            pass  # reported below with the raw value
        if mode is not AutoresetMode.SAME_STEP:
            found = "no metadata['autoreset_mode']" if mode is None else f"autoreset_mode={mode}"
            raise ValueError(
                f"SB3VecEnvAdapter needs a vector env with same-step autoreset, but {vector_env} "
                f"has {found}. SB3 expects a finished env to be reset within the same step, "
                "with its last observation in the info: construct the vector env with "
                "autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP (and have it declare "
                "metadata['autoreset_mode'] = AutoresetMode.SAME_STEP)."
            )
        # Set before super().__init__, which queries render_mode through get_attr.
        self.vector_env = vector_env
        self.info_keys: tuple[str, ...] | None = None if info_keys is None else tuple(info_keys)
        self.only_at_episode_end = V.boolean("only_at_episode_end", only_at_episode_end)
        self._actions: np.ndarray | None = None
        super().__init__(
            vector_env.num_envs,
            vector_env.single_observation_space,
            vector_env.single_action_space,
        )
        # As DummyVecEnv: expose the env's metadata (it also tells the autoreset mode).
        self.metadata = dict(vector_env.metadata)

    # ----------------------------------------------------------------- core API

    def _unbatch(self, info: dict[str, Any], targets: list[dict[str, Any] | None]) -> None:
        """Copy the (selected) keys of a vector info dict into per-env dicts."""
        if self.info_keys == ():
            return  # the fast path: no per-key work at all
        _scatter(info, targets, self.info_keys, skip=_RESERVED_KEYS)

    def _reset_arguments(self) -> tuple[int | list[int | None] | None, dict[str, Any] | None]:
        """Turn SB3's per-env seeds and options into gymnasium vector reset arguments."""
        seeds = self._seeds
        seed: int | list[int | None] | None
        if all(s is None for s in seeds):
            seed = None
        elif all(s is not None for s in seeds) and all(
            s == seeds[0] + i for i, s in enumerate(seeds)
        ):
            # seed() produces [s, s+1, ...], which a vector env's reset(seed=s) means by
            # convention; an int is also what a natively batched env most surely accepts.
            seed = seeds[0]
        else:
            seed = list(seeds)

        first = self._options[0]
        try:
            same = all(o == first for o in self._options[1:])
        except ValueError:  # == on array-valued options is ambiguous
            same = False
        if not same:
            raise ValueError(
                "A gymnasium VectorEnv takes one reset options dict for all envs; "
                "pass a single dict to set_options()"
            )
        return seed, (dict(first) if first else None)

    def reset(self) -> VecEnvObs:
        """Reset all envs with the seeds and options set for this reset, as DummyVecEnv.

        Returns:
            The batched observation (a copy).
        """
        seed, options = self._reset_arguments()
        obs, info = self.vector_env.reset(seed=seed, options=options)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._unbatch(info, list(self.reset_infos))
        # Seeds and options are used once, as in DummyVecEnv.
        self._reset_seeds()
        self._reset_options()
        self._actions = None
        return _copy_obs(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Store the batch of actions, shape (N, *action_shape), for step_wait."""
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step the vector env with the stored actions and convert the result to SB3's API.

        Returns:
            ``(obs, rewards, dones, infos)``: the batched observation (reset ones for
            finished envs), float32 rewards (N,), bool dones (N,), and a list of N info
            dicts; a done env's dict holds ``terminal_observation`` and its last step's info.

        Raises:
            RuntimeError: If step_async was not called, or a done env has no ``final_obs``.
        """
        if self._actions is None:
            raise RuntimeError("step_wait() called without a pending step_async()")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, info = self.vector_env.step(actions)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        # Every env gets the flag, as in DummyVecEnv; one list comprehension is cheap.
        infos: list[dict[str, Any]] = [
            {"TimeLimit.truncated": flag} for flag in (truncated & ~terminated).tolist()
        ]
        done_envs = np.flatnonzero(dones).tolist()
        if done_envs:
            if "final_obs" not in info:
                raise RuntimeError(
                    "The vector env finished an episode but its info has no 'final_obs': "
                    "a SAME_STEP vector env must report the last observation there"
                )
            final_obs = info["final_obs"]
            for i in done_envs:
                infos[i]["terminal_observation"] = _take(final_obs, i)
            if self.info_keys != ():
                # A done env's top-level info is the autoreset's; its step info is final_info.
                # Only the finished envs' infos take the keys when only_at_episode_end.
                reset_targets: list[dict[str, Any] | None] = (
                    [None] * self.num_envs if self.only_at_episode_end else list(infos)
                )
                for i in done_envs:
                    self.reset_infos[i] = {}
                    reset_targets[i] = self.reset_infos[i]
                self._unbatch(info, reset_targets)
                final_targets: list[dict[str, Any] | None] = [None] * self.num_envs
                for i in done_envs:
                    final_targets[i] = infos[i]
                _scatter(info.get("final_info", {}), final_targets, self.info_keys)
            else:
                for i in done_envs:
                    self.reset_infos[i] = {}
        elif not self.only_at_episode_end:
            self._unbatch(info, list(infos))
        return (
            _copy_obs(obs),
            np.array(rewards, dtype=np.float32),  # a fresh copy, as DummyVecEnv's
            dones,
            infos,
        )

    def close(self) -> None:
        """Close the vector env."""
        self.vector_env.close()

    # ------------------------------------------------------- attribute access

    def _owner(self, name: str) -> Any:
        """The object that holds ``name``: the vector env, else the env it wraps.

        Gymnasium's VectorWrapper does not forward unknown attributes, so an attribute of a
        wrapped native env would otherwise be out of reach.
        """
        if hasattr(self.vector_env, name):
            return self.vector_env
        unwrapped = self.vector_env.unwrapped
        if unwrapped is not self.vector_env and hasattr(unwrapped, name):
            return unwrapped
        raise AttributeError(f"{self.vector_env} has no attribute {name!r}")

    def _split(self, value: Any, indices: VecEnvIndices) -> list[Any]:
        """Per-env list of ``value`` for ``indices``: split if batched, else repeated."""
        column = _per_env(value, self.num_envs)
        envs = self._get_indices(indices)
        if column is None:
            return [value for _ in envs]
        return [column[i] for i in envs]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Return an attribute of the vector env, once per requested env.

        A numpy array of leading length N is taken as per-env values and split (env ``i``
        gets ``value[i]``); any other value is the same object for every env.

        Raises:
            AttributeError: If neither the vector env nor the env it wraps has it.
        """
        return self._split(getattr(self._owner(attr_name), attr_name), indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the vector env.

        If the current value is a numpy array of leading length N, only the rows of
        ``indices`` are set to ``value`` (in a copy that is then assigned, so property
        setters run); otherwise the attribute is replaced, which needs ``indices`` to
        cover all envs, since it is one attribute shared by all of them.

        Raises:
            ValueError: If a shared attribute is set for only some envs.
        """
        try:
            owner = self._owner(attr_name)
        except AttributeError:
            owner = self.vector_env
        current = getattr(owner, attr_name, None)
        envs = self._get_indices(indices)
        if _per_env(current, self.num_envs) is not None:
            updated = np.array(current, copy=True)
            updated[list(envs)] = value
            setattr(owner, attr_name, updated)
            return
        if sorted(set(envs)) != list(range(self.num_envs)):
            raise ValueError(
                f"{attr_name!r} is one attribute of the whole vector env (not a length-"
                f"{self.num_envs} array), so it cannot be set for some envs only"
            )
        setattr(owner, attr_name, value)

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        """Call a method of the vector env once, and return its result per requested env.

        The method acts on the whole batch whatever ``indices`` is; ``indices`` only
        selects which per-env results are returned (split as in :meth:`get_attr`).
        """
        method = getattr(self._owner(method_name), method_name)
        return self._split(method(*method_args, **method_kwargs), indices)

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        """Always False: a natively batched env has no per-env gymnasium wrappers."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One RGB frame per env, from a vector env whose ``render()`` returns a batch.

        Raises:
            NotImplementedError: If ``render()`` returns anything but N frames.
        """
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but this method assumes it is "
                "`rgb_array` to obtain images.",
                stacklevel=2,
            )
            return [None for _ in range(self.num_envs)]
        frames = self.vector_env.render()
        if isinstance(frames, (list, tuple)) and len(frames) == self.num_envs:
            return list(frames)
        if isinstance(frames, np.ndarray) and frames.ndim == 4 and len(frames) == self.num_envs:
            return list(frames)
        raise NotImplementedError(
            "get_images needs the vector env's render() to return one frame per env, got "
            f"{type(frames).__name__}"
        )
