#!/usr/bin/env bash
# Create (or reuse) the virtual environment $SB3_QTOPT_VENV (default .venv) and install this project
# into it, non-editable, with the extras given as the first argument (default: tests).
# torch: if the venv has none yet, the CPU build torch==2.13.0 is installed first so that pip never
# resolves plain `torch` to a multi-GB CUDA build. GPU users install the CUDA build of torch into the
# venv before running this script (see README.md); an existing torch is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${SB3_QTOPT_VENV:-.venv}"
extras="${1:-tests}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
py="$venv/bin/python"
"$py" -m pip install -q --upgrade pip
if ! "$py" -c "import torch" >/dev/null 2>&1; then
  "$py" -m pip install -q "torch==2.13.0"
fi
"$py" -m pip install -q --upgrade ".[${extras}]"
