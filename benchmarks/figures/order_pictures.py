"""Pictures of ExcavationOrder-v0 for docs/environment.md (needs matplotlib; about a minute).

    python -m benchmarks.figures.order_pictures        # writes docs/_static/excavation_order_*.png

- ``excavation_order_initial.png``: ``render()`` frames of the initial landscapes of seeds 0-3.
- ``excavation_order_episodes.png``: greedy (K=32), scripted and the rollout planner on seed 0, final frames.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import cast

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from excavation_env import ORDER_ENV_ID
from excavation_env.planning import RolloutPlanner
from excavation_env.policies import GreedyPolicy, ReferencePolicy, ScriptedPolicy

OUT = Path(__file__).resolve().parents[2] / "docs" / "_static"


def final_frame(name: str, seed: int) -> tuple[np.ndarray, str]:
    env = gym.make(ORDER_ENV_ID, render_mode="rgb_array")
    factories: dict[str, Callable[[], ReferencePolicy | RolloutPlanner]] = {
        "greedy (K=32)": lambda: GreedyPolicy(env, seed, n_candidates=32),
        "scripted": lambda: ScriptedPolicy(env),
        "rollout planner": lambda: RolloutPlanner(env, seed),
    }
    policy = factories[name]()
    obs, info = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        out = policy.predict(obs)
        obs, reward, terminated, truncated, info = env.step(out[0] if isinstance(out, tuple) else out)
        total += float(reward)
        steps += 1
        done = terminated or truncated
    return cast(np.ndarray, env.render()), f"{name}: {steps} steps, return {total:.1f}, progress {info['task_progress']:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out-dir", type=Path, default=OUT)
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)

    env = gym.make(ORDER_ENV_ID, render_mode="rgb_array")
    fig, axes = plt.subplots(1, 4, figsize=(13, 2.8))
    for seed, ax in enumerate(axes):
        env.reset(seed=seed)
        ax.imshow(env.render())
        ax.set_title(f"{ORDER_ENV_ID}, seed {seed}", fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    path = args.out_dir / "excavation_order_initial.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")

    fig, axes = plt.subplots(1, 3, figsize=(10, 2.9))
    for ax, name in zip(axes, ("greedy (K=32)", "scripted", "rollout planner"), strict=True):
        frame, title = final_frame(name, seed=0)
        print(title)
        ax.imshow(frame)
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    path = args.out_dir / "excavation_order_episodes.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
