#!/usr/bin/env bash
# One registered sweep, resumable, in the background-friendly form the long sweeps ran in:
#   bash scripts/registered_sweep.sh registrations/NAME.yml [tuning|evaluation] [more sweep options]
# The registration must be committed and unmodified (the sweep refuses otherwise). Trials run on a code
# snapshot of the current commit (<sweep-dir>/code), with two workers; the log is <sweep-dir>/sweep.log.
# Run the same command again after any stop: complete runs (in the sweep folder or in results/) are not
# run again, interrupted ones resume from their checkpoints on the same CPU type, or restart on another.
# When the workers finish, the dataset results/NAME[-tuning] is exported: commit it (git add results/...).
# A phase runs on one code commit: in a checkout of a later commit than its complete runs' (or, for the
# evaluation phase, the tuning runs'), the sweep refuses and prints the command: add --code-commit COMMIT.
# The dataset is exported each time a run completes: commit it before a session ends.
# After a tuning phase: python -m sb3_qtopt.experiments.registration select registrations/NAME.yml
#   results/NAME-tuning, then commit registrations/NAME.selected.yml before the evaluation phase.
# Usage in the background: nohup bash scripts/registered_sweep.sh registrations/NAME.yml > /dev/null 2>&1 &
set -uo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-.venv/bin/python}"
registration="${1:?usage: $0 REGISTRATION [tuning|evaluation] [sweep options]}"
phase="${2:-evaluation}"
shift $(($# >= 2 ? 2 : 1))
name="$(basename "$registration" .yml)"
dir="logs/sweeps/$name$([ "$phase" = tuning ] && echo -tuning)"
mkdir -p "$dir"
"$python" -m sb3_qtopt.experiments.sweep --registration "$registration" --phase "$phase" --sweep-dir "$dir" \
  --n-workers 2 --snapshot-code "$@" >> "$dir/sweep.log" 2>&1 || echo "[registered_sweep] $dir exited with $?" >> "$dir/sweep.log"
