"""Old home of :class:`~flexarm_gym.envs.flexarm_env.FlexarmEnv`, kept for saved env specs.

Env specs serialized before the package's sub-packages (``EnvSpec.to_json``) name the entry
point ``flexarm_gym.env:FlexarmEnv``; this alias lets them load. New code imports
``flexarm_gym.FlexarmEnv``.
"""

from flexarm_gym.envs.flexarm_env import FlexarmEnv

__all__ = ["FlexarmEnv"]
