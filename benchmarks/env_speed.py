"""Step time of Excavation-v0 (single process, single core).

Usage::

    python benchmarks/env_speed.py                      # 4000 timed steps per workload
    python benchmarks/env_speed.py --steps 20000 --out benchmarks/results/env_speed.json

Two workloads: uniformly random actions (short episodes, many scoops into empty ground) and the
scripted reference policy (full episodes, every scoop cuts and settles soil). Only ``env.step`` is timed;
resets and the policy's own computation are not. The env is built with ``gym.make`` (so the passive
checker and order-enforcing wrappers are included) and, for comparison, unwrapped.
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

import excavation_env
from excavation_env import geometry, soil
from excavation_env.bucket import scoop
from excavation_env.excavation import SETTLE_MARGIN
from excavation_env.policies import RandomPolicy, ScriptedPolicy


def breakdown(seed: int, repeats: int = 2000) -> dict[str, float]:
    """Median time (us) of the parts of one step, on the first scripted scoop of episode ``seed``."""
    env = excavation_env.ExcavationEnv()
    obs, _ = env.reset(seed=seed)
    phi, reach, sag = geometry.action_to_arc(ScriptedPolicy(env).predict(obs))
    cfg = env.config
    start = env.heights.copy()
    work = start.copy()
    x, y = geometry.cell_centres()

    def dig() -> None:
        work[...] = start
        scoop(
            work,
            x,
            y,
            phi,
            reach,
            sag,
            capacity=cfg.bucket_capacity,
            width=cfg.bucket_width,
            stroke_length=cfg.stroke_length,
            cut_depth=cfg.max_cut_depth,
        )

    dig()
    result = scoop(
        start.copy(),
        x,
        y,
        phi,
        reach,
        sag,
        capacity=cfg.bucket_capacity,
        width=cfg.bucket_width,
        stroke_length=cfg.stroke_length,
        cut_depth=cfg.max_cut_depth,
    )
    rows = (max(result.rows[0] - SETTLE_MARGIN, 0), min(result.rows[1] + SETTLE_MARGIN, geometry.N_ROWS))
    cols = (max(result.cols[0] - SETTLE_MARGIN, 0), min(result.cols[1] + SETTLE_MARGIN, geometry.N_COLS))
    cut = work.copy()
    limit = soil.max_step(cfg.angle_of_repose)

    def settle() -> None:
        work[...] = cut
        soil.settle(work, limit, cfg.settle_sweeps, rows, cols)

    def copy_only() -> None:
        work[...] = start

    def median_us(fn: object) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            fn()  # type: ignore[operator]
            times.append(time.perf_counter_ns() - t0)
        return float(np.median(times) / 1e3)

    base = median_us(copy_only)
    snapshot = env.get_state()
    drawing = excavation_env.ExcavationEnv(render_mode="rgb_array")
    drawing.reset(seed=seed)
    drawing.step(np.array([0.0, 0.5, 1.0], np.float32))
    return {
        "scoop_us": median_us(dig) - base,
        "settle_us": median_us(settle) - base,
        "observation_us": median_us(env._observation),
        "info_us": median_us(lambda: env._info(1.0, 0.6, 0.0)),
        "get_state_us": median_us(env.get_state),
        "set_state_us": median_us(lambda: env.set_state(snapshot)),
        "render_rgb_array_us": _render_us(drawing),
    }


def _render_us(env: excavation_env.ExcavationEnv, repeats: int = 50) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        env.render()
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times) / 1e3)


def time_steps(env: gym.Env, policy_name: str, n_steps: int, seed: int) -> dict[str, float]:
    policy = (ScriptedPolicy if policy_name == "scripted" else RandomPolicy)(env, seed=seed)
    step_ns = np.empty(n_steps, dtype=np.int64)
    reset_ns = []
    episode = 0
    t0 = time.perf_counter_ns()
    obs, _ = env.reset(seed=seed)
    reset_ns.append(time.perf_counter_ns() - t0)
    for i in range(n_steps):
        action = policy.predict(obs)
        t0 = time.perf_counter_ns()
        obs, _, terminated, truncated, _ = env.step(action)
        step_ns[i] = time.perf_counter_ns() - t0
        if terminated or truncated:
            episode += 1
            t0 = time.perf_counter_ns()
            obs, _ = env.reset(seed=seed + episode)
            reset_ns.append(time.perf_counter_ns() - t0)
    us = step_ns / 1e3
    return {
        "steps": int(n_steps),
        "episodes": int(episode),
        "median_us": float(np.median(us)),
        "p90_us": float(np.percentile(us, 90)),
        "mean_us": float(us.mean()),
        "steps_per_s": float(1e6 / us.mean()),
        "reset_median_ms": float(np.median(reset_ns) / 1e6),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=4000, help="timed steps per workload")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--image-size", type=int, nargs=2, default=(65, 84), metavar=("H", "W"))
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "env_speed.json")
    args = parser.parse_args()

    results = {}
    for wrapped in (True, False):
        for workload in ("random", "scripted"):
            env = gym.make(excavation_env.ENV_ID, image_size=tuple(args.image_size))
            stats = time_steps(env if wrapped else env.unwrapped, workload, args.steps, args.seed)
            key = f"{workload}_{'gym.make' if wrapped else 'unwrapped'}"
            results[key] = stats
            print(
                f"{key:22s} median {stats['median_us']:7.1f} us  p90 {stats['p90_us']:7.1f} us  "
                f"mean {stats['mean_us']:7.1f} us  {stats['steps_per_s']:7.0f} steps/s  "
                f"reset median {stats['reset_median_ms']:.1f} ms  ({stats['episodes']} episodes)"
            )
    parts = breakdown(args.seed)
    print("parts of a step (median):", ", ".join(f"{k[:-3]} {v:.0f} us" for k, v in parts.items()))
    report = {
        "benchmark": "env_speed",
        "image_size": list(args.image_size),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "gymnasium": gym.__version__,
            "load_average_1min": os.getloadavg()[0],
        },
        "results": results,
        "step_parts_us": parts,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
