"""Excavation-v0: an open excavation simulator for Gymnasium (numpy + gymnasium only).

Importing the package registers ``Excavation-v0``::

    import gymnasium as gym
    import excavation_env  # noqa: F401

    env = gym.make("Excavation-v0")
"""

from gymnasium.envs.registration import register, registry

from excavation_env.config import ExcavationConfig
from excavation_env.excavation import ExcavationEnv

ENV_ID = "Excavation-v0"

if ENV_ID not in registry:
    # No max_episode_steps: the env enforces its own step limit (``max_steps``) and returns
    # ``truncated=True`` itself, so a TimeLimit wrapper would only duplicate it.
    register(
        id=ENV_ID,
        entry_point="excavation_env.excavation:ExcavationEnv",
    )

__all__ = ["ENV_ID", "ExcavationConfig", "ExcavationEnv"]
