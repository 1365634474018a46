"""Why does the greedy planner fail: dead ends or too little search?

Usage::

    python -m benchmarks.env_studies.greedy_dead_ends --episodes 20 --probes 3000

Runs the greedy reference policy on seeds ``0 .. episodes-1``. For every episode that ends below 90 %
task progress it restores the state before the failing scoop and tries ``--probes`` uniform random
actions: if one of them fills at least half a bucket, the episode was not a dead end, the greedy planner
just did not find that scoop among its own candidates; the fraction of probes that fill half a bucket
says how rare such scoops have become. It also compares the scripted and the greedy policy in the first
state where each has removed ``--compare-at`` (75 %) of the soil: which fraction of random actions still
fills half a bucket there? Writes ``benchmarks/env_studies/results/greedy_dead_ends.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from excavation_env import ExcavationEnv
from excavation_env.policies import GreedyPolicy, make_policy


def good_fraction_at(
    policy_name: str, seeds: range, progress: float, probes: int, rng: np.random.Generator, candidates: int
) -> list[float]:
    """Fraction of random actions that fill half a bucket, in the first state of each episode where the
    policy has removed ``progress`` of the target soil (episodes that never get there are skipped)."""
    env = ExcavationEnv()
    out = []
    for seed in seeds:
        kwargs = {"n_candidates": candidates} if policy_name == "greedy" else {}
        policy = make_policy(policy_name, env, seed=seed, **kwargs)
        obs, info = env.reset(seed=seed)
        done = False
        while not done and info["task_progress"] < progress:
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            done = terminated or truncated
        if info["task_progress"] < progress:
            continue
        state = env.get_state()
        fills = []
        for action in rng.uniform(-1, 1, (probes, 3)).astype(np.float32):
            env.set_state(state)
            fills.append(float(env.step(action)[1]))
        out.append(float(np.mean(np.array(fills) >= env.config.min_fill)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--probes", type=int, default=3000)
    parser.add_argument("--compare-at", type=float, default=0.75, help="task progress of the state comparison")
    parser.add_argument("--candidates", type=int, default=32, help="n_candidates of the greedy planner")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "greedy_dead_ends.json")
    args = parser.parse_args()

    env = ExcavationEnv()
    probe_rng = np.random.default_rng(12345)
    rows = []
    for seed in range(args.episodes):
        policy = GreedyPolicy(env, seed=seed, n_candidates=args.candidates)
        obs, info = env.reset(seed=seed)
        while True:
            before = env.get_state()
            obs, reward, terminated, truncated, info = env.step(policy.predict(obs)[0])
            if terminated or truncated:
                break
        if info["task_progress"] >= 0.9:
            continue
        fills = []
        for action in probe_rng.uniform(-1, 1, (args.probes, 3)).astype(np.float32):
            env.set_state(before)
            fills.append(float(env.step(action)[1]))
        best = max(fills)
        good = float(np.mean(np.array(fills) >= env.config.min_fill))
        rows.append(
            {
                "seed": seed,
                "progress": info["task_progress"],
                "last_fill": float(reward),
                "best_probe_fill": best,
                "good_probe_fraction": good,
            }
        )
        print(
            f"seed {seed:3d}: progress {info['task_progress']:.3f}, last fill {reward:.2f}, best of probes {best:.2f}, "
            f"probes filling >= {env.config.min_fill}: {100 * good:.2f} %"
        )
    comparison = {}
    for name in ("scripted", "greedy"):
        fractions = good_fraction_at(name, range(args.episodes), args.compare_at, args.probes // 3, probe_rng, args.candidates)
        comparison[name] = {"episodes": len(fractions), "mean_good_fraction": float(np.mean(fractions))}
        print(
            f"{name}: at {args.compare_at:.0%} progress, {100 * np.mean(fractions):.1f} % of random actions fill half a "
            f"bucket (mean over {len(fractions)} episodes)"
        )
    escapable = sum(r["best_probe_fill"] >= env.config.min_fill for r in rows)
    print(f"{len(rows)} of {args.episodes} episodes failed; in {escapable} a probe found a scoop >= {env.config.min_fill}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    summary = {
        "episodes": args.episodes,
        "failed": len(rows),
        "escapable": escapable,
        "rows": rows,
        "good_fraction_at_progress": comparison,
    }
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, **summary}, indent=2) + "\n")


if __name__ == "__main__":
    main()
