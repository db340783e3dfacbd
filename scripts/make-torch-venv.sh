#!/usr/bin/env bash
# Creates .venv-torch: PyTorch and numpy from PyPI, for hrl-agent's TD3 reference fixture
# (server/agent/tests/fixtures/td3_reference.py) and its benchmark against PyTorch
# (server/agent/benches/td3_update.rs). PyPI's torch wheel is the CUDA build: about 5 GB with its
# CUDA packages, though only the CPU is used. Never needed by `make test`.
set -euo pipefail
cd "$(dirname "$0")/.."
if .venv-torch/bin/python -c "import torch, numpy" 2>/dev/null; then
    echo ".venv-torch is ready"
    exit 0
fi
python3 -m venv .venv-torch
.venv-torch/bin/pip install --quiet torch numpy
.venv-torch/bin/python -c "import torch; print('torch', torch.__version__, 'in .venv-torch')"
