"""The search-based upper bound of an excavation level beside the reference policies (#12).

Runs :class:`excavation_env.planning.RolloutPlanner` and the reference policies (random, greedy,
scripted) on the same landscapes (reset seeds ``--seed-start ...``) for every pile type, prints the
success rate, task progress, return, episode length and the planner's compute per episode, and writes
them to ``benchmarks/env_studies/results/planner_bound[_TAG].json``.

    python -m benchmarks.env_studies.planner_bound                                   # Excavation-v0, seeds 200000-200099
    python -m benchmarks.env_studies.planner_bound --env-id ExcavationOrder-v0 --shapes default --tag order

Single process on purpose (the development machine is shared); about 3-4 s per planner episode there.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import excavation_env  # noqa: F401  (registers the envs)
from excavation_env import evaluation
from excavation_env.planning import RolloutPlanner
from excavation_env.policies import GreedyPolicy, RandomPolicy, ScriptedPolicy

RESULTS = Path(__file__).resolve().parent / "results"


def make_actor(name: str, env: gym.Env, seed: int, planner_kwargs: dict) -> object:
    if name == "random":
        return RandomPolicy(env, seed)
    if name == "greedy":
        return GreedyPolicy(env, seed, n_candidates=32)
    if name == "scripted":
        return ScriptedPolicy(env, seed)
    if name == "planner":
        return RolloutPlanner(env, seed, **planner_kwargs)
    raise ValueError(f"unknown policy {name!r}")


def run_episode(env: gym.Env, actor: object, seed: int) -> dict:
    """One episode through the package's one evaluation loop, timed (the reset included)."""
    start = time.perf_counter()
    episode = evaluation.run_episode(actor, env, seed)
    return {
        "seed": seed,
        "return": episode.total_return,
        "task_progress": episode.task_progress,
        "success": bool(episode.is_success),
        "length": episode.length,
        "seconds": time.perf_counter() - start,
    }


def summarise(episodes: list[dict]) -> dict:
    def stat(key: str) -> tuple[float, float]:
        values = np.array([e[key] for e in episodes], dtype=float)
        return float(values.mean()), float(values.std())

    out = {"n_episodes": len(episodes), "success_rate": float(np.mean([e["success"] for e in episodes]))}
    for key in ("return", "task_progress", "length", "seconds"):
        out[f"mean_{key}"], out[f"std_{key}"] = stat(key)
    for key in ("steps_simulated", "fills_evaluated"):
        if key in episodes[0]:
            out[f"mean_{key}"] = stat(key)[0]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="Excavation-v0")
    parser.add_argument(
        "--shapes", nargs="+", default=["mounds", "layer", "mixed"], help="pile_shape values; 'default' = the level's own"
    )
    parser.add_argument("--policies", nargs="+", default=["random", "greedy", "scripted", "planner"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument(
        "--seed-start", type=int, default=200_000, help="first reset seed (no other result uses 200000-200099)"
    )
    parser.add_argument("--planner-kwargs", type=json.loads, default={}, help="JSON dict of RolloutPlanner arguments")
    parser.add_argument("--env-kwargs", type=json.loads, default={})
    parser.add_argument("--tag", default="")
    args = parser.parse_args()

    results: dict = {
        "env_id": args.env_id,
        "env_kwargs": args.env_kwargs,
        "seeds": [args.seed_start, args.seed_start + args.episodes - 1],
        "planner_kwargs": args.planner_kwargs,
        "host": {"cpus": os.cpu_count(), "load_avg_1min_at_start": os.getloadavg()[0], "python": platform.python_version()},
        "levels": {},
    }
    name = f"planner_bound_{args.tag}.json" if args.tag else "planner_bound.json"
    started = time.perf_counter()
    for shape in args.shapes:
        kwargs = dict(args.env_kwargs) if shape == "default" else {**args.env_kwargs, "pile_shape": shape}
        level: dict = {}
        for policy in args.policies:
            env = gym.make(args.env_id, **kwargs)
            episodes = []
            for k in range(args.episodes):
                seed = args.seed_start + k
                actor = make_actor(policy, env, seed, args.planner_kwargs)
                episode = run_episode(env, actor, seed)
                if isinstance(actor, RolloutPlanner):
                    episode.update({key: actor.stats[key] for key in ("steps_simulated", "fills_evaluated")})
                episodes.append(episode)
            env.close()
            level[policy] = {"summary": summarise(episodes), "episodes": episodes}
            s = level[policy]["summary"]
            line = (
                f"{shape:8s} {policy:9s} success {s['success_rate']:.2f}  progress {s['mean_task_progress']:.3f}"
                f" ± {s['std_task_progress']:.3f}  return {s['mean_return']:.2f} ± {s['std_return']:.2f}"
                f"  length {s['mean_length']:.1f}  {s['mean_seconds']:.2f} s/episode"
            )
            if "mean_steps_simulated" in s:
                line += (
                    f"  ({s['mean_steps_simulated']:.0f} simulated steps, {s['mean_fills_evaluated']:.0f} fill evaluations)"
                )
            print(line, flush=True)
        results["levels"][shape] = level
        results["wall_seconds"] = time.perf_counter() - started
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / name).write_text(json.dumps(results, indent=1))
    # paired comparison on the same landscapes: planner against the best reference policy
    for shape, level in results["levels"].items():
        if "planner" in level and "scripted" in level:
            plan = np.array([e["return"] for e in level["planner"]["episodes"]])
            ref = np.array([e["return"] for e in level["scripted"]["episodes"]])
            gain = plan - ref
            print(f"{shape:8s} planner - scripted return per landscape: mean {gain.mean():+.3f}, min {gain.min():+.3f}")
    print(f"wrote {RESULTS / name} ({results['wall_seconds'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
