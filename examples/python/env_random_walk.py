#!/usr/bin/env python3
"""Drive a remote hrl environment from Python: create an Ant, walk it with random actions,
print a JSON summary on stdout, delete it.

This is the any-language example of the hrl.v1 EnvironmentService (the end-to-end tests run
it too). Generate the client first:

    PYTHON=.venv-test/bin/python examples/python/generate_client.sh /tmp/hrl-gen
    .venv-test/bin/python examples/python/env_random_walk.py 127.0.0.1:50051 --gen-dir /tmp/hrl-gen

Exit code 0 on success; on a gRPC error it prints the status code and message on stderr and
exits 1.
"""

import argparse
import json
import random
import sys


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("address", help="server address, HOST:PORT (plaintext)")
    p.add_argument("--gen-dir", help="directory holding the generated hrl/v1/*_pb2*.py")
    p.add_argument("--arena", default="cross", help="built-in arena name (default cross)")
    p.add_argument("--gear", type=int, default=150, help="actuator gear, 150 or 30")
    p.add_argument("--seed", type=int, default=0, help="seed of the reset noise and the actions")
    p.add_argument("--batches", type=int, default=5, help="number of StepEnvironment calls")
    p.add_argument("--batch-size", type=int, default=20, help="actions per StepEnvironment call")
    p.add_argument("--keep", action="store_true", help="do not delete the environment at the end")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds per RPC")
    return p.parse_args()


def main():
    args = parse_args()
    if args.gen_dir:
        sys.path.insert(0, args.gen_dir)
    try:
        import grpc
        from hrl.v1 import environment_pb2 as pb
        from hrl.v1 import environment_pb2_grpc as pb_grpc
    except ImportError as e:
        print(
            f"cannot import the generated client ({e}); run examples/python/generate_client.sh "
            "OUT_DIR and pass --gen-dir OUT_DIR",
            file=sys.stderr,
        )
        return 2

    rng = random.Random(args.seed)
    with grpc.insecure_channel(args.address) as channel:
        stub = pb_grpc.EnvironmentServiceStub(channel)
        try:
            env = stub.CreateEnvironment(
                pb.CreateEnvironmentRequest(
                    arena=pb.ArenaSpec(builtin=args.arena), gear=args.gear, seed=args.seed
                ),
                timeout=args.timeout,
            )
            layout = env.layout
            start = stub.GetEnvironmentState(
                pb.GetEnvironmentStateRequest(id=env.id), timeout=args.timeout
            )
            dims_ok = True
            transitions = 0
            last = None
            resp = None
            for _ in range(args.batches):
                actions = [
                    pb.Action(values=[rng.uniform(-1.0, 1.0) for _ in range(layout.action_dim)])
                    for _ in range(args.batch_size)
                ]
                resp = stub.StepEnvironment(
                    pb.StepEnvironmentRequest(id=env.id, actions=actions), timeout=args.timeout
                )
                for t in resp.transitions:
                    o = t.observation
                    dims_ok = dims_ok and (
                        len(o.low) == len(layout.low)
                        and len(o.mid) == len(layout.mid)
                        and len(o.high) == len(layout.high)
                    )
                    last = o
                transitions += len(resp.transitions)
            summary = {
                "id": env.id,
                "arena": env.arena,
                "gear": env.gear,
                "seed": env.seed,
                "layout": {
                    "low": len(layout.low),
                    "mid": len(layout.mid),
                    "high": len(layout.high),
                    "action_dim": layout.action_dim,
                    "nq": layout.nq,
                    "nv": layout.nv,
                },
                "transitions": transitions,
                "steps": resp.steps if resp is not None else 0,
                "falls": resp.falls if resp is not None else 0,
                "observation_dims_ok": dims_ok,
                "start_xy": list(start.observation.high),
                "final_xy": list(last.high) if last is not None else list(start.observation.high),
            }
            if not args.keep:
                stub.DeleteEnvironment(pb.DeleteEnvironmentRequest(id=env.id), timeout=args.timeout)
                summary["deleted"] = True
        except grpc.RpcError as e:
            print(f"gRPC error {e.code().name}: {e.details()}", file=sys.stderr)
            return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
