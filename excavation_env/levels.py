"""The registered levels: one :class:`Level` per Gymnasium id, the id's version being the level's version (#23).

A level is :class:`~excavation_env.excavation.ExcavationEnv` with a few *defining settings*
(:attr:`Level.settings`). They are the registered ``kwargs`` of its id, and ``gym.make`` refuses to
override them, so an id always means the same piles, dynamics and reward. The other keyword arguments
(``image_size``, ``domain_randomization``, ...) stay free, as for ``Excavation-v0``, and Gymnasium
records them in ``env.spec.kwargs``. A change to a level's piles, dynamics or reward is a new version
(``ExcavationOrder-v1`` after ``ExcavationOrder-v0``), as Gymnasium versions its own envs. The
episode-fingerprint tests in ``tests/test_excavation_env.py`` pin every registered version.

::

    import gymnasium as gym
    from excavation_env.levels import LEVELS, level_of

    env = gym.make("ExcavationOrder-v1")
    level_of(env).id  # "ExcavationOrder-v1": the version of the level this env plays
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import gymnasium as gym

from excavation_env.config import DEFAULT_RANDOMIZATION
from excavation_env.excavation import ExcavationEnv, make_registered_env

MAX_EPISODE_STEPS = 40  # the TimeLimit of every level (one training configuration fits them all)

# ExcavationOrder-v1 (#23): the trenches of ExcavationOrder-v0 in a thinner pile that keeps clear of the
# target area's border, and an episode that ends only below a fifth of a bucket, so that the leftovers
# along the trench walls, which cannot fill half a bucket, can still be collected: the rollout planner
# clears 90 % of the target soil with a margin (docs/environment.md, "Levels").
ORDER_V1_SETTINGS: dict[str, Any] = {
    "pile_shape": "trenches",
    "trench_width": 1.8,
    "pile_margin": 1.2,
    "soil_volume": 9.0,
    "min_fill": 0.2,
}


@dataclass(frozen=True)
class Level:
    """A registered excavation level; calling it builds its env (it is the entry point of its id).

    :param id: the Gymnasium id, e.g. ``"ExcavationOrder-v1"``; its version is the level's version.
    :param settings: the defining settings: the registered ``kwargs``, which ``gym.make`` may not override.
    :param pile: the pile in a few words (for the table of levels in ``docs/environment.md``).
    :param differs: how the level differs from the level it derives from, in a few words.
    """

    id: str
    settings: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    pile: str = ""
    differs: str = ""

    def __call__(self, render_mode: str | None = None, **kwargs: Any) -> ExcavationEnv:
        """Build the level's env (``gym.make`` passes the registered settings merged with the caller's
        keyword arguments, so a defining setting arrives here with its registered value unless the caller
        replaced it).

        :raises ValueError: if a keyword argument changes a defining setting, or ``domain_randomization``
            would draw one.
        """
        changed = {key: kwargs[key] for key, value in self.settings.items() if key in kwargs and kwargs[key] != value}
        # domain randomization would replace a defining soil setting at every reset
        randomization = kwargs.get("domain_randomization")
        drawn = DEFAULT_RANDOMIZATION if randomization is True else randomization if isinstance(randomization, dict) else {}
        changed.update({f"domain_randomization[{key!r}]": drawn[key] for key in drawn if key in self.settings})
        if changed:
            raise ValueError(
                f"{self.id} is defined by {dict(self.settings)}, so {changed} would play another level under its "
                f"name; use gym.make('Excavation-v0', ...) with your own settings, or another registered level"
            )
        return make_registered_env(render_mode=render_mode, **{**self.settings, **kwargs})

    @property
    def version(self) -> int:
        """The version number of the id (``1`` for ``ExcavationOrder-v1``)."""
        version = gym.envs.registration.parse_env_id(self.id)[2]
        assert version is not None, self.id  # every level id is versioned
        return version

    def register(self, entry_point: str) -> None:
        """Register the id with Gymnasium (once: importing the package again changes nothing)."""
        if self.id not in gym.registry:
            gym.register(id=self.id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS, kwargs=dict(self.settings))


def _level(id: str, settings: dict[str, Any], pile: str, differs: str) -> Level:
    return Level(id, MappingProxyType(dict(settings)), pile, differs)


EXCAVATION_V0 = _level(
    "Excavation-v0", {}, "1-3 flat-topped mounds, 13.2 m^3", "the base env (every setting a gym.make keyword)"
)
EXCAVATION_ORDER_V0 = _level(
    "ExcavationOrder-v0",
    {"pile_shape": "trenches"},
    "a 13.2 m^3 layer cut into three blocks by two 1.8 m radial trenches",
    "pile only (#12)",
)
EXCAVATION_ORDER_V1 = _level(
    "ExcavationOrder-v1",
    ORDER_V1_SETTINGS,
    "a 9 m^3 layer, 1.2 m clear of the border, cut into three blocks by two 1.8 m radial trenches",
    "thinner pile, wider border margin, episodes end below 0.2 of a bucket (#23)",
)
# The dial (#23): ExcavationOrder-v1 with narrower trenches, one geometric parameter of the pile. Below
# about 0.6 m the trenches hardly split the good scoops (a bucket is 1 m wide); see docs/environment.md.
EXCAVATION_TRENCH80_V0 = _level(
    "ExcavationTrench80cm-v0",
    {**ORDER_V1_SETTINGS, "trench_width": 0.8},
    "ExcavationOrder-v1's pile with trenches 0.8 m wide",
    "trench_width 0.8 m (ExcavationOrder-v1: 1.8 m)",
)
EXCAVATION_TRENCH100_V0 = _level(
    "ExcavationTrench100cm-v0",
    {**ORDER_V1_SETTINGS, "trench_width": 1.0},
    "ExcavationOrder-v1's pile with trenches 1.0 m wide",
    "trench_width 1.0 m (ExcavationOrder-v1: 1.8 m)",
)

#: The registered levels by id, from the base env along the dial to the order level.
LEVELS: dict[str, Level] = {
    level.id: level
    for level in (EXCAVATION_V0, EXCAVATION_TRENCH80_V0, EXCAVATION_TRENCH100_V0, EXCAVATION_ORDER_V1, EXCAVATION_ORDER_V0)
}

# Gymnasium's entry point of each id, "module:name": the module-level name that holds its level
_ENTRY_POINTS = {value.id: f"{__name__}:{name}" for name, value in list(globals().items()) if isinstance(value, Level)}


def register_levels() -> None:
    """Register every level of :data:`LEVELS` with Gymnasium (idempotent)."""
    for level_id, level in LEVELS.items():
        level.register(_ENTRY_POINTS[level_id])


def level_of(env: gym.Env | str) -> Level:
    """The registered level that ``env`` (made by ``gym.make``, wrapped or not) or an env id plays.

    :raises ValueError: if the env was not made from a registered level's id.
    """
    level_id = env if isinstance(env, str) else getattr(env.unwrapped.spec, "id", None)
    if level_id not in LEVELS:
        raise ValueError(
            f"{level_id!r} is not a registered excavation level; registered: {list(LEVELS)} "
            "(an env constructed directly, ExcavationEnv(...), has no level)"
        )
    return LEVELS[level_id]


__all__ = ["LEVELS", "MAX_EPISODE_STEPS", "Level", "level_of", "register_levels"]
