"""Print the evaluation table of the latest training run under a folder (its TaskEvalCallback task_eval.csv).

    python scripts/eval_table.py logs/             # after python -m rl_zoo3.train ... -f logs/
    python scripts/eval_table.py logs/quickstart   # what scripts/quickstart.sh prints at the end

One row per evaluation: the mean +- std over the evaluation episodes of the return and the task
progress, the success rate and the wall-clock time since the start of training (m:ss); then the
wall-clock time per training step between the first and the last evaluation, evaluations excluded.
Standard library only.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def latest_table(folder: Path) -> Path:
    """The most recently written ``task_eval.csv`` under ``folder``."""
    tables = sorted(folder.rglob("task_eval.csv"), key=lambda path: path.stat().st_mtime)
    if not tables:
        raise SystemExit(f"no task_eval.csv under {folder}: train with the TaskEvalCallback (hyperparams/*.yml do)")
    return tables[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", default="logs", help="the Zoo's -f folder, or a run folder (default: logs)")
    args = parser.parse_args()
    table = latest_table(Path(args.folder))
    with table.open() as file:
        rows = list(csv.DictReader(file))
    n_episodes = {row.get("n_episodes") for row in rows}
    episodes = f"{n_episodes.pop()} deterministic episodes each" if len(n_episodes) == 1 else "deterministic episodes"
    print(f"\nEvaluation of {table.parent} ({episodes}), saved in {table}:")
    print(f"{'steps':>8} {'return':>14} {'task progress':>16} {'success rate':>13} {'time':>8}")
    for row in rows:
        wall = round(float(row["wall_time_s"]))
        print(
            f"{int(float(row['timesteps'])):>8} {float(row['mean_return']):>7.2f} +- {float(row['std_return']):<4.2f}"
            f" {100 * float(row['mean_task_progress']):>9.1f} +- {100 * float(row['std_task_progress']):<4.1f}"
            f" {100 * float(row['success_rate']):>12.0f}% {wall // 60:>5d}:{wall % 60:02d}"
        )
    if len(rows) > 1:
        # Training speed between the first and the last evaluation, the evaluations' own time taken out
        first, last = rows[0], rows[-1]
        steps = float(last["timesteps"]) - float(first["timesteps"])
        seconds = float(last["wall_time_s"]) - float(first["wall_time_s"])
        seconds -= float(last["eval_time_total_s"]) - float(first["eval_time_total_s"])
        print(
            f"Training between steps {int(float(first['timesteps']))} and {int(float(last['timesteps']))}:"
            f" {1000 * seconds / steps:.0f} ms per step (wall clock, evaluations excluded)"
        )
    sys.stdout.flush()


if __name__ == "__main__":
    main()
