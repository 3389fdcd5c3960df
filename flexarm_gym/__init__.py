"""flexarm-gym: a Gymnasium simulator of the Flexarm, a two-link arm with a flexible forearm.

Importing the package registers ``Flexarm-v0`` (Gymnasium 1.x has no plugin entry points).
"""

# ruff: noqa: E402  (the imports below come after the kernel-cache check, on purpose)
from flexarm_gym.kernel_cache import clear_stale_kernel_caches

# Before any compiled kernel is loaded: numba's cache does not see edits to another module.
clear_stale_kernel_caches()

from gymnasium.envs.registration import register, registry

from flexarm_gym.dynamics.beam import BeamModes, solve_beam_modes
from flexarm_gym.dynamics.model import FlexarmModel
from flexarm_gym.envs.flexarm_env import FlexarmEnv
from flexarm_gym.scenario import (
    PAPER_CASES,
    ActuatorFault,
    Contact,
    FaultRuntime,
    Scenario,
    ScenarioDistribution,
    SensorFault,
    paper_case,
)
from flexarm_gym.sim.measurement import StepSamples
from flexarm_gym.sim.trajectories import ConstantReference, SinusoidReference, paper_reference

__all__ = [
    "PAPER_CASES",
    "ActuatorFault",
    "BeamModes",
    "ConstantReference",
    "Contact",
    "FaultRuntime",
    "FlexarmEnv",
    "FlexarmModel",
    "Scenario",
    "SB3VecEnvAdapter",
    "ScenarioDistribution",
    "SensorFault",
    "SinusoidReference",
    "StepSamples",
    "FlexarmVectorEnv",
    "paper_case",
    "paper_reference",
    "solve_beam_modes",
]

from flexarm_gym.envs.vector_env import FlexarmVectorEnv  # noqa: E402  (imports env)

__version__ = "0.1.0"


def __getattr__(name: str):
    # The SB3 adapter imports stable-baselines3 and torch (about 1 s): only when asked for.
    if name == "SB3VecEnvAdapter":
        try:
            from flexarm_gym.envs.sb3_adapter import SB3VecEnvAdapter
        except ModuleNotFoundError as err:
            top = (err.name or "").split(".")[0]
            if top not in ("stable_baselines3", "torch"):
                raise
            # One line naming the extra, not SB3's import chain.
            raise ModuleNotFoundError(
                f"flexarm_gym.SB3VecEnvAdapter needs the extra rl (module {top!r} is "
                "missing): pip install 'flexarm-gym[rl]'",
                name=top,
            ) from None
        return SB3VecEnvAdapter
    raise AttributeError(f"module 'flexarm_gym' has no attribute {name!r}")


if "Flexarm-v0" not in registry:
    register(
        id="Flexarm-v0",
        entry_point="flexarm_gym.envs.flexarm_env:FlexarmEnv",
        vector_entry_point="flexarm_gym.envs.vector_env:FlexarmVectorEnv",
    )
