#!/usr/bin/env bash
# The main job, end to end through the client: start hrl-server on its embedded default config
# (loopback, a free port, a scratch data directory), drive it with the `hrl` CLI, stop it.
# Usage: scripts/demo.sh BIN_DIR
set -euo pipefail

bin="${1:-target/debug}"
server="$bin/hrl-server"
hrl="$bin/hrl"
[ -x "$server" ] && [ -x "$hrl" ] || { echo "build first: make build" >&2; exit 1; }

work="$(mktemp -d)"
log="$work/server.log"
cleanup() {
  if [ -n "${pid:-}" ] && kill -0 "$pid" 2>/dev/null; then
    kill -TERM "$pid"; wait "$pid" || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

"$server" --listen 127.0.0.1:0 --data-dir "$work/data" >"$log" 2>&1 &
pid=$!
# The server prints its bound address once it listens; wait for that line, not a fixed time.
for _ in $(seq 1 300); do
  addr="$(sed -n 's/.*hrl-server listening on \([0-9.:]*\).*/\1/p' "$log" | head -n 1)"
  [ -n "$addr" ] && break
  kill -0 "$pid" 2>/dev/null || { cat "$log" >&2; exit 1; }
  sleep 0.1
done
[ -n "$addr" ] || { echo "server did not start" >&2; cat "$log" >&2; exit 1; }
url="http://$addr"
# Listening comes before SERVING: poll gRPC health (bounded) rather than sleeping a fixed time.
for _ in $(seq 1 100); do
  "$hrl" --server "$url" health >/dev/null 2>&1 && break
  sleep 0.1
done
echo "== server up at $url: $("$hrl" --server "$url" health)"
out="${DEMO_OUT:-demo-output}"
mkdir -p "$out"
hrlc() { "$hrl" --server "$url" "$@"; }
json_field() { python3 -c 'import json,sys; print(json.load(sys.stdin)[sys.argv[1]])' "$1"; }

echo "== the pretrained gear-150 library (imported from assets/libraries at start)"
hrlc behaviours list
echo "== creating a cross-maze environment and an agent on it"
env_id="$(hrlc --json env create --arena cross --seed 1 | json_field id)"
agent="$(hrlc --json agent create --library gear150 --env "$env_id" | json_field id)"
echo "agent $agent drives environment $env_id"

echo "== exploring the cross maze (reward-free; stops when no frontier is left)"
op="$(hrlc --json agent explore "$agent" --budget 40000 | json_field name)"
hrlc op watch "$op" >/dev/null
hrlc op get "$op"

total=0
for goal in 6,-6 6,6 12,0; do
  echo "== navigating to ($goal) on the learnt graph"
  # The first goal leg is filmed too: the top camera with the graph and the plan drawn in.
  video=()
  [ "$goal" = 6,-6 ] && video=(--video "$out/leg-6_-6.mp4" --stride 4)
  summary="$(hrlc --json agent navigate "$agent" --goal "$goal" --svg "$out/path-${goal/,/_}.svg" "${video[@]}")"
  echo "$summary" | python3 -c '
import json, sys
r = json.load(sys.stdin)
r = r.get("result", r)
print("reached" if r.get("reached") else "NOT reached", "in", r.get("steps"), "steps, final distance",
      round(r.get("final_distance", float("nan")), 2), "m")'
done
hrlc agent graph "$agent" --svg "$out/cross-graph.svg" | tail -n 5
echo "== wrote $out/cross-graph.svg, $out/path-*.svg and $out/leg-6_-6.mp4"
hrlc env delete "$env_id" >/dev/null || true
echo "== done; stopping the server"
