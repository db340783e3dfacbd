import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from hrl.v1 import operations_pb2 as _operations_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class NodeState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    NODE_STATE_UNSPECIFIED: _ClassVar[NodeState]
    NODE_STATE_UNKNOWN: _ClassVar[NodeState]
    NODE_STATE_VISITED: _ClassVar[NodeState]

class EdgeState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    EDGE_STATE_UNSPECIFIED: _ClassVar[EdgeState]
    EDGE_STATE_UNKNOWN: _ClassVar[EdgeState]
    EDGE_STATE_FEASIBLE: _ClassVar[EdgeState]
    EDGE_STATE_BLOCKED: _ClassVar[EdgeState]
NODE_STATE_UNSPECIFIED: NodeState
NODE_STATE_UNKNOWN: NodeState
NODE_STATE_VISITED: NodeState
EDGE_STATE_UNSPECIFIED: EdgeState
EDGE_STATE_UNKNOWN: EdgeState
EDGE_STATE_FEASIBLE: EdgeState
EDGE_STATE_BLOCKED: EdgeState

class VideoOptions(_message.Message):
    __slots__ = ("camera", "width", "height", "fps", "stride", "no_overlay")
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    STRIDE_FIELD_NUMBER: _ClassVar[int]
    NO_OVERLAY_FIELD_NUMBER: _ClassVar[int]
    camera: str
    width: int
    height: int
    fps: int
    stride: int
    no_overlay: bool
    def __init__(self, camera: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., fps: _Optional[int] = ..., stride: _Optional[int] = ..., no_overlay: _Optional[bool] = ...) -> None: ...

class Video(_message.Message):
    __slots__ = ("id", "agent_id", "source", "operation_id", "camera", "width", "height", "fps", "stride", "overlay", "frames", "frames_left_out", "duration_seconds", "env_steps", "size_bytes", "sha256", "create_time", "batch_id", "run_index")
    ID_FIELD_NUMBER: _ClassVar[int]
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    OPERATION_ID_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    STRIDE_FIELD_NUMBER: _ClassVar[int]
    OVERLAY_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    FRAMES_LEFT_OUT_FIELD_NUMBER: _ClassVar[int]
    DURATION_SECONDS_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    CREATE_TIME_FIELD_NUMBER: _ClassVar[int]
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    RUN_INDEX_FIELD_NUMBER: _ClassVar[int]
    id: str
    agent_id: str
    source: str
    operation_id: str
    camera: str
    width: int
    height: int
    fps: int
    stride: int
    overlay: bool
    frames: int
    frames_left_out: int
    duration_seconds: float
    env_steps: int
    size_bytes: int
    sha256: str
    create_time: _timestamp_pb2.Timestamp
    batch_id: str
    run_index: int
    def __init__(self, id: _Optional[str] = ..., agent_id: _Optional[str] = ..., source: _Optional[str] = ..., operation_id: _Optional[str] = ..., camera: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., fps: _Optional[int] = ..., stride: _Optional[int] = ..., overlay: _Optional[bool] = ..., frames: _Optional[int] = ..., frames_left_out: _Optional[int] = ..., duration_seconds: _Optional[float] = ..., env_steps: _Optional[int] = ..., size_bytes: _Optional[int] = ..., sha256: _Optional[str] = ..., create_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., batch_id: _Optional[str] = ..., run_index: _Optional[int] = ...) -> None: ...

class ListVideosRequest(_message.Message):
    __slots__ = ("agent_id", "operation_id", "batch_id", "page_size", "page_token")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    OPERATION_ID_FIELD_NUMBER: _ClassVar[int]
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    PAGE_SIZE_FIELD_NUMBER: _ClassVar[int]
    PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    operation_id: str
    batch_id: str
    page_size: int
    page_token: str
    def __init__(self, agent_id: _Optional[str] = ..., operation_id: _Optional[str] = ..., batch_id: _Optional[str] = ..., page_size: _Optional[int] = ..., page_token: _Optional[str] = ...) -> None: ...

class ListVideosResponse(_message.Message):
    __slots__ = ("videos", "next_page_token")
    VIDEOS_FIELD_NUMBER: _ClassVar[int]
    NEXT_PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    videos: _containers.RepeatedCompositeFieldContainer[Video]
    next_page_token: str
    def __init__(self, videos: _Optional[_Iterable[_Union[Video, _Mapping]]] = ..., next_page_token: _Optional[str] = ...) -> None: ...

class DownloadVideoRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class VideoChunk(_message.Message):
    __slots__ = ("video", "data")
    VIDEO_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    video: Video
    data: bytes
    def __init__(self, video: _Optional[_Union[Video, _Mapping]] = ..., data: _Optional[bytes] = ...) -> None: ...

class DeleteVideoRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class DeleteVideoResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class TrainDynamicsRequest(_message.Message):
    __slots__ = ("library_id", "config_json")
    LIBRARY_ID_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    library_id: str
    config_json: str
    def __init__(self, library_id: _Optional[str] = ..., config_json: _Optional[str] = ...) -> None: ...

class CreateAgentRequest(_message.Message):
    __slots__ = ("library_id", "env_id", "graph_config_json")
    LIBRARY_ID_FIELD_NUMBER: _ClassVar[int]
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    GRAPH_CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    library_id: str
    env_id: str
    graph_config_json: str
    def __init__(self, library_id: _Optional[str] = ..., env_id: _Optional[str] = ..., graph_config_json: _Optional[str] = ...) -> None: ...

class GraphCounts(_message.Message):
    __slots__ = ("nodes", "visited", "edges", "feasible", "blocked", "unknown")
    NODES_FIELD_NUMBER: _ClassVar[int]
    VISITED_FIELD_NUMBER: _ClassVar[int]
    EDGES_FIELD_NUMBER: _ClassVar[int]
    FEASIBLE_FIELD_NUMBER: _ClassVar[int]
    BLOCKED_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_FIELD_NUMBER: _ClassVar[int]
    nodes: int
    visited: int
    edges: int
    feasible: int
    blocked: int
    unknown: int
    def __init__(self, nodes: _Optional[int] = ..., visited: _Optional[int] = ..., edges: _Optional[int] = ..., feasible: _Optional[int] = ..., blocked: _Optional[int] = ..., unknown: _Optional[int] = ...) -> None: ...

class Agent(_message.Message):
    __slots__ = ("id", "library_id", "env_id", "env_live", "arena", "gear", "graph_config_json", "counts", "explore_steps", "navigate_steps", "falls", "x", "y", "busy_with", "create_time", "update_time", "owner")
    ID_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_ID_FIELD_NUMBER: _ClassVar[int]
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    ENV_LIVE_FIELD_NUMBER: _ClassVar[int]
    ARENA_FIELD_NUMBER: _ClassVar[int]
    GEAR_FIELD_NUMBER: _ClassVar[int]
    GRAPH_CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    EXPLORE_STEPS_FIELD_NUMBER: _ClassVar[int]
    NAVIGATE_STEPS_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    BUSY_WITH_FIELD_NUMBER: _ClassVar[int]
    CREATE_TIME_FIELD_NUMBER: _ClassVar[int]
    UPDATE_TIME_FIELD_NUMBER: _ClassVar[int]
    OWNER_FIELD_NUMBER: _ClassVar[int]
    id: str
    library_id: str
    env_id: str
    env_live: bool
    arena: str
    gear: int
    graph_config_json: str
    counts: GraphCounts
    explore_steps: int
    navigate_steps: int
    falls: int
    x: float
    y: float
    busy_with: str
    create_time: _timestamp_pb2.Timestamp
    update_time: _timestamp_pb2.Timestamp
    owner: str
    def __init__(self, id: _Optional[str] = ..., library_id: _Optional[str] = ..., env_id: _Optional[str] = ..., env_live: _Optional[bool] = ..., arena: _Optional[str] = ..., gear: _Optional[int] = ..., graph_config_json: _Optional[str] = ..., counts: _Optional[_Union[GraphCounts, _Mapping]] = ..., explore_steps: _Optional[int] = ..., navigate_steps: _Optional[int] = ..., falls: _Optional[int] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., busy_with: _Optional[str] = ..., create_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., update_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., owner: _Optional[str] = ...) -> None: ...

class GetAgentRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class ListAgentsRequest(_message.Message):
    __slots__ = ("page_size", "page_token")
    PAGE_SIZE_FIELD_NUMBER: _ClassVar[int]
    PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    page_size: int
    page_token: str
    def __init__(self, page_size: _Optional[int] = ..., page_token: _Optional[str] = ...) -> None: ...

class ListAgentsResponse(_message.Message):
    __slots__ = ("agents", "next_page_token")
    AGENTS_FIELD_NUMBER: _ClassVar[int]
    NEXT_PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    agents: _containers.RepeatedCompositeFieldContainer[Agent]
    next_page_token: str
    def __init__(self, agents: _Optional[_Iterable[_Union[Agent, _Mapping]]] = ..., next_page_token: _Optional[str] = ...) -> None: ...

class DeleteAgentRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class DeleteAgentResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class AttachEnvironmentRequest(_message.Message):
    __slots__ = ("agent_id", "env_id")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    ENV_ID_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    env_id: str
    def __init__(self, agent_id: _Optional[str] = ..., env_id: _Optional[str] = ...) -> None: ...

class ExploreRequest(_message.Message):
    __slots__ = ("agent_id", "budget", "video")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    BUDGET_FIELD_NUMBER: _ClassVar[int]
    VIDEO_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    budget: int
    video: VideoOptions
    def __init__(self, agent_id: _Optional[str] = ..., budget: _Optional[int] = ..., video: _Optional[_Union[VideoOptions, _Mapping]] = ...) -> None: ...

class GetGraphRequest(_message.Message):
    __slots__ = ("agent_id",)
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    def __init__(self, agent_id: _Optional[str] = ...) -> None: ...

class GraphNode(_message.Message):
    __slots__ = ("ix", "iy", "x", "y", "state")
    IX_FIELD_NUMBER: _ClassVar[int]
    IY_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    ix: int
    iy: int
    x: float
    y: float
    state: NodeState
    def __init__(self, ix: _Optional[int] = ..., iy: _Optional[int] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., state: _Optional[_Union[NodeState, str]] = ...) -> None: ...

class GraphEdge(_message.Message):
    __slots__ = ("a", "b", "state")
    A_FIELD_NUMBER: _ClassVar[int]
    B_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    a: GraphNode
    b: GraphNode
    state: EdgeState
    def __init__(self, a: _Optional[_Union[GraphNode, _Mapping]] = ..., b: _Optional[_Union[GraphNode, _Mapping]] = ..., state: _Optional[_Union[EdgeState, str]] = ...) -> None: ...

class Graph(_message.Message):
    __slots__ = ("agent_id", "origin_x", "origin_y", "spacing_x", "spacing_y", "columns", "rows", "counts", "nodes", "edges", "x", "y", "position_node", "graph_json", "svg")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_X_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_Y_FIELD_NUMBER: _ClassVar[int]
    SPACING_X_FIELD_NUMBER: _ClassVar[int]
    SPACING_Y_FIELD_NUMBER: _ClassVar[int]
    COLUMNS_FIELD_NUMBER: _ClassVar[int]
    ROWS_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    NODES_FIELD_NUMBER: _ClassVar[int]
    EDGES_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    POSITION_NODE_FIELD_NUMBER: _ClassVar[int]
    GRAPH_JSON_FIELD_NUMBER: _ClassVar[int]
    SVG_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    origin_x: float
    origin_y: float
    spacing_x: float
    spacing_y: float
    columns: int
    rows: int
    counts: GraphCounts
    nodes: _containers.RepeatedCompositeFieldContainer[GraphNode]
    edges: _containers.RepeatedCompositeFieldContainer[GraphEdge]
    x: float
    y: float
    position_node: GraphNode
    graph_json: str
    svg: str
    def __init__(self, agent_id: _Optional[str] = ..., origin_x: _Optional[float] = ..., origin_y: _Optional[float] = ..., spacing_x: _Optional[float] = ..., spacing_y: _Optional[float] = ..., columns: _Optional[int] = ..., rows: _Optional[int] = ..., counts: _Optional[_Union[GraphCounts, _Mapping]] = ..., nodes: _Optional[_Iterable[_Union[GraphNode, _Mapping]]] = ..., edges: _Optional[_Iterable[_Union[GraphEdge, _Mapping]]] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., position_node: _Optional[_Union[GraphNode, _Mapping]] = ..., graph_json: _Optional[str] = ..., svg: _Optional[str] = ...) -> None: ...

class NavigateRequest(_message.Message):
    __slots__ = ("agent_id", "goal_x", "goal_y", "max_steps", "direct", "video")
    AGENT_ID_FIELD_NUMBER: _ClassVar[int]
    GOAL_X_FIELD_NUMBER: _ClassVar[int]
    GOAL_Y_FIELD_NUMBER: _ClassVar[int]
    MAX_STEPS_FIELD_NUMBER: _ClassVar[int]
    DIRECT_FIELD_NUMBER: _ClassVar[int]
    VIDEO_FIELD_NUMBER: _ClassVar[int]
    agent_id: str
    goal_x: float
    goal_y: float
    max_steps: int
    direct: bool
    video: VideoOptions
    def __init__(self, agent_id: _Optional[str] = ..., goal_x: _Optional[float] = ..., goal_y: _Optional[float] = ..., max_steps: _Optional[int] = ..., direct: _Optional[bool] = ..., video: _Optional[_Union[VideoOptions, _Mapping]] = ...) -> None: ...

class NavigationStep(_message.Message):
    __slots__ = ("step", "x", "y", "behaviour", "behaviour_name", "predicted_dx", "predicted_dy", "dx", "dy", "fell", "distance")
    STEP_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    BEHAVIOUR_FIELD_NUMBER: _ClassVar[int]
    BEHAVIOUR_NAME_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_DX_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_DY_FIELD_NUMBER: _ClassVar[int]
    DX_FIELD_NUMBER: _ClassVar[int]
    DY_FIELD_NUMBER: _ClassVar[int]
    FELL_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_FIELD_NUMBER: _ClassVar[int]
    step: int
    x: float
    y: float
    behaviour: int
    behaviour_name: str
    predicted_dx: float
    predicted_dy: float
    dx: float
    dy: float
    fell: bool
    distance: float
    def __init__(self, step: _Optional[int] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., behaviour: _Optional[int] = ..., behaviour_name: _Optional[str] = ..., predicted_dx: _Optional[float] = ..., predicted_dy: _Optional[float] = ..., dx: _Optional[float] = ..., dy: _Optional[float] = ..., fell: _Optional[bool] = ..., distance: _Optional[float] = ...) -> None: ...

class NavigationResult(_message.Message):
    __slots__ = ("status", "reached", "steps", "falls", "final_distance", "final_x", "final_y", "goal_x", "goal_y", "plans", "blocked_edges", "svg", "video")
    STATUS_FIELD_NUMBER: _ClassVar[int]
    REACHED_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    FINAL_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    FINAL_X_FIELD_NUMBER: _ClassVar[int]
    FINAL_Y_FIELD_NUMBER: _ClassVar[int]
    GOAL_X_FIELD_NUMBER: _ClassVar[int]
    GOAL_Y_FIELD_NUMBER: _ClassVar[int]
    PLANS_FIELD_NUMBER: _ClassVar[int]
    BLOCKED_EDGES_FIELD_NUMBER: _ClassVar[int]
    SVG_FIELD_NUMBER: _ClassVar[int]
    VIDEO_FIELD_NUMBER: _ClassVar[int]
    status: str
    reached: bool
    steps: int
    falls: int
    final_distance: float
    final_x: float
    final_y: float
    goal_x: float
    goal_y: float
    plans: int
    blocked_edges: int
    svg: str
    video: Video
    def __init__(self, status: _Optional[str] = ..., reached: _Optional[bool] = ..., steps: _Optional[int] = ..., falls: _Optional[int] = ..., final_distance: _Optional[float] = ..., final_x: _Optional[float] = ..., final_y: _Optional[float] = ..., goal_x: _Optional[float] = ..., goal_y: _Optional[float] = ..., plans: _Optional[int] = ..., blocked_edges: _Optional[int] = ..., svg: _Optional[str] = ..., video: _Optional[_Union[Video, _Mapping]] = ...) -> None: ...

class NavigateEvent(_message.Message):
    __slots__ = ("step", "result")
    STEP_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    step: NavigationStep
    result: NavigationResult
    def __init__(self, step: _Optional[_Union[NavigationStep, _Mapping]] = ..., result: _Optional[_Union[NavigationResult, _Mapping]] = ...) -> None: ...
