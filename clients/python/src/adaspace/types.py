"""Plain-Python / numpy views of the adaspace.v1 messages that the client returns, the
names of modes, error functions, expansions and stop reasons as `Literal` types, and
`SessionProtocol`: the one contract that a gRPC `adaspace.Session` and an embedded
`adaspace.embedded.Session` both satisfy (code written against it runs on either).

Callers get numpy arrays with fixed shapes and dtypes instead of flat protobuf repeated
fields; each object keeps the message it came from as `.raw` for anything not surfaced.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from typing import Any, Dict, List, Literal, Optional, Protocol, Tuple, Union, cast, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ._proto import action_space_pb2 as pb

__all__ = [
    "AdaptationMode",
    "ScheduleDecision",
    "ErrorFunctionName",
    "Expansion",
    "Split",
    "StopReason",
    "SessionProtocol",
    "as_box",
    "ERROR_FUNCTIONS",
    "ADAPTATION_MODES",
    "SessionInfo",
    "NearestResult",
    "ActionSet",
    "IterationReport",
    "AdaptReport",
    "SessionStats",
    "SwapEvent",
]

#: When a session adapts: "auto" (every `adapt_every` recorded samples after `warmup`),
#: "manual" (only on `adapt()`), "off" (never), "scheduled" (checked every
#: `min_interval` samples, adapting only when the serving set went stale, at the latest
#: after `max_interval`).
AdaptationMode = Literal["auto", "manual", "off", "scheduled"]
#: Why the last adaptation ran, or why the last scheduled check skipped one.
ScheduleDecision = Literal[
    "none", "interval", "manual", "error_rose", "reach_collapsed", "max_interval", "stable", "no_baseline", "converging"
]
#: How a sample's distance becomes its error ("power" takes `power=`; a bare number is
#: a power exponent too).
ErrorFunctionName = Literal["direct", "square", "sqrt", "power"]
#: How an update grows the tree: "demand" (the size stays `size`) or "thesis".
Expansion = Literal["demand", "thesis"]
#: How a node of the tree expands: "full" (along every axis, 2^n children; up to 16
#: dims) or "widest" (along one axis: a binary tree, any number of dims, "demand" only).
#: Unset (None) at creation: "full" up to 16 dims, "widest" above.
Split = Literal["full", "widest"]
#: Why an adaptation stopped: "not_better" means the updates changed the set but it did
#: not beat the serving one on the held-out samples, so nothing was swapped.
StopReason = Literal["unchanged", "oscillation", "max_iterations", "no_samples", "not_better"]
#: What a field reads when the server sent a value this client does not know.
UnknownName = Literal["unknown"]

ERROR_FUNCTIONS = {
    "direct": pb.ErrorFunction.KIND_DIRECT,
    "square": pb.ErrorFunction.KIND_SQUARE,
    "sqrt": pb.ErrorFunction.KIND_SQRT,
    "power": pb.ErrorFunction.KIND_POWER,
}
_ERROR_FUNCTION_NAMES: Dict[int, ErrorFunctionName] = {v: cast(ErrorFunctionName, k) for k, v in ERROR_FUNCTIONS.items()}
# The proto's documented defaults for unset enums.
_ERROR_FUNCTION_NAMES[pb.ErrorFunction.KIND_UNSPECIFIED] = "square"

ADAPTATION_MODES = {
    "auto": pb.AdaptationPolicy.MODE_AUTO,
    "manual": pb.AdaptationPolicy.MODE_MANUAL,
    "off": pb.AdaptationPolicy.MODE_OFF,
    "scheduled": pb.AdaptationPolicy.MODE_SCHEDULED,
}
_SCHEDULE_DECISIONS: Dict[int, ScheduleDecision] = {
    pb.SessionStats.SCHEDULE_DECISION_UNSPECIFIED: "none",
    pb.SessionStats.SCHEDULE_DECISION_INTERVAL: "interval",
    pb.SessionStats.SCHEDULE_DECISION_MANUAL: "manual",
    pb.SessionStats.SCHEDULE_DECISION_ERROR_ROSE: "error_rose",
    pb.SessionStats.SCHEDULE_DECISION_REACH_COLLAPSED: "reach_collapsed",
    pb.SessionStats.SCHEDULE_DECISION_MAX_INTERVAL: "max_interval",
    pb.SessionStats.SCHEDULE_DECISION_STABLE: "stable",
    pb.SessionStats.SCHEDULE_DECISION_NO_BASELINE: "no_baseline",
    pb.SessionStats.SCHEDULE_DECISION_CONVERGING: "converging",
}
_MODE_NAMES: Dict[int, AdaptationMode] = {v: cast(AdaptationMode, k) for k, v in ADAPTATION_MODES.items()}
_MODE_NAMES[pb.AdaptationPolicy.MODE_UNSPECIFIED] = "auto"

# How an update grows the tree: "demand" (the default: the size stays `size`) or
# "thesis" (the thesis's update exactly, shrinking included, for reproducing it).
EXPANSIONS = {
    "demand": pb.AdaptationPolicy.EXPANSION_DEMAND,
    "thesis": pb.AdaptationPolicy.EXPANSION_THESIS,
}
_EXPANSION_NAMES: Dict[int, Expansion] = {v: cast(Expansion, k) for k, v in EXPANSIONS.items()}
_EXPANSION_NAMES[pb.AdaptationPolicy.EXPANSION_UNSPECIFIED] = "demand"

# How a node of the tree expands (fixed at creation; see `Split`).
SPLITS = {
    "full": pb.AdaptationPolicy.SPLIT_FULL,
    "widest": pb.AdaptationPolicy.SPLIT_WIDEST,
}
_SPLIT_NAMES: Dict[int, Split] = {v: cast(Split, k) for k, v in SPLITS.items()}
# A server that predates the split names none: it served at most 16 dims, all "full".
_SPLIT_NAMES[pb.AdaptationPolicy.SPLIT_UNSPECIFIED] = "full"

# The server's default held-out fraction when a policy leaves it unset.
DEFAULT_HOLDOUT_FRACTION = 0.2


def as_box(low: ArrayLike, high: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
    """The box `low..high` as two flat float64 arrays of one length; a scalar bound next
    to a vector one means "the same on every axis" (as in gymnasium)."""
    lo = np.asarray(low, dtype=np.float64)
    hi = np.asarray(high, dtype=np.float64)
    lo, hi = np.broadcast_arrays(lo, hi)
    return np.atleast_1d(lo).ravel(), np.atleast_1d(hi).ravel()


def _timestamp(msg: Any, present: bool = True) -> Optional[_dt.datetime]:
    if not present:
        return None
    return _dt.datetime.fromtimestamp(msg.seconds + msg.nanos * 1e-9, tz=_dt.timezone.utc)


@dataclass(frozen=True, eq=False)  # numpy fields: == would be ambiguous
class SessionInfo:
    """A session's identity, spec and current set size/version (the `Session` message)."""

    id: str
    name: str
    dims: int
    low: np.ndarray
    high: np.ndarray
    size: int
    error_fn: Union[ErrorFunctionName, UnknownName]
    power: float
    adaptation: Union[AdaptationMode, UnknownName]
    adapt_every: int
    warmup: int
    max_iterations: int
    holdout_fraction: float
    min_level: int
    expansion: Union[Expansion, UnknownName]
    max_depth: int
    version: int
    points: int
    created_at: Optional[_dt.datetime]
    raw: Any = field(repr=False, compare=False, default=None)
    #: Seconds without a query or call naming it before the server deletes it (0 = never).
    idle_ttl_seconds: int = 0
    #: How the session's tree expands ("full" or "widest"), fixed at creation.
    split: Union[Split, UnknownName] = "full"
    #: The scheduled mode's bounds in recorded samples (kept, unused, in other modes).
    min_interval: int = 0
    max_interval: int = 0
    #: Decayed statistics' half-life in samples; None = off.
    decay_half_life: Optional[float] = None
    #: Refinement steps per adaptation (0 = off: the tree's lattice points).
    refine_steps: int = 0

    @classmethod
    def from_proto(cls, msg: "pb.Session") -> "SessionInfo":
        spec = msg.spec
        return cls(
            id=msg.id,
            name=spec.name,
            dims=msg.dims,
            low=np.array(spec.low, dtype=np.float64),
            high=np.array(spec.high, dtype=np.float64),
            size=spec.size,
            error_fn=_ERROR_FUNCTION_NAMES.get(spec.error_function.kind, "unknown"),
            power=spec.error_function.power,
            adaptation=_MODE_NAMES.get(spec.policy.mode, "unknown"),
            adapt_every=spec.policy.adapt_every,
            warmup=spec.policy.warmup,
            max_iterations=spec.policy.max_iterations,
            holdout_fraction=(
                spec.policy.holdout_fraction
                if spec.policy.HasField("holdout_fraction")
                else DEFAULT_HOLDOUT_FRACTION
            ),
            min_level=spec.policy.min_level,
            expansion=_EXPANSION_NAMES.get(spec.policy.expansion, "unknown"),
            max_depth=spec.max_depth,
            version=msg.version,
            points=msg.points,
            created_at=_timestamp(msg.created_at, msg.HasField("created_at")),
            raw=msg,
            idle_ttl_seconds=spec.idle_ttl_seconds,
            split=_SPLIT_NAMES.get(spec.policy.split, "unknown"),
            min_interval=spec.policy.min_interval,
            max_interval=spec.policy.max_interval,
            decay_half_life=(
                spec.policy.decay_half_life if spec.policy.HasField("decay_half_life") else None
            ),
            # A server that predates the field refines nothing.
            refine_steps=spec.policy.refine_steps if spec.policy.HasField("refine_steps") else 0,
        )


@dataclass(frozen=True, eq=False)  # numpy fields: == would be ambiguous
class NearestResult:
    """The K nearest discrete actions for each of B proto-actions.

    `actions` is float32 (B, K, n) in box coordinates, nearest first; `keys` uint64 (B, K)
    stable node identities; `distances` float32 (B, K), Euclidean in the unit cube.
    `version` is the action-set version all answers came from. `k_truncated` is set when
    the set held fewer than the requested k points (then K < k).
    """

    actions: np.ndarray
    keys: np.ndarray
    distances: np.ndarray
    version: int
    k: int
    k_truncated: bool
    request_id: int = 0

    @property
    def best(self) -> np.ndarray:
        """The nearest action per proto-action, (B, n)."""
        return self.actions[:, 0, :]

    def __len__(self) -> int:
        return self.actions.shape[0]


@dataclass(frozen=True, eq=False)  # numpy fields: == would be ambiguous
class ActionSet:
    """All current discrete actions: `points` float64 (P, n) in box coordinates, `keys`
    uint64 (P,), `levels` uint32 (P,) tree levels (0 = root), and the set's `version`."""

    session_id: str
    version: int
    dims: int
    points: np.ndarray
    keys: np.ndarray
    levels: np.ndarray

    @classmethod
    def from_proto(cls, msg: "pb.ActionSet") -> "ActionSet":
        dims = int(msg.dims)
        points = np.array(msg.points, dtype=np.float64)
        points = points.reshape(-1, dims) if dims else points.reshape(0, 0)
        return cls(
            session_id=msg.session_id,
            version=msg.version,
            dims=dims,
            points=points,
            keys=np.array(msg.keys, dtype=np.uint64),
            levels=np.array(msg.levels, dtype=np.uint32),
        )

    def __len__(self) -> int:
        return self.points.shape[0]


@dataclass(frozen=True)
class IterationReport:
    iteration: int
    size: int
    pruned: int
    expanded: int
    changed: bool
    mean_node_error: float
    sample_mean_error: float
    # Budget the update could not place (depth limit, exact duplicates), left in place.
    unplaced: int = 0
    # This shape's mean error on the held-out samples; None without validation.
    holdout_mean_error: Optional[float] = None


@dataclass(frozen=True)
class AdaptReport:
    """What one adaptation did (the `AdaptReport` message). `stop_reason` is one of
    "unchanged", "oscillation", "max_iterations", "no_samples", "not_better" (the
    updates changed the set, but it did not beat the serving one on the held-out samples
    by more than their noise, so nothing was swapped). `holdout_samples` is 0 when the
    policy's `holdout_fraction` is 0; `holdout_error_before`/`_after` are the held-out
    samples' mean error on the set serving before and after."""

    session_id: str
    samples: int
    mean_error_before: float
    mean_error_after: float
    size_before: int
    size_after: int
    pruned: int
    expanded: int
    swapped: bool
    stop_reason: StopReason
    version_before: int
    version_after: int
    seconds: float
    iterations: List[IterationReport]
    holdout_samples: int = 0
    holdout_error_before: float = 0.0
    holdout_error_after: float = 0.0
    raw: Any = field(repr=False, compare=False, default=None)

    @classmethod
    def from_proto(cls, msg: "pb.AdaptReport") -> "AdaptReport":
        return cls(
            session_id=msg.session_id,
            samples=msg.samples,
            mean_error_before=msg.mean_error_before,
            mean_error_after=msg.mean_error_after,
            size_before=msg.size_before,
            size_after=msg.size_after,
            pruned=msg.pruned,
            expanded=msg.expanded,
            swapped=msg.swapped,
            stop_reason=cast(StopReason, msg.stop_reason),
            version_before=msg.version_before,
            version_after=msg.version_after,
            seconds=msg.seconds,
            iterations=[
                IterationReport(
                    iteration=it.iteration,
                    size=it.size,
                    pruned=it.pruned,
                    expanded=it.expanded,
                    changed=it.changed,
                    mean_node_error=it.mean_node_error,
                    sample_mean_error=it.sample_mean_error,
                    unplaced=it.unplaced,
                    holdout_mean_error=it.holdout_mean_error if it.HasField("holdout_mean_error") else None,
                )
                for it in msg.iterations
            ],
            holdout_samples=msg.holdout_samples,
            holdout_error_before=msg.holdout_error_before,
            holdout_error_after=msg.holdout_error_after,
            raw=msg,
        )


@dataclass(frozen=True)
class SessionStats:
    """Counters of one session (the `SessionStats` message)."""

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
    last_swap_at: Optional[_dt.datetime]
    #: Median unit-cube distance from recent proto-actions to their nearest action.
    resolution_p50: float = 0.0
    #: Median unit-cube distance to the K-th nearest: falling reach = the K actions a
    #: Wolpertinger critic scores span less of the box ("saturation", thesis 5.2).
    reach_p50: float = 0.0
    raw: Any = field(repr=False, compare=False, default=None)
    #: Why the last adaptation ran or the last scheduled check skipped one (since the
    #: serving process started).
    last_schedule_decision: Union[ScheduleDecision, UnknownName] = "none"
    #: Scheduled checks that skipped an adaptation.
    skipped_adaptations: int = 0
    #: The last check's error rise over the baseline, in standard errors.
    schedule_error_rise: float = 0.0

    @classmethod
    def from_proto(cls, msg: "pb.SessionStats") -> "SessionStats":
        return cls(
            session_id=msg.session_id,
            queries=msg.queries,
            recorded_samples=msg.recorded_samples,
            buffer_fill=msg.buffer_fill,
            buffer_capacity=msg.buffer_capacity,
            adaptations=msg.adaptations,
            swaps=msg.swaps,
            refused_swaps=msg.refused_swaps,
            last_mean_error=msg.last_mean_error,
            best_mean_error=msg.best_mean_error,
            version=msg.version,
            points=msg.points,
            last_swap_at=_timestamp(msg.last_swap_at, msg.HasField("last_swap_at")),
            resolution_p50=msg.resolution_p50,
            reach_p50=msg.reach_p50,
            raw=msg,
            last_schedule_decision=_SCHEDULE_DECISIONS.get(msg.last_schedule_decision, "unknown"),
            skipped_adaptations=msg.skipped_adaptations,
            schedule_error_rise=msg.schedule_error_rise,
        )


@dataclass(frozen=True, eq=False)  # numpy fields: == would be ambiguous
class SwapEvent:
    """One swap of a session's action set (the `ActionSetEvent` message). `action_set` is
    only filled when the watch asked for `include_points=True`."""

    session_id: str
    version: int
    points: int
    mean_error_before: float
    mean_error_after: float
    swapped_at: Optional[_dt.datetime]
    action_set: Optional[ActionSet]

    @classmethod
    def from_proto(cls, msg: "pb.ActionSetEvent") -> "SwapEvent":
        return cls(
            session_id=msg.session_id,
            version=msg.version,
            points=msg.points,
            mean_error_before=msg.mean_error_before,
            mean_error_after=msg.mean_error_after,
            swapped_at=_timestamp(msg.swapped_at, msg.HasField("swapped_at")),
            action_set=ActionSet.from_proto(msg.action_set) if msg.HasField("action_set") else None,
        )


@runtime_checkable
class SessionProtocol(Protocol):
    """One adaptive action set, wherever it lives: the contract that the gRPC
    `adaspace.Session` and the embedded `adaspace.embedded.Session` both satisfy, member
    for member with the same signatures (a test compares them). Each side adds its own
    extras (the gRPC `watch()`, the embedded `path` and `policy`), which are not part of
    it. `timeout` is in seconds; the embedded session has no transport and ignores it
    where nothing can wait."""

    id: str
    info: SessionInfo

    @property
    def dims(self) -> int: ...

    @property
    def low(self) -> np.ndarray: ...

    @property
    def high(self) -> np.ndarray: ...

    def refresh(self) -> SessionInfo:
        """Re-read the session (version, point count, policy)."""
        ...

    def nearest(self, proto_actions: ArrayLike, k: int = 1, record: bool = True) -> NearestResult:
        """The `k` nearest discrete actions to each proto-action ((n,) or (B, n), box
        coordinates); `record=False` does not feed adaptation."""
        ...

    def adapt(self, max_iterations: Optional[int] = None, timeout: Optional[float] = None) -> AdaptReport:
        """Adapt now on the buffered samples and report what happened."""
        ...

    def action_set(self, timeout: Optional[float] = None) -> ActionSet:
        """Every current discrete action."""
        ...

    def stats(self, timeout: Optional[float] = None) -> SessionStats:
        """Counters and adaptation figures."""
        ...

    def update_policy(
        self,
        adaptation: Optional[AdaptationMode] = None,
        adapt_every: Optional[int] = None,
        warmup: Optional[int] = None,
        max_iterations: Optional[int] = None,
        timeout: Optional[float] = None,
        *,
        holdout_fraction: Optional[float] = None,
        min_level: Optional[int] = None,
        expansion: Optional[Expansion] = None,
        split: Optional[Split] = None,
        min_interval: Optional[int] = None,
        max_interval: Optional[int] = None,
        decay_half_life: Union[float, Literal["off"], None] = None,
        refine_steps: Optional[int] = None,
    ) -> SessionInfo:
        """Change the adaptation policy; None keeps a field's current value (`split`
        is fixed at creation: only the session's own is accepted;
        `decay_half_life="off"` turns decay off; `refine_steps=0` turns refinement
        off)."""
        ...

    def delete(self) -> None:
        """Delete the session and close this handle."""
        ...

    def close(self) -> None:
        """Close this handle (a server-side session stays on the server)."""
        ...

    def __enter__(self) -> "SessionProtocol": ...

    def __exit__(self, *exc: Any) -> None: ...
