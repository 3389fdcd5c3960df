"""The tracking task, batched over N envs: measurements, observation, reward.

Shared by :class:`flexarm_gym.env.FlexarmEnv` (as a batch of one) and
:class:`flexarm_gym.vector_env.FlexarmVectorEnv`, so the two compute the same numbers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flexarm_gym.model import FlexarmModel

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
