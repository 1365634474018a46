#!/usr/bin/env bash
# The main job, end to end on a fresh machine: set up .venv (scripts/setup_venv.sh), then a short but
# real QtOpt + maxmin + CAT training on Excavation-v0 through the RL Zoo, evaluated without
# exploration every EVAL_FREQ steps (10 episodes, TaskEvalCallback), then print the evaluation return,
# task progress and success rate it reached. Everything is saved under logs/quickstart/:
# the model, the Zoo's config, and task_eval.csv (one row per evaluation).
# Sized to finish within 15 minutes on a 2-core CPU machine (setup included): the settings of the
# CPU protocol of docs/results.md (36x44 depth image, batch 64), for STEPS steps instead of 12k.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS="${STEPS:-3000}"
EVAL_FREQ="${EVAL_FREQ:-1000}"
SEED="${SEED:-0}"
bash scripts/setup_venv.sh tests
py="${SB3_QTOPT_VENV:-.venv}/bin/python"
"$py" -m rl_zoo3.train --algo qtopt --env Excavation-v0 -n "$STEPS" --seed "$SEED" -f logs/quickstart \
  --env-kwargs image_size:"(36, 44)" \
  -params batch_size:64 learning_starts:500 buffer_size:"$STEPS" exploration_fraction:0.5 \
  callback:"[{'sb3_qtopt.experiments.callbacks.TaskEvalCallback': dict(eval_freq=$EVAL_FREQ, n_eval_episodes=10, n_q_states=0)}]"
"$py" - <<'PYTHON'
import csv
from pathlib import Path

runs = sorted(Path("logs/quickstart/qtopt").glob("Excavation-v0_*"), key=lambda path: path.stat().st_mtime)
table = runs[-1] / "task_eval.csv"
rows = list(csv.DictReader(table.open()))
print(f"\nEvaluation of {runs[-1]} (10 deterministic episodes each), saved in {table}:")
print(f"{'steps':>8} {'return':>14} {'task progress':>16} {'success rate':>13}")
for row in rows:
    print(
        f"{int(float(row['timesteps'])):>8} {float(row['mean_return']):>7.2f} +- {float(row['std_return']):<4.2f}"
        f" {100 * float(row['mean_task_progress']):>9.1f} +- {100 * float(row['std_task_progress']):<4.1f}"
        f" {100 * float(row['success_rate']):>12.0f}%"
    )
PYTHON
