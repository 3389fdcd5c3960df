"""Argument checks shared by the envs and the monitor: a ValueError that names the value."""

from __future__ import annotations

import dataclasses
import math
import numbers
import textwrap
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

#: A check declared on a settings field: ``check(name, value)`` returns the checked value or
#: raises ValueError naming ``name`` and the value.
Check = Callable[[str, Any], Any]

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
    if raw is not None and not isinstance(value, np.ndarray) and raw.dtype.kind in "iuf":
        # A list mixing bools with numbers converts to ints or floats: check its entries.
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


def real_tuple(name: str, value: Any, length: int | None = None) -> tuple[float, ...]:
    """Finite real numbers (a number or a sequence; of ``length`` entries) as floats.

    Numbers only (:func:`real_array`): ``float()`` would take ``"0.07"`` or ``True`` (an easy
    slip in a config file).

    Raises:
        ValueError: Naming ``name`` and the value.
    """
    arr = real_array(name, value).reshape(-1)
    if length is not None and arr.size != length:
        raise ValueError(f"{name} must have {length} entries, got {arr.size}: {value!r}")
    return tuple(float(x) for x in arr)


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
    name: str,
    value: Any,
    length: int,
    positive: bool = True,
    what: str | None = None,
    upper: float = math.inf,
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
        upper: Every entry must be at most this.

    Raises:
        ValueError: Naming ``name`` and the value.
    """
    sign = "> 0" if positive else ">= 0"
    if upper < math.inf:
        sign += f" and <= {upper:g}"
    what = what or f"one or {length} finite numbers {sign}"
    if is_real_number(value):
        arr = np.full(length, float(value))
    else:
        try:
            arr = real_array(name, value, (length,))
        except ValueError:
            arr = None
    ok = arr is not None and np.all(np.isfinite(arr)) and np.all(arr <= upper)
    if ok:
        ok = bool(np.all(arr > 0.0) if positive else np.all(arr >= 0.0))
    if not ok:
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return arr


def bounded_array(
    name: str, value: Any, shape: tuple[int, ...], low: float, high: float, why: str
) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` with entries in (``low``, ``high``].

    Args:
        name: The argument's name, for the message.
        value: Real numbers (not strings or bools).
        shape: The array's shape.
        low: Every entry must exceed it.
        high: Every entry must be at most it.
        why: Why the upper bound (for the message).

    Raises:
        ValueError: Naming ``name``, the range and the value.
    """
    arr = real_array(name, value, shape)
    if not (np.all(arr > low) and np.all(arr <= high)):
        raise ValueError(f"{name} must be numbers in ({low:g}, {high:g}] ({why}), got {value!r}")
    return arr


def choice(name: str, value: Any, allowed: Iterable[Any]) -> Any:
    """``value`` if it is one of ``allowed`` (compared by equality, strings kept strings).

    Raises:
        ValueError: Naming ``name``, the allowed values and the value.
    """
    allowed = tuple(allowed)
    # Compared only with choices of its kind: an array or a number never equals a string
    # choice (and ``np.array(...) == "x"`` would not be a bool).
    if not any(value is a or (_same_kind(value, a) and value == a) for a in allowed):
        shown = ", ".join(map(repr, allowed))
        raise ValueError(f"{name} must be one of {shown}, got {value!r}")
    return value


def _same_kind(value: Any, choice: Any) -> bool:
    if isinstance(choice, str):
        return isinstance(value, str)  # numpy's str_ too
    return type(value) is type(choice)


def instance_of(name: str, value: Any, cls: type) -> Any:
    """``value`` if it is an instance of ``cls``.

    Raises:
        ValueError: Naming ``name``, the class and the value's type.
    """
    if not isinstance(value, cls):
        raise ValueError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")
    return value


def has_attributes(name: str, value: Any, attributes: Iterable[str], what: str) -> Any:
    """``value`` if it has every one of ``attributes`` (what a wrapper reads of its env).

    Raises:
        ValueError: Naming ``name``, ``what`` it must be and the value's type.
    """
    if not all(hasattr(value, a) for a in attributes):
        raise ValueError(f"{name} needs {what}, got {type(value).__name__}")
    return value


def value_object(name: str, value: Any, cls: type, default: Callable[[], Any]) -> Any:
    """An instance of ``cls``, its ``to_dict`` form (read by ``cls.from_dict``), or the default.

    What an env spec stores for a value object (a model, settings) is its dict; both are
    taken back here.

    Args:
        name: The argument's name, for the message.
        value: None (the default), an instance of ``cls`` or a mapping.
        cls: The class; it has ``from_dict``.
        default: Makes the default instance.

    Raises:
        ValueError: For anything else, naming ``name`` and the value's type.
    """
    if value is None:
        return default()
    if isinstance(value, Mapping):
        return cls.from_dict(value)
    if not isinstance(value, cls):
        raise ValueError(
            f"{name} must be a {cls.__name__} or its to_dict form, got {type(value).__name__}: "
            f"{value!r}"
        )
    return value


def optional(check: Check) -> Check:
    """``check`` that also takes None (kept None)."""

    def check_optional(name: str, value: Any) -> Any:
        return None if value is None else check(name, value)

    return check_optional


def in_range(low: float, high: float, open_low: bool = False) -> Check:
    """A :func:`number_in_range` check with these bounds, for a field declaration."""

    def check_in_range(name: str, value: Any) -> float:
        return number_in_range(name, value, low, high, open_low)

    return check_in_range


def int_range(low: int, high: int) -> Check:
    """An :func:`int_in_range` check with these bounds, for a field declaration."""

    def check_int_range(name: str, value: Any) -> int:
        return int_in_range(name, value, low, high)

    return check_int_range


def count_within_memory(name: str, value: Any, bytes_each: float, limit: float) -> int:
    """An int >= 0 whose ``value * bytes_each`` bytes stay within ``limit`` bytes.

    A size asked of a program (how many draws, episodes, envs) is refused with a clear error
    before an allocation that would exhaust the machine or run for days.

    Args:
        name: The argument's name, for the message.
        value: The count (an int, numpy's too; not a bool).
        bytes_each: The memory one item takes (an estimate, bytes).
        limit: The most memory the items may take (bytes).

    Raises:
        ValueError: Naming ``name``, the value and the estimate.
    """
    n = nonnegative_int(name, value)
    if n * bytes_each > limit:
        raise ValueError(
            f"{name}={n} would take about {n * bytes_each / 2**30:.3g} GiB "
            f"({bytes_each:.0f} bytes each); at most {limit / 2**30:.3g} GiB, "
            f"{int(limit // bytes_each)} items"
        )
    return n


# ------------------------------------------------------ settings declared as dataclass fields


def setting(default: Any, doc: str, check: Check | None = None) -> Any:
    """A settings dataclass field declared with its documentation and its check.

    The field is the one place an argument is declared: its default, its docstring entry
    (:func:`settings_doc`) and its check (:func:`check_fields`).

    Args:
        default: The default value (immutable: a tuple, not a list).
        doc: The argument's documentation (reStructuredText, one paragraph).
        check: ``check(name, value)``, the checked value; None for an argument checked with
            others (in the dataclass's ``__post_init__``).

    Returns:
        A :func:`dataclasses.field`.
    """
    return dataclasses.field(default=default, metadata={"doc": doc, "check": check})


def check_fields(obj: Any) -> None:
    """Run every declared check of a (frozen) settings dataclass, storing the checked values.

    Raises:
        ValueError: From the first field that fails, naming it and its value.
    """
    for f in dataclasses.fields(obj):
        check = f.metadata.get("check")
        if check is not None:
            object.__setattr__(obj, f.name, check(f.name, getattr(obj, f.name)))


def known_arguments(owner: str, given: Iterable[str], cls: type) -> None:
    """Refuse argument names that are no init field of the settings dataclass ``cls``.

    Raises:
        ValueError: Naming the unknown arguments and the known ones.
    """
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(str(k) for k in given if k not in known)
    if unknown:
        raise ValueError(f"{owner} got unknown arguments {unknown}; known: {', '.join(known)}")


def settings_doc(cls: type, indent: int = 0) -> str:
    """The reStructuredText list of a settings dataclass's arguments, from their declarations.

    Args:
        cls: The settings dataclass (its fields declared with :func:`setting`).
        indent: Spaces before every line (a docstring's indentation).

    Returns:
        One bullet per init field, ``name`` (default): its doc.
    """
    lines = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        default = f.default
        shown = "" if default is dataclasses.MISSING else f" (default ``{default!r}``)"
        lines.append(
            textwrap.fill(
                f"* ``{f.name}``{shown}: {f.metadata['doc']}",
                width=96,
                initial_indent=" " * indent,
                subsequent_indent=" " * (indent + 2),
                break_long_words=False,
                break_on_hyphens=False,
            )
        )
    return "\n".join(lines).lstrip()


# ------------------------------------------------------------------- control timing of an env

#: Largest sim_dt * omega of the arm's fastest mode: RK4 is stable up to 2.8 for an
#: undamped mode, and 1 keeps its error per step small (the default 1 ms gives 0.09).
MAX_STEP_TIMES_OMEGA = 1.0

#: Largest action_repeat: a step keeps one sensor sample per substep (100 s at 1 ms).
MAX_ACTION_REPEAT = 100_000

#: Largest episode in substeps (31 years at 1 ms), so every step counter fits an int64.
MAX_EPISODE_SUBSTEPS = 1e12


def control_timing(sim_dt: float, action_repeat: int, duration: float, fastest: float) -> None:
    """Check an env's timing against its physics (each value checked on its own before).

    Args:
        sim_dt: The substep (s).
        action_repeat: Substeps per control period.
        duration: The episode's length (s).
        fastest: The arm's fastest mode, omega (rad/s).

    Raises:
        ValueError: If the substep is too long for RK4 on the fastest mode, the episode is
            shorter than a control period, or longer than :data:`MAX_EPISODE_SUBSTEPS`.
    """
    if sim_dt * fastest > MAX_STEP_TIMES_OMEGA:
        raise ValueError(
            f"sim_dt={sim_dt!r} s is too long for the arm's fastest mode "
            f"(omega = {fastest:.4g} rad/s): the RK4 physics needs sim_dt <= "
            f"{MAX_STEP_TIMES_OMEGA} / omega = {MAX_STEP_TIMES_OMEGA / fastest:.4g} s"
        )
    if duration < action_repeat * sim_dt * (1.0 - 1e-9):
        raise ValueError(
            f"duration={duration!r} s is shorter than one control period "
            f"(action_repeat * sim_dt = {action_repeat * sim_dt!r} s)"
        )
    if duration / sim_dt > MAX_EPISODE_SUBSTEPS:
        raise ValueError(
            f"duration={duration!r} s is {duration / sim_dt:.3g} substeps of sim_dt; "
            f"at most {MAX_EPISODE_SUBSTEPS:.0e} (the step counters are 64-bit integers)"
        )


# ------------------------------------------- fields of value objects: messages name owner.field
# They all raise ValueError (not TypeError), so that callers loading scenarios from files
# handle one exception type.


def plant_with_modes(model: Any, plant_modes: int | None, sim_dt: float) -> Any:
    """The true plant of an env: ``model`` with ``plant_modes`` modes (None: ``model``).

    ``plant_modes`` was checked a positive int (its field's check); here it is checked
    against the model (at least its modes, a beam to take more from:
    :meth:`~flexarm_gym.dynamics.model.FlexarmModel.with_modes`) and the plant's fastest
    mode against ``sim_dt`` (RK4, as :func:`control_timing` checks the model's).

    Raises:
        ValueError: Naming ``plant_modes`` and its value.
    """
    if plant_modes is None:
        return model
    try:
        plant = model.with_modes(plant_modes)
    except ValueError as err:
        raise ValueError(f"plant_modes={plant_modes!r}: {err}") from None
    fastest = max(plant.omega)
    if sim_dt * fastest > MAX_STEP_TIMES_OMEGA:
        raise ValueError(
            f"plant_modes={plant_modes!r}: the plant's fastest mode (omega = {fastest:.4g} "
            f"rad/s) is too fast for sim_dt={sim_dt!r} s: the RK4 physics needs sim_dt <= "
            f"{MAX_STEP_TIMES_OMEGA} / omega = {MAX_STEP_TIMES_OMEGA / fastest:.4g} s (fewer "
            "modes, or a shorter sim_dt)"
        )
    return plant


def field_real(owner: str, name: str, value: Any) -> float:
    """``value`` as a finite float, refusing bools, non-numbers, NaN and infinities.

    Raises:
        ValueError: Naming ``owner.name`` and the value.
    """
    # bool is an int subclass and np.bool_ converts to float silently; True as a time or a
    # torque is almost surely a bug, so refuse both.
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}.{name} must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    return out


def field_index(owner: str, name: str, value: Any) -> int:
    """``value`` as 1 or 2 (a joint or link number), refusing bools and non-integers.

    Raises:
        ValueError: Naming ``owner.name`` and the value.
    """
    if (
        isinstance(value, bool | np.bool_)
        or not isinstance(value, numbers.Integral)
        or int(value) not in (1, 2)
    ):
        raise ValueError(f"{owner}.{name} must be 1 or 2, got {value!r}")
    return int(value)


def field_choice(owner: str, name: str, value: Any, allowed: tuple[str, ...]) -> str:
    """``value`` if it is one of the strings in ``allowed``.

    Raises:
        ValueError: Naming ``owner.name``, the allowed strings and the value.
    """
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{owner}.{name} must be one of {allowed}, got {value!r}")
    return value


def field_window(
    owner: str, start: Any, end: Any, permanent: bool = True
) -> tuple[float, float | None]:
    """The window ``[start, end)`` of a scenario event: ``start >= 0``, ``end > start``.

    The one check of the actuator faults', sensor faults' and contacts' windows. With
    ``permanent``, ``end`` None is a window without end (returned as None); otherwise ``end``
    must be a number.

    Raises:
        ValueError: Naming ``owner.start`` or ``owner.end`` and the value.
    """
    start_value = field_real(owner, "start", start)
    if start_value < 0.0:
        raise ValueError(f"{owner}.start must be a number >= 0, got {start!r}")
    if permanent and end is None:
        return start_value, None
    end_value = field_real(owner, "end", end)
    if end_value <= start_value:
        alternative = " or None" if permanent else ""
        raise ValueError(f"{owner}.end must be > start ({start_value!r}){alternative}, got {end!r}")
    return start_value, end_value


def kind_fields(
    owner: str,
    kind: str,
    values: Mapping[str, Any],
    used_by_kind: Mapping[str, frozenset[str]],
    defaults: Mapping[str, Any],
    given: Any,
) -> None:
    """Check a fault's kind-specific fields: unused ones at their defaults, and the shared ones.

    ``values`` are the fields as converted, ``given`` the object whose attributes hold them
    as given (for the messages). A field that ``kind`` does not use (``used_by_kind``) must
    equal its default; kind ``"bias"`` needs a nonzero ``bias`` and ``"drift"`` a nonzero
    ``rate`` (the actuator's and the sensors' faults share both meanings).

    Raises:
        ValueError: Naming ``owner.field``, the kinds that use it and the value.
    """
    used = used_by_kind[kind]
    for name, default in defaults.items():
        if name not in used and values[name] != default:
            users = sorted(k for k, v in used_by_kind.items() if name in v)
            raise ValueError(
                f"{owner}.{name} is not used by kind {kind!r} (only by {users}); "
                f"leave it at {default!r}, got {getattr(given, name)!r}"
            )
    if kind == "bias" and values["bias"] == 0.0:
        raise ValueError(f"{owner}.bias must be nonzero for kind 'bias', got {given.bias!r}")
    if kind == "drift" and values["rate"] == 0.0:
        raise ValueError(f"{owner}.rate must be nonzero for kind 'drift', got {given.rate!r}")


def query_time(name: str, value: Any) -> float:
    """A query time (s): a finite real number.

    Raises:
        ValueError: Naming ``time.name`` and the value.
    """
    return field_real("time", name, value)


def dict_keys(owner: str, d: Any, required: set[str], allowed: set[str]) -> None:
    """Check that ``d`` is a mapping with every ``required`` key and none outside ``allowed``.

    Raises:
        ValueError: For a non-mapping, unknown or missing keys, naming ``owner.from_dict``.
    """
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


def link_lengths(owner: str, value: Any) -> tuple[float, float]:
    """A pair of positive finite link lengths (m).

    Raises:
        ValueError: Naming ``owner.link_lengths`` and the value.
    """
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        raise ValueError(f"{owner}.link_lengths must be a pair (l1, l2), got {value!r}")
    if len(value) != 2:
        raise ValueError(f"{owner}.link_lengths must be a pair (l1, l2), got {value!r}")
    out = (
        field_real(owner, "link_lengths[0]", value[0]),
        field_real(owner, "link_lengths[1]", value[1]),
    )
    if out[0] <= 0.0 or out[1] <= 0.0:
        raise ValueError(f"{owner}.link_lengths must be positive, got {value!r}")
    return out
