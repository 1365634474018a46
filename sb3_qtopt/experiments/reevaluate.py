"""What the report runs again: the env's reference policies on the runs' landscapes, and the final models.

- :func:`reference_policies`: the reference policies of :mod:`excavation_env.policies` (and, on request,
  the rollout planner of :mod:`excavation_env.planning`, the level's practical ceiling) evaluated with
  :func:`excavation_env.policies.evaluate_excavation` on the landscapes the runs were evaluated on
  (the periodic evaluation's, and the final evaluation's), cached in a JSON file next to the report:
  they are cheap, but not free, and their numbers never change for the same env kwargs and seeds.
- :func:`action_diagnostics`: the deterministic actions of each complete run's saved model.

The reference policies run on the installed env: the report checks that it is the runs' version (the
level's Gymnasium id and the ``excavation_env`` version, :func:`sb3_qtopt.experiments.report.main`).
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
import pandas as pd

from sb3_qtopt.experiments.protocols import METHODS
from sb3_qtopt.experiments.runs import Run

REFERENCE_POLICIES = ("random", "scripted", "greedy")
#: the search-based ceiling of a level (#12): ``--planner`` adds it to the final evaluation's references
PLANNER = "planner"


def _policy_argument(name: str) -> Any:
    """What :func:`excavation_env.policies.evaluate_excavation` takes for a reference name."""
    if name == PLANNER:
        from excavation_env.planning import RolloutPlanner

        return RolloutPlanner  # a factory f(env, seed), with its default settings (benchmarks/env_studies/planner_bound.py)
    if name not in REFERENCE_POLICIES:
        raise ValueError(f"Unknown reference policy {name!r}; choose from {[*REFERENCE_POLICIES, PLANNER]}")
    return name


def policy_settings(name: str) -> dict[str, str]:
    """The settings a reference policy runs with, stored beside its cached result: a cached result made
    with other settings (say, the planner's defaults changed) is evaluated again instead of reused."""
    if name != PLANNER:
        return {}  # the reference policies of excavation_env.policies have no settings
    import inspect

    from excavation_env.planning import RolloutPlanner

    parameters = inspect.signature(RolloutPlanner.__init__).parameters.values()
    return {p.name: repr(p.default) for p in parameters if p.default is not inspect.Parameter.empty and p.name != "seed"}


def reference_policies(
    env_kwargs: dict[str, Any],
    n_episodes: int,
    seed: int,
    cache_path: str,
    episodes: bool = False,
    env_id: str = "Excavation-v0",
    policies: tuple[str, ...] = REFERENCE_POLICIES,
) -> dict[str, dict[str, Any]]:
    """The reference policies on the landscapes ``reset(seed=seed + i)``, ``i < n_episodes``, cached in JSON.

    :param env_kwargs: the env kwargs of the runs.
    :param n_episodes: episodes per policy.
    :param seed: the first landscape's seed.
    :param cache_path: the JSON cache (created or extended; written after each policy, as the planner
        takes minutes). A policy's entry is reused when its :func:`policy_settings` match.
    :param episodes: also return (and cache) the per-episode numbers, under ``"episodes"``.
    :param env_id: the runs' env id: its registered kwargs (``ExcavationOrder-v0``'s pile) come first.
    :param policies: the names, of :data:`REFERENCE_POLICIES` and :data:`PLANNER`.
    :return: policy name -> :func:`excavation_env.policies.evaluate_excavation` result.
    """
    import gymnasium as gym

    from excavation_env.policies import evaluate_excavation

    arguments = {name: _policy_argument(name) for name in policies}
    # evaluate_excavation builds the env class directly, so the id's registered kwargs are added here
    kwargs = {**gym.spec(env_id).kwargs, **env_kwargs}
    cache: dict[str, Any] = {}
    if os.path.exists(cache_path):
        with open(cache_path) as file:
            cache = json.load(file)
    key = f"env_kwargs={sorted((k, repr(v)) for k, v in kwargs.items())}|n_episodes={n_episodes}|seed={seed}"
    cached = cache.setdefault(key, {})
    for name, argument in arguments.items():
        settings = policy_settings(name)
        entry = cached.get(name)
        if entry is not None and entry.get("settings", {}) == settings and (not episodes or "episodes" in entry):
            continue
        cached[name] = evaluate_excavation(argument, n_episodes=n_episodes, seed=seed, return_episodes=episodes, **kwargs)
        cached[name]["policy"] = name
        if settings:
            cached[name]["settings"] = settings
        with open(cache_path, "w") as file:
            json.dump(cache, file, indent=2)
    return {name: cached[name] for name in policies}


def action_diagnostics(
    runs: list[Run], env_kwargs: dict[str, Any], n_states: int, eval_seed: int, env_id: str = "Excavation-v0"
) -> pd.DataFrame:
    """Deterministic actions of each complete run's final model on the first evaluation landscapes.

    Shows how a policy collapsed, if it did: the fraction of action components at the bounds of the box
    (``abs(a) > 0.99``, a saturated tanh actor) and the spread of the actions over the states.

    :param runs: the runs (complete ones with a saved model are used).
    :param env_kwargs: the env kwargs of the runs.
    :param n_states: the number of landscapes.
    :param eval_seed: the first landscape's seed.
    :param env_id: the runs' env id.
    :return: one row per run with a model.
    """
    import gymnasium as gym

    from sb3_qtopt.experiments.qmap import load_model

    rows = []
    env = gym.make(env_id, **env_kwargs)
    for run in runs:
        if run.status != "complete" or run.model_path is None:
            continue
        algo = METHODS[run.method]["algo"] if run.method in METHODS else None
        model = load_model(run.model_path, algo)
        actions = np.stack([model.predict(env.reset(seed=eval_seed + i)[0], deterministic=True)[0] for i in range(n_states)])
        rows.append(
            {
                "method": run.method,
                "seed": run.seed,
                "trial": run.trial,
                "at_bounds": float((np.abs(actions) > 0.99).mean()),
                "action_std_over_states": float(actions.std(axis=0).mean()),
                "first_action": np.array2string(actions[0], precision=2),
            }
        )
    return pd.DataFrame(rows)
