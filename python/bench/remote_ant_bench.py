"""Steps per second of the remote Ant against a local Gymnasium Ant-v5, from one Python process.

Measures, with the same random actions (uniform in [-1, 1]) and resets on episode ends:
  local     gymnasium.make("Ant-v5")
  stream    gymnasium.make("hrl/RemoteAnt-v0"): one StepStream call, one action per message
  unary     one StepEnvironment call per action (the same environment settings as RemoteAnt)
  vector×1  hrl.gym.RemoteAntVector(1): one StepEnvironments call per step
  vector×2  hrl.gym.RemoteAntVector(2): steps/s counted over both environments
  async×1   hrl.envpool.RemoteEnvPool(1): send then recv over one StepPool call
  async×2   hrl.envpool.RemoteEnvPool(2, batch_size=1): EnvPool's loop, recv one environment and
            send its next action while the other steps; steps/s over both
then prints a table and each mode's ratio to local beside the targets (one environment: stream
and async×1 >= 0.9x local; two: vector×2 and async×2 >= 1.8x local). Each mode is warmed up, then timed
(time.perf_counter) over --steps steps --repeats times, interleaved; the best repeat counts.

Usage: python python/bench/remote_ant_bench.py HOST:PORT [--steps N] [--repeats R] [--json]
       (with python/ on sys.path or hrl installed; use a release server for numbers to report)
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from typing import Callable

import gymnasium as gym
import numpy as np

import hrl  # noqa: F401  (registers hrl/RemoteAnt-v0)
from hrl.client import Client
from hrl.envpool import RemoteEnvPool
from hrl.gym import RemoteAntVector
from hrl.v1 import environment_pb2 as pb


def gym_stepper(env: gym.Env) -> Callable[[np.ndarray], None]:
    env.reset(seed=0)

    def step(action: np.ndarray) -> None:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()

    return step


def unary_stepper(client: Client, env_id: str) -> Callable[[np.ndarray], None]:
    client.reset_environment(env_id, seed=0)
    count = [0]

    def step(action: np.ndarray) -> None:
        t = client.step_environment(env_id, [action.tolist()]).transitions[0]
        np.array(t.observation.low)  # what a caller would do with it
        count[0] += 1
        if t.terminated or count[0] >= 1000:
            client.reset_environment(env_id)
            count[0] = 0

    return step


def vector_stepper(env: RemoteAntVector) -> Callable[[np.ndarray], None]:
    env.reset(seed=0)
    return lambda actions: env.step(actions)


def pool_stepper(pool: RemoteEnvPool) -> Callable[[np.ndarray], None]:
    """One environment step per call; with batch_size < num_envs the others keep stepping."""
    pool.async_reset(seed=0)
    pending = pool.num_envs

    def step(action: np.ndarray) -> None:
        nonlocal pending
        if pending == pool.num_envs:
            _, _, _, _, info = pool.recv()
            pending -= len(info["env_id"])
            step.ready = info["env_id"]
        pool.send(np.repeat(action[None], len(step.ready), axis=0), step.ready)
        pending += len(step.ready)
        _, _, _, _, info = pool.recv()
        pending -= len(info["env_id"])
        step.ready = info["env_id"]

    step.ready = np.arange(0)
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("address", help="HOST:PORT of a running hrl-server")
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per mode and repeat")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps per mode first")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="also print the numbers as JSON")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", message=".*precision lowered.*")  # RemoteAnt's Box bounds

    rng = np.random.default_rng(0)
    n = max(args.steps, args.warmup)
    actions = rng.uniform(-1.0, 1.0, size=(n, 2, 8)).astype(np.float32)

    client = Client(args.address)
    unary_env = client.create_environment(
        "free", contact_forces=True, fall_handling=pb.FALL_HANDLING_TERMINATE,
        health_rule=pb.HEALTH_RULE_GYMNASIUM, reward=pb.REWARD_KIND_ANT_V5)
    local = gym.make("Ant-v5")
    stream = gym.make("hrl/RemoteAnt-v0", address=args.address)
    vec1 = RemoteAntVector(num_envs=1, address=args.address)
    vec2 = RemoteAntVector(num_envs=2, address=args.address)
    pool1 = RemoteEnvPool(num_envs=1, address=args.address)
    pool2 = RemoteEnvPool(num_envs=2, batch_size=1, address=args.address)
    # name -> (step function, action of step i, environments stepped per step)
    modes: dict[str, tuple[Callable, Callable[[int], np.ndarray], int]] = {
        "local": (gym_stepper(local), lambda i: actions[i, 0], 1),
        "stream": (gym_stepper(stream), lambda i: actions[i, 0], 1),
        "unary": (unary_stepper(client, unary_env.id), lambda i: actions[i, 0], 1),
        "vector×1": (vector_stepper(vec1), lambda i: actions[i, :1], 1),
        "vector×2": (vector_stepper(vec2), lambda i: actions[i], 2),
        "async×1": (pool_stepper(pool1), lambda i: actions[i, 0], 1),
        "async×2": (pool_stepper(pool2), lambda i: actions[i, 0], 1),
    }
    try:
        for step, action, _ in modes.values():
            for i in range(args.warmup):
                step(action(i))
        best = {name: 0.0 for name in modes}
        for _ in range(args.repeats):
            for name, (step, action, k) in modes.items():
                start = time.perf_counter()
                for i in range(args.steps):
                    step(action(i))
                best[name] = max(best[name], k * args.steps / (time.perf_counter() - start))
    finally:
        for env in (local, stream, vec1, vec2, pool1, pool2):
            env.close()
        client.delete_environment(unary_env.id)
        client.close()

    print(f"hrl-server at {args.address}: {args.steps} timed steps per mode, best of "
          f"{args.repeats} (after {args.warmup} warm-up steps)")
    print(f"{'mode':<10} {'steps/s':>10}")
    for name, rate in best.items():
        print(f"{name:<10} {rate:>10.0f}")
    ratios = {
        "stream/local": (best["stream"] / best["local"], 0.9),
        "async×1/local": (best["async×1"] / best["local"], 0.9),
        "unary/local": (best["unary"] / best["local"], None),
        "vector×2/local": (best["vector×2"] / best["local"], 1.8),
        "async×2/local": (best["async×2"] / best["local"], 1.8),
        "vector×2/vector×1": (best["vector×2"] / best["vector×1"], None),
    }
    for name, (r, target) in ratios.items():
        met = target is not None and r >= target
        verdict = "" if target is None else f"  (target >= {target}: {'met' if met else 'NOT met'})"
        print(f"{name:<18} {r:5.2f}×{verdict}")
    if args.json:
        print(json.dumps({"steps_per_sec": best, "ratios": {k: r for k, (r, _) in ratios.items()}},
                         ensure_ascii=False))


if __name__ == "__main__":
    main()
