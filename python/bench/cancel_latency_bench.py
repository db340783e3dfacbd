"""How long a cancel of the largest training the server accepts takes (issue 34's target: 2 s).

The spec sits just under the default limits: one TD3 update of minibatch 1,100 through
[1024, 1024] networks is about 1.44e10 multiply-adds (limits.max_work_per_update 1.5e10), and
rounds of 6 updates are about 8.6e10 (limits.max_work_per_round 1e11). The bench waits until
updates have started, cancels, and reports the seconds until the operation is CANCELLED, over
a few tries, with the time one update took (from the behaviour's updates_per_sec).

Usage: python python/bench/cancel_latency_bench.py HOST:PORT [TRIES]
"""
import json
import sys
import time

import hrl
from hrl.v1 import operations_pb2 as ops

SPEC = {
    "name": "cancel-bench",
    "behaviours": [{"name": "+x", "v": [0.05, 0, 0, 0, 0, 0, 0]}],
    "td3": {"hidden_sizes": [1024, 1024], "batch_size": 1100, "update_every": 6,
            "start_steps": 20, "update_after": 20, "total_steps": 100000, "replay_size": 10000},
    "checkpoint_every": 100000,
}


def one(client: hrl.Client) -> tuple[float, float]:
    op = client.train_library(json.dumps(SPEC))
    while True:
        op = client.get_operation(op)
        updates = sum(b.updates for b in op.progress.behaviours)
        if updates >= 12:
            break
        if op.done:
            raise RuntimeError(f"ended before its updates: {op}")
        time.sleep(0.05)
    rate = op.progress.behaviours[0].updates_per_sec
    per_update = 1.0 / rate if rate else float("nan")
    started = time.monotonic()
    client.cancel_operation(op)
    while not (op := client.get_operation(op)).done:
        time.sleep(0.01)
    took = time.monotonic() - started
    if op.state != ops.OPERATION_STATE_CANCELLED:
        raise RuntimeError(f"ended {ops.OperationState.Name(op.state)}, not CANCELLED")
    client.delete_operation(op)
    return took, per_update


def main() -> None:
    client = hrl.Client(sys.argv[1])
    tries = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    results = [one(client) for _ in range(tries)]
    for took, per_update in results:
        print(f"cancel took {took:.3f} s (one update about {per_update:.3f} s)")
    print(f"worst {max(t for t, _ in results):.3f} s over {tries} tries; target 2 s")


if __name__ == "__main__":
    main()
