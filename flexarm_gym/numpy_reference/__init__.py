"""Plain numpy implementations that the compiled code is tested against.

Slow and simple on purpose: each mirrors a compiled kernel one to one (the RK4 step in
:mod:`~flexarm_gym.numpy_reference.integrators`), so a test can check the fast path against
an independent computation. It may import :mod:`flexarm_gym.dynamics`, and
:mod:`flexarm_gym.scenario`; nothing in the simulation depends on it for speed.
"""
