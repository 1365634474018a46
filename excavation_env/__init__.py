"""Excavation-v0 and its levels: an open excavation simulator for Gymnasium (numpy + gymnasium only).

Importing the package registers the levels of :data:`excavation_env.levels.LEVELS` (``Excavation-v0``,
``ExcavationTrench80cm-v0``, ``ExcavationTrench100cm-v0``, ``ExcavationOrder-v1``, ``ExcavationOrder-v0``)::

    import gymnasium as gym
    import excavation_env  # noqa: F401

    env = gym.make("Excavation-v0")
"""

from excavation_env.config import ExcavationConfig
from excavation_env.excavation import ExcavationEnv
from excavation_env.levels import LEVELS, MAX_EPISODE_STEPS, Level, level_of, register_levels

#: The package's version. A level's own version is its Gymnasium id (``ExcavationOrder-v1``): a level whose
#: piles, dynamics or reward change gets a new id, so runs compare level ids, not this number.
__version__ = "0.2.0"

ENV_ID = "Excavation-v0"

# The level where digging order decides (#12); ExcavationOrder-v1 (#23) succeeds it.
ORDER_ENV_ID = "ExcavationOrder-v0"
ORDER_KWARGS: dict = dict(LEVELS[ORDER_ENV_ID].settings)

# The step limit is Gymnasium's TimeLimit (so gym.make(..., max_episode_steps=N) works); the entry point
# builds the env without a limit of its own and refuses `max_steps`, so the two cannot disagree (#11).
register_levels()

__all__ = [
    "ENV_ID",
    "LEVELS",
    "MAX_EPISODE_STEPS",
    "ORDER_ENV_ID",
    "ORDER_KWARGS",
    "ExcavationConfig",
    "ExcavationEnv",
    "Level",
    "__version__",
    "level_of",
    "register_levels",
]
