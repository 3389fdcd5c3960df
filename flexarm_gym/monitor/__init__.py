"""The fault monitor: what a supervisor computes from the readings and the commanded torques.

:mod:`~flexarm_gym.monitor.core` holds the settings, the per-env state and the compiled
sample loop shared by the single and the vector env; :mod:`~flexarm_gym.monitor.residual`
the momentum residual and its isolation logic; :mod:`~flexarm_gym.monitor.observer` the EKF
of the full state; :mod:`~flexarm_gym.monitor.uncertainty` the sigma(t) thresholds;
:mod:`~flexarm_gym.monitor.sensor_check` the sensors' consistency residuals;
:mod:`~flexarm_gym.monitor.identification` the fault identification; and
:mod:`~flexarm_gym.monitor.calibration` the threshold calibration statistics. It may import
:mod:`flexarm_gym.validation`, :mod:`flexarm_gym.dynamics`, :mod:`flexarm_gym.scenario`,
:mod:`flexarm_gym.sim` and :mod:`flexarm_gym.numpy_reference`, never the envs.
"""
