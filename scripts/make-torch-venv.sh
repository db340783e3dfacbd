#!/usr/bin/env bash
# Creates the PyTorch venv (default <repo>/.venv-torch, or $HRL_TORCH_VENV): PyTorch and
# Stable-Baselines3 from PyPI, with Gymnasium's MuJoCo Ant and the hrl package's own
# dependencies. Used by the SB3 end-to-end test (python/tests/test_sb3.py, in `make test`),
# hrl-agent's TD3 reference fixture (server/agent/tests/fixtures/td3_reference.py) and its
# benchmark against PyTorch (server/agent/benches/td3_update.rs).
#
# PyPI's torch wheel is the CUDA build: about 5 GB with its CUDA packages (about 1.5 minutes to
# install here), though only the CPU is used. That is why it is a venv of its own, made once and
# kept: a stamp records the pins it was built with, and when they match and the imports work
# the script does nothing.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${1:-${HRL_TORCH_VENV:-$repo/.venv-torch}}"
python="${PYTHON:-python3}"

requirements=(
  "torch==2.16.0"
  "stable-baselines3==2.9.2"
  "gymnasium[mujoco]==1.4.0"
  "mujoco==3.17.0"
  "numpy==2.4.6"
  "grpcio==1.85.1"
  "protobuf==7.37.0"
)
stamp="$venv/.hrl-torch-requirements"
wanted="$(printf '%s\n' "${requirements[@]}")"

check() {
  "$venv/bin/python" -c 'import torch, stable_baselines3, gymnasium, mujoco, grpc, google.protobuf' \
    2>/dev/null
}

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$wanted" ] && check; then
  echo "make-torch-venv: $venv is up to date"
  exit 0
fi
if [ ! -x "$venv/bin/python" ]; then
  echo "make-torch-venv: creating $venv"
  "$python" -m venv "$venv"
fi
echo "make-torch-venv: installing ${requirements[*]}"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check "${requirements[@]}"
if ! check; then
  echo "make-torch-venv: the venv at $venv does not import torch and stable_baselines3 after install" >&2
  exit 1
fi
printf '%s\n' "$wanted" >"$stamp"
echo "make-torch-venv: ready: $venv (torch $("$venv/bin/python" -c 'import torch; print(torch.__version__)'))"
