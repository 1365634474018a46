#!/usr/bin/env bash
# List the files of a sweep folder that belong in git: what the report and a resumed sweep need
# (Optuna journal, protocol, logs, per-run CSVs, Zoo configs, complete.json markers and the code
# snapshot's fingerprint), not the model zips, checkpoints, the snapshot's copy of the code or the
# runs' stdout.log (the SB3 logger tables: megabytes per 37.5k-step run).
# Usage: git add -f $(bash scripts/sweep_results_files.sh logs/sweeps/cpu_long)
set -euo pipefail
sweep_dir="${1:?usage: $0 SWEEP_DIR}"
find "$sweep_dir" \( -path "$sweep_dir/checkpoints" -o -path "$sweep_dir/code/*" -a ! -name SHA256SUMS -a ! -name SOURCE \) -prune -o \
  -type f \( -name '*.csv' -o -name '*.json' -o -name '*.yml' -o -name 'command.txt' -o -name 'sweep.log' \
  -o -name '*.journal' -o -name SHA256SUMS -o -name SOURCE \) -print | sort
