#!/usr/bin/env bash
# The reports under docs/, regenerated from the committed datasets under results/ (sb3_qtopt.experiments.dataset):
#   docs/results: the CPU protocol's 30 runs (results/cpu);
#   docs/results_long: the 18 runs of cpu_long with the ablations of cpu_long_ablations;
#   docs/results_long_order: the Table 1 methods on ExcavationOrder-v0 (cpu_long_order).
# Model files are not in git: where a run's model is missing, the report keeps the action diagnostics and
# the Fig. 13 analog that the earlier report made in the same folder. A page whose content is unchanged is
# not rewritten, so `git diff --stat docs/` after this script shows what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
python="${PYTHON:-.venv/bin/python}"

"$python" -m sb3_qtopt.experiments.report results/cpu --out docs/results --methods table1 fig8 fig9 fig10
"$python" -m sb3_qtopt.experiments.report results/cpu_long --with-datasets results/cpu_long_ablations \
  --out docs/results_long --methods table1 fig8 ablations --planner
"$python" -m sb3_qtopt.experiments.report results/cpu_long_order --out docs/results_long_order \
  --methods table1 --planner
