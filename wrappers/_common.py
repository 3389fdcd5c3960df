"""Checks shared by the Flexarm wrappers."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from flexarm_gym.validation import has_attributes


def flexarm_base(env: gym.Env, wrapper: str) -> Any:
    """The Flexarm env under ``env`` (possibly wrapped), which exposes its sensor samples.

    Args:
        env: The env being wrapped.
        wrapper: The wrapper's name, for the message.

    Raises:
        ValueError: If the env is not a Flexarm env (no ``last_samples`` and ``sim_dt``).
    """
    return has_attributes(
        wrapper, env.unwrapped, ("last_samples", "sim_dt"),
        "a Flexarm env exposing last_samples and sim_dt",
    )  # fmt: skip
