"""The fault-detection benchmark's core: the detector interface, labels, data and protocol.

* :mod:`~flexarm_gym.fdi.labels`: the one table of isolation labels (codes) and classes;
* :mod:`~flexarm_gym.fdi.interface`: :class:`Detector` (``fit``, ``reset``, ``update``),
  :class:`Readings` (what a detector reads), :class:`Detection` (what it answers);
* :mod:`~flexarm_gym.fdi.adapters`: the package's monitor as detectors
  (:class:`MonitorDetector`; :class:`CompensatedMonitorDetector`, with the plant's friction
  and actuator lag fitted into its nominal model);
* :mod:`~flexarm_gym.fdi.data`: labelled episodes generated on the vector env, as arrays;
* :mod:`~flexarm_gym.fdi.protocol`: the scores (false alarms, missed detections, delays,
  confusion matrix, F1, AUROC / AUPRC, bootstrap intervals).

numpy only; the benchmark's runs and outputs are :mod:`flexarm_gym.agents.experiments.
fdi_benchmark`'s, and learned detectors live in the agents layer.
"""

from flexarm_gym.fdi.adapters import LABEL_RULES, CompensatedMonitorDetector, MonitorDetector
from flexarm_gym.fdi.interface import Detection, Detector, Readings, load_detector
from flexarm_gym.fdi.labels import LABELS

__all__ = [
    "LABELS",
    "LABEL_RULES",
    "CompensatedMonitorDetector",
    "Detection",
    "Detector",
    "MonitorDetector",
    "Readings",
    "load_detector",
]
