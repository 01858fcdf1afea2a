"""Session-affine routing over several adaspace replicas, with no lookup service.

A replica started with a node id (`--node-id`, by default the StatefulSet ordinal of
its hostname) issues session ids `<node>.<uuid>`, so the id names the replica that owns
the session. `RoutingClient(targets=[...])` connects to every replica, asks each
`GetServerInfo` once to learn which target is which node, and then:

- `create_session(name=...)` goes to the node the name hashes to (FNV-1a 64 of the
  name's UTF-8 bytes, modulo the number of nodes, over the node ids sorted as strings:
  the Rust client, `adaspace_proto::routing`, computes the same), so a job recreating
  its session by name lands on the same replica; an unnamed session goes to the
  least-loaded replica (fewest points in use per `GetServerInfo`, ties by node id).
- every other call goes to the id's node. A replica that does not hold the session
  answers `FailedPrecondition` naming node N in the `adaspace-owner-node` trailer (in
  band, `RpcStatus.owner_node`), which the client reads as the error's `owner_node`,
  never parsing the message (the session moved, e.g. by `adaspace drain`); the
  returned `RoutedSession` follows it to node N, re-opens
  its stream there, retries the call once, and remembers the move. At most `_MAX_HOPS`
  redirects are followed per call, and a redirect back to a node already asked (two
  replicas each saying the other holds the session) stops at once with
  `FailedPrecondition` naming the nodes in the order they were asked.

Plain-UUID ids (sessions from single-node servers) go to the first node unless a
redirect taught otherwise. Targets are a list; a DNS name resolving to every replica is
not used, because each replica must be addressable on its own (a Kubernetes headless
Service gives every pod its own name: `adaspace-0.adaspace:50051`, ...).
"""

from __future__ import annotations

import threading
from typing import Any, Dict, List, Optional, Sequence

from . import errors
from ._proto import action_space_pb2 as pb
from .client import Client, Session

__all__ = ["RoutingClient", "RoutedSession", "fnv1a64", "node_of"]

_MAX_HOPS = 3


def fnv1a64(data: bytes) -> int:
    """FNV-1a 64: the name -> node hash, the same in every client."""
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def _next_hop(session_id: str, asked: List[str], owner: str, exc: errors.AdaspaceError) -> None:
    """Checks the redirect from `asked[-1]` to `owner` and records it in `asked`: raises
    `FailedPrecondition` for a loop or for more than `_MAX_HOPS` redirects."""
    if owner in asked:
        path = " -> ".join(asked + [owner])
        raise errors.FailedPrecondition(
            f"session {session_id}: redirect loop between nodes {path}: each says another "
            f"holds the session (last: {exc.message})"
        ) from exc
    if len(asked) > _MAX_HOPS:
        path = " -> ".join(asked)
        raise errors.FailedPrecondition(
            f"session {session_id}: more than {_MAX_HOPS} redirects ({path}); last: {exc.message}"
        ) from exc
    asked.append(owner)


def node_of(session_id: str) -> Optional[str]:
    """The node part of a session id (None for a plain UUID)."""
    node, sep, _ = session_id.partition(".")
    return node if sep else None


class RoutingClient:
    """Clients for several replicas, routing each call to the session's owner.

    `targets`: one "host:port" per replica. Every other keyword (`token`, `tls`,
    `timeout`, ...) is passed to each `adaspace.Client`.
    """

    def __init__(self, targets: Sequence[str], **client_kwargs: Any):
        if not targets:
            raise ValueError("RoutingClient needs at least one target")
        self._clients: Dict[str, Client] = {}
        self._moved: Dict[str, str] = {}
        self._lock = threading.Lock()
        try:
            for target in targets:
                client = Client(target, **client_kwargs)
                node = client._unary("GetServerInfo", pb.GetServerInfoRequest(), None).node_id
                if not node and len(targets) > 1:
                    client.close()
                    raise errors.FailedPrecondition(
                        f"{target} has no node id (--node-id): with several targets every replica needs one"
                    )
                if node in self._clients:
                    client.close()
                    raise errors.FailedPrecondition(
                        f"{target} and {self._clients[node].target} are both node {node!r}"
                    )
                self._clients[node] = client
        except BaseException:
            self.close()
            raise
        self.node_ids: List[str] = sorted(self._clients)

    def __repr__(self) -> str:
        return f"<adaspace.RoutingClient nodes={self.node_ids}>"

    def client(self, node: str) -> Client:
        """The plain `Client` of one node."""
        return self._clients[node]

    def node_for_name(self, name: str) -> str:
        """The node a session named `name` is created on."""
        return self.node_ids[fnv1a64(name.encode("utf-8")) % len(self.node_ids)]

    def node_for_session(self, session_id: str) -> str:
        """The node calls for `session_id` go to now."""
        with self._lock:
            moved = self._moved.get(session_id)
        if moved is not None:
            return moved
        node = node_of(session_id)
        return node if node in self._clients else self.node_ids[0]

    def _learn(self, session_id: str, node: str) -> None:
        with self._lock:
            self._moved[session_id] = node

    def least_loaded(self) -> str:
        """The node with the fewest points in use (ties: the smaller node id)."""
        load = {
            n: self._clients[n]._unary("GetServerInfo", pb.GetServerInfoRequest(), None).points_in_use
            for n in self.node_ids
        }
        return min(self.node_ids, key=lambda n: (load[n], n))

    def create_session(self, *args: Any, name: Optional[str] = None, **kwargs: Any) -> "RoutedSession":
        """`Client.create_session` on the node `name` hashes to (least-loaded if None)."""
        node = self.node_for_name(name) if name else self.least_loaded()
        session = self._clients[node].create_session(*args, name=name, **kwargs)
        return RoutedSession(self, session)

    def session(self, session_id: str) -> "RoutedSession":
        """A handle on an existing session, wherever it is now."""
        node = self.node_for_session(session_id)
        asked = [node]
        while True:
            try:
                return RoutedSession(self, self._clients[node].session(session_id))
            except errors.FailedPrecondition as exc:
                owner = exc.owner_node
                if owner is None or owner not in self._clients or owner == node:
                    raise
                _next_hop(session_id, asked, owner, exc)
                self._learn(session_id, owner)
                node = owner

    def list_sessions(self) -> list:
        """Every live session of every node."""
        return [s for n in self.node_ids for s in self._clients[n].list_sessions()]

    def close(self) -> None:
        for client in self._clients.values():
            client.close()

    def __enter__(self) -> "RoutingClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RoutedSession:
    """A `Session` that follows its session when it moves to another replica: every
    method of `Session` (`nearest`, `adapt`, `stats`, ...) is available; a call that
    gets `FailedPrecondition` naming another owner is re-sent there once per hop."""

    def __init__(self, router: RoutingClient, session: Session):
        self._router = router
        self._session = session
        self.id = session.id

    @property
    def node(self) -> str:
        """The node currently serving this handle."""
        return self._router.node_for_session(self.id)

    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        asked = [self.node]
        while True:
            try:
                return getattr(self._session, method)(*args, **kwargs)
            except errors.FailedPrecondition as exc:
                failure = exc
            # Follow the redirect; opening the session on the new owner may itself be
            # redirected, which counts as a hop of the same call.
            while True:
                owner = failure.owner_node
                if owner is None or owner not in self._router._clients or owner == asked[-1]:
                    raise failure
                _next_hop(self.id, asked, owner, failure)
                self._router._learn(self.id, owner)
                try:
                    moved = self._router._clients[owner].session(self.id)
                except errors.FailedPrecondition as exc:
                    failure = exc
                    continue
                self._session.close()
                self._session = moved
                break

    def nearest(self, *args: Any, **kwargs: Any) -> Any:
        return self._call("nearest", *args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._session, name)
        if not callable(attr):
            return attr
        return lambda *a, **kw: self._call(name, *a, **kw)

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> "RoutedSession":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
