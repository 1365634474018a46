"""One seeded evaluation path: episodes of a policy from chosen reset seeds, and their summary (issue #11).

A *policy* here is anything with Stable-Baselines3's ``predict(observation, state=None,
episode_start=None, deterministic=False) -> (action, state)``: an SB3 model, or one of the reference
policies of :mod:`excavation_env.policies`. Episode ``i`` starts from ``env.reset(seed=seeds[i])``, so
every evaluation of every method, and the reference policies, can be run on the same landscapes. The
return, the discounted return and the length are summed over the steps; ``task_progress`` and
``is_success`` come from the final ``info`` of the episode (NaN when the env does not report them).

This is the episode loop of :class:`sb3_qtopt.experiments.callbacks.TaskEvalCallback`,
:func:`excavation_env.policies.evaluate_excavation` and :func:`sb3_qtopt.experiments.qmap.rollout_state`.
It is hand-rolled rather than SB3's ``evaluate_policy`` for two reasons: ``evaluate_policy`` steps a
``VecEnv``, which auto-resets without a seed, so only its first episode starts from a chosen landscape;
and this package must not import SB3 (``excavation_env`` needs numpy and gymnasium only).

::

    from excavation_env.evaluation import run_episodes, summarize

    episodes = run_episodes(model, env, seeds=range(1_000_000, 1_000_010), deterministic=True)
    summarize(episodes)  # -> {"n_episodes": 10, "mean_return": ..., "success_rate": ..., ...}
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from excavation_env.checks import check_int

#: Keys of :func:`summarize` (also the names of these columns in the evaluation CSV files).
SUMMARY_KEYS = (
    "n_episodes",
    "mean_return",
    "std_return",
    "mean_task_progress",
    "std_task_progress",
    "success_rate",
    "mean_ep_length",
)


@dataclass(frozen=True)
class Episode:
    """One evaluation episode.

    :param seed: the seed of the episode's ``reset``.
    :param total_return: the sum of the rewards.
    :param discounted_return: the sum of ``gamma ** t * reward_t``.
    :param length: the number of steps taken.
    :param task_progress: ``info["task_progress"]`` of the last step (NaN if absent or no step taken).
    :param is_success: ``info["is_success"]`` of the last step as a float (NaN if absent or no step taken).
    :param ended: whether the env ended the episode (terminated or truncated); False when ``max_steps``
        stopped it first.
    :param last_observation: the raw observation of the last state reached that is not the episode's end
        (the observation after the last step, or, when that step ended the episode, the one before it).
    :param final_info: the ``info`` of the last step (of ``reset`` if no step was taken).
    """

    seed: int
    total_return: float
    discounted_return: float
    length: int
    task_progress: float
    is_success: float
    ended: bool
    last_observation: Any
    final_info: dict[str, Any]


def run_episode(
    policy: Any,
    env: gym.Env,
    seed: int,
    deterministic: bool = True,
    gamma: float = 1.0,
    preprocess: Callable[[Any], Any] | None = None,
    max_steps: int | None = None,
) -> Episode:
    """Run ``policy`` for one episode from ``env.reset(seed=seed)``.

    :param policy: an object with SB3's ``predict(observation, state, episode_start, deterministic)``
        returning ``(action, state)``; the state is passed back on the next step (recurrent policies) and
        ``episode_start`` is ``[True]`` on the first step only.
    :param env: a Gymnasium env (not a ``VecEnv``).
    :param seed: the reset seed (non-negative integer).
    :param deterministic: passed to ``predict``.
    :param gamma: discount of ``discounted_return`` (in [0, 1]).
    :param preprocess: applied to each observation before ``predict`` (e.g. ``VecNormalize.normalize_obs``);
        the env and :attr:`Episode.last_observation` keep the raw observation.
    :param max_steps: stop after this many steps even if the episode has not ended; None: run to its end.
    :return: the :class:`Episode`.
    """
    seed = check_int("seed", seed, 0)
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating)) or not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
    if max_steps is not None:
        max_steps = check_int("max_steps", max_steps, 0)
    if not callable(getattr(policy, "predict", None)):
        raise ValueError(f"policy must have SB3's predict(observation, state, episode_start, deterministic), got {policy!r}")
    observation, info = env.reset(seed=seed)
    last_observation = observation
    state: Any = None
    episode_start = np.ones((1,), dtype=bool)
    total, discounted, discount, length = 0.0, 0.0, 1.0, 0
    ended = False
    while not ended and (max_steps is None or length < max_steps):
        model_input = observation if preprocess is None else preprocess(observation)
        action, state = policy.predict(model_input, state=state, episode_start=episode_start, deterministic=deterministic)
        episode_start = np.zeros((1,), dtype=bool)
        observation, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        discounted += discount * float(reward)
        discount *= gamma
        length += 1
        ended = bool(terminated or truncated)
        if not ended:
            last_observation = observation
    no_step = length == 0
    return Episode(
        seed=seed,
        total_return=total,
        discounted_return=discounted,
        length=length,
        task_progress=np.nan if no_step else float(info.get("task_progress", np.nan)),
        is_success=np.nan if no_step else float(info.get("is_success", np.nan)),
        ended=ended,
        last_observation=last_observation,
        final_info=dict(info),
    )


def run_episodes(policy: Any, env: gym.Env, seeds: Iterable[int], **kwargs: Any) -> list[Episode]:
    """:func:`run_episode` once per seed, in order.

    :param policy: see :func:`run_episode`.
    :param env: see :func:`run_episode`.
    :param seeds: the reset seeds, one episode each.
    :param kwargs: the other arguments of :func:`run_episode`.
    :return: the episodes.
    """
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must name at least one episode")
    return [run_episode(policy, env, seed, **kwargs) for seed in seeds]


def summarize(episodes: list[Episode]) -> dict[str, float]:
    """Mean and standard deviation (over episodes, ``ddof=0``) of return and task progress, success rate, length.

    :param episodes: the episodes (at least one).
    :return: a dict with the keys :data:`SUMMARY_KEYS`.
    """
    if not episodes:
        raise ValueError("episodes must hold at least one episode")
    returns = np.asarray([e.total_return for e in episodes], dtype=float)
    progress = [e.task_progress for e in episodes]
    return {
        "n_episodes": len(episodes),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_task_progress": float(np.mean(progress)),
        "std_task_progress": float(np.std(progress)),
        "success_rate": float(np.mean([e.is_success for e in episodes])),
        "mean_ep_length": float(np.mean([e.length for e in episodes])),
    }


def episode_record(episode: Episode) -> dict[str, Any]:
    """The per-episode numbers of ``episode`` as a flat dict (one row of an episodes table).

    :param episode: the episode.
    :return: ``seed``, ``return``, ``discounted_return``, ``task_progress``, ``is_success``, ``length``.
    """
    return {
        "seed": episode.seed,
        "return": episode.total_return,
        "discounted_return": episode.discounted_return,
        "task_progress": episode.task_progress,
        "is_success": episode.is_success,
        "length": episode.length,
    }


__all__ = ["SUMMARY_KEYS", "Episode", "episode_record", "run_episode", "run_episodes", "summarize"]
