#!/usr/bin/env python3
"""Run an experiment batch from Python: submit a batch spec, watch it to the end, print its
results as one JSON document on stdout.

The any-language example of the hrl.v1 ExperimentService (the end-to-end tests run it too).
Generate the client first:

    PYTHON=.venv-test/bin/python examples/python/generate_client.sh /tmp/hrl-gen
    .venv-test/bin/python examples/python/batch_submit.py 127.0.0.1:50051 spec.json \
        --gen-dir /tmp/hrl-gen

where spec.json is a batch spec, e.g.
    {"name": "fs", "grid": {"tasks": ["free_space"], "seeds": 3}}

Exit code 0 when every run succeeded, 1 when the batch did not (or on a gRPC error, whose
status code and message go to stderr).
"""

import argparse
import json
import sys


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("address", help="server address, HOST:PORT (plaintext)")
    p.add_argument("spec", help="batch spec file (JSON), or - for stdin")
    p.add_argument("--gen-dir", help="directory holding the generated hrl/v1/*_pb2*.py")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds to wait for the batch")
    return p.parse_args()


def main():
    args = parse_args()
    if args.gen_dir:
        sys.path.insert(0, args.gen_dir)
    try:
        import grpc
        from hrl.v1 import experiments_pb2 as pb
        from hrl.v1 import experiments_pb2_grpc as pb_grpc
    except ImportError as e:
        print(
            f"cannot import the generated client ({e}); run examples/python/generate_client.sh "
            "OUT_DIR and pass --gen-dir OUT_DIR",
            file=sys.stderr,
        )
        return 2

    spec = sys.stdin.read() if args.spec == "-" else open(args.spec, encoding="utf-8").read()
    with grpc.insecure_channel(args.address) as channel:
        stub = pb_grpc.ExperimentServiceStub(channel)
        try:
            batch = stub.SubmitBatch(pb.SubmitBatchRequest(spec_json=spec), timeout=30)
            print(f"batch {batch.id}: {batch.counts.total} runs", file=sys.stderr)
            updates = 0
            final = batch
            # The stream sends the current snapshot at once, then one per change, and ends
            # after the first one with done set.
            for snapshot in stub.WatchBatch(pb.WatchBatchRequest(id=batch.id), timeout=args.timeout):
                updates += 1
                final = snapshot
                c = snapshot.counts
                print(
                    f"  {pb.BatchState.Name(snapshot.state)} {snapshot.fraction:.0%} "
                    f"({c.succeeded} ok, {c.failed} failed, {c.running} running, {c.queued} queued)",
                    file=sys.stderr,
                )
                if snapshot.done:
                    break
            results = stub.GetBatchResults(pb.GetBatchResultsRequest(id=batch.id), timeout=30)
        except grpc.RpcError as e:
            print(f"{e.code().name}: {e.details()}", file=sys.stderr)
            return 1

    state = pb.BatchState.Name(final.state).removeprefix("BATCH_STATE_")
    summary = {
        "batch_id": batch.id,
        "state": state,
        "updates": updates,
        "counts": {
            "total": final.counts.total,
            "succeeded": final.counts.succeeded,
            "failed": final.counts.failed,
            "cancelled": final.counts.cancelled,
        },
        "runs": [
            {"index": r.index, "task": r.task, "seed": r.seed, "metrics": dict(r.metrics)}
            for r in results.runs
        ],
        "summary": [
            {"task": s.task, "metric": s.metric, "runs": s.runs, "mean": s.mean, "std": s.std}
            for s in results.summary
        ],
        "runs_csv": results.runs_csv,
    }
    print(json.dumps(summary))
    return 0 if state == "SUCCEEDED" else 1


if __name__ == "__main__":
    sys.exit(main())
