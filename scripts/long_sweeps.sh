#!/usr/bin/env bash
# Issue #10's long runs, one sweep after the other, each on its own code snapshot:
#   1. cpu_long: the six methods of Table 1 and Fig. 8, seeds 0-2 (snapshot of commit 82e3577);
#   2. cpu_long_ablations: CAT's epsilon scaled to the image and separate critic networks;
#   3. cpu_long_order: the four Table 1 methods on ExcavationOrder-v0.
# Resumable: run the same command again after any stop. Finished trials are skipped, unfinished ones
# resume from their checkpoints, and trials that failed are enqueued again. Each sweep's log is
# <sweep-dir>/sweep.log; commit the results with
#   git add -f $(bash scripts/sweep_results_files.sh logs/sweeps/<name>)
# Usage: nohup bash scripts/long_sweeps.sh > /dev/null 2>&1 &
set -uo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-.venv/bin/python}"

sweep() {  # sweep DIR ARGS...: one sweep, logged; a failed sweep does not hold up the next ones
  local dir="$1"
  shift
  mkdir -p "$dir"
  "$python" -m sb3_qtopt.experiments.sweep --sweep-dir "$dir" --n-workers 2 --snapshot-code "$@" >> "$dir/sweep.log" 2>&1 \
    || echo "[long_sweeps] $dir exited with $?" >> "$dir/sweep.log"
}

sweep logs/sweeps/cpu_long --protocol cpu_long --methods table1 fig8 --seeds 0 1 2
sweep logs/sweeps/cpu_long_ablations --protocol cpu_long \
  --methods qtopt_maxmin_cat_eps_scaled qtopt_maxmin_cat_separate --seeds 0 1 2
sweep logs/sweeps/cpu_long_order --protocol cpu_long_order --methods table1 --seeds 0 1 2
# 4. Added after the ablations' results (appended, so that a running copy of this script also reaches it):
#    Qt-Opt + maxmin with separate critic networks and no CAT, in the ablation sweep on its code snapshot
#    (docs/results.md, "Results of the ablations").
sweep logs/sweeps/cpu_long_ablations --protocol cpu_long --methods qtopt_maxmin_separate --seeds 0 1 2
