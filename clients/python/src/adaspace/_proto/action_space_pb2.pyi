import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ErrorFunction(_message.Message):
    __slots__ = ("kind", "power")
    class Kind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        KIND_UNSPECIFIED: _ClassVar[ErrorFunction.Kind]
        KIND_DIRECT: _ClassVar[ErrorFunction.Kind]
        KIND_SQUARE: _ClassVar[ErrorFunction.Kind]
        KIND_SQRT: _ClassVar[ErrorFunction.Kind]
        KIND_POWER: _ClassVar[ErrorFunction.Kind]
    KIND_UNSPECIFIED: ErrorFunction.Kind
    KIND_DIRECT: ErrorFunction.Kind
    KIND_SQUARE: ErrorFunction.Kind
    KIND_SQRT: ErrorFunction.Kind
    KIND_POWER: ErrorFunction.Kind
    KIND_FIELD_NUMBER: _ClassVar[int]
    POWER_FIELD_NUMBER: _ClassVar[int]
    kind: ErrorFunction.Kind
    power: float
    def __init__(self, kind: _Optional[_Union[ErrorFunction.Kind, str]] = ..., power: _Optional[float] = ...) -> None: ...

class AdaptationPolicy(_message.Message):
    __slots__ = ("mode", "adapt_every", "warmup", "max_iterations", "holdout_fraction", "min_level", "expansion", "split", "min_interval", "max_interval", "decay_half_life", "refine_steps")
    class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        MODE_UNSPECIFIED: _ClassVar[AdaptationPolicy.Mode]
        MODE_AUTO: _ClassVar[AdaptationPolicy.Mode]
        MODE_MANUAL: _ClassVar[AdaptationPolicy.Mode]
        MODE_OFF: _ClassVar[AdaptationPolicy.Mode]
        MODE_SCHEDULED: _ClassVar[AdaptationPolicy.Mode]
    MODE_UNSPECIFIED: AdaptationPolicy.Mode
    MODE_AUTO: AdaptationPolicy.Mode
    MODE_MANUAL: AdaptationPolicy.Mode
    MODE_OFF: AdaptationPolicy.Mode
    MODE_SCHEDULED: AdaptationPolicy.Mode
    class Expansion(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        EXPANSION_UNSPECIFIED: _ClassVar[AdaptationPolicy.Expansion]
        EXPANSION_DEMAND: _ClassVar[AdaptationPolicy.Expansion]
        EXPANSION_THESIS: _ClassVar[AdaptationPolicy.Expansion]
    EXPANSION_UNSPECIFIED: AdaptationPolicy.Expansion
    EXPANSION_DEMAND: AdaptationPolicy.Expansion
    EXPANSION_THESIS: AdaptationPolicy.Expansion
    class Split(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        SPLIT_UNSPECIFIED: _ClassVar[AdaptationPolicy.Split]
        SPLIT_FULL: _ClassVar[AdaptationPolicy.Split]
        SPLIT_WIDEST: _ClassVar[AdaptationPolicy.Split]
    SPLIT_UNSPECIFIED: AdaptationPolicy.Split
    SPLIT_FULL: AdaptationPolicy.Split
    SPLIT_WIDEST: AdaptationPolicy.Split
    MODE_FIELD_NUMBER: _ClassVar[int]
    ADAPT_EVERY_FIELD_NUMBER: _ClassVar[int]
    WARMUP_FIELD_NUMBER: _ClassVar[int]
    MAX_ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_FRACTION_FIELD_NUMBER: _ClassVar[int]
    MIN_LEVEL_FIELD_NUMBER: _ClassVar[int]
    EXPANSION_FIELD_NUMBER: _ClassVar[int]
    SPLIT_FIELD_NUMBER: _ClassVar[int]
    MIN_INTERVAL_FIELD_NUMBER: _ClassVar[int]
    MAX_INTERVAL_FIELD_NUMBER: _ClassVar[int]
    DECAY_HALF_LIFE_FIELD_NUMBER: _ClassVar[int]
    REFINE_STEPS_FIELD_NUMBER: _ClassVar[int]
    mode: AdaptationPolicy.Mode
    adapt_every: int
    warmup: int
    max_iterations: int
    holdout_fraction: float
    min_level: int
    expansion: AdaptationPolicy.Expansion
    split: AdaptationPolicy.Split
    min_interval: int
    max_interval: int
    decay_half_life: float
    refine_steps: int
    def __init__(self, mode: _Optional[_Union[AdaptationPolicy.Mode, str]] = ..., adapt_every: _Optional[int] = ..., warmup: _Optional[int] = ..., max_iterations: _Optional[int] = ..., holdout_fraction: _Optional[float] = ..., min_level: _Optional[int] = ..., expansion: _Optional[_Union[AdaptationPolicy.Expansion, str]] = ..., split: _Optional[_Union[AdaptationPolicy.Split, str]] = ..., min_interval: _Optional[int] = ..., max_interval: _Optional[int] = ..., decay_half_life: _Optional[float] = ..., refine_steps: _Optional[int] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("low", "high", "size", "error_function", "policy", "preset_samples", "name", "max_depth", "idle_ttl_seconds")
    LOW_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    ERROR_FUNCTION_FIELD_NUMBER: _ClassVar[int]
    POLICY_FIELD_NUMBER: _ClassVar[int]
    PRESET_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    MAX_DEPTH_FIELD_NUMBER: _ClassVar[int]
    IDLE_TTL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    low: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    size: int
    error_function: ErrorFunction
    policy: AdaptationPolicy
    preset_samples: _containers.RepeatedScalarFieldContainer[float]
    name: str
    max_depth: int
    idle_ttl_seconds: int
    def __init__(self, low: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ..., size: _Optional[int] = ..., error_function: _Optional[_Union[ErrorFunction, _Mapping]] = ..., policy: _Optional[_Union[AdaptationPolicy, _Mapping]] = ..., preset_samples: _Optional[_Iterable[float]] = ..., name: _Optional[str] = ..., max_depth: _Optional[int] = ..., idle_ttl_seconds: _Optional[int] = ...) -> None: ...

class SessionSpec(_message.Message):
    __slots__ = ("low", "high", "size", "error_function", "policy", "name", "max_depth", "idle_ttl_seconds")
    LOW_FIELD_NUMBER: _ClassVar[int]
    HIGH_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    ERROR_FUNCTION_FIELD_NUMBER: _ClassVar[int]
    POLICY_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    MAX_DEPTH_FIELD_NUMBER: _ClassVar[int]
    IDLE_TTL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    low: _containers.RepeatedScalarFieldContainer[float]
    high: _containers.RepeatedScalarFieldContainer[float]
    size: int
    error_function: ErrorFunction
    policy: AdaptationPolicy
    name: str
    max_depth: int
    idle_ttl_seconds: int
    def __init__(self, low: _Optional[_Iterable[float]] = ..., high: _Optional[_Iterable[float]] = ..., size: _Optional[int] = ..., error_function: _Optional[_Union[ErrorFunction, _Mapping]] = ..., policy: _Optional[_Union[AdaptationPolicy, _Mapping]] = ..., name: _Optional[str] = ..., max_depth: _Optional[int] = ..., idle_ttl_seconds: _Optional[int] = ...) -> None: ...

class Session(_message.Message):
    __slots__ = ("id", "spec", "dims", "version", "points", "created_at", "import_receipt")
    ID_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    DIMS_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_FIELD_NUMBER: _ClassVar[int]
    IMPORT_RECEIPT_FIELD_NUMBER: _ClassVar[int]
    id: str
    spec: SessionSpec
    dims: int
    version: int
    points: int
    created_at: _timestamp_pb2.Timestamp
    import_receipt: bytes
    def __init__(self, id: _Optional[str] = ..., spec: _Optional[_Union[SessionSpec, _Mapping]] = ..., dims: _Optional[int] = ..., version: _Optional[int] = ..., points: _Optional[int] = ..., created_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., import_receipt: _Optional[bytes] = ...) -> None: ...

class GetSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class ListSessionsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListSessionsResponse(_message.Message):
    __slots__ = ("sessions",)
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    sessions: _containers.RepeatedCompositeFieldContainer[Session]
    def __init__(self, sessions: _Optional[_Iterable[_Union[Session, _Mapping]]] = ...) -> None: ...

class DeleteSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class DeleteSessionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class UpdateSessionRequest(_message.Message):
    __slots__ = ("session_id", "policy")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    POLICY_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    policy: AdaptationPolicy
    def __init__(self, session_id: _Optional[str] = ..., policy: _Optional[_Union[AdaptationPolicy, _Mapping]] = ...) -> None: ...

class NearestActionsRequest(_message.Message):
    __slots__ = ("session_id", "proto_actions", "k", "record", "request_id")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    PROTO_ACTIONS_FIELD_NUMBER: _ClassVar[int]
    K_FIELD_NUMBER: _ClassVar[int]
    RECORD_FIELD_NUMBER: _ClassVar[int]
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    proto_actions: _containers.RepeatedScalarFieldContainer[float]
    k: int
    record: bool
    request_id: int
    def __init__(self, session_id: _Optional[str] = ..., proto_actions: _Optional[_Iterable[float]] = ..., k: _Optional[int] = ..., record: bool = ..., request_id: _Optional[int] = ...) -> None: ...

class NearestActionsResponse(_message.Message):
    __slots__ = ("request_id", "version", "k", "k_truncated", "actions", "keys", "distances", "error")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    K_FIELD_NUMBER: _ClassVar[int]
    K_TRUNCATED_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    KEYS_FIELD_NUMBER: _ClassVar[int]
    DISTANCES_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    version: int
    k: int
    k_truncated: bool
    actions: _containers.RepeatedScalarFieldContainer[float]
    keys: _containers.RepeatedScalarFieldContainer[int]
    distances: _containers.RepeatedScalarFieldContainer[float]
    error: RpcStatus
    def __init__(self, request_id: _Optional[int] = ..., version: _Optional[int] = ..., k: _Optional[int] = ..., k_truncated: bool = ..., actions: _Optional[_Iterable[float]] = ..., keys: _Optional[_Iterable[int]] = ..., distances: _Optional[_Iterable[float]] = ..., error: _Optional[_Union[RpcStatus, _Mapping]] = ...) -> None: ...

class RpcStatus(_message.Message):
    __slots__ = ("code", "message", "owner_node")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    OWNER_NODE_FIELD_NUMBER: _ClassVar[int]
    code: int
    message: str
    owner_node: str
    def __init__(self, code: _Optional[int] = ..., message: _Optional[str] = ..., owner_node: _Optional[str] = ...) -> None: ...

class AdaptRequest(_message.Message):
    __slots__ = ("session_id", "max_iterations")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    MAX_ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    max_iterations: int
    def __init__(self, session_id: _Optional[str] = ..., max_iterations: _Optional[int] = ...) -> None: ...

class IterationReport(_message.Message):
    __slots__ = ("iteration", "size", "pruned", "expanded", "changed", "mean_node_error", "sample_mean_error", "unplaced", "holdout_mean_error")
    ITERATION_FIELD_NUMBER: _ClassVar[int]
    SIZE_FIELD_NUMBER: _ClassVar[int]
    PRUNED_FIELD_NUMBER: _ClassVar[int]
    EXPANDED_FIELD_NUMBER: _ClassVar[int]
    CHANGED_FIELD_NUMBER: _ClassVar[int]
    MEAN_NODE_ERROR_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_MEAN_ERROR_FIELD_NUMBER: _ClassVar[int]
    UNPLACED_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_MEAN_ERROR_FIELD_NUMBER: _ClassVar[int]
    iteration: int
    size: int
    pruned: int
    expanded: int
    changed: bool
    mean_node_error: float
    sample_mean_error: float
    unplaced: int
    holdout_mean_error: float
    def __init__(self, iteration: _Optional[int] = ..., size: _Optional[int] = ..., pruned: _Optional[int] = ..., expanded: _Optional[int] = ..., changed: bool = ..., mean_node_error: _Optional[float] = ..., sample_mean_error: _Optional[float] = ..., unplaced: _Optional[int] = ..., holdout_mean_error: _Optional[float] = ...) -> None: ...

class AdaptReport(_message.Message):
    __slots__ = ("session_id", "samples", "mean_error_before", "mean_error_after", "size_before", "size_after", "pruned", "expanded", "swapped", "stop_reason", "version_before", "version_after", "seconds", "iterations", "holdout_samples", "holdout_error_before", "holdout_error_after")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    MEAN_ERROR_BEFORE_FIELD_NUMBER: _ClassVar[int]
    MEAN_ERROR_AFTER_FIELD_NUMBER: _ClassVar[int]
    SIZE_BEFORE_FIELD_NUMBER: _ClassVar[int]
    SIZE_AFTER_FIELD_NUMBER: _ClassVar[int]
    PRUNED_FIELD_NUMBER: _ClassVar[int]
    EXPANDED_FIELD_NUMBER: _ClassVar[int]
    SWAPPED_FIELD_NUMBER: _ClassVar[int]
    STOP_REASON_FIELD_NUMBER: _ClassVar[int]
    VERSION_BEFORE_FIELD_NUMBER: _ClassVar[int]
    VERSION_AFTER_FIELD_NUMBER: _ClassVar[int]
    SECONDS_FIELD_NUMBER: _ClassVar[int]
    ITERATIONS_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_ERROR_BEFORE_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_ERROR_AFTER_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    samples: int
    mean_error_before: float
    mean_error_after: float
    size_before: int
    size_after: int
    pruned: int
    expanded: int
    swapped: bool
    stop_reason: str
    version_before: int
    version_after: int
    seconds: float
    iterations: _containers.RepeatedCompositeFieldContainer[IterationReport]
    holdout_samples: int
    holdout_error_before: float
    holdout_error_after: float
    def __init__(self, session_id: _Optional[str] = ..., samples: _Optional[int] = ..., mean_error_before: _Optional[float] = ..., mean_error_after: _Optional[float] = ..., size_before: _Optional[int] = ..., size_after: _Optional[int] = ..., pruned: _Optional[int] = ..., expanded: _Optional[int] = ..., swapped: bool = ..., stop_reason: _Optional[str] = ..., version_before: _Optional[int] = ..., version_after: _Optional[int] = ..., seconds: _Optional[float] = ..., iterations: _Optional[_Iterable[_Union[IterationReport, _Mapping]]] = ..., holdout_samples: _Optional[int] = ..., holdout_error_before: _Optional[float] = ..., holdout_error_after: _Optional[float] = ...) -> None: ...

class GetActionSetRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class ActionSet(_message.Message):
    __slots__ = ("session_id", "version", "dims", "points", "keys", "levels")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    DIMS_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    KEYS_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    version: int
    dims: int
    points: _containers.RepeatedScalarFieldContainer[float]
    keys: _containers.RepeatedScalarFieldContainer[int]
    levels: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, session_id: _Optional[str] = ..., version: _Optional[int] = ..., dims: _Optional[int] = ..., points: _Optional[_Iterable[float]] = ..., keys: _Optional[_Iterable[int]] = ..., levels: _Optional[_Iterable[int]] = ...) -> None: ...

class WatchActionSetRequest(_message.Message):
    __slots__ = ("session_id", "include_points")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_POINTS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    include_points: bool
    def __init__(self, session_id: _Optional[str] = ..., include_points: bool = ...) -> None: ...

class ActionSetEvent(_message.Message):
    __slots__ = ("session_id", "version", "points", "mean_error_before", "mean_error_after", "swapped_at", "action_set")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    MEAN_ERROR_BEFORE_FIELD_NUMBER: _ClassVar[int]
    MEAN_ERROR_AFTER_FIELD_NUMBER: _ClassVar[int]
    SWAPPED_AT_FIELD_NUMBER: _ClassVar[int]
    ACTION_SET_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    version: int
    points: int
    mean_error_before: float
    mean_error_after: float
    swapped_at: _timestamp_pb2.Timestamp
    action_set: ActionSet
    def __init__(self, session_id: _Optional[str] = ..., version: _Optional[int] = ..., points: _Optional[int] = ..., mean_error_before: _Optional[float] = ..., mean_error_after: _Optional[float] = ..., swapped_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., action_set: _Optional[_Union[ActionSet, _Mapping]] = ...) -> None: ...

class GetStatsRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class SessionStats(_message.Message):
    __slots__ = ("session_id", "queries", "recorded_samples", "buffer_fill", "buffer_capacity", "adaptations", "swaps", "refused_swaps", "last_mean_error", "best_mean_error", "version", "points", "last_swap_at", "resolution_p50", "reach_p50", "persist_failures", "last_schedule_decision", "skipped_adaptations", "schedule_error_rise")
    class ScheduleDecision(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        SCHEDULE_DECISION_UNSPECIFIED: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_INTERVAL: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_MANUAL: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_ERROR_ROSE: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_REACH_COLLAPSED: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_MAX_INTERVAL: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_STABLE: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_NO_BASELINE: _ClassVar[SessionStats.ScheduleDecision]
        SCHEDULE_DECISION_CONVERGING: _ClassVar[SessionStats.ScheduleDecision]
    SCHEDULE_DECISION_UNSPECIFIED: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_INTERVAL: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_MANUAL: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_ERROR_ROSE: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_REACH_COLLAPSED: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_MAX_INTERVAL: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_STABLE: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_NO_BASELINE: SessionStats.ScheduleDecision
    SCHEDULE_DECISION_CONVERGING: SessionStats.ScheduleDecision
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    QUERIES_FIELD_NUMBER: _ClassVar[int]
    RECORDED_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    BUFFER_FILL_FIELD_NUMBER: _ClassVar[int]
    BUFFER_CAPACITY_FIELD_NUMBER: _ClassVar[int]
    ADAPTATIONS_FIELD_NUMBER: _ClassVar[int]
    SWAPS_FIELD_NUMBER: _ClassVar[int]
    REFUSED_SWAPS_FIELD_NUMBER: _ClassVar[int]
    LAST_MEAN_ERROR_FIELD_NUMBER: _ClassVar[int]
    BEST_MEAN_ERROR_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    LAST_SWAP_AT_FIELD_NUMBER: _ClassVar[int]
    RESOLUTION_P50_FIELD_NUMBER: _ClassVar[int]
    REACH_P50_FIELD_NUMBER: _ClassVar[int]
    PERSIST_FAILURES_FIELD_NUMBER: _ClassVar[int]
    LAST_SCHEDULE_DECISION_FIELD_NUMBER: _ClassVar[int]
    SKIPPED_ADAPTATIONS_FIELD_NUMBER: _ClassVar[int]
    SCHEDULE_ERROR_RISE_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    queries: int
    recorded_samples: int
    buffer_fill: int
    buffer_capacity: int
    adaptations: int
    swaps: int
    refused_swaps: int
    last_mean_error: float
    best_mean_error: float
    version: int
    points: int
    last_swap_at: _timestamp_pb2.Timestamp
    resolution_p50: float
    reach_p50: float
    persist_failures: int
    last_schedule_decision: SessionStats.ScheduleDecision
    skipped_adaptations: int
    schedule_error_rise: float
    def __init__(self, session_id: _Optional[str] = ..., queries: _Optional[int] = ..., recorded_samples: _Optional[int] = ..., buffer_fill: _Optional[int] = ..., buffer_capacity: _Optional[int] = ..., adaptations: _Optional[int] = ..., swaps: _Optional[int] = ..., refused_swaps: _Optional[int] = ..., last_mean_error: _Optional[float] = ..., best_mean_error: _Optional[float] = ..., version: _Optional[int] = ..., points: _Optional[int] = ..., last_swap_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., resolution_p50: _Optional[float] = ..., reach_p50: _Optional[float] = ..., persist_failures: _Optional[int] = ..., last_schedule_decision: _Optional[_Union[SessionStats.ScheduleDecision, str]] = ..., skipped_adaptations: _Optional[int] = ..., schedule_error_rise: _Optional[float] = ...) -> None: ...

class PingRequest(_message.Message):
    __slots__ = ("request_id", "payload")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    payload: bytes
    def __init__(self, request_id: _Optional[int] = ..., payload: _Optional[bytes] = ...) -> None: ...

class PingResponse(_message.Message):
    __slots__ = ("request_id", "payload")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_FIELD_NUMBER: _ClassVar[int]
    request_id: int
    payload: bytes
    def __init__(self, request_id: _Optional[int] = ..., payload: _Optional[bytes] = ...) -> None: ...

class GetServerInfoRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ServerInfo(_message.Message):
    __slots__ = ("node_id", "sessions", "points_in_use", "max_total_points", "max_sessions", "version")
    NODE_ID_FIELD_NUMBER: _ClassVar[int]
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    POINTS_IN_USE_FIELD_NUMBER: _ClassVar[int]
    MAX_TOTAL_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_SESSIONS_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    node_id: str
    sessions: int
    points_in_use: int
    max_total_points: int
    max_sessions: int
    version: str
    def __init__(self, node_id: _Optional[str] = ..., sessions: _Optional[int] = ..., points_in_use: _Optional[int] = ..., max_total_points: _Optional[int] = ..., max_sessions: _Optional[int] = ..., version: _Optional[str] = ...) -> None: ...

class ExportSessionRequest(_message.Message):
    __slots__ = ("session_id", "include_samples", "seal_seconds")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    SEAL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    include_samples: bool
    seal_seconds: int
    def __init__(self, session_id: _Optional[str] = ..., include_samples: bool = ..., seal_seconds: _Optional[int] = ...) -> None: ...

class SessionExport(_message.Message):
    __slots__ = ("session_id", "version", "source_node", "data")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SOURCE_NODE_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    version: int
    source_node: str
    data: bytes
    def __init__(self, session_id: _Optional[str] = ..., version: _Optional[int] = ..., source_node: _Optional[str] = ..., data: _Optional[bytes] = ...) -> None: ...

class ImportSessionRequest(_message.Message):
    __slots__ = ("data",)
    DATA_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    def __init__(self, data: _Optional[bytes] = ...) -> None: ...

class CompleteMoveRequest(_message.Message):
    __slots__ = ("session_id", "moved_to", "version", "import_receipt")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    MOVED_TO_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    IMPORT_RECEIPT_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    moved_to: str
    version: int
    import_receipt: bytes
    def __init__(self, session_id: _Optional[str] = ..., moved_to: _Optional[str] = ..., version: _Optional[int] = ..., import_receipt: _Optional[bytes] = ...) -> None: ...

class UnsealSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...
