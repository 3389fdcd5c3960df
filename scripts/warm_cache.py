"""Compile and cache the numba kernels once: ``python -m flexarm_gym.scripts.warm_cache``.

The set-up runs it after installing, so the first ``env.step`` of a test or a script loads
compiled code from numba's cache instead of compiling it (tens of seconds on a cold cache).
The cache lives beside the sources, in their ``__pycache__`` folders, unless
``NUMBA_CACHE_DIR`` names another folder. It prints how long the warm-up took.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import flexarm_gym
from flexarm_gym.wrappers import ResidualMonitor, StateObserver


def warm_cache() -> float:
    """Step every compiled path a first call uses; returns the seconds it took."""
    start = time.perf_counter()
    gym.register_envs(flexarm_gym)
    full = {"state_source": "observer", "observer": {}, "uncertainty": {}, "identification": True}
    for options in ({}, full):
        env = ResidualMonitor(gym.make("Flexarm-v0", scenario="paper_case_1"), **options)
        env.reset(seed=0)
        for _ in range(3):
            env.step(np.zeros(2, dtype=np.float32))
        env.close()
    env = StateObserver(gym.make("Flexarm-v0", scenario="paper_case_1"))
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    vector_options = (
        {"monitor": False},
        {"monitor": True, "metrics": True},
        {"monitor": full},
        # The two-rate loop (a PD inside each policy step), as training and the comparison run it.
        {"monitor": True, "inner_pd": {"inner_steps": 10}},
    )
    for options in vector_options:
        vec = gym.make_vec("Flexarm-v0", num_envs=2, scenario="random", **options)
        vec.reset(seed=0)
        for _ in range(3):
            vec.step(np.zeros((2, 2), dtype=np.float32))
        vec.close()
    return time.perf_counter() - start


def cli(argv: list[str] | None = None) -> None:
    """Parse the (no) arguments and warm the cache."""
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    print(f"numba cache warm ({warm_cache():.1f} s)")


if __name__ == "__main__":
    cli()
