#!/usr/bin/env bash
# Generates the Python gRPC client for package hrl.v1 from proto/hrl/v1/*.proto.
#
# Usage: examples/python/generate_client.sh OUT_DIR
#   PYTHON (default python3) must have grpcio-tools installed, e.g. the test venv made by
#   scripts/setup-test-venv.sh: PYTHON=.venv-test/bin/python examples/python/generate_client.sh gen
#
# Writes OUT_DIR/hrl/v1/*_pb2.py and *_pb2_grpc.py; put OUT_DIR on PYTHONPATH (or pass it to
# env_random_walk.py with --gen-dir) and `from hrl.v1 import environment_pb2` works.
set -euo pipefail

if [ $# -ne 1 ]; then
  echo "usage: $0 OUT_DIR" >&2
  exit 2
fi
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
out="$1"
mkdir -p "$out"
shopt -s nullglob
protos=("$repo"/proto/hrl/v1/*.proto)
if [ ${#protos[@]} -eq 0 ]; then
  echo "generate_client: no .proto files under $repo/proto/hrl/v1" >&2
  exit 1
fi
"${PYTHON:-python3}" -m grpc_tools.protoc -I"$repo/proto" \
  --python_out="$out" --pyi_out="$out" --grpc_python_out="$out" "${protos[@]}"
