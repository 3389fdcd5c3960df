"""The benchmark's learned detectors: PyOD on window features, a 1-D CNN, and a hybrid.

All three read, every control step, only what :class:`flexarm_gym.fdi.Detector` gives (the
step's readings, the commanded torque, the time) and turn it into a vector of *step
features*; a detector decides on the window of the last ``window`` steps' features. The
features of a training split are made by replaying it through the same code that runs
online (:func:`step_feature_trace`), so training and scoring can never disagree on them. Before
an episode's first step the window holds copies of the reset reading's features.

* :class:`PyODDetector`: summaries of the window (the step's features, their window mean and
  their change across it) scored by a PyOD detector (Isolation Forest or ECOD) fitted on
  fault-free steps only. It alarms and scores; it does not isolate (label none).
* :class:`WindowClassifier`: a 1-D CNN over the window of readings (the three outputs and
  their rates over the step, the motor-rate readings and the encoder-against-rate residual
  of :class:`flexarm_gym.monitor.sensor_check.RateCheck`) and commands, trained on the
  per-step labels of the training split; the score is ``1 - p(none)``, the label the
  likeliest event.
* :class:`HybridClassifier`: the same classifier on the monitor's residual over its
  thresholds in force (sigma(t) included), the thresholds, the observer's innovation and the
  commands, from the core's monitor run through :class:`flexarm_gym.fdi.MonitorDetector`,
  and the motor-rate check's encoder-against-rate residual
  (:class:`flexarm_gym.monitor.sensor_check.RateCheck`'s state).

Alarm rule (all three): the score above the detector's threshold for ``persistence`` steps
in a row, latched for the episode. The threshold is the largest persistence-filtered score
of the validation split's fault-free steps (every step before an onset), raised by
``(margin - 1)`` times its magnitude, so that no validation episode false-alarms; without a
validation split, the training one's.

Determinism: a detector's ``seed`` seeds numpy, PyOD's random state and torch
(:func:`torch.manual_seed`); torch runs on ``threads`` threads (1 by default, pinned during
``fit`` and ``update`` and restored after), with deterministic algorithms on: the same seed
gives the same detector and the same scores bit for bit.
"""

from __future__ import annotations

import contextlib
import json
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

# The fdi extra, imported up front: a missing one fails the detector's construction (the
# console script's one-line message), not its training half-way through a run.
import torch
from pyod.models.ecod import ECOD
from pyod.models.iforest import IForest
from torch import nn

from flexarm_gym.fdi import labels as L
from flexarm_gym.fdi.adapters import MonitorDetector
from flexarm_gym.fdi.data import LabelledData
from flexarm_gym.fdi.interface import Detection, Detector, Readings, reset_mask
from flexarm_gym.monitor.sensor_check import RateCheck

__all__ = [
    "HybridClassifier",
    "PyODDetector",
    "WindowClassifier",
    "step_feature_trace",
    "window_views",
]

#: The PyOD models a :class:`PyODDetector` can use.
PYOD_MODELS = ("iforest", "ecod")


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


def _check_positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


class _WindowDetector(Detector):
    """Step features in a ring of ``window`` steps, a score, the persistence alarm rule."""

    def __init__(
        self, window: int, persistence: int, margin: float, seed: int, score_every: int = 1
    ) -> None:
        super().__init__()
        self.window = _check_int("window", window, 2)
        self.score_every = _check_int("score_every", score_every, 1)
        self._held = np.zeros(0)
        self._held_labels = np.zeros(0, dtype=np.int64)
        self._steps = 0
        self.persistence = _check_int("persistence", persistence, 1)
        self.margin = _check_positive("margin", margin)
        self.seed = _check_int("seed", seed, 0)
        self.threshold = np.inf
        self._meta: dict[str, Any] = {}
        self._buffer = np.zeros((0, self.window, 0))
        self._above = np.zeros(0, dtype=np.int64)
        self._latched = np.zeros(0, dtype=bool)
        self._label = np.zeros(0, dtype=np.int64)

    # -- what a subclass provides
    def _start_features(self, mask: np.ndarray, readings: Readings | None) -> np.ndarray:
        """The reset reading's step features of the envs ``mask`` (rows of ``mask``)."""
        raise NotImplementedError

    def _step_features(self, readings: Readings, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(N, C) this step's features."""
        raise NotImplementedError

    def _score(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M,) scores and (M,) labels of any batch of (M, window, C) windows."""
        raise NotImplementedError

    def _learn(self, windows: np.ndarray, labels: np.ndarray, negative: np.ndarray) -> None:
        """Fit on training windows (M, window, C), their labels and fault-free flags."""
        raise NotImplementedError

    # -- the interface
    def reset(self, envs: int | np.ndarray, readings: Readings | None = None) -> None:
        """Start the episodes of ``envs``: their windows filled with the reset features."""
        mask, n = reset_mask(envs, self.n_envs)
        self._reset_extra(envs, mask, readings)
        first = self._start_features(mask, readings)
        if self._buffer.shape[0] != n or isinstance(envs, int | np.integer):
            self._buffer = np.zeros((n, self.window, first.shape[1]))
            self._above = np.zeros(n, dtype=np.int64)
            self._latched = np.zeros(n, dtype=bool)
            self._label = np.zeros(n, dtype=np.int64)
        self.n_envs = n
        self._buffer[mask] = first[:, None, :]
        self._above[mask] = 0
        self._latched[mask] = False
        self._label[mask] = L.NONE
        self._held = np.zeros(n)
        self._held_labels = np.zeros(n, dtype=np.int64)
        self._steps = 0

    def _reset_extra(
        self, envs: int | np.ndarray, mask: np.ndarray, readings: Readings | None
    ) -> None:
        """Reset what a subclass keeps besides the window (before the reset features)."""

    def _push(self, features: np.ndarray) -> np.ndarray:
        self._buffer[:, :-1] = self._buffer[:, 1:]
        self._buffer[:, -1] = features
        return self._buffer

    def update(self, readings: Readings, commanded_torque: np.ndarray, t: np.ndarray) -> Detection:
        """Push the step's features, score the window, apply the alarm rule."""
        if self.n_envs is None:
            raise ValueError(f"detector {self.name!r}: call reset() before update()")
        u = np.asarray(commanded_torque, dtype=float)
        windows = self._push(self._step_features(readings, u, np.asarray(t, dtype=float)))
        # Scored every `score_every` steps (the steps of the episode's clock: resets of a
        # batch are all at once in the benchmark), the score held in between.
        if self._steps % self.score_every == 0:
            with self._pinned():
                self._held, self._held_labels = self._score(windows)
        self._steps += 1
        score, label = self._held.copy(), self._held_labels
        above = score > self.threshold
        self._above = np.where(above, self._above + 1, 0)
        firing = self._above >= self.persistence
        self._latched |= firing
        named = firing & (label != L.NONE)
        self._label[named] = label[named]
        return Detection(self._latched.copy(), self._label.copy(), score)

    def fit(
        self, data: LabelledData | None = None, validation: LabelledData | None = None
    ) -> _WindowDetector:
        """Train on ``data``'s windows; set the threshold from ``validation``'s fault-free steps.

        Args:
            data: The training split (required: these detectors learn).
            validation: The validation split (default: the training one sets the threshold).

        Raises:
            ValueError: Without training data.
        """
        if data is None:
            raise ValueError(f"detector {self.name!r} is learned: fit() needs a training split")
        self._meta = dict(data.meta)
        self._prepare(data)
        features = step_feature_trace(self, data)
        windows = window_views(features, self.window)
        labels, negative = _step_targets(data)
        with self._pinned():
            self._learn(windows, labels, negative)
        self.threshold = self._calibrate(validation if validation is not None else data)
        return self

    def _prepare(self, data: LabelledData) -> None:
        """Set up what the features need from the data's meta (before the replay)."""

    def _calibrate(self, data: LabelledData) -> float:
        """The largest persistence-filtered fault-free score of ``data``, raised by the margin."""
        scores = self.offline_scores(data)
        # A run of `persistence` steps fires at its smallest score.
        p = self.persistence
        filtered = scores if p == 1 else np.lib.stride_tricks.sliding_window_view(
            scores, p, axis=1).min(axis=2)  # fmt: skip
        _, negative = _step_targets(data)
        negative = negative[:, p - 1 :]
        peak = float(filtered[negative].max()) if negative.any() else 0.0
        return peak + (self.margin - 1.0) * abs(peak)

    def offline_scores(self, data: LabelledData, chunk: int = 8192) -> np.ndarray:
        """(E, S) the scores :meth:`update` gives on ``data``, computed in large batches."""
        windows = window_views(step_feature_trace(self, data), self.window)
        e, s = windows.shape[:2]
        steps = np.arange(0, s, self.score_every)
        flat = windows[:, steps].reshape(e * len(steps), *windows.shape[2:])
        with self._pinned():
            parts = [self._score(flat[a : a + chunk])[0] for a in range(0, len(flat), chunk)]
        scores = np.concatenate(parts).reshape(e, len(steps))
        return np.repeat(scores, self.score_every, axis=1)[:, :s]

    @contextlib.contextmanager
    def _pinned(self) -> Iterator[None]:
        yield


def step_feature_trace(detector: Any, data: LabelledData) -> np.ndarray:
    """(E, S, C) the step features ``detector`` computes online, over ``data``'s episodes.

    The same calls as scoring (reset with the first readings, then every step), so a learned
    detector is trained on exactly what it sees when it runs.
    """
    e, s = data.n_episodes, data.n_steps
    mask = np.ones(e, dtype=bool)
    detector._reset_extra(e, mask, data.reset_readings())
    first = detector._start_features(mask, data.reset_readings())
    out = np.zeros((e, s + 1, first.shape[1]))
    out[:, 0] = first
    for j in range(s):
        out[:, j + 1] = detector._step_features(data.readings(j), data.u[:, j], data.t[:, j])
    return out


def window_views(features: np.ndarray, window: int) -> np.ndarray:
    """(E, S, window, C): for each step the window ending at it, reset features before.

    Args:
        features: (E, 1 + S, C): the reset features, then each step's.
        window: Steps per window.
    """
    pad = np.repeat(features[:, :1], window - 1, axis=1)
    padded = np.concatenate([pad, features], axis=1)
    views = np.lib.stride_tricks.sliding_window_view(padded, window, axis=1)
    # (E, S + 1, C, window) -> the windows ending at steps 1..S as (E, S, window, C).
    return views[:, 1:].transpose(0, 1, 3, 2)


def _step_targets(data: LabelledData) -> tuple[np.ndarray, np.ndarray]:
    """(E, S) each step's label and whether it is fault-free (before any onset, in range)."""
    labels = data.labels
    valid = np.arange(data.n_steps)[None, :] < np.asarray(data.length)[:, None]
    negative = valid & (np.asarray(data.t) < np.asarray(data.onset)[:, None])
    return np.where(valid, labels, L.NONE), negative


class _RateRedundancy:
    """The motor-rate check's low-passed encoder-against-rate residual (N, 2) as features.

    :class:`flexarm_gym.monitor.sensor_check.RateCheck` without thresholds (its state only):
    the one computation of that redundancy, zeros where the readings have no rates.
    """

    def _reset_rate_check(self, envs: int | np.ndarray, mask: np.ndarray) -> None:
        check = getattr(self, "_rate_check", None)
        if check is None or check.n_envs != len(mask) or isinstance(envs, int | np.integer):
            self._rate_check = RateCheck(float(self._meta.get("sim_dt", 1e-3)), len(mask))
        self._rate_check.reset(mask)

    def _rate_features(self, readings: Readings) -> np.ndarray:
        n = np.asarray(readings.outputs).shape[0]
        if readings.rates is None:
            return np.zeros((n, 2))
        self._rate_check.update(
            readings.outputs, readings.rates, readings.n_samples, readings.first_sample
        )
        return self._rate_check.state.copy()


class _ReadingFeatures(_RateRedundancy):
    """Step features: the 3 outputs at the step's end, their rates, u, the rate readings.

    And the motor-rate check's encoder-against-rate residual (:class:`_RateRedundancy`).
    """

    n_channels = 12

    def _reset_extra(
        self, envs: int | np.ndarray, mask: np.ndarray, readings: Readings | None
    ) -> None:
        self._reset_rate_check(envs, mask)

    def _start_features(self, mask: np.ndarray, readings: Readings | None) -> np.ndarray:
        n = int(mask.sum())
        out = np.zeros((n, self.n_channels))
        if readings is not None:
            out[:, :3] = np.asarray(readings.outputs, dtype=float)[mask, 0]
            if readings.rates is not None:
                out[:, 8:10] = np.asarray(readings.rates, dtype=float)[mask, 0]
        return out

    def _step_features(self, readings: Readings, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        outputs = np.asarray(readings.outputs, dtype=float)
        k = np.maximum(np.asarray(readings.n_samples), 1)
        rows = np.arange(outputs.shape[0])
        last = outputs[rows, k]
        rate = (last - outputs[:, 0]) / (k[:, None] * float(self._meta.get("sim_dt", 1e-3)))
        if readings.rates is None:
            measured = np.zeros((len(rows), 2))
        else:
            measured = np.asarray(readings.rates, dtype=float)[rows, k]
        return np.concatenate([last, rate, u, measured, self._rate_features(readings)], axis=1)


class PyODDetector(_ReadingFeatures, _WindowDetector):
    """An unsupervised PyOD detector on window summaries, fitted on fault-free steps only.

    Args:
        model: ``"iforest"`` (Isolation Forest, seeded) or ``"ecod"`` (no randomness; its
            score of a row depends on the rest of the batch, since PyOD's ECOD re-ranks the
            training data with every call's rows, and each call costs a pass over the
            training data: the benchmark uses the forest).
        window: Steps per window.
        persistence: Steps in a row above the threshold before an alarm.
        margin: The threshold is the largest fault-free validation score plus ``margin - 1``
            times its magnitude (1: that score itself).
        score_every: Score every this-many steps and hold the score in between (the PyOD
            models' per-call cost dominates a step).
        max_train: At most this many fault-free training windows (evenly subsampled).
        n_estimators: The Isolation Forest's trees.
        seed: The random state.
        name: The leaderboard's name.

    Raises:
        ValueError: For a bad argument.
    """

    def __init__(
        self,
        model: str = "iforest",
        window: int = 25,
        persistence: int = 3,
        margin: float = 1.0,
        score_every: int = 5,
        max_train: int = 20_000,
        n_estimators: int = 50,
        seed: int = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(window, persistence, margin, seed, score_every)
        if model not in PYOD_MODELS:
            raise ValueError(f"model must be one of {PYOD_MODELS}, got {model!r}")
        self.model = model
        self.max_train = _check_int("max_train", max_train, 10)
        self.n_estimators = _check_int("n_estimators", n_estimators, 1)
        self.name = name or f"pyod_{model}"
        self._pyod: Any = None
        self._scale = np.ones(1)

    def _summaries(self, windows: np.ndarray) -> np.ndarray:
        now = windows[..., -1, :]
        return (
            np.concatenate([now, windows.mean(axis=-2), now - windows[..., 0, :]], axis=-1)
            / self._scale
        )

    def _learn(self, windows: np.ndarray, labels: np.ndarray, negative: np.ndarray) -> None:
        x = windows[negative]
        take = np.linspace(0, len(x) - 1, min(self.max_train, len(x))).astype(np.int64)
        self._scale = np.ones(1)
        x = self._summaries(x[take])
        self._scale = np.maximum(x.std(axis=0), 1e-12)
        x = x / self._scale
        self._pyod = (
            IForest(n_estimators=self.n_estimators, random_state=self.seed, n_jobs=1)
            if self.model == "iforest"
            else ECOD(n_jobs=1)
        )
        self._pyod.fit(x)

    def _score(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        scores = np.asarray(self._pyod.decision_function(self._summaries(windows)), dtype=float)
        return scores, np.zeros(len(scores), dtype=np.int64)


class WindowClassifier(_ReadingFeatures, _WindowDetector):
    """A supervised 1-D CNN on windows of readings and commands, predicting the label.

    Args:
        window: Steps per window.
        channels: Convolution channels.
        epochs: Passes over the training windows.
        stride: Train on every this-many-th step's window.
        persistence: Steps in a row above the threshold before an alarm.
        margin: The threshold is the largest fault-free validation score plus ``margin - 1``
            times its magnitude (1: that score itself).
        threads: torch threads (pinned during fit and update).
        seed: Seeds the initialization and the batches' order.
        name: The leaderboard's name.

    Raises:
        ValueError: For a bad argument.
    """

    def __init__(
        self,
        window: int = 32,
        channels: int = 16,
        epochs: int = 4,
        stride: int = 8,
        persistence: int = 3,
        margin: float = 1.0,
        threads: int = 1,
        seed: int = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(window, persistence, margin, seed)
        self.channels = _check_int("channels", channels, 1)
        self.epochs = _check_int("epochs", epochs, 1)
        self.stride = _check_int("stride", stride, 1)
        self.threads = _check_int("threads", threads, 1)
        self.name = name or "cnn_classifier"
        self._net: Any = None
        self._mean = np.zeros(1)
        self._std = np.ones(1)

    @contextlib.contextmanager
    def _pinned(self) -> Iterator[None]:
        before = torch.get_num_threads()
        torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            torch.set_num_threads(before)

    def _learn(self, windows: np.ndarray, labels: np.ndarray, negative: np.ndarray) -> None:
        torch.manual_seed(self.seed)
        deterministic = torch.are_deterministic_algorithms_enabled()
        torch.use_deterministic_algorithms(True)
        try:
            self._train(windows, labels)
        finally:
            torch.use_deterministic_algorithms(deterministic)

    def _train(self, windows: np.ndarray, labels: np.ndarray) -> None:
        rng = np.random.default_rng(self.seed)
        x = windows[:, :: self.stride].reshape(-1, *windows.shape[2:])
        y = labels[:, :: self.stride].reshape(-1)
        flat = x.reshape(-1, x.shape[-1])
        self._mean = flat.mean(axis=0)
        self._std = np.maximum(flat.std(axis=0), 1e-12)
        x = ((x - self._mean) / self._std).transpose(0, 2, 1).astype(np.float32)
        n_labels = len(L.LABELS)
        counts = np.bincount(y, minlength=n_labels).astype(float)
        # Rare labels weigh more (inverse square root of their frequency): an unweighted loss
        # learns to say none, a fully inverse one to false-alarm.
        weight = np.where(counts > 0, 1.0 / np.sqrt(np.maximum(counts, 1.0)), 0.0)
        weight *= (counts > 0).sum() / weight.sum()
        c, k = x.shape[1], self.channels
        self._net = nn.Sequential(
            nn.Conv1d(c, k, 5, padding=2), nn.ReLU(),
            nn.Conv1d(k, k, 5, padding=4, dilation=2), nn.ReLU(),
            nn.AdaptiveMaxPool1d(1), nn.Flatten(), nn.Linear(k, n_labels),
        )  # fmt: skip
        optimizer = torch.optim.Adam(self._net.parameters(), lr=3e-3)
        loss_fn = nn.CrossEntropyLoss(weight=torch.tensor(weight, dtype=torch.float32))
        xt, yt = torch.from_numpy(x), torch.from_numpy(y.astype(np.int64))
        self._net.train()
        for _ in range(self.epochs):
            order = torch.from_numpy(rng.permutation(len(y)))
            for start in range(0, len(y), 512):
                batch = order[start : start + 512]
                optimizer.zero_grad()
                loss_fn(self._net(xt[batch]), yt[batch]).backward()
                optimizer.step()
        self._net.eval()

    def _score(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = ((windows - self._mean) / self._std).transpose(0, 2, 1).astype(np.float32)
        with torch.no_grad():
            logits = self._net(torch.from_numpy(np.ascontiguousarray(x)))
        p = torch.softmax(logits, dim=1).numpy()
        return 1.0 - p[:, 0].astype(float), (np.argmax(p[:, 1:], axis=1) + 1).astype(np.int64)


class HybridClassifier(WindowClassifier):
    """The CNN classifier on the monitor's residual and sigma(t) instead of raw readings.

    Args:
        monitor: The monitor's options (as :class:`flexarm_gym.fdi.MonitorDetector`'s: an
            observer-fed monitor works in every setting).
        **kwargs: :class:`WindowClassifier`'s arguments.

    Raises:
        ValueError: For a bad argument.
    """

    def __init__(self, monitor: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        kwargs.setdefault("name", "hybrid_classifier")
        super().__init__(**kwargs)
        self.monitor_options = dict(monitor or {})
        self._monitor = MonitorDetector(self.monitor_options, labels="isolation", name="hybrid")
        self._options_key = json.dumps(self.monitor_options, sort_keys=True, default=str)
        self._stream: list | None = None
        self._history: list = []
        self._behind = 0
        self._chain = 0
        self._reset_args: tuple = ()

    def _prepare(self, data: LabelledData) -> None:
        self._monitor.fit(data)
        model = data.meta.get("model")
        self._options_key = json.dumps([self.monitor_options, model, data.meta.get("sim_dt")],
                                       sort_keys=True, default=str)  # fmt: skip

    def _start_features(self, mask: np.ndarray, readings: Readings | None) -> np.ndarray:
        # Nothing is measured before the first step: the monitor's quantities start at 0.
        core = self._monitor.core
        return np.zeros((int(mask.sum()), core.nq + 2 + core.innovation.shape[1] + 2 + 2))

    def _reset_extra(
        self, envs: int | np.ndarray, mask: np.ndarray, readings: Readings | None
    ) -> None:
        self._monitor.reset(envs, readings)
        self._reset_rate_check(envs, mask)
        # A whole batch starting over: a stream the feature memo can follow.
        self._stream = None
        self._history = []
        self._behind = 0
        if isinstance(envs, int | np.integer) and readings is not None:
            key = hash((self._options_key, _digest(readings.outputs), _digest(readings.q)))
            self._stream = _MONITOR_FEATURES.setdefault(key, [])
            _MONITOR_FEATURES.move_to_end(key)
            while len(_MONITOR_FEATURES) > _MEMO_STREAMS:
                _MONITOR_FEATURES.popitem(last=False)
            self._reset_args = (envs, readings)
            self._chain = key

    def _step_features(self, readings: Readings, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The monitor's features of the step, from the memo where this stream ran before.

        The monitor is deterministic: the same reset readings and the same steps give the
        same features, so the training seeds of a hybrid (and its calibration and test
        replays) run the monitor once per data set. A stream that leaves the memo's path
        replays its history through the monitor and goes on computing.
        """
        stream = self._stream
        if stream is None:
            return self._monitor_features(readings, u, t)
        self._chain = hash(
            (
                self._chain,
                _digest(readings.outputs),
                _digest(readings.q),
                _digest(readings.rates),
                _digest(u),
                _digest(t),
            )
        )
        j = len(self._history)
        self._history.append((readings, u, t))
        if j < len(stream) and stream[j][0] == self._chain:
            self._behind += 1
            return stream[j][1]
        if self._behind:  # catch up: the monitor has not seen the memo's steps
            envs, _ = self._reset_args  # an int: the memo follows whole batches only
            self._monitor.reset(*self._reset_args)
            # Not self.n_envs: step_feature_trace replays without a reset, where it is unset.
            self._reset_rate_check(envs, np.ones(int(envs), dtype=bool))
            for past in self._history[:-1]:
                self._monitor_features(*past)
            self._behind = 0
        features = self._monitor_features(readings, u, t)
        if j == len(stream):
            stream.append((self._chain, features))
        else:
            self._stream = None  # another stream from the same reset: no memo
        return features

    def _monitor_features(self, readings: Readings, u: np.ndarray, t: np.ndarray) -> np.ndarray:
        self._monitor.update(readings, u, t)
        core = self._monitor.core
        thresholds = core.reported[:, :2]
        r = core.R[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.nan_to_num(r[:, :2] / thresholds, nan=0.0, posinf=0.0, neginf=0.0)
        # The residual's joint components over their thresholds (1 = the monitor's alarm),
        # its modal ones as they are, sigma(t) through the thresholds in force, and the
        # observer's output innovation (what the sensor check reads), and the motor-rate
        # check's encoder-against-rate residual (what no residual moves under a rate bias).
        features = np.concatenate(
            [ratio, r[:, 2:], thresholds, core.innovation, u, self._rate_features(readings)],
            axis=1,
        )
        return np.nan_to_num(features, nan=0.0, posinf=0.0, neginf=0.0)


#: The monitor's features of the streams the hybrids ran lately: reset key -> [(step key,
#: features)], the least recently started dropped first (a benchmark setting's training,
#: validation and test splits fit).
_MONITOR_FEATURES: OrderedDict[int, list] = OrderedDict()
_MEMO_STREAMS = 4


def _digest(a: np.ndarray | None) -> int:
    """A hash of an array's shape and bytes (None: 0)."""
    if a is None:
        return 0
    a = np.ascontiguousarray(a)
    return hash((a.shape, a.dtype.str, a.tobytes()))
