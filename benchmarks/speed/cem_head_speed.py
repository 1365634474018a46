"""Cost of one CEM search (the TD target's argmax) for a batch of states, by evaluation strategy (issue 6).

Interleaved in one process (``protocol_speed.time_interleaved``), median over repeats of the wall and
the CPU time, for the Excavation-v0 critic (NatureCNN + [256, 256], two critics, batch 256, N=64, M=5,
2 iterations):

- ``cnn_per_candidate``: ``ContinuousCritic.forward`` on every (state, candidate) pair, i.e. the CNN
  runs batch x N times per iteration (what a naive implementation does); measured for one iteration on
  8 states and scaled linearly to the full batch and 2 iterations;
- ``features_once``: CNN once per state, then the full q-networks on ``cat([features, a])`` per candidate;
- ``split_head``: features once and the first layer split (``SplitQHead``, the default; exact), the
  states evaluated in cache-sized chunks (``SplitQHead.CHUNK_ELEMENTS``);
- ``split_head_whole_batch``: the same with all states at once (the implementation before chunking);
- ``split_head_bf16``: the same in bfloat16 (opt-in ``cem=dict(dtype="bfloat16")``; changes numerics).

    python -m benchmarks.speed.cem_head_speed --repeats 5 --output benchmarks/speed/results/cem_head_speed.json
"""

import argparse
import json
import os
import statistics
from collections.abc import Callable

import numpy as np
import torch as th
from gymnasium import spaces

from benchmarks.speed.protocol_speed import time_interleaved
from sb3_qtopt.common.cem import cem_maximize
from sb3_qtopt.qtopt.policies import CnnPolicy, SplitQHead, critic_features

SMALL_BATCH = 8


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--output", default="benchmarks/speed/results/cem_head_speed.json")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    obs_space = spaces.Box(0, 255, (1, 65, 84), np.uint8)
    policies = {
        dtype: CnnPolicy(
            obs_space, spaces.Box(-1, 1, (3,), np.float32), lambda _: 3e-4, net_arch=[256, 256], cem=dict(dtype=dtype)
        )
        for dtype in ("float32", "bfloat16")
    }
    policies["bfloat16"].load_state_dict(policies["float32"].state_dict())
    policy = policies["float32"]
    critic = policy.critic_target
    obs = th.as_tensor(np.stack([obs_space.sample() for _ in range(args.batch)]))
    low, high = -th.ones(3), th.ones(3)

    small = obs[:SMALL_BATCH]

    def cnn_per_candidate() -> None:
        def score(c: th.Tensor) -> th.Tensor:
            n = c.shape[1]
            q = critic(small.repeat_interleave(n, 0), c.reshape(-1, 3))
            return th.minimum(q[0], q[1]).view(SMALL_BATCH, n)

        # One iteration on SMALL_BATCH states only (memory: batch x N images), scaled up in the results
        cem_maximize(score, low, high, SMALL_BATCH, n_iterations=1)

    def features_once() -> None:
        feats = critic_features(critic, obs.float() / 255.0)

        def score(c: th.Tensor) -> th.Tensor:
            n = c.shape[1]
            x = th.cat([feats.repeat_interleave(n, 0), c.reshape(-1, 3)], dim=1)
            q0, q1 = (q_net(x) for q_net in critic.q_networks)
            return th.minimum(q0, q1).view(args.batch, n)

        cem_maximize(score, low, high, args.batch)

    def split(dtype: str, chunk_elements: int = SplitQHead.CHUNK_ELEMENTS) -> Callable[[], None]:
        def run() -> None:
            default = SplitQHead.CHUNK_ELEMENTS
            SplitQHead.CHUNK_ELEMENTS = chunk_elements
            try:
                feats = critic_features(policies[dtype].critic_target, obs.float() / 255.0)
                policies[dtype].cem_select(policies[dtype].critic_target, feats)
            finally:
                SplitQHead.CHUNK_ELEMENTS = default

        return run

    cases: dict[str, Callable[[], None]] = {
        "cnn_per_candidate_small": cnn_per_candidate,
        "features_once": features_once,
        "split_head": split("float32"),
        "split_head_whole_batch": split("float32", chunk_elements=1 << 62),
        "split_head_bf16": split("bfloat16"),
    }
    with th.no_grad():
        for fn in cases.values():
            fn()  # warm-up

        def report(rep: int, cpu: dict[str, list[float]]) -> None:
            print(f"repeat {rep}: " + ", ".join(f"{n} {cpu[n][-1]:.3f}s" for n in cases), flush=True)

        times = time_interleaved(cases, args.repeats, after_repeat=report)
    results = {
        "batch": args.batch,
        "threads": th.get_num_threads(),
        "seconds_median": {n: statistics.median(v) for n, v in times["wall_s"].items()},
        "cpu_seconds_median": {n: statistics.median(v) for n, v in times["cpu_s"].items()},
        "seconds_all": times["wall_s"],
    }
    # Linear in the number of images: scale to the full batch and 2 iterations
    for key in ("seconds_median", "cpu_seconds_median"):
        results[key]["cnn_per_candidate_estimate"] = 2 * args.batch / SMALL_BATCH * results[key].pop("cnn_per_candidate_small")
    os.makedirs(os.path.dirname(args.output) or ".", exist_ok=True)
    with open(args.output, "w") as f:
        json.dump(results, f, indent=2)
    print(json.dumps(results["seconds_median"], indent=2))


if __name__ == "__main__":
    main()
