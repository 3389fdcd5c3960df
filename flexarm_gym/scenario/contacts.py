"""External contacts: forces the environment exerts on a point of a link."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from flexarm_gym.validation import (
    dict_keys,
    field_choice,
    field_index,
    field_real,
    field_window,
    query_time,
)

__all__ = ["CONTACT_PROFILES", "MAX_CONTACT_FORCE", "Contact"]

#: Largest contact force magnitude (N): a 1e6 N push on the forearm's tip is already about
#: 1e6 N m at the joints (the torque bound of the env's motors). Measured on the published
#: arm, such a contact ends its episode (terminated) within a step with every returned number
#: finite, where 1e308 N overflows the state to NaN within one substep.
MAX_CONTACT_FORCE = 1e6

CONTACT_PROFILES: tuple[str, ...] = ("constant", "ramp", "half_sine")
"""Time profiles of a contact force understood by :class:`Contact`."""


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
        force: Peak force (Fx, Fy) on the robot in the world frame, N, not both zero, of
            magnitude at most :data:`MAX_CONTACT_FORCE`.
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
        link = field_index(owner, "link", self.link)
        position = field_real(owner, "position", self.position)
        if position < 0.0:
            raise ValueError(f"{owner}.position must be >= 0, got {self.position!r}")
        start, end = field_window(owner, self.start, self.end, permanent=False)
        force = self.force
        # A string or a mapping has a len() too; only a genuine 2-sequence of numbers is a force.
        if isinstance(force, np.ndarray):
            force = force.tolist()
        if isinstance(force, (str, bytes, Mapping)) or not isinstance(force, Sequence):
            raise ValueError(f"{owner}.force must be a pair (Fx, Fy) of numbers, got {force!r}")
        if len(force) != 2:
            raise ValueError(f"{owner}.force must have 2 components, got {self.force!r}")
        fx = field_real(owner, "force[0]", force[0])
        fy = field_real(owner, "force[1]", force[1])
        if math.hypot(fx, fy) > MAX_CONTACT_FORCE:
            raise ValueError(
                f"{owner}.force must be at most {MAX_CONTACT_FORCE:g} N in magnitude "
                f"(MAX_CONTACT_FORCE), got {self.force!r}"
            )
        if fx == 0.0 and fy == 0.0:
            # Like a zero bias: it would mark the link as in contact while nothing touches it.
            raise ValueError(f"{owner}.force must be nonzero, got {self.force!r}")
        profile = field_choice(owner, "profile", self.profile, CONTACT_PROFILES)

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
        t = query_time("t", t)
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
        t = query_time("t", t)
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
        dict_keys("Contact", d, names - {"profile"}, names)
        return cls(**d)
