"""Training speed of each sweep method under a protocol, through the real RL Zoo command (sizes the CPU protocol).

    python -m benchmarks.speed.sweep_speed --protocol cpu --methods table1 --steps 1600 \\
        --output benchmarks/speed/results/sweep_speed_cpu.json

Each method trains ``--steps`` steps (one at a time, sequentially: one heavy process) with the protocol's
hyperparameters and env kwargs; ``TaskEvalCallback`` evaluates at ``learning_starts`` and at the end, so
``(steps - learning_starts) / (training wall time between the two evaluations)`` is the speed of the
learning phase, and the evaluation's own duration is reported separately.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import subprocess
import sys
import tempfile
import time

from sb3_qtopt.experiments.protocols import expand_methods, get_protocol
from sb3_qtopt.experiments.sweep import zoo_command
from sb3_qtopt.experiments.trial import RunLayout, spec_from_protocol


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--protocol", default="cpu")
    parser.add_argument("--methods", nargs="+", default=["table1"])
    parser.add_argument("--steps", type=int, default=1600)
    parser.add_argument("--env-kwargs", default=None, help="Python dict literal replacing the protocol's env kwargs")
    parser.add_argument("--hyperparams", default=None, help="Python dict literal merged into the protocol's")
    parser.add_argument("--output", default=None)
    args = parser.parse_args()

    protocol = get_protocol(args.protocol)
    if args.env_kwargs is not None:
        protocol["env_kwargs"] = eval(args.env_kwargs)
    if args.hyperparams is not None:
        protocol["hyperparams"].update(eval(args.hyperparams))
    learning_starts = int(protocol["hyperparams"].get("learning_starts", 1000))
    protocol["n_timesteps"] = args.steps
    protocol["eval_freq"] = learning_starts
    results = {}
    for method in expand_methods(args.methods):
        spec = spec_from_protocol(method, 0, args.protocol, protocol=protocol)
        with tempfile.TemporaryDirectory() as run_dir:
            env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
            start = time.time()
            command = zoo_command(spec, RunLayout(run_dir, "spec"), run_dir)
            subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
            total = time.time() - start
            with open(glob.glob(os.path.join(run_dir, "**", "task_eval.csv"), recursive=True)[0]) as file:
                rows = list(csv.DictReader(file))
        first, last = rows[0], rows[-1]
        eval_time = float(last["eval_time_total_s"]) - float(first["eval_time_total_s"])
        train_time = float(last["wall_time_s"]) - float(first["wall_time_s"]) - eval_time
        steps = int(last["timesteps"]) - int(first["timesteps"])
        results[method] = {
            "steps_per_s_learning": steps / train_time,
            "steps_per_s_before_learning": int(first["timesteps"])
            / (float(first["wall_time_s"]) - float(first["eval_time_total_s"])),
            "eval_s": float(first["eval_time_total_s"]),
            "process_wall_s": total,
            "mean_ep_length_at_end": float(last["mean_ep_length"]),
        }
        print(
            f"{method:30s} {results[method]['steps_per_s_learning']:6.1f} steps/s learning, "
            f"{results[method]['eval_s']:5.1f} s per evaluation, {total:6.1f} s process",
            flush=True,
        )
    report = {
        "protocol": args.protocol,
        "env_kwargs": repr(protocol["env_kwargs"]),
        "hyperparams": repr(protocol["hyperparams"]),
        "steps": args.steps,
        "results": results,
    }
    if args.output:
        os.makedirs(os.path.dirname(os.path.abspath(args.output)), exist_ok=True)
        with open(args.output, "w") as file:
            json.dump(report, file, indent=2)
    json.dump(report, sys.stdout, indent=2)


if __name__ == "__main__":
    main()
