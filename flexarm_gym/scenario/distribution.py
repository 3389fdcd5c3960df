"""Seeded random scenarios for training and evaluation."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from flexarm_gym import validation
from flexarm_gym.scenario.actuator_faults import FAULT_KINDS, ActuatorFault
from flexarm_gym.scenario.contacts import CONTACT_PROFILES, MAX_CONTACT_FORCE, Contact
from flexarm_gym.scenario.scenario import Scenario
from flexarm_gym.scenario.sensor_faults import SENSOR_FAULT_KINDS, SENSORS, SensorFault
from flexarm_gym.validation import dict_keys, field_choice, field_real

__all__ = ["MAX_DRAW_BYTES", "MAX_DURATION", "MAX_EVENTS", "ScenarioDistribution"]

#: Longest ``duration`` (s): the env's longest episode at the default 1 ms substep
#: (``MAX_EPISODE_SUBSTEPS`` substeps). Beyond about 1e16 s an onset plus a fault's
#: duration rounds back to the onset (float64 spacing), and every draw would be refused.
MAX_DURATION = 1e9

#: Largest ``max_faults``, ``max_contacts`` and ``max_sensor_faults``: each event of an
#: episode is looked at every substep, and a sample's memory and time grow with the events
#: (about 11 ms per draw at 100 of each kind, 0.25 ms at the defaults).
MAX_EVENTS = 100

#: Most memory one :meth:`ScenarioDistribution.sample_many` list may take (bytes): a clear
#: error instead of a list that exhausts the machine (``sample_many(10**8, 0)``).
MAX_DRAW_BYTES = 2 * 2**30

#: Memory of a drawn scenario (bytes, measured with tracemalloc): about 0.8 kB at the
#: defaults (up to 4 events, 10 % fault-free) and 39 kB at 100 events of each kind.
_SCENARIO_BYTES = 1000.0
_EVENT_BYTES = 130.0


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
        duration: Episode length, s, at most :data:`MAX_DURATION`; onsets are drawn up to
            0.8 * duration.
        link_lengths: (l1, l2), m.
        max_faults: Largest number of faults in a sample, at most :data:`MAX_EVENTS`.
        max_contacts: Largest number of contacts in a sample, at most :data:`MAX_EVENTS`.
        fault_kinds: Kinds drawn from, uniformly.
        contact_profiles: Profiles drawn from, uniformly.
        p_fault_free: Probability of an empty scenario.
        earliest_onset: Earliest fault or contact onset, s.
        effectiveness_range: Delivered fraction, within [0, 1].
        bias_range: Bias magnitude (and drift cap), N m, low > 0.
        drift_rate_range: Drift rate magnitude, N m/s, low > 0.
        force_range: Peak contact force magnitude, N, low > 0, high at most
            :data:`~flexarm_gym.scenario.contacts.MAX_CONTACT_FORCE`.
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

        duration = field_real(owner, "duration", self.duration)
        if not 0.0 < duration <= MAX_DURATION:
            raise ValueError(
                f"{owner}.duration must be in (0, {MAX_DURATION:g}] s (MAX_DURATION), "
                f"got {self.duration!r}"
            )
        set_(self, "duration", duration)
        set_(self, "link_lengths", validation.link_lengths(owner, self.link_lengths))

        for name in ("max_faults", "max_contacts", "max_sensor_faults"):
            v = getattr(self, name)
            set_(self, name, validation.int_in_range(f"{owner}.{name}", v, 0, MAX_EVENTS))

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
                field_choice(owner, name, item, allowed)
            if len(set(v)) != len(v):
                raise ValueError(f"{owner}.{name} has duplicates, got {v!r}")
            if needed and not v:
                raise ValueError(f"{owner}.{name} must not be empty, got {v!r}")
            set_(self, name, tuple(v))

        for name in ("p_fault_free", "p_permanent", "p_drift_capped"):
            v = field_real(owner, name, getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{owner}.{name} must be in [0, 1], got {getattr(self, name)!r}")
            set_(self, name, v)

        onset = field_real(owner, "earliest_onset", self.earliest_onset)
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
            ("force_range", 0.0, False, MAX_CONTACT_FORCE),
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
            lo = field_real(owner, f"{name}[0]", v[0])
            hi = field_real(owner, f"{name}[1]", v[1])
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
        dict_keys("ScenarioDistribution", d, set(), {f.name for f in fields(cls)})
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
        duration = field_real("ScenarioDistribution", "duration", duration)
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
        lengths = validation.link_lengths("validate_for_arm", link_lengths)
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
            ValueError: If ``n`` or ``seed`` is not a non-negative int, or the list would
                take more than :data:`MAX_DRAW_BYTES` (about 1.4 million draws at the defaults).
        """
        events = self.max_faults + self.max_contacts + self.max_sensor_faults
        n = validation.count_within_memory(
            "sample_many n", n, _SCENARIO_BYTES + _EVENT_BYTES * events, MAX_DRAW_BYTES
        )
        seed = validation.nonnegative_int("sample_many seed", seed)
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
