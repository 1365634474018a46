#!/usr/bin/env bash
# Create (or reuse) the virtual environment $SB3_QTOPT_VENV (default .venv) and install this project
# into it, non-editable, with the extras given as the first argument (default: tests).
# torch: if the venv has none yet, torch==2.13.0 is installed first, with one more index besides pip's
# configured one (--extra-index-url; pip looks in both and takes the highest version, and PyTorch's local
# build label, 2.13.0+cpu or 2.13.0+cu126, sorts above PyPI's plain 2.13.0). That index is
# $TORCH_INDEX_URL when it is set (set it empty for pip's configured index only). Otherwise, on Linux
# without an NVIDIA driver, it is PyTorch's CPU index (https://download.pytorch.org/whl/cpu) when that
# answers within about 5 s: PyPI's Linux torch wheel is a CUDA build of several GB. The script prints
# the torch it installed. GPU users set a CUDA index that has torch 2.13.0 or install their torch into
# the venv first (see README.md); an existing torch is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${SB3_QTOPT_VENV:-.venv}"
extras="${1:-tests}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
py="$venv/bin/python"
"$py" -m pip install -q --upgrade pip
cpu_index=https://download.pytorch.org/whl/cpu
if ! "$py" -c "import torch" >/dev/null 2>&1; then
  if [ -n "${TORCH_INDEX_URL+set}" ]; then
    index="$TORCH_INDEX_URL"
  elif [ "$(uname -s)" = Linux ] && [ ! -e /proc/driver/nvidia/version ] && [ ! -e /usr/lib/wsl/lib/nvidia-smi ] \
    && ! command -v nvidia-smi >/dev/null 2>&1; then
    # The probe prints why it failed (an unreachable host, an HTTP error): pip could not use the index either
    if why=$("$py" -c "import sys, urllib.request; urllib.request.urlopen(sys.argv[1] + '/torch/', timeout=5)" \
      "$cpu_index" 2>&1); then
      index="$cpu_index"
      echo "[setup_venv] no NVIDIA driver: torch==2.13.0 from PyTorch's CPU index ($index) if it has one for this Python"
    else
      index=""
      echo "[setup_venv] no NVIDIA driver, but $cpu_index did not answer ($(echo "$why" | tail -n 1)):" \
        "torch==2.13.0 from pip's configured index only (on PyPI, a CUDA build of several GB; set TORCH_INDEX_URL to choose)"
    fi
  else
    index=""
  fi
  if [ -n "$index" ]; then
    "$py" -m pip install -q --extra-index-url "$index" "torch==2.13.0"
  else
    "$py" -m pip install -q "torch==2.13.0"
  fi
  echo "[setup_venv] installed torch $("$py" -W ignore -c "import torch; print(torch.__version__, 'CUDA', torch.version.cuda)")"
fi
"$py" -m pip install -q --upgrade ".[${extras}]"
