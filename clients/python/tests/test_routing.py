"""The routing client against real `adaspace serve` replicas (node ids 0, 1, 2):
named sessions land on the node their name hashes to, unnamed ones on the least
loaded, every call goes to the id's node, a session moved by `adaspace drain` is
followed to its new owner (read from the owner trailer or the in-band field, whatever
the message says), and the hash matches the Rust client's (FNV-1a 64)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import adaspace
from adaspace import errors
from adaspace.routing import RoutingClient, fnv1a64, node_of

from conftest import server_binary


@pytest.fixture
def three(start_server, tmp_path):
    return [
        start_server(data_dir=tmp_path / f"node-{i}", args=["--node-id", str(i)]) for i in range(3)
    ]


def test_the_hash_and_the_node_of_an_id_match_the_rust_client():
    # The published FNV-1a 64 vectors, also checked by adaspace_proto::routing's tests.
    assert fnv1a64(b"") == 0xCBF29CE484222325
    assert fnv1a64(b"a") == 0xAF63DC4C8601EC8C
    assert node_of("2.6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f") == "2"
    assert node_of("6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f") is None


def test_routes_by_name_load_and_id_and_follows_a_drain(three):
    targets = [s.target for s in three]
    with RoutingClient(targets, timeout=60) as router:
        assert router.node_ids == ["0", "1", "2"]
        named = [router.create_session([0.0], [1.0], 15, adaptation="manual", name=f"job-{i}") for i in range(9)]
        for i, s in enumerate(named):
            assert node_of(s.id) == router.node_for_name(f"job-{i}")
        unnamed = [router.create_session([0.0], [1.0], 15, adaptation="manual") for _ in range(6)]
        sessions = named + unnamed
        counts = {n: len(router.client(n).list_sessions()) for n in router.node_ids}
        assert sum(counts.values()) == 15 and min(counts.values()) >= 1, counts
        for s in sessions:
            r = s.nearest([0.5], k=1)
            assert r.version == 1
            assert s.node == node_of(s.id)

        # A wrong-replica call on a plain client is FailedPrecondition naming the owner.
        first = sessions[0]
        other = next(n for n in router.node_ids if n != node_of(first.id))
        with pytest.raises(adaspace.FailedPrecondition) as info:
            router.client(other).session(first.id)
        assert info.value.owner_node == node_of(first.id)

        # Drain node 1 into node 0: its sessions are followed there, versions kept.
        moving = [s for s in sessions if node_of(s.id) == "1"]
        assert moving
        out = subprocess.run(
            [server_binary(), "drain", "--target", f"http://{three[1].target}", "--to", f"http://{three[0].target}"],
            capture_output=True, text=True, timeout=120,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        assert f"{len(moving)} moved, 0 not moved" in out.stdout
        for s in moving:
            r = s.nearest(np.array([[0.25]]), k=2)
            assert r.version == 1
            assert s.node == "0"
        # A fresh router finds a moved session from its id alone.
        with RoutingClient(targets, timeout=60) as fresh:
            again = fresh.session(moving[0].id)
            assert again.node == "0"
            assert again.stats().version == 1
        assert router.client("1").list_sessions() == []


def test_a_redirect_loop_between_two_replicas_is_named(start_server, tmp_path):
    # Replica s says the session moved to d (a forged redirects file); d says the id's
    # node, s, owns it: each points at the other.
    sid = "s.6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f"
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "moved-sessions.json").write_text(json.dumps({sid: "d"}))
    s = start_server(data_dir=tmp_path / "s", args=["--node-id", "s"])
    d = start_server(data_dir=tmp_path / "d", args=["--node-id", "d"])
    with RoutingClient([s.target, d.target], timeout=60) as router:
        with pytest.raises(errors.FailedPrecondition) as info:
            router.session(sid)
        message = info.value.message
        assert message.startswith(f"session {sid}: redirect loop between nodes s -> d -> s"), message
        assert message.endswith("send the call to node s)"), message


def test_a_handle_stops_at_a_loop_that_appears_under_it(start_server, tmp_path):
    s = start_server(data_dir=tmp_path / "s", args=["--node-id", "s"])
    d = start_server(data_dir=tmp_path / "d", args=["--node-id", "d"])
    with RoutingClient([s.target, d.target], timeout=60) as router:
        created = router.client("s").create_session(low=[0.0], high=[1.0], size=15, adaptation="manual")
        handle = router.session(created.id)
        assert handle.node == "s"
        assert handle.nearest(np.array([[0.25]]), k=1).version == 1
        # Moved to d, then deleted there: s redirects to d, and d names the id's node, s.
        out = subprocess.run(
            [server_binary(), "drain", "--target", s.target, "--to", d.target],
            capture_output=True, text=True, timeout=120,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        router.client("d").delete(created.id)
        with pytest.raises(errors.FailedPrecondition) as info:
            handle.nearest(np.array([[0.25]]), k=1)
        message = info.value.message
        assert f"session {created.id}: redirect loop between nodes s -> d -> s" in message, message


def _reworded(make):
    """`make` (an `errors` constructor) with every message replaced by one that shares no
    words with the server's: what routing sees if the server rewords its messages."""

    def wrapped(*args, **kwargs):
        exc = make(*args, **kwargs)
        return type(exc)("reworded by the test", exc.code, exc.owner_node)

    return wrapped


def test_a_drained_session_is_followed_whatever_the_messages_say(start_server, tmp_path, monkeypatch):
    zero = start_server(data_dir=tmp_path / "node-0", args=["--node-id", "0"])
    one = start_server(data_dir=tmp_path / "node-1", args=["--node-id", "1"])
    with RoutingClient([zero.target, one.target], timeout=60) as router:
        created = router.client("1").create_session([0.0], [1.0], 15, adaptation="manual")
        handle = router.session(created.id)
        assert handle.nearest([0.5], k=1).version == 1
        out = subprocess.run(
            [server_binary(), "drain", "--target", one.target, "--to", zero.target],
            capture_output=True, text=True, timeout=120,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        monkeypatch.setattr(errors, "from_code", _reworded(errors.from_code))
        monkeypatch.setattr(errors, "from_rpc_error", _reworded(errors.from_rpc_error))
        with pytest.raises(errors.FailedPrecondition) as info:
            router.client("1").session(created.id)
        assert (info.value.message, info.value.owner_node) == ("reworded by the test", "0")
        # The open handle's next query meets node 1's refusal (in band, or as the
        # stream's status) and follows it to node 0.
        assert handle.nearest([0.5], k=1).version == 1
        assert handle.node == "0"
        # A fresh router finds the session from its id alone (GetSession's trailer).
        with RoutingClient([zero.target, one.target], timeout=60) as fresh:
            again = fresh.session(created.id)
            assert again.node == "0"
            assert again.stats().version == 1
