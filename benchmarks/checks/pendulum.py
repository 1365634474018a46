"""Learning figures: QtOpt (maxmin + CAT, MlpPolicy) on Pendulum-v1 over several seeds (issue 3, item 4).

The pass/fail form of this check is the slow test ``tests/test_qtopt_learning.py`` (one seed); this script
gives the multi-seed learning curves of docs/algorithm.md. Goal: mean return > -250 over 10 deterministic
evaluation episodes after at most 20k steps, for each of 3 seeds. Prints per-seed figures and writes them
to a JSON file after every evaluation, so a long run can be watched (and is not lost if interrupted).

    python -m benchmarks.checks.pendulum --seeds 0 1 2 --timesteps 20000 --output benchmarks/checks/results/pendulum.json
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_qtopt import QtOpt

# The settings of hyperparams/qtopt.yml's Pendulum-v1 entry (their one home; tests/test_qtopt_learning.py
# trains with them too): those of the RL Zoo's TD3 on Pendulum-v1 where they apply (gamma, lr, buffer), a
# small critic so that the CEM head (2 x 256 x 64 x 2 candidates per step) stays cheap on a CPU.
_ENTRY = yaml.safe_load((Path(__file__).resolve().parents[2] / "hyperparams" / "qtopt.yml").read_text())["Pendulum-v1"]
HYPERPARAMS: dict[str, Any] = {k: v for k, v in _ENTRY.items() if k not in ("policy", "n_timesteps")}


def evaluate(model: QtOpt, seed: int, n_episodes: int) -> tuple[float, float]:
    env = Monitor(gym.make("Pendulum-v1"))
    env.reset(seed=10_000 + seed)
    mean, std = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True)
    env.close()
    assert isinstance(mean, float) and isinstance(std, float)
    return mean, std


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=_ENTRY["n_timesteps"])
    parser.add_argument("--eval-every", type=int, default=5_000, help="evaluate every this many steps")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--goal", type=float, default=-250.0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: leave cores to others)")
    parser.add_argument("--output", default="benchmarks/checks/results/pendulum.json")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)

    results: dict[str, Any] = {
        "command": "python -m benchmarks.checks.pendulum "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items()
        ),
        "hyperparams": HYPERPARAMS,
        "machine": {"python": platform.python_version(), "torch": th.__version__, "threads": args.threads},
        "goal": args.goal,
        "seeds": {},
    }
    for seed in args.seeds:
        model = QtOpt(_ENTRY["policy"], "Pendulum-v1", seed=seed, verbose=0, **HYPERPARAMS)
        curve: list[dict[str, float]] = []
        results["seeds"][str(seed)] = {"curve": curve}
        start = time.time()

        def record(
            locals_: dict[str, Any], globals_: dict[str, Any], seed: int = seed, curve: list = curve, start: float = start
        ) -> bool:
            model = locals_["self"]
            steps = model.num_timesteps
            if steps % args.eval_every == 0 or steps == args.timesteps:
                mean, std = evaluate(model, seed, args.eval_episodes)
                elapsed = time.time() - start
                curve.append({"timesteps": steps, "mean_return": mean, "std_return": std, "wall_s": elapsed})
                print(
                    f"seed {seed} step {steps:6d}: return {mean:8.1f} +- {std:6.1f} ({steps / elapsed:.1f} steps/s)",
                    flush=True,
                )
                results["seeds"][str(seed)].update(final_mean_return=mean, final_std_return=std)
                with open(args.output, "w") as f:
                    json.dump(results, f, indent=2)
            return True

        # One learn() call, so that the epsilon schedule spans the whole run
        model.learn(args.timesteps, callback=record)
    finals = [v["final_mean_return"] for v in results["seeds"].values()]
    results["summary"] = {
        "final_mean_returns": finals,
        "mean_over_seeds": float(np.mean(finals)),
        "seeds_reaching_goal": int(sum(r > args.goal for r in finals)),
        "all_seeds_reach_goal": bool(all(r > args.goal for r in finals)),
    }
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps(results["summary"], indent=2))


if __name__ == "__main__":
    main()
