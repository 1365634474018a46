"""Where the whole training loop's time goes (issue 6): ``learn()`` under py-spy, summarized by SB3 stage.

The torch.profiler tables of ``train_speed.py --profile`` cover the gradient step only; this samples the
whole ``learn()`` loop (env step, ``predict``, replay buffer, gradient step, SB3 bookkeeping) from outside
the process and attributes every sample to the innermost stage on its stack:

    py-spy record -f raw -r 200 -o benchmarks/speed/results/loop_qtopt_maxmin_cat.txt -- \\
        python -m benchmarks.speed.loop_profile run --algo qtopt_maxmin_cat --steps 40
    python -m benchmarks.speed.loop_profile summarize benchmarks/speed/results/loop_*.txt   # or the gzipped .txt.gz

(``pip install py-spy``; the ``run`` part alone also works without it.)
"""

import argparse
import gzip
from collections import Counter
from pathlib import Path

# (stage, substring of a py-spy frame "Class.function (file:line)"); the innermost matching frame wins,
# and on one frame the first matching entry. Every autograd backward pass (also the ``autograd.grad``
# of CAT's perturbation gradients inside CAT.prepare) counts as "backward passes"
STAGES = [
    ("env step", "excavation_env/"),
    ("replay buffer sample", "ReplayBuffer.sample ("),
    ("replay buffer add", "ReplayBuffer.add ("),
    ("gradient step: TD target (CEM / target actor)", "._td_target ("),
    ("gradient step: CAT prepare (forward at s + xi u)", "CAT.prepare ("),
    ("gradient step: CAT loss forward", "CAT.loss ("),
    ("gradient step: backward passes (TD, CAT gradients, CAT loss)", "backward ("),
    ("gradient step: optimizer", ".step (torch/optim/"),
    ("gradient step: forward and other", ".train (stable_baselines3/"),
    ("gradient step: forward and other", ".train (sb3_qtopt/"),
    ("predict (acting)", "predict ("),
    ("collect_rollouts: other", "collect_rollouts ("),
]


def stage_of(stack: str) -> str:
    for frame in stack.split(";")[::-1]:  # innermost first
        for stage, pattern in STAGES:
            if pattern in frame:
                return stage
    return "other (setup, logging)"


def summarize(paths: list[str]) -> None:
    for path in paths:
        counts: Counter[str] = Counter()
        in_learn = 0
        text = gzip.decompress(Path(path).read_bytes()).decode() if path.endswith(".gz") else Path(path).read_text()
        for line in text.splitlines():
            stack, _, samples = line.rpartition(" ")
            if ".learn (" not in stack or "steps_learned (" in stack:
                continue
            in_learn += int(samples)
            counts[stage_of(stack)] += int(samples)
        print(f"== {path}: {in_learn} samples in learn()")
        for stage, count in counts.most_common():
            print(f"  {stage:62s} {100 * count / max(in_learn, 1):5.1f} %")


def run(algo: str, steps: int, learning_starts: int) -> None:
    from benchmarks.speed.protocol_speed import build
    from benchmarks.speed.train_speed import BATCH_256

    model = build(algo, learning_starts, seed=0, setup=BATCH_256)
    # Fill the buffer outside the measured call (the summary keeps learn() frames below this function only)
    steps_learned(model, learning_starts + 2)
    model.learn(steps, reset_num_timesteps=False)


def steps_learned(model, steps: int) -> None:
    model.learn(steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    run_parser = sub.add_parser("run")
    run_parser.add_argument("--algo", default="qtopt_maxmin_cat")
    run_parser.add_argument("--steps", type=int, default=40)
    run_parser.add_argument("--learning-starts", type=int, default=300)
    sum_parser = sub.add_parser("summarize")
    sum_parser.add_argument("paths", nargs="+")
    args = parser.parse_args()
    if args.command == "run":
        run(args.algo, args.steps, args.learning_starts)
    else:
        summarize(args.paths)


if __name__ == "__main__":
    main()
