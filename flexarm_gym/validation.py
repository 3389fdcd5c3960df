"""Argument checks shared by the envs and the monitor: a ValueError that names the value."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

# -- Gymnasium API arguments (seeds, reset options, batched actions) ---------------------------


def seed_value(name: str, value: Any) -> int | None:
    """A reset seed: None, or an int >= 0 (numpy's integers too) as a Python int.

    Gymnasium's ``np_random`` takes Python ints only; a numpy integer (what ``rng.integers``
    returns) is as valid a seed, so both envs convert it before seeding.

    Raises:
        ValueError: If ``value`` is not None nor an int >= 0 (bools and floats refused);
            the message names ``name`` and the value.
    """
    if value is None:
        return None
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(
            f"{name} must be None or an int >= 0, got {value!r} ({type(value).__name__})"
        )
    return int(value)


def seed_list(value: Any, n: int) -> list[int | None]:
    """The per-env seeds of a vector reset: ``s`` gives ``s + i``, a list one per env.

    Every entry is checked before the caller reseeds anything (a refused list changes
    nothing).

    Raises:
        ValueError: If ``value`` is neither None, a seed nor a list (tuple) of ``n`` seeds;
            the message names the bad entry.
    """
    if value is None:
        return [None] * n
    if isinstance(value, list | tuple):
        if len(value) != n:
            raise ValueError(f"reset seed list has {len(value)} entries for {n} envs: {value!r}")
        return [seed_value(f"reset seed[{i}]", s) for i, s in enumerate(value)]
    first = seed_value("reset seed", value)
    return [first + i for i in range(n)]


def options_dict(name: str, value: Any) -> dict[str, Any]:
    """Reset options: None (no options) or a mapping, as a new dict.

    Raises:
        ValueError: For anything else (``dict([])`` would take an empty list as no options).
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(f"{name} must be None or a dict, got {value!r} ({type(value).__name__})")
    return dict(value)


def env_mask(name: str, value: Any, n: int) -> np.ndarray:
    """A (n,) bool mask with at least one True (Gymnasium's ``reset_mask`` rules).

    Raises:
        ValueError: If ``value`` is not a bool numpy array of shape (n,) with a True entry.
    """
    if not isinstance(value, np.ndarray) or value.dtype != np.bool_ or value.shape != (n,):
        raise ValueError(f"{name} must be a numpy bool array of shape ({n},), got {value!r}")
    if not value.any():
        raise ValueError(f"{name} must select at least one env, got {value!r}")
    return value.copy()


def action_batch(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    """A batch of actions as a finite float array of ``shape``; numbers only.

    An array (what agents pass) needs one dtype test; anything else the full
    :func:`real_array` check (``np.asarray(["0.5"], dtype=float)`` reads strings, and bools and
    complex numbers would convert too).

    Raises:
        ValueError: For a non-numeric dtype, a wrong shape, or non-finite entries (naming the
            envs).
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise ValueError(f"{name} must be real numbers, got dtype {value.dtype}: {value!r}")
        a = value.astype(float, copy=False)
    else:
        a = real_array(name, value)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    finite = np.isfinite(a).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise ValueError(f"{name} must be finite; env(s) {bad.tolist()} got {a[bad].tolist()}")
    return a


def is_real_number(value: Any) -> bool:
    """Whether ``value`` is a real number: an int or float (numpy's too), not a bool or str.

    ``float()`` accepts ``"0.01"`` and ``True``; an argument check built on it would run a
    simulation with ``sim_dt="0.01"`` or ``sim_dt=True`` (1.0). Only numbers pass here.
    """
    if isinstance(value, bool | np.bool_):
        return False
    if isinstance(value, int | float | np.integer | np.floating):
        return True
    # A 0-d numeric array (what numpy reductions return) is a number too.
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def real_number(name: str, value: Any, what: str = "a real number") -> float:
    """``value`` as a finite float, else ValueError naming ``name``, ``what`` and the value."""
    if not is_real_number(value):
        raise ValueError(f"{name} must be {what}, got {value!r} ({type(value).__name__})")
    x = float(value)
    if not np.isfinite(x):
        raise ValueError(f"{name} must be {what} (finite), got {value!r}")
    return x


def real_array(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a finite float array (of ``shape``), else ValueError naming ``name``.

    Numbers only, as :func:`real_number`: ``np.asarray(["0.5", "1"], dtype=float)`` would turn
    strings into numbers and ``[True, False]`` into 1 and 0.
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # ragged sequences
        raw = None
    if raw is not None and not isinstance(value, np.ndarray) and raw.dtype.kind == "f":
        # A list mixing bools and floats converts to floats: check its entries.
        if not all(is_real_number(x) for x in np.asarray(value, dtype=object).reshape(-1)):
            raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        expect = "real numbers" if shape is None else f"real numbers of shape {shape}"
        raise ValueError(f"{name} must be {expect}, got {value!r}")
    arr = raw.astype(float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}: {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def positive_number(name: str, value: Any) -> float:
    """``value`` as a positive finite float, else ValueError naming ``name`` and the value."""
    x = real_number(name, value, "a positive number")
    if not x > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return x


def nonnegative_number(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0, else ValueError naming ``name`` and the value."""
    x = real_number(name, value, "a number >= 0")
    if not x >= 0:
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    return x


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int >= 1 (numpy's too, not a bool), else ValueError naming ``name``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def nonnegative_int(name: str, value: Any) -> int:
    """``value`` as an int >= 0 (numpy's too, not a bool), else ValueError naming ``name``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    return int(value)


def fraction(name: str, value: Any) -> float:
    """A real number in [0, 1] as a float (bools, strings and NaN refused).

    Raises:
        ValueError: Naming ``name`` and the value.
    """
    if not is_real_number(value) or not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


def optional_fraction(name: str, value: Any, upper: float) -> float | None:
    """None, or a number in [0, ``upper``) as a float; None for 0 too (nothing to apply).

    What a relative standard deviation such as ``model_error`` takes when it is one number
    for every constant.

    Raises:
        ValueError: If ``value`` is neither None nor a number in [0, upper); the message
            names ``name`` and the value.
    """
    if value is None:
        return None
    if not is_real_number(value):
        raise ValueError(f"{name} must be None or a number in [0, {upper:.4g}), got {value!r}")
    x = float(value)
    if not (np.isfinite(x) and 0.0 <= x < upper):
        raise ValueError(f"{name} must be None or a number in [0, {upper:.4g}), got {value!r}")
    return None if x == 0.0 else x


def positive_pair(name: str, value: Any) -> np.ndarray:
    """One positive finite number for both joints, or two, as a (2,) float array.

    Raises:
        ValueError: If ``value`` is not one or two positive finite numbers; the message
            names ``name`` and the value.
    """
    if is_real_number(value):
        arr = np.full(2, float(value))
    else:
        try:
            arr = real_array(name, value, (2,))
        except ValueError:
            arr = None
    if arr is None or not (np.all(np.isfinite(arr)) and np.all(arr > 0.0)):
        raise ValueError(f"{name} must be one or two positive finite numbers, got {value!r}")
    return arr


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
    elif not is_real_number(spec):
        raise ValueError(f"{option} must be None, a number or a dict, got {spec!r}")
    else:
        items = {name: spec for name in names}
        label = option
    out = {}
    for name, value in items.items():
        where = label.format(name)
        std = nonnegative_number(where, value)
        if std >= upper:
            raise ValueError(f"{where} must be below {upper:.4g} ({why}), got {value!r}")
        out[name] = std
    return out


# ------------------------------------------------------------------ bounded numbers and sizes


def int_in_range(name: str, value: Any, low: int, high: int) -> int:
    """``value`` as an int in [``low``, ``high``] (numpy's too, not a bool or str).

    Raises:
        ValueError: Naming ``name``, the range and the value.
    """
    if (
        isinstance(value, bool | np.bool_)
        or not isinstance(value, int | np.integer)
        or not low <= value <= high
    ):
        raise ValueError(f"{name} must be an int in [{low}, {high}], got {value!r}")
    return int(value)


def number_in_range(
    name: str, value: Any, low: float, high: float, open_low: bool = False
) -> float:
    """``value`` as a finite float in [``low``, ``high``] (``(low, high]`` if ``open_low``).

    Raises:
        ValueError: Naming ``name``, the range and the value (bools and strings refused).
    """
    shown = f"{'(' if open_low else '['}{low:g}, {high:g}]"
    if not is_real_number(value):
        raise ValueError(f"{name} must be a number in {shown}, got {value!r}")
    x = float(value)
    if not (np.isfinite(x) and (low < x if open_low else low <= x) and x <= high):
        raise ValueError(f"{name} must be a number in {shown}, got {value!r}")
    return x


def boolean(name: str, value: Any) -> bool:
    """``value`` if it is a bool (numpy's too), else ValueError naming ``name``: no truthiness."""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return bool(value)


def number_entries(
    name: str, value: Any, length: int, positive: bool = True, what: str | None = None
) -> np.ndarray:
    """One number for every entry, or ``length`` of them, as a (length,) float array.

    Numbers only (:func:`real_array`): ``"1"``, ``b"1"``, ``True`` or ``[True, 0.5]`` are
    refused, not converted.

    Args:
        name: The argument's name, for the message.
        value: A number or a sequence of ``length`` numbers.
        length: How many entries.
        positive: Every entry > 0 (else >= 0).
        what: What the message says the argument must be (default from the above).

    Raises:
        ValueError: Naming ``name`` and the value.
    """
    sign = "> 0" if positive else ">= 0"
    what = what or f"one or {length} finite numbers {sign}"
    if is_real_number(value):
        arr = np.full(length, float(value))
    else:
        try:
            arr = real_array(name, value, (length,))
        except ValueError:
            arr = None
    ok = arr is not None and np.all(np.isfinite(arr))
    if ok:
        ok = bool(np.all(arr > 0.0) if positive else np.all(arr >= 0.0))
    if not ok:
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return arr
