"""Actuator faults: what a motor delivers instead of the torque commanded."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from flexarm_gym.validation import (
    dict_keys,
    field_choice,
    field_index,
    field_real,
    field_window,
    kind_fields,
    query_time,
)

__all__ = ["FAULT_KINDS", "ActuatorFault"]

FAULT_KINDS: tuple[str, ...] = (
    "effectiveness",
    "bias",
    "stuck",
    "total_loss",
    "drift",
    "intermittent",
)
"""Actuator fault kinds understood by :class:`ActuatorFault`."""


# Tolerance, in periods, when locating t within an intermittent fault's cycle: t - start is
# computed by the caller from accumulated substeps, so a time meant to fall exactly on a period
# boundary may land a few ulps before it. Snapping keeps the on/off pattern aligned with
# [start + k*period, start + k*period + duty*period) as written.
_PHASE_TOL = 1e-9


# Which optional parameters each kind reads. A parameter a kind does not read must keep its
# default: ActuatorFault(kind="bias", effectiveness=0.5) is far more likely a mistake than an
# intention, and silently ignoring it would produce a scenario unlike the one written down.
_FAULT_PARAMS: dict[str, frozenset[str]] = {
    "effectiveness": frozenset({"effectiveness"}),
    "bias": frozenset({"bias"}),
    "stuck": frozenset({"value"}),
    "total_loss": frozenset(),
    "drift": frozenset({"rate", "bias"}),
    "intermittent": frozenset({"effectiveness", "period", "duty"}),
}
_FAULT_DEFAULTS: dict[str, Any] = {
    "effectiveness": 1.0,
    "bias": 0.0,
    "rate": 0.0,
    "value": None,
    "period": 1.0,
    "duty": 0.5,
}


@dataclass(frozen=True)
class ActuatorFault:
    """A fault of one motor: the torque it delivers differs from the torque commanded.

    With ``u_c`` the torque commanded to (or, when several faults act on the joint, delivered
    by the faults listed before this one) the motor, the delivered torque while the fault acts is

    * ``"effectiveness"``: ``effectiveness * u_c`` (the paper's loss of effectiveness:
      ``effectiveness=0.1`` is a 90 % loss);
    * ``"bias"``: ``u_c + bias``;
    * ``"stuck"`` (lock-in-place): the constant ``value``, or, if ``value`` is None, the torque
      delivered at onset (latched by :class:`FaultRuntime`);
    * ``"total_loss"``: 0;
    * ``"drift"`` (incipient fault): ``u_c + rate * (t - start)``, the added term clipped to
      ``[-|bias|, |bias|]`` when ``bias != 0``;
    * ``"intermittent"``: ``effectiveness * u_c`` during the on-part of each period,
      ``[start + k*period, start + k*period + duty*period)``, and ``u_c`` otherwise.

    The fault acts on ``[start, end)``; ``end=None`` makes it permanent. Parameters a kind does
    not use must be left at their defaults. Ints are accepted for float fields and stored as
    floats.

    Attributes:
        joint: Faulty joint, 1 or 2.
        start: Onset time, s, >= 0.
        kind: One of :data:`FAULT_KINDS`.
        end: End time, s, > start, or None for a permanent fault.
        effectiveness: Delivered fraction in [0, 1] ("effectiveness", "intermittent").
        bias: Added torque, N m, nonzero ("bias"); magnitude cap of the drift, N m, 0 for none
            ("drift").
        rate: Drift rate, N m/s, nonzero ("drift").
        value: Locked torque, N m, or None for the torque delivered at onset ("stuck").
        period: Cycle length, s, > 0 ("intermittent").
        duty: Fraction of each period during which the fault is on, in (0, 1] ("intermittent").

    Raises:
        ValueError: If a field has the wrong type, is not finite, is out of range, or is set
            for a kind that does not use it; the message names the field and the value.
    """

    joint: int
    start: float
    kind: str = "effectiveness"
    end: float | None = None
    effectiveness: float = 1.0
    bias: float = 0.0
    rate: float = 0.0
    value: float | None = None
    period: float = 1.0
    duty: float = 0.5

    def __post_init__(self) -> None:
        owner = "ActuatorFault"
        kind = field_choice(owner, "kind", self.kind, FAULT_KINDS)
        joint = field_index(owner, "joint", self.joint)
        start, end = field_window(owner, self.start, self.end)
        effectiveness = field_real(owner, "effectiveness", self.effectiveness)
        bias = field_real(owner, "bias", self.bias)
        rate = field_real(owner, "rate", self.rate)
        value = None if self.value is None else field_real(owner, "value", self.value)
        period = field_real(owner, "period", self.period)
        duty = field_real(owner, "duty", self.duty)

        params = {
            "effectiveness": effectiveness,
            "bias": bias,
            "rate": rate,
            "value": value,
            "period": period,
            "duty": duty,
        }
        kind_fields(owner, kind, params, _FAULT_PARAMS, _FAULT_DEFAULTS, self)
        used = _FAULT_PARAMS[kind]
        if "effectiveness" in used and not 0.0 <= effectiveness <= 1.0:
            raise ValueError(f"{owner}.effectiveness must be in [0, 1], got {self.effectiveness!r}")
        if "period" in used and period <= 0.0:
            raise ValueError(f"{owner}.period must be > 0, got {self.period!r}")
        if "duty" in used and not 0.0 < duty <= 1.0:
            raise ValueError(f"{owner}.duty must be in (0, 1], got {self.duty!r}")

        # Normalize the stored types (ints -> floats, numpy scalars -> Python) so that equality,
        # hashing and JSON output do not depend on how the fault was built.
        object.__setattr__(self, "joint", joint)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        for name, val in params.items():
            object.__setattr__(self, name, val)

    def in_window(self, t: float) -> bool:
        """Whether ``t`` lies in the fault's window ``[start, end)``.

        Args:
            t: Time, s.

        Returns:
            True if ``start <= t < end`` (``end=None``: no upper bound).
        """
        return self.start <= t and (self.end is None or t < self.end)

    def is_active(self, t: float) -> bool:
        """Whether the fault alters the delivered torque at ``t``.

        Same as :meth:`in_window`, except that an intermittent fault is active only during the
        on-part of its cycle.

        Args:
            t: Time, s.

        Returns:
            True if the fault acts at ``t``.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = query_time("t", t)
        if not self.in_window(t):
            return False
        if self.kind != "intermittent":
            return True
        return self._intermittent_on(t)

    def _intermittent_on(self, t: float) -> bool:
        """On-part test of an intermittent fault, for ``t`` already known to be in the window."""
        if self.duty >= 1.0:
            return True
        cycles = (t - self.start) / self.period
        frac = cycles - math.floor(cycles + _PHASE_TOL)
        return frac < self.duty - _PHASE_TOL

    def to_dict(self) -> dict[str, Any]:
        """Return the fault as a JSON-compatible dict with every field.

        Returns:
            A dict that :meth:`from_dict` turns back into an equal fault.
        """
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActuatorFault:
        """Build a fault from a dict such as :meth:`to_dict` returns.

        Args:
            d: Mapping with keys ``joint`` and ``start`` and optionally any other field.

        Returns:
            The validated fault.

        Raises:
            ValueError: If ``d`` is not a mapping, lacks ``joint`` or ``start``, has unknown
                keys (named in the message), or holds invalid values.
        """
        names = {f.name for f in fields(cls)}
        dict_keys("ActuatorFault", d, {"joint", "start"}, names)
        return cls(**d)
