"""Field checks of the scenario value objects: every one raises ValueError naming owner.field."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

# --------------------------------------------------------------------------------------------
# Validation helpers. They all raise ValueError (not TypeError) so that callers loading
# scenarios from files handle one exception type, and their messages name owner.field and value.
# --------------------------------------------------------------------------------------------


def _real(owner: str, name: str, value: Any) -> float:
    """Return ``value`` as a finite float, rejecting bools, non-numbers, NaN and infinities."""
    # bool is an int subclass and np.bool_ converts to float silently; True as a time or a
    # torque is almost surely a bug, so refuse both.
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}.{name} must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    return out


def _index(owner: str, name: str, value: Any) -> int:
    """Return ``value`` as 1 or 2 (a joint or link number), rejecting bools and non-integers."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, numbers.Integral)
        or int(value) not in (1, 2)
    ):
        raise ValueError(f"{owner}.{name} must be 1 or 2, got {value!r}")
    return int(value)


def _choice(owner: str, name: str, value: Any, allowed: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of the strings in ``allowed``."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{owner}.{name} must be one of {allowed}, got {value!r}")
    return value


def _time(name: str, value: Any) -> float:
    """Validate a query time: a finite real number."""
    return _real("time", name, value)


def _check_keys(owner: str, d: Any, required: set[str], allowed: set[str]) -> None:
    """Check that ``d`` is a mapping with all ``required`` keys and no keys outside ``allowed``."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{owner}.from_dict expects a mapping, got {d!r}")
    unknown = sorted(str(k) for k in d if k not in allowed)
    if unknown:
        raise ValueError(
            f"{owner}.from_dict: unknown keys {unknown}; allowed keys: {sorted(allowed)}"
        )
    missing = sorted(required - set(d))
    if missing:
        raise ValueError(f"{owner}.from_dict: missing required keys {missing}")


def _link_lengths(owner: str, value: Any) -> tuple[float, float]:
    """Validate a pair of positive finite link lengths."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if (
        isinstance(value, (str, bytes, Mapping))
        or not isinstance(value, Sequence)
        or len(value) != 2
    ):
        raise ValueError(f"{owner}.link_lengths must be a pair (l1, l2), got {value!r}")
    out = (_real(owner, "link_lengths[0]", value[0]), _real(owner, "link_lengths[1]", value[1]))
    if out[0] <= 0.0 or out[1] <= 0.0:
        raise ValueError(f"{owner}.link_lengths must be positive, got {value!r}")
    return out
