"""What the report runs again: the env's reference policies on the runs' landscapes, and the final models.

- :func:`reference_policies`: the reference policies of :mod:`excavation_env.policies` evaluated with
  :func:`excavation_env.policies.evaluate_excavation` on the landscapes the runs were evaluated on
  (the periodic evaluation's, and the final evaluation's), cached in a JSON file next to the report:
  they are cheap, but not free, and their numbers never change for the same env kwargs and seeds.
- :func:`action_diagnostics`: the deterministic actions of each complete run's saved model.
- :func:`env_code_changes`: which files of ``excavation_env`` differ from the sweep's code snapshot
  (the reference policies are evaluated with today's code; the env's dynamics must not have changed).
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

import numpy as np
import pandas as pd

from sb3_qtopt.experiments.protocols import METHODS
from sb3_qtopt.experiments.runs import Run

REFERENCE_POLICIES = ("random", "scripted", "greedy")


def reference_policies(
    env_kwargs: dict[str, Any], n_episodes: int, seed: int, cache_path: str, episodes: bool = False
) -> dict[str, dict[str, Any]]:
    """The reference policies on the landscapes ``reset(seed=seed + i)``, ``i < n_episodes``, cached in JSON.

    :param env_kwargs: the env kwargs of the runs.
    :param n_episodes: episodes per policy.
    :param seed: the first landscape's seed.
    :param cache_path: the JSON cache (created or extended).
    :param episodes: also return (and cache) the per-episode numbers, under ``"episodes"``.
    :return: policy name -> :func:`excavation_env.policies.evaluate_excavation` result.
    """
    from excavation_env.policies import evaluate_excavation

    cache: dict[str, Any] = {}
    if os.path.exists(cache_path):
        with open(cache_path) as file:
            cache = json.load(file)
    key = f"env_kwargs={sorted((k, repr(v)) for k, v in env_kwargs.items())}|n_episodes={n_episodes}|seed={seed}"
    cached = cache.get(key)
    if cached is None or (episodes and not all("episodes" in cached.get(name, {}) for name in REFERENCE_POLICIES)):
        cache[key] = {
            name: evaluate_excavation(name, n_episodes=n_episodes, seed=seed, return_episodes=episodes, **env_kwargs)
            for name in REFERENCE_POLICIES
        }
        with open(cache_path, "w") as file:
            json.dump(cache, file, indent=2)
    return cache[key]


def action_diagnostics(runs: list[Run], env_kwargs: dict[str, Any], n_states: int, eval_seed: int) -> pd.DataFrame:
    """Deterministic actions of each complete run's final model on the first evaluation landscapes.

    Shows how a policy collapsed, if it did: the fraction of action components at the bounds of the box
    (``abs(a) > 0.99``, a saturated tanh actor) and the spread of the actions over the states.

    :param runs: the runs (complete ones with a saved model are used).
    :param env_kwargs: the env kwargs of the runs.
    :param n_states: the number of landscapes.
    :param eval_seed: the first landscape's seed.
    :return: one row per run with a model.
    """
    import gymnasium as gym

    from sb3_qtopt.experiments.qmap import load_model

    rows = []
    env = gym.make("Excavation-v0", **env_kwargs)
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
                "at_bounds": float((np.abs(actions) > 0.99).mean()),
                "action_std_over_states": float(actions.std(axis=0).mean()),
                "first_action": np.array2string(actions[0], precision=2),
            }
        )
    return pd.DataFrame(rows)


def env_code_changes(code_dir: str) -> list[str] | None:
    """The files of ``excavation_env`` that differ from (or are missing in) the sweep's snapshot fingerprint.

    :param code_dir: the sweep's ``code`` folder (:func:`sb3_qtopt.experiments.sweep.snapshot_code`).
    :return: the differing paths, or None when the sweep has no fingerprint (``code/SHA256SUMS``).
    """
    import excavation_env

    sums_path = os.path.join(code_dir, "SHA256SUMS")
    if not os.path.exists(sums_path):
        return None
    with open(sums_path) as file:
        snapshot: dict[str, str] = {}
        for line in file.read().splitlines():
            if line.strip():
                digest, path = line.split("  ", 1)
                snapshot[path] = digest
    package = os.path.dirname(os.path.abspath(str(excavation_env.__file__)))
    today = {}
    for name in sorted(os.listdir(package)):
        if name.endswith(".py"):
            with open(os.path.join(package, name), "rb") as file:
                today[f"excavation_env/{name}"] = hashlib.sha256(file.read()).hexdigest()
    old = {path: digest for path, digest in snapshot.items() if path.startswith("excavation_env/") and path.endswith(".py")}
    return sorted(path for path in set(old) | set(today) if old.get(path) != today.get(path))
