"""Learned detectors of the fault-detection benchmark (the ``fdi`` extra: PyOD, torch).

Each is a :class:`flexarm_gym.fdi.Detector`, fitted on a training split of
:class:`flexarm_gym.fdi.data.LabelledData` and updated every control step from the readings
and the commanded torque only:

* :class:`~flexarm_gym.agents.detectors.learned.PyODDetector`: an unsupervised PyOD detector
  (ECOD by default) on windowed features, fitted on fault-free steps only; it alarms, it does
  not isolate;
* :class:`~flexarm_gym.agents.detectors.learned.WindowClassifier`: a supervised 1-D CNN on
  windows of readings and commands, predicting the label;
* :class:`~flexarm_gym.agents.detectors.learned.HybridClassifier`: the monitor's residual and
  sigma(t) (the core's monitor, through :class:`flexarm_gym.fdi.MonitorDetector`) as the
  features of a learned classifier.

Importing this package needs the extra: ``pip install 'flexarm-gym[fdi]'``.
"""
