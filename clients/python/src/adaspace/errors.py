"""Typed exceptions for adaspace: every gRPC status (out-of-band, or the in-band `error`
of a NearestActions response) becomes a subclass of `AdaspaceError`.

Callers catch the class for the failure they can handle (`NotFound` for a session that is
gone, `InvalidArgument` for a bad query, `Unavailable` to retry) and read `.code` /
`.message` for the rest. A call that reached a replica not holding its session is
`FailedPrecondition` with `.owner_node` naming the node that does (from the
`adaspace-owner-node` trailer, or the in-band `RpcStatus.owner_node`): programs read
that, never the message, whose wording is for people.
"""

from __future__ import annotations

from typing import Optional

import grpc

__all__ = [
    "AdaspaceError",
    "Cancelled",
    "Unknown",
    "InvalidArgument",
    "DeadlineExceeded",
    "NotFound",
    "AlreadyExists",
    "PermissionDenied",
    "ResourceExhausted",
    "FailedPrecondition",
    "Aborted",
    "OutOfRange",
    "Unimplemented",
    "Internal",
    "Unavailable",
    "DataLoss",
    "Unauthenticated",
    "ConcurrentUseError",
    "StreamClosed",
    "OWNER_NODE_TRAILER",
    "from_code",
    "from_rpc_error",
]

#: The trailer naming a session's owner node on a wrong-replica FAILED_PRECONDITION
#: (`adaspace_proto::OWNER_NODE_TRAILER` on the server's side).
OWNER_NODE_TRAILER = "adaspace-owner-node"


class AdaspaceError(Exception):
    """Base of every error raised by the adaspace client.

    `code` is the `grpc.StatusCode` (None for purely client-side errors), `message` the
    server's (or client's) message text, `owner_node` the node that holds the session
    when the call reached another replica (None otherwise).
    """

    default_code: Optional[grpc.StatusCode] = None

    def __init__(
        self, message: str = "", code: Optional[grpc.StatusCode] = None, owner_node: Optional[str] = None
    ):
        self.message = message
        self.code = code if code is not None else self.default_code
        self.owner_node = owner_node
        super().__init__(message)

    def __str__(self) -> str:
        name = self.code.name if self.code is not None else "CLIENT"
        return f"{name}: {self.message}" if self.message else name

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.message!r}, code={self.code})"


class Cancelled(AdaspaceError):
    default_code = grpc.StatusCode.CANCELLED


class Unknown(AdaspaceError):
    default_code = grpc.StatusCode.UNKNOWN


class InvalidArgument(AdaspaceError, ValueError):
    """Bad dimensions, NaN/inf coordinates, k = 0, a malformed spec...

    Also a `ValueError`, so code that validates input generically still catches it.
    """

    default_code = grpc.StatusCode.INVALID_ARGUMENT


class DeadlineExceeded(AdaspaceError, TimeoutError):
    default_code = grpc.StatusCode.DEADLINE_EXCEEDED


class NotFound(AdaspaceError, KeyError):
    """The session (or another named resource) does not exist (or was deleted)."""

    default_code = grpc.StatusCode.NOT_FOUND

    # KeyError's __str__ quotes its argument; keep the readable form.
    __str__ = AdaspaceError.__str__


class AlreadyExists(AdaspaceError):
    """E.g. a session name that a live session already uses."""

    default_code = grpc.StatusCode.ALREADY_EXISTS


class PermissionDenied(AdaspaceError):
    default_code = grpc.StatusCode.PERMISSION_DENIED


class ResourceExhausted(AdaspaceError):
    """A server limit was hit (sessions, size, batch, message size...)."""

    default_code = grpc.StatusCode.RESOURCE_EXHAUSTED


class FailedPrecondition(AdaspaceError):
    """The request is valid but not in the session's current state."""

    default_code = grpc.StatusCode.FAILED_PRECONDITION


class Aborted(AdaspaceError):
    default_code = grpc.StatusCode.ABORTED


class OutOfRange(InvalidArgument):
    # An out-of-range value is a kind of bad argument for every caller of this API.
    default_code = grpc.StatusCode.OUT_OF_RANGE


class Unimplemented(AdaspaceError):
    default_code = grpc.StatusCode.UNIMPLEMENTED


class Internal(AdaspaceError):
    default_code = grpc.StatusCode.INTERNAL


class Unavailable(AdaspaceError, ConnectionError):
    """The server cannot be reached (not started, restarting, connection dropped)."""

    default_code = grpc.StatusCode.UNAVAILABLE


class DataLoss(Internal):
    default_code = grpc.StatusCode.DATA_LOSS


class Unauthenticated(AdaspaceError):
    """Missing or wrong bearer token."""

    default_code = grpc.StatusCode.UNAUTHENTICATED


class ConcurrentUseError(AdaspaceError, RuntimeError):
    """A second thread called into a session stream while another call was in flight.

    A session's NearestActions stream carries one request at a time; raising beats
    silently interleaving (or deadlocking on) another thread's response. Use one
    `Session` object per thread (`client.session(id)`) to query concurrently.
    """


class StreamClosed(AdaspaceError, RuntimeError):
    """The session (or client) was closed; its stream cannot be used any more."""


_BY_CODE = {
    cls.default_code: cls
    for cls in (
        Cancelled,
        Unknown,
        InvalidArgument,
        DeadlineExceeded,
        NotFound,
        AlreadyExists,
        PermissionDenied,
        ResourceExhausted,
        FailedPrecondition,
        Aborted,
        OutOfRange,
        Unimplemented,
        Internal,
        Unavailable,
        DataLoss,
        Unauthenticated,
    )
}

_BY_VALUE = {code.value[0]: code for code in grpc.StatusCode}


def from_code(code: "grpc.StatusCode | int", message: str = "", owner_node: Optional[str] = None) -> AdaspaceError:
    """The typed exception for a status code (a `grpc.StatusCode` or its integer);
    `owner_node` is kept on a FAILED_PRECONDITION only (where it means "ask that node")."""
    if isinstance(code, int):
        status = _BY_VALUE.get(code)
        if status is None:
            # An integer no gRPC version knows: keep it visible in the message.
            return Unknown(f"status code {code}: {message}", grpc.StatusCode.UNKNOWN)
        code = status
    if code == grpc.StatusCode.OK:
        # An `error` field carrying OK is a server bug; still not a success.
        return Unknown(message or "error status with code OK", grpc.StatusCode.UNKNOWN)
    cls = _BY_CODE.get(code, Unknown)
    owner = owner_node if code == grpc.StatusCode.FAILED_PRECONDITION and owner_node else None
    return cls(message, code, owner)


def _owner_trailer(exc: grpc.RpcError) -> Optional[str]:
    trailing = getattr(exc, "trailing_metadata", None)
    for key, value in (trailing() if callable(trailing) else None) or ():
        if key == OWNER_NODE_TRAILER:
            return value.decode() if isinstance(value, bytes) else str(value)
    return None


def from_rpc_error(exc: grpc.RpcError) -> AdaspaceError:
    """Translate a `grpc.RpcError` (which is also a `grpc.Call`) to a typed exception,
    with the owner node from the `adaspace-owner-node` trailer when there is one."""
    code = exc.code() if hasattr(exc, "code") else grpc.StatusCode.UNKNOWN
    details = exc.details() if hasattr(exc, "details") else str(exc)
    return from_code(code or grpc.StatusCode.UNKNOWN, details or "", _owner_trailer(exc))
