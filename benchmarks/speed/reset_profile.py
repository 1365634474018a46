"""Do resets matter? Where a reset of Excavation-v0 spends its time, and its share of env time (#12 item 5).

    python -m benchmarks.speed.reset_profile

Times ``reset(seed=...)`` and its parts (drawing the field, settling it until stable, the retention
layer and its settling) over ``--resets`` seeds, and the share of resets in the env time of episodes
of uniformly random actions (the policy of early training, whose episodes last about 2 steps) and of
the scripted policy. Writes ``benchmarks/speed/results/reset_profile.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from excavation_env import ExcavationEnv, soil
from excavation_env.policies import ScriptedPolicy

RESULTS = Path(__file__).resolve().parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--resets", type=int, default=200)
    parser.add_argument("--seed-start", type=int, default=400_000)
    args = parser.parse_args()

    env = ExcavationEnv()
    settle_ns: list[int] = []
    real_settle = soil.settle_until_stable

    def timed_settle(*a: object, **k: object) -> int:
        t0 = time.perf_counter_ns()
        out = real_settle(*a, **k)  # type: ignore[arg-type]
        settle_ns.append(time.perf_counter_ns() - t0)
        return out

    soil.settle_until_stable = timed_settle  # type: ignore[assignment]
    reset_ns, settle_share = [], []
    try:
        for k in range(args.resets):
            settle_ns.clear()
            t0 = time.perf_counter_ns()
            env.reset(seed=args.seed_start + k)
            total = time.perf_counter_ns() - t0
            reset_ns.append(total)
            settle_share.append(sum(settle_ns) / total)
    finally:
        soil.settle_until_stable = real_settle  # type: ignore[assignment]

    shares: dict[str, dict[str, float]] = {}
    rng = np.random.default_rng(0)
    for name in ("random", "scripted"):
        policy = ScriptedPolicy(env)
        t_reset = t_step = 0
        steps = 0
        for k in range(50):
            t0 = time.perf_counter_ns()
            obs, _ = env.reset(seed=args.seed_start + k)
            t_reset += time.perf_counter_ns() - t0
            done = False
            while not done:
                if name == "random":
                    action = rng.uniform(-1, 1, 3).astype(np.float32)
                else:
                    out = policy.predict(obs)
                    action = out[0] if isinstance(out, tuple) else out
                t0 = time.perf_counter_ns()
                obs, _, terminated, truncated, _ = env.step(action)
                t_step += time.perf_counter_ns() - t0
                steps += 1
                done = terminated or truncated
        shares[name] = {"reset_share_of_env_time": t_reset / (t_reset + t_step), "mean_length": steps / 50}
    result: dict[str, Any] = {
        "load_avg_1min": os.getloadavg()[0],
        "reset_median_ms": float(np.median(reset_ns) / 1e6),
        "settle_until_stable_share_of_reset": float(np.median(settle_share)),
        "episodes": shares,
    }
    print(
        f"reset: {result['reset_median_ms']:.1f} ms median, of which settling until stable "
        f"{result['settle_until_stable_share_of_reset']:.0%}"
    )
    for name, row in shares.items():
        share = row["reset_share_of_env_time"]
        print(f"{name:8s} episodes ({row['mean_length']:.1f} steps): resets are {share:.0%} of the env time")
    print(f"load average {result['load_avg_1min']:.1f}")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "reset_profile.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
