"""The tracking task, batched over N envs: measurements, observation, reward.

Shared by :class:`flexarm_gym.envs.flexarm_env.FlexarmEnv` (as a batch of one) and
:class:`flexarm_gym.envs.vector_env.FlexarmVectorEnv`, so the two compute the same numbers.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba as nb
import numpy as np
from numba.extending import register_jitable

from flexarm_gym.dynamics import kernels
from flexarm_gym.dynamics.model import FlexarmModel

#: Observations are clipped to [-OBSERVATION_BOUND, OBSERVATION_BOUND] (finite bounds, as the
#: checkers ask); inside the state bounds of the env no entry comes near it.
OBSERVATION_BOUND = 1.0e3

OBSERVATION_MODES = ("full_state", "outputs")


def output_matrix(model: FlexarmModel) -> np.ndarray:
    """C (5, 2(2+n)) with [theta_c, theta_c_rate, y_tip] = C [q, qd] (eqs. (7), (8))."""
    nq = model.nq
    C = np.zeros((5, 2 * nq))
    phi0p = np.array(model.phi0p)
    for block in (0, 1):  # angles from q, rates from qd: the map (7) is linear
        C[2 * block, nq * block] = 1.0
        C[2 * block + 1, nq * block + 1] = 1.0
        C[2 * block + 1, nq * block + 2 : nq * block + nq] = phi0p
    C[4, 2:nq] = np.array(model.phil) / model.l2 - phi0p
    return C


def measure(
    C: np.ndarray,
    Q: np.ndarray,
    V: np.ndarray,
    noise_std: np.ndarray | None,
    rngs: list[np.random.Generator],
) -> np.ndarray:
    """Sensor readings (N, 5): theta_c, its rate, y_tip; white noise from each env's rng."""
    nq = Q.shape[1]
    with np.errstate(all="ignore"):
        m = Q @ C[:, :nq].T + V @ C[:, nq:].T
    if noise_std is not None:
        # One draw of 5 per env from its own generator, as N single envs would draw.
        m += np.stack([rng.normal(0.0, 1.0, 5) for rng in rngs]) * noise_std
    return m


def reference_batch(reference: Any, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference angles and rates (N, 2) at times ``t`` (N,)."""
    try:
        ref, rate = reference(t[:, None])
        ref = np.broadcast_to(np.asarray(ref, dtype=float), (len(t), 2))
        rate = np.broadcast_to(np.asarray(rate, dtype=float), (len(t), 2))
    except (TypeError, ValueError):
        # A user reference that takes scalar times only.
        pairs = [reference(float(ti)) for ti in t]
        ref = np.array([p[0] for p in pairs], dtype=float)
        rate = np.array([p[1] for p in pairs], dtype=float)
    return ref, rate


def observe(
    mode: str,
    measurement: np.ndarray,
    ref: np.ndarray,
    ref_rate: np.ndarray,
    Q: np.ndarray,
    V: np.ndarray,
) -> np.ndarray:
    """The observation (N, d) float32 of the env docstring."""
    parts = [ref - measurement[:, 0:2], ref_rate - measurement[:, 2:4], ref, ref_rate]
    if mode == "full_state":
        parts += [Q[:, 2:], V[:, 2:]]
    else:
        parts.append(measurement[:, 4:5])
    obs = np.concatenate(parts, axis=1)
    with np.errstate(invalid="ignore"):
        obs = np.clip(np.nan_to_num(obs, nan=0.0), -OBSERVATION_BOUND, OBSERVATION_BOUND)
    return obs.astype(np.float32)


def reward_terms(
    obs: np.ndarray, action: np.ndarray, tracking_weight: float, effort_weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """Reward terms (N,) each: -w_e |e|^2 with e from the observation, -w_u |a|^2."""
    error = obs[:, 0:2].astype(float)
    return (
        -tracking_weight * np.einsum("ij,ij->i", error, error),
        -effort_weight * np.einsum("ij,ij->i", action, action),
    )


def reference_parameters(reference: Any) -> np.ndarray | None:
    """(4, 2) rows offset, amplitude, angular frequency, phase of a built-in reference.

    None for any other callable: its values are then computed in Python and passed in.
    """
    from flexarm_gym.sim.trajectories import ConstantReference, SinusoidReference

    if isinstance(reference, SinusoidReference):
        return np.array(
            [
                reference.offset,
                reference.amplitude,
                2 * np.pi * np.array(reference.frequency),
                reference.phase,
            ],
            dtype=float,
        )
    if isinstance(reference, ConstantReference):
        return np.array([reference.angles, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)], dtype=float)
    return None


class TaskLayout(NamedTuple):
    """Where each per-env array of :class:`TaskData` starts in its flat float buffer.

    Attributes:
        t, ref, ref_rate, noise, outputs, rewards: Starts of the (N,), (N, 2), (N, 2),
            (N, 5), (N, 5) and (N, 2) blocks.
        size: The buffer's length.
    """

    t: int
    ref: int
    ref_rate: int
    noise: int
    outputs: int
    rewards: int
    size: int


@register_jitable
def task_layout(n_envs: int) -> TaskLayout:
    """The :class:`TaskLayout` of N envs."""
    t = 0
    ref = t + n_envs
    ref_rate = ref + 2 * n_envs
    noise = ref_rate + 2 * n_envs
    outputs = noise + 5 * n_envs
    rewards = outputs + 5 * n_envs
    return TaskLayout(t, ref, ref_rate, noise, outputs, rewards, rewards + 2 * n_envs)


@register_jitable
def task_views(floats, n_envs):
    """The arrays of :class:`TaskData` as views of its buffer (placed by :func:`task_layout`).

    Returns:
        ``(t, ref, ref_rate, noise, outputs, rewards)``.
    """
    n = n_envs
    at = task_layout(n)
    return (
        floats[at.t : at.t + n],
        floats[at.ref : at.ref + 2 * n].reshape((n, 2)),
        floats[at.ref_rate : at.ref_rate + 2 * n].reshape((n, 2)),
        floats[at.noise : at.noise + 5 * n].reshape((n, 5)),
        floats[at.outputs : at.outputs + 5 * n].reshape((n, 5)),
        floats[at.rewards : at.rewards + 2 * n].reshape((n, 2)),
    )


class TaskData:
    """The per-env inputs and outputs of :func:`task_rows` for N envs, one flat buffer.

    Every array is a C-contiguous block of :attr:`floats` (placed by :func:`task_layout`,
    the kernel's own placement), which is what the compiled task takes.

    Args:
        n_envs: N.

    Attributes:
        floats: The buffer.
        t: (N,) the envs' times (input).
        ref, ref_rate: (N, 2) the reference and its rate (outputs with a built-in reference,
            else inputs).
        noise: (N, 5) the measurement noise added to the outputs (input; zeros for none).
        outputs: (N, 5) the noise-free outputs.
        rewards: (N, 2) the tracking and effort terms.
    """

    def __init__(self, n_envs: int) -> None:
        self.n_envs = n_envs
        self.floats = np.zeros(task_layout(n_envs).size)
        self._bind_views()

    def _bind_views(self) -> None:
        self.t, self.ref, self.ref_rate, self.noise, self.outputs, self.rewards = task_views(
            self.floats, self.n_envs
        )
        self.noise_is_zero = not self.noise.any()

    # As the engine's data: only the buffer travels in a pickle or copy, the views are bound
    # again (else the kernel would write a buffer the arrays no longer view).
    def __getstate__(self) -> dict[str, object]:
        return {"n_envs": self.n_envs, "floats": self.floats}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._bind_views()


# Columns of the task's float constants (Task.consts): the two reward weights, then the
# built-in reference's (4, 2) parameters (reference_parameters; zeros for another callable).
_TRACKING_WEIGHT, _EFFORT_WEIGHT, _REFERENCE = 0, 1, 2


@nb.njit(cache=True)
def task_rows(first, last, C, consts, has_reference, full_state, Q, V, action, floats, obs):
    """Measurements, observation and reward terms of the envs ``first`` .. ``last - 1``.

    The compiled twin of :func:`measure`, :func:`reference_batch`, :func:`observe` and
    :func:`reward_terms` (the tests hold it to them), each env on its own. ``C`` (P, 5, 2 nq)
    holds the output map of one plant for every env (P = 1) or of each env (P = N);
    ``consts`` are :attr:`Task.consts`. ``floats`` is a :class:`TaskData` buffer of the N
    envs of Q: with ``has_reference`` the reference (written into its ``ref`` and
    ``ref_rate``) comes from the parameters in ``consts``; otherwise ``ref`` and
    ``ref_rate`` are inputs; its ``noise`` is added to the measurement; ``outputs`` gets the
    noise-free outputs (theta_c, rate, y_tip), ``rewards`` the tracking and effort terms.
    The full-state observation ``obs`` (N, 8 + 2 m) holds the first m modes of Q and V.
    """
    nq = Q.shape[1]
    n_obs = obs.shape[1]
    t, ref, ref_rate, noise, outputs, rewards = task_views(floats, Q.shape[0])
    reference = consts[_REFERENCE : _REFERENCE + 8].reshape((4, 2))
    tracking_weight = consts[_TRACKING_WEIGHT]
    effort_weight = consts[_EFFORT_WEIGHT]
    shared = C.shape[0] == 1
    m = np.empty(5)
    values = np.empty(n_obs)
    for e in range(first, last):
        plant = 0 if shared else e
        if has_reference:
            if e > first and t[e] == t[e - 1]:
                # The same time as the env before (envs mostly step in lockstep): the same
                # values, without the sine and cosine that are most of this loop.
                for j in range(2):
                    ref[e, j] = ref[e - 1, j]
                    ref_rate[e, j] = ref_rate[e - 1, j]
            else:
                for j in range(2):
                    arg = reference[2, j] * t[e] + reference[3, j]
                    ref[e, j] = reference[0, j] + reference[1, j] * np.sin(arg)
                    ref_rate[e, j] = reference[1, j] * reference[2, j] * np.cos(arg)
        for k in range(5):
            acc = 0.0
            for i in range(nq):
                acc += C[plant, k, i] * Q[e, i] + C[plant, k, nq + i] * V[e, i]
            outputs[e, k] = acc
            m[k] = acc + noise[e, k]
        values[0] = ref[e, 0] - m[0]
        values[1] = ref[e, 1] - m[1]
        values[2] = ref_rate[e, 0] - m[2]
        values[3] = ref_rate[e, 1] - m[3]
        values[4] = ref[e, 0]
        values[5] = ref[e, 1]
        values[6] = ref_rate[e, 0]
        values[7] = ref_rate[e, 1]
        if full_state:
            # The observed modes, the first of the plant's (all of them unless the plant has
            # more than the nominal model, see Task).
            n_observed = (n_obs - 8) // 2
            for i in range(n_observed):
                values[8 + i] = Q[e, 2 + i]
                values[8 + n_observed + i] = V[e, 2 + i]
        else:
            values[8] = m[4]
        for k in range(n_obs):
            x = values[k]
            if np.isnan(x):
                x = 0.0
            x = min(max(x, -OBSERVATION_BOUND), OBSERVATION_BOUND)
            obs[e, k] = np.float32(x)
        e0 = np.float64(obs[e, 0])
        e1 = np.float64(obs[e, 1])
        rewards[e, 0] = -tracking_weight * (e0 * e0 + e1 * e1)
        rewards[e, 1] = -effort_weight * (action[e, 0] * action[e, 0] + action[e, 1] * action[e, 1])


@nb.njit(cache=True, parallel=True)
def _task_chunks(n_envs, chunk, *args):
    """:func:`task_rows` in chunks of ``chunk`` envs over numba's threads (the same numbers)."""
    for c in nb.prange((n_envs + chunk - 1) // chunk):
        task_rows(c * chunk, min(n_envs, (c + 1) * chunk), *args)


class Task:
    """The tracking task of both envs: what :func:`task_rows` needs, and the call to it.

    Args:
        model: The plant model (its output map (7)-(8)).
        reference: The reference trajectory (built-in ones are evaluated compiled).
        observation_mode: ``"full_state"`` or ``"outputs"``.
        sensor_noise: Noise std (5,) of (theta_c, rate, y_tip) in ``outputs`` mode, or None.
        tracking_weight: Weight of |e|^2 in the reward.
        effort_weight: Weight of |a|^2 in the reward.
        n_plants: 1 (one output map for every env) or N (one per env, see
            :meth:`set_plant`).
        observed_modes: The modes the full-state observation holds, the plant's first
            (None: all; fewer for a plant with more modes than the nominal model).
    """

    def __init__(
        self,
        model: FlexarmModel,
        reference: Any,
        observation_mode: str,
        sensor_noise: np.ndarray | None,
        tracking_weight: float,
        effort_weight: float,
        n_plants: int = 1,
        observed_modes: int | None = None,
    ) -> None:
        self.C = np.ascontiguousarray(np.repeat(output_matrix(model)[None], n_plants, axis=0))
        self.reference = reference
        self.reference_params = reference_parameters(reference)
        self.full_state = observation_mode == "full_state"
        observed = model.n_modes if observed_modes is None else min(observed_modes, model.n_modes)
        self.obs_size = 8 + 2 * observed if self.full_state else 9
        self.noise_std = sensor_noise if observation_mode == "outputs" else None
        self.tracking_weight = float(tracking_weight)
        self.effort_weight = float(effort_weight)
        params = np.zeros((4, 2)) if self.reference_params is None else self.reference_params
        #: The kernel's float constants: the reward weights, the built-in reference's
        #: parameters (:func:`task_rows`).
        self.consts = np.concatenate([[self.tracking_weight, self.effort_weight], params.ravel()])

    def set_plant(self, index: int, model: FlexarmModel) -> None:
        """Make ``model``'s output map that of plant row ``index`` (an env, or 0 if shared)."""
        self.C[index] = output_matrix(model)

    def evaluate(
        self,
        Q: np.ndarray,
        V: np.ndarray,
        t: np.ndarray,
        action: np.ndarray,
        rngs: list[np.random.Generator],
        noise: np.ndarray | None = None,
        rows: np.ndarray | None = None,
        out: TaskData | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Observation (N, d) float32, noise-free outputs (N, 5), reference (N, 2), rewards.

        ``rngs`` are the envs' generators, for the sensor noise (one draw of 5 per env, as N
        single envs would draw); ``noise`` (N, 5), when given, is the measurement noise
        instead (no draw). ``rewards`` (N, 2) holds the tracking and effort terms. With one
        plant per env, ``rows`` says which envs Q, V are (None: all).

        The observation is a fresh array. With ``out`` (:class:`TaskData` of this N) the
        outputs, reference and rewards are written into its arrays, which the next call
        overwrites (the single env's hot path: no allocation but the observation's; ``t``
        may be ``out.t`` itself); without, they are views of a fresh :class:`TaskData`.
        """
        n = Q.shape[0]
        C = self.C if rows is None or self.C.shape[0] == 1 else self.C[rows]
        data = TaskData(n) if out is None else out
        if t is not data.t:
            data.t[:] = t
        if noise is not None:
            data.noise[:] = noise
            data.noise_is_zero = False
        elif self.noise_std is None:
            if not data.noise_is_zero:
                data.noise.fill(0.0)
                data.noise_is_zero = True
        else:
            data.noise[:] = np.stack([rng.normal(0.0, 1.0, 5) for rng in rngs]) * self.noise_std
            data.noise_is_zero = False
        has_reference = self.reference_params is not None
        if not has_reference:
            data.ref[:], data.ref_rate[:] = reference_batch(self.reference, t)
        obs = np.empty((n, self.obs_size), dtype=np.float32)
        kernels.run_rows(
            task_rows,
            _task_chunks,
            n,
            C,
            self.consts,
            has_reference,
            self.full_state,
            Q,
            V,
            action,
            data.floats,
            obs,
        )
        return obs, data.outputs, data.ref, data.rewards
