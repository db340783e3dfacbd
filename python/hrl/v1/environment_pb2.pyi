from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class FallHandling(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FALL_HANDLING_UNSPECIFIED: _ClassVar[FallHandling]
    FALL_HANDLING_RECOVER: _ClassVar[FallHandling]
    FALL_HANDLING_TERMINATE: _ClassVar[FallHandling]

class HealthRule(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    HEALTH_RULE_UNSPECIFIED: _ClassVar[HealthRule]
    HEALTH_RULE_PAPER: _ClassVar[HealthRule]
    HEALTH_RULE_GYMNASIUM: _ClassVar[HealthRule]

class RewardKind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    REWARD_KIND_UNSPECIFIED: _ClassVar[RewardKind]
    REWARD_KIND_NONE: _ClassVar[RewardKind]
    REWARD_KIND_ANT_V5: _ClassVar[RewardKind]

class FrameFormat(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    FRAME_FORMAT_PNG: _ClassVar[FrameFormat]
    FRAME_FORMAT_RGB8: _ClassVar[FrameFormat]
FALL_HANDLING_UNSPECIFIED: FallHandling
FALL_HANDLING_RECOVER: FallHandling
FALL_HANDLING_TERMINATE: FallHandling
HEALTH_RULE_UNSPECIFIED: HealthRule
HEALTH_RULE_PAPER: HealthRule
HEALTH_RULE_GYMNASIUM: HealthRule
REWARD_KIND_UNSPECIFIED: RewardKind
REWARD_KIND_NONE: RewardKind
REWARD_KIND_ANT_V5: RewardKind
FRAME_FORMAT_PNG: FrameFormat
FRAME_FORMAT_RGB8: FrameFormat

class ArenaSpec(_message.Message):
    __slots__ = ("builtin", "maze", "walls")
    BUILTIN_FIELD_NUMBER: _ClassVar[int]
    MAZE_FIELD_NUMBER: _ClassVar[int]
    WALLS_FIELD_NUMBER: _ClassVar[int]
    builtin: str
    maze: MazeMap
    walls: WallList
    def __init__(self, builtin: _Optional[str] = ..., maze: _Optional[_Union[MazeMap, _Mapping]] = ..., walls: _Optional[_Union[WallList, _Mapping]] = ...) -> None: ...

class MazeMap(_message.Message):
    __slots__ = ("rows", "scale", "wall_height")
    ROWS_FIELD_NUMBER: _ClassVar[int]
    SCALE_FIELD_NUMBER: _ClassVar[int]
    WALL_HEIGHT_FIELD_NUMBER: _ClassVar[int]
    rows: _containers.RepeatedScalarFieldContainer[str]
    scale: float
    wall_height: float
    def __init__(self, rows: _Optional[_Iterable[str]] = ..., scale: _Optional[float] = ..., wall_height: _Optional[float] = ...) -> None: ...

class WallBox(_message.Message):
    __slots__ = ("center_x", "center_y", "half_x", "half_y", "height")
    CENTER_X_FIELD_NUMBER: _ClassVar[int]
    CENTER_Y_FIELD_NUMBER: _ClassVar[int]
    HALF_X_FIELD_NUMBER: _ClassVar[int]
    HALF_Y_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    center_x: float
    center_y: float
    half_x: float
    half_y: float
    height: float
    def __init__(self, center_x: _Optional[float] = ..., center_y: _Optional[float] = ..., half_x: _Optional[float] = ..., half_y: _Optional[float] = ..., height: _Optional[float] = ...) -> None: ...

class WallList(_message.Message):
    __slots__ = ("walls", "start_x", "start_y")
    WALLS_FIELD_NUMBER: _ClassVar[int]
    START_X_FIELD_NUMBER: _ClassVar[int]
    START_Y_FIELD_NUMBER: _ClassVar[int]
    walls: _containers.RepeatedCompositeFieldContainer[WallBox]
    start_x: float
    start_y: float
    def __init__(self, walls: _Optional[_Iterable[_Union[WallBox, _Mapping]]] = ..., start_x: _Optional[float] = ..., start_y: _Optional[float] = ...) -> None: ...

class CreateEnvironmentRequest(_message.Message):
    __slots__ = ("arena", "gear", "seed", "contact_forces", "fall_handling", "health_rule", "reward", "healthy_z_range", "contact_force_range", "lease")
    ARENA_FIELD_NUMBER: _ClassVar[int]
    GEAR_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    CONTACT_FORCES_FIELD_NUMBER: _ClassVar[int]
    FALL_HANDLING_FIELD_NUMBER: _ClassVar[int]
    HEALTH_RULE_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    HEALTHY_Z_RANGE_FIELD_NUMBER: _ClassVar[int]
    CONTACT_FORCE_RANGE_FIELD_NUMBER: _ClassVar[int]
    LEASE_FIELD_NUMBER: _ClassVar[int]
    arena: ArenaSpec
    gear: int
    seed: int
    contact_forces: bool
    fall_handling: FallHandling
    health_rule: HealthRule
    reward: RewardKind
    healthy_z_range: _containers.RepeatedScalarFieldContainer[float]
    contact_force_range: _containers.RepeatedScalarFieldContainer[float]
    lease: str
    def __init__(self, arena: _Optional[_Union[ArenaSpec, _Mapping]] = ..., gear: _Optional[int] = ..., seed: _Optional[int] = ..., contact_forces: _Optional[bool] = ..., fall_handling: _Optional[_Union[FallHandling, str]] = ..., health_rule: _Optional[_Union[HealthRule, str]] = ..., reward: _Optional[_Union[RewardKind, str]] = ..., healthy_z_range: _Optional[_Iterable[float]] = ..., contact_force_range: _Optional[_Iterable[float]] = ..., lease: _Optional[str] = ...) -> None: ...

class LeaseRequest(_message.Message):
    __slots__ = ("lease",)
    LEASE_FIELD_NUMBER: _ClassVar[int]
    lease: str
    def __init__(self, lease: _Optional[str] = ...) -> None: ...

class LeaseResponse(_message.Message):
    __slots__ = ("lease", "environment_ids", "kept_ids", "idle_secs")
    LEASE_FIELD_NUMBER: _ClassVar[int]
    ENVIRONMENT_IDS_FIELD_NUMBER: _ClassVar[int]
    KEPT_IDS_FIELD_NUMBER: _ClassVar[int]
    IDLE_SECS_FIELD_NUMBER: _ClassVar[int]
    lease: str
    environment_ids: _containers.RepeatedScalarFieldContainer[str]
    kept_ids: _containers.RepeatedScalarFieldContainer[str]
    idle_secs: int
    def __init__(self, lease: _Optional[str] = ..., environment_ids: _Optional[_Iterable[str]] = ..., kept_ids: _Optional[_Iterable[str]] = ..., idle_secs: _Optional[int] = ...) -> None: ...

class Space(_message.Message):
    __slots__ = ("shape", "low", "high", "dtype")
    SHAPE_FIELD_NUMBER: _ClassVar[int]
    LOW_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    DTYPE_FIELD_NUMBER: _ClassVar[int]
    shape: _containers.RepeatedScalarFieldContainer[int]
    low: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    dtype: str
    def __init__(self, shape: _Optional[_Iterable[int]] = ..., low: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ..., dtype: _Optional[str] = ...) -> None: ...

class StateLayout(_message.Message):
    __slots__ = ("low", "mid", "high", "action_dim", "nq", "nv")
    LOW_FIELD_NUMBER: _ClassVar[int]
    MID_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    ACTION_DIM_FIELD_NUMBER: _ClassVar[int]
    NQ_FIELD_NUMBER: _ClassVar[int]
    NV_FIELD_NUMBER: _ClassVar[int]
    low: _containers.RepeatedScalarFieldContainer[str]
    mid: _containers.RepeatedScalarFieldContainer[str]
    high: _containers.RepeatedScalarFieldContainer[str]
    action_dim: int
    nq: int
    nv: int
    def __init__(self, low: _Optional[_Iterable[str]] = ..., mid: _Optional[_Iterable[str]] = ..., high: _Optional[_Iterable[str]] = ..., action_dim: _Optional[int] = ..., nq: _Optional[int] = ..., nv: _Optional[int] = ...) -> None: ...

class Environment(_message.Message):
    __slots__ = ("id", "arena", "gear", "seed", "layout", "steps", "falls", "start_x", "start_y", "contact_forces", "fall_handling", "health_rule", "reward", "dt", "observation_space", "action_space", "lease", "owner")
    ID_FIELD_NUMBER: _ClassVar[int]
    ARENA_FIELD_NUMBER: _ClassVar[int]
    GEAR_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    LAYOUT_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    START_X_FIELD_NUMBER: _ClassVar[int]
    START_Y_FIELD_NUMBER: _ClassVar[int]
    CONTACT_FORCES_FIELD_NUMBER: _ClassVar[int]
    FALL_HANDLING_FIELD_NUMBER: _ClassVar[int]
    HEALTH_RULE_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    DT_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_SPACE_FIELD_NUMBER: _ClassVar[int]
    ACTION_SPACE_FIELD_NUMBER: _ClassVar[int]
    LEASE_FIELD_NUMBER: _ClassVar[int]
    OWNER_FIELD_NUMBER: _ClassVar[int]
    id: str
    arena: str
    gear: int
    seed: int
    layout: StateLayout
    steps: int
    falls: int
    start_x: float
    start_y: float
    contact_forces: bool
    fall_handling: FallHandling
    health_rule: HealthRule
    reward: RewardKind
    dt: float
    observation_space: Space
    action_space: Space
    lease: str
    owner: str
    def __init__(self, id: _Optional[str] = ..., arena: _Optional[str] = ..., gear: _Optional[int] = ..., seed: _Optional[int] = ..., layout: _Optional[_Union[StateLayout, _Mapping]] = ..., steps: _Optional[int] = ..., falls: _Optional[int] = ..., start_x: _Optional[float] = ..., start_y: _Optional[float] = ..., contact_forces: _Optional[bool] = ..., fall_handling: _Optional[_Union[FallHandling, str]] = ..., health_rule: _Optional[_Union[HealthRule, str]] = ..., reward: _Optional[_Union[RewardKind, str]] = ..., dt: _Optional[float] = ..., observation_space: _Optional[_Union[Space, _Mapping]] = ..., action_space: _Optional[_Union[Space, _Mapping]] = ..., lease: _Optional[str] = ..., owner: _Optional[str] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("low", "mid", "high")
    LOW_FIELD_NUMBER: _ClassVar[int]
    MID_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    low: _containers.RepeatedScalarFieldContainer[float]
    mid: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, low: _Optional[_Iterable[float]] = ..., mid: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ...) -> None: ...

class RawState(_message.Message):
    __slots__ = ("qpos", "qvel")
    QPOS_FIELD_NUMBER: _ClassVar[int]
    QVEL_FIELD_NUMBER: _ClassVar[int]
    qpos: _containers.RepeatedScalarFieldContainer[float]
    qvel: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, qpos: _Optional[_Iterable[float]] = ..., qvel: _Optional[_Iterable[float]] = ...) -> None: ...

class EnvironmentState(_message.Message):
    __slots__ = ("id", "observation", "raw", "steps", "falls", "episode_steps", "episode_falls")
    ID_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FALLS_FIELD_NUMBER: _ClassVar[int]
    id: str
    observation: Observation
    raw: RawState
    steps: int
    falls: int
    episode_steps: int
    episode_falls: int
    def __init__(self, id: _Optional[str] = ..., observation: _Optional[_Union[Observation, _Mapping]] = ..., raw: _Optional[_Union[RawState, _Mapping]] = ..., steps: _Optional[int] = ..., falls: _Optional[int] = ..., episode_steps: _Optional[int] = ..., episode_falls: _Optional[int] = ...) -> None: ...

class ResetEnvironmentRequest(_message.Message):
    __slots__ = ("id", "qpos", "qvel", "seed")
    ID_FIELD_NUMBER: _ClassVar[int]
    QPOS_FIELD_NUMBER: _ClassVar[int]
    QVEL_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    id: str
    qpos: _containers.RepeatedScalarFieldContainer[float]
    qvel: _containers.RepeatedScalarFieldContainer[float]
    seed: int
    def __init__(self, id: _Optional[str] = ..., qpos: _Optional[_Iterable[float]] = ..., qvel: _Optional[_Iterable[float]] = ..., seed: _Optional[int] = ...) -> None: ...

class Action(_message.Message):
    __slots__ = ("values",)
    VALUES_FIELD_NUMBER: _ClassVar[int]
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, values: _Optional[_Iterable[float]] = ...) -> None: ...

class StepEnvironmentRequest(_message.Message):
    __slots__ = ("id", "actions", "include_raw", "last_only", "render")
    ID_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_RAW_FIELD_NUMBER: _ClassVar[int]
    LAST_ONLY_FIELD_NUMBER: _ClassVar[int]
    RENDER_FIELD_NUMBER: _ClassVar[int]
    id: str
    actions: _containers.RepeatedCompositeFieldContainer[Action]
    include_raw: bool
    last_only: bool
    render: RenderOptions
    def __init__(self, id: _Optional[str] = ..., actions: _Optional[_Iterable[_Union[Action, _Mapping]]] = ..., include_raw: _Optional[bool] = ..., last_only: _Optional[bool] = ..., render: _Optional[_Union[RenderOptions, _Mapping]] = ...) -> None: ...

class RenderOptions(_message.Message):
    __slots__ = ("camera", "width", "height", "every", "format")
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    EVERY_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    camera: str
    width: int
    height: int
    every: int
    format: FrameFormat
    def __init__(self, camera: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., every: _Optional[int] = ..., format: _Optional[_Union[FrameFormat, str]] = ...) -> None: ...

class Transition(_message.Message):
    __slots__ = ("observation", "fell", "raw", "reward", "terminated", "reward_terms")
    class RewardTermsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    OBSERVATION_FIELD_NUMBER: _ClassVar[int]
    FELL_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    TERMINATED_FIELD_NUMBER: _ClassVar[int]
    REWARD_TERMS_FIELD_NUMBER: _ClassVar[int]
    observation: Observation
    fell: bool
    raw: RawState
    reward: float
    terminated: bool
    reward_terms: _containers.ScalarMap[str, float]
    def __init__(self, observation: _Optional[_Union[Observation, _Mapping]] = ..., fell: _Optional[bool] = ..., raw: _Optional[_Union[RawState, _Mapping]] = ..., reward: _Optional[float] = ..., terminated: _Optional[bool] = ..., reward_terms: _Optional[_Mapping[str, float]] = ...) -> None: ...

class StepEnvironmentsRequest(_message.Message):
    __slots__ = ("steps", "include_raw")
    STEPS_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_RAW_FIELD_NUMBER: _ClassVar[int]
    steps: _containers.RepeatedCompositeFieldContainer[EnvironmentAction]
    include_raw: bool
    def __init__(self, steps: _Optional[_Iterable[_Union[EnvironmentAction, _Mapping]]] = ..., include_raw: _Optional[bool] = ...) -> None: ...

class EnvironmentAction(_message.Message):
    __slots__ = ("id", "action")
    ID_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    id: str
    action: Action
    def __init__(self, id: _Optional[str] = ..., action: _Optional[_Union[Action, _Mapping]] = ...) -> None: ...

class StepEnvironmentsResponse(_message.Message):
    __slots__ = ("transitions",)
    TRANSITIONS_FIELD_NUMBER: _ClassVar[int]
    transitions: _containers.RepeatedCompositeFieldContainer[Transition]
    def __init__(self, transitions: _Optional[_Iterable[_Union[Transition, _Mapping]]] = ...) -> None: ...

class StepPoolRequest(_message.Message):
    __slots__ = ("work",)
    WORK_FIELD_NUMBER: _ClassVar[int]
    work: _containers.RepeatedCompositeFieldContainer[PoolWork]
    def __init__(self, work: _Optional[_Iterable[_Union[PoolWork, _Mapping]]] = ...) -> None: ...

class PoolWork(_message.Message):
    __slots__ = ("id", "action", "reset")
    ID_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    RESET_FIELD_NUMBER: _ClassVar[int]
    id: str
    action: Action
    reset: ResetEnvironmentRequest
    def __init__(self, id: _Optional[str] = ..., action: _Optional[_Union[Action, _Mapping]] = ..., reset: _Optional[_Union[ResetEnvironmentRequest, _Mapping]] = ...) -> None: ...

class StepPoolResponse(_message.Message):
    __slots__ = ("done",)
    DONE_FIELD_NUMBER: _ClassVar[int]
    done: _containers.RepeatedCompositeFieldContainer[PoolDone]
    def __init__(self, done: _Optional[_Iterable[_Union[PoolDone, _Mapping]]] = ...) -> None: ...

class PoolDone(_message.Message):
    __slots__ = ("id", "transition", "state")
    ID_FIELD_NUMBER: _ClassVar[int]
    TRANSITION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    id: str
    transition: Transition
    state: EnvironmentState
    def __init__(self, id: _Optional[str] = ..., transition: _Optional[_Union[Transition, _Mapping]] = ..., state: _Optional[_Union[EnvironmentState, _Mapping]] = ...) -> None: ...

class StepStreamRequest(_message.Message):
    __slots__ = ("id", "action", "include_raw", "render")
    ID_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_RAW_FIELD_NUMBER: _ClassVar[int]
    RENDER_FIELD_NUMBER: _ClassVar[int]
    id: str
    action: Action
    include_raw: bool
    render: RenderOptions
    def __init__(self, id: _Optional[str] = ..., action: _Optional[_Union[Action, _Mapping]] = ..., include_raw: _Optional[bool] = ..., render: _Optional[_Union[RenderOptions, _Mapping]] = ...) -> None: ...

class StepStreamResponse(_message.Message):
    __slots__ = ("transition", "episode_steps", "frame")
    TRANSITION_FIELD_NUMBER: _ClassVar[int]
    EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    transition: Transition
    episode_steps: int
    frame: Frame
    def __init__(self, transition: _Optional[_Union[Transition, _Mapping]] = ..., episode_steps: _Optional[int] = ..., frame: _Optional[_Union[Frame, _Mapping]] = ...) -> None: ...

class StepEnvironmentResponse(_message.Message):
    __slots__ = ("transitions", "steps", "falls", "episode_steps", "episode_falls", "frames")
    TRANSITIONS_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FALLS_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    transitions: _containers.RepeatedCompositeFieldContainer[Transition]
    steps: int
    falls: int
    episode_steps: int
    episode_falls: int
    frames: _containers.RepeatedCompositeFieldContainer[Frame]
    def __init__(self, transitions: _Optional[_Iterable[_Union[Transition, _Mapping]]] = ..., steps: _Optional[int] = ..., falls: _Optional[int] = ..., episode_steps: _Optional[int] = ..., episode_falls: _Optional[int] = ..., frames: _Optional[_Iterable[_Union[Frame, _Mapping]]] = ...) -> None: ...

class GetEnvironmentStateRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class ListEnvironmentsRequest(_message.Message):
    __slots__ = ("lease",)
    LEASE_FIELD_NUMBER: _ClassVar[int]
    lease: str
    def __init__(self, lease: _Optional[str] = ...) -> None: ...

class ListEnvironmentsResponse(_message.Message):
    __slots__ = ("environments",)
    ENVIRONMENTS_FIELD_NUMBER: _ClassVar[int]
    environments: _containers.RepeatedCompositeFieldContainer[Environment]
    def __init__(self, environments: _Optional[_Iterable[_Union[Environment, _Mapping]]] = ...) -> None: ...

class DeleteEnvironmentRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class DeleteEnvironmentResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListArenasRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class BuiltinArena(_message.Message):
    __slots__ = ("name", "maze", "description", "walls")
    NAME_FIELD_NUMBER: _ClassVar[int]
    MAZE_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    WALLS_FIELD_NUMBER: _ClassVar[int]
    name: str
    maze: MazeMap
    description: str
    walls: WallList
    def __init__(self, name: _Optional[str] = ..., maze: _Optional[_Union[MazeMap, _Mapping]] = ..., description: _Optional[str] = ..., walls: _Optional[_Union[WallList, _Mapping]] = ...) -> None: ...

class ListArenasResponse(_message.Message):
    __slots__ = ("arenas",)
    ARENAS_FIELD_NUMBER: _ClassVar[int]
    arenas: _containers.RepeatedCompositeFieldContainer[BuiltinArena]
    def __init__(self, arenas: _Optional[_Iterable[_Union[BuiltinArena, _Mapping]]] = ...) -> None: ...

class RenderEnvironmentRequest(_message.Message):
    __slots__ = ("id", "camera", "width", "height", "format", "depth", "goal")
    ID_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    GOAL_FIELD_NUMBER: _ClassVar[int]
    id: str
    camera: str
    width: int
    height: int
    format: FrameFormat
    depth: bool
    goal: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, id: _Optional[str] = ..., camera: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., format: _Optional[_Union[FrameFormat, str]] = ..., depth: _Optional[bool] = ..., goal: _Optional[_Iterable[float]] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("width", "height", "format", "data", "depth", "camera", "episode_steps")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    EPISODE_STEPS_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    format: FrameFormat
    data: bytes
    depth: bytes
    camera: str
    episode_steps: int
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., format: _Optional[_Union[FrameFormat, str]] = ..., data: _Optional[bytes] = ..., depth: _Optional[bytes] = ..., camera: _Optional[str] = ..., episode_steps: _Optional[int] = ...) -> None: ...
