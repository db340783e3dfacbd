"""RemoteAnt against a running hrl-server: Gymnasium's env checker, equality with a local
Ant-v5 (same seeds, same actions: observations, rewards, terminated, truncated), and errors
that say what to fix. Prints one JSON summary line; exits non-zero on a failure.

Usage: python python/tests/test_remote_ant.py HOST:PORT   (with python/ on sys.path or hrl installed)
"""

import json
import sys
import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import hrl  # noqa: F401  (registers hrl/RemoteAnt-v0)
from hrl.envpool import RemoteEnvPool
from hrl.gym import RemoteAnt, RemoteAntVector


def info_difference(local: dict, remote: dict, where: str) -> float:
    """The largest difference of Ant-v5's info values; every key of Ant-v5's must be there."""
    missing = sorted(set(local) - set(remote))
    assert not missing, f"{where}: RemoteAnt's info lacks {missing} (has {sorted(remote)})"
    return max((abs(float(local[k]) - float(remote[k])) for k in local), default=0.0)


def compare(address: str, seed: int, steps: int, **kwargs) -> dict:
    local = gym.make("Ant-v5", **kwargs)
    remote = gym.make("hrl/RemoteAnt-v0", address=address, **kwargs)
    rng = np.random.default_rng(seed)
    worst = {"obs": 0.0, "reward": 0.0, "info": 0.0}
    ends = 0
    obs_l, info_l = local.reset(seed=seed)
    obs_r, info_r = remote.reset(seed=seed)
    worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs_l - obs_r))))
    worst["info"] = info_difference(info_l, info_r, "reset")
    for t in range(steps):
        action = rng.uniform(-1.0, 1.0, size=8).astype(np.float32)
        obs_l, rew_l, term_l, trunc_l, info_l = local.step(action)
        obs_r, rew_r, term_r, trunc_r, info_r = remote.step(action)
        worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs_l - obs_r))))
        worst["reward"] = max(worst["reward"], abs(rew_l - rew_r))
        worst["info"] = max(worst["info"], info_difference(info_l, info_r, f"step {t}"))
        assert (term_l, trunc_l) == (term_r, trunc_r), (
            f"seed {seed} step {t}: local terminated/truncated {(term_l, trunc_l)}, "
            f"remote {(term_r, trunc_r)}"
        )
        if term_l or trunc_l:
            ends += 1
            obs_l, _ = local.reset()
            obs_r, _ = remote.reset()
            worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs_l - obs_r))))
    local.close()
    remote.close()
    return {"seed": seed, "steps": steps, "episode_ends": ends, **worst}


def vector_info_difference(local: dict, remote: dict, where: str) -> float:
    """The largest difference between two vector infos (arrays with `_key` masks, nested
    dicts for final_info); their keys and masks must be the same."""
    assert sorted(local) == sorted(remote), f"{where}: info keys {sorted(local)} vs {sorted(remote)}"
    worst = 0.0
    for k, a in local.items():
        b = remote[k]
        if isinstance(a, dict):
            worst = max(worst, vector_info_difference(a, b, f"{where} {k}"))
        elif k.startswith("_"):
            assert (np.asarray(a) == np.asarray(b)).all(), f"{where}: mask {k} {a} vs {b}"
        elif np.asarray(a).dtype == object:  # final_obs: one array or None per env
            for x, y in zip(a, b):
                assert (x is None) == (y is None), f"{where}: {k} {a} vs {b}"
                if x is not None:
                    worst = max(worst, float(np.max(np.abs(np.asarray(x) - np.asarray(y)))))
        else:
            worst = max(worst, float(np.max(np.abs(np.asarray(a, dtype=np.float64)
                                                   - np.asarray(b, dtype=np.float64)))))
    return worst


def compare_vector(address: str, seed: int, steps: int, mode: str) -> dict:
    """gym.make_vec("hrl/RemoteAnt-v0") (its vector entry point) against Gymnasium's own
    SyncVectorEnv of two Ant-v5, in autoreset mode `mode`: observations, rewards, ends and
    every info key with its mask."""
    autoreset = gym.vector.AutoresetMode(mode)
    local = gym.make_vec("Ant-v5", num_envs=2, vectorization_mode="sync",
                         vector_kwargs={"autoreset_mode": autoreset})
    remote = gym.make_vec("hrl/RemoteAnt-v0", num_envs=2, address=address,
                          autoreset_mode=autoreset)
    assert isinstance(remote.unwrapped, RemoteAntVector), type(remote.unwrapped)
    assert remote.metadata["autoreset_mode"] == autoreset
    rng = np.random.default_rng(seed)
    obs_l, info_l = local.reset(seed=seed)
    obs_r, info_r = remote.reset(seed=seed)
    worst = {"obs": float(np.max(np.abs(obs_l - obs_r))), "reward": 0.0,
             "info": vector_info_difference(info_l, info_r, "reset")}
    ends = 0
    keys = set()
    for t in range(steps):
        actions = rng.uniform(-1.0, 1.0, size=(2, 8)).astype(np.float32)
        obs_l, rew_l, term_l, trunc_l, info_l = local.step(actions)
        obs_r, rew_r, term_r, trunc_r, info_r = remote.step(actions)
        worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs_l - obs_r))))
        worst["reward"] = max(worst["reward"], float(np.max(np.abs(rew_l - rew_r))))
        worst["info"] = max(worst["info"], vector_info_difference(info_l, info_r, f"step {t}"))
        assert (term_l == term_r).all() and (trunc_l == trunc_r).all(), (
            f"vector step {t}: local {term_l, trunc_l}, remote {term_r, trunc_r}"
        )
        ends += int(np.sum(term_l | trunc_l))
        keys |= set(info_r)
    local.close()
    remote.close()
    return {"seed": seed, "steps": steps, "mode": mode, "episode_ends": ends,
            "info_keys": sorted(keys), **worst}


def compare_envpool(address: str, seed: int, steps: int) -> dict:
    """RemoteEnvPool (4 environments, recv in batches of 2, so they finish in any order)
    against one local Ant-v5 per environment: each environment's own sequence of actions gives
    it the same observations, rewards and ends as its local twin, resets included."""
    n, limit = 4, 150
    pool = RemoteEnvPool(num_envs=n, batch_size=2, max_episode_steps=limit, address=address)
    local = [gym.make("Ant-v5", max_episode_steps=limit) for _ in range(n)]
    rngs = [np.random.default_rng(seed + 100 + i) for i in range(n)]
    worst = {"obs": 0.0, "reward": 0.0}
    local_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(local)]
    obs, info = pool.reset(seed=seed)
    for i in range(n):
        worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs[i] - local_obs[i]))))
    ends, orders, done = 0, set(), 0
    local_end = [False] * n
    sent = {}  # each environment's action in flight
    ready = list(range(n))
    while done < steps:
        actions = [rngs[i].uniform(-1.0, 1.0, size=8).astype(np.float32) for i in ready]
        pool.send(np.array(actions), ready)
        sent.update(zip(ready, actions))
        obs, rewards, terminated, truncated, info = pool.recv()
        ready = [int(i) for i in info["env_id"]]
        orders.add(tuple(ready))
        for k, i in enumerate(ready):
            if local_end[i]:  # EnvPool: the send after an end resets, its action unused
                o_l, r_l, te_l, tr_l = local[i].reset()[0], 0.0, False, False
                local_end[i] = False
            else:
                o_l, r_l, te_l, tr_l, _ = local[i].step(sent[i])
                local_end[i] = te_l or tr_l
                ends += int(local_end[i])
                done += 1
            worst["obs"] = max(worst["obs"], float(np.max(np.abs(obs[k] - o_l))))
            worst["reward"] = max(worst["reward"], abs(float(rewards[k]) - float(r_l)))
            assert (terminated[k], truncated[k]) == (te_l, tr_l), (
                f"envpool env {i}: {terminated[k], truncated[k]}, local {te_l, tr_l}")
    pool.close()
    for env in local:
        env.close()
    return {"steps": done, "episode_ends": ends, "orders": len(orders), **worst}


def errors(address: str) -> dict:
    env = RemoteAnt(address=address)
    env.reset(seed=0)
    said = {}
    for name, action in [("wrong_shape", np.zeros(7)), ("nan", np.full(8, np.nan))]:
        try:
            env.step(action)
            raise AssertionError(f"{name}: no error")
        except ValueError as e:
            said[name] = str(e)
    env.close()
    try:
        RemoteAnt(address="127.0.0.1:1", timeout=2.0)
        raise AssertionError("dead server: no error")
    except ConnectionError as e:
        said["dead_server"] = str(e)
    return said


def main() -> None:
    address = sys.argv[1]
    env = gym.make("hrl/RemoteAnt-v0", address=address)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    env.close()
    runs = [compare(address, seed, 1200) for seed in (0, 1)]
    # Ant-v5's keyword arguments, away from their defaults.
    kwargs = dict(forward_reward_weight=2.0, ctrl_cost_weight=0.1, contact_cost_weight=1e-3,
                  healthy_reward=0.5, healthy_z_range=(0.3, 1.0),
                  contact_force_range=(-0.5, 0.5), reset_noise_scale=0.05,
                  exclude_current_positions_from_observation=False,
                  terminate_when_unhealthy=False)
    runs.append({"kwargs": "weights, ranges, positions, no termination",
                 **compare(address, 2, 400, **kwargs)})
    runs.append({"kwargs": "no contact forces in the observation",
                 **compare(address, 3, 400, include_cfrc_ext_in_observation=False)})
    gear30 = RemoteAnt(address=address, gear=30)
    gear30.reset(seed=0)
    gear30.step(np.zeros(8))
    gear30.close()
    summary = {
        "check_env_warnings": [str(w.message) for w in caught],
        "runs": runs,
        "worst_obs": max(r["obs"] for r in runs),
        "worst_reward": max(r["reward"] for r in runs),
        "worst_info": max(r["info"] for r in runs),
        "vector": compare_vector(address, 3, 1200, "NextStep"),
        "vector_same_step": compare_vector(address, 4, 1200, "SameStep"),
        "envpool": compare_envpool(address, 5, 1600),
        "errors": errors(address),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
