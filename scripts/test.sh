#!/usr/bin/env bash
# Set up the virtual environment (scripts/setup_venv.sh) and run the default test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -m slow` or `bash scripts/test.sh -x`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup_venv.sh tests
venv="${SB3_QTOPT_VENV:-.venv}"
"$venv/bin/python" -m pytest "$@"
