#!/usr/bin/env bash
# Trains a pretrained behaviour library into assets/libraries/<name>, resumably.
# Usage: scripts/train-pretrained.sh gear150|gear30 [CHECKPOINT_ROOT]
# Checkpoints go under CHECKPOINT_ROOT (default data/checkpoints); rerunning resumes from them.
set -euo pipefail
cd "$(dirname "$0")/.."
name="$1"
ckpt="${2:-data/checkpoints}/$name"
make mujoco >/dev/null
cargo build --release -p hrl-agent --bin train-library
mkdir -p "$ckpt"
exec target/release/train-library --spec "configs/behaviours-$name.json" \
  --out "assets/libraries/$name" --checkpoint-dir "$ckpt" --threads 2
