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
echo "== creating a cross-maze environment"
id="$("$hrl" --server "$url" --json env create --arena cross --seed 1 |
  python3 -c 'import json,sys; print(json.load(sys.stdin)["id"])')"
"$hrl" --server "$url" env list

echo "== stepping it 500 times with uniform random actions (5 batches of 100)"
python3 - "$work/actions.json" <<'PY'
import json, random, sys
random.seed(0)
json.dump([[random.uniform(-1, 1) for _ in range(8)] for _ in range(100)], open(sys.argv[1], "w"))
PY
for i in 1 2 3 4 5; do
  "$hrl" --server "$url" env step "$id" --actions "$work/actions.json" | tail -n 3
done
"$hrl" --server "$url" env list
"$hrl" --server "$url" env delete "$id"
echo "== done; stopping the server"
