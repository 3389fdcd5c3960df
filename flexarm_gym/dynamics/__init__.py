"""The arm's physics: its constants, the beam's modes and the compiled equations of motion.

:mod:`~flexarm_gym.dynamics.model` holds :class:`FlexarmModel` (the rigid upper link and the
assumed-modes forearm: mass matrix, Coriolis, stiffness, damping),
:mod:`~flexarm_gym.dynamics.beam` solves the forearm's pinned-hub Euler-Bernoulli modes, and
:mod:`~flexarm_gym.dynamics.kernels` compiles the model's terms and its RK4 step with numba.
It imports only :mod:`flexarm_gym.validation`: everything else builds on it.
"""
