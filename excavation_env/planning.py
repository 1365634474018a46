"""Search-based planners that use the simulator itself: the practical upper bound of ``Excavation-v0`` (#12).

:class:`RolloutPlanner` is a receding-horizon beam search over sampled scoops whose leaves are valued by
running a base policy (by default :class:`excavation_env.policies.ScriptedPolicy`) to the end of the
episode on a snapshot of the simulator:

1. at a search node, ``n_samples`` uniform random actions are scored by their bucket fill
   (:meth:`~excavation_env.excavation.ExcavationEnv.predict_fill`, which digs a copy); the best ones
   that lie at least ``min_separation`` apart in the (swing, reach) plane are kept, and each is refined
   by one cross-entropy step (``n_refine`` Gaussian samples around it, the best one kept). The base
   policy's own action for the node is always a candidate too;
2. each candidate is executed on a snapshot (``get_state``/``step``, and ``set_state`` without its checks); with ``depth`` > 1
   the ``beam_width`` best children by fill are expanded again;
3. every leaf is valued by the fills the base policy collects from it until the episode would end; a
   candidate's value is the best over its subtree of (fills on the path + leaf value). The planner
   executes the first action of the best path and plans again at the next step.

With ``depth=1`` this is the rollout algorithm of dynamic programming: as the base policy's own action
is among the candidates and the rollouts run to the end, the planner collects at least the base
policy's return from every state it visits (ties go to the base policy's action). Compute per step is
reported in :attr:`RolloutPlanner.stats` (simulated steps, fill evaluations, wall time).

The planner follows SB3's ``predict(observation, state=None, episode_start=None, deterministic=True)
-> (action, state)`` signature, so it runs in the same evaluation loop as a trained model.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from excavation_env.excavation import ExcavationEnv


def _unwrap(env: gym.Env) -> ExcavationEnv:
    base = env.unwrapped
    if not isinstance(base, ExcavationEnv):
        raise TypeError(f"`env` must be an Excavation env (wrapped or not), got {type(base).__name__}")
    return base


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"`{name}` must be a positive int, got {value!r}")
    return int(value)


def _action_of(output: Any) -> np.ndarray:
    """The action of a ``predict`` result, whether it is ``action`` or SB3's ``(action, state)``."""
    if isinstance(output, tuple):
        output = output[0]
    return np.asarray(output, dtype=np.float32).reshape(3)


class RolloutPlanner:
    """Beam search over sampled scoops with base-policy rollouts at the leaves (see the module docstring).

    :param env: the env (wrapped or not) to plan on; the planner reads and restores its simulator state
        and leaves it exactly as it found it.
    :param seed: seed of the candidate sampler.
    :param n_samples: uniform random actions scored by their fill at every search node.
    :param n_candidates: sampled candidates kept per node (plus the base policy's action).
    :param n_refine: Gaussian samples of the cross-entropy refinement step around each candidate (0: none).
    :param refine_std: standard deviation of that step, in action units.
    :param min_separation: smallest distance in the (a1, a2) plane between two kept candidates, so that
        the candidates are separate scoops rather than variants of one.
    :param depth: levels of the search tree that branch (1: every candidate is valued by one rollout).
    :param beam_width: children expanded further at each level when ``depth`` > 1.
    :param base_policy: ``None`` (a :class:`~excavation_env.policies.ScriptedPolicy` on ``env``) or a
        factory ``f(env) -> policy`` whose ``predict(observation)`` returns an action or ``(action, state)``.
    :param max_rollout_steps: longest rollout (scoops); the rollout also stops when the episode would end.
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        n_samples: int = 48,
        n_candidates: int = 5,
        n_refine: int = 8,
        refine_std: float = 0.08,
        min_separation: float = 0.15,
        depth: int = 1,
        beam_width: int = 2,
        base_policy: Callable[[gym.Env], Any] | None = None,
        max_rollout_steps: int = 40,
    ) -> None:
        self.env = _unwrap(env)
        self._outer = env  # its spec carries the TimeLimit of gym.make
        self.rng = np.random.default_rng(seed)
        self.n_samples = _positive_int("n_samples", n_samples)
        self.n_candidates = _positive_int("n_candidates", n_candidates)
        if isinstance(n_refine, bool) or not isinstance(n_refine, (int, np.integer)) or n_refine < 0:
            raise ValueError(f"`n_refine` must be an int >= 0, got {n_refine!r}")
        self.n_refine = int(n_refine)
        if isinstance(refine_std, bool) or not isinstance(refine_std, (int, float)) or not 0.0 < refine_std <= 2.0:
            raise ValueError(f"`refine_std` must be a number in (0, 2], got {refine_std!r}")
        self.refine_std = float(refine_std)
        if isinstance(min_separation, bool) or not isinstance(min_separation, (int, float)) or not 0 <= min_separation <= 2:
            raise ValueError(f"`min_separation` must be a number in [0, 2], got {min_separation!r}")
        self.min_separation = float(min_separation)
        self.depth = _positive_int("depth", depth)
        self.beam_width = _positive_int("beam_width", beam_width)
        self.max_rollout_steps = _positive_int("max_rollout_steps", max_rollout_steps)
        if base_policy is None:
            from excavation_env.policies import ScriptedPolicy

            self.base = ScriptedPolicy(self.env)
        elif callable(base_policy):
            self.base = base_policy(self.env)
        else:
            raise TypeError(f"`base_policy` must be None or a factory f(env) -> policy, got {base_policy!r}")
        self.stats = {"steps_simulated": 0, "fills_evaluated": 0, "seconds": 0.0, "decisions": 0}
        self._limit = self.max_rollout_steps

    # ------------------------------------------------------------------ SB3-style interface
    def reset(self) -> None:
        """Start of an episode: nothing to forget (the planner keeps no episode state)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """Plan from the env's current simulator state and return the first action of the best plan.

        :param observation: the current observation (the planner reads the simulator state instead;
            the observation is only passed on to the base policy at the root).
        :param state: unused (no recurrent state), kept for SB3's signature.
        :param episode_start: unused, kept for SB3's signature.
        :param deterministic: unused: the planner is deterministic for a given seed.
        :return: ``(action, None)``, the action a float32 array of shape ``(3,)`` in ``[-1, 1]``.
        """
        start = time.perf_counter()
        self._limit = self.step_limit()
        root = self.env.get_state()
        try:
            action, _value = self._search(root, self.depth)
        finally:
            self.env._restore(root)
        self.stats["seconds"] += time.perf_counter() - start
        self.stats["decisions"] += 1
        return action, None

    # ------------------------------------------------------------------ search
    def candidates(self, node: dict[str, Any]) -> list[np.ndarray]:
        """Candidate actions at the simulator state ``node``: the base policy's action first, then
        separated high-fill samples, each refined by one cross-entropy step."""
        env = self.env
        env._restore(node)
        out = [np.clip(_action_of(self.base.predict(env._observation())), -1.0, 1.0)]
        samples = self.rng.uniform(-1.0, 1.0, (self.n_samples, 3)).astype(np.float32)
        fills = np.array([env.predict_fill(a) for a in samples])
        self.stats["fills_evaluated"] += len(samples)
        kept: list[np.ndarray] = []
        for index in np.argsort(-fills, kind="stable"):
            if fills[index] <= 0.0 or len(kept) == self.n_candidates:
                break
            a = samples[index]
            if all(np.hypot(*(a[:2] - k[:2])) >= self.min_separation for k in kept):
                kept.append(a)
        for a in kept:
            best, best_fill = a, env.predict_fill(a)
            if self.n_refine and best_fill < 1.0:
                local = np.clip(a + self.rng.normal(0.0, self.refine_std, (self.n_refine, 3)), -1.0, 1.0).astype(np.float32)
                local_fills = [env.predict_fill(b) for b in local]
                self.stats["fills_evaluated"] += self.n_refine
                if max(local_fills) > best_fill:
                    best = local[int(np.argmax(local_fills))]
            self.stats["fills_evaluated"] += 1
            out.append(best)
        return out

    def step_limit(self) -> int:
        """The episode's step limit: the registered ``max_episode_steps`` (Gymnasium's ``TimeLimit``), else
        the env's own ``max_steps``, else ``max_rollout_steps`` steps from now."""
        spec = self._outer.spec
        if spec is not None and spec.max_episode_steps is not None:
            return int(spec.max_episode_steps)
        if self.env.config.max_steps is not None:
            return int(self.env.config.max_steps)
        return self.env.get_state()["steps"] + self.max_rollout_steps

    def _search(self, node: dict[str, Any], depth: int) -> tuple[np.ndarray, float]:
        """Best first action from ``node`` and its value (fills on the path + rollout of the base policy)."""
        env = self.env
        limit = self._limit
        children = []
        for action in self.candidates(node):
            env._restore(node)
            _, fill, terminated, truncated, _ = env.step(action)
            self.stats["steps_simulated"] += 1
            child = env.get_state()
            done = bool(terminated or truncated or child["steps"] >= limit)
            children.append((float(fill), done, action, child))
        expand = set()
        if depth > 1:
            alive = [k for k, c in enumerate(children) if not c[1]]
            # the base policy's child is always expanded, then the best fills (stable order)
            order = sorted(alive, key=lambda k: (k != 0, -children[k][0]))
            expand = set(order[: self.beam_width])
        best_value, best_action = -np.inf, children[0][2]
        for k, (fill, done, action, child) in enumerate(children):
            if done:
                value = fill
            elif k in expand:
                value = fill + self._search(child, depth - 1)[1]
            else:
                value = fill + self._rollout(child)
            if value > best_value + 1e-9:  # ties keep the earlier candidate: the base policy's action first
                best_value, best_action = value, action
        return best_action, best_value

    def _rollout(self, node: dict[str, Any]) -> float:
        """Sum of the fills the base policy collects from ``node`` until the episode would end."""
        env = self.env
        env._restore(node)
        obs = env._observation()
        total = 0.0
        for _ in range(min(self.max_rollout_steps, self._limit - int(node["steps"]))):
            obs, fill, terminated, truncated, _ = env.step(np.clip(_action_of(self.base.predict(obs)), -1.0, 1.0))
            self.stats["steps_simulated"] += 1
            total += float(fill)
            if terminated or truncated:
                break
        return total


__all__ = ["RolloutPlanner"]
