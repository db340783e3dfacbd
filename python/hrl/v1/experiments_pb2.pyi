import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class BatchState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    BATCH_STATE_UNSPECIFIED: _ClassVar[BatchState]
    BATCH_STATE_QUEUED: _ClassVar[BatchState]
    BATCH_STATE_RUNNING: _ClassVar[BatchState]
    BATCH_STATE_SUCCEEDED: _ClassVar[BatchState]
    BATCH_STATE_FAILED: _ClassVar[BatchState]
    BATCH_STATE_CANCELLED: _ClassVar[BatchState]

class RunState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    RUN_STATE_UNSPECIFIED: _ClassVar[RunState]
    RUN_STATE_QUEUED: _ClassVar[RunState]
    RUN_STATE_RUNNING: _ClassVar[RunState]
    RUN_STATE_SUCCEEDED: _ClassVar[RunState]
    RUN_STATE_FAILED: _ClassVar[RunState]
    RUN_STATE_CANCELLED: _ClassVar[RunState]
BATCH_STATE_UNSPECIFIED: BatchState
BATCH_STATE_QUEUED: BatchState
BATCH_STATE_RUNNING: BatchState
BATCH_STATE_SUCCEEDED: BatchState
BATCH_STATE_FAILED: BatchState
BATCH_STATE_CANCELLED: BatchState
RUN_STATE_UNSPECIFIED: RunState
RUN_STATE_QUEUED: RunState
RUN_STATE_RUNNING: RunState
RUN_STATE_SUCCEEDED: RunState
RUN_STATE_FAILED: RunState
RUN_STATE_CANCELLED: RunState

class SubmitBatchRequest(_message.Message):
    __slots__ = ("spec_json",)
    SPEC_JSON_FIELD_NUMBER: _ClassVar[int]
    spec_json: str
    def __init__(self, spec_json: _Optional[str] = ...) -> None: ...

class RunCounts(_message.Message):
    __slots__ = ("queued", "running", "succeeded", "failed", "cancelled", "total")
    QUEUED_FIELD_NUMBER: _ClassVar[int]
    RUNNING_FIELD_NUMBER: _ClassVar[int]
    SUCCEEDED_FIELD_NUMBER: _ClassVar[int]
    FAILED_FIELD_NUMBER: _ClassVar[int]
    CANCELLED_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    queued: int
    running: int
    succeeded: int
    failed: int
    cancelled: int
    total: int
    def __init__(self, queued: _Optional[int] = ..., running: _Optional[int] = ..., succeeded: _Optional[int] = ..., failed: _Optional[int] = ..., cancelled: _Optional[int] = ..., total: _Optional[int] = ...) -> None: ...

class BatchRun(_message.Message):
    __slots__ = ("index", "task", "seed", "overrides_json", "library_id", "state", "fraction", "phase", "env_steps", "counters", "error", "attempts", "start_time", "finish_time", "wall_secs", "backend_job", "backend_task")
    class CountersEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    INDEX_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    OVERRIDES_JSON_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_ID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    FRACTION_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    COUNTERS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    ATTEMPTS_FIELD_NUMBER: _ClassVar[int]
    START_TIME_FIELD_NUMBER: _ClassVar[int]
    FINISH_TIME_FIELD_NUMBER: _ClassVar[int]
    WALL_SECS_FIELD_NUMBER: _ClassVar[int]
    BACKEND_JOB_FIELD_NUMBER: _ClassVar[int]
    BACKEND_TASK_FIELD_NUMBER: _ClassVar[int]
    index: int
    task: str
    seed: int
    overrides_json: str
    library_id: str
    state: RunState
    fraction: float
    phase: str
    env_steps: int
    counters: _containers.ScalarMap[str, float]
    error: str
    attempts: int
    start_time: _timestamp_pb2.Timestamp
    finish_time: _timestamp_pb2.Timestamp
    wall_secs: float
    backend_job: str
    backend_task: str
    def __init__(self, index: _Optional[int] = ..., task: _Optional[str] = ..., seed: _Optional[int] = ..., overrides_json: _Optional[str] = ..., library_id: _Optional[str] = ..., state: _Optional[_Union[RunState, str]] = ..., fraction: _Optional[float] = ..., phase: _Optional[str] = ..., env_steps: _Optional[int] = ..., counters: _Optional[_Mapping[str, float]] = ..., error: _Optional[str] = ..., attempts: _Optional[int] = ..., start_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., finish_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., wall_secs: _Optional[float] = ..., backend_job: _Optional[str] = ..., backend_task: _Optional[str] = ...) -> None: ...

class Batch(_message.Message):
    __slots__ = ("id", "name", "display_name", "state", "done", "counts", "fraction", "runs", "spec_json", "create_time", "update_time", "notes", "cancel_requested", "backend", "owner")
    ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    DISPLAY_NAME_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    COUNTS_FIELD_NUMBER: _ClassVar[int]
    FRACTION_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    SPEC_JSON_FIELD_NUMBER: _ClassVar[int]
    CREATE_TIME_FIELD_NUMBER: _ClassVar[int]
    UPDATE_TIME_FIELD_NUMBER: _ClassVar[int]
    NOTES_FIELD_NUMBER: _ClassVar[int]
    CANCEL_REQUESTED_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    OWNER_FIELD_NUMBER: _ClassVar[int]
    id: str
    name: str
    display_name: str
    state: BatchState
    done: bool
    counts: RunCounts
    fraction: float
    runs: _containers.RepeatedCompositeFieldContainer[BatchRun]
    spec_json: str
    create_time: _timestamp_pb2.Timestamp
    update_time: _timestamp_pb2.Timestamp
    notes: _containers.RepeatedScalarFieldContainer[str]
    cancel_requested: bool
    backend: str
    owner: str
    def __init__(self, id: _Optional[str] = ..., name: _Optional[str] = ..., display_name: _Optional[str] = ..., state: _Optional[_Union[BatchState, str]] = ..., done: _Optional[bool] = ..., counts: _Optional[_Union[RunCounts, _Mapping]] = ..., fraction: _Optional[float] = ..., runs: _Optional[_Iterable[_Union[BatchRun, _Mapping]]] = ..., spec_json: _Optional[str] = ..., create_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., update_time: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., notes: _Optional[_Iterable[str]] = ..., cancel_requested: _Optional[bool] = ..., backend: _Optional[str] = ..., owner: _Optional[str] = ...) -> None: ...

class GetBatchRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class ListBatchesRequest(_message.Message):
    __slots__ = ("page_size", "page_token")
    PAGE_SIZE_FIELD_NUMBER: _ClassVar[int]
    PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    page_size: int
    page_token: str
    def __init__(self, page_size: _Optional[int] = ..., page_token: _Optional[str] = ...) -> None: ...

class ListBatchesResponse(_message.Message):
    __slots__ = ("batches", "next_page_token")
    BATCHES_FIELD_NUMBER: _ClassVar[int]
    NEXT_PAGE_TOKEN_FIELD_NUMBER: _ClassVar[int]
    batches: _containers.RepeatedCompositeFieldContainer[Batch]
    next_page_token: str
    def __init__(self, batches: _Optional[_Iterable[_Union[Batch, _Mapping]]] = ..., next_page_token: _Optional[str] = ...) -> None: ...

class DeleteBatchRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class DeleteBatchResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class CancelBatchRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class ExportBatchRequest(_message.Message):
    __slots__ = ("id", "spec_json", "image")
    ID_FIELD_NUMBER: _ClassVar[int]
    SPEC_JSON_FIELD_NUMBER: _ClassVar[int]
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    id: str
    spec_json: str
    image: str
    def __init__(self, id: _Optional[str] = ..., spec_json: _Optional[str] = ..., image: _Optional[str] = ...) -> None: ...

class ExportBatchResponse(_message.Message):
    __slots__ = ("manifest_json", "runs", "spec_url", "library_url", "results_url")
    MANIFEST_JSON_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    SPEC_URL_FIELD_NUMBER: _ClassVar[int]
    LIBRARY_URL_FIELD_NUMBER: _ClassVar[int]
    RESULTS_URL_FIELD_NUMBER: _ClassVar[int]
    manifest_json: str
    runs: int
    spec_url: str
    library_url: str
    results_url: str
    def __init__(self, manifest_json: _Optional[str] = ..., runs: _Optional[int] = ..., spec_url: _Optional[str] = ..., library_url: _Optional[str] = ..., results_url: _Optional[str] = ...) -> None: ...

class RetryBatchRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class WatchBatchRequest(_message.Message):
    __slots__ = ("id",)
    ID_FIELD_NUMBER: _ClassVar[int]
    id: str
    def __init__(self, id: _Optional[str] = ...) -> None: ...

class GetBatchResultsRequest(_message.Message):
    __slots__ = ("id", "include_result_json")
    ID_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_RESULT_JSON_FIELD_NUMBER: _ClassVar[int]
    id: str
    include_result_json: bool
    def __init__(self, id: _Optional[str] = ..., include_result_json: _Optional[bool] = ...) -> None: ...

class RunResult(_message.Message):
    __slots__ = ("index", "task", "seed", "metrics", "env_steps", "falls", "wall_secs", "result_json")
    class MetricsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    INDEX_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    ENV_STEPS_FIELD_NUMBER: _ClassVar[int]
    FALLS_FIELD_NUMBER: _ClassVar[int]
    WALL_SECS_FIELD_NUMBER: _ClassVar[int]
    RESULT_JSON_FIELD_NUMBER: _ClassVar[int]
    index: int
    task: str
    seed: int
    metrics: _containers.ScalarMap[str, float]
    env_steps: int
    falls: int
    wall_secs: float
    result_json: str
    def __init__(self, index: _Optional[int] = ..., task: _Optional[str] = ..., seed: _Optional[int] = ..., metrics: _Optional[_Mapping[str, float]] = ..., env_steps: _Optional[int] = ..., falls: _Optional[int] = ..., wall_secs: _Optional[float] = ..., result_json: _Optional[str] = ...) -> None: ...

class MetricSummary(_message.Message):
    __slots__ = ("task", "metric", "runs", "mean", "std", "min", "max")
    TASK_FIELD_NUMBER: _ClassVar[int]
    METRIC_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    STD_FIELD_NUMBER: _ClassVar[int]
    MIN_FIELD_NUMBER: _ClassVar[int]
    MAX_FIELD_NUMBER: _ClassVar[int]
    task: str
    metric: str
    runs: int
    mean: float
    std: float
    min: float
    max: float
    def __init__(self, task: _Optional[str] = ..., metric: _Optional[str] = ..., runs: _Optional[int] = ..., mean: _Optional[float] = ..., std: _Optional[float] = ..., min: _Optional[float] = ..., max: _Optional[float] = ...) -> None: ...

class BatchResults(_message.Message):
    __slots__ = ("batch_id", "batch", "runs", "summary", "table_text", "table_csv", "runs_csv")
    BATCH_ID_FIELD_NUMBER: _ClassVar[int]
    BATCH_FIELD_NUMBER: _ClassVar[int]
    RUNS_FIELD_NUMBER: _ClassVar[int]
    SUMMARY_FIELD_NUMBER: _ClassVar[int]
    TABLE_TEXT_FIELD_NUMBER: _ClassVar[int]
    TABLE_CSV_FIELD_NUMBER: _ClassVar[int]
    RUNS_CSV_FIELD_NUMBER: _ClassVar[int]
    batch_id: str
    batch: Batch
    runs: _containers.RepeatedCompositeFieldContainer[RunResult]
    summary: _containers.RepeatedCompositeFieldContainer[MetricSummary]
    table_text: str
    table_csv: str
    runs_csv: str
    def __init__(self, batch_id: _Optional[str] = ..., batch: _Optional[_Union[Batch, _Mapping]] = ..., runs: _Optional[_Iterable[_Union[RunResult, _Mapping]]] = ..., summary: _Optional[_Iterable[_Union[MetricSummary, _Mapping]]] = ..., table_text: _Optional[str] = ..., table_csv: _Optional[str] = ..., runs_csv: _Optional[str] = ...) -> None: ...
