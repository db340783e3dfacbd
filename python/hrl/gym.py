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

import os
import queue
import threading
import weakref

import grpc
import numpy as np
import gymnasium
import gymnasium.vector
from gymnasium import spaces

from hrl.connection import default_lease, open_channel
from hrl.v1 import environment_pb2 as pb
from hrl.v1 import environment_pb2_grpc as pb_grpc

# Where RemoteAnt looks for the server when neither `address` nor $HRL_ADDRESS says.
DEFAULT_ADDRESS = "127.0.0.1:50051"
# The model's initial qpos / qvel (torso at 0.75 m, upright, joints at 0; at rest).
INIT_QPOS = np.array([0.0, 0.0, 0.75, 1.0] + [0.0] * 11)
INIT_QVEL = np.zeros(14)
# s^l's first 27 values are qpos[2:] and qvel; the contact forces follow.
N_POS_VEL = 27
N_CFRC = 78
WORLD_CFRC = np.zeros(6)


def checked_action(env: "RemoteAnt", action) -> np.ndarray:
    """`action` as float64 values, or a ValueError saying what is wrong with it."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != env.action_space.shape:
        raise ValueError(f"action has shape {a.shape}, expected {env.action_space.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action has a non-finite value: {a.tolist()}")
    return a


def rpc_error(e: grpc.RpcError, what: str) -> Exception:
    """The Python exception for a failed call: ValueError for a bad request, ConnectionError
    when the server is gone or did not answer in time, else RuntimeError."""
    code = e.code()
    if code == grpc.StatusCode.INVALID_ARGUMENT:
        return ValueError(e.details())
    if code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED):
        return ConnectionError(f"hrl-server {what}: {code.name}: {e.details()}")
    return RuntimeError(f"hrl-server: {code.name}: {e.details()}")


def position_info(qpos_xy) -> dict:
    """Ant-v5's position keys of ``info`` (its distance is from the world's origin, also in a
    maze that starts elsewhere)."""
    x, y = float(qpos_xy[0]), float(qpos_xy[1])
    return {
        "x_position": x,
        "y_position": y,
        "distance_from_origin": float(np.linalg.norm(np.array([x, y]))),
    }


class AntV5Options:
    """Ant-v5's keyword arguments that the client applies: the reward's weights, what the
    observation holds, termination and the reset noise. (``healthy_z_range`` and
    ``contact_force_range`` go to the server, which applies them.)"""

    def __init__(self, forward_reward_weight: float = 1.0, ctrl_cost_weight: float = 0.5,
                 contact_cost_weight: float = 5e-4, healthy_reward: float = 1.0,
                 terminate_when_unhealthy: bool = True, reset_noise_scale: float = 0.1,
                 exclude_current_positions_from_observation: bool = True,
                 include_cfrc_ext_in_observation: bool = True):
        self.forward_reward_weight = forward_reward_weight
        self.ctrl_cost_weight = ctrl_cost_weight
        self.contact_cost_weight = contact_cost_weight
        self.healthy_reward = healthy_reward
        self.terminate_when_unhealthy = terminate_when_unhealthy
        self.reset_noise_scale = reset_noise_scale
        self.exclude_positions = exclude_current_positions_from_observation
        self.include_cfrc = include_cfrc_ext_in_observation

    def observation(self, o) -> np.ndarray:
        """Ant-v5's observation from the server's: qpos[2:] ++ qvel (++ clipped cfrc_ext),
        with qpos[:2] in front unless current positions are excluded."""
        low = np.array(o.low, dtype=np.float64)
        if self.exclude_positions:
            return low
        return np.concatenate([np.array(o.high, dtype=np.float64), low])


DEFAULT_OPTIONS = AntV5Options()


def step_result(t, action, options: AntV5Options = DEFAULT_OPTIONS):
    """Gymnasium's step tuple (without truncation) from a server transition for `action`, with
    Ant-v5's ``info``: positions, velocities and the reward's terms, under ``options``."""
    obs = options.observation(t.observation)
    terms = dict(t.reward_terms)
    info = position_info(t.observation.high)
    x_velocity = terms.pop("x_velocity", 0.0)
    info["x_velocity"] = x_velocity
    info["y_velocity"] = terms.pop("y_velocity", 0.0)
    contact_squared = np.float64(terms.pop("contact_forces_squared", 0.0))
    if options.include_cfrc:
        # The same sum from the observation's clipped forces, in numpy's order as Ant-v5 takes
        # it (over every body's row, the world's zeros first): the server's own sum can differ
        # in its last bit.
        contact_squared = np.sum(np.square(np.concatenate((WORLD_CFRC, obs[-N_CFRC:]))))
    # Ant-v5's _get_rew, operation for operation: the server sends float64 terms, the control
    # cost is taken in the action's own dtype (float32 for its action space), and the sums go
    # in Ant-v5's order, so the reward is Ant-v5's to the last bit.
    forward = np.float64(x_velocity) * options.forward_reward_weight
    survive = np.float64(terms["reward_survive"]) * options.healthy_reward
    ctrl_cost = options.ctrl_cost_weight * np.sum(np.square(action))
    contact_cost = options.contact_cost_weight * contact_squared
    reward = (forward + survive) - (ctrl_cost + contact_cost)
    info["reward_forward"] = float(forward)
    info["reward_ctrl"] = -float(ctrl_cost)
    info["reward_contact"] = -float(contact_cost)
    info["reward_survive"] = float(survive)
    terminated = bool(t.terminated) and options.terminate_when_unhealthy
    return obs, float(reward), terminated, False, info


def _delete_environment(stub, channel, env_id: str, metadata, timeout: float) -> None:
    """Deletes a RemoteAnt's server environment and closes its channel: at ``close()``, when the
    object is garbage collected, or at interpreter exit, whichever comes first."""
    try:
        stub.DeleteEnvironment(pb.DeleteEnvironmentRequest(id=env_id), timeout=timeout,
                               metadata=metadata)
    except grpc.RpcError:
        pass  # the server may be gone already; its idle limit frees the environment then
    channel.close()


def render_frame(env: "RemoteAnt", goal=None):
    """A frame of ``env`` as Gymnasium returns one: H x W x 3 uint8 for ``rgb_array``, H x W
    float32 metres for ``depth_array``; None (with Gymnasium's warning) without a render mode.
    ``goal`` (x, y), when given, is drawn as a ball."""
    if env.render_mode is None:
        gymnasium.logger.warn(
            "You are calling render method without specifying any render mode. "
            'You can specify the render_mode at initialization, e.g. RemoteAnt(render_mode="rgb_array")'
        )
        return None
    depth = env.render_mode == "depth_array"
    frame = env._call(
        env._stub.RenderEnvironment,
        pb.RenderEnvironmentRequest(id=env.id, camera=env.camera, width=env.width,
                                    height=env.height, format=pb.FRAME_FORMAT_RGB8, depth=depth,
                                    goal=[] if goal is None else [float(v) for v in goal]),
    )
    if depth:
        return np.frombuffer(frame.depth, dtype="<f4").reshape(frame.height, frame.width)
    return np.frombuffer(frame.data, dtype=np.uint8).reshape(frame.height, frame.width, 3)


class StreamCall:
    """A long-lived bidirectional call used from one thread: ``send`` queues a request, and
    ``receive`` waits at most ``timeout`` seconds for the next answer, which a reader thread
    hands over (grpcio's streams have no per-message deadline of their own)."""

    def __init__(self, method, metadata, what: str):
        self._what = what
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._answers: queue.SimpleQueue = queue.SimpleQueue()

        def messages():
            while (m := self._requests.get()) is not None:
                yield m

        self._call = method(messages(), metadata=metadata)

        def read():
            try:
                for response in self._call:
                    self._answers.put(response)
            except grpc.RpcError as e:
                self._answers.put(e)
            self._answers.put(None)

        threading.Thread(target=read, name=f"hrl: {what}", daemon=True).start()

    def send(self, request) -> None:
        self._requests.put(request)

    def receive(self, timeout: float):
        """The next answer; ConnectionError when none comes within ``timeout`` or the call
        ended, and the call's own error when it failed."""
        try:
            answer = self._answers.get(timeout=timeout)
        except queue.Empty:
            raise ConnectionError(
                f"hrl-server did not answer on {self._what} within {timeout} s") from None
        if isinstance(answer, grpc.RpcError):
            raise rpc_error(answer, f"ended {self._what}") from answer
        if answer is None:
            raise ConnectionError(f"hrl-server closed {self._what}")
        return answer

    def close(self) -> None:
        self._requests.put(None)
        self._call.cancel()


def box(space) -> spaces.Box:
    """The Gymnasium Box of a server Space, its bounds in its own dtype (no precision warning)."""
    dtype = np.dtype(space.dtype)
    return spaces.Box(np.array(space.low, dtype=dtype), np.array(space.high, dtype=dtype),
                      shape=tuple(space.shape), dtype=dtype)


class RemoteAnt(gymnasium.Env):
    """Gymnasium Ant-v5 on an hrl-server (``address``: ``HOST:PORT`` or ``unix:/path``; by
    default ``$HRL_ADDRESS``, else ``127.0.0.1:50051``, so that scripts which only call
    ``gym.make(env_id)``, such as CleanRL's, reach the server with ``--env-id
    hrl:hrl/RemoteAnt-v0``).

    ``arena``: a built-in arena's name (``hrl env arenas``) or any ``ArenaSpec`` of
    ``hrl.v1.environment_pb2`` (a maze map, a list of walls). Mazes reset around their start,
    as free space resets around the origin (``init_qpos``, as in Gymnasium's MuJoCo envs).
    ``lease`` (default ``$HRL_LEASE`` or one per process), ``token`` (default
    ``$HRL_TOKEN``), ``root_certificates`` and ``credentials``: see :mod:`hrl.connection`.
    Every call, each step of the stream included, has ``timeout`` seconds: a dead or frozen
    server raises ``ConnectionError``.

    Ant-v5's keyword arguments (``forward_reward_weight``, ``ctrl_cost_weight``,
    ``contact_cost_weight``, ``healthy_reward``, ``terminate_when_unhealthy``,
    ``healthy_z_range``, ``contact_force_range``, ``reset_noise_scale``,
    ``exclude_current_positions_from_observation``, ``include_cfrc_ext_in_observation``) have
    Ant-v5's meaning; ``gear=30`` is the paper's weaker ant. ``xml_file`` and ``frame_skip``
    cannot change: the server's model is its own.

    ``render_mode`` is None, ``"rgb_array"`` or ``"depth_array"``; frames are ``width`` x
    ``height`` pixels from ``camera``: ``"gymnasium"`` (Ant-v5's own), ``"track"`` (follows
    the torso), ``"top"`` (the whole arena from above) or a camera of the model."""

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 20}

    def __init__(self, address: str | None = None, arena: str | pb.ArenaSpec = "free",
                 timeout: float = 30.0,
                 render_mode: str | None = None, width: int = 480, height: int = 480,
                 camera: str = "gymnasium", token: str | None = None,
                 root_certificates: bytes | str | None = None,
                 credentials: grpc.ChannelCredentials | None = None, lease: str | None = None,
                 gear: int = 150,
                 xml_file: str | None = None, frame_skip: int = 5,
                 default_camera_config: dict | None = None,
                 forward_reward_weight: float = 1.0, ctrl_cost_weight: float = 0.5,
                 contact_cost_weight: float = 5e-4, healthy_reward: float = 1.0,
                 main_body: int | str = 1, terminate_when_unhealthy: bool = True,
                 healthy_z_range: tuple[float, float] = (0.2, 1.0),
                 contact_force_range: tuple[float, float] = (-1.0, 1.0),
                 reset_noise_scale: float = 0.1,
                 exclude_current_positions_from_observation: bool = True,
                 include_cfrc_ext_in_observation: bool = True):
        # Ant-v5's keyword arguments keep Ant-v5's meaning; the model is the server's own
        # (equal to Ant-v5's, or its gear-30 variant with gear=30).
        if xml_file is not None:
            raise ValueError("xml_file: the server simulates its own Ant model (equal to Ant-v5's); "
                             "leave xml_file out, and pass gear=30 for the gear-30 model")
        if frame_skip != 5:
            raise ValueError(f"frame_skip: the server steps 5 MuJoCo steps per action, got {frame_skip}")
        if main_body not in (1, "torso"):
            raise ValueError(f"main_body: the torso (1) is the only main body, got {main_body!r}")
        if default_camera_config not in (None, {"distance": 4.0}):
            raise ValueError("default_camera_config: the `gymnasium` camera is Ant-v5's default; "
                             "pick another view with camera='track' or 'top'")
        self._ant = AntV5Options(
            forward_reward_weight, ctrl_cost_weight, contact_cost_weight, healthy_reward,
            terminate_when_unhealthy, reset_noise_scale,
            exclude_current_positions_from_observation, include_cfrc_ext_in_observation)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']} (or None)"
            )
        self.render_mode = render_mode
        self.width, self.height, self.camera = width, height, camera
        address = address or os.environ.get("HRL_ADDRESS") or DEFAULT_ADDRESS
        self._channel, self._metadata = open_channel(address, token, root_certificates, credentials)
        self._stub = pb_grpc.EnvironmentServiceStub(self._channel)
        self._timeout = timeout
        try:
            env = self._stub.CreateEnvironment(
                pb.CreateEnvironmentRequest(
                    arena=pb.ArenaSpec(builtin=arena) if isinstance(arena, str) else arena,
                    gear=gear,
                    contact_forces=include_cfrc_ext_in_observation,
                    fall_handling=pb.FALL_HANDLING_TERMINATE,
                    health_rule=pb.HEALTH_RULE_GYMNASIUM,
                    reward=pb.REWARD_KIND_ANT_V5,
                    healthy_z_range=list(healthy_z_range),
                    contact_force_range=list(contact_force_range),
                    lease=lease or default_lease(),
                ),
                timeout=timeout,
                metadata=self._metadata,
            )
        except grpc.RpcError as e:
            self._channel.close()
            self._channel = None
            if e.code() == grpc.StatusCode.INVALID_ARGUMENT:
                raise ValueError(e.details()) from e
            hint = {
                grpc.StatusCode.UNAVAILABLE: f" (is the server running? `hrl-server --listen {address}`)",
                grpc.StatusCode.DEADLINE_EXCEEDED: f" (no answer within {timeout} s)",
                grpc.StatusCode.UNAUTHENTICATED: " (pass token=... or set HRL_TOKEN)",
            }.get(e.code(), "")
            raise ConnectionError(
                f"cannot create an environment on hrl-server at {address}: {e.code().name}: "
                f"{e.details()}{hint}"
            ) from e
        self.id = env.id
        self.dt = env.dt
        # Not a method of self: the finalizer must not keep self alive.
        self._finalizer = weakref.finalize(self, _delete_environment, self._stub, self._channel,
                                           env.id, self._metadata, timeout)
        # Where the arena starts: resets add Ant-v5's noise around it (AntMaze moves it).
        self.init_qpos = INIT_QPOS.copy()
        self.init_qpos[:2] = [env.start_x, env.start_y]
        # Steps go through one long-lived StepStream call, opened at the first step.
        self._stream: StreamCall | None = None
        self.observation_space = box(env.observation_space)
        if not exclude_current_positions_from_observation:
            n = self.observation_space.shape[0] + 2
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.action_space = box(env.action_space)

    def _call(self, method, request):
        try:
            return method(request, timeout=self._timeout, metadata=self._metadata)
        except grpc.RpcError as e:
            raise rpc_error(e, f"did not answer {type(request).__name__}") from e

    def _stream_step(self, request):
        if self._stream is None:
            self._stream = StreamCall(self._stub.StepStream, self._metadata,
                                      f"the step stream of {self.id}")
        self._stream.send(request)
        try:
            return self._stream.receive(self._timeout).transition
        except Exception:
            self._end_stream()
            raise

    def _end_stream(self):
        if self._stream is not None:
            self._stream.close()
        self._stream = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        state = self._call(self._stub.ResetEnvironment, self.reset_request())
        return self.reset_answer(state)

    def reset_request(self) -> pb.ResetEnvironmentRequest:
        """The reset Ant-v5's reset_model would make: uniform qpos noise and normal qvel noise
        around ``init_qpos``, drawn from ``np_random``, as an exact state."""
        s = self._ant.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(low=-s, high=s, size=INIT_QPOS.shape)
        qvel = INIT_QVEL + s * self.np_random.standard_normal(INIT_QVEL.shape)
        return pb.ResetEnvironmentRequest(id=self.id, qpos=qpos.tolist(), qvel=qvel.tolist())

    def reset_answer(self, state: pb.EnvironmentState):
        """Gymnasium's ``(obs, info)`` for the state a reset reached."""
        obs = self._ant.observation(state.observation)
        # Gymnasium has not run mj_rnePostConstraint at reset: its contact forces read 0 there.
        if self._ant.include_cfrc:
            obs[N_POS_VEL + (0 if self._ant.exclude_positions else 2):] = 0.0
        return obs, position_info(state.observation.high)

    def step(self, action):
        a = checked_action(self, action)
        t = self._stream_step(pb.StepStreamRequest(id=self.id, action=pb.Action(values=a.tolist())))
        return step_result(t, action, self._ant)

    def render(self):
        return render_frame(self)

    def close(self):
        if getattr(self, "_channel", None) is None:
            return
        self._end_stream()
        self._finalizer()
        self._channel = None


def step_together(envs: list[RemoteAnt], actions, indices: list[int]) -> dict[int, tuple]:
    """Steps ``envs[i]`` by ``actions[i]`` for each ``i`` in ``indices``, all in one
    StepEnvironments call (in parallel on the server); Gymnasium's step tuple for each
    (``truncated`` is left to the caller's time limit)."""
    if not indices:
        return {}
    request = pb.StepEnvironmentsRequest(steps=[
        pb.EnvironmentAction(
            id=envs[i].id,
            action=pb.Action(values=checked_action(envs[i], actions[i]).tolist()),
        )
        for i in indices
    ])
    first = envs[indices[0]]
    try:
        transitions = first._stub.StepEnvironments(
            request, timeout=first._timeout, metadata=first._metadata).transitions
    except grpc.RpcError as e:
        raise rpc_error(e, "did not step the environments") from e
    return {i: step_result(t, actions[i], envs[i]._ant) for i, t in zip(indices, transitions)}


class RemoteAntVector(gymnasium.vector.VectorEnv):
    """``num_envs`` RemoteAnts stepped by one StepEnvironments call (in parallel on the
    server), with ``gymnasium.vector.SyncVectorEnv``'s semantics: sub-env ``i`` seeded
    ``seed + i``, each truncated after ``max_episode_steps``, Gymnasium's vector ``info``
    (arrays with ``_key`` masks) and either autoreset mode (``autoreset_mode``: NEXT_STEP, the
    default, or SAME_STEP, which puts ``final_obs`` and ``final_info`` in ``info``). Every
    other keyword argument is :class:`RemoteAnt`'s (the arena, Ant-v5's options, the
    connection, rendering). It is ``hrl/RemoteAnt-v0``'s vector entry point:
    ``gym.make_vec("hrl/RemoteAnt-v0", num_envs=4, arena="cross")``."""

    metadata = {
        "autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP,
        "render_modes": ["rgb_array", "depth_array"],
        "render_fps": 20,
    }

    def __init__(self, num_envs: int = 2, max_episode_steps: int = 1000,
                 autoreset_mode: gymnasium.vector.AutoresetMode | str =
                 gymnasium.vector.AutoresetMode.NEXT_STEP, **kwargs):
        mode = gymnasium.vector.AutoresetMode(autoreset_mode)
        if mode not in (gymnasium.vector.AutoresetMode.NEXT_STEP,
                        gymnasium.vector.AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode: NEXT_STEP or SAME_STEP, got {mode}")
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.envs: list[RemoteAnt] = []
        try:
            for _ in range(num_envs):
                self.envs.append(RemoteAnt(**kwargs))
        except BaseException:
            for env in self.envs:
                env.close()
            raise
        self.render_mode = kwargs.get("render_mode")
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._limit = max_episode_steps
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)

    def reset(self, *, seed=None, options=None):
        # As SyncVectorEnv: an int seeds sub-env i with seed + i; a list gives each its own.
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: {len(seeds)} seeds for {self.num_envs} environments")
        obs = np.zeros((self.num_envs,) + self.single_observation_space.shape)
        infos: dict = {}
        for i, (env, s) in enumerate(zip(self.envs, seeds)):
            obs[i], info = env.reset(seed=s, options=options)
            infos = self._add_info(infos, info, i)
        self._elapsed[:] = 0
        self._autoreset[:] = False
        return obs, infos

    def step(self, actions):
        actions = np.asarray(actions)
        stepping = [i for i in range(self.num_envs) if not self._autoreset[i]]
        results = step_together(self.envs, actions, stepping)
        obs = np.zeros((self.num_envs,) + self.single_observation_space.shape)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=np.bool_)
        truncated = np.zeros(self.num_envs, dtype=np.bool_)
        infos: dict = {}
        for i, env in enumerate(self.envs):
            if self._autoreset[i]:  # NEXT_STEP: this step only resets
                obs[i], info = env.reset()
                self._elapsed[i] = 0
            else:
                obs[i], rewards[i], terminated[i], _, info = results[i]
                self._elapsed[i] += 1
                truncated[i] = self._elapsed[i] >= self._limit
                if self.autoreset_mode == gymnasium.vector.AutoresetMode.SAME_STEP and (
                        terminated[i] or truncated[i]):
                    infos = self._add_info(infos, {"final_obs": obs[i].copy(),
                                                   "final_info": info}, i)
                    obs[i], info = env.reset()
                    self._elapsed[i] = 0
            infos = self._add_info(infos, info, i)
        if self.autoreset_mode == gymnasium.vector.AutoresetMode.NEXT_STEP:
            self._autoreset = terminated | truncated
        return obs, rewards, terminated, truncated, infos

    def render(self):
        """One frame per sub-environment, as ``SyncVectorEnv.render()`` returns them."""
        if self.render_mode is None:
            return render_frame(self.envs[0])
        return tuple(env.render() for env in self.envs)

    def close_extras(self, **kwargs):
        for env in self.envs:
            env.close()
