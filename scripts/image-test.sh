#!/usr/bin/env bash
# Builds the container image from `make release`'s dist/ and tests it with podman (no registry:
# the Debian 12 base is made here with debootstrap and tagged as the Dockerfile's base).
#
#   scripts/image-test.sh [DIST]     (run by `make test` after `make release`)
#
# Checks: the image builds (runtime stage of the Dockerfile, BINARIES=prebuilt) and its size;
# a container becomes healthy (its HEALTHCHECK) and how fast; the hrl CLI and the Python client
# drive it from the host (explore the cross maze, navigate to a goal, a batch); it runs as a
# non-root user; a new container on the same volume finds the agent, its graph and the finished
# batch; SIGTERM drains it and it exits 0 within the grace period. deploy/compose.yaml is
# parsed and checked. Without podman (and no apt-get to install it) the test says SKIPPED;
# with CI=true a skip is a failure.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
DIST=${1:-dist}
PYTHON=${PYTHON:-$ROOT/.venv-test/bin/python}
HRL=$ROOT/$DIST/hrl
TAG=localhost/hrl-server:test
BASE=docker.io/library/debian:bookworm-slim
# Image storage persists between runs (the base image is made once per machine).
STORE=${HRL_IMAGE_STORE:-$ROOT/target/image-store}
GRACE=5

say() { echo "image-test: $*"; }
skip() {
  if [ "${CI:-}" = "true" ]; then
    say "FAILED: $* (CI=true: a skip is a failure)"
    exit 1
  fi
  say "SKIPPED: $*"
  exit 0
}
now() { date +%s.%N; }
secs() { python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.2f}')" "$1" "$2"; }

# --- tools ------------------------------------------------------------------------------------
if ! command -v podman >/dev/null || ! command -v debootstrap >/dev/null || ! command -v runc >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing podman, runc, buildah, debootstrap"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq podman runc buildah debootstrap >/dev/null
  else
    skip "podman, runc and debootstrap are not installed and cannot be (needs root and apt-get)"
  fi
fi
[ -x "$ROOT/$DIST/hrl-server" ] || { say "no $DIST/hrl-server: run make release first"; exit 1; }

WORK=$(mktemp -d /tmp/hrl-image-test.XXXXXX)
mkdir -p "$STORE"
cat >"$WORK/containers.conf" <<EOF
[engine]
# crun refuses hybrid cgroups; runc works.
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
[containers]
default_ulimits = ["nofile=1024:1024", "nproc=1024:1024"]
EOF
cat >"$WORK/storage.conf" <<EOF
[storage]
driver = "vfs"
runroot = "$WORK/run"
graphroot = "$STORE"
EOF
export CONTAINERS_CONF=$WORK/containers.conf CONTAINERS_STORAGE_CONF=$WORK/storage.conf
CONTAINER=""
cleanup() {
  if [ -n "$CONTAINER" ]; then podman rm -f -t 0 "$CONTAINER" >/dev/null 2>&1 || true; fi
  podman rmi -f "$TAG" >/dev/null 2>&1 || true
  podman volume rm -f hrl-image-test >/dev/null 2>&1 || true
  rm -rf "$WORK"
}
trap cleanup EXIT

# --- the base image -----------------------------------------------------------------------------
if ! podman image exists "$BASE"; then
  say "making $BASE with debootstrap (minbase bookworm)"
  t0=$(now)
  debootstrap --variant=minbase bookworm "$WORK/rootfs" http://deb.debian.org/debian >"$WORK/debootstrap.log" 2>&1 \
    || { tail -20 "$WORK/debootstrap.log"; exit 1; }
  # What a slim image leaves out: package caches and lists, docs, man pages, locales.
  rm -rf "$WORK"/rootfs/var/cache/apt/archives/*.deb "$WORK"/rootfs/var/cache/apt/*.bin \
    "$WORK"/rootfs/var/lib/apt/lists/* "$WORK"/rootfs/usr/share/doc/* "$WORK"/rootfs/usr/share/man/* \
    "$WORK"/rootfs/usr/share/locale/* "$WORK"/rootfs/usr/share/info/*
  tar -C "$WORK/rootfs" -c . | podman import --change 'CMD ["/bin/bash"]' - "$BASE" >/dev/null
  say "base image made in $(secs "$t0" "$(now)") s"
fi

# --- the image ------------------------------------------------------------------------------------
t0=$(now)
podman build --quiet --network host --format docker --build-arg BINARIES=prebuilt --target runtime \
  -t "$TAG" -f Dockerfile . >"$WORK/build.log" 2>&1 || { cat "$WORK/build.log"; exit 1; }
BUILD_SECS=$(secs "$t0" "$(now)")
SIZE=$(podman image inspect --format '{{.Size}}' "$TAG")
SIZE_MB=$((SIZE / 1000000))
# The layer that installs Mesa's EGL (what rendering costs in size).
MESA_MB=$(podman history --no-trunc --format '{{.Size}}|{{.CreatedBy}}' "$TAG" \
  | awk -F'|' '/libegl-mesa0/ { print $1; exit }' || true)
say "image $TAG built in ${BUILD_SECS} s: ${SIZE_MB} MB, of which Mesa's EGL layer ${MESA_MB:-?}"

# --- run, healthy, drive it ---------------------------------------------------------------------
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
URL=http://127.0.0.1:$PORT
start_container() {
  # Host networking: rootful podman's bridge needs iptables and kernel modules that a
  # container-in-a-sandbox CI machine may lack. The settings are the image's own variables.
  CONTAINER=$(podman run -d --network host -v hrl-image-test:/data \
    -e HRL__SERVER__LISTEN=127.0.0.1:$PORT -e HRL_SERVER=$URL \
    -e HRL__SERVER__SHUTDOWN_GRACE_SECS=$GRACE "$TAG" 2>>"$WORK/podman.log") \
    || { cat "$WORK/podman.log"; exit 1; }
}
wait_healthy() {
  local t0 deadline
  t0=$(now)
  deadline=$(($(date +%s) + 60))
  # No systemd here to run the health check's timer: run the image's HEALTHCHECK ourselves.
  until podman healthcheck run "$CONTAINER" >/dev/null 2>&1; do
    if [ "$(date +%s)" -gt "$deadline" ]; then
      say "FAILED: not healthy after 60 s"; podman logs "$CONTAINER" | tail -30; exit 1
    fi
    sleep 0.1
  done
  HEALTHY_SECS=$(secs "$t0" "$(now)")
}

podman volume create hrl-image-test >/dev/null
start_container
wait_healthy
FIRST_HEALTHY=$HEALTHY_SECS
say "healthy ${FIRST_HEALTHY} s after start"
USER_ID=$(podman exec "$CONTAINER" id -u)
[ "$USER_ID" != 0 ] || { say "FAILED: the server runs as root"; exit 1; }
say "runs as uid $USER_ID"

export HRL_SERVER=$URL
ENV_ID=$("$HRL" --json env create --arena cross --seed 3 | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
# The image renders (Mesa's software EGL inside it).
"$HRL" env render "$ENV_ID" --camera top --width 96 --height 64 --out "$WORK/frame.png" >/dev/null
python3 -c 'import sys; d = open(sys.argv[1], "rb").read(); assert d[:8] == b"\x89PNG\r\n\x1a\n" and len(d) > 500, len(d)' "$WORK/frame.png" \
  || { say "FAILED: no PNG frame from the image"; exit 1; }
say "renders: a top frame of the cross arena, $(stat -c %s "$WORK/frame.png") bytes of PNG"
AGENT=$("$HRL" --json agent create --library gear150 --env "$ENV_ID" | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
"$HRL" agent explore "$AGENT" --budget 3000 --watch >/dev/null
NAV=$("$HRL" --json agent navigate "$AGENT" --goal 4,0 --max-steps 400)
echo "$NAV" | python3 -c '
import json, sys
r = json.load(sys.stdin)["result"]
assert r["status"] in ("reached", "budget_exhausted"), r
print("image-test: navigate to (4, 0): %s in %d steps" % (r["status"], r["steps"]))'
# The Python client: libraries, an environment, an exploration watched to the end, a batch.
PYTHONPATH=$ROOT/python "$PYTHON" python/tests/test_client.py "127.0.0.1:$PORT" >"$WORK/client.json"
say "Python client: $(tail -1 "$WORK/client.json" | cut -c1-200)"
BATCH=$("$HRL" --json batch submit <(echo '{"library": "gear150", "runs": [{"task": "free_space", "seed": 0, "overrides": {"episodes": 1, "episode_steps": 20}}]}') --watch \
  | python3 -c 'import json,sys; d=json.load(sys.stdin); print(d.get("batch", d).get("id", ""))')
[ -n "$BATCH" ] || { say "FAILED: the batch submit gave no id"; exit 1; }

# --- a new container on the same volume ---------------------------------------------------------
podman stop -t 30 "$CONTAINER" >/dev/null 2>>"$WORK/podman.log"
podman rm "$CONTAINER" >/dev/null 2>>"$WORK/podman.log"
start_container
wait_healthy
"$HRL" --json agent show "$AGENT" | python3 -c '
import json, sys
a = json.load(sys.stdin)
assert a["explore_steps"] >= 3000, a
print("image-test: after the restart the agent has %d explore steps" % a["explore_steps"])'
"$HRL" --json agent graph "$AGENT" | python3 -c '
import json, sys
g = json.load(sys.stdin)
visited = g["counts"]["visited"]
assert visited > 0, g["counts"]
print("image-test: and its graph, %d nodes visited" % visited)'
"$HRL" --json batch show "$BATCH" | python3 -c '
import json, sys
b = json.load(sys.stdin)
assert b["state"] == "SUCCEEDED", b["state"]
print("image-test: and the batch, SUCCEEDED")'

# --- SIGTERM drains and exits 0 -----------------------------------------------------------------
# With an exploration in flight (it checkpoints and goes on at the next start), in a new
# environment: environments do not survive a restart.
ENV_ID=$("$HRL" --json env create --arena cross --seed 4 | python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')
"$HRL" agent attach "$AGENT" --env "$ENV_ID" >/dev/null
"$HRL" agent explore "$AGENT" --budget 50000 >/dev/null
t0=$(now)
podman kill --signal TERM "$CONTAINER" >/dev/null
CODE=$(podman wait "$CONTAINER" 2>>"$WORK/podman.log")
STOP_SECS=$(secs "$t0" "$(now)")
[ "$CODE" = 0 ] || { say "FAILED: exit code $CODE after SIGTERM"; podman logs "$CONTAINER" | tail -20; exit 1; }
python3 -c "import sys; sys.exit(0 if float('$STOP_SECS') <= $GRACE + 1 else 1)" \
  || { say "FAILED: took ${STOP_SECS} s to stop (grace ${GRACE} s)"; exit 1; }

# --- the compose file ---------------------------------------------------------------------------
"$PYTHON" scripts/check-compose.py deploy/compose.yaml "$DIST/hrl-server"

say "size ${SIZE_MB} MB (target <= 200 before Mesa's EGL, which rendering needs), healthy ${FIRST_HEALTHY} s after start (target <= 5), \
restart kept the agent, graph and batch, SIGTERM with an exploration in flight: exit 0 in \
${STOP_SECS} s (grace ${GRACE} s)"
