"""The simulated plant and its sensors: the engine, the measurement model, the task, the PD.

:mod:`~flexarm_gym.sim.engine` advances N arms under their scenarios in one compiled call;
:mod:`~flexarm_gym.sim.measurement` turns the true state into readings (noise,
quantization, sensor faults, plant-model error); :mod:`~flexarm_gym.sim.task` computes the
observation and the reward from the reference (:mod:`~flexarm_gym.sim.trajectories`);
:mod:`~flexarm_gym.sim.control` is the paper's PD and its two-rate loop. It may import
:mod:`flexarm_gym.validation`, :mod:`flexarm_gym.dynamics` and :mod:`flexarm_gym.scenario`.
"""
