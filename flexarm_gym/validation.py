"""Argument checks shared by the envs and the monitor: a ValueError that names the value."""

from __future__ import annotations

from typing import Any

import numpy as np


def positive_number(name: str, value: Any) -> float:
    """``value`` as a positive finite float, else ValueError naming ``name`` and the value."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (np.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return x


def nonnegative_number(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0, else ValueError naming ``name`` and the value."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}") from None
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    return x


def relative_std_spec(
    option: str, spec: Any, names: tuple[str, ...], upper: float, why: str
) -> dict[str, float] | None:
    """Relative standard deviations per named constant, from one number or a dict.

    Args:
        option: The argument's name, for the messages (e.g. ``"model_error"``).
        spec: None, a number for every name, or ``{name: std}`` over ``names`` (others 0).
        names: The known constants.
        upper: Every std must be below this.
        why: Why (for the message when a std is too large).

    Returns:
        ``{name: std}`` for every name, or None for ``spec=None``.

    Raises:
        ValueError: For an unknown name, or a std that is not a number in [0, upper); the
            message names the entry and its value.
    """
    if spec is None:
        return None
    if isinstance(spec, dict):
        unknown = set(spec) - set(names)
        if unknown:
            raise ValueError(f"unknown {option} keys {sorted(unknown)}; known: {', '.join(names)}")
        items = {name: spec.get(name, 0.0) for name in names}
        label = option + "[{!r}]"
    elif isinstance(spec, (bool, np.bool_)) or not isinstance(
        spec, int | float | np.integer | np.floating
    ):
        raise ValueError(f"{option} must be None, a number or a dict, got {spec!r}")
    else:
        items = {name: spec for name in names}
        label = option
    out = {}
    for name, value in items.items():
        where = label.format(name)
        if isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where} must be a number >= 0, got {value!r}")
        std = nonnegative_number(where, value)
        if std >= upper:
            raise ValueError(f"{where} must be below {upper:.4g} ({why}), got {value!r}")
        out[name] = std
    return out
