"""Stable-Baselines3 over the server: SAC and PPO, a few hundred steps each, through
``hrl.sb3.RemoteVecEnv`` and through SB3's own ``make_vec_env("hrl/RemoteAnt-v0")``, each
beside the same algorithm with the same seed on local Ant-v5s (``DummyVecEnv`` /
``make_vec_env("Ant-v5")``). With equal environments the runs are equal, so the trained
weights and the replay buffers are compared. Also SB3's env checker on RemoteAnt. Prints one
JSON summary line; exits non-zero on a failure.

Usage: python python/tests/test_sb3.py HOST:PORT   (torch and stable-baselines3 installed)
"""

import json
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

import hrl  # noqa: F401  (registers hrl/RemoteAnt-v0)
from hrl.sb3 import RemoteVecEnv

# (SB3 changes policy_kwargs in place: each model gets its own dict.)
# Episodes this short end by the time limit within the run, so resets are compared too.
EPISODE = 60
SMALL = [32, 32]


def sac(env):
    return SAC("MlpPolicy", env, seed=0, learning_starts=100, batch_size=32,
               policy_kwargs={"net_arch": SMALL}, device="cpu")


def ppo(env):
    return PPO("MlpPolicy", env, seed=0, n_steps=64, batch_size=64, n_epochs=2,
               policy_kwargs={"net_arch": SMALL}, device="cpu")


def weights(model) -> list:
    return [p.detach().clone() for p in model.policy.parameters()]


def difference(a: list, b: list) -> float:
    return max(float((p - q).abs().max()) for p, q in zip(a, b))


def learn(make, env, steps: int):
    """The model trained for `steps`, and how far its weights moved from their start."""
    model = make(env)
    # A logger with no output: SB3's default makes a folder in /tmp for every run.
    model.set_logger(Logger(folder=None, output_formats=[]))
    start = weights(model)
    model.learn(steps)
    return model, difference(start, weights(model))


def compare(name: str, make, steps: int, remote_env, local_env) -> dict:
    started = time.monotonic()
    remote, moved = learn(make, remote_env, steps)
    remote_secs = time.monotonic() - started
    started = time.monotonic()
    local, _ = learn(make, local_env, steps)
    local_secs = time.monotonic() - started
    out = {
        "timesteps": remote.num_timesteps,
        # Learning changed the weights, and the same way on both sides.
        "moved": moved,
        "weights": difference(weights(remote), weights(local)),
        "remote_secs": round(remote_secs, 2),
        "local_secs": round(local_secs, 2),
    }
    assert remote.num_timesteps == local.num_timesteps >= steps, (name, out)
    if hasattr(remote, "replay_buffer"):
        n = remote.replay_buffer.pos
        rb, lb = remote.replay_buffer, local.replay_buffer
        out["buffer"] = max(float(np.max(np.abs(getattr(rb, k)[:n] - getattr(lb, k)[:n])))
                            for k in ("observations", "next_observations", "rewards", "dones",
                                      "timeouts"))
        out["episode_ends"] = int(np.sum(rb.dones[:n]))
    remote_env.close()
    local_env.close()
    return out


def cleanrl_recipe(address: str, steps: int) -> dict:
    """The env setup of CleanRL's td3_continuous_action.py, which only knows an env id: a
    SyncVectorEnv of ``gym.make("hrl:hrl/RemoteAnt-v0")`` (the ``module:`` prefix imports hrl;
    $HRL_ADDRESS names the server) under RecordEpisodeStatistics, into SB3's ReplayBuffer."""
    os.environ["HRL_ADDRESS"] = address

    def thunk():
        env = gym.wrappers.RecordEpisodeStatistics(gym.make("hrl:hrl/RemoteAnt-v0",
                                                            max_episode_steps=EPISODE))
        env.action_space.seed(1)
        return env

    envs = gym.vector.SyncVectorEnv([thunk])
    envs.single_observation_space.dtype = np.float32
    rb = ReplayBuffer(steps, envs.single_observation_space, envs.single_action_space, "cpu",
                      handle_timeout_termination=False)
    obs, _ = envs.reset(seed=1)
    episodes = 0
    for _ in range(steps):
        actions = np.array([envs.single_action_space.sample()])
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        episodes += int(np.sum(infos.get("_episode", [])))
        rb.add(obs, next_obs.copy(), actions, rewards, terminations, infos)
        obs = next_obs
    envs.close()
    del os.environ["HRL_ADDRESS"]
    return {"steps": int(rb.size()), "episodes": episodes}


def main(address: str) -> int:
    torch.set_num_threads(1)
    check_env(gym.make("hrl/RemoteAnt-v0", address=address).unwrapped)
    runs = {}
    remote = lambda: RemoteVecEnv(num_envs=2, max_episode_steps=EPISODE, address=address)  # noqa: E731
    local = lambda: DummyVecEnv([lambda: gym.make("Ant-v5", max_episode_steps=EPISODE)] * 2)  # noqa: E731
    runs["sac_remote_vec_env"] = compare("sac", sac, 300, remote(), local())
    runs["ppo_remote_vec_env"] = compare("ppo", ppo, 256, remote(), local())
    made = lambda: make_vec_env("hrl/RemoteAnt-v0", n_envs=2, seed=0,  # noqa: E731
                                env_kwargs={"address": address, "max_episode_steps": EPISODE})
    made_local = lambda: make_vec_env("Ant-v5", n_envs=2, seed=0,  # noqa: E731
                                      env_kwargs={"max_episode_steps": EPISODE})
    runs["sac_make_vec_env"] = compare("sac", sac, 300, made(), made_local())
    runs["ppo_make_vec_env"] = compare("ppo", ppo, 256, made(), made_local())
    runs["cleanrl_recipe"] = cleanrl_recipe(address, 300)
    print(json.dumps(runs))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"))
