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
