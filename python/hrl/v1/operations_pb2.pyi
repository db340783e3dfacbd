import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class OperationState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    OPERATION_STATE_UNSPECIFIED: _ClassVar[OperationState]
    OPERATION_STATE_QUEUED: _ClassVar[OperationState]
    OPERATION_STATE_RUNNING: _ClassVar[OperationState]
    OPERATION_STATE_SUCCEEDED: _ClassVar[OperationState]
    OPERATION_STATE_FAILED: _ClassVar[OperationState]
    OPERATION_STATE_CANCELLED: _ClassVar[OperationState]

class BehaviourTrainingState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    BEHAVIOUR_TRAINING_STATE_UNSPECIFIED: _ClassVar[BehaviourTrainingState]
    BEHAVIOUR_TRAINING_STATE_PENDING: _ClassVar[BehaviourTrainingState]
    BEHAVIOUR_TRAINING_STATE_TRAINING: _ClassVar[BehaviourTrainingState]
    BEHAVIOUR_TRAINING_STATE_DONE: _ClassVar[BehaviourTrainingState]
OPERATION_STATE_UNSPECIFIED: OperationState
OPERATION_STATE_QUEUED: OperationState
OPERATION_STATE_RUNNING: OperationState
OPERATION_STATE_SUCCEEDED: OperationState
OPERATION_STATE_FAILED: OperationState
OPERATION_STATE_CANCELLED: OperationState
BEHAVIOUR_TRAINING_STATE_UNSPECIFIED: BehaviourTrainingState
BEHAVIOUR_TRAINING_STATE_PENDING: BehaviourTrainingState
BEHAVIOUR_TRAINING_STATE_TRAINING: BehaviourTrainingState
BEHAVIOUR_TRAINING_STATE_DONE: BehaviourTrainingState

class BehaviourProgress(_message.Message):
    __slots__ = ("index", "name", "state", "env_steps", "total_steps", "episodes", "falls", "last_episode_return", "mean_return_10", "critic_loss", "actor_loss", "updates", "updates_per_sec", "env_steps_per_sec", "checkpoint_step", "resumed_from_step")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_STEPS_FIELD_NUMBER: _ClassVar[int]
    EPISODES_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    LAST_EPISODE_RETURN_FIELD_NUMBER: _ClassVar[int]
    MEAN_RETURN_10_FIELD_NUMBER: _ClassVar[int]
    CRITIC_LOSS_FIELD_NUMBER: _ClassVar[int]
    ACTOR_LOSS_FIELD_NUMBER: _ClassVar[int]
    UPDATES_FIELD_NUMBER: _ClassVar[int]
    UPDATES_PER_SEC_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_PER_SEC_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_STEP_FIELD_NUMBER: _ClassVar[int]
    RESUMED_FROM_STEP_FIELD_NUMBER: _ClassVar[int]
    index: int
    name: str
    state: BehaviourTrainingState
    env_steps: int
    total_steps: int
    episodes: int
    falls: int
    last_episode_return: float
    mean_return_10: float
    critic_loss: float
    actor_loss: float
    updates: int
    updates_per_sec: float
    env_steps_per_sec: float
    checkpoint_step: int
    resumed_from_step: int
    def __init__(self, index: _Optional[int] = ..., name: _Optional[str] = ..., state: _Optional[_Union[BehaviourTrainingState, str]] = ..., env_steps: _Optional[int] = ..., total_steps: _Optional[int] = ..., episodes: _Optional[int] = ..., falls: _Optional[int] = ..., last_episode_return: _Optional[float] = ..., mean_return_10: _Optional[float] = ..., critic_loss: _Optional[float] = ..., actor_loss: _Optional[float] = ..., updates: _Optional[int] = ..., updates_per_sec: _Optional[float] = ..., env_steps_per_sec: _Optional[float] = ..., checkpoint_step: _Optional[int] = ..., resumed_from_step: _Optional[int] = ...) -> None: ...

class TrainingProgress(_message.Message):
    __slots__ = ("env_steps", "total_steps", "fraction", "env_steps_per_sec", "updates_per_sec", "eta_seconds", "behaviours", "resumed_from_steps", "counters")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_STEPS_FIELD_NUMBER: _ClassVar[int]
    FRACTION_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_PER_SEC_FIELD_NUMBER: _ClassVar[int]
    UPDATES_PER_SEC_FIELD_NUMBER: _ClassVar[int]
    ETA_SECONDS_FIELD_NUMBER: _ClassVar[int]
    BEHAVIOURS_FIELD_NUMBER: _ClassVar[int]
    RESUMED_FROM_STEPS_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    env_steps: int
    total_steps: int
    fraction: float
    env_steps_per_sec: float
    updates_per_sec: float
    eta_seconds: float
    behaviours: _containers.RepeatedCompositeFieldContainer[BehaviourProgress]
    resumed_from_steps: int
    counters: _containers.ScalarMap[str, float]
    def __init__(self, env_steps: _Optional[int] = ..., total_steps: _Optional[int] = ..., fraction: _Optional[float] = ..., env_steps_per_sec: _Optional[float] = ..., updates_per_sec: _Optional[float] = ..., eta_seconds: _Optional[float] = ..., behaviours: _Optional[_Iterable[_Union[BehaviourProgress, _Mapping]]] = ..., resumed_from_steps: _Optional[int] = ..., counters: _Optional[_Mapping[str, float]] = ...) -> None: ...

class OperationError(_message.Message):
    __slots__ = ("code", "message")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ...) -> None: ...

class Operation(_message.Message):
    __slots__ = ("name", "id", "kind", "done", "state", "progress", "error", "result", "library_id", "create_time", "update_time", "resume_count", "notes", "spec_json", "result_json", "owner")
    NAME_FIELD_NUMBER: _ClassVar[int]
    ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    RESULT_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_ID_FIELD_NUMBER: _ClassVar[int]
    CREATE_TIME_FIELD_NUMBER: _ClassVar[int]
    UPDATE_TIME_FIELD_NUMBER: _ClassVar[int]
    RESUME_COUNT_FIELD_NUMBER: _ClassVar[int]
    NOTES_FIELD_NUMBER: _ClassVar[int]
    SPEC_JSON_FIELD_NUMBER: _ClassVar[int]
    RESULT_JSON_FIELD_NUMBER: _ClassVar[int]
    OWNER_FIELD_NUMBER: _ClassVar[int]
    name: str
    id: str
    kind: str
    done: bool
    state: OperationState
    progress: TrainingProgress
    error: OperationError
    result: str
    library_id: str
    create_time: _timestamp_pb2.Timestamp
    update_time: _timestamp_pb2.Timestamp
    resume_count: int
    notes: _containers.RepeatedScalarFieldContainer[str]
    spec_json: str
    result_json: str
    owner: str
    def __init__(self, name: _Optional[str] = ..., id: _Optional[str] = ..., kind: _Optional[str] = ..., done: _Optional[bool] = ..., state: _Optional[_Union[OperationState, str]] = ..., progress: _Optional[_Union[TrainingProgress, _Mapping]] = ..., error: _Optional[_Union[OperationError, _Mapping]] = ..., result: _Optional[str] = ..., library_id: _Optional[str] = ..., create_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., update_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., resume_count: _Optional[int] = ..., notes: _Optional[_Iterable[str]] = ..., spec_json: _Optional[str] = ..., result_json: _Optional[str] = ..., owner: _Optional[str] = ...) -> None: ...

class GetOperationRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class ListOperationsRequest(_message.Message):
    __slots__ = ("page_size", "page_token")
    PAGE_SIZE_FIELD_NUMBER: _ClassVar[int]
    PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    page_size: int
    page_token: str
    def __init__(self, page_size: _Optional[int] = ..., page_token: _Optional[str] = ...) -> None: ...

class ListOperationsResponse(_message.Message):
    __slots__ = ("operations", "next_page_token")
    OPERATIONS_FIELD_NUMBER: _ClassVar[int]
    NEXT_PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    operations: _containers.RepeatedCompositeFieldContainer[Operation]
    next_page_token: str
    def __init__(self, operations: _Optional[_Iterable[_Union[Operation, _Mapping]]] = ..., next_page_token: _Optional[str] = ...) -> None: ...

class DeleteOperationRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class DeleteOperationResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class DownloadTensorBoardRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class TensorBoardChunk(_message.Message):
    __slots__ = ("file", "data")
    FILE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    file: str
    data: bytes
    def __init__(self, file: _Optional[str] = ..., data: _Optional[bytes] = ...) -> None: ...

class CancelOperationRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class WatchOperationRequest(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...
