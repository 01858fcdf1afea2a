"""`path=`: an embedded session in a file of the server's session format. A file written
here is served by the real `adaspace serve` (copied into its data directory as
`<id>.session`) with the same id, points, keys, version and counters; a file the
server wrote opens here the same; swaps and policy changes are in the file before they
are visible; a spec that differs, a damaged file, an unreadable one and a failed write
raise the documented exceptions and change nothing; no temp file is left behind."""

from __future__ import annotations

import os
import re
import resource
import shutil
import threading

import numpy as np
import pytest

import adaspace
from adaspace import errors
from adaspace.server import LocalServer
from adaspace_embedded import Session

from conftest import server_binary

SPEC = dict(low=[-2.0, 0.0], high=[2.0, 1.0], size=85, error_fn="direct", adaptation="manual")


def feed(session, rows=3000, seed=0, centre=(1.2, 0.8)):
    """Records a narrow cluster, so the next adaptation swaps."""
    rng = np.random.default_rng(seed)
    x = np.clip(rng.normal(centre, (0.15, 0.05), size=(rows, 2)), [-2, 0], [2, 1]).astype(np.float32)
    for batch in np.array_split(x, 10):
        session.nearest(batch, k=3)


def same_set(a, b):
    a, b = a.action_set(), b.action_set()
    assert a.version == b.version
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_array_equal(a.levels, b.levels)
    return a


def listing(directory):
    return sorted(os.listdir(directory))


def serve(data_dir):
    return LocalServer(binary=server_binary(), data_dir=data_dir).start()


def test_an_embedded_file_is_served_by_the_server_as_it_was(tmp_path):
    path = tmp_path / "arm.session"
    with Session(**SPEC, name="arm", path=path) as local:
        feed(local)
        report = local.adapt()
        assert report.swapped and report.version_after == 2
        want_set = local.action_set()
        want_stats = local.stats()
        sid = local.id
    assert listing(tmp_path) == ["arm.session"]

    data = tmp_path / "data"
    data.mkdir()
    shutil.copy(path, data / f"{sid}.session")
    server = serve(data)
    try:
        with adaspace.Client(server.target, timeout=60) as client:
            client.wait_ready()
            remote = client.session(sid)
            assert (remote.info.id, remote.info.name, remote.info.size) == (sid, "arm", 85)
            np.testing.assert_array_equal(remote.info.low, SPEC["low"])
            np.testing.assert_array_equal(remote.info.high, SPEC["high"])
            assert (remote.info.error_fn, remote.info.adaptation) == ("direct", "manual")
            got = remote.action_set()
            assert got.version == want_set.version == 2
            np.testing.assert_array_equal(got.points, want_set.points)
            np.testing.assert_array_equal(got.keys, want_set.keys)
            np.testing.assert_array_equal(got.levels, want_set.levels)
            stats = remote.stats()
            for field in ("queries", "recorded_samples", "adaptations", "swaps", "best_mean_error"):
                assert getattr(stats, field) == getattr(want_stats, field), field
            # It is a live session there: it answers from the restored set.
            r = remote.nearest([1.2, 0.8], k=4)
            assert r.version == 2 and set(r.keys[0]) <= set(want_set.keys.tolist())
    finally:
        server.stop(timeout=15)


def test_a_server_file_opens_embedded_and_goes_back(tmp_path):
    data = tmp_path / "data"
    server = serve(data)
    try:
        with adaspace.Client(server.target, timeout=60) as client:
            client.wait_ready()
            remote = client.create_session(**SPEC, name="served")
            feed(remote, seed=1)
            assert remote.adapt().swapped
            want = remote.action_set()
            want_queries = remote.stats().queries
            sid = remote.id
    finally:
        # SIGTERM: the server writes every session a last time.
        server.stop(timeout=15)

    path = tmp_path / "moved.session"
    shutil.copy(data / f"{sid}.session", path)
    with Session(**SPEC, name="served", path=path) as local:
        assert local.id == sid and local.info.name == "served"
        got = local.action_set()
        assert got.version == want.version == 2
        np.testing.assert_array_equal(got.points, want.points)
        np.testing.assert_array_equal(got.keys, want.keys)
        assert local.stats().queries == want_queries
        assert local.policy["adaptation"] == "manual"
        # Adapted further here, then served again: the server restores version 3.
        feed(local, seed=2, centre=(-1.5, 0.2))
        assert local.adapt().swapped
        moved = local.action_set()
    assert moved.version == 3
    with Session.open(path) as reopened:
        assert reopened.action_set().version == 3

    shutil.copy(path, data / f"{sid}.session")
    server = serve(data)
    try:
        with adaspace.Client(server.target, timeout=60) as client:
            client.wait_ready()
            back = client.session(sid).action_set()
            assert back.version == 3
            np.testing.assert_array_equal(back.points, moved.points)
            np.testing.assert_array_equal(back.keys, moved.keys)
    finally:
        server.stop(timeout=15)


def test_a_swap_is_in_the_file_before_it_is_served(tmp_path):
    path = tmp_path / "s.session"
    local = Session(**SPEC, path=path)
    assert local.path == str(path) and path.is_file()
    with Session.open(path) as first:
        assert first.action_set().version == 1 and first.id == local.id
    feed(local)
    assert local.adapt().swapped
    # Not closed: what the file holds is what is served, already.
    with Session.open(path) as copy:
        same_set(copy, local)
    # A policy change is persisted too (by the worker; `close()` waits for it).
    local.update_policy(adaptation="off", holdout_fraction=0.5)
    local.close()
    reopened = Session(**SPEC, path=path)
    try:
        assert reopened.policy["adaptation"] == "off" and reopened.policy["holdout_fraction"] == 0.5
        assert reopened.action_set().version == 2
        # The counters travel too, the queries of the last batches included.
        assert reopened.stats().queries == 3000
    finally:
        reopened.close()
    assert listing(tmp_path) == ["s.session"]


def test_a_different_spec_is_refused_and_the_file_kept(tmp_path):
    path = tmp_path / "s.session"
    Session(**SPEC, path=path).close()
    before = path.read_bytes()
    with pytest.raises(errors.FailedPrecondition, match=r"another spec \(size 85 vs 127"):
        Session(**{**SPEC, "size": 127}, path=path)
    with pytest.raises(errors.FailedPrecondition, match=r"high \[2\.0, 1\.0\] vs \[2\.0, 3\.0\]"):
        Session(**{**SPEC, "high": [2.0, 3.0]}, path=path)
    with pytest.raises(errors.FailedPrecondition, match="name"):
        Session(**SPEC, name="other", path=path)
    # An invalid argument is refused as without a file, before the file is looked at.
    with pytest.raises(errors.InvalidArgument):
        Session(**{**SPEC, "size": 0}, path=path)
    assert path.read_bytes() == before


def test_damaged_and_unreadable_files_raise_typed_errors(tmp_path):
    path = tmp_path / "s.session"
    Session(**SPEC, path=path).close()
    good = path.read_bytes()
    flipped = bytearray(good)
    flipped[-1] ^= 1
    cases = {
        "checksum": bytes(flipped),
        "short": good[:7],
        "magic": b"NOTADASPACE" + good[11:],
        "version": good[:8] + (9).to_bytes(4, "little") + good[12:],
    }
    for what, data in cases.items():
        path.write_bytes(data)
        with pytest.raises(errors.DataLoss, match="not a session file this build can serve"):
            Session(**SPEC, path=path)
        with pytest.raises(errors.DataLoss):
            Session.open(path)
        assert path.read_bytes() == data, f"{what}: the damaged file was overwritten"
    with pytest.raises(errors.NotFound, match="no session file"):
        Session.open(tmp_path / "missing.session")
    (tmp_path / "dir.session").mkdir()
    with pytest.raises(errors.FailedPrecondition, match=r"is not a regular file \(it is a directory\)"):
        Session(**SPEC, path=tmp_path / "dir.session")
    with pytest.raises(errors.Internal, match="could not be persisted"):
        Session(**SPEC, path=tmp_path / "no" / "such" / "dir.session")


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "s.session"
    os.mkfifo(fifo)
    outcome = []

    def construct():
        try:
            Session(**SPEC, path=fifo).close()
            outcome.append("opened")
        except Exception as exc:  # the assertion below says which
            outcome.append(exc)

    worker = threading.Thread(target=construct, daemon=True)
    worker.start()
    worker.join(timeout=60)
    if worker.is_alive():
        # Blocked in open(2), waiting for a writer: give it one so the thread ends.
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        worker.join(timeout=60)
        pytest.fail("Session(path=FIFO) blocked until a writer opened the FIFO")
    (exc,) = outcome
    assert isinstance(exc, errors.FailedPrecondition), repr(exc)
    assert "is not a regular file (it is a FIFO)" in exc.message
    with pytest.raises(errors.FailedPrecondition, match=r"\(it is a FIFO\)"):
        Session.open(fifo)
    assert listing(tmp_path) == ["s.session"]


def test_a_running_servers_data_directory_is_refused_naming_the_server(tmp_path):
    data = tmp_path / "data"
    server = serve(data)
    try:
        with adaspace.Client(server.target, timeout=60) as client:
            served = client.create_session(**SPEC, name="served")
            sid = served.id
            served.close()
        before = listing(data)
        pid = server.proc.pid
        lock = data / "adaspace.lock"
        want = rf"running adaspace server \(pid {pid}, per {re.escape(str(lock))}\)"
        # A new file beside the server's, and the server's own file: both refused, and
        # nothing written (no file, no temp file).
        with pytest.raises(errors.FailedPrecondition, match=want):
            Session(**SPEC, path=data / "mine.session")
        with pytest.raises(errors.FailedPrecondition, match=want):
            Session.open(data / f"{sid}.session")
        with pytest.raises(errors.FailedPrecondition, match=want):
            Session(**SPEC, name="served", path=data / f"{sid}.session")
        assert listing(data) == before
    finally:
        server.stop(timeout=15)
    # Stopped: the file is the embedded mode's now, and while it is open no server
    # takes the directory.
    with Session.open(data / f"{sid}.session") as local:
        assert local.id == sid
        blocked = LocalServer(binary=server_binary(), data_dir=data)
        with pytest.raises(RuntimeError, match="in use by another adaspace process"):
            blocked.start()
        blocked.stop(timeout=15)
    again = serve(data)
    try:
        with adaspace.Client(again.target, timeout=60) as client:
            assert client.session(sid).stats().version == 1
    finally:
        again.stop(timeout=15)


def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def test_a_file_the_server_would_refuse_is_refused_here(tmp_path):
    """A well-framed file whose record fails the server's restore checks: the id in
    upper case (the server keys and restores canonical ids only)."""
    path = tmp_path / "s.session"
    with Session(**SPEC, path=path) as local:
        sid = local.id
    data = path.read_bytes()
    # The body (after the 20-byte header) starts with the id: its length, then its bytes.
    assert data[20] == 36 and data[21:57].decode() == sid
    body = bytes([36]) + sid.upper().encode() + data[57:]
    assert fnv1a64(data[20:]) == int.from_bytes(data[12:20], "little"), "the checksum is FNV-1a 64"
    path.write_bytes(data[:12] + fnv1a64(body).to_bytes(8, "little") + body)
    with pytest.raises(errors.DataLoss, match="not a UUID in canonical"):
        Session.open(path)


def test_a_failed_write_swaps_nothing_and_leaves_no_temp_file(tmp_path):
    path = tmp_path / "s.session"
    local = Session(**SPEC, path=path)
    try:
        on_disk = path.read_bytes()
        feed(local)
        # Files of this process may not grow past 64 bytes: the temp file's write fails
        # half-way (EFBIG; Python ignores SIGXFSZ), as on a full disk, before the rename
        # (root ignores permissions, and every write has its own temp name to block).
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (64, hard))
        try:
            with pytest.raises(errors.Internal, match="could not be persisted, nothing was swapped"):
                local.adapt()
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        assert local.action_set().version == 1 and local.stats().swaps == 0
        assert local.persist_failures == 1
        assert path.read_bytes() == on_disk
        assert listing(tmp_path) == ["s.session"]
        # The disk recovers: the next adaptation lands, in the file first.
        feed(local, seed=3)
        assert local.adapt().swapped
        with Session.open(path) as copy:
            assert copy.action_set().version == 2
        assert listing(tmp_path) == ["s.session"]
    finally:
        local.close()
    assert listing(tmp_path) == ["s.session"]


def test_delete_removes_the_file(tmp_path):
    path = tmp_path / "s.session"
    local = Session(**SPEC, path=path)
    local.delete()
    assert listing(tmp_path) == []
    with pytest.raises(errors.StreamClosed):
        local.nearest([0.0, 0.5])
    # Without a file, nothing to remove.
    Session(**SPEC).delete()
