#!/usr/bin/env bash
# The main job, end to end on a fresh machine: set up .venv with the `zoo` extra only
# (scripts/setup_venv.sh zoo: the package, its dependencies and the progress bar), then a short but
# real QtOpt + maxmin + CAT training on Excavation-v0 through the RL Zoo, with a progress bar (elapsed
# and remaining time) and an evaluation without exploration every EVAL_FREQ steps (10 episodes,
# TaskEvalCallback, one line each), then print the evaluation return, task progress and success rate
# it reached (scripts/eval_table.py) and how long it took: wall-clock time and CPU time (user + system
# seconds of the training process, which moves much less than wall-clock time with the load of the machine;
# bash's `times`). Everything is saved under logs/quickstart/: the model, the Zoo's
# config, and task_eval.csv (one row per evaluation).
# Sized for a 2-core CPU machine: the settings of the CPU protocol of docs/results.md (36x44 depth
# image, batch 64), for STEPS steps instead of 3.5k. Torch runs NUM_THREADS threads (the Zoo's
# --num-threads; default 1): on a machine whose cores other jobs also use, torch's default of one
# thread per core is several times slower than one thread (docs/quickstart.md has the figures).
# Extra arguments go to `python -m rl_zoo3.train`, e.g. `--verbose 1` for SB3's logger table.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS="${STEPS:-3000}"
EVAL_FREQ="${EVAL_FREQ:-1000}"
SEED="${SEED:-0}"
NUM_THREADS="${NUM_THREADS:-1}"
start=$SECONDS
bash scripts/setup_venv.sh zoo
setup_s=$((SECONDS - start))
py="${SB3_QTOPT_VENV:-.venv}/bin/python"
echo "Training QtOpt + maxmin + CAT on Excavation-v0 for $STEPS steps with $NUM_THREADS torch thread(s):"
# CHILDREN_CPU := user + system CPU seconds of this shell's finished children (the second line of bash's
# `times`; called directly, not in $(...), whose subshell would have no children of its own yet)
children_cpu() {
  local out
  out=$(mktemp)
  times >"$out"
  CHILDREN_CPU=$(awk 'NR == 2 { for (i = 1; i <= NF; i++) { split($i, t, "m"); sub("s", "", t[2]); s += t[1] * 60 + t[2] } printf "%d", s }' "$out")
  rm -f "$out"
}
children_cpu
cpu_start=$CHILDREN_CPU
start=$SECONDS
# --eval-freq -1: the Zoo's own EvalCallback is replaced by TaskEvalCallback (as in the sweep)
"$py" -m rl_zoo3.train --algo qtopt --env Excavation-v0 -n "$STEPS" --seed "$SEED" -f logs/quickstart \
  --num-threads "$NUM_THREADS" --progress --verbose 0 --eval-freq -1 \
  --env-kwargs image_size:"(36, 44)" \
  -params batch_size:64 learning_starts:500 buffer_size:"$STEPS" exploration_fraction:0.5 \
  callback:"[{'sb3_qtopt.experiments.callbacks.TaskEvalCallback': dict(eval_freq=$EVAL_FREQ, n_eval_episodes=10, n_q_states=0)}]" \
  "$@"
train_s=$((SECONDS - start))
children_cpu
cpu_s=$((CHILDREN_CPU - cpu_start))
"$py" scripts/eval_table.py logs/quickstart
printf "\nTraining and evaluation took %d min %02d s of CPU time (%d min %02d s wall clock) with %s torch thread(s) (NUM_THREADS); setting up the venv took %d min %02d s.\n" \
  $((cpu_s / 60)) $((cpu_s % 60)) $((train_s / 60)) $((train_s % 60)) "$NUM_THREADS" $((setup_s / 60)) $((setup_s % 60))
