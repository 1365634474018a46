"""Learning sanity check: QtOpt (maxmin + CAT, MlpPolicy) on Pendulum-v1 (issue 3, item 4).

Goal: mean return > -250 over 10 deterministic evaluation episodes after at most 20k steps, for each of
3 seeds. Prints per-seed figures and writes them to a JSON file after every evaluation, so a long run
can be watched (and is not lost if interrupted).

    python benchmarks/pendulum.py --seeds 0 1 2 --timesteps 20000 --output benchmarks/results/pendulum.json
"""

import argparse
import json
import os
import platform
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_qtopt import QtOpt

# Hyperparameters: those of the RL Zoo's TD3 on Pendulum-v1 where they apply (gamma, lr, buffer),
# a small critic so that the CEM head (2 x 256 x 64 x 2 candidates per step) stays cheap on a CPU.
HYPERPARAMS: dict[str, Any] = dict(
    learning_rate=1e-3,
    buffer_size=200_000,
    learning_starts=1000,
    batch_size=256,
    gamma=0.98,
    tau=0.005,
    train_freq=1,
    gradient_steps=1,
    exploration_fraction=0.1,
    exploration_initial_eps=1.0,
    exploration_final_eps=0.05,
    critic_regularizer="cat",
    critic_regularizer_kwargs=dict(epsilon=0.01),
    policy_kwargs=dict(net_arch=[64, 64], cem=dict(output="best"), action_selection="maxmin"),
)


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
    parser.add_argument("--timesteps", type=int, default=20_000)
    parser.add_argument("--eval-every", type=int, default=5_000, help="evaluate every this many steps")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--goal", type=float, default=-250.0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: leave cores to others)")
    parser.add_argument("--output", default="benchmarks/results/pendulum.json")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)

    results: dict[str, Any] = {
        "command": "python benchmarks/pendulum.py "
        + " ".join(
            f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items()
        ),
        "hyperparams": HYPERPARAMS,
        "machine": {"python": platform.python_version(), "torch": th.__version__, "threads": args.threads},
        "goal": args.goal,
        "seeds": {},
    }
    for seed in args.seeds:
        model = QtOpt("MlpPolicy", "Pendulum-v1", seed=seed, verbose=0, **HYPERPARAMS)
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
