"""Why does the greedy planner fail: dead ends or too little search?

Usage::

    python benchmarks/greedy_dead_ends.py --episodes 20 --probes 3000

Runs the greedy reference policy on seeds ``0 .. episodes-1``. For every episode that ends below 90 %
task progress it restores the state before the failing scoop and tries ``--probes`` uniform random
actions: if one of them fills at least half a bucket, the episode was not a dead end, the greedy planner
just did not find that scoop among its own candidates. Writes ``benchmarks/results/greedy_dead_ends.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from excavation_env import ExcavationEnv
from excavation_env.policies import GreedyPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--probes", type=int, default=3000)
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
            obs, reward, terminated, truncated, info = env.step(policy.predict(obs))
            if terminated or truncated:
                break
        if info["task_progress"] >= 0.9:
            continue
        best = 0.0
        for action in probe_rng.uniform(-1, 1, (args.probes, 3)).astype(np.float32):
            env.set_state(before)
            best = max(best, float(env.step(action)[1]))
        rows.append({"seed": seed, "progress": info["task_progress"], "last_fill": float(reward), "best_probe_fill": best})
        print(f"seed {seed:3d}: progress {info['task_progress']:.3f}, last fill {reward:.2f}, best of probes {best:.2f}")
    escapable = sum(r["best_probe_fill"] >= env.config.min_fill for r in rows)
    print(f"{len(rows)} of {args.episodes} episodes failed; in {escapable} a probe found a scoop >= {env.config.min_fill}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    summary = {"episodes": args.episodes, "failed": len(rows), "escapable": escapable, "rows": rows}
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, **summary}, indent=2) + "\n")


if __name__ == "__main__":
    main()
