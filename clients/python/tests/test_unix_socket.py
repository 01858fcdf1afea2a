"""The client over a Unix-domain socket, against the real `adaspace serve`:
`LocalServer` uses one by default (and TCP on request), `Client` takes `unix:` targets,
a server can listen on TCP and a socket at once (one set of sessions behind both), the
token still applies on the socket, and a clean stop removes the socket file."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

import adaspace
from adaspace.server import LocalServer

from conftest import server_binary


def _socket_path(target: str) -> str:
    assert target.startswith("unix:"), target
    return target[len("unix:") :]


def test_local_server_uses_a_unix_socket_by_default(tmp_path):
    server = LocalServer(binary=server_binary(), data_dir=tmp_path / "data")
    with server, adaspace.Client(server.target, timeout=60) as client:
        path = _socket_path(server.target)
        assert stat.S_ISSOCK(os.stat(path).st_mode)
        session = client.create_session(low=[-2.0], high=[2.0], size=31, adaptation="manual")
        r = session.nearest([0.3], k=4)
        assert r.actions.shape == (1, 4, 1) and r.keys.shape == (1, 4)
        # The nearest point of a 31-point uniform set on [-2, 2] to 0.3.
        points = session.action_set().points[:, 0]
        assert r.actions[0, 0, 0] == pytest.approx(points[np.argmin(abs(points - 0.3))])
        with client.pinger() as pinger:
            assert pinger.ping(b"x") == b"x"
    # SIGTERM: the server removed its socket file; cleanup() removed the directory.
    assert not os.path.exists(path)
    assert not os.path.exists(os.path.dirname(path))


def test_tcp_on_request(tmp_path):
    with LocalServer(binary=server_binary(), data_dir=tmp_path / "d", transport="tcp") as server:
        host, port = server.target.rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        with adaspace.Client(server.target, timeout=60) as client:
            assert client.list_sessions() == []
    with pytest.raises(ValueError, match="transport"):
        LocalServer(binary=server_binary(), transport="udp")


def test_tcp_and_socket_at_once_serve_the_same_sessions(tmp_path):
    sock = tmp_path / "a.sock"
    server = LocalServer(
        binary=server_binary(), data_dir=tmp_path / "data", listen=["127.0.0.1:0", f"unix:{sock}"]
    )
    with server:
        tcp, unix = server.targets
        assert unix == f"unix:{sock}" and server.target == tcp and not tcp.startswith("unix:")
        with adaspace.Client(tcp, timeout=60) as over_tcp, adaspace.Client(unix, timeout=60) as over_unix:
            s = over_tcp.create_session(low=[0.0], high=[1.0], size=255, adaptation="off", name="both")
            seen = over_unix.session(s.id)
            q = np.array([[0.37]], dtype=np.float32)
            a, b = s.nearest(q, k=25), seen.nearest(q, k=25)
            np.testing.assert_array_equal(a.keys, b.keys)
            np.testing.assert_array_equal(a.actions, b.actions)
    assert not sock.exists()


def test_the_token_applies_on_the_socket_and_tls_is_refused(start_server, tmp_path):
    token = tmp_path / "token"
    token.write_text("s3cret\n")
    sock = tmp_path / "t.sock"
    server = start_server(args=["--auth-token-file", str(token)], listen=f"unix:{sock}")
    with adaspace.Client(server.target, timeout=60) as anonymous:
        with pytest.raises(adaspace.Unauthenticated):
            anonymous.list_sessions()
    with adaspace.Client(server.target, token="s3cret", timeout=60) as client:
        assert client.list_sessions() == []
    # The server serves sockets in plaintext: asking for TLS there is a mistake, said at once.
    with pytest.raises(ValueError, match="plaintext"):
        adaspace.Client(server.target, tls=True)
