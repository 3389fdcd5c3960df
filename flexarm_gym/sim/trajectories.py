"""Reference trajectories for the clamped joint angles theta_c.

A reference is a small picklable object that maps time (s) to the desired clamped angles
(rad) and their rates (rad/s). The default is the paper's trajectory (21):
``theta_c,des(t) = (2 sin(0.1 pi t), 2 sin(0.2 pi t))``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np


def _pair(name: str, value: Any) -> tuple[float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 2)
    if arr.size != 2 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be two finite numbers (one per joint), got {value!r}")
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class SinusoidReference:
    """theta_c,des,i(t) = offset_i + amplitude_i sin(2 pi frequency_i t + phase_i).

    Attributes:
        amplitude: Amplitudes per joint (rad).
        frequency: Frequencies per joint (Hz).
        phase: Phases per joint (rad).
        offset: Offsets per joint (rad).
    """

    amplitude: tuple[float, float] = (2.0, 2.0)
    frequency: tuple[float, float] = (0.05, 0.1)
    phase: tuple[float, float] = (0.0, 0.0)
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency", "phase", "offset"):
            object.__setattr__(self, name, _pair(f"SinusoidReference.{name}", getattr(self, name)))
        if min(self.frequency) < 0:
            raise ValueError(f"SinusoidReference.frequency must be >= 0, got {self.frequency}")

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired clamped angles (rad) and rates (rad/s) at time ``t`` (s), each (2,)."""
        w = 2 * np.pi * np.array(self.frequency)
        arg = w * t + np.array(self.phase)
        amp = np.array(self.amplitude)
        return np.array(self.offset) + amp * np.sin(arg), amp * w * np.cos(arg)


@dataclass(frozen=True)
class ConstantReference:
    """A constant set point (regulation task).

    Attributes:
        angles: Desired clamped angles (rad).
    """

    angles: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles", _pair("ConstantReference.angles", self.angles))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Desired clamped angles (rad) and rates (rad/s) at time ``t`` (s), each (2,)."""
        return np.array(self.angles), np.zeros(2)


def paper_reference() -> SinusoidReference:
    """The paper's trajectory (21): (2 sin(0.1 pi t), 2 sin(0.2 pi t))."""
    return SinusoidReference(amplitude=(2.0, 2.0), frequency=(0.05, 0.1))


_KINDS = {"sinusoid": SinusoidReference, "constant": ConstantReference}


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def make_reference(spec: Any) -> SinusoidReference | ConstantReference:
    """Build a reference from itself, None (the paper's), or a dict ``{"kind": ..., **fields}``.

    A dict without ``kind`` whose keys are fields of one kind (the form ``EnvSpec.to_json``
    writes for a reference object) is that kind.

    Any object with ``__call__(t) -> (angles (2,), rates (2,))`` is accepted as it is.
    """
    if spec is None:
        return paper_reference()
    if isinstance(spec, dict):
        fields = dict(spec)
        kind = fields.pop("kind", None)
        if kind is None and fields:
            # EnvSpec.to_json writes a reference object as the dict of its fields (no kind):
            # the field names tell which kind it was.
            kind = next((k for k, cls in _KINDS.items() if set(fields) <= _field_names(cls)), None)
        if kind not in _KINDS:
            raise ValueError(f"reference kind must be one of {sorted(_KINDS)}, got {kind!r}")
        try:
            return _KINDS[kind](**fields)
        except TypeError as err:
            raise ValueError(f"bad fields for a {kind} reference: {sorted(fields)}") from err
    if callable(spec):
        return spec
    raise ValueError(f"reference must be None, a dict or a callable, got {spec!r}")
