"""Reference policies for ``Excavation-v0`` and a one-call evaluation on seeded landscapes.

- :class:`RandomPolicy`: uniform random arcs.
- :class:`ScriptedPolicy`: what an engineer would script from the depth image: radial strips from one
  side of the target area to the other, each dug in full-depth passes that start just beyond the
  farthest soil on the strip, so the face retreats towards the machine and leaves the floor clean.
- :class:`GreedyPolicy`: a one-step planner that tries ``n_candidates`` random arcs on snapshots of the
  simulator (``get_state``/``set_state``) and executes the one that fills the bucket most.

**The interface** (issue #11), the same as Stable-Baselines3's, so a reference policy goes wherever an
SB3 model goes (without this package importing SB3):

- ``Policy(env, seed=None, **options)``: a policy is bound to one env (wrapped or not): it may read its
  configuration or plan on its simulator. ``seed`` seeds the policy's own generator (``self.rng``).
- ``policy.predict(observation, state=None, episode_start=None, deterministic=False) -> (action, state)``:
  the action for one observation of that env (float32, shape ``(3,)``, in ``[-1, 1]``) and the
  recurrent state, which these policies do not use (they return ``state`` unchanged). ``deterministic``
  is accepted for SB3's signature; it changes nothing here (the random and greedy policies always draw
  from their own seeded generator, the scripted one is deterministic).
- A new policy subclasses :class:`ReferencePolicy` and implements ``act(observation) -> action``.

:func:`evaluate_excavation` runs any such policy (or an SB3 model) through the one evaluation loop,
:func:`excavation_env.evaluation.run_episodes`::

    from excavation_env.policies import evaluate_excavation
    evaluate_excavation("scripted", n_episodes=100, seed=0)  # -> {"mean_return": ..., "success_rate": ...}
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from excavation_env import geometry as geo
from excavation_env.bucket import arc_sag
from excavation_env.evaluation import episode_record, run_episodes, summarize
from excavation_env.excavation import ExcavationEnv


def _unwrap(env: gym.Env) -> ExcavationEnv:
    base = env.unwrapped
    if not isinstance(base, ExcavationEnv):
        raise TypeError(f"Reference policies need an Excavation-v0 env, got {type(base).__name__}")
    return base


class ReferencePolicy:
    """Base class: a policy bound to an ``Excavation-v0`` env.

    :param env: the env (wrapped or not) whose actions this policy chooses.
    :param seed: seed of the policy's own random number generator.
    """

    name = "reference"

    def __init__(self, env: gym.Env, seed: int | None = None) -> None:
        self.env = _unwrap(env)
        self.rng = np.random.default_rng(seed)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """SB3's signature: the action for one observation of the env, and ``state`` unchanged.

        :param observation: one observation of the env this policy is bound to (no batch axis).
        :param state: the recurrent state; unused, returned as is.
        :param episode_start: whether an episode starts; unused (the policies keep no episode state).
        :param deterministic: accepted for SB3's signature; unused (see the module docstring).
        :return: ``(action, state)``, the action float32 of shape ``(3,)`` in ``[-1, 1]``.
        """
        return self.act(observation), state

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The action (float32, shape ``(3,)``, in ``[-1, 1]``) for ``observation``: what subclasses implement."""
        raise NotImplementedError


class RandomPolicy(ReferencePolicy):
    """Uniformly random actions.

    :param env: the env (wrapped or not).
    :param seed: seed of the action sampler.
    """

    name = "random"

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, 3).astype(np.float32)


class ScriptedPolicy(ReferencePolicy):
    """Hand-engineered layered digging that only reads the depth image.

    The target area is divided into radial strips ``spacing_deg`` apart, taken in order from one side.
    The policy decodes the image back into soil heights, finds the first strip that still holds a
    worthwhile scoop (an estimate of the volume the hardness-limited bucket would cut over one stroke
    exceeds ``min_estimate`` buckets) and digs it at full penetration from just beyond its farthest
    soil. Successive passes on a strip therefore cut the face back towards the machine and leave the
    floor bare, and the next strip starts from that clean edge.

    :param env: the env (wrapped or not).
    :param seed: unused (the policy is deterministic); kept for the common interface.
    :param spacing_deg: angle between neighbouring strips (degrees).
    :param side: ``"left"`` or ``"right"``: where the first strip is.
    :param min_estimate: smallest estimated scoop (in buckets) worth digging.
    """

    name = "scripted"

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        spacing_deg: float = 6.0,
        side: str = "left",
        min_estimate: float = 0.65,
    ) -> None:
        super().__init__(env, seed)
        if side not in ("left", "right"):
            raise ValueError(f"`side` must be 'left' or 'right', got {side!r}")
        if not 0.0 < spacing_deg <= 2 * geo.SWING_MAX_DEG:
            raise ValueError(f"`spacing_deg` must be in (0, {2 * geo.SWING_MAX_DEG}], got {spacing_deg!r}")
        cfg = self.env.config
        self.min_estimate = float(min_estimate)
        edge = geo.SWING_MAX_DEG - 2.0
        angles = np.arange(-edge, edge + 1e-9, spacing_deg)
        self.angles = np.radians(angles if side == "left" else -angles)
        self.step_r = 0.05
        self.radii = np.arange(geo.R_TARGET + 0.3, geo.R_RETENTION, -self.step_r)
        offsets = np.linspace(-0.4, 0.4, 5) * cfg.bucket_width
        height, width = cfg.image_size
        # Image pixel indices sampled along every strip (nearest pixel), shape (angles, offsets, radii).
        phi = self.angles[:, None, None]
        x = self.radii[None, None, :] * np.sin(phi) + offsets[None, :, None] * np.cos(phi)
        y = self.radii[None, None, :] * np.cos(phi) - offsets[None, :, None] * np.sin(phi)
        cols = np.floor((x + geo.X_MAX) / (2 * geo.X_MAX) * width).astype(int)
        rows = np.floor((geo.Y_MAX - y) / (geo.Y_MAX - geo.Y_MIN) * height).astype(int)
        self._rows = np.clip(rows, 0, height - 1)
        self._cols = np.clip(cols, 0, width - 1)

    def act(self, observation: np.ndarray) -> np.ndarray:
        cfg = self.env.config
        pixels = np.asarray(observation).reshape(cfg.image_size).astype(np.float64)
        heights = np.where(pixels > 0, (pixels - 1.0) * (geo.HEIGHT_RANGE / 254.0), 0.0)
        profiles = heights[self._rows, self._cols].mean(axis=1)  # (angles, radii) mean across the bucket
        has_soil = (profiles > 0.03) & (self.radii >= geo.R_RETENTION)
        best_estimate, best_action = -1.0, np.zeros(3, dtype=np.float32)
        for k, phi in enumerate(self.angles):
            if not has_soil[k].any():
                continue
            reach = min(self.radii[np.argmax(has_soil[k])] + 0.1, geo.REACH_MAX)
            # The cut the arc would make, as the bucket model computes it (entry at the surface, at most
            # the nominal cut depth below the surface, never below the floor).
            stroke = (self.radii <= reach) & (self.radii >= max(reach - cfg.stroke_length, geo.R_RETENTION))
            surface = profiles[k, stroke]
            entry = profiles[k, np.argmin(np.abs(self.radii - reach))]
            arc = entry - arc_sag(reach - self.radii[stroke], cfg.stroke_length, geo.SAG_MAX)
            level = np.maximum(np.maximum(arc, surface - cfg.max_cut_depth), 0.0)
            cut = np.maximum(surface - level, 0.0).sum() * self.step_r * cfg.bucket_width
            estimate = cut / cfg.bucket_capacity
            action = np.clip(geo.arc_to_action(float(phi), float(reach), geo.SAG_MAX), -1.0, 1.0)
            if estimate >= self.min_estimate:
                return action
            if estimate > best_estimate:
                best_estimate, best_action = estimate, action
        return best_action


class GreedyPolicy(ReferencePolicy):
    """One-step greedy planner on the simulator itself.

    It draws ``n_candidates`` uniform random actions, computes the bucket fill of each from the current
    state (``env.predict_fill``, which digs a copy, so the real episode is untouched), and returns the one
    that fills the bucket most (ties: the first drawn). It looks one scoop ahead only, so it ignores
    the shape it leaves behind.

    :param env: the env (wrapped or not) to plan on.
    :param seed: seed of the candidate sampler.
    :param n_candidates: candidate actions per step.
    """

    name = "greedy"

    def __init__(self, env: gym.Env, seed: int | None = None, n_candidates: int = 32) -> None:
        super().__init__(env, seed)
        if not isinstance(n_candidates, (int, np.integer)) or n_candidates < 1:
            raise ValueError(f"`n_candidates` must be a positive int, got {n_candidates!r}")
        self.n_candidates = int(n_candidates)

    def act(self, observation: np.ndarray) -> np.ndarray:
        candidates = self.rng.uniform(-1.0, 1.0, (self.n_candidates, 3)).astype(np.float32)
        fills = [self.env.predict_fill(action) for action in candidates]
        return candidates[int(np.argmax(fills))]


POLICIES: dict[str, type[ReferencePolicy]] = {
    "random": RandomPolicy,
    "scripted": ScriptedPolicy,
    "greedy": GreedyPolicy,
}


def make_policy(name: str, env: gym.Env, seed: int | None = None, **kwargs: Any) -> ReferencePolicy:
    """Build a reference policy by name (``"random"``, ``"scripted"`` or ``"greedy"``)."""
    if name not in POLICIES:
        raise ValueError(f"Unknown policy {name!r}; choose one of {sorted(POLICIES)}")
    return POLICIES[name](env, seed, **kwargs)


def evaluate_excavation(
    policy: str | Callable[..., Any] | Any = "scripted",
    n_episodes: int = 100,
    seed: int = 0,
    policy_kwargs: dict[str, Any] | None = None,
    return_episodes: bool = False,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """Run ``n_episodes`` deterministic episodes on ``Excavation-v0`` (reset seeds ``seed, seed + 1, ...``), summarised.

    Named so as not to clash with SB3's ``evaluate_policy`` (which evaluates on a ``VecEnv`` without
    per-episode seeds); the episodes are those of :func:`excavation_env.evaluation.run_episodes`.

    :param policy: a reference policy name, a factory ``f(env, seed) -> policy`` (e.g. a
        :class:`ReferencePolicy` subclass), or an object with SB3's ``predict`` (an SB3 model), called with
        ``deterministic=True``.
    :param n_episodes: number of episodes.
    :param seed: seed of the first episode (and of the policy's own generator).
    :param policy_kwargs: extra arguments of a reference policy given by name (e.g. ``{"n_candidates": 128}``).
    :param return_episodes: also return the per-episode numbers under ``"episodes"`` (a list of
        :func:`excavation_env.evaluation.episode_record` dicts).
    :param env_kwargs: keyword arguments of ``Excavation-v0``.
    :return: the keys of :data:`excavation_env.evaluation.SUMMARY_KEYS` plus ``policy`` (its name).
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ValueError(f"`n_episodes` must be a positive int, got {n_episodes!r}")
    env = ExcavationEnv(**env_kwargs)
    if isinstance(policy, str):
        actor: Any = make_policy(policy, env, seed, **(policy_kwargs or {}))
        name = policy
    elif isinstance(policy, ReferencePolicy):
        # it plans on the env it was built for, not on the one evaluated here
        raise TypeError(f"pass a reference policy by name or class, not an instance bound to another env: {policy!r}")
    elif hasattr(policy, "predict") and not isinstance(policy, type):
        actor, name = policy, type(policy).__name__
    elif callable(policy):  # a factory, e.g. a ReferencePolicy subclass
        actor = policy(env, seed)
        name = getattr(actor, "name", type(actor).__name__)
    else:
        raise TypeError(f"`policy` must be a name, a factory or an object with predict(), got {policy!r}")
    episodes = run_episodes(actor, env, range(seed, seed + int(n_episodes)), deterministic=True)
    env.close()
    result: dict[str, Any] = {"policy": name, **summarize(episodes)}
    if return_episodes:
        result["episodes"] = [episode_record(episode) for episode in episodes]
    return result


__all__ = [
    "POLICIES",
    "GreedyPolicy",
    "RandomPolicy",
    "ReferencePolicy",
    "ScriptedPolicy",
    "evaluate_excavation",
    "make_policy",
]
