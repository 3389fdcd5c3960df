"""Sensor faults: what a sensor reads instead of what it measures."""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from flexarm_gym.validation import (
    dict_keys,
    field_choice,
    field_window,
    kind_fields,
    positive_number,
    real_number,
)

__all__ = ["SENSORS", "SENSOR_FAULT_KINDS", "SensorFault"]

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
        field_choice(owner, "sensor", self.sensor, SENSORS)
        kind = field_choice(owner, "kind", self.kind, SENSOR_FAULT_KINDS)
        start, end = field_window(owner, self.start, self.end)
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
        kind_fields(owner, kind, params, _SENSOR_PARAMS, _SENSOR_DEFAULTS, self)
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
        dict_keys("SensorFault", d, {"sensor", "start"}, names)
        return cls(**d)
