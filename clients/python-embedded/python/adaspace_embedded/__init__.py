"""adaspace_embedded: the adaptive action space inside the agent's own process.

    from adaspace.embedded import Session          # or: from adaspace_embedded import Session
    session = Session(low=[-2.0], high=[2.0], size=255, adaptation="auto")
    result = session.nearest(proto_actions, k=25)  # adaspace.NearestResult, as over gRPC

`Session` satisfies `adaspace.types.SessionProtocol`, as the gRPC `adaspace.Session`
does: the same methods with the same signatures (`nearest`, `adapt`, `action_set`,
`stats`, `update_policy`, `refresh`, `close`, `delete`), returns its result types
(`NearestResult`, `AdaptReport`, `ActionSet`, `SessionStats`, `SessionInfo`) and raises
its exceptions (`adaspace.InvalidArgument`, ...), so code moves between the two by
changing the line that makes the session. The work is the server's, in Rust: the core's
K-nearest search with the GIL released, a sample buffer that never waits, and a
background thread per session that adapts and swaps the set in; queries never wait on
it.

Differences, each because there is no server: no `watch()`; no transport limits (batch
size, k up to the session size); several threads may query one session at once (no
`ConcurrentUseError`); pickling raises `TypeError`; after `os.fork()` the child's copy
answers queries from the set it had but does not record or adapt (README, "Processes").

Persistence: `Session(..., path="arm.session")` keeps the session in a file in the
server's session format (README, "Persistence"): opened if it exists, else created
there; every swap is written before it is served. `Session.open(path)` opens one
whatever its spec. Copied into a server's `--data-dir` as `<session.id>.session`, the
server serves it; a server's file opens here.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import os
import uuid
from typing import Any, Dict, Literal, Optional, Type, TypeVar, Union

import numpy as np
from numpy.typing import ArrayLike

from adaspace import errors
from adaspace.types import (
    ADAPTATION_MODES,
    SPLITS,
    ActionSet,
    AdaptationMode,
    AdaptReport,
    ErrorFunctionName,
    Expansion,
    IterationReport,
    NearestResult,
    SessionInfo,
    SessionStats,
    Split,
    as_box,
)

from . import _native

__all__ = ["Session"]
__version__ = "0.1.0"

_U32_MAX = 2**32 - 1
_U64_MAX = 2**64 - 1
_ERROR_FUNCTIONS = ("direct", "square", "sqrt", "power")

# A child of fork() has the parent's memory but none of its threads: mark every session
# made before the fork as a copy without a worker (see `Session`).
os.register_at_fork(after_in_child=_native._after_fork_in_child)

T = TypeVar("T")


def _build(cls: Type[T], values: Dict[str, Any]) -> T:
    """`cls(**values)` with only the fields `cls` has: the gRPC client's types gain fields
    (held-out figures were added later), and an older or newer one must still work."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    return cls(**{k: v for k, v in values.items() if k in names})


def _timestamp(ms: int) -> Optional[_dt.datetime]:
    return _dt.datetime.fromtimestamp(ms / 1000, tz=_dt.timezone.utc) if ms else None


def _u(name: str, value: Any, hi: int) -> int:
    if isinstance(value, bool) or not 0 <= int(value) <= hi:
        raise errors.InvalidArgument(f"{name} must be in 0..={hi}; got {value}")
    return int(value)


def _mode(adaptation: str) -> str:
    mode = str(adaptation).lower()
    if mode not in ADAPTATION_MODES:
        raise errors.InvalidArgument(f"adaptation must be one of {sorted(ADAPTATION_MODES)}; got {adaptation!r}")
    return mode


def _split(split: Optional[str]) -> Optional[str]:
    # Checked here as the gRPC client checks it, so both raise the same message.
    if split is None:
        return None
    name = str(split).lower()
    if name not in SPLITS:
        raise errors.InvalidArgument(f"split must be one of {sorted(SPLITS)}; got {str(split)[:64]!r}")
    return name
def _decay(current: Optional[float], asked: Union[float, str, None]) -> Optional[float]:
    """`update_policy`'s decay: None keeps the current one, "off" turns it off."""
    if asked is None:
        return current
    if isinstance(asked, str):
        if asked.lower() != "off":
            raise errors.InvalidArgument(f'decay_half_life must be a number of samples or "off"; got {asked[:64]!r}')
        return None
    return float(asked)


def _error_function(error_fn: Union[ErrorFunctionName, float], power: Optional[float]) -> "tuple[str, Optional[float]]":
    if isinstance(error_fn, (int, float)) and not isinstance(error_fn, bool):
        return "power", float(error_fn)
    kind = str(error_fn).lower()
    if kind not in _ERROR_FUNCTIONS:
        raise errors.InvalidArgument(
            f"error_fn must be one of {sorted(_ERROR_FUNCTIONS)} or a power exponent; got {error_fn!r}"
        )
    return kind, (None if power is None else float(power))


class Session:
    """An adaptive discrete action set in this process, with the gRPC `Session`'s API.

    The arguments are `Client.create_session`'s: the box `low..high` (scalars broadcast),
    `size` discrete actions, `error_fn` ("direct", "square", "sqrt", "power" with
    `power=`, or a bare exponent), `adaptation` ("auto": every `adapt_every` recorded
    samples after `warmup`; "manual": only on `adapt()`; "off"), `preset_samples` (S, n)
    to adapt to before the first query, `name`, `max_iterations`, `max_depth`; and the
    held-out and floor policy fields: `holdout_fraction` (None = 0.2, 0 = no validation),
    `min_level` (the coverage floor), `expansion` ("demand" or "thesis"); `split`, how a
    node expands: "full" (2^n children, up to 16 dims) or "widest" (one axis, any number
    of dims, "demand" only), None = "full" up to 16 dims and "widest" above, fixed for
    the session's life; the scheduled mode's `min_interval` and `max_interval` (0 = the
    defaults) and `decay_half_life` (samples; None = off); `refine_steps` (None = 1, 0 =
    off, at most 64): refinement steps per adaptation, which move points off the lattice.
    `buffer_samples` is the sample buffer's capacity (the server's default).

    `path` (keyword): the session's file, in the server's format. If a file is there, it
    is opened: its spec must equal the arguments' (`low`, `high`, `size`, `error_fn`,
    `max_depth`, `name`), else `FailedPrecondition`; the file's policy, points, version
    and counters are the session's (the policy arguments are checked but not used,
    `preset_samples` is not used; `update_policy` changes the policy). A file that is damaged or
    that the server's restore checks refuse raises `DataLoss`, one that cannot be read
    `Internal`. Without a file, the new session is written there before the constructor
    returns. Each swap, policy change and `close()` rewrites the file atomically (temp
    file, fsync, rename), durable before the new set is served; a failed write raises
    `Internal` from `adapt()` and swaps nothing.

    Thread-safe: any number of threads may call `nearest` at once, and adaptation runs
    on the session's own thread meanwhile. `close()` (or the `with` block's end) stops
    that thread.
    """

    def __init__(
        self,
        low: ArrayLike,
        high: ArrayLike,
        size: int,
        error_fn: Union[ErrorFunctionName, float] = "square",
        adaptation: AdaptationMode = "auto",
        adapt_every: int = 10000,
        warmup: int = 0,
        preset_samples: Optional[ArrayLike] = None,
        name: Optional[str] = None,
        max_iterations: Optional[int] = None,
        *,
        power: Optional[float] = None,
        max_depth: Optional[int] = None,
        holdout_fraction: Optional[float] = None,
        min_level: int = 0,
        expansion: Expansion = "demand",
        split: Optional[Split] = None,
        buffer_samples: int = 100_000,
        path: Union[str, "os.PathLike[str]", None] = None,
        min_interval: int = 0,
        max_interval: int = 0,
        decay_half_life: Optional[float] = None,
        refine_steps: Optional[int] = None,
    ):
        lo, hi = as_box(low, high)
        if isinstance(size, bool) or not 0 <= int(size) <= _U64_MAX:
            raise errors.InvalidArgument(f"size must be a non-negative integer; got {size!r}")
        kind, power = _error_function(error_fn, power)
        preset = None
        if preset_samples is not None:
            preset = np.ascontiguousarray(preset_samples, dtype=np.float32)
            if preset.ndim == 2 and preset.shape[1] != lo.size:
                raise errors.InvalidArgument(
                    f"preset_samples have {preset.shape[1]} coordinates but the box has {lo.size} dims"
                )
        self._core = _native.Core(
            str(uuid.uuid4()),
            lo.tolist(),
            hi.tolist(),
            int(size),
            kind,
            power,
            _u("max_depth", max_depth or 0, _U32_MAX),
            name or "",
            _mode(adaptation),
            _u("adapt_every", adapt_every, _U64_MAX),
            _u("warmup", warmup, _U64_MAX),
            _u("max_iterations", max_iterations or 0, _U32_MAX),
            None if holdout_fraction is None else float(holdout_fraction),
            _u("min_level", min_level, _U32_MAX),
            str(expansion).lower(),
            preset,
            _u("buffer_samples", buffer_samples, _U64_MAX),
            None if path is None else os.fspath(path),
            _split(split),
            _u("min_interval", min_interval, _U64_MAX),
            _u("max_interval", max_interval, _U64_MAX),
            None if decay_half_life is None else float(decay_half_life),
            None if refine_steps is None else _u("refine_steps", refine_steps, _U32_MAX),
        )
        self.info = self._info()
        self.id = self.info.id

    @classmethod
    def open(cls, path: Union[str, "os.PathLike[str]"], *, buffer_samples: int = 100_000) -> "Session":
        """The session stored at `path` (written by this mode or by a server), whatever
        its spec: `NotFound` without a file, `DataLoss` for a damaged one. It keeps
        persisting there, as a `Session(..., path=path)` does."""
        self = cls.__new__(cls)
        self._core = _native.Core.open(os.fspath(path), _u("buffer_samples", buffer_samples, _U64_MAX))
        self.info = self._info()
        self.id = self.info.id
        return self

    # -- metadata -------------------------------------------------------------------

    def _info(self) -> SessionInfo:
        d = self._core.info()
        d.pop("path")
        d["low"] = np.array(d["low"], dtype=np.float64)
        d["high"] = np.array(d["high"], dtype=np.float64)
        d["created_at"] = _timestamp(d.pop("created_at_ms"))
        d["raw"] = None
        return _build(SessionInfo, d)

    @property
    def dims(self) -> int:
        return self.info.dims

    @property
    def low(self) -> np.ndarray:
        return self.info.low

    @property
    def high(self) -> np.ndarray:
        return self.info.high

    @property
    def policy(self) -> Dict[str, Any]:
        """The resolved policy, the held-out and floor fields included
        (`holdout_fraction`, `min_level`, `expansion`, `split`), which an older `SessionInfo` may
        not carry."""
        d = self._core.info()
        keys = (
            "adaptation",
            "adapt_every",
            "warmup",
            "max_iterations",
            "holdout_fraction",
            "min_level",
            "expansion",
            "split",
            "min_interval",
            "max_interval",
            "decay_half_life",
            "refine_steps",
        )
        return {k: d[k] for k in keys}

    @property
    def path(self) -> Optional[str]:
        """The session's file, or None when it has none."""
        return self._core.info()["path"]

    @property
    def persist_failures(self) -> int:
        """Failed writes of the session's file since this object opened or created it."""
        return int(self._core.stats()["persist_failures"])

    @property
    def forked_copy(self) -> bool:
        """Whether this object was inherited through `os.fork()` (see the module docs)."""
        return self._core.forked_copy

    def refresh(self) -> SessionInfo:
        """Re-read the session (version, point count, policy)."""
        self.info = self._info()
        return self.info

    def __repr__(self) -> str:
        name = f" name={self.info.name!r}" if self.info.name else ""
        return f"<adaspace_embedded.Session {self.id}{name} dims={self.dims}>"

    def __reduce__(self) -> Any:
        # The native object refuses too; this names the class the user holds.
        raise TypeError(
            "adaspace_embedded.Session cannot be pickled: it owns an adaptation thread and its "
            "state lives in this process; create one per process, or share one session between "
            "processes through the gRPC server"
        )

    # -- hot path -------------------------------------------------------------------

    def nearest(self, proto_actions: ArrayLike, k: int = 1, record: bool = True) -> NearestResult:
        """The `k` nearest discrete actions to each proto-action, as the gRPC `Session`
        answers: `proto_actions` (n,) or (B, n) in box coordinates (clamped to the box;
        read as float32, as the wire carries them; a C-contiguous float32 array is read
        in place); a `NearestResult` with `actions` (B, K, n) float32, `keys` (B, K)
        uint64, `distances` (B, K) float32, `version`, `k`, `k_truncated`.
        `record=False` does not feed adaptation. The GIL is released during the search.
        """
        actions, keys, distances, version, kk, truncated = self._core.nearest(proto_actions, k, bool(record))
        return NearestResult(actions, keys, distances, version, kk, truncated)

    # -- adaptation and inspection --------------------------------------------------

    def adapt(self, max_iterations: Optional[int] = None, timeout: Optional[float] = None) -> AdaptReport:
        """Adapt now on the buffered samples and return the report (blocks until done,
        or `DeadlineExceeded` after `timeout` s while it goes on in the background)."""
        n = int(max_iterations or 0)
        if not 0 <= n <= _U32_MAX:
            raise errors.InvalidArgument(f"max_iterations must be in 0..={_U32_MAX}; got {max_iterations}")
        native = self._core.adapt(n, timeout)
        d = dict(native)
        d["iterations"] = [IterationReport(**it) for it in d["iterations"]]
        d["session_id"] = self.id
        # As over gRPC, where `raw` is the proto message: every field the native report
        # has (the held-out figures included), whether the dataclass has them or not.
        d["raw"] = native
        return _build(AdaptReport, d)

    def action_set(self, timeout: Optional[float] = None) -> ActionSet:
        """All current discrete actions (points (P, n) float64, keys, levels, version)."""
        version, points, keys, levels = self._core.action_set()
        return ActionSet(
            session_id=self.id, version=version, dims=self.dims, points=points, keys=keys, levels=levels
        )

    def stats(self, timeout: Optional[float] = None) -> SessionStats:
        d = self._core.stats()
        d["session_id"] = self.id
        d["last_swap_at"] = _timestamp(d.pop("last_swap_at_ms"))
        d["raw"] = None
        return _build(SessionStats, d)

    @property
    def dropped_samples(self) -> int:
        """Samples the buffer dropped because every shard was busy (never on one thread)."""
        return int(self._core.stats()["dropped_samples"])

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
        """Change the adaptation policy; arguments left as None keep the current values
        (`decay_half_life="off"` turns decay off; `refine_steps=0` turns refinement off). The policy is replaced whole and at
        once: a refused value changes nothing. `split` is fixed at creation: naming
        another than the session's is `InvalidArgument`."""
        cur = self.policy
        self._core.update_policy(
            _mode(cur["adaptation"] if adaptation is None else adaptation),
            _u("adapt_every", cur["adapt_every"] if adapt_every is None else adapt_every, _U64_MAX),
            _u("warmup", cur["warmup"] if warmup is None else warmup, _U64_MAX),
            _u("max_iterations", cur["max_iterations"] if max_iterations is None else max_iterations, _U32_MAX),
            float(cur["holdout_fraction"] if holdout_fraction is None else holdout_fraction),
            _u("min_level", cur["min_level"] if min_level is None else min_level, _U32_MAX),
            str(cur["expansion"] if expansion is None else expansion).lower(),
            _split(split),
            _u("min_interval", cur["min_interval"] if min_interval is None else min_interval, _U64_MAX),
            _u("max_interval", cur["max_interval"] if max_interval is None else max_interval, _U64_MAX),
            _decay(cur["decay_half_life"], decay_half_life),
            _u("refine_steps", cur["refine_steps"] if refine_steps is None else refine_steps, _U32_MAX),
        )
        return self.refresh()

    # -- lifetime -------------------------------------------------------------------

    def close(self) -> None:
        """Stop the adaptation thread (after the job it is on; with a file, it writes the
        session a last time, counters included); later calls raise `StreamClosed`, as
        on a closed gRPC handle."""
        self._core.close()

    def delete(self) -> None:
        """Close the session and, if it has a file, remove the file: as over gRPC, a
        deleted session is gone. A forked copy cannot delete its parent's file
        (`FailedPrecondition`)."""
        path = self.path
        if path is not None and self.forked_copy:
            raise errors.FailedPrecondition(
                f"session {self.id} was inherited through fork(): deleting it would remove the "
                f"parent's file {path}; delete it in the process that created it"
            )
        self.close()
        if path is not None:
            try:
                os.remove(path)
            except FileNotFoundError:
                pass

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
