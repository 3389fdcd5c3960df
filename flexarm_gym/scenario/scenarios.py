"""Actuator faults, external contacts and the scenarios that combine them.

This module describes *what goes wrong* during an episode of the flexible arm, independently
of the dynamics: which motor stops delivering the torque it is commanded (and how), and where,
when and how hard the environment pushes on a link. It implements the events of the case studies
of Gaz, Cristofaro, De Luca, "Detection and isolation of actuator faults and collisions for a
flexible robot arm" (:func:`paper_case`), and a seeded generator of random ones for training and
evaluation (:class:`ScenarioDistribution`).

Conventions (those of the paper): joints and links are numbered 1 and 2; times are in s,
torques in N m, forces in N, expressed in the world frame and exerted by the environment *on*
the robot; a contact position is the arc length in m along its link, measured from the link's
joint. Every time window is half-open, ``[start, end)``.

Design:

* :class:`ActuatorFault`, :class:`Contact` and :class:`Scenario` are frozen, validated value
  objects: invalid parameters raise :class:`ValueError` naming the field and the bad value at
  construction, so a scenario that exists is a scenario that makes sense. They round-trip
  exactly through plain dicts and JSON (``from_dict(to_dict(x)) == x``), which lets scenarios
  be logged next to results and replayed.
* A stuck (lock-in-place) fault with no explicit value holds the torque delivered at its onset,
  which is state. That state lives in :class:`FaultRuntime`, not in the scenario, so one
  scenario can drive many environments and be reset without copying.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from flexarm_gym.validation import nonnegative_number, positive_number, real_number

__all__ = [
    "CONTACT_PROFILES",
    "FAULT_KINDS",
    "PAPER_CASES",
    "SENSORS",
    "SENSOR_FAULT_KINDS",
    "ActuatorFault",
    "Contact",
    "FaultRuntime",
    "Scenario",
    "ScenarioDistribution",
    "SensorFault",
    "paper_case",
]

FAULT_KINDS: tuple[str, ...] = (
    "effectiveness",
    "bias",
    "stuck",
    "total_loss",
    "drift",
    "intermittent",
)
"""Actuator fault kinds understood by :class:`ActuatorFault`."""

CONTACT_PROFILES: tuple[str, ...] = ("constant", "ramp", "half_sine")
"""Time profiles of a contact force understood by :class:`Contact`."""

# Tolerance, in periods, when locating t within an intermittent fault's cycle: t - start is
# computed by the caller from accumulated substeps, so a time meant to fall exactly on a period
# boundary may land a few ulps before it. Snapping keeps the on/off pattern aligned with
# [start + k*period, start + k*period + duty*period) as written.
_PHASE_TOL = 1e-9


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


# --------------------------------------------------------------------------------------------
# Actuator faults
# --------------------------------------------------------------------------------------------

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
        kind = _choice(owner, "kind", self.kind, FAULT_KINDS)
        joint = _index(owner, "joint", self.joint)
        start = _real(owner, "start", self.start)
        if start < 0.0:
            raise ValueError(f"{owner}.start must be >= 0, got {self.start!r}")
        end = None
        if self.end is not None:
            end = _real(owner, "end", self.end)
            if end <= start:
                raise ValueError(
                    f"{owner}.end must be > start ({start!r}) or None, got {self.end!r}"
                )
        effectiveness = _real(owner, "effectiveness", self.effectiveness)
        bias = _real(owner, "bias", self.bias)
        rate = _real(owner, "rate", self.rate)
        value = None if self.value is None else _real(owner, "value", self.value)
        period = _real(owner, "period", self.period)
        duty = _real(owner, "duty", self.duty)

        params = {
            "effectiveness": effectiveness,
            "bias": bias,
            "rate": rate,
            "value": value,
            "period": period,
            "duty": duty,
        }
        used = _FAULT_PARAMS[kind]
        for name, default in _FAULT_DEFAULTS.items():
            if name not in used and params[name] != default:
                users = sorted(k for k, v in _FAULT_PARAMS.items() if name in v)
                raise ValueError(
                    f"{owner}.{name} is not used by kind {kind!r} (only by {users}); "
                    f"leave it at {default!r}, got {getattr(self, name)!r}"
                )
        if "effectiveness" in used and not 0.0 <= effectiveness <= 1.0:
            raise ValueError(f"{owner}.effectiveness must be in [0, 1], got {self.effectiveness!r}")
        if kind == "bias" and bias == 0.0:
            raise ValueError(f"{owner}.bias must be nonzero for kind 'bias', got {self.bias!r}")
        if kind == "drift" and rate == 0.0:
            raise ValueError(f"{owner}.rate must be nonzero for kind 'drift', got {self.rate!r}")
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
        t = _time("t", t)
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
        _check_keys("ActuatorFault", d, {"joint", "start"}, names)
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Contacts
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Contact:
    """An external force applied by the environment on a point of one link.

    The force on ``[start, end)`` is ``F * g(t)`` with ``F`` the peak world-frame force and

    * ``"constant"``: ``g = 1``;
    * ``"ramp"``: ``g = (t - start) / (end - start)``, a push that builds up from 0;
    * ``"half_sine"``: ``g = sin(pi (t - start) / (end - start))``, an impact-like pulse with
      its peak at mid-window;

    and zero outside. A contact always ends (use a large ``end`` for "until the end of the
    episode"), so that every profile is defined. Whether ``position`` lies on the link depends
    on the arm, and is checked by :meth:`Scenario.validate_for_arm`, not here.

    Attributes:
        link: Link touched, 1 or 2.
        position: Arc length of the contact point along the link from its joint, m, >= 0.
        start: Start time, s, >= 0.
        end: End time, s, > start, finite.
        force: Peak force (Fx, Fy) on the robot in the world frame, N, not both zero.
        profile: One of :data:`CONTACT_PROFILES`.

    Raises:
        ValueError: If a field has the wrong type, is not finite or is out of range; the
            message names the field and the value.
    """

    link: int
    position: float
    start: float
    end: float
    force: tuple[float, float]
    profile: str = "constant"

    def __post_init__(self) -> None:
        owner = "Contact"
        link = _index(owner, "link", self.link)
        position = _real(owner, "position", self.position)
        if position < 0.0:
            raise ValueError(f"{owner}.position must be >= 0, got {self.position!r}")
        start = _real(owner, "start", self.start)
        if start < 0.0:
            raise ValueError(f"{owner}.start must be >= 0, got {self.start!r}")
        end = _real(owner, "end", self.end)
        if end <= start:
            raise ValueError(f"{owner}.end must be > start ({start!r}), got {self.end!r}")
        force = self.force
        # A string or a mapping has a len() too; only a genuine 2-sequence of numbers is a force.
        if isinstance(force, np.ndarray):
            force = force.tolist()
        if isinstance(force, (str, bytes, Mapping)) or not isinstance(force, Sequence):
            raise ValueError(f"{owner}.force must be a pair (Fx, Fy) of numbers, got {force!r}")
        if len(force) != 2:
            raise ValueError(f"{owner}.force must have 2 components, got {self.force!r}")
        fx = _real(owner, "force[0]", force[0])
        fy = _real(owner, "force[1]", force[1])
        if fx == 0.0 and fy == 0.0:
            # Like a zero bias: it would mark the link as in contact while nothing touches it.
            raise ValueError(f"{owner}.force must be nonzero, got {self.force!r}")
        profile = _choice(owner, "profile", self.profile, CONTACT_PROFILES)

        object.__setattr__(self, "link", link)
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        object.__setattr__(self, "force", (fx, fy))
        object.__setattr__(self, "profile", profile)

    def is_active(self, t: float) -> bool:
        """Whether ``t`` lies in the contact's window ``[start, end)``.

        The ramp and half-sine profiles are zero at exactly ``t = start``; the contact still
        counts as active there, since the link is being touched from that instant.

        Args:
            t: Time, s.

        Returns:
            True if ``start <= t < end``.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = _time("t", t)
        return self.start <= t < self.end

    def profile_value(self, t: float) -> float:
        """Return the profile factor ``g(t)`` in [0, 1] (0 outside the window).

        Args:
            t: Time, s.

        Returns:
            The fraction of the peak force applied at ``t``.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = _time("t", t)
        if not self.start <= t < self.end:
            return 0.0
        if self.profile == "constant":
            return 1.0
        frac = (t - self.start) / (self.end - self.start)
        if self.profile == "ramp":
            return frac
        return math.sin(math.pi * frac)

    def force_at(self, t: float) -> np.ndarray:
        """Return the world-frame force on the robot at ``t``.

        Args:
            t: Time, s.

        Returns:
            A new (2,) float64 array, zero outside the window.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        g = self.profile_value(t)
        return np.array([g * self.force[0], g * self.force[1]], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """Return the contact as a JSON-compatible dict with every field.

        Returns:
            A dict (``force`` as a 2-element list) that :meth:`from_dict` turns back into an
            equal contact.
        """
        d: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        d["force"] = list(self.force)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Contact:
        """Build a contact from a dict such as :meth:`to_dict` returns.

        Args:
            d: Mapping with keys ``link``, ``position``, ``start``, ``end``, ``force`` and
                optionally ``profile``.

        Returns:
            The validated contact.

        Raises:
            ValueError: If ``d`` is not a mapping, lacks a required key, has unknown keys
                (named in the message), or holds invalid values.
        """
        names = {f.name for f in fields(cls)}
        _check_keys("Contact", d, names - {"profile"}, names)
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Sensor faults
# --------------------------------------------------------------------------------------------

SENSORS: tuple[str, ...] = ("theta_1", "theta_2", "theta_1_rate", "theta_2_rate", "y_tip")
"""The Flexarm's sensors, in the order of the env's measurements (theta_c1, theta_c2, their
rates, y_tip): the motor encoders, the motor velocity readings and the tip sensor."""

SENSOR_FAULT_KINDS: tuple[str, ...] = ("bias", "drift", "freeze", "dropout", "noise_burst")
"""Sensor fault kinds understood by :class:`SensorFault`."""

# Which optional parameters each sensor fault kind reads (the others must keep their defaults).
_SENSOR_PARAMS: dict[str, frozenset[str]] = {
    "bias": frozenset({"bias"}),
    "drift": frozenset({"rate", "bias"}),
    "freeze": frozenset(),
    "dropout": frozenset({"dropout_rate", "seed"}),
    "noise_burst": frozenset({"std", "seed"}),
}
_SENSOR_DEFAULTS: dict[str, Any] = {
    "bias": 0.0,
    "rate": 0.0,
    "std": 0.0,
    "dropout_rate": 1.0,
    "seed": 0,
}


@dataclass(frozen=True)
class SensorFault:
    """A fault of one sensor: what it reads differs from what it measures.

    With ``y`` the reading the sensor would give (noisy and quantized as the env's measurement
    model says, or the reading left by the faults listed before this one on the same sensor),
    the reading while the fault acts, on ``[start, end)``, is

    * ``"bias"``: ``y + bias``;
    * ``"drift"``: ``y + rate * (t - start)``, the added term clipped to ``[-|bias|, |bias|]``
      when ``bias != 0``;
    * ``"freeze"``: the sensor's last reading before ``start`` (its reading at ``start`` when
      the fault starts with the episode), held;
    * ``"dropout"``: the reading is missing, and the sensor's interface *holds* its last
      reading (the previous sample's), at every sample of the window (``dropout_rate=1``) or
      at each sample with probability ``dropout_rate``, drawn from ``seed`` and the sample's
      index (so an episode replays exactly, in the single and the vector env alike). Held, not
      NaN: a sample-and-hold is what a sensor bus gives a controller when a frame is lost, and
      a NaN would poison the momentum residual's and the observer's recursions for the rest of
      the episode;
    * ``"noise_burst"``: ``y + std * w`` with ``w`` standard normal white noise, drawn from
      ``seed`` and the sample's index.

    Units are those of the sensor: rad for the encoders and the tip sensor, rad/s for the
    velocity readings (``rate`` in units per s). ``end=None`` makes the fault permanent.

    Attributes:
        sensor: One of :data:`SENSORS`.
        start: Onset time, s, >= 0.
        kind: One of :data:`SENSOR_FAULT_KINDS`.
        end: End time, s, > start, or None for a permanent fault.
        bias: Added offset, nonzero ("bias"); magnitude cap of the drift, 0 for none ("drift").
        rate: Drift rate, nonzero ("drift").
        std: Standard deviation of the burst's noise, > 0 ("noise_burst").
        dropout_rate: Probability that a sample is lost, in (0, 1] ("dropout").
        seed: Seed of the random draws, an int >= 0 ("dropout", "noise_burst").

    Raises:
        ValueError: If a field has the wrong type, is not finite, is out of range, or is set
            for a kind that does not use it; the message names the field and the value.
    """

    sensor: str
    start: float
    kind: str = "bias"
    end: float | None = None
    bias: float = 0.0
    rate: float = 0.0
    std: float = 0.0
    dropout_rate: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        owner = "SensorFault"
        _choice(owner, "sensor", self.sensor, SENSORS)
        kind = _choice(owner, "kind", self.kind, SENSOR_FAULT_KINDS)
        start = nonnegative_number(f"{owner}.start", self.start)
        end = None
        if self.end is not None:
            end = real_number(f"{owner}.end", self.end)
            if end <= start:
                raise ValueError(
                    f"{owner}.end must be > start ({start!r}) or None, got {self.end!r}"
                )
        params: dict[str, Any] = {
            "bias": real_number(f"{owner}.bias", self.bias),
            "rate": real_number(f"{owner}.rate", self.rate),
            "std": real_number(f"{owner}.std", self.std),
            "dropout_rate": real_number(f"{owner}.dropout_rate", self.dropout_rate),
        }
        seed = self.seed
        if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
            raise ValueError(f"{owner}.seed must be an int >= 0, got {seed!r}")
        if not 0 <= int(seed) < 2**63:
            raise ValueError(f"{owner}.seed must be an int in [0, 2**63), got {seed!r}")
        params["seed"] = int(seed)
        used = _SENSOR_PARAMS[kind]
        for name, default in _SENSOR_DEFAULTS.items():
            if name not in used and params[name] != default:
                users = sorted(k for k, v in _SENSOR_PARAMS.items() if name in v)
                raise ValueError(
                    f"{owner}.{name} is not used by kind {kind!r} (only by {users}); "
                    f"leave it at {default!r}, got {getattr(self, name)!r}"
                )
        if kind == "bias" and params["bias"] == 0.0:
            raise ValueError(f"{owner}.bias must be nonzero for kind 'bias', got {self.bias!r}")
        if kind == "drift" and params["rate"] == 0.0:
            raise ValueError(f"{owner}.rate must be nonzero for kind 'drift', got {self.rate!r}")
        if kind == "noise_burst":
            positive_number(f"{owner}.std", params["std"])
        if kind == "dropout" and not 0.0 < params["dropout_rate"] <= 1.0:
            raise ValueError(f"{owner}.dropout_rate must be in (0, 1], got {self.dropout_rate!r}")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        for name, val in params.items():
            object.__setattr__(self, name, val)

    @property
    def index(self) -> int:
        """The sensor's row in the measurements (theta_c1, theta_c2, rate1, rate2, y_tip)."""
        return SENSORS.index(self.sensor)

    def in_window(self, t: float) -> bool:
        """Whether ``t`` lies in the fault's window ``[start, end)``."""
        return self.start <= t and (self.end is None or t < self.end)

    def to_dict(self) -> dict[str, Any]:
        """Return the fault as a JSON-compatible dict with every field."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SensorFault:
        """Build a sensor fault from a dict such as :meth:`to_dict` returns.

        Raises:
            ValueError: If ``d`` is not a mapping, lacks ``sensor`` or ``start``, has unknown
                keys (named in the message), or holds invalid values.
        """
        names = {f.name for f in fields(cls)}
        _check_keys("SensorFault", d, {"sensor", "start"}, names)
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Scenarios
# --------------------------------------------------------------------------------------------


def _coerce_items(owner: str, name: str, items: Any, cls: type) -> tuple:
    """Turn a list/tuple of ``cls`` instances or dicts into a tuple of ``cls`` instances."""
    if isinstance(items, (str, bytes, Mapping)) or not isinstance(items, (list, tuple)):
        raise ValueError(
            f"{owner}.{name} must be a list or tuple of {cls.__name__} or dicts, got {items!r}"
        )
    out = []
    for i, item in enumerate(items):
        if isinstance(item, cls):
            out.append(item)
        elif isinstance(item, Mapping):
            try:
                out.append(cls.from_dict(item))
            except ValueError as exc:
                raise ValueError(f"{owner}.{name}[{i}]: {exc}") from exc
        else:
            raise ValueError(
                f"{owner}.{name}[{i}] must be a {cls.__name__} or a dict, got {item!r}"
            )
    return tuple(out)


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


@dataclass(frozen=True)
class Scenario:
    """The actuator faults and contacts of one episode: an immutable, serializable value.

    Faults on the same joint compose in list order (each acts on the torque delivered by the
    ones before it). Lists are accepted for ``faults`` and ``contacts`` and stored as tuples;
    their items may be dicts in the :meth:`ActuatorFault.to_dict` / :meth:`Contact.to_dict`
    form. Scenarios compare by value and are hashable.

    Attributes:
        faults: Actuator faults, in composition order.
        contacts: External contacts.
        name: Free-form label, e.g. ``"paper_case_1"``.
        sensor_faults: Sensor faults (:class:`SensorFault`), composed in list order on the
            same sensor; applied by the env's measurement model
            (:mod:`flexarm_gym.sim.measurement`).

    Raises:
        ValueError: If an item is neither the right object nor a valid dict, or ``name`` is
            not a string.
    """

    faults: tuple[ActuatorFault, ...] = ()
    contacts: tuple[Contact, ...] = ()
    name: str = ""
    sensor_faults: tuple[SensorFault, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "faults", _coerce_items("Scenario", "faults", self.faults, ActuatorFault)
        )
        object.__setattr__(
            self, "contacts", _coerce_items("Scenario", "contacts", self.contacts, Contact)
        )
        object.__setattr__(
            self,
            "sensor_faults",
            _coerce_items("Scenario", "sensor_faults", self.sensor_faults, SensorFault),
        )
        if not isinstance(self.name, str):
            raise ValueError(f"Scenario.name must be a str, got {self.name!r}")

    # -- queries -----------------------------------------------------------------------------

    def fault_active(self, t: float) -> np.ndarray:
        """Which joints have a fault acting at ``t``.

        Args:
            t: Time, s.

        Returns:
            (2,) bool array, entry j-1 for joint j; an intermittent fault counts only during
            the on-part of its cycle.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = _time("t", t)
        out = np.zeros(2, dtype=bool)
        for f in self.faults:
            if f.is_active(t):
                out[f.joint - 1] = True
        return out

    def sensor_fault_active(self, t: float) -> np.ndarray:
        """Which sensors (:data:`SENSORS` order) have a fault acting at ``t``: (5,) bool.

        A dropout fault counts over its whole window, whether or not a sample is lost.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = _time("t", t)
        out = np.zeros(len(SENSORS), dtype=bool)
        for f in self.sensor_faults:
            if f.in_window(t):
                out[f.index] = True
        return out

    def contact_active(self, t: float) -> np.ndarray:
        """Which links are in contact at ``t`` (some contact's window contains ``t``).

        Args:
            t: Time, s.

        Returns:
            (2,) bool array, entry j-1 for link j.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = _time("t", t)
        out = np.zeros(2, dtype=bool)
        for c in self.contacts:
            if c.is_active(t):
                out[c.link - 1] = True
        return out

    def contact_loads(self, t: float) -> list[tuple[int, float, np.ndarray]]:
        """Return the loads of the contacts active at ``t``, for the dynamics.

        Args:
            t: Time, s.

        Returns:
            One ``(link, position, F)`` per active contact, in list order, with ``F`` a new
            (2,) float64 array: the world-frame force on the robot at ``t``.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = _time("t", t)
        return [(c.link, c.position, c.force_at(t)) for c in self.contacts if c.is_active(t)]

    def onset_time(self) -> float | None:
        """Return the earliest start of any fault or contact, or None for an empty scenario.

        Returns:
            The first event time, s, or None.
        """
        starts = [f.start for f in (*self.faults, *self.contacts, *self.sensor_faults)]
        return min(starts) if starts else None

    def validate_for_arm(self, link_lengths: tuple[float, float]) -> None:
        """Check that every contact point lies on its link.

        Args:
            link_lengths: (l1, l2), m, positive.

        Raises:
            ValueError: If ``link_lengths`` is invalid or a contact's position exceeds its
                link's length.
        """
        lengths = _link_lengths("validate_for_arm", link_lengths)
        for i, c in enumerate(self.contacts):
            length = lengths[c.link - 1]
            if c.position > length:
                raise ValueError(
                    f"Scenario.contacts[{i}].position {c.position!r} exceeds the length "
                    f"{length!r} of link {c.link}"
                )

    # -- serialization -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Return the scenario as a JSON-compatible dict.

        Returns:
            ``{"name": ..., "faults": [...], "contacts": [...], "sensor_faults": [...]}`` with
            every field of every item, which :meth:`from_dict` turns back into an equal
            scenario.
        """
        return {
            "name": self.name,
            "faults": [f.to_dict() for f in self.faults],
            "contacts": [c.to_dict() for c in self.contacts],
            "sensor_faults": [f.to_dict() for f in self.sensor_faults],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scenario:
        """Build a scenario from a dict such as :meth:`to_dict` returns.

        Args:
            d: Mapping with optional keys ``name``, ``faults``, ``contacts`` and
                ``sensor_faults``.

        Returns:
            The validated scenario.

        Raises:
            ValueError: If ``d`` is not a mapping, has unknown keys (named in the message), or
                holds invalid items.
        """
        _check_keys("Scenario", d, set(), {"name", "faults", "contacts", "sensor_faults"})
        return cls(
            faults=d.get("faults", ()),
            contacts=d.get("contacts", ()),
            name=d.get("name", ""),
            sensor_faults=d.get("sensor_faults", ()),
        )

    def to_json(self) -> str:
        """Return the scenario as a JSON string (the :meth:`to_dict` form).

        Returns:
            Strict JSON (no NaN or Infinity tokens).
        """
        return json.dumps(self.to_dict(), allow_nan=False)

    @classmethod
    def from_json(cls, s: str) -> Scenario:
        """Build a scenario from a string such as :meth:`to_json` returns.

        Args:
            s: JSON text of an object in the :meth:`to_dict` form.

        Returns:
            The validated scenario.

        Raises:
            ValueError: If ``s`` is not a string of valid JSON, or describes an invalid
                scenario.
        """
        if not isinstance(s, (str, bytes, bytearray)):
            raise ValueError(f"Scenario.from_json expects a JSON string, got {s!r}")
        try:
            d = json.loads(s)
        except json.JSONDecodeError as exc:
            raise ValueError(f"Scenario.from_json: invalid JSON ({exc})") from exc
        except RecursionError:
            raise ValueError("Scenario.from_json: invalid JSON (nested too deeply)") from None
        return cls.from_dict(d)


# --------------------------------------------------------------------------------------------
# Runtime application of faults
# --------------------------------------------------------------------------------------------


class FaultRuntime:
    """Applies a scenario's actuator faults to commanded torques, with the memory stuck faults need.

    Calls must come with nondecreasing ``t`` (the environment calls :meth:`delivered_torque`
    once per simulation substep) and :meth:`reset` must be called when the episode restarts: a
    stuck fault without an explicit value latches, at the first call with ``t >= start``, the
    torque delivered to it by the faults before it in the list, and holds it while it acts.

    Args:
        scenario: The scenario whose faults to apply (its contacts are ignored here).

    Raises:
        ValueError: If ``scenario`` is not a :class:`Scenario`.
    """

    def __init__(self, scenario: Scenario) -> None:
        if not isinstance(scenario, Scenario):
            raise ValueError(f"FaultRuntime needs a Scenario, got {scenario!r}")
        self._scenario = scenario
        # Group the faults per joint once, keeping their global indices for the latches; order
        # within a joint is list order, which is the composition order.
        self._by_joint: tuple[tuple[tuple[int, ActuatorFault], ...], ...] = tuple(
            tuple((i, f) for i, f in enumerate(scenario.faults) if f.joint == j) for j in (1, 2)
        )
        self._latched: list[float | None] = [None] * len(scenario.faults)
        self._last_t = -math.inf

    @property
    def scenario(self) -> Scenario:
        """The scenario applied."""
        return self._scenario

    def reset(self) -> None:
        """Forget latched stuck torques and the time of the last call (start of an episode)."""
        self._latched = [None] * len(self._scenario.faults)
        self._last_t = -math.inf

    def delivered_torque(self, t: float, u_commanded: np.ndarray) -> np.ndarray:
        """Return the torques the motors deliver at ``t`` when ``u_commanded`` is commanded.

        Args:
            t: Time, s; not smaller than at the previous call since :meth:`reset`.
            u_commanded: Commanded torques (u1, u2), N m, finite, shape (2,).

        Returns:
            A new (2,) float64 array of delivered torques.

        Raises:
            ValueError: If ``t`` is not finite or decreases, or ``u_commanded`` is not a finite
                array of shape (2,).
        """
        t = _time("t", t)
        if t < self._last_t:
            raise ValueError(
                f"FaultRuntime.delivered_torque: t went back from {self._last_t!r} to {t!r}; "
                "call reset() before replaying an episode"
            )
        try:
            u = np.array(u_commanded, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"u_commanded must be a finite array of shape (2,), got {u_commanded!r}"
            ) from exc
        if u.shape != (2,) or not np.isfinite(u).all():
            raise ValueError(
                f"u_commanded must be a finite array of shape (2,), got {u_commanded!r}"
            )
        self._last_t = t
        for j, joint_faults in enumerate(self._by_joint):
            if joint_faults:
                u[j] = self._apply(t, float(u[j]), joint_faults)
        return u

    def _apply(
        self, t: float, u: float, joint_faults: tuple[tuple[int, ActuatorFault], ...]
    ) -> float:
        """Compose the faults of one joint, in list order, on its commanded torque ``u``."""
        for i, f in joint_faults:
            if not f.in_window(t):
                continue
            kind = f.kind
            if kind == "effectiveness":
                u = f.effectiveness * u
            elif kind == "bias":
                u = u + f.bias
            elif kind == "stuck":
                if f.value is not None:
                    u = f.value
                else:
                    if self._latched[i] is None:
                        self._latched[i] = u
                    u = self._latched[i]
            elif kind == "total_loss":
                u = 0.0
            elif kind == "drift":
                extra = f.rate * (t - f.start)
                if f.bias != 0.0:
                    cap = abs(f.bias)
                    extra = min(max(extra, -cap), cap)
                u = u + extra
            elif kind == "intermittent":
                if f._intermittent_on(t):
                    u = f.effectiveness * u
            else:  # pragma: no cover - kinds are validated at construction
                raise AssertionError(kind)
        return u


# --------------------------------------------------------------------------------------------
# The paper's case studies
# --------------------------------------------------------------------------------------------


def paper_case(number: int) -> Scenario:
    """Return the events of one of the paper's four case studies.

    1. motor 1 loses 90 % of its effectiveness at t = 5 s;
    2. motor 2 loses 90 % of its effectiveness at t = 5 s;
    3. motor 1 delivers 80 % from t = 5 s, motor 2 delivers 80 % from t = 10 s;
    4. F = (1, 1) N at o1 (end of link 1, s = l1 = 0.3 m) during [10, 12) s, and at o2e (tip of
       the forearm, s = l2 = 0.7 m) during [25, 27) s.

    Args:
        number: Case number, 1 to 4.

    Returns:
        The scenario, named ``"paper_case_<number>"``.

    Raises:
        ValueError: If ``number`` is not an int in 1..4.
    """
    if (
        isinstance(number, (bool, np.bool_))
        or not isinstance(number, numbers.Integral)
        or int(number) not in (1, 2, 3, 4)
    ):
        raise ValueError(f"paper_case number must be 1, 2, 3 or 4, got {number!r}")
    number = int(number)
    name = f"paper_case_{number}"
    if number == 1:
        return Scenario(faults=(ActuatorFault(joint=1, start=5.0, effectiveness=0.1),), name=name)
    if number == 2:
        return Scenario(faults=(ActuatorFault(joint=2, start=5.0, effectiveness=0.1),), name=name)
    if number == 3:
        return Scenario(
            faults=(
                ActuatorFault(joint=1, start=5.0, effectiveness=0.8),
                ActuatorFault(joint=2, start=10.0, effectiveness=0.8),
            ),
            name=name,
        )
    return Scenario(
        contacts=(
            Contact(link=1, position=0.3, start=10.0, end=12.0, force=(1.0, 1.0)),
            Contact(link=2, position=0.7, start=25.0, end=27.0, force=(1.0, 1.0)),
        ),
        name=name,
    )


PAPER_CASES: tuple[Scenario, ...] = tuple(paper_case(k) for k in (1, 2, 3, 4))
"""The paper's four case studies, ``PAPER_CASES[k - 1] == paper_case(k)``."""


# --------------------------------------------------------------------------------------------
# Random scenarios
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScenarioDistribution:
    """Seeded generator of random fault/contact scenarios for training and evaluation.

    With probability ``p_fault_free`` a sample is empty. Otherwise it holds up to
    ``max_faults`` faults and up to ``max_contacts`` contacts (counts uniform, at least one
    event in total). Each fault draws a joint, a kind from ``fault_kinds``, an onset uniform in
    ``[earliest_onset, 0.8 * duration]``, an end (permanent with probability ``p_permanent``,
    otherwise ``onset + U(fault_duration_range)``) and its kind's parameters: effectiveness
    from ``effectiveness_range``; bias with magnitude from ``bias_range`` and a random sign;
    drift rate with magnitude from ``drift_rate_range`` and a random sign, capped with
    probability ``p_drift_capped`` at a magnitude from ``bias_range``; stuck faults lock in
    place (``value=None``); intermittent faults also draw a period and a duty cycle. Each
    contact draws a link, a position uniform in ``(0.05 l, l]``, an onset like the faults', a
    duration from ``contact_duration_range``, a direction uniform on the circle, a magnitude
    from ``force_range`` and a profile from ``contact_profiles``. Ranges are ``(low, high)``
    with ``low <= high``; lists are accepted and stored as tuples.

    Attributes:
        duration: Episode length, s; onsets are drawn up to 0.8 * duration.
        link_lengths: (l1, l2), m.
        max_faults: Largest number of faults in a sample.
        max_contacts: Largest number of contacts in a sample.
        fault_kinds: Kinds drawn from, uniformly.
        contact_profiles: Profiles drawn from, uniformly.
        p_fault_free: Probability of an empty scenario.
        earliest_onset: Earliest fault or contact onset, s.
        effectiveness_range: Delivered fraction, within [0, 1].
        bias_range: Bias magnitude (and drift cap), N m, low > 0.
        drift_rate_range: Drift rate magnitude, N m/s, low > 0.
        force_range: Peak contact force magnitude, N, low > 0.
        contact_duration_range: Contact duration, s, low > 0.
        p_permanent: Probability that a fault never ends.
        fault_duration_range: Duration of a non-permanent fault, s, low > 0.
        p_drift_capped: Probability that a drift has a magnitude cap.
        intermittent_period_range: Period of an intermittent fault, s, low > 0.
        intermittent_duty_range: Duty cycle of an intermittent fault, within (0, 1].
        max_sensor_faults: Largest number of sensor faults in a sample; 0 (the default)
            draws none, and then a seed gives the scenarios it gave without this option.
        sensor_fault_sensors: Sensors drawn from, uniformly (:data:`SENSORS`).
        sensor_fault_kinds: Sensor fault kinds drawn from, uniformly.
        sensor_bias_range: Bias magnitude (and drift cap) of a sensor fault, in the sensor's
            unit (rad or rad/s), low > 0; random sign.
        sensor_drift_rate_range: Drift rate magnitude of a sensor fault, per s, low > 0.
        sensor_noise_std_range: Std of a noise burst, in the sensor's unit, low > 0.
        sensor_dropout_rate_range: Probability that a sample is lost, within (0, 1].

    Each sensor fault draws a sensor, a kind, an onset and an end as the actuator faults do
    (``p_permanent``, ``fault_duration_range``) and its kind's parameters (a dropout or a
    noise burst also a seed).

    Raises:
        ValueError: If a field is invalid; the message names it and its value.
    """

    duration: float = 30.0
    link_lengths: tuple[float, float] = (0.3, 0.7)
    max_faults: int = 2
    max_contacts: int = 2
    fault_kinds: tuple[str, ...] = FAULT_KINDS
    contact_profiles: tuple[str, ...] = CONTACT_PROFILES
    p_fault_free: float = 0.1
    earliest_onset: float = 1.0
    effectiveness_range: tuple[float, float] = (0.0, 0.9)
    bias_range: tuple[float, float] = (0.2, 1.5)
    drift_rate_range: tuple[float, float] = (0.05, 0.5)
    force_range: tuple[float, float] = (0.5, 3.0)
    contact_duration_range: tuple[float, float] = (0.2, 3.0)
    p_permanent: float = 0.5
    fault_duration_range: tuple[float, float] = (1.0, 10.0)
    p_drift_capped: float = 0.5
    intermittent_period_range: tuple[float, float] = (0.2, 2.0)
    intermittent_duty_range: tuple[float, float] = (0.2, 0.8)
    max_sensor_faults: int = 0
    sensor_fault_sensors: tuple[str, ...] = SENSORS
    sensor_fault_kinds: tuple[str, ...] = SENSOR_FAULT_KINDS
    sensor_bias_range: tuple[float, float] = (0.005, 0.05)
    sensor_drift_rate_range: tuple[float, float] = (0.001, 0.01)
    sensor_noise_std_range: tuple[float, float] = (0.005, 0.05)
    sensor_dropout_rate_range: tuple[float, float] = (0.1, 1.0)

    def __post_init__(self) -> None:
        owner = "ScenarioDistribution"
        set_ = object.__setattr__  # frozen: normalized values are stored through object

        duration = _real(owner, "duration", self.duration)
        if duration <= 0.0:
            raise ValueError(f"{owner}.duration must be > 0, got {self.duration!r}")
        set_(self, "duration", duration)
        set_(self, "link_lengths", _link_lengths(owner, self.link_lengths))

        for name in ("max_faults", "max_contacts", "max_sensor_faults"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) or v < 0:
                raise ValueError(f"{owner}.{name} must be an int >= 0, got {v!r}")
            set_(self, name, int(v))

        for name, allowed, needed in (
            ("fault_kinds", FAULT_KINDS, self.max_faults > 0),
            ("contact_profiles", CONTACT_PROFILES, self.max_contacts > 0),
            ("sensor_fault_sensors", SENSORS, self.max_sensor_faults > 0),
            ("sensor_fault_kinds", SENSOR_FAULT_KINDS, self.max_sensor_faults > 0),
        ):
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
                raise ValueError(f"{owner}.{name} must be a list or tuple of str, got {v!r}")
            for item in v:
                _choice(owner, name, item, allowed)
            if len(set(v)) != len(v):
                raise ValueError(f"{owner}.{name} has duplicates, got {v!r}")
            if needed and not v:
                raise ValueError(f"{owner}.{name} must not be empty, got {v!r}")
            set_(self, name, tuple(v))

        for name in ("p_fault_free", "p_permanent", "p_drift_capped"):
            v = _real(owner, name, getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{owner}.{name} must be in [0, 1], got {getattr(self, name)!r}")
            set_(self, name, v)

        onset = _real(owner, "earliest_onset", self.earliest_onset)
        if not 0.0 <= onset <= 0.8 * duration:
            raise ValueError(
                f"{owner}.earliest_onset must be in [0, 0.8 * duration] = [0, {0.8 * duration!r}],"
                f" got {self.earliest_onset!r}"
            )
        set_(self, "earliest_onset", onset)

        # (name, smallest allowed low, whether low may equal that bound, largest allowed high)
        ranges = (
            ("effectiveness_range", 0.0, True, 1.0),
            ("bias_range", 0.0, False, math.inf),
            ("drift_rate_range", 0.0, False, math.inf),
            ("force_range", 0.0, False, math.inf),
            ("contact_duration_range", 0.0, False, math.inf),
            ("fault_duration_range", 0.0, False, math.inf),
            ("intermittent_period_range", 0.0, False, math.inf),
            ("intermittent_duty_range", 0.0, False, 1.0),
            ("sensor_bias_range", 0.0, False, math.inf),
            ("sensor_drift_rate_range", 0.0, False, math.inf),
            ("sensor_noise_std_range", 0.0, False, math.inf),
            ("sensor_dropout_rate_range", 0.0, False, 1.0),
        )
        for name, lo_bound, lo_closed, hi_bound in ranges:
            v = getattr(self, name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Sequence) or len(v) != 2:
                raise ValueError(f"{owner}.{name} must be a pair (low, high), got {v!r}")
            lo = _real(owner, f"{name}[0]", v[0])
            hi = _real(owner, f"{name}[1]", v[1])
            if lo > hi:
                raise ValueError(f"{owner}.{name} must have low <= high, got {v!r}")
            if (lo < lo_bound) if lo_closed else (lo <= lo_bound):
                bound = f">= {lo_bound}" if lo_closed else f"> {lo_bound}"
                raise ValueError(f"{owner}.{name} low must be {bound}, got {v!r}")
            if hi > hi_bound:
                raise ValueError(f"{owner}.{name} high must be <= {hi_bound}, got {v!r}")
            set_(self, name, (lo, hi))

    # -- serialization -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Return the distribution as a JSON-compatible dict of all its fields.

        Returns:
            ``{field: value}`` (tuples as lists), the form ``dataclasses.asdict`` and hence
            ``EnvSpec.to_json`` write, which :meth:`from_dict` turns back into an equal
            distribution.
        """
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in fields(self)
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ScenarioDistribution:
        """Build a distribution from a dict such as :meth:`to_dict` returns.

        Args:
            d: Mapping of field names to values; missing fields take their defaults.

        Returns:
            The validated distribution.

        Raises:
            ValueError: If ``d`` is not a mapping, has unknown keys (named in the message), or
                holds invalid values.
        """
        _check_keys("ScenarioDistribution", d, set(), {f.name for f in fields(cls)})
        return cls(**d)

    @classmethod
    def is_dict_form(cls, d: Mapping[str, Any]) -> bool:
        """Whether a non-empty mapping has only field names of a distribution.

        The keys of a :meth:`Scenario.to_dict` form (``name``, ``faults``, ``contacts``) are
        none of them, so a scenario spec given as a dict is read unambiguously.
        """
        return bool(d) and set(d) <= {f.name for f in fields(cls)}

    @classmethod
    def for_duration(cls, duration: float, **kwargs: Any) -> ScenarioDistribution:
        """The default distribution for episodes of ``duration`` s, at any length.

        Onsets from 1 s on (the default), or from a tenth of the episode when it is shorter
        than 10 s, so that a short run (a smoke test, ``--duration 1``) is valid too; for
        episodes of 10 s and more it is ``ScenarioDistribution(duration=duration)``.
        """
        duration = _real("ScenarioDistribution", "duration", duration)
        kwargs.setdefault("earliest_onset", min(1.0, 0.1 * duration))
        return cls(duration=duration, **kwargs)

    def validate_for_arm(self, link_lengths: tuple[float, float]) -> None:
        """Check that every contact this distribution can draw lies on the arm.

        Contacts are drawn along links of :attr:`link_lengths`; an arm with a shorter link
        would refuse some draws at a later reset, so refuse the distribution now.

        Args:
            link_lengths: The arm's (l1, l2), m, positive.

        Raises:
            ValueError: If a link of the distribution is longer than the arm's.
        """
        lengths = _link_lengths("validate_for_arm", link_lengths)
        for i, (mine, arm) in enumerate(zip(self.link_lengths, lengths, strict=True)):
            if mine > arm * (1.0 + 1e-12):
                raise ValueError(
                    f"ScenarioDistribution.link_lengths[{i}] = {mine!r} m exceeds the length "
                    f"{arm!r} m of link {i + 1} of the arm: contacts drawn beyond it would "
                    "be refused at a reset"
                )

    def sample(self, rng: np.random.Generator | int | None = None) -> Scenario:
        """Draw one scenario.

        Args:
            rng: A numpy Generator (advanced in place), or a seed for a new one (None: fresh
                OS entropy).

        Returns:
            A valid scenario whose contacts lie on the arm of ``link_lengths``, named
            ``"random"``.

        Raises:
            ValueError: If ``rng`` is neither a Generator, an int nor None.
        """
        return self._sample(_as_generator(rng), "random")

    def sample_many(self, n: int, seed: int) -> list[Scenario]:
        """Draw ``n`` scenarios reproducibly.

        Sample ``i`` comes from its own stream, spawned from ``seed``, so the result depends
        only on ``(n, seed)``, not on earlier calls, and ``sample_many(m, seed)`` is a prefix
        of ``sample_many(n, seed)`` for ``m <= n``.

        Args:
            n: Number of scenarios, >= 0.
            seed: Non-negative integer seed.

        Returns:
            The scenarios, named ``"random_<seed>_<i>"``.

        Raises:
            ValueError: If ``n`` or ``seed`` is not a non-negative int.
        """
        for name, v in (("n", n), ("seed", seed)):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral) or v < 0:
                raise ValueError(f"sample_many {name} must be an int >= 0, got {v!r}")
        children = np.random.SeedSequence(int(seed)).spawn(int(n))
        return [
            self._sample(np.random.default_rng(child), f"random_{seed}_{i}")
            for i, child in enumerate(children)
        ]

    # -- drawing -----------------------------------------------------------------------------

    def _sample(self, rng: np.random.Generator, name: str) -> Scenario:
        """Draw one scenario from ``rng``."""
        maxima = self.max_faults + self.max_contacts + self.max_sensor_faults
        if rng.random() < self.p_fault_free or maxima == 0:
            return Scenario(name=name)
        while True:  # terminates: at least one of the maxima is positive
            n_faults = int(rng.integers(0, self.max_faults + 1))
            n_contacts = int(rng.integers(0, self.max_contacts + 1))
            # Drawn only when on: with max_sensor_faults = 0 a seed gives the scenarios it
            # gave before sensor faults existed.
            n_sensor = (
                int(rng.integers(0, self.max_sensor_faults + 1)) if self.max_sensor_faults else 0
            )
            if n_faults + n_contacts + n_sensor > 0:
                break
        faults = tuple(self._fault(rng) for _ in range(n_faults))
        contacts = tuple(self._contact(rng) for _ in range(n_contacts))
        sensor_faults = tuple(self._sensor_fault(rng) for _ in range(n_sensor))
        return Scenario(faults=faults, contacts=contacts, name=name, sensor_faults=sensor_faults)

    def _sensor_fault(self, rng: np.random.Generator) -> SensorFault:
        sensor = self.sensor_fault_sensors[int(rng.integers(len(self.sensor_fault_sensors)))]
        kind = self.sensor_fault_kinds[int(rng.integers(len(self.sensor_fault_kinds)))]
        start = self._onset(rng)
        end = None
        if rng.random() >= self.p_permanent:
            end = start + self._uniform(rng, self.fault_duration_range)
        params: dict[str, Any] = {}
        if kind == "bias":
            params["bias"] = self._sign(rng) * self._uniform(rng, self.sensor_bias_range)
        elif kind == "drift":
            params["rate"] = self._sign(rng) * self._uniform(rng, self.sensor_drift_rate_range)
            if rng.random() < self.p_drift_capped:
                params["bias"] = self._uniform(rng, self.sensor_bias_range)
        elif kind == "noise_burst":
            params["std"] = self._uniform(rng, self.sensor_noise_std_range)
            params["seed"] = int(rng.integers(2**31))
        elif kind == "dropout":
            params["dropout_rate"] = self._uniform(rng, self.sensor_dropout_rate_range)
            params["seed"] = int(rng.integers(2**31))
        # "freeze" has no parameters.
        return SensorFault(sensor=sensor, start=start, kind=kind, end=end, **params)

    def _onset(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.earliest_onset, 0.8 * self.duration))

    @staticmethod
    def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
        return float(rng.uniform(bounds[0], bounds[1]))

    @staticmethod
    def _sign(rng: np.random.Generator) -> float:
        return 1.0 if rng.random() < 0.5 else -1.0

    def _fault(self, rng: np.random.Generator) -> ActuatorFault:
        joint = int(rng.integers(1, 3))
        kind = self.fault_kinds[int(rng.integers(len(self.fault_kinds)))]
        start = self._onset(rng)
        end = None
        if rng.random() >= self.p_permanent:
            end = start + self._uniform(rng, self.fault_duration_range)
        params: dict[str, Any] = {}
        if kind == "effectiveness":
            params["effectiveness"] = self._uniform(rng, self.effectiveness_range)
        elif kind == "bias":
            params["bias"] = self._sign(rng) * self._uniform(rng, self.bias_range)
        elif kind == "drift":
            params["rate"] = self._sign(rng) * self._uniform(rng, self.drift_rate_range)
            if rng.random() < self.p_drift_capped:
                params["bias"] = self._uniform(rng, self.bias_range)
        elif kind == "intermittent":
            params["effectiveness"] = self._uniform(rng, self.effectiveness_range)
            params["period"] = self._uniform(rng, self.intermittent_period_range)
            params["duty"] = self._uniform(rng, self.intermittent_duty_range)
        # "stuck" locks in place (value=None) and "total_loss" has no parameters.
        return ActuatorFault(joint=joint, start=start, kind=kind, end=end, **params)

    def _contact(self, rng: np.random.Generator) -> Contact:
        link = int(rng.integers(1, 3))
        length = self.link_lengths[link - 1]
        # uniform in (0.05 l, l]: l minus a draw in [0, 0.95 l)
        position = length - float(rng.uniform(0.0, 0.95 * length))
        start = self._onset(rng)
        end = start + self._uniform(rng, self.contact_duration_range)
        angle = float(rng.uniform(0.0, 2.0 * math.pi))
        magnitude = self._uniform(rng, self.force_range)
        force = (magnitude * math.cos(angle), magnitude * math.sin(angle))
        profile = self.contact_profiles[int(rng.integers(len(self.contact_profiles)))]
        return Contact(
            link=link, position=position, start=start, end=end, force=force, profile=profile
        )


def _as_generator(rng: Any) -> np.random.Generator:
    """Return ``rng`` if it is a Generator, else a new Generator seeded by it (int or None)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or (
        isinstance(rng, numbers.Integral) and not isinstance(rng, (bool, np.bool_)) and rng >= 0
    ):
        return np.random.default_rng(None if rng is None else int(rng))
    raise ValueError(f"rng must be a numpy Generator, a non-negative int or None, got {rng!r}")
