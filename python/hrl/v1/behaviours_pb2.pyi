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

class LibraryState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LIBRARY_STATE_UNSPECIFIED: _ClassVar[LibraryState]
    LIBRARY_STATE_OK: _ClassVar[LibraryState]
    LIBRARY_STATE_QUARANTINED: _ClassVar[LibraryState]
    LIBRARY_STATE_MISSING: _ClassVar[LibraryState]
LIBRARY_STATE_UNSPECIFIED: LibraryState
LIBRARY_STATE_OK: LibraryState
LIBRARY_STATE_QUARANTINED: LibraryState
LIBRARY_STATE_MISSING: LibraryState

class TrainLibraryRequest(_message.Message):
    __slots__ = ("spec_json",)
    SPEC_JSON_FIELD_NUMBER: _ClassVar[int]
    spec_json: str
    def __init__(self, spec_json: _Optional[str] = ...) -> None: ...

class LibraryBehaviour(_message.Message):
    __slots__ = ("name", "v", "env_steps", "episodes", "falls", "updates")
    NAME_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    name: str
    v: _containers.RepeatedScalarFieldContainer[float]
    env_steps: int
    episodes: int
    falls: int
    updates: int
    def __init__(self, name: _Optional[str] = ..., v: _Optional[_Iterable[float]] = ..., env_steps: _Optional[int] = ..., episodes: _Optional[int] = ..., falls: _Optional[int] = ..., updates: _Optional[int] = ...) -> None: ...

class Library(_message.Message):
    __slots__ = ("id", "name", "gear", "behaviours", "state", "state_reason", "operation_id", "path", "size_bytes", "sha256", "create_time", "manifest_json", "obs_dim", "owner", "shared")
    ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    GEAR_FIELD_NUMBER: _ClassVar[int]
    BEHAVIOURS_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    STATE_REASON_FIELD_NUMBER: _ClassVar[int]
    OPERATION_ID_FIELD_NUMBER: _ClassVar[int]
    PATH_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    CREATE_TIME_FIELD_NUMBER: _ClassVar[int]
    MANIFEST_JSON_FIELD_NUMBER: _ClassVar[int]
    OBS_DIM_FIELD_NUMBER: _ClassVar[int]
    OWNER_FIELD_NUMBER: _ClassVar[int]
    SHARED_FIELD_NUMBER: _ClassVar[int]
    id: str
    name: str
    gear: int
    behaviours: _containers.RepeatedCompositeFieldContainer[LibraryBehaviour]
    state: LibraryState
    state_reason: str
    operation_id: str
    path: str
    size_bytes: int
    sha256: str
    create_time: _timestamp_pb2.Timestamp
    manifest_json: str
    obs_dim: int
    owner: str
    shared: bool
    def __init__(self, id: _Optional[str] = ..., name: _Optional[str] = ..., gear: _Optional[int] = ..., behaviours: _Optional[_Iterable[_Union[LibraryBehaviour, _Mapping]]] = ..., state: _Optional[_Union[LibraryState, str]] = ..., state_reason: _Optional[str] = ..., operation_id: _Optional[str] = ..., path: _Optional[str] = ..., size_bytes: _Optional[int] = ..., sha256: _Optional[str] = ..., create_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., manifest_json: _Optional[str] = ..., obs_dim: _Optional[int] = ..., owner: _Optional[str] = ..., shared: _Optional[bool] = ...) -> None: ...

class ListLibrariesRequest(_message.Message):
    __slots__ = ("page_size", "page_token")
    PAGE_SIZE_FIELD_NUMBER: _ClassVar[int]
    PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    page_size: int
    page_token: str
    def __init__(self, page_size: _Optional[int] = ..., page_token: _Optional[str] = ...) -> None: ...

class ListLibrariesResponse(_message.Message):
    __slots__ = ("libraries", "next_page_token")
    LIBRARIES_FIELD_NUMBER: _ClassVar[int]
    NEXT_PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    libraries: _containers.RepeatedCompositeFieldContainer[Library]
    next_page_token: str
    def __init__(self, libraries: _Optional[_Iterable[_Union[Library, _Mapping]]] = ..., next_page_token: _Optional[str] = ...) -> None: ...

class GetLibraryRequest(_message.Message):
    __slots__ = ("id", "include_curves")
    ID_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_CURVES_FIELD_NUMBER: _ClassVar[int]
    id: str
    include_curves: bool
    def __init__(self, id: _Optional[str] = ..., include_curves: _Optional[bool] = ...) -> None: ...

class DeleteLibraryRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class DeleteLibraryResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ShareLibraryRequest(_message.Message):
    __slots__ = ("id", "shared")
    ID_FIELD_NUMBER: _ClassVar[int]
    SHARED_FIELD_NUMBER: _ClassVar[int]
    id: str
    shared: bool
    def __init__(self, id: _Optional[str] = ..., shared: _Optional[bool] = ...) -> None: ...

class EvaluateLibraryRequest(_message.Message):
    __slots__ = ("id", "rollouts", "steps", "seed")
    ID_FIELD_NUMBER: _ClassVar[int]
    ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    id: str
    rollouts: int
    steps: int
    seed: int
    def __init__(self, id: _Optional[str] = ..., rollouts: _Optional[int] = ..., steps: _Optional[int] = ..., seed: _Optional[int] = ...) -> None: ...

class RolloutMetrics(_message.Message):
    __slots__ = ("progress", "drift", "heading_change_deg", "displacement_x", "displacement_y", "falls")
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    DRIFT_FIELD_NUMBER: _ClassVar[int]
    HEADING_CHANGE_DEG_FIELD_NUMBER: _ClassVar[int]
    DISPLACEMENT_X_FIELD_NUMBER: _ClassVar[int]
    DISPLACEMENT_Y_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    progress: float
    drift: float
    heading_change_deg: float
    displacement_x: float
    displacement_y: float
    falls: int
    def __init__(self, progress: _Optional[float] = ..., drift: _Optional[float] = ..., heading_change_deg: _Optional[float] = ..., displacement_x: _Optional[float] = ..., displacement_y: _Optional[float] = ..., falls: _Optional[int] = ...) -> None: ...

class BehaviourEvaluation(_message.Message):
    __slots__ = ("name", "progress_mean", "progress_std", "drift_mean", "heading_change_mean_deg", "heading_change_abs_mean_deg", "falls", "commanded_distance", "speed_mean", "per_rollout")
    NAME_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_MEAN_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_STD_FIELD_NUMBER: _ClassVar[int]
    DRIFT_MEAN_FIELD_NUMBER: _ClassVar[int]
    HEADING_CHANGE_MEAN_DEG_FIELD_NUMBER: _ClassVar[int]
    HEADING_CHANGE_ABS_MEAN_DEG_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    COMMANDED_DISTANCE_FIELD_NUMBER: _ClassVar[int]
    SPEED_MEAN_FIELD_NUMBER: _ClassVar[int]
    PER_ROLLOUT_FIELD_NUMBER: _ClassVar[int]
    name: str
    progress_mean: float
    progress_std: float
    drift_mean: float
    heading_change_mean_deg: float
    heading_change_abs_mean_deg: float
    falls: int
    commanded_distance: float
    speed_mean: float
    per_rollout: _containers.RepeatedCompositeFieldContainer[RolloutMetrics]
    def __init__(self, name: _Optional[str] = ..., progress_mean: _Optional[float] = ..., progress_std: _Optional[float] = ..., drift_mean: _Optional[float] = ..., heading_change_mean_deg: _Optional[float] = ..., heading_change_abs_mean_deg: _Optional[float] = ..., falls: _Optional[int] = ..., commanded_distance: _Optional[float] = ..., speed_mean: _Optional[float] = ..., per_rollout: _Optional[_Iterable[_Union[RolloutMetrics, _Mapping]]] = ...) -> None: ...

class EvaluateLibraryResponse(_message.Message):
    __slots__ = ("library_id", "rollouts", "steps", "seed", "behaviours")
    LIBRARY_ID_FIELD_NUMBER: _ClassVar[int]
    ROLLOUTS_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    BEHAVIOURS_FIELD_NUMBER: _ClassVar[int]
    library_id: str
    rollouts: int
    steps: int
    seed: int
    behaviours: _containers.RepeatedCompositeFieldContainer[BehaviourEvaluation]
    def __init__(self, library_id: _Optional[str] = ..., rollouts: _Optional[int] = ..., steps: _Optional[int] = ..., seed: _Optional[int] = ..., behaviours: _Optional[_Iterable[_Union[BehaviourEvaluation, _Mapping]]] = ...) -> None: ...
