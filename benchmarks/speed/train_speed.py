"""Training speed of QtOpt against SB3's TD3 and SAC with the same critic at batch 256 (issue 6).

The configurations of ``protocol_speed.py`` (:data:`protocol_speed.CONFIGS`, built and timed by its
``build`` and ``time_interleaved``) at Excavation-v0's default 65x84 images, batch 256 and torch's default
number of threads. Measures, in one process and interleaving the algorithms so that machine drift cancels:

- steps/s after learning starts (one env step + one gradient step) and GFLOP per step;
- latency of ``QtOpt.predict`` on one observation (CEM, deterministic): median, 90th percentile and
  minimum over calls made after every repeat;
- median Excavation-v0 env step time;
- replay buffer memory for 250k transitions, from the buffer arrays' ``nbytes``.

    python -m benchmarks.speed.train_speed --repeats 5 --steps 10 --output benchmarks/speed/results/train_speed.json

``--profile N`` prints torch.profiler tables of ``N`` gradient steps per algorithm instead.
"""

import argparse
import functools
import json
import os
import platform
import statistics
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from benchmarks.speed.protocol_speed import PROTOCOL, Setup, build, flops_per_step, make_env, summary, time_interleaved

#: Excavation-v0's default images (1x65x84), batch 256
BATCH_256 = Setup(env_kwargs={}, policy_kwargs=PROTOCOL.policy_kwargs, common={**PROTOCOL.common, "batch_size": 256})


def buffer_bytes(observation_space: spaces.Space, action_space: spaces.Space, optimize: bool, n: int = 250_000) -> int:
    # The arrays are allocated lazily (np.zeros): nbytes is what they take once filled
    buf = ReplayBuffer(
        n,
        observation_space,
        action_space,
        device="cpu",
        optimize_memory_usage=optimize,
        handle_timeout_termination=not optimize,
    )
    arrays = [buf.observations, buf.actions, buf.rewards, buf.dones, buf.timeouts]
    if not optimize:
        arrays.append(buf.next_observations)
    return int(sum(a.nbytes for a in arrays))


def profile(models: dict[str, Any], steps: int, output: str) -> None:
    """Where the time of one gradient step goes: torch.profiler tables, by op and by code region."""
    from torch.profiler import ProfilerActivity, record_function
    from torch.profiler import profile as torch_profile

    out: dict[str, Any] = {}
    for name, model in models.items():
        model.train(1, model.batch_size)  # warm-up
        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(steps):
                with record_function(f"{name}.train"):
                    model.train(1, model.batch_size)
        table = prof.key_averages().table(sort_by="cpu_time_total", row_limit=25)
        print(f"===== {name}\n{table}", flush=True)
        out[name] = table
    with open(output.replace(".json", "_profile.txt"), "w") as f:
        for name, table in out.items():
            f.write(f"===== {name}\n{table}\n")


def env_step_ms_median(env: gym.Env, steps: int = 300) -> float:
    env.reset(seed=0)
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        times.append(time.perf_counter() - start)
        if terminated or truncated:
            env.reset()
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=30, help="timed steps per repeat and algorithm")
    parser.add_argument("--learning-starts", type=int, default=300)
    parser.add_argument("--algos", nargs="+", default=["qtopt_maxmin_cat", "qtopt_plain", "td3", "sac"])
    parser.add_argument("--predict-calls", type=int, default=100, help="timed predict calls after every repeat")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--output", default="benchmarks/speed/results/train_speed.json")
    parser.add_argument("--profile", type=int, default=0, help="profile this many train() steps per algorithm and exit")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)

    env = make_env(BATCH_256)
    results: dict[str, Any] = {
        "env": "Excavation-v0",
        "machine": {
            "python": platform.python_version(),
            "torch": th.__version__,
            "threads": th.get_num_threads(),
            "cpu": platform.processor() or platform.machine(),
        },
        "setup": {"policy_kwargs": BATCH_256.policy_kwargs, "common": BATCH_256.common},
        "args": vars(args),
        "env_step_ms_median": env_step_ms_median(env),
    }
    # Models: fill the buffer past learning_starts once (uniform random actions), then time interleaved
    models = {}
    for name in args.algos:
        model = build(name, args.learning_starts, setup=BATCH_256)
        model.learn(args.learning_starts + 2)
        models[name] = model
    if args.profile:
        profile(models, args.profile, args.output)
        return
    results["gflop_per_step"] = {name: flops_per_step(model) / 1e9 for name, model in models.items()}
    print("GFLOP per step:", json.dumps(results["gflop_per_step"]), flush=True)

    # The predict latency on one observation of the first QtOpt model, after every repeat, so that it
    # sees the same machine state as the training steps
    qtopt = next((models[n] for n in args.algos if n.startswith("qtopt")), None)
    obs = env.observation_space.sample()
    latencies: list[float] = []

    def measure_predict(rep: int, cpu: dict[str, list[float]]) -> None:
        print(f"repeat {rep}: " + ", ".join(f"{n} {args.steps / cpu[n][-1]:.2f}/s (CPU)" for n in cpu), flush=True)
        if qtopt is None:
            return
        for _ in range(10):  # warm-up
            qtopt.predict(obs, deterministic=True)
        for _ in range(args.predict_calls):
            start = time.perf_counter()
            qtopt.predict(obs, deterministic=True)
            latencies.append(time.perf_counter() - start)

    tasks = {name: functools.partial(model.learn, args.steps, reset_num_timesteps=False) for name, model in models.items()}
    times = time_interleaved(tasks, args.repeats, after_repeat=measure_predict)
    results["steps_per_s"] = {name: summary([args.steps / t for t in times["wall_s"][name]]) for name in args.algos}
    results["cpu_ms_per_step"] = {name: summary([1e3 * t / args.steps for t in times["cpu_s"][name]]) for name in args.algos}
    med = {name: stats["median"] for name, stats in results["steps_per_s"].items()}
    results["ratios"] = {
        f"{n}/{base}": med[n] / med[base] for base in ("td3", "sac") if base in med for n in med if n.startswith("qtopt")
    }
    if latencies:
        results["predict_ms_median"] = 1e3 * statistics.median(latencies)
        results["predict_ms_p90"] = 1e3 * float(np.percentile(latencies, 90))
        results["predict_ms_min"] = 1e3 * min(latencies)
    for optimize in (False, True):
        key = "replay_buffer_250k_GB" + ("_optimize_memory_usage" if optimize else "")
        results[key] = buffer_bytes(env.observation_space, env.action_space, optimize=optimize) / 1e9
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    brief = {k: v for k, v in results.items() if k not in ("args", "steps_per_s", "cpu_ms_per_step")}
    brief["steps_per_s_median"] = med
    print(json.dumps(brief, indent=2))


if __name__ == "__main__":
    main()
