"""The adaspace gRPC client: `Client` (channel, auth, session management) and `Session`
(the per-session hot path over one long-lived NearestActions stream, plus adaptation,
inspection and watching).

Hot-path design: each `Session` keeps ONE bidirectional NearestActions call open and
reuses it. Requests go into a queue that gRPC's request-iterator thread drains; the
caller then reads the matching response synchronously from the response iterator. A
per-session non-blocking lock admits one caller at a time; a concurrent caller gets
`ConcurrentUseError` instead of stealing (or waiting forever on) another thread's reply.
"""

from __future__ import annotations

import itertools
import os
import queue
import threading
import weakref
from typing import Any, Dict, Iterable, Iterator, List, Literal, Optional, Sequence, Tuple, Union

import grpc
import numpy as np
from numpy.typing import ArrayLike

from . import _wire, errors
from ._proto import action_space_pb2 as pb
from ._proto import action_space_pb2_grpc as pb_grpc
from .types import (
    ADAPTATION_MODES,
    ERROR_FUNCTIONS,
    EXPANSIONS,
    SPLITS,
    ActionSet,
    AdaptationMode,
    AdaptReport,
    ErrorFunctionName,
    Expansion,
    NearestResult,
    SessionInfo,
    SessionStats,
    Split,
    SwapEvent,
    as_box,
)

__all__ = ["Client", "Session", "Watch"]

_U32_MAX = 2**32 - 1
_U64_MAX = 2**64 - 1
# Action sets and preset samples can be large (P x n doubles); gRPC's 4 MiB default
# receive limit would turn a big GetActionSet into RESOURCE_EXHAUSTED on the client.
_MAX_MESSAGE_BYTES = 1 << 30

_CLOSE = object()

TlsArg = Union[None, bool, bytes, str, "os.PathLike[str]", grpc.ChannelCredentials]


def _strip_scheme(target: str) -> Tuple[str, Optional[bool]]:
    """`http://h:p` / `https://h:p` -> (`h:p`, tls?) so a URL printed by a server works.
    `unix:PATH` / `unix:///abs/path` pass through: grpcio dials Unix sockets itself, and
    the server serves them in plaintext (tls? = False)."""
    if target.startswith("unix:"):
        return target, False
    for scheme, tls in (("https://", True), ("http://", False), ("grpcs://", True), ("grpc://", False)):
        if target.startswith(scheme):
            return target[len(scheme) :].rstrip("/"), tls
    return target, None


def _channel_credentials(tls: TlsArg) -> Optional[grpc.ChannelCredentials]:
    if tls is None or tls is False:
        return None
    if tls is True:
        return grpc.ssl_channel_credentials()
    if isinstance(tls, grpc.ChannelCredentials):
        return tls
    if isinstance(tls, bytes):
        return grpc.ssl_channel_credentials(root_certificates=tls)
    if isinstance(tls, (str, os.PathLike)):
        with open(tls, "rb") as f:
            return grpc.ssl_channel_credentials(root_certificates=f.read())
    raise TypeError(
        "tls must be None/False (plaintext), True (system roots), PEM bytes or a path to a "
        f"root certificate, or grpc.ChannelCredentials; got {type(tls).__name__}"
    )


def _error_function(error_fn: Union[ErrorFunctionName, float], power: Optional[float]) -> "pb.ErrorFunction":
    if isinstance(error_fn, (int, float)) and not isinstance(error_fn, bool):
        return pb.ErrorFunction(kind=pb.ErrorFunction.KIND_POWER, power=float(error_fn))
    kind = ERROR_FUNCTIONS.get(str(error_fn).lower())
    if kind is None:
        raise errors.InvalidArgument(
            f"error_fn must be one of {sorted(ERROR_FUNCTIONS)} or a power exponent; got {error_fn!r}"
        )
    if kind == pb.ErrorFunction.KIND_POWER:
        if power is None:
            raise errors.InvalidArgument('error_fn="power" needs power=<exponent>')
        return pb.ErrorFunction(kind=kind, power=float(power))
    return pb.ErrorFunction(kind=kind)


def _policy(
    adaptation: str,
    adapt_every: int,
    warmup: int,
    max_iterations: Optional[int],
    holdout_fraction: Optional[float] = None,
    min_level: int = 0,
    expansion: str = "demand",
    split: Optional[str] = None,
    min_interval: int = 0,
    max_interval: int = 0,
    decay_half_life: Optional[float] = None,
    refine_steps: Optional[int] = None,
) -> "pb.AdaptationPolicy":
    mode = ADAPTATION_MODES.get(str(adaptation).lower())
    if mode is None:
        raise errors.InvalidArgument(f"adaptation must be one of {sorted(ADAPTATION_MODES)}; got {adaptation!r}")
    kind = EXPANSIONS.get(str(expansion).lower())
    if kind is None:
        raise errors.InvalidArgument(f"expansion must be one of {sorted(EXPANSIONS)}; got {str(expansion)[:64]!r}")
    # None: the server's default at creation (by the dims), the session's own after.
    split_kind = pb.AdaptationPolicy.SPLIT_UNSPECIFIED if split is None else SPLITS.get(str(split).lower())
    if split_kind is None:
        raise errors.InvalidArgument(f"split must be one of {sorted(SPLITS)}; got {str(split)[:64]!r}")
    for name, value, hi in (
        ("adapt_every", adapt_every, _U64_MAX),
        ("warmup", warmup, _U64_MAX),
        ("max_iterations", max_iterations or 0, _U32_MAX),
        ("min_level", min_level, _U32_MAX),
        ("min_interval", min_interval, _U64_MAX),
        ("max_interval", max_interval, _U64_MAX),
    ):
        if not 0 <= int(value) <= hi:
            raise errors.InvalidArgument(f"{name} must be in 0..={hi}; got {value}")
    policy = pb.AdaptationPolicy(
        mode=mode,
        adapt_every=int(adapt_every),
        warmup=int(warmup),
        max_iterations=int(max_iterations or 0),
        min_level=int(min_level),
        expansion=kind,
        split=split_kind,
        min_interval=int(min_interval),
        max_interval=int(max_interval),
    )
    # The range (0..=0.9, no NaN) is the server's to check: it answers InvalidArgument
    # naming the field and the limit.
    if holdout_fraction is not None:
        policy.holdout_fraction = float(holdout_fraction)
    # Likewise the half-life's (1..=1e12 samples; 0 and NaN are refused there).
    if decay_half_life is not None:
        policy.decay_half_life = float(decay_half_life)
    # None: the server's default; the limit (at most 64) is the server's to check.
    if refine_steps is not None:
        if isinstance(refine_steps, bool) or not 0 <= int(refine_steps) <= _U32_MAX:
            raise errors.InvalidArgument(f"refine_steps must be in 0..={_U32_MAX}; got {refine_steps!r}")
        policy.refine_steps = int(refine_steps)
    return policy


def _half_life(current: Optional[float], asked: Union[float, str, None]) -> Optional[float]:
    """`update_policy`'s decay: None keeps the current one, "off" turns it off."""
    if asked is None:
        return current
    if isinstance(asked, str):
        if asked.lower() != "off":
            raise errors.InvalidArgument(f'decay_half_life must be a number of samples or "off"; got {asked[:64]!r}')
        return None
    return float(asked)


class _RoundTripStream:
    """One long-lived bidirectional call used strictly request -> response.

    gRPC's sync API drains the request iterator on its own thread; a queue feeds it, and
    the caller blocks on the response iterator for the answer to the request it just
    queued. Not thread-safe by itself: `Session` serialises callers.
    """

    def __init__(self, method: Any, metadata: Sequence[Tuple[str, str]], wait_for_ready: bool):
        self._queue: "queue.SimpleQueue[Any]" = queue.SimpleQueue()
        self._call = method(self._requests(), metadata=metadata, wait_for_ready=wait_for_ready)
        self.closed = False

    def _requests(self) -> Iterator[Any]:
        q = self._queue
        while True:
            item = q.get()
            if item is _CLOSE:
                return
            yield item

    def round_trip(self, request: Any) -> Any:
        """Send one request, return its response. Raises grpc.RpcError if the call broke,
        StopIteration if the server ended the stream."""
        self._queue.put(request)
        return next(self._call)

    def ended(self) -> bool:
        """Whether the call has already terminated (its status is in)."""
        return self._call.done()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        # Ending the request iterator half-closes politely; cancel() makes sure the call
        # and its threads go away even if the server never finishes its side.
        self._queue.put(_CLOSE)
        self._call.cancel()


class Watch:
    """An iterator of `SwapEvent`s for one session, over a WatchActionSet call.

    A background thread reads the server stream into a queue, so `next(timeout=...)` can
    wait with a time limit. When the session is deleted the server ends the stream with
    NOT_FOUND and the next read raises `adaspace.NotFound` (a `KeyError`), so a loop over
    the watch learns that its session is gone rather than seeing a quiet end; after
    `close()` iteration just stops. Any other broken call raises its typed error. Use as
    a context manager or call `close()` to hang up.
    """

    def __init__(self, call: Any, start_timeout: Optional[float]):
        self._call = call
        self._queue: "queue.SimpleQueue[Any]" = queue.SimpleQueue()
        self._started = threading.Event()
        self._closed = False
        self._finished = False
        self._thread = threading.Thread(target=self._pump, name="adaspace-watch", daemon=True)
        self._thread.start()
        # Headers arrive once the server has subscribed the watcher, so after this wait a
        # swap that happens is not missed (unless the server sends headers lazily).
        self._started.wait(start_timeout)
        if call.done() and call.code() not in (None, grpc.StatusCode.OK):
            raise errors.from_code(call.code(), call.details() or "")

    def _pump(self) -> None:
        try:
            self._call.initial_metadata()
            self._started.set()
            for msg in self._call:
                self._queue.put(SwapEvent.from_proto(msg))
            self._queue.put(_CLOSE)
        except grpc.RpcError as exc:
            self._queue.put(_CLOSE if self._closed else errors.from_rpc_error(exc))
        except BaseException as exc:  # a decode bug must reach the reader, not die here
            self._queue.put(exc)
        finally:
            self._started.set()

    def __iter__(self) -> "Watch":
        return self

    def __next__(self) -> SwapEvent:
        return self.next()

    def next(self, timeout: Optional[float] = None) -> SwapEvent:
        """The next swap event; `DeadlineExceeded` if none arrives within `timeout` s."""
        if self._finished:
            raise StopIteration
        try:
            item = self._queue.get(timeout=timeout)
        except queue.Empty:
            raise errors.DeadlineExceeded(f"no action-set swap within {timeout} s") from None
        if item is _CLOSE:
            self._finished = True
            raise StopIteration
        if isinstance(item, BaseException):
            self._finished = True
            raise item
        return item

    def close(self) -> None:
        self._closed = True
        self._call.cancel()

    def __enter__(self) -> "Watch":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Session:
    """A handle on one server-side session. Get one from `Client.create_session` or
    `Client.session(id)`; several handles on the same id may coexist (e.g. one per thread)."""

    def __init__(self, client: "Client", info: SessionInfo):
        self._client = client
        self.info = info
        self.id = info.id
        self._lock = threading.Lock()
        self._stream: Optional[_RoundTripStream] = None
        self._finalizer: Optional[weakref.finalize] = None
        self._request_ids = itertools.count(1)
        self._session_field = _wire.NearestRequest.session_field_for(info.id)
        self._closed = False

    # -- metadata -------------------------------------------------------------------

    @property
    def dims(self) -> int:
        return self.info.dims

    @property
    def low(self) -> np.ndarray:
        return self.info.low

    @property
    def high(self) -> np.ndarray:
        return self.info.high

    def refresh(self) -> SessionInfo:
        """Re-read the session (version, point count, policy) from the server."""
        self.info = self._client._get_info(self.id)
        return self.info

    def __repr__(self) -> str:
        name = f" name={self.info.name!r}" if self.info.name else ""
        return f"<adaspace.Session {self.id}{name} dims={self.dims}>"

    def __deepcopy__(self, memo: Dict[int, Any]) -> "Session":
        # A handle on a server-side session: a copy is the same handle. gymnasium
        # deep-copies an env's spec, whose wrapper arguments hold it.
        return self

    # -- hot path -------------------------------------------------------------------

    def nearest(self, proto_actions: ArrayLike, k: int = 1, record: bool = True) -> NearestResult:
        """The `k` nearest discrete actions to each proto-action.

        `proto_actions`: array-like of shape (n,) (one proto-action) or (B, n), in box
        coordinates (values outside the box are clamped by the server). Returns a
        `NearestResult` with `actions` (B, K, n) float32, `keys` (B, K) uint64,
        `distances` (B, K) float32, `version` and `k_truncated`; B is 1 for an (n,) input.
        `record=False` queries without feeding the adaptation buffer.

        One caller at a time per Session: a concurrent call raises `ConcurrentUseError`.
        A rejected request raises its typed error and leaves the stream usable.
        """
        x = np.asarray(proto_actions, dtype=np.float32)
        if x.ndim == 1:
            x = x.reshape(1, -1)
        if x.ndim != 2:
            raise errors.InvalidArgument(f"proto_actions must have shape (n,) or (B, n); got {x.shape}")
        # The wire format is flat (B x n): a wrong row length that happens to divide the
        # total would be silently re-split by the server, so the client checks it.
        if x.shape[1] != self.dims:
            raise errors.InvalidArgument(
                f"proto-actions have {x.shape[1]} coordinates but session {self.id} has {self.dims} dims"
            )
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise errors.InvalidArgument(f"k must be an integer; got {k!r}")
        if not 0 <= int(k) <= _U32_MAX:
            raise errors.InvalidArgument(f"k must be a 32-bit unsigned integer (>= 1); got {k}")
        request = _wire.NearestRequest(
            self._session_field, np.ascontiguousarray(x), int(k), bool(record), next(self._request_ids)
        )
        response = self._round_trip(request)
        return self._decode(response, x.shape[0], x.shape[1])

    def _round_trip(self, request: Any) -> _wire.RawNearest:
        """One request/response on this handle's stream (opened on first use). `request`
        is a `_wire.NearestRequest` or, for tests, any NearestActionsRequest message."""
        if not self._lock.acquire(blocking=False):
            raise errors.ConcurrentUseError(
                f"session {self.id}: nearest() called while another call on this Session is in "
                "flight; use one Session per thread (client.session(id))"
            )
        try:
            if self._closed:
                raise errors.StreamClosed(f"session {self.id} handle is closed")
            if self._stream is not None and self._stream.ended():
                # The call ended while idle (server restart or drain, connection lost):
                # nothing of this request was sent yet, so a fresh stream loses nothing.
                self._drop_stream()
            if self._stream is None:
                self._stream = _RoundTripStream(
                    self._client._nearest_method, self._client._metadata, self._client._wait_for_ready
                )
                # A handle dropped without close() would otherwise leave its call (and
                # gRPC's request thread) open until the channel closes.
                self._finalizer = weakref.finalize(self, self._stream.close)
            stream = self._stream
            try:
                response = stream.round_trip(request)
            except grpc.RpcError as exc:
                # The call is dead; drop it so the next nearest() opens a fresh one.
                self._drop_stream()
                raise errors.from_rpc_error(exc) from None
            except StopIteration:
                self._drop_stream()
                raise errors.Unavailable("server ended the NearestActions stream") from None
            if response.request_id != request.request_id:
                # Out of step: every later answer would belong to another request.
                self._drop_stream()
                raise errors.Internal(
                    f"NearestActions answered request {response.request_id}, expected {request.request_id}"
                )
            return response
        finally:
            self._lock.release()

    def _drop_stream(self) -> None:
        if self._stream is not None:
            if self._finalizer is not None:
                self._finalizer.detach()
            self._stream.close()
            self._stream = None

    @staticmethod
    def _decode(resp: _wire.RawNearest, batch: int, dims: int) -> NearestResult:
        if resp.error is not None:
            raise errors.from_code(resp.error[0], resp.error[1], owner_node=resp.error[2] or None)
        k = int(resp.k)
        try:
            actions = resp.actions.reshape(batch, k, dims)
            keys = resp.keys.reshape(batch, k)
            distances = resp.distances.reshape(batch, k)
        except ValueError:
            raise errors.Internal(
                f"malformed NearestActions response: k={k}, {resp.actions.size} action coords, "
                f"{resp.keys.size} keys, {resp.distances.size} distances for a batch of {batch}"
            ) from None
        return NearestResult(
            actions=actions,
            keys=keys,
            distances=distances,
            version=int(resp.version),
            k=k,
            k_truncated=bool(resp.k_truncated),
            request_id=int(resp.request_id),
        )

    # -- adaptation and inspection --------------------------------------------------

    def adapt(self, max_iterations: Optional[int] = None, timeout: Optional[float] = None) -> AdaptReport:
        """Adapt now on the buffered samples and return the report (blocks until done)."""
        n = int(max_iterations or 0)
        if not 0 <= n <= _U32_MAX:
            raise errors.InvalidArgument(f"max_iterations must be in 0..={_U32_MAX}; got {max_iterations}")
        msg = self._client._unary("Adapt", pb.AdaptRequest(session_id=self.id, max_iterations=n), timeout)
        return AdaptReport.from_proto(msg)

    def action_set(self, timeout: Optional[float] = None) -> ActionSet:
        """All current discrete actions (points (P, n), keys, levels, version)."""
        return ActionSet.from_proto(
            self._client._unary("GetActionSet", pb.GetActionSetRequest(session_id=self.id), timeout)
        )

    def stats(self, timeout: Optional[float] = None) -> SessionStats:
        return SessionStats.from_proto(
            self._client._unary("GetStats", pb.GetStatsRequest(session_id=self.id), timeout)
        )

    def watch(self, include_points: bool = False, start_timeout: Optional[float] = 10.0) -> Watch:
        """Iterate over swap events of this session's action set (see `Watch`).

        Waits up to `start_timeout` s for the server to accept the watch, so that a swap
        triggered after this returns is seen.
        """
        try:
            call = self._client._stub.WatchActionSet(
                pb.WatchActionSetRequest(session_id=self.id, include_points=include_points),
                metadata=self._client._metadata,
                wait_for_ready=self._client._wait_for_ready,
            )
        except grpc.RpcError as exc:
            raise errors.from_rpc_error(exc) from None
        return Watch(call, start_timeout)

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
        """Change the adaptation policy. The server replaces the policy whole; arguments
        left as None keep the session's current values (read from the server first;
        `decay_half_life="off"` turns decay off; `refine_steps=0` turns refinement off).
        Raising `min_level` completes the floor at once, as a new version. `split` is
        fixed at creation: naming another than the session's is `InvalidArgument`."""
        current = self.refresh()
        policy = _policy(
            current.adaptation if adaptation is None else adaptation,
            current.adapt_every if adapt_every is None else adapt_every,
            current.warmup if warmup is None else warmup,
            current.max_iterations if max_iterations is None else max_iterations,
            current.holdout_fraction if holdout_fraction is None else holdout_fraction,
            current.min_level if min_level is None else min_level,
            current.expansion if expansion is None else expansion,
            split,
            current.min_interval if min_interval is None else min_interval,
            current.max_interval if max_interval is None else max_interval,
            _half_life(current.decay_half_life, decay_half_life),
            current.refine_steps if refine_steps is None else refine_steps,
        )
        msg = self._client._unary("UpdateSession", pb.UpdateSessionRequest(session_id=self.id, policy=policy), timeout)
        self.info = SessionInfo.from_proto(msg)
        return self.info

    def delete(self) -> None:
        """Delete the session on the server and close this handle."""
        self.close()
        self._client._unary("DeleteSession", pb.DeleteSessionRequest(session_id=self.id), None)

    def close(self) -> None:
        """Close this handle's stream (the session itself stays on the server)."""
        self._closed = True
        if self._lock.acquire(blocking=False):
            try:
                self._drop_stream()
            finally:
                self._lock.release()
        else:
            # A call is in flight on another thread: cancelling wakes it with Cancelled
            # (it then drops the stream itself) instead of making close() wait for it.
            stream = self._stream
            if stream is not None:
                stream.close()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Client:
    """A connection to an adaspace server.

    `target`: "host:port" (an `http://` / `https://` prefix is accepted), or
    "unix:/path/adaspace.sock" for a server on this host (`serve --listen unix:PATH`;
    plaintext, so `tls` must stay unset, the token still applies). `token`: sent as
    `authorization: Bearer <token>` on every call. `tls`: None/False for plaintext, True
    for TLS with the system roots, PEM bytes or a path for a custom root certificate, or a
    ready `grpc.ChannelCredentials` (e.g. for mutual TLS). `tls_server_name` overrides the
    name checked against the server certificate. `timeout` is the default deadline (s)
    for unary calls (None: no deadline); `wait_for_ready` makes calls wait for the server
    instead of failing fast with `Unavailable` while it is down.
    """

    def __init__(
        self,
        target: str,
        token: Optional[str] = None,
        tls: TlsArg = None,
        *,
        tls_server_name: Optional[str] = None,
        timeout: Optional[float] = None,
        wait_for_ready: bool = False,
        options: Optional[Iterable[Tuple[str, Any]]] = None,
    ):
        target, scheme_tls = _strip_scheme(target)
        if tls is None and scheme_tls:
            tls = True
        if scheme_tls is False and target.startswith("unix:") and tls not in (None, False):
            # The server never speaks TLS on a socket; a TLS handshake would just hang up.
            raise ValueError(f"{target}: Unix sockets are served in plaintext; drop tls=")
        self.target = target
        self._timeout = timeout
        self._wait_for_ready = wait_for_ready
        self._metadata: Tuple[Tuple[str, str], ...] = (("authorization", f"Bearer {token}"),) if token else ()
        opts: List[Tuple[str, Any]] = [
            ("grpc.max_receive_message_length", _MAX_MESSAGE_BYTES),
            ("grpc.max_send_message_length", _MAX_MESSAGE_BYTES),
            # gRPC's default reconnect backoff grows to 120 s; a training loop whose
            # server restarts should be back within seconds.
            ("grpc.initial_reconnect_backoff_ms", 250),
            ("grpc.max_reconnect_backoff_ms", 5000),
        ]
        if target.startswith("unix:"):
            # grpcio sends the socket path as :authority, which the server's HTTP/2 layer
            # (h2) refuses as malformed (RST_STREAM PROTOCOL_ERROR, hyperium/h2#487);
            # "localhost" is what tonic, grpc-go and kubelet send over a socket.
            opts.append(("grpc.default_authority", "localhost"))
        if tls_server_name:
            opts.append(("grpc.ssl_target_name_override", tls_server_name))
        opts.extend(options or ())
        creds = _channel_credentials(tls)
        self._channel = grpc.secure_channel(target, creds, opts) if creds else grpc.insecure_channel(target, opts)
        self._stub = pb_grpc.ActionSpaceStub(self._channel)
        # The hot path bypasses the generated message classes (see _wire.py).
        self._nearest_method = self._channel.stream_stream(
            "/adaspace.v1.ActionSpace/NearestActions",
            request_serializer=_wire.serialize_request,
            response_deserializer=_wire.parse_response,
        )
        self._sessions: "weakref.WeakSet[Session]" = weakref.WeakSet()
        self._closed = False

    def __repr__(self) -> str:
        return f"<adaspace.Client {self.target}>"

    def __deepcopy__(self, memo: Dict[int, Any]) -> "Client":
        # A channel cannot be copied; a copy of a structure holding the client (a
        # gymnasium env spec) shares it.
        return self

    # -- plumbing -------------------------------------------------------------------

    def _unary(self, method: str, request: Any, timeout: Optional[float]) -> Any:
        if self._closed:
            raise errors.StreamClosed("client is closed")
        try:
            return getattr(self._stub, method)(
                request,
                timeout=self._timeout if timeout is None else timeout,
                metadata=self._metadata,
                wait_for_ready=self._wait_for_ready,
            )
        except grpc.RpcError as exc:
            raise errors.from_rpc_error(exc) from None

    def _get_info(self, session_id: str) -> SessionInfo:
        return SessionInfo.from_proto(self._unary("GetSession", pb.GetSessionRequest(session_id=session_id), None))

    def _handle(self, info: SessionInfo) -> Session:
        session = Session(self, info)
        self._sessions.add(session)
        return session

    def wait_ready(self, timeout: float = 10.0) -> None:
        """Block until the channel is connected; `Unavailable` after `timeout` s."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise errors.Unavailable(f"could not connect to {self.target} within {timeout} s") from None

    # -- sessions -------------------------------------------------------------------

    def create_session(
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
        idle_ttl_seconds: Optional[int] = None,
        timeout: Optional[float] = None,
        min_interval: int = 0,
        max_interval: int = 0,
        decay_half_life: Optional[float] = None,
        refine_steps: Optional[int] = None,
    ) -> Session:
        """Create a session over the box `low..high` holding `size` discrete actions.

        `error_fn`: "direct", "square" (default), "sqrt", or "power" with `power=p` (a
        bare number is taken as a power exponent). `adaptation`: "auto" (every
        `adapt_every` recorded samples, after `warmup`), "manual" (only on `adapt()`) or
        "off". `preset_samples`: (S, n) proto-actions to adapt to before the first query.
        `max_iterations`/`max_depth`: None for the server's defaults.

        Safe adaptation: `holdout_fraction` (None = the server's 0.2, 0 = off) of each
        adaptation's samples is held out, and a new set is swapped in only if it beats
        the serving one on them by more than their noise. `min_level` is the coverage
        floor: levels 0..min_level of the tree are never pruned, so every point of the
        box stays within half a level-`min_level` cell of an action (its full tree must
        fit in `size`). `expansion`: "demand" (default; the size stays `size`) or
        "thesis" (the thesis's update exactly, for reproducing it). `split`: how a node
        expands, "full" (2^n children, up to 16 dims) or "widest" (one axis: a binary
        tree, any number of dims, "demand" only); None = "full" up to 16 dims, "widest"
        above. Fixed for the session's life.

        `idle_ttl_seconds`: the server deletes the session once it has been idle this
        long (0 = never; None = the server's `--session-idle-ttl`).

        `adaptation="scheduled"` checks every `min_interval` recorded samples (0 = 10 000)
        and adapts only when the serving set went stale, at the latest after
        `max_interval` (0 = 100 x `min_interval`). `decay_half_life` (samples; None =
        off) lets each update weigh the past adaptations' batches, halving per half-life.

        `refine_steps` (None = the server's default, 1; 0 = off; at most 64): Lloyd-style
        steps after each adaptation that move the points off the tree's lattice towards
        k-means, judged by the same held-out test. An action's key keeps naming its
        node, but its coordinates change with the version: read them from the answer.
        """
        lo, hi = as_box(low, high)
        if isinstance(size, bool) or not 0 <= int(size) <= _U64_MAX:
            raise errors.InvalidArgument(f"size must be a non-negative integer; got {size!r}")
        request = pb.CreateSessionRequest(
            low=lo.tolist(),
            high=hi.tolist(),
            size=int(size),
            error_function=_error_function(error_fn, power),
            policy=_policy(
                adaptation,
                adapt_every,
                warmup,
                max_iterations,
                holdout_fraction,
                min_level,
                expansion,
                split,
                min_interval,
                max_interval,
                decay_half_life,
                refine_steps,
            ),
            name=name or "",
            max_depth=int(max_depth or 0),
        )
        if idle_ttl_seconds is not None:
            request.idle_ttl_seconds = int(idle_ttl_seconds)
        if preset_samples is not None:
            samples = np.asarray(preset_samples, dtype=np.float32)
            if samples.ndim == 2 and samples.shape[1] != lo.size:
                raise errors.InvalidArgument(
                    f"preset_samples have {samples.shape[1]} coordinates but the box has {lo.size} dims"
                )
            request.preset_samples.extend(samples.ravel().tolist())
        return self._handle(SessionInfo.from_proto(self._unary("CreateSession", request, timeout)))

    def session(self, session_id: str) -> Session:
        """A handle on an existing session (`NotFound` if there is none)."""
        return self._handle(self._get_info(session_id))

    def list_sessions(self) -> List[SessionInfo]:
        """All live sessions (open one with `client.session(info.id)`)."""
        msg = self._unary("ListSessions", pb.ListSessionsRequest(), None)
        return [SessionInfo.from_proto(s) for s in msg.sessions]

    def delete(self, session: Union[str, Session, SessionInfo]) -> None:
        """Delete a session by id (or a `Session`/`SessionInfo`)."""
        session_id = session if isinstance(session, str) else session.id
        for handle in list(self._sessions):
            if handle.id == session_id:
                handle.close()
        self._unary("DeleteSession", pb.DeleteSessionRequest(session_id=session_id), None)

    # -- transport floor ------------------------------------------------------------

    def pinger(self) -> "Pinger":
        """A Ping stream, the transport floor that `nearest` latency compares against."""
        return Pinger(self)

    # -- lifetime -------------------------------------------------------------------

    def close(self) -> None:
        """Close every session stream this client opened, then the channel."""
        if self._closed:
            return
        for handle in list(self._sessions):
            handle.close()
        self._closed = True
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class Pinger:
    """Echo round trips over one long-lived Ping stream, with the same plumbing as
    `Session.nearest` (so the difference between the two is the server's work)."""

    def __init__(self, client: Client):
        self._stream = _RoundTripStream(client._stub.Ping, client._metadata, client._wait_for_ready)
        self._ids = itertools.count(1)

    def ping(self, payload: bytes = b"") -> bytes:
        request_id = next(self._ids)
        try:
            response = self._stream.round_trip(pb.PingRequest(request_id=request_id, payload=payload))
        except grpc.RpcError as exc:
            raise errors.from_rpc_error(exc) from None
        except StopIteration:
            raise errors.Unavailable("server ended the Ping stream") from None
        if response.request_id != request_id:
            raise errors.Internal(f"Ping answered {response.request_id}, expected {request_id}")
        return response.payload

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> "Pinger":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
