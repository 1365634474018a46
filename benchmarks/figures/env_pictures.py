"""Pictures of Excavation-v0 for docs/environment.md (needs matplotlib).

Usage::

    python -m benchmarks.figures.env_pictures                 # writes docs/_static/excavation_*.png
    python -m benchmarks.figures.env_pictures --no-q-map      # skip the (slower, ~1 min) action-value map

Figures:

- ``excavation_initial.png``: ``render()`` frames and the observed depth images of the initial landscapes
  of seeds 0-3 (cf. Fig. 2 of the paper).
- ``excavation_scripted.png``: the scripted policy on seed 0 (cf. Fig. 4).
- ``excavation_greedy.png``: the greedy policy on the first seed >= 0 where it fails (progress < 0.9)
  (cf. Fig. 3b).
- ``excavation_random.png``: the random policy on seed 0.
- ``excavation_qmap.png``: for the state after 2 scripted scoops of seed 0, the value of each first
  action (bucket fill now + return of the scripted policy afterwards), maximised over the penetration
  depth a3, on a grid over swing a1 and reach a2 (cf. Fig. 13).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import excavation_env
from excavation_env.policies import make_policy

OUT = Path(__file__).resolve().parents[2] / "docs" / "_static"


def episode_frames(policy_name: str, seed: int, n_frames: int = 6) -> tuple[list[np.ndarray], list[str], dict]:
    env = gym.make(excavation_env.ENV_ID, render_mode="rgb_array")
    policy = make_policy(policy_name, env, seed=seed)
    obs, info = env.reset(seed=seed)
    frames: list[np.ndarray] = [np.asarray(env.render())]
    titles = ["start"]
    total, t, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy.predict(obs)[0])
        total += float(reward)
        t += 1
        done = terminated or truncated
        frames.append(np.asarray(env.render()))
        titles.append(f"step {t}: fill {reward:.2f}, progress {info['task_progress']:.2f}")
    keep = np.unique(np.linspace(0, len(frames) - 1, n_frames).round().astype(int))
    summary = {"steps": t, "return": total, "progress": info["task_progress"], "terminated": terminated}
    return [frames[i] for i in keep], [titles[i] for i in keep], summary


def save_strip(frames: list[np.ndarray], titles: list[str], suptitle: str, path: Path) -> None:
    fig, axes = plt.subplots(1, len(frames), figsize=(3.2 * len(frames), 2.7))
    for ax, frame, title in zip(np.atleast_1d(axes), frames, titles, strict=True):
        ax.imshow(frame)
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


def initial_landscapes(path: Path) -> None:
    env = gym.make(excavation_env.ENV_ID, render_mode="rgb_array")
    fig, axes = plt.subplots(2, 4, figsize=(13, 5.2))
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        axes[0, seed].imshow(env.render())
        axes[0, seed].set_title(f"seed {seed}: render('rgb_array')", fontsize=8)
        axes[1, seed].imshow(obs[0], cmap="gray", vmin=0, vmax=255)
        axes[1, seed].set_title(f"seed {seed}: observation {obs.shape}, max pixel {obs.max()}", fontsize=8)
        for ax in axes[:, seed]:
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


def q_map(path: Path, seed: int = 0, n_grid: int = 13, depths: tuple[float, ...] = (0.0, 1.0)) -> None:
    env = excavation_env.ExcavationEnv(render_mode="rgb_array")
    scripted = make_policy("scripted", env)
    obs, _ = env.reset(seed=seed)
    for _ in range(2):
        obs, *_ = env.step(scripted.predict(obs)[0])
    state_frame = env.render()
    start = env.get_state()
    grid = np.linspace(-1, 1, n_grid)
    values = np.full((n_grid, n_grid), -np.inf)
    for i, a1 in enumerate(grid):
        for j, a2 in enumerate(grid):
            for a3 in depths:
                env.set_state(start)
                obs, reward, terminated, truncated, _ = env.step(np.array([a1, a2, a3], np.float32))
                total = float(reward)
                while not (terminated or truncated):
                    obs, reward, terminated, truncated, _ = env.step(scripted.predict(obs)[0])
                    total += float(reward)
                values[i, j] = max(values[i, j], total)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), gridspec_kw={"width_ratios": [1.4, 1]})
    axes[0].imshow(state_frame)
    axes[0].set_title(f"seed {seed} after 2 scripted scoops", fontsize=9)
    axes[0].axis("off")
    image = axes[1].imshow(values, origin="lower", extent=(-1, 1, -1, 1), cmap="viridis", aspect="auto")
    axes[1].set_xlabel("a2 (start reach: -1 = 4 m, +1 = 8 m)")
    axes[1].set_ylabel("a1 (swing: -1 = 30 deg left)")
    axes[1].set_title("max over a3 of fill + scripted return after", fontsize=9)
    fig.colorbar(image, ax=axes[1], label="return (buckets)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}; value range {values.min():.2f} .. {values.max():.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out-dir", type=Path, default=OUT)
    parser.add_argument("--no-q-map", action="store_true")
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)

    initial_landscapes(args.out_dir / "excavation_initial.png")
    frames, titles, s = episode_frames("scripted", seed=0)
    save_strip(
        frames,
        titles,
        f"scripted policy, seed 0: {s['steps']} steps, return {s['return']:.1f}, progress {s['progress']:.2f}",
        args.out_dir / "excavation_scripted.png",
    )
    for seed in range(100):
        frames, titles, s = episode_frames("greedy", seed=seed)
        if s["progress"] < 0.9:
            break
    save_strip(
        frames,
        titles,
        f"greedy policy, seed {seed} (first failing seed): {s['steps']} steps, return {s['return']:.1f}, "
        f"progress {s['progress']:.2f}",
        args.out_dir / "excavation_greedy.png",
    )
    frames, titles, s = episode_frames("random", seed=0, n_frames=3)
    save_strip(
        frames,
        titles,
        f"random policy, seed 0: {s['steps']} steps, return {s['return']:.2f}, progress {s['progress']:.2f}",
        args.out_dir / "excavation_random.png",
    )
    if not args.no_q_map:
        q_map(args.out_dir / "excavation_qmap.png")


if __name__ == "__main__":
    main()
