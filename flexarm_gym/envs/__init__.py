"""The Gymnasium environments, built from the simulation and the monitor.

:mod:`~flexarm_gym.envs.flexarm_env` is ``Flexarm-v0`` (:class:`FlexarmEnv`),
:mod:`~flexarm_gym.envs.vector_env` its natively batched vector env
(:class:`FlexarmVectorEnv`), stepped through :mod:`~flexarm_gym.envs.fused_step` (engine,
monitor and task in one compiled call) with the episode statistics of
:mod:`~flexarm_gym.envs.episode_metrics`; :mod:`~flexarm_gym.envs.render` draws the arm and
:mod:`~flexarm_gym.envs.sb3_adapter` presents a vector env to stable-baselines3. It may import
every other sub-package of :mod:`flexarm_gym`.
"""
