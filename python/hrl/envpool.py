"""``RemoteEnvPool``: EnvPool's asynchronous ``send`` / ``recv`` over RemoteAnts.

All the environments share one StepPool call. ``send(actions, env_id)`` hands the work to the
server and returns at once; every environment steps on its own worker thread, and ``recv()``
returns the first ``batch_size`` of them to finish, whichever they are. The policy can then
act on those while the others still step::

    pool = RemoteEnvPool(num_envs=4, batch_size=2, address="127.0.0.1:50051")
    pool.async_reset(seed=0)
    while True:
        obs, reward, terminated, truncated, info = pool.recv()
        pool.send(policy(obs), info["env_id"])

As in EnvPool, an environment whose episode ended (terminated, or truncated after
``max_episode_steps``) resets at its next ``send``, whose action is then ignored: that
``recv`` brings its first observation with reward 0. Resets draw Ant-v5's noise from each
environment's own ``np_random`` (environment ``i`` seeded ``seed + i``), so every environment
goes through the episodes a ``gymnasium.make("Ant-v5")`` with its seed would.
"""

from __future__ import annotations

from collections import deque

import gymnasium
import numpy as np

from hrl.gym import RemoteAnt, StreamCall, checked_action, step_result
from hrl.v1 import environment_pb2 as pb


class RemoteEnvPool:
    """``num_envs`` :class:`hrl.gym.RemoteAnt` environments behind EnvPool's API; every other
    keyword argument is RemoteAnt's (the address, the arena, Ant-v5's options, the
    connection). ``recv()`` waits at most RemoteAnt's ``timeout`` for each answer."""

    def __init__(self, num_envs: int = 2, batch_size: int | None = None,
                 max_episode_steps: int = 1000, **kwargs):
        batch_size = num_envs if batch_size is None else batch_size
        if not 1 <= batch_size <= num_envs:
            raise ValueError(f"batch_size must be 1 to num_envs ({num_envs}), got {batch_size}")
        self.envs: list[RemoteAnt] = []
        try:
            for _ in range(num_envs):
                self.envs.append(RemoteAnt(**kwargs))
        except BaseException:
            self.close()
            raise
        self.num_envs, self.batch_size = num_envs, batch_size
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self._index = {env.id: i for i, env in enumerate(self.envs)}
        self._limit = max_episode_steps
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._needs_reset = np.ones(num_envs, dtype=np.bool_)
        self._actions: list[np.ndarray | None] = [None] * num_envs
        self._pending = 0
        self._done: deque = deque()
        first = self.envs[0]
        self._timeout = first._timeout
        self._stream = StreamCall(first._stub.StepPool, first._metadata, "the StepPool call")

    def async_reset(self, seed: int | list[int] | None = None) -> None:
        """Resets every environment (``i`` seeded ``seed + i``, or ``seed[i]``); their first
        observations come from ``recv()``."""
        seeds = ([None] * self.num_envs if seed is None
                 else [seed + i for i in range(self.num_envs)] if isinstance(seed, int)
                 else list(seed))
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed: {len(seeds)} seeds for {self.num_envs} environments")
        work = []
        for i, (env, s) in enumerate(zip(self.envs, seeds)):
            gymnasium.Env.reset(env, seed=s)  # seeds its np_random, as RemoteAnt.reset does
            work.append(self._reset_work(i))
        self._send(work)

    def reset(self, seed: int | list[int] | None = None):
        """Every environment's first observation and info, in environment order."""
        self.async_reset(seed)
        obs, _, _, _, info = self._collect(self.num_envs)
        order = np.argsort(info["env_id"])
        return obs[order], {k: v[order] for k, v in info.items()}

    def send(self, actions, env_id=None) -> None:
        """Starts a step of each environment ``env_id[k]`` with ``actions[k]`` (default: the
        first ``len(actions)`` environments) and returns at once."""
        actions = np.asarray(actions)
        env_id = np.arange(len(actions)) if env_id is None else np.asarray(env_id)
        if len(env_id) != len(actions):
            raise ValueError(f"{len(actions)} actions for {len(env_id)} env_ids")
        work = []
        for a, i in zip(actions, env_id):
            i = int(i)
            if not 0 <= i < self.num_envs:
                raise ValueError(f"env_id {i} is not one of 0..{self.num_envs - 1}")
            if self._needs_reset[i]:
                work.append(self._reset_work(i))
            else:
                values = checked_action(self.envs[i], a).tolist()
                # Kept in its own dtype: Ant-v5's control cost is taken in it.
                self._actions[i] = a
                work.append(pb.PoolWork(id=self.envs[i].id, action=pb.Action(values=values)))
        self._send(work)

    def recv(self):
        """The next ``batch_size`` environments to finish: observations, rewards, terminated,
        truncated and ``info`` (``env_id``, ``elapsed_step``), as arrays in finishing order."""
        return self._collect(self.batch_size)

    def step(self, actions, env_id=None):
        """``send`` then ``recv``: the synchronous form."""
        self.send(actions, env_id)
        return self.recv()

    def close(self) -> None:
        if getattr(self, "_stream", None) is not None:
            self._stream.close()
            self._stream = None
        for env in self.envs:
            env.close()

    def _reset_work(self, i: int) -> pb.PoolWork:
        return pb.PoolWork(id=self.envs[i].id, reset=self.envs[i].reset_request())

    def _send(self, work: list) -> None:
        if self._stream is None:
            raise RuntimeError("the pool is closed")
        self._stream.send(pb.StepPoolRequest(work=work))
        self._pending += len(work)

    def _collect(self, n: int):
        if n > self._pending + len(self._done):
            raise RuntimeError(f"recv() of {n} environments, but only "
                               f"{self._pending + len(self._done)} have work; send() first")
        while len(self._done) < n:
            answer = self._stream.receive(self._timeout)
            self._pending -= len(answer.done)
            self._done.extend(answer.done)
        obs = np.zeros((n,) + self.single_observation_space.shape)
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=np.bool_)
        truncated = np.zeros(n, dtype=np.bool_)
        env_ids = np.zeros(n, dtype=np.int64)
        for k in range(n):
            done = self._done.popleft()
            i = env_ids[k] = self._index[done.id]
            env = self.envs[i]
            if done.HasField("state"):
                obs[k], _ = env.reset_answer(done.state)
                self._elapsed[i] = 0
                self._needs_reset[i] = False
            else:
                obs[k], rewards[k], terminated[k], _, _ = step_result(
                    done.transition, self._actions[i], env._ant)
                self._elapsed[i] += 1
                truncated[k] = self._elapsed[i] >= self._limit
                self._needs_reset[i] = terminated[k] or truncated[k]
        info = {"env_id": env_ids, "elapsed_step": self._elapsed[env_ids].copy()}
        return obs, rewards, terminated, truncated, info
