"""Detectors made of the package's one fault monitor (:mod:`flexarm_gym.monitor.core`).

Each adapter holds a :class:`flexarm_gym.monitor.core.MonitorCore` of N envs, the same one
the vector env and :class:`flexarm_gym.wrappers.ResidualMonitor` run (no second copy of the
residual, the observer, sigma(t), the sensor check or the identification), and feeds it the
:class:`~flexarm_gym.fdi.interface.Readings` of every step. What it adds is the translation
into the benchmark's :class:`~flexarm_gym.fdi.interface.Detection`:

* ``alarm``: the monitor has detected (its first detection time is past, latched for the
  episode), or, except with the paper's rule (``labels="isolation"``), the sensor check has
  named a sensor; ``alarm_time``: the 1 ms sample at which that happened (the monitor's own
  detection time);
* ``score``: the step's largest ``peak |r_i| / threshold_i`` over the two joints (the
  thresholds in force, sigma(t) included; 0 during blanking), so ``score >= 1`` exactly
  where a sample crossed;
* ``label``: by the rule the adapter is built with (``labels``):

  - ``"isolation"``: the paper's rule on r1, r2 (joint 1 -> ``actuator_1``, joint 2 ->
    ``actuator_2``, both -> ``contact_link_2``; the paper reads both as "faults at both joints
    or a collision on link 2", and one event at a time is the benchmark's case);
  - ``"diagnosis"``: the complete residual's diagnosis and the sensor check (``joint_1`` ->
    ``actuator_1``, ``motor_2`` -> ``actuator_2``, ``joint_1+motor_2`` -> ``actuator_1``,
    ``forearm_contact`` -> ``contact_link_2``, a named sensor -> its ``sensor_*`` label);
  - ``"identification"``: the diagnosis, with the fault identification choosing the motor
    where the diagnosis names both (the joint whose identified fault has the higher
    confidence); its estimates are in :attr:`MonitorDetector.fault_estimate`;
  - ``"joints"``: the paper's rule on r1, r2 (as ``"isolation"``) and the sensor check
    (as ``"diagnosis"``), without the modal rows: where the monitor runs on an observer's
    estimates the modal rows of the residual carry the filter's errors (an event on joint
    1 alone shows modal rows as large as r1), and the diagnosis, which fits them, reads
    motor-2 faults as forearm contacts.

  A link-1 contact acts on the joint-1 residual exactly as a motor-1 fault (the paper's
  isolation cannot tell them apart), so these rules never say ``contact_link_1``.

  The label is the rule's answer at the last step it named something, held while the
  residual drops below its threshold (an instantaneous label drops to none when a fault's
  torque crosses zero).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from numbers import Real
from typing import TYPE_CHECKING, Any

import numpy as np

from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.dynamics.plant_realism import DEFAULT_SMOOTHING_VELOCITY
from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.interface import Detection, Detector, Readings, reset_mask
from flexarm_gym.monitor.calibration import calibrate_thresholds, extreme_value_thresholds
from flexarm_gym.monitor.core import MAX_SENSOR_THRESHOLD, MonitorCore, MonitorSettings
from flexarm_gym.monitor.friction_fit import FrictionFit
from flexarm_gym.monitor.sensor_check import (
    DEFAULT_KINEMATIC_THRESHOLD,
    DEFAULT_OBSERVER_THRESHOLD,
    JUMP_LEVEL_FLOOR,
    RATE_EVIDENCE_WINDOW,
    RATE_THRESHOLD_FLOOR,
    SENSOR_DIAGNOSIS_LABELS,
    RateCheck,
    TipJumpCheck,
)
from flexarm_gym.scenario import SENSORS

if TYPE_CHECKING:
    from flexarm_gym.fdi.data import LabelledData

__all__ = ["CALIBRATION_TAILS", "LABEL_RULES", "CompensatedMonitorDetector", "MonitorDetector"]

#: The isolation rules a :class:`MonitorDetector` can apply.
LABEL_RULES = ("isolation", "diagnosis", "identification", "joints")

# The paper's isolation codes (bit 0: joint 1, bit 1: joint 2) as benchmark labels.
_ISOLATION_LABELS = np.array([L.NONE, L.ACTUATOR_1, L.ACTUATOR_2, L.CONTACT_LINK_2])
# The complete residual's diagnosis as benchmark labels.
_DIAGNOSIS_LABELS = {
    "none": L.NONE,
    "joint_1": L.ACTUATOR_1,
    "motor_2": L.ACTUATOR_2,
    "joint_1+motor_2": L.ACTUATOR_1,
    "forearm_contact": L.CONTACT_LINK_2,
}
# The sensor check's codes (SENSOR_DIAGNOSIS_LABELS order) as benchmark labels.
_SENSOR_LABELS = np.array(
    [
        L.SENSOR_CODES[SENSORS.index(name.removeprefix("sensor_"))]
        for name in SENSOR_DIAGNOSIS_LABELS
    ]
)
#: How :class:`CompensatedMonitorDetector` sets its bases from the fault-free excess.
CALIBRATION_TAILS = ("gumbel", "empirical")
# The Gumbel tail's block (s): long against the residual's 200 ms filter (Kr = 5), so the
# blocks' maxima are nearly independent, short enough for many blocks per episode.
_TAIL_BLOCK = 1.0
# The identified kinds that are no fault (or not yet one).
_NO_FAULT_KINDS = ("none", "unknown")
# A diverged filter's score: above any finite residual ratio, and finite for the rankings.
_DIVERGED_SCORE = 1e12


class MonitorDetector(Detector):
    """The package's monitor as a benchmark detector (see the module docstring).

    Args:
        monitor: The monitor's options (those of :class:`flexarm_gym.wrappers.ResidualMonitor`:
            ``gain``, ``threshold``, ``state_source``, ``observer``, ``blanking``,
            ``uncertainty``, ``identification``, ...), validated by
            :class:`flexarm_gym.monitor.core.MonitorSettings` when the detector is fitted.
        labels: The isolation rule, one of :data:`LABEL_RULES`; ``"identification"`` turns
            the monitor's ``identification`` on.
        name: The leaderboard's name.
        diagnosis_window: With the ``"diagnosis"``, ``"identification"`` and ``"joints"``
            rules, how long (s) after the first detection the complete residual is gathered
            before the rule names the event (0: at each crossing, the label held). With a
            window, the label is none until the window has passed, then the rule's answer
            for the window's principal direction (the dominant eigenvector of the sum of
            r r^T over the window's step-end residuals, at the window's largest residual
            norm; with ``"joints"``, of the joint rows only), held for the episode, the
            sensor check's label overriding it. Why: at the first crossing the residual is
            inside the event's transient, and a forearm contact's second joint residual
            often crosses tens of ms after its first (read at the crossing, the joints rule
            names motor 1); a sign-free principal direction keeps a fault whose torque
            changes sign from averaging out.

    Raises:
        ValueError: For an unknown rule, a negative or non-finite window, or (at
            :meth:`fit`) a bad monitor option.
    """

    def __init__(
        self,
        monitor: Mapping[str, Any] | None = None,
        labels: str = "diagnosis",
        name: str = "monitor",
        diagnosis_window: float = 0.0,
    ) -> None:
        super().__init__()
        if labels not in LABEL_RULES:
            raise ValueError(f"labels must be one of {LABEL_RULES}, got {labels!r}")
        window = float(diagnosis_window) if isinstance(diagnosis_window, Real) else math.nan
        if isinstance(diagnosis_window, bool) or not (math.isfinite(window) and window >= 0.0):
            raise ValueError(
                f"diagnosis_window must be a finite number of seconds >= 0, got "
                f"{diagnosis_window!r}"
            )
        if window > 0.0 and labels == "isolation":
            raise ValueError(
                "diagnosis_window applies to the 'diagnosis' and 'identification' rules, "
                "not to the paper's 'isolation' rule"
            )
        self.diagnosis_window = window
        if monitor is not None and not isinstance(monitor, Mapping):
            raise ValueError(f"monitor must be a dict of monitor options, got {monitor!r}")
        self.monitor = dict(monitor or {})
        if labels == "identification" and not self.monitor.get("identification"):
            self.monitor["identification"] = True
        self.labels = labels
        self.name = name
        self.settings: MonitorSettings | None = None
        self.core: MonitorCore | None = None
        self.needs_state = self.monitor.get("state_source", "measured") == "measured"
        self._label = np.zeros(0, dtype=np.int64)
        self._codes = np.zeros(0, dtype=np.int64)
        # The window's gathered residual: the sum of r r^T (N, nq, nq), the steps gathered
        # (-1: diagnosed), the window's end (s) and its largest |r|.
        self._scatter = np.zeros((0, 0, 0))
        self._gathered = np.zeros(0, dtype=np.int64)
        self._window_end = np.zeros(0)
        self._window_peak = np.zeros((0, 2))

    def fit(self, data: LabelledData | None = None) -> MonitorDetector:
        """Build the monitor for the data's env (its nominal model and sample period).

        Nothing is learned: the thresholds are the options' (calibrate them with
        :mod:`flexarm_gym.monitor.calibration`). Without data, the default Flexarm and 1 ms.
        """
        meta = {} if data is None else data.meta
        model = meta.get("model")
        model = FlexarmModel() if model is None else FlexarmModel.from_dict(model)
        self.settings = MonitorSettings.create(model, meta.get("sim_dt", 1e-3), self.monitor)
        self.core = None
        return self

    def reset(self, envs: int | np.ndarray, readings: Readings | None = None) -> None:
        """Start the episodes of ``envs`` (N, or a mask) from their first ``readings``."""
        if self.settings is None:
            self.fit(None)
        mask, n = reset_mask(envs, self.n_envs)
        if self.core is None or self.core.n_envs != n or isinstance(envs, int | np.integer):
            self.core = MonitorCore(self.settings, n)
            self._label = np.zeros(n, dtype=np.int64)
            self._codes = np.zeros(n, dtype=np.int64)  # the isolation codes of the last step
            self._scatter = np.zeros((n, self.settings.model.nq, self.settings.model.nq))
            self._gathered = np.zeros(n, dtype=np.int64)
            self._window_end = np.full(n, np.inf)
            self._window_peak = np.zeros((n, 2))
        self.n_envs = n
        nq = self.settings.model.nq
        q = np.zeros((n, nq))
        outputs = np.zeros((n, 3))
        if readings is not None:
            outputs = np.asarray(readings.outputs, dtype=float)[:, 0]
            if readings.q is not None:
                q = np.asarray(readings.q, dtype=float)[:, 0]
        if self.core.nz == 0 and readings is not None and readings.q is None:
            raise ValueError(
                f"detector {self.name!r} runs on the measured full state (state_source="
                "'measured'), and these readings have none: use a setting that measures it"
            )
        self.core.reset(mask, q, outputs)
        self._label[mask] = L.NONE
        self._codes[mask] = 0
        self._scatter[mask] = 0.0
        self._gathered[mask] = 0
        self._window_end[mask] = np.inf
        self._window_peak[mask] = 0.0

    @property
    def fault_estimate(self) -> dict[str, np.ndarray] | None:
        """The fault identification's estimates of every env ((N, 2) each), or None."""
        if self.core is None or self.core.identifier is None:
            return None
        return self.core.identifier.estimates()

    def update(self, readings: Readings, commanded_torque: np.ndarray, t: np.ndarray) -> Detection:
        """Run the monitor over the step's samples and report each env (module docstring)."""
        self._advance(readings, commanded_torque)
        core = self.core
        t = np.asarray(t, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = core.step_peak / core.reported[:, :2]
        score = np.nan_to_num(ratio, nan=0.0, posinf=0.0).max(axis=1)
        first = core.first_detection.copy()
        sensor_codes, sensor_time = self._sensor_findings(readings)
        # The paper's monitor (its isolation rule) has no sensor check: its residual alone.
        alarm_time = first if self.labels == "isolation" else np.minimum(first, sensor_time)
        diverged = core.diverged
        alarm = np.isfinite(alarm_time) | diverged
        score = np.where(diverged, _DIVERGED_SCORE, score)
        alarm_time = np.where(np.isfinite(alarm_time), alarm_time, t)
        if self.diagnosis_window > 0.0:
            now = self._windowed_labels(sensor_codes, first, t)
        else:
            now = self._labels_now(sensor_codes)
        named = now != L.NONE
        self._label[named] = now[named]
        return Detection(alarm, self._label.copy(), score, alarm_time)

    def _sensor_findings(self, readings: Readings) -> tuple[np.ndarray, np.ndarray]:
        """The named sensor (codes of ``SENSOR_DIAGNOSIS_LABELS``, -1: none) and its time.

        The monitor's sensor check; :class:`CompensatedMonitorDetector` adds its rate check.
        """
        check = self.core.sensor_check
        return check.codes, check.detection_time

    def _advance(self, readings: Readings, commanded_torque: np.ndarray) -> None:
        """Run the monitor core over the step's samples (no labels, no scores)."""
        core = self.core
        if core is None:
            raise ValueError(f"detector {self.name!r}: call reset() before update()")
        outputs = np.ascontiguousarray(readings.outputs, dtype=float)
        q, qd = readings.q, readings.qd
        if q is None or qd is None:
            if core.nz == 0:
                raise ValueError(
                    f"detector {self.name!r} runs on the measured full state, and these "
                    "readings have none"
                )
            # The observer-fed monitor estimates the state from the outputs: the measured
            # state arrays are its workspace's shape only.
            q = qd = np.zeros((*outputs.shape[:2], core.nq))
        core.update(
            np.ascontiguousarray(q, dtype=float),
            np.ascontiguousarray(qd, dtype=float),
            outputs if core.needs_readings else None,
            np.ascontiguousarray(readings.n_samples, dtype=np.int64),
            np.ascontiguousarray(readings.first_sample, dtype=np.int64),
            np.ascontiguousarray(commanded_torque, dtype=float),
        )

    def _labels_now(self, sensor_codes: np.ndarray) -> np.ndarray:
        """Each env's label from this step's residual (and sensor check), by the rule.

        The diagnosis (a least-squares contact fit, the costly part of a step) runs where a
        residual is above its threshold and either no label is held yet or the joints above
        threshold changed; elsewhere the held label stands.
        """
        core = self.core
        codes = core.isolation_codes()
        if self.labels == "isolation":
            return _ISOLATION_LABELS[codes]
        if self.labels == "joints":
            out = _ISOLATION_LABELS[codes]
            sensed = sensor_codes >= 0
            out[sensed] = _SENSOR_LABELS[sensor_codes[sensed]]
            return out
        out = np.where(codes != 0, self._label, L.NONE)
        fresh = (codes != 0) & ((self._label == L.NONE) | (codes != self._codes))
        self._codes = codes
        isolator = self.settings.isolator
        estimates = None  # read only where the diagnosis names both motors
        for i in np.flatnonzero(fresh):
            diagnosis, _ = isolator.diagnose(core.R[i, 0], core.q_last[i], core.reported[i, :2])
            if diagnosis == "joint_1+motor_2" and self.labels == "identification":
                estimates = self.fault_estimate if estimates is None else estimates
                out[i] = _identified_motor(estimates, i)
            else:
                out[i] = _DIAGNOSIS_LABELS[diagnosis]
        sensed = sensor_codes >= 0
        out[sensed] = _SENSOR_LABELS[sensor_codes[sensed]]
        return out

    def _windowed_labels(
        self, sensor_codes: np.ndarray, first: np.ndarray, t: np.ndarray
    ) -> np.ndarray:
        """Each env's label with a diagnosis window (the ``diagnosis_window`` argument)."""
        core = self.core
        out = np.full(self.n_envs, L.NONE, dtype=np.int64)
        started = np.isfinite(first) & ~np.isfinite(self._window_end)
        self._window_end[started] = first[started] + self.diagnosis_window
        gathering = np.isfinite(self._window_end) & (self._gathered >= 0)
        r = core.R[gathering, 0]
        self._scatter[gathering] += r[:, :, None] * r[:, None, :]
        # The largest |r| and |r_theta| of the window.
        size = np.stack([np.linalg.norm(r, axis=1), np.linalg.norm(r[:, :2], axis=1)], axis=1)
        self._window_peak[gathering] = np.maximum(self._window_peak[gathering], size)
        self._gathered[gathering] += 1
        # Due: the window has passed (a step ends within half a sample of its end: t is
        # a sum of steps).
        due = np.flatnonzero(gathering & (t >= self._window_end - 0.5 * self.settings.dt))
        isolator = self.settings.isolator
        estimates = None  # read only where the diagnosis names both motors
        for i in due:
            # At the window's largest residual size: the rules compare the rows with the
            # thresholds (which rows crossed), as they do the residual at a crossing.
            if self.labels == "joints":
                _, vectors = np.linalg.eigh(self._scatter[i, :2, :2])
                direction = np.abs(vectors[:, -1]) * self._window_peak[i, 1]
                exceeds = direction >= core.reported[i, :2]
                out[i] = _ISOLATION_LABELS[int(exceeds[0]) + 2 * int(exceeds[1])]
                self._gathered[i] = -1
                continue
            _, vectors = np.linalg.eigh(self._scatter[i])
            direction = vectors[:, -1] * self._window_peak[i, 0]
            diagnosis, _ = isolator.diagnose(direction, core.q_last[i], core.reported[i, :2])
            if diagnosis == "joint_1+motor_2" and self.labels == "identification":
                estimates = self.fault_estimate if estimates is None else estimates
                out[i] = _identified_motor(estimates, i)
            else:
                out[i] = _DIAGNOSIS_LABELS[diagnosis]
            self._gathered[i] = -1  # diagnosed: the label is held
        sensed = sensor_codes >= 0
        out[sensed] = _SENSOR_LABELS[sensor_codes[sensed]]
        return out


class CompensatedMonitorDetector(MonitorDetector):
    """The monitor with the plant's friction and actuator lag in its nominal model, fitted.

    What :meth:`fit` does on the training data (and the validation split, if given), in
    this order, before the monitor is built as :class:`MonitorDetector`'s:

    1. the actuator lag: the nominal actuator's bandwidth, the training env's
       ``actuator_bandwidth`` (a datasheet figure, what the env was built with; none if it
       has none), given to the monitor's ``actuator_bandwidth``;
    2. the friction: identified by :class:`flexarm_gym.monitor.friction_fit.FrictionFit`
       (least squares of the joint residual on the friction law's filtered features) on the
       training split's fault-free steps (each episode's steps before its onset), with the
       monitor lag-compensated and friction-free, the smooth sign's width that of the
       training env's friction (the law's default without); given to the monitor's
       ``friction``;
    3. the thresholds: the base of ``base + scale sigma(t)`` calibrated as the measured-output
       study calibrates the observer monitor's
       (:func:`flexarm_gym.monitor.calibration.calibrate_thresholds` on the per-episode
       maxima of the excess ``peak |r| - scale sigma``, episode false-alarm rate
       ``false_alarm_rate``, times ``margin``), on the validation split's fault-free steps
       (the training split's without one), with the compensation on; with
       ``tail="gumbel"`` (the default) not at the largest excess seen but at the Gumbel
       tail of its 1 s block maxima extrapolated to a whole episode after blanking
       (:func:`flexarm_gym.monitor.calibration.extreme_value_thresholds`): the validation
       split's few episodes, most observed only until their onset, cannot hold a 1 %
       episode rate empirically, and the tail's width is the calibration's own statistics
       (no factor tuned on the test);
    4. the sensor checks, on the same fault-free steps and by the same Gumbel tail, each at
       ``sensor_false_alarm_rate``: the monitor's sensor check
       (:mod:`flexarm_gym.monitor.sensor_check`; one ``sensor_threshold`` for its three
       rows, from their step-end values) and, where the readings have the motor rates
       (:attr:`~flexarm_gym.fdi.interface.Readings.rates`), the motor-rate check
       (:class:`~flexarm_gym.monitor.sensor_check.RateCheck`: its thresholds per motor, and
       its jump levels at the tail of the largest ``|rho|`` over an evidence window), and
       with the observer the tip check
       (:class:`~flexarm_gym.monitor.sensor_check.TipJumpCheck`: the tip reading's change
       against the filter's tip-rate estimate, sample by sample, its level at the tail of
       its step maxima). Each is kept above a floor: the monitor's check
       above its default threshold, which covers the filter's rate lag under an actuator
       fault or a contact (fault-free data cannot show it), the tip check above that lag
       over one sample, the rate check above
       :data:`~flexarm_gym.monitor.sensor_check.RATE_THRESHOLD_FLOOR` and
       :data:`~flexarm_gym.monitor.sensor_check.JUMP_LEVEL_FLOOR`.

    The rate and tip checks then run beside the monitor: the first to name a sensor (the
    monitor's sensor check included) raises the alarm and gives the label, overriding the
    residual's as the monitor's sensor check does. The rate check names a sensor no
    residual sees (a rate bias only changes the command the monitor knows) and an encoder
    bias at its jump, before the residual crosses; the tip check a tip-sensor bias at its
    jump, which the low-passed check sees only when large. The score is the largest of the
    residual's (:class:`MonitorDetector`'s) and each check's statistic over its threshold.

    Args:
        monitor: The monitor's options (as :class:`MonitorDetector`'s); ``friction``,
            ``actuator_bandwidth`` and ``threshold`` are set by :meth:`fit`.
        labels: The isolation rule (:data:`LABEL_RULES`).
        name: The leaderboard's name.
        false_alarm_rate: The calibration's target episode false-alarm rate, in (0, 1).
        margin: The factor on the calibrated bases, > 0.
        tail: ``"gumbel"`` (the block maxima's extreme-value tail) or ``"empirical"`` (the
            largest per-episode excess, as the measured-output study calibrates; use it
            with ``margin=1.25``).
        sensor_false_alarm_rate: Each sensor check's episode false-alarm rate, in (0, 1);
            None: a tenth of ``false_alarm_rate``, so that the three alarms together stay
            within 1.2 times it.

    Attributes:
        fitted_friction: The identified ``friction`` option (after :meth:`fit`), or None.
        fitted_thresholds: The calibrated bases (2,) (N m), or None.
        fitted_sensor_threshold: The monitor's calibrated ``sensor_threshold`` (rad/s).
        fitted_rate_thresholds: The rate check's thresholds (2,) (rad/s), or None (no
            rates in the data).
        fitted_jump_levels: The rate check's jump levels (2,) (rad), or None.
        fitted_tip_level: The tip check's jump level (rad), or None (no observer).
    """

    def __init__(
        self,
        monitor: Mapping[str, Any] | None = None,
        labels: str = "diagnosis",
        name: str = "observer_compensated",
        false_alarm_rate: float = 0.01,
        margin: float = 1.0,
        tail: str = "gumbel",
        diagnosis_window: float = 0.0,
        sensor_false_alarm_rate: float | None = None,
    ) -> None:
        super().__init__(monitor, labels, name, diagnosis_window)
        if tail not in CALIBRATION_TAILS:
            raise ValueError(f"tail must be one of {CALIBRATION_TAILS}, got {tail!r}")
        self.tail = tail
        for key in ("friction", "actuator_bandwidth"):
            if self.monitor.get(key) is not None:
                raise ValueError(
                    f"CompensatedMonitorDetector fits {key!r} itself; got {key}="
                    f"{self.monitor[key]!r} (use MonitorDetector to give it)"
                )
        # Checked here, not only at fit: bad input fails before any episode runs.
        calibrate_thresholds(np.zeros((1, 1, 2)), false_alarm_rate, margin)
        if sensor_false_alarm_rate is None:
            sensor_false_alarm_rate = false_alarm_rate / 10.0
        calibrate_thresholds(np.zeros((1, 1, 2)), sensor_false_alarm_rate)
        self.false_alarm_rate = false_alarm_rate
        self.sensor_false_alarm_rate = sensor_false_alarm_rate
        self.margin = margin
        self.fitted_friction: dict[str, Any] | None = None
        self.fitted_thresholds: np.ndarray | None = None
        self.fitted_sensor_threshold: float | None = None
        self.fitted_rate_thresholds: np.ndarray | None = None
        self.fitted_jump_levels: np.ndarray | None = None
        self.fitted_tip_level: float | None = None
        self._rate: RateCheck | None = None
        self._tip: TipJumpCheck | None = None

    def fit(
        self, data: LabelledData | None = None, validation: LabelledData | None = None
    ) -> CompensatedMonitorDetector:
        """Fit the lag, the friction and the thresholds (the class docstring), then build."""
        if data is None:
            raise ValueError(f"detector {self.name!r} is fitted on labelled data, got None")
        env = data.meta.get("env_kwargs") or {}
        base = {**self.monitor, "actuator_bandwidth": env.get("actuator_bandwidth")}
        # The smooth sign's width is the law's shape, not a coefficient: the training env's
        # (its friction's ``smoothing_velocity``), else the law's default.
        smoothing = (env.get("joint_friction") or {}).get(
            "smoothing_velocity", DEFAULT_SMOOTHING_VELOCITY
        )
        # 2. The friction, from the residual of the lag-compensated, friction-free monitor.
        fitting = MonitorDetector({**base, "friction": None}, self.labels, self.name).fit(data)
        fit = None

        def observe(core: MonitorCore, readings: Readings, step: int, was_armed, use) -> None:
            nonlocal fit
            if fit is None:
                fit = FrictionFit(core, smoothing)
            estimates = core.estimates
            qd = readings.qd if estimates is None else estimates[1]
            fit.observe(qd, readings.n_samples, was_armed, use)

        _replay_fault_free(fitting, data, observe)
        self.fitted_friction = fit.solve()
        # 3. The thresholds, on the compensated monitor's fault-free excess.
        compensated = {**base, "friction": self.fitted_friction}
        calibrating = MonitorDetector(compensated, self.labels, self.name).fit(data)
        held_out = data if validation is None else validation
        shape = (held_out.n_episodes, held_out.n_steps)
        excess = np.full((*shape, 2), np.nan)
        # The sensor checks' fault-free traces: the monitor's check (its theta rows, y_tip)
        # and the rate check's low-passed residual and jumps per motor.
        sensor_trace = np.full((*shape, 2), np.nan)
        rate_trace = np.full((*shape, 2), np.nan)
        jump_trace = np.full((*shape, 2), np.nan)
        tip_trace = np.full(shape, np.nan)
        rate = RateCheck(calibrating.settings.dt, held_out.n_episodes)
        tip = TipJumpCheck(calibrating.settings.model, calibrating.settings.dt, shape[0])
        scale = calibrating.settings.uncertainty_scale

        def record(core: MonitorCore, readings: Readings, step: int, was_armed, use) -> None:
            # A step's excess over sigma(t)'s part (NaN where blanked or not fault-free).
            rows = use & core.armed & ~core.diverged
            sigma = core.reported[:, 2:4]
            excess[rows, step] = (core.step_peak - scale * sigma)[rows]
            # The sensor checks run from the first sample (no blanking).
            live = use & ~core.diverged
            check = np.abs(core.sensor_check.residual)
            sensor_trace[live, step, 0] = check[live, :2].max(axis=1)
            sensor_trace[live, step, 1] = check[live, 2]
            if readings.rates is not None:
                rate.update(
                    readings.outputs, readings.rates, readings.n_samples, readings.first_sample
                )
                rate_trace[use, step] = rate.step_peak[use]
                jump_trace[use, step] = rate.step_jump[use]
            if core.estimates is not None:
                tip.update(
                    readings.outputs, core.estimates[1], readings.n_samples, readings.first_sample
                )
                tip_trace[live, step] = tip.step_jump[live]

        _replay_fault_free(calibrating, held_out, record)
        seen = np.isfinite(excess).any(axis=(1, 2))
        if not seen.any():
            raise ValueError(f"detector {self.name!r}: no fault-free step to calibrate on")
        if self.tail == "empirical":
            bases = calibrate_thresholds(excess[seen], self.false_alarm_rate)
        else:
            step = float(np.median(np.diff(held_out.t[0])))
            block = max(1, int(round(_TAIL_BLOCK / step)))
            blanked = int(math.ceil(calibrating.settings.blanking / step - 1e-9))
            bases = extreme_value_thresholds(
                excess[seen], self.false_alarm_rate, block, max(block, held_out.n_steps - blanked)
            )
        self.fitted_thresholds = bases * self.margin
        self._fit_sensor_checks(held_out, sensor_trace, rate_trace, jump_trace, tip_trace)
        self.monitor = {
            **compensated,
            "threshold": tuple(float(x) for x in self.fitted_thresholds),
            "sensor_threshold": self.fitted_sensor_threshold,
        }
        self._rate = self._tip = None
        return super().fit(data)

    def _fit_sensor_checks(
        self,
        held_out: LabelledData,
        sensor_trace: np.ndarray,
        rate_trace: np.ndarray,
        jump_trace: np.ndarray,
        tip_trace: np.ndarray,
    ) -> None:
        """Step 4 of :meth:`fit`: the sensor checks' thresholds from fault-free traces."""
        step = float(np.median(np.diff(held_out.t[0])))
        block = max(1, int(round(_TAIL_BLOCK / step)))
        exposure = max(block, held_out.n_steps)
        alpha = self.sensor_false_alarm_rate

        def tail(trace: np.ndarray, block_steps: int, exposure_steps: int) -> np.ndarray:
            seen = np.isfinite(trace).any(axis=(1, 2))
            return extreme_value_thresholds(trace[seen], alpha, block_steps, exposure_steps)

        # Never below the check's default floor: fault-free data cannot show how far the
        # filter's rates lag an actuator fault or a contact, which that floor covers
        # (noise-free, the calibration alone would name every motor-2 fault an encoder's).
        floor = DEFAULT_KINEMATIC_THRESHOLD if self.needs_state else DEFAULT_OBSERVER_THRESHOLD
        self.fitted_sensor_threshold = float(
            np.clip(tail(sensor_trace, block, exposure).max(), floor, MAX_SENSOR_THRESHOLD)
        )
        if np.isfinite(rate_trace).any():
            window = max(1, int(round(RATE_EVIDENCE_WINDOW / step)))
            self.fitted_rate_thresholds = np.maximum(
                tail(rate_trace, block, exposure), RATE_THRESHOLD_FLOOR
            )
            self.fitted_jump_levels = np.maximum(tail(jump_trace, window, window), JUMP_LEVEL_FLOOR)
        else:
            self.fitted_rate_thresholds = self.fitted_jump_levels = None
        self.fitted_tip_level = None
        if np.isfinite(tip_trace).any():
            # One column: the tail's split of the rate over two columns halves it (safe side).
            level = tail(np.repeat(tip_trace[..., None], 2, axis=2), block, exposure)[0]
            # The same floor over one sample: the filter's rate lag under an event.
            sample = float(held_out.meta.get("sim_dt", 1e-3))
            self.fitted_tip_level = float(max(level, DEFAULT_OBSERVER_THRESHOLD * sample))

    def reset(self, envs: int | np.ndarray, readings: Readings | None = None) -> None:
        """Start the episodes of ``envs`` (the monitor's, the rate and tip checks')."""
        super().reset(envs, readings)
        mask, n = reset_mask(envs, self.n_envs)
        fresh = isinstance(envs, int | np.integer)
        if self.fitted_rate_thresholds is not None:
            if self._rate is None or self._rate.n_envs != n or fresh:
                self._rate = RateCheck(
                    self.settings.dt, n, self.fitted_rate_thresholds, self.fitted_jump_levels
                )
            self._rate.reset(mask)
        if self.fitted_tip_level is not None:
            if self._tip is None or self._tip.n_envs != n or fresh:
                self._tip = TipJumpCheck(
                    self.settings.model, self.settings.dt, n, self.fitted_tip_level
                )
            self._tip.reset(mask)

    def update(self, readings: Readings, commanded_torque: np.ndarray, t: np.ndarray) -> Detection:
        """The monitor's detection, its score the largest of the residual's and the checks'.

        Each check's score is its statistic over its threshold (the rate check's step peak
        of ``|low-passed rho / dt|``, the tip check's of ``|rho|``), so the score is still
        at least 1 exactly where something crossed.
        """
        detection = super().update(readings, commanded_torque, t)
        scores = [detection.score]
        if self._rate is not None and readings.rates is not None:
            scores.append((self._rate.step_peak / self._rate.thresholds).max(axis=1))
        if self._tip is not None and self.core.estimates is not None:
            scores.append(self._tip.step_jump / self._tip.level)
        return detection._replace(score=np.max(scores, axis=0))

    def _advance(self, readings: Readings, commanded_torque: np.ndarray) -> None:
        """The monitor's step, then the rate check and the tip check on the same samples."""
        super()._advance(readings, commanded_torque)
        if self._rate is not None and readings.rates is not None:
            self._rate.update(
                readings.outputs, readings.rates, readings.n_samples, readings.first_sample
            )
        estimates = self.core.estimates
        if self._tip is not None and estimates is not None:
            self._tip.update(
                readings.outputs, estimates[1], readings.n_samples, readings.first_sample
            )

    def _sensor_findings(self, readings: Readings) -> tuple[np.ndarray, np.ndarray]:
        """The monitor's sensor check, the rate and the tip check: the first to name one."""
        codes, times = super()._sensor_findings(readings)
        for check in (self._rate, self._tip):
            if check is None:
                continue
            other_codes, other_times = check.codes, check.detection_time
            first = (other_codes >= 0) & (other_times < times)
            codes, times = np.where(first, other_codes, codes), np.minimum(times, other_times)
        return codes, times


def _replay_fault_free(detector: MonitorDetector, data: LabelledData, observe: Any) -> None:
    """Run ``detector``'s monitor over ``data`` as long as some episode is fault-free.

    After every step, ``observe(core, readings, step, was_armed, use)``: ``was_armed`` the
    monitor's arming before the step, ``use`` the episodes whose step ends before their
    onset (and within their length).
    """
    detector.reset(data.n_episodes, data.reset_readings())
    steps = np.arange(data.n_steps)
    fault_free = (data.t < data.onset[:, None]) & (steps[None, :] < data.length[:, None])
    last = int(np.flatnonzero(fault_free.any(axis=0)).max()) + 1 if fault_free.any() else 0
    for j in range(last):
        readings = data.readings(j)
        was_armed = detector.core.armed
        detector._advance(readings, data.u[:, j])
        observe(detector.core, readings, j, was_armed, fault_free[:, j])


def _identified_motor(estimates: Mapping[str, np.ndarray], i: int) -> int:
    """The motor whose identified fault is the likelier (both joints' residuals crossed)."""
    confidence = np.where(
        np.isin(estimates["kind"][i], _NO_FAULT_KINDS), -1.0, estimates["confidence"][i]
    )
    return L.ACTUATOR_1 if confidence[0] >= confidence[1] else L.ACTUATOR_2
