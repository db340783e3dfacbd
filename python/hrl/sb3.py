"""``RemoteVecEnv``: a Stable-Baselines3 ``VecEnv`` of RemoteAnts, stepped together.

Every ``step`` is one StepEnvironments call, which steps all the environments in parallel on
the server. It keeps ``DummyVecEnv``'s semantics over ``gymnasium.make("hrl/RemoteAnt-v0")``
(and so over ``gymnasium.make("Ant-v5")``): sub-env ``i`` seeded ``seed + i`` by
``VecEnv.seed``, float32 rewards, ``dones`` for terminated or truncated, an episode ended
after ``max_episode_steps``, ``infos[i]["TimeLimit.truncated"]`` and
``infos[i]["terminal_observation"]``, and an automatic reset after every end::

    from stable_baselines3 import SAC
    from hrl.sb3 import RemoteVecEnv

    env = RemoteVecEnv(num_envs=2, address="127.0.0.1:50051")
    SAC("MlpPolicy", env, seed=0).learn(10_000)

Importing this module needs ``stable-baselines3`` (``pip install stable-baselines3``); the rest
of ``hrl`` does not.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from hrl.gym import RemoteAnt, step_together


class RemoteVecEnv(VecEnv):
    """``num_envs`` :class:`hrl.gym.RemoteAnt` environments as one SB3 ``VecEnv``. Every
    other keyword argument is RemoteAnt's (the address, the arena, Ant-v5's options, the
    connection, rendering)."""

    def __init__(self, num_envs: int = 2, max_episode_steps: int = 1000, **kwargs):
        self.envs: list[RemoteAnt] = []
        try:
            for _ in range(num_envs):
                self.envs.append(RemoteAnt(**kwargs))
        except BaseException:
            self.close()
            raise
        first = self.envs[0]
        super().__init__(num_envs, first.observation_space, first.action_space)
        self.render_mode = first.render_mode
        self.metadata = first.metadata
        self._limit = max_episode_steps
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = np.zeros((self.num_envs,) + self.observation_space.shape)
        for i, env in enumerate(self.envs):
            options = {"options": self._options[i]} if self._options[i] else {}
            obs[i], self.reset_infos[i] = env.reset(seed=self._seeds[i], **options)
        self._elapsed[:] = 0
        # As every VecEnv: seeds and options are used once.
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions) first")
        actions, self._actions = self._actions, None
        results = step_together(self.envs, actions, list(range(self.num_envs)))
        obs = np.zeros((self.num_envs,) + self.observation_space.shape)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = []
        for i, env in enumerate(self.envs):
            obs[i], rewards[i], terminated, _, info = results[i]
            self._elapsed[i] += 1
            truncated = bool(self._elapsed[i] >= self._limit)
            dones[i] = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if dones[i]:
                info["terminal_observation"] = obs[i].copy()
                obs[i], self.reset_infos[i] = env.reset()
                self._elapsed[i] = 0
            infos.append(info)
        return obs, rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self):
        return [env.render() for env in self.envs]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for i in self._get_indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        return [getattr(self.envs[i], method_name)(*method_args, **method_kwargs)
                for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        # The environments are RemoteAnts themselves, wrapped in nothing.
        return [False for _ in self._get_indices(indices)]
