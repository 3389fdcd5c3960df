"""The sensor-fault diagnosis measured on a seeded suite of single-fault episodes.

Each episode holds one event: an actuator fault (every kind), a sensor fault (a bias of
0.005-0.05 rad or a freeze of an encoder or the tip sensor) or a contact, drawn by
:class:`flexarm_gym.ScenarioDistribution`; the paper's PD tracks the reference, and the
monitor (:class:`flexarm_gym.monitor.MonitorCore`, in the vector env) runs with its sensor
check. :func:`run_suite` runs them all at once in one vector env and returns, per episode,
the true event and the sensor label the monitor gave (latched, so the label at the end is the
first sensor it named), from which :func:`summarize` makes the rates the issue's targets
are stated in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from flexarm_gym.agents.rollout import run_vector_episodes
from flexarm_gym.scenario import Scenario, ScenarioDistribution
from flexarm_gym.sensor_diagnosis import SENSOR_DIAGNOSIS_LABELS

#: The sensors and sensor fault kinds of the suite (those the diagnosis targets).
SUITE_SENSORS = ("theta_1", "theta_2", "y_tip")
SUITE_SENSOR_KINDS = ("bias", "freeze")


def single_fault_suite(
    n_per_group: int,
    seed: int,
    duration: float,
    sensor_fault_duration: tuple[float, float] | None = None,
) -> list[Scenario]:
    """Seeded single-event scenarios: ``n_per_group`` actuator faults, sensor faults, contacts.

    Args:
        n_per_group: Episodes of each group (actuator, sensor, contact).
        seed: The suite's seed (each group draws from its own stream).
        duration: Episode length (s); onsets from 10 % of it (at most 1 s) to 80 %.
        sensor_fault_duration: None (sensor faults permanent or not, as actuator faults),
            or the range of their durations (s): every sensor fault then ends. A frozen
            encoder opens the PD loop and the motor runs away; the observer-fed monitor's
            filter diverges (an error) before the env terminates, so the observer suite
            ends the faults.
    """
    common: dict[str, Any] = {"p_fault_free": 0.0, "max_faults": 0, "max_contacts": 0}
    groups = {
        "actuator": {**common, "max_faults": 1},
        "sensor": {
            **common,
            "max_sensor_faults": 1,
            "sensor_fault_sensors": SUITE_SENSORS,
            "sensor_fault_kinds": SUITE_SENSOR_KINDS,
            "sensor_bias_range": (0.005, 0.05),
            **(
                {}
                if sensor_fault_duration is None
                else {"p_permanent": 0.0, "fault_duration_range": sensor_fault_duration}
            ),
        },
        "contact": {**common, "max_contacts": 1},
    }
    out: list[Scenario] = []
    for offset, (group, kwargs) in enumerate(groups.items()):
        dist = ScenarioDistribution.for_duration(duration, **kwargs)
        for i, sc in enumerate(dist.sample_many(n_per_group, seed + 1000 * offset)):
            out.append(Scenario(sc.faults, sc.contacts, f"{group}_{i}", sc.sensor_faults))
    return out


@dataclass(frozen=True)
class SuiteResult:
    """What the monitor said in each episode of a suite.

    Attributes:
        scenarios: The episodes' scenarios.
        labels: The sensor label at the episode's end (None: no sensor named).
        detection_times: When the sensor was named (s), inf for none.
    """

    scenarios: list[Scenario]
    labels: list[str | None]
    detection_times: np.ndarray


def run_suite(
    scenarios: list[Scenario],
    duration: float,
    seed: int = 0,
    monitor: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> SuiteResult:
    """Run the paper's PD on every scenario at once (one vector env) with the monitor on.

    The episodes run through the project's batched runner
    (:func:`flexarm_gym.agents.rollout.run_vector_episodes`), recording the monitor's latched
    ``sensor_label_code`` and ``sensor_detection_time``.

    Args:
        scenarios: The episodes.
        duration: Their length (s).
        seed: The reset seed (env i gets seed + i).
        monitor: Monitor options (default: the measured-state monitor).
        env_kwargs: More env arguments (sensor_noise, model_error, observation_mode, ...).
    """
    n = len(scenarios)
    envs = gym.make_vec(
        "Flexarm-v0", num_envs=n, vectorization_mode="vector_entry_point", scenario=scenarios,
        duration=duration, monitor=True if monitor is None else monitor,
        inner_pd={"inner_steps": 10}, **env_kwargs,
    )  # fmt: skip
    try:
        episodes = run_vector_episodes(
            envs, _NoCorrection(n), ("sensor_label_code", "sensor_detection_time"), seed=seed
        )
    finally:
        envs.close()
    last = episodes.steps - 1  # each env's last recorded step (the label is latched)
    rows = np.arange(n)
    codes = episodes.records["sensor_label_code"][rows, last].astype(int)
    times = episodes.records["sensor_detection_time"][rows, last]
    labels = [None if c < 0 else SENSOR_DIAGNOSIS_LABELS[c] for c in codes]
    return SuiteResult(list(scenarios), labels, times)


class _NoCorrection:
    """The two-rate loop's policy that adds nothing: the paper's PD alone."""

    def __init__(self, n: int) -> None:
        self._zeros = np.zeros((n, 2))

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return self._zeros, None


def true_sensor_label(scenario: Scenario) -> str | None:
    """The label that names a scenario's faulty sensor, or None without a sensor fault."""
    if not scenario.sensor_faults:
        return None
    return "sensor_" + scenario.sensor_faults[0].sensor


def summarize(result: SuiteResult) -> dict[str, Any]:
    """The suite's rates: right sensor named, and actuator faults or contacts named sensor.

    Returns:
        ``{"sensor": {"n", "right", "wrong_sensor", "missed", "early", "rate_right"},
        "actuator": {"n", "as_sensor", "rate_as_sensor"}, "contact": {...}}``, plus
        ``"per_kind"``: for the sensor group, right / n per (sensor, kind).
    """
    out: dict[str, Any] = {}
    per_kind: dict[str, list[int]] = {}
    sensor = {"n": 0, "right": 0, "wrong_sensor": 0, "missed": 0, "early": 0}
    groups = {"actuator": {"n": 0, "as_sensor": 0}, "contact": {"n": 0, "as_sensor": 0}}
    for sc, label, t in zip(result.scenarios, result.labels, result.detection_times, strict=True):
        truth = true_sensor_label(sc)
        if truth is not None:
            onset = sc.sensor_faults[0].start
            key = f"{sc.sensor_faults[0].sensor}/{sc.sensor_faults[0].kind}"
            counts = per_kind.setdefault(key, [0, 0])
            counts[1] += 1
            sensor["n"] += 1
            if label is None:
                sensor["missed"] += 1
            elif t < onset:
                sensor["early"] += 1
            elif label == truth:
                sensor["right"] += 1
                counts[0] += 1
            else:
                sensor["wrong_sensor"] += 1
        else:
            group = "actuator" if sc.faults else "contact"
            groups[group]["n"] += 1
            groups[group]["as_sensor"] += int(label is not None)
    sensor["rate_right"] = sensor["right"] / max(sensor["n"], 1)
    out["sensor"] = sensor
    for name, g in groups.items():
        g["rate_as_sensor"] = g["as_sensor"] / max(g["n"], 1)
        out[name] = g
    out["per_kind"] = {k: f"{v[0]}/{v[1]}" for k, v in sorted(per_kind.items())}
    return out
