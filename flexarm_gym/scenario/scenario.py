"""A scenario: the actuator faults, sensor faults and contacts of one episode.

And :class:`FaultRuntime`, which applies its actuator faults with the memory stuck faults
need.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexarm_gym import validation
from flexarm_gym.scenario.actuator_faults import ActuatorFault
from flexarm_gym.scenario.contacts import Contact
from flexarm_gym.scenario.sensor_faults import SENSORS, SensorFault
from flexarm_gym.validation import dict_keys, query_time

__all__ = ["FaultRuntime", "Scenario"]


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
        t = query_time("t", t)
        return _mask(2, [f.joint - 1 for f in self.faults if f.is_active(t)])

    def sensor_fault_active(self, t: float) -> np.ndarray:
        """Which sensors (:data:`SENSORS` order) have a fault acting at ``t``: (5,) bool.

        A dropout fault counts over its whole window, whether or not a sample is lost.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = query_time("t", t)
        return _mask(len(SENSORS), [f.index for f in self.sensor_faults if f.in_window(t)])

    def contact_active(self, t: float) -> np.ndarray:
        """Which links are in contact at ``t`` (some contact's window contains ``t``).

        Args:
            t: Time, s.

        Returns:
            (2,) bool array, entry j-1 for link j.

        Raises:
            ValueError: If ``t`` is not a finite real number.
        """
        t = query_time("t", t)
        return _mask(2, [c.link - 1 for c in self.contacts if c.is_active(t)])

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
        t = query_time("t", t)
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
        lengths = validation.link_lengths("validate_for_arm", link_lengths)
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
        dict_keys("Scenario", d, set(), {"name", "faults", "contacts", "sensor_faults"})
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
        t = query_time("t", t)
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


def _mask(size: int, on: list[int]) -> np.ndarray:
    """A (size,) bool array, True at the indices ``on`` (the joints, sensors or links acting)."""
    out = np.zeros(size, dtype=bool)
    out[on] = True
    return out
