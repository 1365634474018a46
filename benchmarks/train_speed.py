"""Training speed of QtOpt against SB3's TD3 and SAC with the same critic (issue 6).

Measures, in one process and interleaving the algorithms so that machine drift cancels:

- steps/s after learning starts (one env step + one gradient step, train_freq=1, gradient_steps=1) of
  QtOpt + maxmin + CAT, plain QtOpt (single selection, no regularizer), TD3 and SAC, all with the same
  ``policy_kwargs`` (CnnPolicy: NatureCNN features + critic net_arch [256, 256], batch 256);
- latency of ``QtOpt.predict`` on one observation (CEM, deterministic): median, 90th percentile and
  minimum over calls made after every repeat;
- median Excavation-v0 env step time;
- replay buffer memory for 250k transitions, from the buffer arrays' ``nbytes``.

    python benchmarks/train_speed.py --repeats 5 --steps 10 --output benchmarks/results/train_speed_quiet.json

Uses Excavation-v0 if ``excavation_env`` is importable, else a 1x65x84 uint8 stand-in env.
"""

import argparse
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
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_qtopt import QtOpt

# Copied per model: SB3 adds "use_sde" to the policy_kwargs dict it is given
POLICY_KWARGS: dict[str, Any] = dict(net_arch=[256, 256])
COMMON: dict[str, Any] = dict(batch_size=256, learning_rate=3e-4, gamma=0.99, tau=0.005, train_freq=1, gradient_steps=1)
CAT_KWARGS: dict[str, Any] = dict(epsilon=1.0, xi=1e-6, adversary="max_q", virtual_target="conservative")


class FakeDepthEnv(gym.Env):
    """Stand-in with Excavation-v0's spaces (1x65x84 uint8 depth image, 3-D action) and negligible step cost."""

    observation_space = spaces.Box(0, 255, (1, 65, 84), np.uint8)
    action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def make_env() -> tuple[gym.Env, str]:
    try:
        import excavation_env  # noqa: F401

        return gym.make("Excavation-v0"), "Excavation-v0"
    except Exception:  # the env package may not exist yet
        return FakeDepthEnv(), "FakeDepthEnv(1x65x84 uint8)"


CAT_MAXMIN: dict[str, Any] = dict(action_selection="maxmin", critic_regularizer="cat", critic_regularizer_kwargs=CAT_KWARGS)
PLAIN: dict[str, Any] = dict(action_selection="single", critic_regularizer=None)
#: The QtOpt variants by name: their QtOpt arguments on top of COMMON and POLICY_KWARGS
QTOPT_VARIANTS: dict[str, dict[str, Any]] = {
    "qtopt_maxmin_cat": CAT_MAXMIN,
    # without the optional log_q_change diagnostic forward
    "qtopt_maxmin_cat_nolog": {**CAT_MAXMIN, "critic_regularizer_kwargs": {**CAT_KWARGS, "log_q_change": False}},
    "qtopt_plain": PLAIN,
    "qtopt_plain_bf16": {**PLAIN, "cem_dtype": "bfloat16"},
    "qtopt_maxmin_cat_bf16": {**CAT_MAXMIN, "cem_dtype": "bfloat16"},
}


def build(name: str, env: gym.Env, learning_starts: int, **extra: Any):
    kwargs: dict[str, Any] = dict(COMMON, buffer_size=learning_starts + 10_000, learning_starts=learning_starts, **extra)
    algos: dict[str, Any] = {"td3": TD3, "sac": SAC}
    if name in QTOPT_VARIANTS:
        return QtOpt("CnnPolicy", env, policy_kwargs=dict(POLICY_KWARGS), **QTOPT_VARIANTS[name], **kwargs)
    if name in algos:
        return algos[name]("CnnPolicy", env, policy_kwargs=dict(POLICY_KWARGS), **kwargs)
    raise ValueError(f"unknown algorithm {name!r}: one of {[*QTOPT_VARIANTS, *algos]}")


def steps_per_second(model: Any, steps: int) -> float:
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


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


def profile(models: dict[str, Any], args: argparse.Namespace) -> None:
    """Where the time of one gradient step goes: torch.profiler tables, by op and by code region."""
    from torch.profiler import ProfilerActivity, record_function
    from torch.profiler import profile as torch_profile

    out: dict[str, Any] = {}
    for name, model in models.items():
        model.train(1, model.batch_size)  # warm-up
        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(args.profile):
                with record_function(f"{name}.train"):
                    model.train(1, model.batch_size)
        table = prof.key_averages().table(sort_by="cpu_time_total", row_limit=25)
        print(f"===== {name}\n{table}", flush=True)
        out[name] = table
    with open(args.output.replace(".json", "_profile.txt"), "w") as f:
        for name, table in out.items():
            f.write(f"===== {name}\n{table}\n")


def count_flops(models: dict[str, Any]) -> dict[str, float]:
    """GFLOP of matrix products and convolutions (forward + backward) in one gradient step, by torch's FlopCounterMode."""
    from torch.utils.flop_counter import FlopCounterMode

    flops = {}
    for name, model in models.items():
        # TD3 updates its actor every policy_delay=2 steps: average over two steps
        steps = 2 if name.startswith("td3") else 1
        counter = FlopCounterMode(display=False)
        with counter:
            model.train(steps, model.batch_size)
        flops[name] = counter.get_total_flops() / steps / 1e9
    return flops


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


def time_interleaved(models: dict[str, Any], args: argparse.Namespace, obs: Any) -> tuple[dict[str, list[float]], list[float]]:
    """
    steps/s of every model per repeat (order alternating), and predict latencies in seconds.

    The predict latency on one observation (CEM, deterministic) of the first QtOpt model is measured after
    every repeat, so that it sees the same machine state as the training steps.
    """
    names = list(models)
    qt = next((models[n] for n in names if n.startswith("qtopt")), None)
    rates: dict[str, list[float]] = {name: [] for name in names}
    latencies: list[float] = []

    def measure_predict() -> None:
        if qt is None:
            return
        for _ in range(10):  # warm-up
            qt.predict(obs, deterministic=True)
        for _ in range(args.predict_calls):
            start = time.perf_counter()
            qt.predict(obs, deterministic=True)
            latencies.append(time.perf_counter() - start)

    for rep in range(args.repeats):
        for name in names if rep % 2 == 0 else reversed(names):
            rates[name].append(steps_per_second(models[name], args.steps))
        measure_predict()
        print(f"repeat {rep}: " + ", ".join(f"{n} {rates[n][-1]:.2f}" for n in names), flush=True)
    if not args.repeats:  # FLOP counts / latency / memory only
        measure_predict()
        rates = {}
    return rates, latencies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=30, help="timed steps per repeat and algorithm")
    parser.add_argument("--learning-starts", type=int, default=300)
    parser.add_argument("--algos", nargs="+", default=["qtopt_maxmin_cat", "qtopt_plain", "td3", "sac"])
    parser.add_argument("--predict-calls", type=int, default=100, help="timed predict calls after every repeat")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--output", default="benchmarks/results/train_speed.json")
    parser.add_argument("--profile", type=int, default=0, help="profile this many train() steps per algorithm and exit")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)

    env, env_name = make_env()
    results: dict[str, Any] = {
        "env": env_name,
        "machine": {
            "python": platform.python_version(),
            "torch": th.__version__,
            "threads": th.get_num_threads(),
            "cpu": platform.processor() or platform.machine(),
            "device": args.device,
        },
        "policy_kwargs": POLICY_KWARGS,
        "common": COMMON,
        "cat_kwargs": CAT_KWARGS,
        "args": vars(args),
    }

    results["env_step_ms_median"] = env_step_ms_median(env)

    # Models: fill the buffer past learning_starts once (uniform random actions), then time interleaved
    models = {}
    for name in args.algos:
        model = build(name, make_env()[0], args.learning_starts, seed=0, device=args.device)
        model.learn(args.learning_starts + 2)
        models[name] = model
    if args.profile:
        profile(models, args)
        return
    results["gflop_per_step"] = count_flops(models)
    print("GFLOP per gradient step:", json.dumps(results["gflop_per_step"]), flush=True)
    rates, latencies = time_interleaved(models, args, env.observation_space.sample())
    results["steps_per_s"] = {
        name: {
            "median": statistics.median(v),
            "min": min(v),
            "max": max(v),
            "all": v,
        }
        for name, v in rates.items()
    }
    med = {name: stats["median"] for name, stats in results["steps_per_s"].items()}
    ratios = {}
    if "td3" in med:
        ratios.update({f"{n}/td3": med[n] / med["td3"] for n in med if n.startswith("qtopt")})
    if "sac" in med:
        ratios.update({f"{n}/sac": med[n] / med["sac"] for n in med if n.startswith("qtopt")})
    results["ratios"] = ratios

    if latencies:
        results["predict_ms_median"] = 1e3 * statistics.median(latencies)
        results["predict_ms_p90"] = 1e3 * float(np.percentile(latencies, 90))
        results["predict_ms_min"] = 1e3 * min(latencies)

    results["replay_buffer_250k_GB"] = buffer_bytes(env.observation_space, env.action_space, optimize=False) / 1e9
    results["replay_buffer_250k_GB_optimize_memory_usage"] = (
        buffer_bytes(env.observation_space, env.action_space, optimize=True) / 1e9
    )
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    summary = {k: v for k, v in results.items() if k not in ("args", "steps_per_s")}
    summary["steps_per_s_median"] = med
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
