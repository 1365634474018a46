"""Why :func:`sb3_qtopt.experiments.comparison.simulate_rule` hand-rolls rliable's P(X > Y) interval: the time
of one interval through rliable (``stats.probability_of_improvement``) and of one simulated dataset by hand.

Usage::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.rule_simulation_speed [--reps 2000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sb3_qtopt.experiments import comparison, stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reps", type=int, default=2000, help="resamples per interval (the simulation: 2000)")
    parser.add_argument("--repeats", type=int, default=5, help="rliable intervals timed")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    x, y = rng.normal(1.0, 1.0, (5, 1)), rng.normal(0.0, 1.0, (5, 1))
    stats.probability_of_improvement(x, y, reps=args.reps)  # imports and warm-up
    start = time.perf_counter()
    for _ in range(args.repeats):
        stats.probability_of_improvement(x, y, reps=args.reps)
    rliable_s = (time.perf_counter() - start) / args.repeats
    n_datasets = 50
    start = time.perf_counter()
    comparison.simulate_rule(n_datasets=n_datasets, reps=args.reps)
    hand_s = (time.perf_counter() - start) / n_datasets  # per dataset: 2 cases x 2 interval sizes
    print(f"rliable: {rliable_s * 1e3:.0f} ms per interval ({args.reps} resamples, 5 vs 5 runs)")
    print(f"hand-rolled: {hand_s * 1e3:.1f} ms per simulated dataset (4 intervals from 2 resample sets)")
    print(f"simulate_rule's 1000 datasets: {1000 * hand_s:.1f} s by hand, {4000 * rliable_s / 60:.0f} min through rliable")


if __name__ == "__main__":
    main()
