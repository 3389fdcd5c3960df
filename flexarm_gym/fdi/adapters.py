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
    motor-2 faults as forearm contacts. With ``cross_talk`` (and a diagnosis window), which
    joints the event is on is read from the ratio of the window's joint rows, not from
    their thresholds: a joint whose row is at most ``cross_talk`` times the other's is the
    filter's cross-talk from an event on the other joint (:class:`MonitorDetector`).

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
from flexarm_gym.monitor.core import MonitorCore, MonitorSettings
from flexarm_gym.monitor.friction_fit import FrictionFit
from flexarm_gym.monitor.sensor_check import SENSOR_DIAGNOSIS_LABELS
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
# The factor on the largest cross-talk ratio the training split's motor faults show: the
# few faults of a split see less than the filter's whole spread of it.
_CROSS_TALK_MARGIN = 1.5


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
        cross_talk: With the ``"joints"`` rule and a window, ``(c1, c2)``: the window's
            direction (its joint rows ``|v1|, |v2|``) names joint 1 alone where
            ``|v2| <= c1 |v1|``, else joint 2 alone where ``|v1| <= c2 |v2|``, else both
            (a forearm contact), whatever the thresholds. Why: an event on one joint leaks
            into the other joint's row of the observer-fed residual (the filter's cross-talk,
            a fraction of the event's own row), while a forearm contact drives both rows,
            often the second one below its threshold (its force goes partly into the modes
            the filter estimates). None (the default, and the benchmark's: with ratios
            fitted on a split's few motor faults the rule misnamed test events, the FDI
            guide says how): a row counts where it reaches its threshold.

    Attributes:
        window_direction: (N, 2) the joint rows ``|v1|, |v2|`` of each env's diagnosed
            window direction (N m, at the window's largest size), NaN until diagnosed.

    Raises:
        ValueError: For an unknown rule, a negative or non-finite window, bad cross-talk
            ratios, or (at :meth:`fit`) a bad monitor option.
    """

    def __init__(
        self,
        monitor: Mapping[str, Any] | None = None,
        labels: str = "diagnosis",
        name: str = "monitor",
        diagnosis_window: float = 0.0,
        cross_talk: tuple[float, float] | None = None,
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
        self.cross_talk = None if cross_talk is None else _cross_talk(cross_talk)
        if self.cross_talk is not None and (labels != "joints" or window == 0.0):
            raise ValueError(
                f"cross_talk={cross_talk!r} applies to the 'joints' rule with a "
                f"diagnosis_window > 0, got labels={labels!r}, diagnosis_window={window!r}"
            )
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
        self.window_direction = np.zeros((0, 2))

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
            self.window_direction = np.full((n, 2), np.nan)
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
        self.window_direction[mask] = np.nan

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
        sensor_codes = core.sensor_check.codes
        sensor_time = core.sensor_check.detection_time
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
                self.window_direction[i] = direction
                if self.cross_talk is None:
                    exceeds = direction >= core.reported[i, :2]
                else:
                    exceeds = _joints_by_cross_talk(direction, self.cross_talk)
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
    4. with ``fit_cross_talk`` (the ``"joints"`` rule with a window), the cross-talk ratios
       of :class:`MonitorDetector`'s ``cross_talk``: the calibrated monitor is run over the
       training split's actuator faults, and ``c_j`` is the largest ratio of the other
       joint's row to the faulty joint's in the windows of motor ``j``'s detected faults,
       times 1.5 (the few faults of a split see less than the filter's whole spread); the
       other motor's where motor ``j`` has none, and no cross-talk rule (the thresholds)
       where the split has no detected motor fault or a ratio reaches 1.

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
        diagnosis_window: As :class:`MonitorDetector`'s.
        fit_cross_talk: Fit the joints rule's cross-talk ratios (step 4).

    Attributes:
        fitted_friction: The identified ``friction`` option (after :meth:`fit`), or None.
        fitted_thresholds: The calibrated bases (2,) (N m), or None.
        fitted_cross_talk: The fitted ``cross_talk`` (c1, c2), or None.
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
        fit_cross_talk: bool = False,
    ) -> None:
        super().__init__(monitor, labels, name, diagnosis_window)
        if not isinstance(fit_cross_talk, bool):
            raise ValueError(f"fit_cross_talk must be a bool, got {fit_cross_talk!r}")
        if fit_cross_talk and (labels != "joints" or self.diagnosis_window == 0.0):
            raise ValueError(
                "fit_cross_talk applies to the 'joints' rule with a diagnosis_window > 0, "
                f"got labels={labels!r}, diagnosis_window={diagnosis_window!r}"
            )
        self.fit_cross_talk = fit_cross_talk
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
        self.false_alarm_rate = false_alarm_rate
        self.margin = margin
        self.fitted_friction: dict[str, Any] | None = None
        self.fitted_thresholds: np.ndarray | None = None
        self.fitted_cross_talk: tuple[float, float] | None = None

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
        excess = np.full((held_out.n_episodes, held_out.n_steps, 2), np.nan)
        scale = calibrating.settings.uncertainty_scale

        def record(core: MonitorCore, readings: Readings, step: int, was_armed, use) -> None:
            # A step's excess over sigma(t)'s part (NaN where blanked or not fault-free).
            rows = use & core.armed & ~core.diverged
            sigma = core.reported[:, 2:4]
            excess[rows, step] = (core.step_peak - scale * sigma)[rows]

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
        self.monitor = {**compensated, "threshold": tuple(float(x) for x in self.fitted_thresholds)}
        if self.fit_cross_talk:
            # 4. The cross-talk ratios, from the calibrated monitor on the training faults.
            probe = MonitorDetector(self.monitor, "joints", self.name, self.diagnosis_window)
            self.fitted_cross_talk = _fit_cross_talk(probe.fit(data), data)
            self.cross_talk = self.fitted_cross_talk
        return super().fit(data)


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


def _fit_cross_talk(probe: MonitorDetector, data: LabelledData) -> tuple[float, float] | None:
    """Step 4 of :class:`CompensatedMonitorDetector` (its docstring), with ``probe`` fitted."""
    motors = np.flatnonzero(np.isin(data.event_label, (L.ACTUATOR_1, L.ACTUATOR_2)))
    if not len(motors):
        return None
    faults = data.subset(motors)
    probe.reset(faults.n_episodes, faults.reset_readings())
    for j in range(faults.n_steps):
        probe.update(faults.readings(j), faults.u[:, j], faults.t[:, j])
    # Detected faults only: a window opened by a false alarm before the onset is no fault's.
    seen = np.isfinite(probe.window_direction).all(axis=1)
    seen &= probe.core.first_detection >= faults.onset
    if not seen.any():
        return None
    own = (faults.event_label[seen] == L.ACTUATOR_2).astype(np.int64)
    rows = probe.window_direction[seen]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = rows[np.arange(len(own)), 1 - own] / rows[np.arange(len(own)), own]
    ratio = np.nan_to_num(ratio, nan=np.inf)
    pooled = float(ratio.max())
    fitted = tuple(
        _CROSS_TALK_MARGIN * (float(ratio[own == j].max()) if (own == j).any() else pooled)
        for j in (0, 1)
    )
    return fitted if max(fitted) < 1.0 else None  # type: ignore[return-value]


def _identified_motor(estimates: Mapping[str, np.ndarray], i: int) -> int:
    """The motor whose identified fault is the likelier (both joints' residuals crossed)."""
    confidence = np.where(
        np.isin(estimates["kind"][i], _NO_FAULT_KINDS), -1.0, estimates["confidence"][i]
    )
    return L.ACTUATOR_1 if confidence[0] >= confidence[1] else L.ACTUATOR_2


def _cross_talk(value: Any) -> tuple[float, float]:
    """Two cross-talk ratios in [0, 1), else ValueError naming the value."""
    try:
        ratios = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        ratios = ()
    if (
        isinstance(value, str | bytes)
        or len(ratios) != 2
        or not all(math.isfinite(x) and 0.0 <= x < 1.0 for x in ratios)
    ):
        raise ValueError(f"cross_talk must be two ratios in [0, 1), got {value!r}")
    return ratios  # type: ignore[return-value]


def _joints_by_cross_talk(direction: np.ndarray, cross_talk: tuple[float, float]) -> np.ndarray:
    """Which joints (2,) bool an event is on, from its direction's joint rows |v1|, |v2|."""
    if direction[1] <= cross_talk[0] * direction[0]:
        return np.array([True, False])
    if direction[0] <= cross_talk[1] * direction[1]:
        return np.array([False, True])
    return np.array([True, True])
