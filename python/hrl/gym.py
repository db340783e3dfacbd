"""``RemoteAnt``: Gymnasium Ant-v5 run by hrl-server, step for step equal to a local Ant-v5.

The server steps its MuJoCo Ant (the same model and integrator as Ant-v5) with Gymnasium's
semantics: falls end the episode (``FALL_HANDLING_TERMINATE``), Ant-v5's health test
(``HEALTH_RULE_GYMNASIUM``) and reward (``REWARD_KIND_ANT_V5``), contact forces in the
observation (105 values). Resets draw Ant-v5's noise here, with this env's ``np_random``, and
send the exact state, so the same seed gives the same episode as ``gymnasium.make("Ant-v5")``.

``render_mode="rgb_array"`` (or ``"depth_array"``) renders on the server (MuJoCo's renderer,
headless on EGL) with Ant-v5's camera by default, so ``render()`` gives the frame Ant-v5's
``render()`` would, and ``gymnasium.wrappers.RecordVideo`` works over it.
"""

from __future__ import annotations

import queue

import grpc
import numpy as np
import gymnasium
import gymnasium.vector
from gymnasium import spaces

from hrl.v1 import environment_pb2 as pb
from hrl.v1 import environment_pb2_grpc as pb_grpc

# Ant-v5's reset_noise_scale, and the model's initial qpos / qvel (torso at 0.75 m, upright,
# joints at 0; at rest).
RESET_NOISE_SCALE = 0.1
INIT_QPOS = np.array([0.0, 0.0, 0.75, 1.0] + [0.0] * 11)
INIT_QVEL = np.zeros(14)
# s^l's first 27 values are qpos[2:] and qvel; the contact forces follow.
N_POS_VEL = 27


def checked_action(env: "RemoteAnt", action) -> np.ndarray:
    """`action` as float64 values, or a ValueError saying what is wrong with it."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != env.action_space.shape:
        raise ValueError(f"action has shape {a.shape}, expected {env.action_space.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action has a non-finite value: {a.tolist()}")
    return a


def step_result(t, action):
    """Gymnasium's step tuple (without truncation) from a server transition for `action`."""
    obs = np.array(t.observation.low, dtype=np.float64)
    info = dict(t.reward_terms)
    # The server's terms are float64. Ant-v5 takes the control cost in the action's own dtype
    # (float32 for its action space) and sums in this order: done the same way here, the
    # reward is Ant-v5's to the last bit.
    ctrl_cost = 0.5 * np.sum(np.square(action))
    contact_cost = np.float64(-info["reward_contact"])
    forward, survive = np.float64(info["reward_forward"]), np.float64(info["reward_survive"])
    reward = (forward + survive) - (ctrl_cost + contact_cost)
    info["reward_ctrl"] = -float(ctrl_cost)
    return obs, float(reward), bool(t.terminated), False, info


def render_frame(stub, env_id: str, render_mode: str | None, width: int, height: int,
                 camera: str, timeout: float):
    """A frame of `env_id` as Gymnasium returns one: H x W x 3 uint8 for ``rgb_array``, H x W
    float32 metres for ``depth_array``; None (with Gymnasium's warning) without a render mode."""
    if render_mode is None:
        gymnasium.logger.warn(
            "You are calling render method without specifying any render mode. "
            'You can specify the render_mode at initialization, e.g. RemoteAnt(render_mode="rgb_array")'
        )
        return None
    depth = render_mode == "depth_array"
    try:
        frame = stub.RenderEnvironment(
            pb.RenderEnvironmentRequest(id=env_id, camera=camera, width=width, height=height,
                                        format=pb.FRAME_FORMAT_RGB8, depth=depth),
            timeout=timeout,
        )
    except grpc.RpcError as e:
        if e.code() == grpc.StatusCode.INVALID_ARGUMENT:
            raise ValueError(e.details()) from e
        raise RuntimeError(f"hrl-server: {e.code().name}: {e.details()}") from e
    if depth:
        return np.frombuffer(frame.depth, dtype="<f4").reshape(frame.height, frame.width)
    return np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.width, 3)


class RemoteAnt(gymnasium.Env):
    """Gymnasium Ant-v5 on an hrl-server (``address``: ``HOST:PORT``).

    ``render_mode`` is None, ``"rgb_array"`` or ``"depth_array"``; frames are ``width`` x
    ``height`` pixels from ``camera``: ``"gymnasium"`` (Ant-v5's own), ``"track"`` (follows
    the torso), ``"top"`` (the whole arena from above) or a camera of the model."""

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 20}

    def __init__(self, address: str = "127.0.0.1:50051", arena: str = "free", timeout: float = 30.0,
                 render_mode: str | None = None, width: int = 480, height: int = 480,
                 camera: str = "gymnasium"):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']} (or None)"
            )
        self.render_mode = render_mode
        self.width, self.height, self.camera = width, height, camera
        self._channel = grpc.insecure_channel(address)
        self._stub = pb_grpc.EnvironmentServiceStub(self._channel)
        self._timeout = timeout
        try:
            env = self._stub.CreateEnvironment(
                pb.CreateEnvironmentRequest(
                    arena=pb.ArenaSpec(builtin=arena),
                    gear=150,
                    contact_forces=True,
                    fall_handling=pb.FALL_HANDLING_TERMINATE,
                    health_rule=pb.HEALTH_RULE_GYMNASIUM,
                    reward=pb.REWARD_KIND_ANT_V5,
                ),
                timeout=timeout,
            )
        except grpc.RpcError as e:
            self._channel.close()
            raise ConnectionError(
                f"cannot create an environment on hrl-server at {address}: {e.code().name}: "
                f"{e.details()} (is the server running? `hrl-server --listen {address}`)"
            ) from e
        self.id = env.id
        self.dt = env.dt
        # Steps go through one long-lived StepStream call, opened at the first step.
        self._requests: queue.SimpleQueue | None = None
        self._responses = None
        obs, act = env.observation_space, env.action_space
        self.observation_space = spaces.Box(
            np.array(obs.low), np.array(obs.high), shape=tuple(obs.shape), dtype=np.dtype(obs.dtype)
        )
        self.action_space = spaces.Box(
            np.array(act.low), np.array(act.high), shape=tuple(act.shape), dtype=np.dtype(act.dtype)
        )

    def _call(self, method, request):
        try:
            return method(request, timeout=self._timeout)
        except grpc.RpcError as e:
            if e.code() == grpc.StatusCode.INVALID_ARGUMENT:
                raise ValueError(e.details()) from e
            raise RuntimeError(f"hrl-server: {e.code().name}: {e.details()}") from e

    def _stream_step(self, request):
        if self._responses is None:
            requests = queue.SimpleQueue()

            def messages():
                while (m := requests.get()) is not None:
                    yield m

            self._requests, self._responses = requests, self._stub.StepStream(messages())
        self._requests.put(request)
        try:
            return next(self._responses).transition
        except grpc.RpcError as e:
            self._end_stream()
            if e.code() == grpc.StatusCode.INVALID_ARGUMENT:
                raise ValueError(e.details()) from e
            raise RuntimeError(f"hrl-server: {e.code().name}: {e.details()}") from e

    def _end_stream(self):
        if self._requests is not None:
            self._requests.put(None)
        if self._responses is not None:
            self._responses.cancel()
        self._requests, self._responses = None, None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # Ant-v5's reset_model: uniform qpos noise, normal qvel noise, from np_random.
        s = RESET_NOISE_SCALE
        qpos = INIT_QPOS + self.np_random.uniform(low=-s, high=s, size=INIT_QPOS.shape)
        qvel = INIT_QVEL + s * self.np_random.standard_normal(INIT_QVEL.shape)
        state = self._call(
            self._stub.ResetEnvironment,
            pb.ResetEnvironmentRequest(id=self.id, qpos=qpos.tolist(), qvel=qvel.tolist()),
        )
        obs = np.array(state.observation.low, dtype=np.float64)
        # Gymnasium has not run mj_rnePostConstraint at reset: its contact forces read 0 there.
        obs[N_POS_VEL:] = 0.0
        return obs, {}

    def step(self, action):
        a = checked_action(self, action)
        t = self._stream_step(pb.StepStreamRequest(id=self.id, action=pb.Action(values=a.tolist())))
        return step_result(t, action)

    def render(self):
        return render_frame(self._stub, self.id, self.render_mode, self.width, self.height,
                            self.camera, self._timeout)

    def close(self):
        if getattr(self, "_channel", None) is None:
            return
        self._end_stream()
        try:
            self._stub.DeleteEnvironment(pb.DeleteEnvironmentRequest(id=self.id), timeout=self._timeout)
        except grpc.RpcError:
            pass  # the server may be gone already
        self._channel.close()
        self._channel = None


class RemoteAntVector(gymnasium.vector.VectorEnv):
    """``num_envs`` RemoteAnts stepped by one StepEnvironments call (in parallel on the
    server), with ``gymnasium.vector.SyncVectorEnv``'s semantics: next-step autoreset, sub-env
    ``i`` seeded ``seed + i``, each truncated after ``max_episode_steps``."""

    metadata = {
        "autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array", "depth_array"],
        "render_fps": 20,
    }

    def __init__(self, num_envs: int = 2, address: str = "127.0.0.1:50051",
                 max_episode_steps: int = 1000, timeout: float = 30.0,
                 render_mode: str | None = None, width: int = 480, height: int = 480,
                 camera: str = "gymnasium"):
        self.envs = [
            RemoteAnt(address=address, timeout=timeout, render_mode=render_mode, width=width,
                      height=height, camera=camera)
            for _ in range(num_envs)
        ]
        self.render_mode = render_mode
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._stub = self.envs[0]._stub
        self._timeout = timeout
        self._limit = max_episode_steps
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)

    def reset(self, *, seed=None, options=None):
        seeds = [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)]
        obs = np.stack([env.reset(seed=s)[0] for env, s in zip(self.envs, seeds)])
        self._elapsed[:] = 0
        self._autoreset[:] = False
        return obs, {}

    def step(self, actions):
        actions = np.asarray(actions)
        stepping = [i for i in range(self.num_envs) if not self._autoreset[i]]
        request = pb.StepEnvironmentsRequest(steps=[
            pb.EnvironmentAction(
                id=self.envs[i].id,
                action=pb.Action(values=checked_action(self.envs[i], actions[i]).tolist()),
            )
            for i in stepping
        ])
        transitions = []
        if stepping:
            try:
                transitions = self._stub.StepEnvironments(request, timeout=self._timeout).transitions
            except grpc.RpcError as e:
                if e.code() == grpc.StatusCode.INVALID_ARGUMENT:
                    raise ValueError(e.details()) from e
                raise RuntimeError(f"hrl-server: {e.code().name}: {e.details()}") from e
        obs = np.zeros((self.num_envs,) + self.single_observation_space.shape)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        truncated = np.zeros(self.num_envs, dtype=np.bool_)
        results = dict(zip(stepping, transitions))
        for i in range(self.num_envs):
            if self._autoreset[i]:
                obs[i], _ = self.envs[i].reset()
                self._elapsed[i] = 0
            else:
                obs[i], rewards[i], terminated[i], _, _ = step_result(results[i], actions[i])
                self._elapsed[i] += 1
                truncated[i] = self._elapsed[i] >= self._limit
        self._autoreset = terminated | truncated
        return obs, rewards, terminated, truncated, {}

    def render(self):
        """One frame per sub-environment, as ``SyncVectorEnv.render()`` returns them."""
        if self.render_mode is None:
            return render_frame(None, "", None, 0, 0, "", 0.0)
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs):
        for env in self.envs:
            env.close()
