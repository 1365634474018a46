"""Does another code snapshot reproduce a finished sweep trial? The first evaluations, compared exactly.

A sweep's trials run on its code snapshot (:func:`sb3_qtopt.experiments.sweep.snapshot_code`). When a
later sweep (the #10 ablations, ``ExcavationOrder-v0``) runs on a newer snapshot and is compared with
the first one, its code must give the same numbers for the same trial. This reruns one complete trial
of ``SWEEP_DIR`` (the same RL Zoo command, rebuilt from its ``run.json``) on the code in ``--code``,
stops it after the evaluation at ``--steps``, and compares, column by column and except the timing
columns, its evaluation rows, evaluation episodes and training episodes (``Monitor``) up to that step
with the trial's own::

    python -m benchmarks.checks.snapshot_equivalence logs/sweeps/NAME Excavation-v0/qtopt_maxmin_cat/seed0 \\
        --code logs/sweeps/cpu_long_ablations/code --steps 2500

Prints ``IDENTICAL`` or the first rows that differ, and exits 0 or 1. Minutes of CPU (one torch thread).
"""

from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import tempfile
import time

import pandas as pd

from sb3_qtopt.experiments.sweep import zoo_command
from sb3_qtopt.experiments.trial import SNAPSHOT_ENV, RunLayout

TIMING = ("wall_time_s", "cpu_time_s", "eval_time_total_s", "t")


def _folder(run_dir: str) -> str:
    paths = glob.glob(os.path.join(run_dir, "**", "task_eval.csv"), recursive=True)
    if not paths:
        raise FileNotFoundError(f"no task_eval.csv under {run_dir}")
    return os.path.dirname(paths[0])


def _rows(folder: str, steps: int) -> dict[str, pd.DataFrame]:
    evaluations = pd.read_csv(os.path.join(folder, "task_eval.csv"))
    episodes = pd.read_csv(os.path.join(folder, "task_eval_episodes.csv"))
    monitor = pd.read_csv(os.path.join(folder, "0.monitor.csv"), skiprows=1)
    tables = {
        "evaluations": evaluations[evaluations.timesteps <= steps],
        "evaluation episodes": episodes[(episodes.timesteps <= steps) & (episodes.kind != "final")],
        "training episodes": monitor[monitor.l.cumsum() <= steps],  # those that ended by then
    }
    return {name: t.drop(columns=[c for c in TIMING if c in t]).reset_index(drop=True) for name, t in tables.items()}


def _wait_for_evaluation(process: subprocess.Popen, run_dir: str, steps: int) -> None:
    while process.poll() is None:
        time.sleep(5)
        with_rows = glob.glob(os.path.join(run_dir, "**", "task_eval.csv"), recursive=True)
        if with_rows and (pd.read_csv(with_rows[0]).timesteps >= steps).any():
            return
    raise RuntimeError(f"the rerun exited with {process.returncode} before its evaluation at {steps} steps")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep_dir")
    parser.add_argument("key", help="the run_id of a complete run (ENV_ID/METHOD/seedK)")
    parser.add_argument("--code", required=True, help="folder with the sb3_qtopt and excavation_env to test")
    parser.add_argument("--steps", type=int, default=2500, help="compare up to the evaluation at this step")
    args = parser.parse_args()
    record = RunLayout(args.sweep_dir, args.key).read_record()
    if record is None:
        raise ValueError(f"{args.key!r} is not a complete run of {args.sweep_dir} (no run.json)")
    if not os.path.isdir(os.path.join(args.code, "sb3_qtopt")):
        raise ValueError(f"--code {args.code!r} holds no sb3_qtopt package")
    original = _folder(RunLayout(args.sweep_dir, args.key).attempt_dir(record.trial))
    spec = record.spec
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = os.path.join(tmp, "run")
        # without the trial's checkpoint callback: it saves after the evaluation at the same step
        command = zoo_command(spec, RunLayout(tmp, spec.run_id), run_dir)
        code = os.path.abspath(args.code)
        # the rerun imports --code's packages and nothing else: in its own folder (`python -m` puts the current
        # folder first on sys.path, ahead of PYTHONPATH; before this, a run from the repository root tested the
        # work tree), and it refuses to train otherwise (check_snapshot_imports)
        environment = dict(os.environ, PYTHONPATH=code, PYTHONSAFEPATH="1", **{SNAPSHOT_ENV: code})
        environment.update(OMP_NUM_THREADS=str(spec.num_threads), MKL_NUM_THREADS=str(spec.num_threads))
        started = time.perf_counter()
        with open(os.path.join(tmp, "stdout.log"), "wb") as log:
            process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=environment, cwd=tmp)
            try:
                _wait_for_evaluation(process, run_dir, args.steps)
            finally:
                process.kill()
                process.wait()
        rerun = _rows(_folder(run_dir), args.steps)
        theirs = _rows(original, args.steps)
    print(f"{args.key} of {args.sweep_dir} rerun on {args.code} to {args.steps} steps ({time.perf_counter() - started:.0f} s)")
    same = True
    for name, table in rerun.items():
        other = theirs[name]
        equal = table.shape == other.shape and table.equals(other)
        same &= equal
        print(f"  {name}: {len(table)} rows, {'identical' if equal else 'DIFFERENT'}")
        if not equal and table.shape == other.shape:
            differing = (table != other) & ~(table.isna() & other.isna())
            row = int(differing.any(axis=1).to_numpy().argmax())
            print(f"    first difference in row {row}:\n{pd.concat([other.iloc[row], table.iloc[row]], axis=1)}")
    print("IDENTICAL" if same else "DIFFERENT")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
