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

MAX_EPISODE_STEPS = 40

if ENV_ID not in registry:
    # The step limit is Gymnasium's TimeLimit (so gym.make(..., max_episode_steps=N) works); the entry point
    # builds the env without a limit of its own and refuses `max_steps`, so the two cannot disagree (#11).
    register(
        id=ENV_ID,
        entry_point="excavation_env.excavation:make_registered_env",
        max_episode_steps=MAX_EPISODE_STEPS,
    )

ORDER_ENV_ID = "ExcavationOrder-v0"
# The level where digging order decides (#12), designed from benchmarks/planner_bound.py and
# benchmarks/multimodality.py; docs/environment.md lists how it differs from Excavation-v0.
ORDER_KWARGS: dict = {"pile_shape": "trenches"}

if ORDER_ENV_ID not in registry:
    register(
        id=ORDER_ENV_ID,
        entry_point="excavation_env.excavation:make_registered_env",
        max_episode_steps=MAX_EPISODE_STEPS,
        kwargs=dict(ORDER_KWARGS),
    )

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "ORDER_ENV_ID", "ORDER_KWARGS", "ExcavationConfig", "ExcavationEnv"]
