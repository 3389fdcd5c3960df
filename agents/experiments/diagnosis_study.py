"""The monitor's diagnosis evaluated on a seeded suite of single-fault episodes.

Each episode holds one event: an actuator fault (every kind), a sensor fault (a bias of
0.005-0.05 rad or a freeze of an encoder or the tip sensor) or a contact, drawn by
:class:`flexarm_gym.ScenarioDistribution`, or none (for false alarms); the paper's PD tracks
the reference, and the monitor (:class:`flexarm_gym.monitor.core.MonitorCore`, in the vector env)
runs with its sensor check and, optionally, its fault identification. :func:`run_suite` runs
them all at once in one vector env and returns, per episode, the true event and what the
monitor said step by step, from which :func:`summarize` makes the sensor check's rates and
:func:`evaluate` the whole evaluation: per episode (:func:`episode_rows`) the detection delay,
false alarms, the label's class (sensor / actuator / contact), which sensor, the identified
fault kind and the estimate's error over time; over the suite confusion matrices
(:func:`confusion`) and rates with Wilson 95 % intervals (:func:`wilson_interval`).
:data:`SETTINGS` holds the two settings the README reports: the paper's (full state,
noise-free) and the measured-output study's
(:data:`flexarm_gym.agents.experiments.calibration_study.NOISY_OBSERVER`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from flexarm_gym.agents.experiments.case_studies import SENSING
from flexarm_gym.agents.experiments.rollout import VectorEpisodes, run_vector_episodes
from flexarm_gym.monitor.identification import FAULT_ESTIMATE_KINDS, IDENTIFICATION_OPTIONS
from flexarm_gym.monitor.residual import DIAGNOSIS_BY_CODE, DIAGNOSIS_CODES
from flexarm_gym.monitor.sensor_check import SENSOR_DIAGNOSIS_LABELS
from flexarm_gym.scenario import FAULT_KINDS, Scenario, ScenarioDistribution

#: The info entries :func:`run_suite` records at every step.
RECORD_KEYS = (
    "time", "diagnosis", "sensor_label_code", "sensor_detection_time", "first_detection_time",
    "joint_detection_times", "fault_active", "contact_active", "observer_diverged",
)  # fmt: skip

#: The sensors and sensor fault kinds of the suite (those the diagnosis targets).
SUITE_SENSORS = ("theta_1", "theta_2", "y_tip")
SUITE_SENSOR_KINDS = ("bias", "freeze")


def single_fault_suite(
    n_per_group: int,
    seed: int,
    duration: float,
    sensor_fault_duration: tuple[float, float] | None = None,
    n_fault_free: int = 0,
) -> list[Scenario]:
    """Seeded single-event scenarios: ``n_per_group`` actuator faults, sensor faults, contacts.

    Then ``n_fault_free`` episodes without any event (named ``none_<i>``), for false alarms.

    Args:
        n_per_group: Episodes of each group (actuator, sensor, contact).
        seed: The suite's seed (each group draws from its own stream).
        duration: Episode length (s); onsets from 10 % of it (at most 1 s) to 80 %.
        sensor_fault_duration: None (sensor faults permanent or not, as actuator faults),
            or the range of their durations (s): every sensor fault then ends. A frozen
            encoder opens the PD loop and the motor runs away; the observer-fed monitor's
            filter may then diverge, which ends that episode (``observer_diverged``).
        n_fault_free: Episodes without an event.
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
    out.extend(Scenario((), (), f"none_{i}") for i in range(n_fault_free))
    return out


@dataclass(frozen=True)
class SuiteResult:
    """What the monitor said in each episode of a suite.

    Attributes:
        scenarios: The episodes' scenarios.
        labels: The sensor label at the episode's end (None: no sensor named).
        detection_times: When the sensor was named (s), inf for none.
        episodes: The recorded steps (:data:`RECORD_KEYS`, and ``fault_estimate.*`` with
            identification), for :func:`episode_rows`.
    """

    scenarios: list[Scenario]
    labels: list[str | None]
    detection_times: np.ndarray
    episodes: VectorEpisodes | None = None


def run_suite(
    scenarios: list[Scenario],
    duration: float,
    seed: int = 0,
    monitor: dict[str, Any] | None = None,
    **env_kwargs: Any,
) -> SuiteResult:
    """Run the paper's PD on every scenario at once (one vector env) with the monitor on.

    The episodes run through the project's batched runner
    (:func:`flexarm_gym.agents.experiments.rollout.run_vector_episodes`), recording the monitor's
    latched ``sensor_label_code`` and ``sensor_detection_time``.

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
        identifying = envs.unwrapped.monitor_core.identifier is not None
        keys = RECORD_KEYS + (("fault_estimate",) if identifying else ())
        episodes = run_vector_episodes(envs, _NoCorrection(n), keys, seed=seed)
    finally:
        envs.close()
    last = episodes.steps - 1  # each env's last recorded step (the label is latched)
    rows = np.arange(n)
    codes = episodes.records["sensor_label_code"][rows, last].astype(int)
    times = episodes.records["sensor_detection_time"][rows, last]
    labels = [None if c < 0 else SENSOR_DIAGNOSIS_LABELS[c] for c in codes]
    return SuiteResult(list(scenarios), labels, times, episodes)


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
        ``{"sensor": {...}, "actuator": {...}, "contact": {...}}``: ``"sensor"`` holds
        ``"n", "right", "wrong_sensor", "missed", "early", "rate_right"``, ``"actuator"`` and
        ``"contact"`` hold ``"n", "as_sensor", "rate_as_sensor"``; plus ``"per_kind"``: for
        the sensor group, right / n per (sensor, kind).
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


# ---------------------------------------------------------------------- the evaluation

#: The two settings the README reports: env arguments, and the monitor's options (with
#: identification on). ``"full"``: the paper's (full state, noise-free, exact model, gain
#: 100, threshold 0.01). ``"noisy-observer"``: the measured-output study's
#: (:data:`flexarm_gym.agents.experiments.case_studies.SENSING`, from
#: :data:`flexarm_gym.agents.experiments.calibration_study.NOISY_OBSERVER`): 1e-3 rad noise, 5 %
#: model error, the PD on the noisy outputs, the observer-fed monitor with its calibrated
#: thresholds.
SETTINGS: dict[str, dict[str, Any]] = {
    name: {
        "env": dict(sensing["env"]),
        "monitor": {
            **sensing["monitor"], "gain": sensing["gain"], "threshold": sensing["threshold"],
            "identification": True,
        },
    }
    for name, sensing in SENSING.items()
}  # fmt: skip

#: The label classes of the confusion matrix (``"none"``: nothing detected).
CLASSES = ("none", "actuator", "contact", "sensor")

#: The fault kinds of the kind confusion matrix: the scenarios' (rows) and the estimate's
#: (columns; ``"missed"``: no detection on the faulty joint).
TRUE_KINDS = FAULT_KINDS
ESTIMATED_KINDS = (*FAULT_ESTIMATE_KINDS, "missed")

#: The actuator kinds the identifier models (an intermittent fault reads as an effectiveness
#: that comes and goes): the kind accuracy is over these.
IDENTIFIABLE_KINDS = tuple(k for k in FAULT_KINDS if k != "intermittent")

#: Times after the detection at which the estimate's error is reported (s).
ERROR_TIMES = (0.1, 0.5, 1.0, 2.0)

_TOLERANCE = IDENTIFICATION_OPTIONS["effectiveness_tolerance"]


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial rate (95 % by default).

    Args:
        successes: Successes, 0 <= successes <= n.
        n: Trials (0: the interval is (0, 1)).
        z: The normal quantile.

    Returns:
        (low, high), within [0, 1].

    Raises:
        ValueError: If the counts are not ints with 0 <= successes <= n.
    """
    if not all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (successes, n)
    ):
        raise ValueError(f"successes and n must be ints, got {successes!r}, {n!r}")
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes!r}, {n!r}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    # The bounds are exactly 0 and 1 at 0 and n successes (rounding would leave 1e-17).
    low = 0.0 if successes == 0 else max(0.0, float(centre - half))
    high = 1.0 if successes == n else min(1.0, float(centre + half))
    return low, high


def rate(successes: int, n: int) -> dict[str, Any]:
    """A rate with its counts and Wilson 95 % interval: ``{"k", "n", "rate", "low", "high"}``."""
    low, high = wilson_interval(int(successes), int(n))
    return {"k": int(successes), "n": int(n), "rate": successes / n if n else None, "low": low,
            "high": high}  # fmt: skip


def confusion(
    truths: list[str], predictions: list[str], rows: tuple[str, ...], columns: tuple[str, ...]
) -> np.ndarray:
    """Counts (len(rows), len(columns)): entry (i, j) counts truth rows[i] predicted columns[j].

    Raises:
        ValueError: If the lists differ in length or hold a label outside rows / columns.
    """
    if len(truths) != len(predictions):
        raise ValueError(f"{len(truths)} truths for {len(predictions)} predictions")
    out = np.zeros((len(rows), len(columns)), dtype=np.int64)
    for truth, predicted in zip(truths, predictions, strict=True):
        if truth not in rows:
            raise ValueError(f"truth {truth!r} is not one of {rows}")
        if predicted not in columns:
            raise ValueError(f"prediction {predicted!r} is not one of {columns}")
        out[rows.index(truth), columns.index(predicted)] += 1
    return out


def true_class(scenario: Scenario) -> str:
    """The class of a single-event scenario's event: one of :data:`CLASSES`."""
    if scenario.sensor_faults:
        return "sensor"
    if scenario.faults:
        return "actuator"
    if scenario.contacts:
        return "contact"
    return "none"


def onset(scenario: Scenario) -> float:
    """The start of a scenario's first event (s), inf without one."""
    events = [*scenario.faults, *scenario.contacts, *scenario.sensor_faults]
    return min((e.start for e in events), default=np.inf)


def label_class(diagnosis: str | None) -> str:
    """The class of a ``diagnosis`` label: sensor, contact, actuator, or none."""
    if diagnosis is None or diagnosis == "none":
        return "none"
    if diagnosis.startswith("sensor_"):
        return "sensor"
    if diagnosis == "forearm_contact":
        return "contact"
    return "actuator"  # joint_1, motor_2, joint_1+motor_2 (a link-1 contact reads joint_1)


def accepted_kinds(fault: Any, at: float) -> tuple[str, ...]:
    """The estimate kinds that name actuator fault ``fault`` right at time ``at``.

    The identifier's own definitions decide the equivalent cases: an effectiveness below its
    tolerance (0.05) is a total loss; a capped drift that has reached its cap is a bias.
    """
    kind = fault.kind
    if kind == "effectiveness" and fault.effectiveness < _TOLERANCE:
        return ("effectiveness", "total_loss")
    if (
        kind == "drift"
        and fault.bias != 0.0
        and abs(fault.rate) * (at - fault.start) >= abs(fault.bias)
    ):
        return ("drift", "bias")
    return (kind,)


def episode_rows(result: SuiteResult) -> list[dict[str, Any]]:
    """Per episode: the truth, the detection, the label's class and the fault estimate.

    Row entries: ``name``, ``true_class``, ``true_sensor`` / ``true_kind`` (None if not
    that class), ``onset`` (s, None without an event), ``detection_time`` (the first residual
    or sensor detection, s, None for none), ``delay`` (from the onset, s), ``false_alarm``
    (a detection before the onset, or any in a fault-free episode), ``label`` (the last
    non-``none`` diagnosis before the event ends, else the last one) and ``label_class``,
    ``sensor_label``, ``estimated_kind`` (the faulty joint's estimate kind at the last step
    its fault acts, ``"missed"`` if that joint was never detected; None without
    identification), ``kind_right``, ``diverged`` (the observer diverged), and for
    effectiveness and bias faults ``estimate_error``: time since the detection (s) and the
    absolute error of the effectiveness (or bias, N m) at each step, from the detection to
    the fault's end.

    Raises:
        ValueError: If the result has no recorded steps (``episodes`` None).
    """
    if result.episodes is None:
        raise ValueError("the suite result has no recorded steps (episodes is None)")
    rec, steps = result.episodes.records, result.episodes.steps
    rows = []
    for i, sc in enumerate(result.scenarios):
        last = int(steps[i])
        t = rec["time"][i, :last]
        truth = true_class(sc)
        start = onset(sc)
        first = float(np.min(np.r_[rec["first_detection_time"][i, last - 1],
                                   rec["sensor_detection_time"][i, last - 1]]))  # fmt: skip
        detected = np.isfinite(first)
        false_alarm = bool(detected and (truth == "none" or first < start))
        # The label: the last one the monitor gave while the event acted (a contact or a
        # fault that ends leaves "none" behind it).
        diagnosis = rec["diagnosis"][i, :last]  # the labels' codes (DIAGNOSIS_CODES)
        if truth == "none":
            end = t[-1] + 1.0
        else:
            event = (sc.sensor_faults or sc.faults or sc.contacts)[0]
            end = np.inf if event.end is None else event.end
        said = np.flatnonzero((diagnosis != DIAGNOSIS_CODES["none"]) & (t <= end + 0.02))
        label = DIAGNOSIS_BY_CODE[int(diagnosis[said[-1]])] if said.size else "none"
        code = int(rec["sensor_label_code"][i, last - 1])
        row: dict[str, Any] = {
            "name": sc.name, "true_class": truth,
            "true_sensor": sc.sensor_faults[0].sensor if sc.sensor_faults else None,
            "true_sensor_kind": sc.sensor_faults[0].kind if sc.sensor_faults else None,
            "true_kind": sc.faults[0].kind if sc.faults else None,
            "true_link": sc.contacts[0].link if sc.contacts else None,
            "onset": float(start) if np.isfinite(start) else None,
            "detection_time": first if detected else None,
            "delay": first - start if detected and np.isfinite(start) and first >= start else None,
            "false_alarm": false_alarm, "label": label, "label_class": label_class(label),
            "sensor_label": None if code < 0 else SENSOR_DIAGNOSIS_LABELS[code],
            "estimated_kind": None, "kind_right": None,
            "diverged": bool(np.nan_to_num(rec["observer_diverged"][i, last - 1])),
            "estimate_error": None,
        }  # fmt: skip
        if sc.faults and "fault_estimate.kind" in rec:
            row.update(_estimate_row(sc.faults[0], rec, i, last, t))
        rows.append(row)
    return rows


def _estimate_row(fault: Any, rec: dict[str, np.ndarray], i: int, last: int, t: np.ndarray):
    j = fault.joint - 1
    detection = rec["joint_detection_times"][i, last - 1, j]
    active = np.flatnonzero(rec["fault_active"][i, :last, j] > 0.5)
    if not np.isfinite(detection) or active.size == 0:
        return {"estimated_kind": "missed", "kind_right": False}
    k = int(active[-1])  # the last step the fault acts
    # The vector env reports the kind's code (recorded as a float); FAULT_ESTIMATE_KINDS names it.
    kind = FAULT_ESTIMATE_KINDS[int(rec["fault_estimate.kind"][i, k, j])]
    out: dict[str, Any] = {
        "estimated_kind": kind,
        "kind_right": kind in accepted_kinds(fault, float(t[k])),
    }
    if fault.kind in ("effectiveness", "bias"):
        after = np.flatnonzero((t >= detection) & (t <= t[k]))
        key, truth = (
            ("effectiveness", fault.effectiveness) if fault.kind == "effectiveness"
            else ("bias", fault.bias)
        )  # fmt: skip
        error = np.abs(rec["fault_estimate." + key][i, after, j] - truth)
        out["estimate_error"] = {"key": key, "time": (t[after] - detection).tolist(),
                                 "error": error.tolist()}  # fmt: skip
    return out


def evaluate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The suite's tables from :func:`episode_rows`: confusion matrices and rates.

    Returns:
        ``class_confusion`` (rows true :data:`CLASSES` but none first, columns the label
        classes), ``kind_confusion`` (rows :data:`TRUE_KINDS`, columns
        :data:`ESTIMATED_KINDS`; actuator episodes, with identification), and ``rates``,
        each a :func:`rate`: ``kind_right`` (identifiable kinds), ``kind_right_all``,
        ``sensor_right`` (sensor faults named as the right sensor), ``actuator_as_sensor``,
        ``contact_as_sensor``, ``false_alarm`` (fault-free episodes), ``false_alarm_any``
        (all episodes), ``detected`` per class; ``delays``: median and max detection delay
        (s) per class; ``estimate_error``: median absolute error at :data:`ERROR_TIMES`
        after the detection per estimated key; ``contact_by_link``: the contacts' label
        classes per link; ``diverged``: episodes the observer's divergence ended.
    """
    truths = [r["true_class"] for r in rows]
    labels = [r["label_class"] for r in rows]
    out: dict[str, Any] = {
        "classes": list(CLASSES),
        "class_confusion": confusion(truths, labels, CLASSES, CLASSES).tolist(),
    }
    actuator = [r for r in rows if r["true_class"] == "actuator" and r["estimated_kind"]]
    if actuator:
        out["kinds"] = {"rows": list(TRUE_KINDS), "columns": list(ESTIMATED_KINDS)}
        out["kind_confusion"] = confusion(
            [r["true_kind"] for r in actuator], [r["estimated_kind"] for r in actuator],
            TRUE_KINDS, ESTIMATED_KINDS,
        ).tolist()  # fmt: skip
    identifiable = [r for r in actuator if r["true_kind"] in IDENTIFIABLE_KINDS]
    sensor = [r for r in rows if r["true_class"] == "sensor"]
    group = {c: [r for r in rows if r["true_class"] == c] for c in CLASSES}
    rates = {
        "kind_right": rate(sum(r["kind_right"] for r in identifiable), len(identifiable)),
        "kind_right_all": rate(sum(r["kind_right"] for r in actuator), len(actuator)),
        "sensor_right": rate(
            sum(
                r["sensor_label"] == "sensor_" + r["true_sensor"] and not r["false_alarm"]
                for r in sensor
            ),
            len(sensor),
        ),  # fmt: skip
        "actuator_as_sensor": rate(
            sum(r["sensor_label"] is not None for r in group["actuator"]), len(group["actuator"])
        ),
        "contact_as_sensor": rate(
            sum(r["sensor_label"] is not None for r in group["contact"]), len(group["contact"])
        ),
        "false_alarm": rate(sum(r["false_alarm"] for r in group["none"]), len(group["none"])),
        "false_alarm_any": rate(sum(r["false_alarm"] for r in rows), len(rows)),
    }
    for c in CLASSES[1:]:
        rates[f"detected_{c}"] = rate(sum(r["delay"] is not None for r in group[c]), len(group[c]))
    out["rates"] = rates
    out["delays"] = {}
    for c in CLASSES[1:]:
        d = [r["delay"] for r in group[c] if r["delay"] is not None]
        out["delays"][c] = {"n": len(d), "median": float(np.median(d)) if d else None,
                            "max": float(np.max(d)) if d else None}  # fmt: skip
    out["per_sensor_kind"] = {}
    for r in sensor:
        key = f"{r['true_sensor']}/{r['true_sensor_kind']}"
        k, n = out["per_sensor_kind"].get(key, (0, 0))
        right = r["sensor_label"] == "sensor_" + r["true_sensor"] and not r["false_alarm"]
        out["per_sensor_kind"][key] = (k + int(right), n + 1)
    out["per_sensor_kind"] = {
        k: f"{v[0]}/{v[1]}" for k, v in sorted(out["per_sensor_kind"].items())
    }
    out["estimate_error"] = {}
    for key in ("effectiveness", "bias"):
        traces = [r["estimate_error"] for r in actuator
                  if r["estimate_error"] and r["estimate_error"]["key"] == key]  # fmt: skip
        at = {}
        for s in ERROR_TIMES:
            values = [tr["error"][int(np.searchsorted(tr["time"], s))] for tr in traces
                      if tr["time"] and tr["time"][-1] >= s]  # fmt: skip
            at[f"{s:g}"] = {"n": len(values),
                            "median": float(np.median(values)) if values else None}  # fmt: skip
        out["estimate_error"][key] = at
    # A link-1 contact reads as a motor-1 fault in every residual row (the paper's limit):
    # the contact row of the class matrix per link shows where the contact labels go.
    out["contact_by_link"] = {
        str(link): dict(zip(CLASSES, confusion(
            ["contact"] * len(g), [r["label_class"] for r in g], ("contact",), CLASSES
        )[0].tolist(), strict=True))
        for link in (1, 2)
        for g in [[r for r in group["contact"] if r.get("true_link") == link]]
    }  # fmt: skip
    out["diverged"] = sum(r["diverged"] for r in rows)
    return out
