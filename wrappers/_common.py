"""Checks shared by the Flexarm wrappers."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from flexarm_gym.model import FlexarmModel


def flexarm_base_and_model(
    env: gym.Env, model: Any, wrapper: str, role: str
) -> tuple[Any, FlexarmModel]:
    """The Flexarm env under ``env`` and the wrapper's model (default: the env's nominal one).

    Args:
        env: The env being wrapped (possibly wrapped already).
        model: None or a FlexarmModel with the env's number of modes.
        wrapper: The wrapper's name, for the messages.
        role: Who uses the model (``"monitor"``, ``"observer"``), for the messages.

    Raises:
        ValueError: If the env is not a Flexarm env, or the model is not a FlexarmModel with
            the env's number of modes.
    """
    base = env.unwrapped
    if not hasattr(base, "last_samples") or not hasattr(base, "sim_dt"):
        raise ValueError(
            f"{wrapper} needs a Flexarm env exposing last_samples and sim_dt, "
            f"got {type(base).__name__}"
        )
    model = base.model if model is None else model
    if not isinstance(model, FlexarmModel):
        raise ValueError(f"model must be a FlexarmModel, got {type(model).__name__}")
    if model.nq != base.model.nq:
        raise ValueError(
            f"the {role}'s model has {model.n_modes} modes, the env's {base.model.n_modes}"
        )
    return base, model
