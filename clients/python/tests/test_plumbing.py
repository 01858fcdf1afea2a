"""Client plumbing tests against the in-process fake server (tests/fake_server.py):
stream reuse, the one-caller-at-a-time guard, in-band error mapping, recovery from a
broken stream, bearer-token metadata and TLS root certificates.

These need no adaspace binary; what the server computes is tested in test_server.py.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading

import grpc
import numpy as np
import pytest

import adaspace
from fake_server import FakeServer


@pytest.fixture
def fake():
    with FakeServer() as server:
        yield server


@pytest.fixture
def client(fake):
    with adaspace.Client(fake.target) as c:
        yield c


def test_stream_is_opened_once_and_reused(fake, client):
    s = client.create_session([-1, -1], [1, 1], 25)
    s.nearest([0.1, 0.2])
    stream = s._stream
    for _ in range(50):
        s.nearest(np.random.uniform(-1, 1, size=(3, 2)), k=2)
    assert s._stream is stream
    assert fake.servicer.streams_opened == 1


def test_shapes_and_dtypes(client):
    s = client.create_session([-1, -1], [1, 1], 25)
    r = s.nearest([0.1, 0.2], k=3)
    assert r.actions.shape == (1, 3, 2) and r.actions.dtype == np.float32
    assert r.keys.shape == (1, 3) and r.keys.dtype == np.uint64
    assert r.distances.shape == (1, 3) and r.distances.dtype == np.float32
    assert r.version == 1 and not r.k_truncated
    assert np.all(np.diff(r.distances, axis=1) >= 0)
    r = s.nearest(np.zeros((7, 2)), k=1)
    assert r.actions.shape == (7, 1, 2) and r.best.shape == (7, 2)
    r = s.nearest([0.0, 0.0], k=1000)
    assert r.k_truncated and r.k == 25 and r.actions.shape == (1, 25, 2)


def test_in_band_errors_are_typed_and_keep_the_stream(fake, client):
    s = client.create_session([-1, -1], [1, 1], 25)
    s.nearest([0, 0])
    with pytest.raises(adaspace.InvalidArgument) as ei:
        s.nearest([0, 0], k=0)
    assert ei.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert "k must be" in ei.value.message
    with pytest.raises(adaspace.InvalidArgument):
        s.nearest([np.nan, 0])
    assert s.nearest([0, 0]).keys.shape == (1, 1)
    assert fake.servicer.streams_opened == 1


def test_bad_dims_are_caught_before_the_wire(fake, client):
    s = client.create_session([-1, -1], [1, 1], 25)
    # (4,) would be re-split by the server as two 2-D points; the client must refuse.
    for bad in ([0.0], [0.0, 0.0, 0.0, 0.0], np.zeros((3, 4)), np.zeros((2, 2, 2))):
        with pytest.raises(adaspace.InvalidArgument):
            s.nearest(bad)
    with pytest.raises(adaspace.InvalidArgument):
        s.nearest([0, 0], k=-1)
    assert fake.servicer.streams_opened == 0


def test_unknown_session_on_the_stream_is_not_found(fake, client):
    s = client.create_session([-1], [1], 4)
    client.delete(s.id)
    s2 = adaspace.Session(client, s.info)  # a handle on a session that is gone
    with pytest.raises(adaspace.NotFound):
        s2.nearest([0.0])
    with pytest.raises(adaspace.NotFound):
        client.session(s.id)


def test_concurrent_caller_gets_a_clear_error_not_a_deadlock(fake, client):
    s = client.create_session([-1], [1], 4)
    s.nearest([0.0])
    fake.servicer.hold = threading.Event()
    out = {}

    def first():
        out["result"] = s.nearest([0.5])

    t = threading.Thread(target=first)
    t.start()
    assert fake.servicer.holding.wait(5)
    with pytest.raises(adaspace.ConcurrentUseError):
        s.nearest([0.1])
    # Another handle on the same session has its own stream and is not blocked.
    fake.servicer.hold.set()
    t.join(5)
    assert not t.is_alive()
    assert out["result"].actions.shape == (1, 1, 1)
    fake.servicer.hold = None
    assert s.nearest([0.2]).k == 1


def test_close_while_in_flight_cancels_the_waiter(fake, client):
    s = client.create_session([-1], [1], 4)
    s.nearest([0.0])
    fake.servicer.hold = threading.Event()
    out = {}

    def first():
        try:
            s.nearest([0.5])
        except adaspace.AdaspaceError as exc:
            out["exc"] = exc

    t = threading.Thread(target=first)
    t.start()
    assert fake.servicer.holding.wait(5)
    s.close()
    t.join(5)
    fake.servicer.hold.set()
    assert not t.is_alive()
    assert isinstance(out.get("exc"), adaspace.Cancelled)
    with pytest.raises(adaspace.StreamClosed):
        s.nearest([0.0])


def test_broken_stream_raises_typed_and_next_call_reconnects(fake, client):
    s = client.create_session([-1], [1], 4)
    s.nearest([0.0])  # request 1
    fake.servicer.abort_on_request_id = 2
    with pytest.raises(adaspace.Unavailable):
        s.nearest([0.0])  # request 2: the server aborts the call
    fake.servicer.abort_on_request_id = None
    assert s.nearest([0.0]).k == 1
    assert fake.servicer.streams_opened == 2


def test_bearer_token_metadata(fake):
    fake.servicer.required_token = "s3cret"
    with adaspace.Client(fake.target, token="s3cret") as c:
        s = c.create_session([-1], [1], 4)
        s.nearest([0.0])
    assert all(md.get("authorization") == "Bearer s3cret" for md in fake.servicer.metadata_seen)
    with adaspace.Client(fake.target) as c:
        with pytest.raises(adaspace.Unauthenticated):
            c.list_sessions()
    with adaspace.Client(fake.target, token="wrong") as c:
        s = adaspace.Session(c, s.info)
        with pytest.raises(adaspace.Unauthenticated):
            s.nearest([0.0])


def test_unavailable_when_nothing_listens():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with adaspace.Client(f"127.0.0.1:{port}", timeout=5) as c:
        with pytest.raises(adaspace.Unavailable):
            c.list_sessions()


def test_ping_stream(fake, client):
    with client.pinger() as p:
        assert p.ping(b"abc") == b"abc"
        assert p.ping(b"") == b""


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl CLI not installed")
def test_tls_with_root_certificate(tmp_path):
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
         "-keyout", str(key), "-out", str(cert), "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True, capture_output=True,
    )
    creds = grpc.ssl_server_credentials([(key.read_bytes(), cert.read_bytes())])
    with FakeServer(credentials=creds) as fake:
        fake.servicer.required_token = "t"
        target = f"localhost:{fake.port}"
        for tls in (str(cert), cert.read_bytes()):
            with adaspace.Client(target, token="t", tls=tls) as c:
                s = c.create_session([-1], [1], 4)
                assert s.nearest([0.0]).k == 1
        # Plaintext against a TLS port fails as Unavailable, not a hang.
        with adaspace.Client(target, token="t", timeout=5) as c:
            with pytest.raises(adaspace.Unavailable):
                c.list_sessions()


def test_error_code_mapping_is_total():
    for code in grpc.StatusCode:
        if code == grpc.StatusCode.OK:
            continue
        exc = adaspace.errors.from_code(code, "m")
        assert isinstance(exc, adaspace.AdaspaceError)
        assert exc.code == code and exc.message == "m"
        assert adaspace.errors.from_code(code.value[0], "m").code == code
    assert isinstance(adaspace.errors.from_code(3, ""), adaspace.InvalidArgument)
    assert isinstance(adaspace.errors.from_code(5, ""), adaspace.NotFound)
    assert isinstance(adaspace.errors.from_code(8, ""), adaspace.ResourceExhausted)
    assert isinstance(adaspace.errors.from_code(9, ""), adaspace.FailedPrecondition)
    assert isinstance(adaspace.errors.from_code(14, ""), adaspace.Unavailable)
    assert isinstance(adaspace.errors.from_code(16, ""), adaspace.Unauthenticated)
    assert isinstance(adaspace.errors.from_code(4, ""), adaspace.DeadlineExceeded)
    assert isinstance(adaspace.errors.from_code(999, "x"), adaspace.Unknown)


def test_watch_plumbing(fake, client):
    s = client.create_session([-1], [1], 4)
    w = s.watch()
    with pytest.raises(adaspace.DeadlineExceeded):
        w.next(timeout=0.2)
    w.close()
    with pytest.raises(StopIteration):
        w.next(timeout=5)
    ghost = adaspace.Session(client, s.info)
    client.delete(s.id)
    with pytest.raises(adaspace.NotFound):
        ghost.watch().next(timeout=5)


def test_unary_results_are_decoded(client):
    s = client.create_session([-1, 0], [1, 2], 9)
    aset = s.action_set()
    assert aset.points.shape == (9, 2) and aset.keys.dtype == np.uint64 and len(aset) == 9
    rep = s.adapt()
    assert rep.stop_reason == "no_samples" and not rep.swapped
    assert s.stats().points == 9
    assert [i.id for i in client.list_sessions()] == [s.id]


def test_dropped_handle_closes_its_stream(fake, client):
    import gc

    s = client.create_session([-1], [1], 4)
    s.nearest([0.0])
    call = s._stream._call
    del s
    gc.collect()
    assert call.cancelled() or call.done()


def test_find_binary_honours_cargo_target_dir(tmp_path, monkeypatch):
    # A workspace whose binary lives in a CARGO_TARGET_DIR outside it, as CI caches do.
    from adaspace import server as srv

    ws = tmp_path / "ws"
    (ws / "sub").mkdir(parents=True)
    (ws / "Cargo.toml").write_text("[workspace]\n")
    exe = tmp_path / "elsewhere" / "release" / "adaspace"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    monkeypatch.delenv("ADASPACE_BIN", raising=False)
    monkeypatch.setenv("CARGO_TARGET_DIR", str(tmp_path / "elsewhere"))
    monkeypatch.chdir(ws / "sub")
    monkeypatch.setattr(srv, "_candidate_roots", lambda: [ws])
    assert srv.find_binary() == str(exe)
