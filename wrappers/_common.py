"""Checks shared by the Flexarm wrappers."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


def flexarm_base(env: gym.Env, wrapper: str) -> Any:
    """The Flexarm env under ``env`` (possibly wrapped), which exposes its sensor samples.

    Args:
        env: The env being wrapped.
        wrapper: The wrapper's name, for the message.

    Raises:
        ValueError: If the env is not a Flexarm env (no ``last_samples`` and ``sim_dt``).
    """
    base = env.unwrapped
    if not hasattr(base, "last_samples") or not hasattr(base, "sim_dt"):
        raise ValueError(
            f"{wrapper} needs a Flexarm env exposing last_samples and sim_dt, "
            f"got {type(base).__name__}"
        )
    return base
