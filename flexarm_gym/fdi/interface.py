"""The detector interface of the fault-detection benchmark, batched over N envs.

Close to the conventions of scikit-learn, PyOD and aeon: hyperparameters go to the
constructor; :meth:`Detector.fit` learns from training data and returns the detector;
then, per episode, :meth:`Detector.reset` and, every control step, :meth:`Detector.update`
with what a real controller has at that moment: the sensor readings of the step
(:class:`Readings`: the encoders, the tip sensor and the motor-rate sensors), the torque it
commanded and the time. Nothing of the ground truth
(the scenario, the true state under sensor faults, the labels) reaches a detector.

``update`` returns a :class:`Detection` per env:

* ``alarm``: the detector declares a fault (or contact) now;
* ``label``: its isolation, a code of :data:`flexarm_gym.fdi.labels.LABELS` (0 = none);
* ``score``: a continuous anomaly score, higher = more anomalous (what AUROC / AUPRC rank);
* ``alarm_time`` (optional): when within the step the alarm was raised (s), for detectors
  that run at the 1 ms sensor rate inside a 2 ms control step; None means the step's time.

The protocol (:mod:`flexarm_gym.fdi.protocol`) reads the first alarm after each episode's
start, so a detector may latch its alarm or not: both score alike.

A detector of one's own needs ``update`` (and ``reset`` if it keeps state); see
``docs/guides/fdi_benchmark.md``. :func:`load_detector` builds one from an import path
``package.module:Class``, which is how ``flexarm-fdi-benchmark --detector`` takes it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from flexarm_gym.fdi.data import LabelledData

__all__ = ["Detection", "Detector", "Readings", "load_detector", "reset_mask"]


class Readings(NamedTuple):
    """What the sensors read during one control step of N envs.

    Row 0 of each per-sample array is the last sample of the step before (the reset reading
    at an episode's first step), rows 1..K the step's new samples (K = ``action_repeat``,
    one every ``sim_dt``).

    Attributes:
        outputs: (N, K+1, 3) the encoder and tip-sensor readings (theta_c1, theta_c2, y_tip,
            rad), noisy, quantized and faulty as the setting says.
        q: (N, K+1, nq) the measured configuration, or None where the setting measures only
            the outputs (the full state is the paper's assumption, setting ``ideal``).
        qd: (N, K+1, nq) the measured velocities, or None likewise.
        n_samples: (N,) int64, the new samples of each env (K; 0 for an env not stepped).
        first_sample: (N,) int64, the index of row 0's sample since the episode's start.
        rates: (N, K+1, 2) the motor-rate readings (theta_c1 and theta_c2 rate, rad/s: the
            velocity readings the controller acts on; the last row is the observation's),
            noisy and faulty as the setting says, or None (data recorded without them).
            Last, with a default, so that a detector or a caller written before it (by
            field name, or building ``Readings`` from the first five) works unchanged.
    """

    outputs: np.ndarray
    q: np.ndarray | None
    qd: np.ndarray | None
    n_samples: np.ndarray
    first_sample: np.ndarray
    rates: np.ndarray | None = None


class Detection(NamedTuple):
    """A detector's answer for N envs after one step.

    Attributes:
        alarm: (N,) bool.
        label: (N,) int64, codes of :data:`flexarm_gym.fdi.labels.LABELS`.
        score: (N,) float, higher = more anomalous.
        alarm_time: (N,) float (s) or None: when within the step the alarm was raised.
    """

    alarm: np.ndarray
    label: np.ndarray
    score: np.ndarray
    alarm_time: np.ndarray | None = None


def reset_mask(envs: int | np.ndarray, n_envs: int | None) -> tuple[np.ndarray, int]:
    """The (N,) bool mask and N of a ``reset(envs)`` call.

    Args:
        envs: An int N >= 1 (a new batch of N envs, all starting over) or a (N,) bool mask of
            the envs that start over.
        n_envs: The batch size so far (None before the first reset).

    Raises:
        ValueError: For anything else, or a mask whose length is not the batch size.
    """
    if isinstance(envs, bool | np.bool_):
        raise ValueError(f"reset takes an int n_envs >= 1 or a bool mask, got {envs!r}")
    if isinstance(envs, int | np.integer):
        if envs < 1:
            raise ValueError(f"reset takes n_envs >= 1, got {envs!r}")
        return np.ones(int(envs), dtype=bool), int(envs)
    mask = np.asarray(envs)
    if mask.dtype != bool or mask.ndim != 1:
        raise ValueError(f"reset takes an int n_envs >= 1 or a (N,) bool mask, got {envs!r}")
    if n_envs is None:
        raise ValueError("the first reset needs n_envs (an int) or a mask of every env")
    if len(mask) != n_envs:
        raise ValueError(f"the reset mask has {len(mask)} entries, the batch {n_envs} envs")
    return mask, n_envs


class Detector:
    """Base class of the benchmark's detectors (subclass it, or duck-type its methods).

    Attributes:
        name: The leaderboard's name of the detector.
        needs_state: True if :meth:`update` needs :attr:`Readings.q` and :attr:`Readings.qd`
            (the measured full state): such a detector is scored only in settings that
            measure it.
        n_envs: The batch size (after the first :meth:`reset`).
    """

    name: str = "detector"
    needs_state: bool = False

    def __init__(self) -> None:
        self.n_envs: int | None = None

    def fit(self, data: LabelledData | None = None) -> Detector:
        """Learn from training data (default: nothing to learn); return the detector.

        Args:
            data: The training split (:class:`flexarm_gym.fdi.data.LabelledData`): its
                readings, commands and labels, and ``data.meta`` (the setting's env
                arguments, ``sim_dt``, ``action_repeat``). None: fit on nothing.
        """
        return self

    def reset(self, envs: int | np.ndarray, readings: Readings | None = None) -> None:
        """Start new episodes.

        Args:
            envs: N (a new batch, every env starts) or a (N,) bool mask of the envs that do.
            readings: The first reading of each env (each array with K+1 = 1 row), or None.
        """
        _, self.n_envs = reset_mask(envs, getattr(self, "n_envs", None))

    def update(self, readings: Readings, commanded_torque: np.ndarray, t: np.ndarray) -> Detection:
        """One control step of every env.

        Args:
            readings: The step's sensor samples.
            commanded_torque: (N, 2) the torque commanded over the step (N m).
            t: (N,) the time at the step's end (s).

        Returns:
            The alarm, isolation label and score of each env.
        """
        raise NotImplementedError


def load_detector(path: str, **kwargs: Any) -> Any:
    """Build a detector from its import path ``package.module:Class`` (or ``:factory``).

    Args:
        path: ``module:attribute``; the attribute is called with ``kwargs``.
        **kwargs: The detector's arguments.

    Returns:
        The detector (it must have ``update``; ``fit`` and ``reset`` are used when present).

    Raises:
        ValueError: If the path is malformed, the module or attribute is missing, or the
            object built has no ``update`` method.
    """
    if not isinstance(path, str) or path.count(":") != 1 or not all(path.split(":")):
        raise ValueError(f"a detector's import path is 'package.module:Class', got {path!r}")
    module_name, attribute = path.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(f"cannot import the detector's module {module_name!r}: {err}") from None
    factory = getattr(module, attribute, None)
    if factory is None or not callable(factory):
        raise ValueError(f"{module_name!r} has no callable {attribute!r} (from {path!r})")
    detector = factory(**kwargs)
    if not callable(getattr(detector, "update", None)):
        raise ValueError(f"{path!r} built {detector!r}, which has no update() method")
    if getattr(detector, "name", None) in (None, Detector.name):
        try:
            detector.name = attribute
        except AttributeError:
            pass
    return detector
