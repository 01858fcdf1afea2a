"""A tiny in-process Python gRPC server speaking adaspace.v1, used ONLY to test the
client's stream plumbing (stream reuse, concurrency guard, in-band errors, broken-stream
recovery, metadata, TLS) in ways the real server cannot be made to behave on demand
(e.g. hold a response until the test says so). Behaviour tests run against the real
`adaspace serve` binary (test_server.py).
"""

from __future__ import annotations

import threading
import time
import uuid
from concurrent import futures
from typing import Dict, List, Optional

import grpc
import numpy as np

from adaspace._proto import action_space_pb2 as pb
from adaspace._proto import action_space_pb2_grpc as pb_grpc


class FakeActionSpace(pb_grpc.ActionSpaceServicer):
    """A uniform grid per session; nearest is brute force."""

    def __init__(self) -> None:
        self.sessions: Dict[str, pb.Session] = {}
        self.points: Dict[str, np.ndarray] = {}
        self.streams_opened = 0
        self.metadata_seen: List[dict] = []
        # Set by a test to hold NearestActions answers until it releases them.
        self.hold: Optional[threading.Event] = None
        self.holding = threading.Event()
        # A request with this request_id makes the server abort the stream.
        self.abort_on_request_id: Optional[int] = None
        self.required_token: Optional[str] = None
        self.lock = threading.Lock()

    def _check_auth(self, context) -> None:
        md = dict(context.invocation_metadata())
        with self.lock:
            self.metadata_seen.append(md)
        if self.required_token is not None and md.get("authorization") != f"Bearer {self.required_token}":
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "bad or missing bearer token")

    def CreateSession(self, request, context):
        self._check_auth(context)
        n = len(request.low)
        if n == 0 or len(request.high) != n:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "low/high must have the same, non-zero length")
        sid = str(uuid.uuid4())
        per_axis = max(2, int(round(request.size ** (1.0 / n))))
        axes = [np.linspace(lo, hi, per_axis) for lo, hi in zip(request.low, request.high)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
        spec = pb.SessionSpec(
            low=request.low, high=request.high, size=request.size,
            error_function=request.error_function, policy=request.policy, name=request.name,
        )
        msg = pb.Session(id=sid, spec=spec, dims=n, version=1, points=len(pts))
        self.sessions[sid] = msg
        self.points[sid] = pts
        return msg

    def GetSession(self, request, context):
        self._check_auth(context)
        if request.session_id not in self.sessions:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no session {request.session_id}")
        return self.sessions[request.session_id]

    def ListSessions(self, request, context):
        self._check_auth(context)
        return pb.ListSessionsResponse(sessions=list(self.sessions.values()))

    def DeleteSession(self, request, context):
        self._check_auth(context)
        if self.sessions.pop(request.session_id, None) is None:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no session {request.session_id}")
        return pb.DeleteSessionResponse()

    def NearestActions(self, request_iterator, context):
        self._check_auth(context)
        with self.lock:
            self.streams_opened += 1
        for req in request_iterator:
            if self.abort_on_request_id is not None and req.request_id == self.abort_on_request_id:
                context.abort(grpc.StatusCode.UNAVAILABLE, "stream broken on purpose")
            if self.hold is not None:
                self.holding.set()
                self.hold.wait(10)
            yield self._answer(req)

    def _answer(self, req):
        def err(code, message):
            return pb.NearestActionsResponse(
                request_id=req.request_id, error=pb.RpcStatus(code=code.value[0], message=message)
            )

        s = self.sessions.get(req.session_id)
        if s is None:
            return err(grpc.StatusCode.NOT_FOUND, f"no session {req.session_id}")
        if req.k == 0:
            return err(grpc.StatusCode.INVALID_ARGUMENT, "k must be >= 1")
        n = s.dims
        x = np.array(req.proto_actions, dtype=np.float64)
        if x.size % n:
            return err(grpc.StatusCode.INVALID_ARGUMENT, f"{x.size} coordinates is not a multiple of {n}")
        if not np.all(np.isfinite(x)):
            return err(grpc.StatusCode.INVALID_ARGUMENT, "proto-actions must be finite")
        x = x.reshape(-1, n)
        pts = self.points[req.session_id]
        lo, hi = np.array(s.spec.low), np.array(s.spec.high)
        d = np.linalg.norm(((x[:, None, :] - pts[None]) / (hi - lo)), axis=-1)
        k = min(req.k, len(pts))
        idx = np.argsort(d, axis=1, kind="stable")[:, :k]
        return pb.NearestActionsResponse(
            request_id=req.request_id,
            version=s.version,
            k=k,
            k_truncated=req.k > len(pts),
            actions=pts[idx].ravel().tolist(),
            keys=idx.ravel().tolist(),
            distances=np.take_along_axis(d, idx, 1).ravel().tolist(),
        )

    def GetActionSet(self, request, context):
        self._check_auth(context)
        s = self.sessions.get(request.session_id)
        if s is None:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no session {request.session_id}")
        pts = self.points[request.session_id]
        return pb.ActionSet(
            session_id=s.id, version=s.version, dims=s.dims, points=pts.ravel().tolist(),
            keys=list(range(len(pts))), levels=[0] * len(pts),
        )

    def GetStats(self, request, context):
        self._check_auth(context)
        s = self.sessions.get(request.session_id)
        if s is None:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no session {request.session_id}")
        return pb.SessionStats(session_id=s.id, version=s.version, points=s.points)

    def Adapt(self, request, context):
        self._check_auth(context)
        s = self.sessions.get(request.session_id)
        if s is None:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no session {request.session_id}")
        return pb.AdaptReport(
            session_id=s.id, stop_reason="no_samples", version_before=s.version, version_after=s.version
        )

    def WatchActionSet(self, request, context):
        """Never swaps: holds the stream open until the client hangs up."""
        self._check_auth(context)
        if request.session_id not in self.sessions:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no session {request.session_id}")
        context.send_initial_metadata(())
        while context.is_active() and request.session_id in self.sessions:
            time.sleep(0.05)

    def Ping(self, request_iterator, context):
        for req in request_iterator:
            yield pb.PingResponse(request_id=req.request_id, payload=req.payload)


class FakeServer:
    def __init__(self, credentials: Optional[grpc.ServerCredentials] = None):
        self.servicer = FakeActionSpace()
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
        pb_grpc.add_ActionSpaceServicer_to_server(self.servicer, self.server)
        if credentials is None:
            port = self.server.add_insecure_port("127.0.0.1:0")
        else:
            port = self.server.add_secure_port("127.0.0.1:0", credentials)
        self.target = f"127.0.0.1:{port}"
        self.port = port

    def __enter__(self) -> "FakeServer":
        self.server.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.stop(grace=None)


if __name__ == "__main__":
    # `python tests/fake_server.py` serves until interrupted, for trying the example and
    # the benchmark without the real binary (numbers from it measure Python, not adaspace).
    with FakeServer() as fake:
        print(f"adaspace listening on {fake.target}", flush=True)
        fake.server.wait_for_termination()
