"""Step time of Excavation-v0 (single process, single core).

Usage::

    python -m benchmarks.speed.env_speed                      # 4000 timed steps per workload
    python -m benchmarks.speed.env_speed --steps 20000 --out benchmarks/speed/results/env_speed.json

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
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import excavation_env
from excavation_env import soil
from excavation_env.policies import RandomPolicy, ScriptedPolicy


def breakdown(seed: int, image_size: tuple[int, int] = (65, 84), repeats: int = 2000) -> dict[str, float]:
    """Median time (us) of the parts of one step, on the first scripted scoop of episode ``seed``."""
    env = excavation_env.ExcavationEnv(image_size=image_size)
    obs, _ = env.reset(seed=seed)
    action = ScriptedPolicy(env).predict(obs)[0]
    start = env.heights.copy()
    work = start.copy()
    # the env's own scoop and settling window (the private helpers step() uses)
    result = env._dig(work, action)
    rows, cols = env._settle_window(result)
    cut = work.copy()
    limit = soil.max_step(env.soil_parameters["angle_of_repose"])

    def dig() -> None:
        work[...] = start
        env._dig(work, action)

    def settle() -> None:
        work[...] = cut
        soil.settle(work, limit, env.config.settle_sweeps, rows, cols)

    def copy_only() -> None:
        work[...] = start

    base = median_us(copy_only, repeats)
    snapshot = env.get_state()
    drawing = excavation_env.ExcavationEnv(render_mode="rgb_array", image_size=image_size)
    drawing.reset(seed=seed)
    drawing.step(np.array([0.0, 0.5, 1.0], np.float32))
    return {
        "scoop_us": median_us(dig, repeats) - base,
        "settle_us": median_us(settle, repeats) - base,
        "observation_us": median_us(env._observation, repeats),
        "info_us": median_us(lambda: env._info(1.0, 0.6, 0.0), repeats),
        "get_state_us": median_us(env.get_state, repeats),
        "set_state_us": median_us(lambda: env.set_state(snapshot), repeats),
        "render_rgb_array_us": median_us(drawing.render, 50),
    }


def median_us(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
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
        action = policy.predict(obs)[0]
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
    parts = breakdown(args.seed, tuple(args.image_size))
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
