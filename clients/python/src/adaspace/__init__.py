"""adaspace: Python client for the adaspace gRPC server, an adaptive discrete action
space for reinforcement-learning agents.

    import adaspace
    with adaspace.Client("127.0.0.1:50051") as client:
        session = client.create_session(low=[-2.0], high=[2.0], size=16)
        result = session.nearest([0.3], k=4)       # result.actions: (1, 4, 1) float32

See `Client`, `Session`, and `adaspace.gym` for gymnasium (`SnapToActionSet`,
`VectorSnapToActionSet`); that module is not imported here, so `import adaspace` does not
import gymnasium.
"""

from . import errors
from .client import Client, Pinger, Session, Watch
from .errors import (
    AdaspaceError,
    Aborted,
    AlreadyExists,
    Cancelled,
    ConcurrentUseError,
    DataLoss,
    DeadlineExceeded,
    FailedPrecondition,
    Internal,
    InvalidArgument,
    NotFound,
    OutOfRange,
    PermissionDenied,
    ResourceExhausted,
    StreamClosed,
    Unauthenticated,
    Unavailable,
    Unimplemented,
    Unknown,
)
from .routing import RoutedSession, RoutingClient
from .server import LocalServer, find_binary
from .types import (
    ActionSet,
    AdaptReport,
    IterationReport,
    NearestResult,
    SessionInfo,
    SessionProtocol,
    SessionStats,
    SwapEvent,
)

__version__ = "0.1.0"

__all__ = [
    "Client",
    "RoutingClient",
    "RoutedSession",
    "Session",
    "SessionProtocol",
    "Watch",
    "Pinger",
    "LocalServer",
    "find_binary",
    "NearestResult",
    "ActionSet",
    "AdaptReport",
    "IterationReport",
    "SessionInfo",
    "SessionStats",
    "SwapEvent",
    "errors",
    "AdaspaceError",
    "Aborted",
    "AlreadyExists",
    "Cancelled",
    "ConcurrentUseError",
    "DataLoss",
    "DeadlineExceeded",
    "FailedPrecondition",
    "Internal",
    "InvalidArgument",
    "NotFound",
    "OutOfRange",
    "PermissionDenied",
    "ResourceExhausted",
    "StreamClosed",
    "Unauthenticated",
    "Unavailable",
    "Unimplemented",
    "Unknown",
]
