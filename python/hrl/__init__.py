"""Python client for hrl-server, and its remote MuJoCo Ant as a Gymnasium environment.

``hrl.v1`` holds the gRPC code generated from ``proto/hrl/v1/*.proto`` (committed; the
end-to-end tests check that it is fresh). ``hrl.gym.RemoteAnt`` is a ``gymnasium.Env`` over one
server environment; importing ``hrl`` registers it as ``hrl/RemoteAnt-v0``::

    import gymnasium as gym
    import hrl  # noqa: F401  (registers hrl/RemoteAnt-v0)
    env = gym.make("hrl/RemoteAnt-v0", address="127.0.0.1:50051")
    envs = gym.make_vec("hrl/RemoteAnt-v0", num_envs=4, address="127.0.0.1:50051")

``hrl.maze.RemoteAntMaze`` is Gymnasium-Robotics' AntMaze (v5) on the server, goal-conditioned
(``Dict`` observations, ``compute_reward``); importing ``hrl`` registers every map of theirs::

    env = gym.make("hrl/AntMaze_UMaze-v5", address="127.0.0.1:50051")

``hrl.client.Client`` is a small typed client over every service (environments, libraries,
operations, batches, agents); failed calls raise ``hrl.client.HrlError`` subclasses::

    from hrl import Client
    with Client("127.0.0.1:50051") as c:
        print([lib.id for lib in c.list_libraries()])
"""

import gymnasium

import hrl.maze
from hrl.client import (
    Client,
    DeadlineExceeded,
    FailedPrecondition,
    HrlError,
    InvalidArgument,
    NotFound,
    ResourceExhausted,
    Unauthenticated,
    Unavailable,
)

__all__ = [
    "Client",
    "DeadlineExceeded",
    "FailedPrecondition",
    "HrlError",
    "InvalidArgument",
    "NotFound",
    "ResourceExhausted",
    "Unauthenticated",
    "Unavailable",
]

gymnasium.register(
    id="hrl/RemoteAnt-v0",
    entry_point="hrl.gym:RemoteAnt",
    # gym.make_vec steps every sub-env in one StepEnvironments call.
    vector_entry_point="hrl.gym:RemoteAntVector",
    # Ant-v5's limit: episodes are truncated (not terminated) after 1000 steps.
    max_episode_steps=1000,
)

# Gymnasium-Robotics' AntMaze maps as goal-conditioned envs: hrl/AntMaze_UMaze-v5 and the rest.
hrl.maze.register_all()
