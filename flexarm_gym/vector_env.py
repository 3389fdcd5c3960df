"""Old home of :class:`~flexarm_gym.envs.vector_env.FlexarmVectorEnv`, kept for saved specs.

Env specs serialized before the package's sub-packages name the vector entry point
``flexarm_gym.vector_env:FlexarmVectorEnv``; this alias lets them load. New code imports
``flexarm_gym.FlexarmVectorEnv``.
"""

from flexarm_gym.envs.vector_env import FlexarmVectorEnv

__all__ = ["FlexarmVectorEnv"]
