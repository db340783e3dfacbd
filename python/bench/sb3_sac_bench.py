"""Wall time of Stable-Baselines3's SAC on the remote Ant against the same SAC on a local
Gymnasium Ant-v5, for the same number of steps, in one process: SB3's defaults (MlpPolicy
[256, 256], batch 256, one gradient step per environment step) after --learning-starts random
steps. Runs local, remote, local, remote, ... --repeats times and compares the best of each;
the target is remote <= 1.25x local.

Usage: python python/bench/sb3_sac_bench.py HOST:PORT [--steps N] [--repeats R] [--json]
       (in the PyTorch venv, scripts/make-torch-venv.sh, with python/ on sys.path; use a
       release server for numbers to report)
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

import hrl  # noqa: F401  (registers hrl/RemoteAnt-v0)


def timed(env, steps: int, learning_starts: int) -> float:
    model = SAC("MlpPolicy", env, seed=0, learning_starts=learning_starts, device="cpu")
    # A logger with no output: SB3's default makes a folder in /tmp for every run.
    model.set_logger(Logger(folder=None, output_formats=[]))
    start = time.perf_counter()
    model.learn(steps)
    secs = time.perf_counter() - start
    env.close()
    return secs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("address", help="HOST:PORT of a running hrl-server")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--learning-starts", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="also print the numbers as JSON")
    args = parser.parse_args()
    local, remote = [], []
    for _ in range(args.repeats):
        local.append(timed(gym.make("Ant-v5"), args.steps, args.learning_starts))
        remote.append(timed(gym.make("hrl/RemoteAnt-v0", address=args.address), args.steps,
                            args.learning_starts))
    ratio = min(remote) / min(local)
    print(f"SAC, {args.steps} steps ({args.learning_starts} random first), best of "
          f"{args.repeats}: local Ant-v5 {min(local):.2f} s, remote {min(remote):.2f} s")
    print(f"remote/local wall time {ratio:.2f}×  (target <= 1.25: "
          f"{'met' if ratio <= 1.25 else 'NOT met'})")
    if args.json:
        print(json.dumps({"local_secs": local, "remote_secs": remote, "ratio": ratio}))


if __name__ == "__main__":
    main()
