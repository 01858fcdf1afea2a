"""End-to-end tests of the Python client against the REAL `adaspace serve` binary (no
mocks): create/query/adapt/watch, restore after a SIGTERM restart on the same data dir,
typed errors for bad input, auth and TLS, and the gymnasium wrapper.

The server is started by the fixtures in conftest.py (port 0, temp data dir).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time

import grpc
import numpy as np
import pytest

import adaspace
from adaspace._proto import action_space_pb2 as pb

from conftest import server_binary


def unit(points, low, high):
    return (np.asarray(points, dtype=np.float64) - low) / (high - low)


def brute_force(action_set, low, high, queries, k):
    """Exact K-NN in the unit cube over the served action set: (keys, distances)."""
    pts = unit(action_set.points, low, high)
    q = unit(np.clip(queries, low, high), low, high)
    d = np.linalg.norm(q[:, None, :] - pts[None, :, :], axis=-1)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return action_set.keys[idx], np.take_along_axis(d, idx, 1)


def record_cluster(session, center, spread, count, batch=250, seed=0):
    rng = np.random.default_rng(seed)
    sent = 0
    while sent < count:
        b = min(batch, count - sent)
        x = rng.normal(center, spread, size=(b, session.dims))
        session.nearest(np.clip(x, session.low, session.high), k=1, record=True)
        sent += b


def fraction_inside(points, lo, hi):
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    return inside.mean()


# -- sessions --------------------------------------------------------------------------


def test_create_get_list_delete(real_client):
    c = real_client
    s = c.create_session([-2.0, 0.0], [2.0, 10.0], 100, adaptation="manual", name="py-crud")
    info = s.info
    assert len(info.id) == 36 and info.dims == 2 and info.version == 1
    assert 0 < info.points <= 100
    assert info.name == "py-crud" and info.adaptation == "manual" and info.error_fn == "square"
    np.testing.assert_array_equal(info.low, [-2.0, 0.0])
    np.testing.assert_array_equal(info.high, [2.0, 10.0])
    again = c.session(s.id)
    assert again.info.version == 1 and again.info.points == info.points
    assert s.id in {i.id for i in c.list_sessions()}
    with pytest.raises(adaspace.AlreadyExists):
        c.create_session([0.0], [1.0], 7, name="py-crud")
    s.delete()
    with pytest.raises(adaspace.NotFound):
        c.session(s.id)
    assert s.id not in {i.id for i in c.list_sessions()}


def test_idle_ttl_is_passed_through(real_client):
    c = real_client
    kept = c.create_session([0.0], [1.0], 7, idle_ttl_seconds=3600)
    default = c.create_session([0.0], [1.0], 7)
    spec = lambda s: c._unary("GetSession", pb.GetSessionRequest(session_id=s.id), None).spec
    assert spec(kept).idle_ttl_seconds == 3600
    assert spec(default).idle_ttl_seconds == 0  # the test server's default: never
    kept.delete()
    default.delete()


def test_error_function_and_policy_round_trip(real_client):
    s = real_client.create_session(
        [0.0], [1.0], 15, error_fn="power", power=1.5, adaptation="auto", adapt_every=5000, warmup=100,
        max_iterations=3,
    )
    i = s.info
    assert (i.error_fn, i.power, i.adaptation, i.adapt_every, i.warmup, i.max_iterations) == (
        "power", 1.5, "auto", 5000, 100, 3,
    )
    updated = s.update_policy(adaptation="manual")
    assert updated.adaptation == "manual"
    assert (updated.adapt_every, updated.warmup, updated.max_iterations) == (5000, 100, 3)
    assert real_client.session(s.id).info.adaptation == "manual"
    s.update_policy(adaptation="off", warmup=0)
    assert s.refresh().adaptation == "off" and s.info.warmup == 0
    s.delete()


# -- queries ---------------------------------------------------------------------------


def test_nearest_equals_brute_force_over_the_action_set(real_client):
    low, high = np.array([-2.0, 0.0]), np.array([2.0, 10.0])
    s = real_client.create_session(low, high, 100, adaptation="off")
    aset = s.action_set()
    assert aset.points.shape == (s.info.points, 2) and aset.keys.shape == (s.info.points,)
    assert aset.levels.shape == aset.keys.shape and aset.version == 1
    assert len(set(aset.keys.tolist())) == len(aset)
    rng = np.random.default_rng(1)
    q = rng.uniform(low - 0.5, high + 0.5, size=(64, 2))  # some outside: clamped
    r = s.nearest(q, k=5)
    assert r.actions.shape == (64, 5, 2) and r.actions.dtype == np.float32
    assert r.keys.shape == (64, 5) and r.keys.dtype == np.uint64
    assert r.distances.shape == (64, 5) and r.distances.dtype == np.float32
    assert r.version == aset.version and not r.k_truncated
    keys, dist = brute_force(aset, low, high, q, 5)
    np.testing.assert_array_equal(r.keys, keys)
    np.testing.assert_allclose(r.distances, dist, rtol=1e-4, atol=1e-6)
    by_key = dict(zip(aset.keys.tolist(), aset.points))
    expect = np.array([[by_key[k] for k in row] for row in r.keys.tolist()])
    np.testing.assert_allclose(r.actions, expect, rtol=1e-6, atol=1e-6)
    s.delete()


def test_single_proto_action_and_k_truncation(real_client):
    s = real_client.create_session([-1.0, -1.0], [1.0, 1.0], 100, adaptation="off")
    r = s.nearest([0.2, -0.3], k=3)
    assert r.actions.shape == (1, 3, 2) and r.best.shape == (1, 2)
    assert np.all(np.diff(r.distances[0]) >= 0)
    p = s.info.points
    assert p < 100  # a full 4-ary tree not above 100 holds 85 points
    r = s.nearest([0.0, 0.0], k=p + 5)
    assert r.k_truncated and r.k == p and r.actions.shape == (1, p, 2)
    with pytest.raises(adaspace.InvalidArgument):
        s.nearest([0.0, 0.0], k=101)  # above the session's size
    s.delete()


def test_stream_is_reused_across_calls(real_client):
    s = real_client.create_session([0.0], [1.0], 15, adaptation="off")
    s.nearest([0.5])
    stream = s._stream
    for x in np.linspace(0, 1, 200):
        s.nearest([x], k=2, record=False)
    assert s._stream is stream and not stream.closed
    s.delete()


def test_record_flag_and_stats(real_client):
    s = real_client.create_session([0.0], [1.0], 15, adaptation="manual")
    s.nearest(np.full((10, 1), 0.5), record=True)
    s.nearest(np.full((7, 1), 0.5), record=False)
    st = s.stats()
    assert st.session_id == s.id and st.queries == 17
    assert st.recorded_samples == 10 and st.buffer_fill == 10
    assert st.buffer_capacity >= 10 and st.version == 1 and st.points == s.info.points
    s.delete()


def test_handles_in_threads_share_a_session(real_client):
    s = real_client.create_session([0.0, 0.0], [1.0, 1.0], 100, adaptation="off")
    failures = []

    def worker(seed):
        h = real_client.session(s.id)
        rng = np.random.default_rng(seed)
        try:
            for _ in range(100):
                r = h.nearest(rng.uniform(0, 1, size=(4, 2)), k=3, record=False)
                assert r.actions.shape == (4, 3, 2)
        except Exception as exc:  # collected: pytest does not see thread exceptions
            failures.append(exc)
        finally:
            h.close()

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not failures
    assert s.stats().queries == 4 * 100 * 4
    s.delete()


# -- adaptation ------------------------------------------------------------------------


def test_manual_adapt_moves_points_to_the_samples(real_client):
    s = real_client.create_session([-1.0], [1.0], 31, adaptation="manual")
    before = s.action_set()
    assert before.version == 1
    record_cluster(s, 0.5, 0.05, 4000)
    report = s.adapt()
    assert report.session_id == s.id and 0 < report.samples <= 4000
    assert report.swapped and report.version_before == 1 and report.version_after == 2
    assert report.mean_error_after < report.mean_error_before
    assert report.size_after <= 31 and report.iterations
    assert report.stop_reason in {"unchanged", "oscillation", "max_iterations", "not_better"}
    after = s.action_set()
    assert after.version == 2 and len(after) <= 31
    assert fraction_inside(after.points, 0.3, 0.7) > fraction_inside(before.points, 0.3, 0.7)
    assert s.nearest([0.5]).version == 2
    st = s.stats()
    assert st.adaptations >= 1 and st.swaps >= 1 and st.version == 2
    assert s.refresh().version == 2
    s.delete()


def test_resolution_and_reach_shrink_as_the_set_adapts(real_client):
    # Queries cluster near 0.5 in [-2, 2]; the uniform set of 31 points is ~0.13 apart
    # there. Adapting moves points to the cluster, so the nearest and the 4th nearest
    # both come closer: resolution and reach (thesis 5.2's saturation) fall.
    s = real_client.create_session([-2.0], [2.0], 31, adaptation="manual")
    assert (s.stats().resolution_p50, s.stats().reach_p50) == (0.0, 0.0)
    rng = np.random.default_rng(7)

    def query(record):
        x = np.clip(rng.normal(0.5, 0.05, size=(4096, 1)), -2, 2)
        for rows in np.split(x, 64):  # 64 rows a request: every row enters the window
            s.nearest(rows, k=4, record=record)
        return s.stats()

    before = query(record=True)
    assert 0 < before.resolution_p50 < before.reach_p50
    # Up to 10 tree updates (the default is one) to move most of the set to the cluster.
    assert s.adapt(max_iterations=10).swapped
    after = query(record=False)
    assert after.resolution_p50 < 0.5 * before.resolution_p50, (before, after)
    assert after.reach_p50 < 0.5 * before.reach_p50, (before, after)


def test_adapt_without_samples_does_not_swap(real_client):
    s = real_client.create_session([0.0], [1.0], 15, adaptation="manual")
    report = s.adapt(max_iterations=2)
    assert not report.swapped and report.samples == 0 and report.stop_reason == "no_samples"
    assert report.version_after == report.version_before == 1
    s.delete()


def test_adapt_on_an_off_session_is_failed_precondition(real_client):
    s = real_client.create_session([0.0], [1.0], 15, adaptation="off")
    s.nearest(np.full((50, 1), 0.2))
    with pytest.raises(adaspace.FailedPrecondition) as ei:
        s.adapt()
    assert ei.value.code == grpc.StatusCode.FAILED_PRECONDITION and ei.value.message
    s.update_policy(adaptation="manual")
    assert s.adapt().session_id == s.id
    s.delete()


def test_auto_adaptation_is_watched(real_client):
    s = real_client.create_session([-1.0], [1.0], 31, adaptation="auto", adapt_every=2000)
    with s.watch() as w, s.watch(include_points=True) as wp:
        record_cluster(s, -0.5, 0.05, 2000)
        ev = w.next(timeout=60)
        evp = wp.next(timeout=60)
    assert ev.session_id == s.id and ev.version == 2 and ev.points <= 31
    assert ev.mean_error_after <= ev.mean_error_before
    assert ev.action_set is None and ev.swapped_at is not None
    assert evp.version == 2 and evp.action_set is not None
    assert evp.action_set.version == 2 and evp.action_set.points.shape == (evp.points, 1)
    aset = s.action_set()
    np.testing.assert_array_equal(evp.action_set.keys, aset.keys)
    assert fraction_inside(aset.points, -0.7, -0.3) > 5 / 31
    # Answers come from the new set once it is swapped in.
    assert s.nearest([-0.5], record=False).version == 2
    s.delete()


def test_watch_ends_when_the_session_is_deleted(real_client):
    s = real_client.create_session([0.0], [1.0], 7, adaptation="manual")
    w = s.watch()
    real_client.delete(s.id)
    try:
        # The server ends the stream with NOT_FOUND, which the client raises typed.
        with pytest.raises(adaspace.NotFound, match="was deleted"):
            w.next(timeout=30)
        with pytest.raises(StopIteration):
            w.next(timeout=30)
    finally:
        w.close()


def test_preset_samples_shape_the_first_set(real_client):
    rng = np.random.default_rng(3)
    preset = np.clip(rng.normal([0.8, 0.8], 0.05, size=(3000, 2)), 0, 1)
    uniform = real_client.create_session([0.0, 0.0], [1.0, 1.0], 100, adaptation="manual")
    shaped = real_client.create_session([0.0, 0.0], [1.0, 1.0], 100, adaptation="manual", preset_samples=preset)
    u, p = uniform.action_set().points, shaped.action_set().points
    assert fraction_inside(p, 0.6, 1.0) > fraction_inside(u, 0.6, 1.0)
    assert shaped.nearest([0.8, 0.8]).distances[0, 0] <= uniform.nearest([0.8, 0.8]).distances[0, 0]
    uniform.delete()
    shaped.delete()


# -- persistence -----------------------------------------------------------------------


def test_sessions_are_restored_after_a_sigterm_restart(start_server, tmp_path):
    data = tmp_path / "restart-data"
    server = start_server(data)
    with adaspace.Client(server.target, timeout=60) as c:
        s = c.create_session([-1.0, -1.0], [1.0, 1.0], 100, adaptation="manual", name="py-restart")
        record_cluster(s, [0.5, -0.5], 0.05, 3000)
        assert s.adapt().swapped
        other = c.create_session([0.0], [1.0], 15, adaptation="off")
        before = s.action_set()
        info = s.refresh()
    assert info.version == 2
    assert server.stop() == 0

    server2 = start_server(data)
    with adaspace.Client(server2.target, timeout=60) as c:
        ids = {i.id for i in c.list_sessions()}
        assert {s.id, other.id} <= ids
        s2 = c.session(s.id)
        assert s2.info.version == info.version and s2.info.name == "py-restart"
        assert s2.info.points == info.points and s2.info.adaptation == "manual"
        after = s2.action_set()
        assert after.version == before.version
        np.testing.assert_array_equal(after.keys, before.keys)
        np.testing.assert_array_equal(after.points, before.points)
        np.testing.assert_array_equal(after.levels, before.levels)
        r = s2.nearest([0.5, -0.5], k=3)
        assert r.version == info.version
        keys, _ = brute_force(after, np.array([-1.0, -1.0]), np.array([1.0, 1.0]), np.array([[0.5, -0.5]]), 3)
        np.testing.assert_array_equal(r.keys, keys)


def test_a_handle_survives_a_restart_on_the_same_port(start_server, tmp_path):
    data = tmp_path / "same-port"
    server = start_server(data)
    port = server.address.rsplit(":", 1)[1]
    with adaspace.Client(server.target, timeout=60) as c:
        s = c.create_session([0.0], [1.0], 15, adaptation="manual")
        assert s.nearest([0.5]).version == 1
        stream = s._stream
        assert server.stop() == 0
        with pytest.raises(adaspace.Unavailable):
            s.nearest([0.5])  # nothing listens
        start_server(data, listen=f"127.0.0.1:{port}")
        c.wait_ready(timeout=30)  # the channel is in reconnect backoff after the failure
        # The dead stream is replaced on the next call without losing a request.
        assert s.nearest([0.5]).version == 1
        assert s._stream is not stream


# -- errors ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(low=[1.0], high=[1.0], size=7),  # low >= high
        dict(low=[2.0, 0.0], high=[1.0, 1.0], size=7),
        dict(low=[np.nan], high=[1.0], size=7),
        dict(low=[0.0], high=[np.inf], size=7),
        dict(low=[], high=[], size=7),  # no dims
        dict(low=[0.0], high=[1.0], size=0),
        dict(low=[0.0], high=[1.0], size=7, name="not a valid name!"),
        dict(low=[0.0], high=[1.0], size=7, error_fn="power", power=-1.0),
        dict(low=[0.0, 0.0], high=[1.0, 1.0], size=7, preset_samples=np.zeros(3, dtype=np.float32)),
    ],
    ids=["low=high", "low>high", "nan-low", "inf-high", "no-dims", "size-0", "bad-name", "neg-power",
         "preset-len"],
)
def test_bad_create_is_invalid_argument(real_client, kwargs):
    with pytest.raises(adaspace.InvalidArgument) as ei:
        real_client.create_session(**kwargs)
    assert ei.value.code == grpc.StatusCode.INVALID_ARGUMENT and ei.value.message


def test_too_many_dims_is_rejected(real_client):
    with pytest.raises((adaspace.InvalidArgument, adaspace.ResourceExhausted)) as ei:
        real_client.create_session(np.zeros(65), np.ones(65), 7)
    assert ei.value.message


def test_bad_queries_are_typed_and_the_stream_survives(real_client):
    s = real_client.create_session([0.0, 0.0], [1.0, 1.0], 100, adaptation="manual")
    s.nearest([0.5, 0.5])
    stream = s._stream
    cases = {
        "nan": lambda: s.nearest([np.nan, 0.5]),
        "inf": lambda: s.nearest(np.array([[0.5, 0.5], [np.inf, 0.5]])),
        "k=0": lambda: s.nearest([0.5, 0.5], k=0),
        "k>size": lambda: s.nearest([0.5, 0.5], k=1000),
        "dims (client)": lambda: s.nearest([0.5, 0.5, 0.5]),
        "empty batch": lambda: s.nearest(np.zeros((0, 2))),
        "batch above the limit": lambda: s.nearest(np.full((5000, 2), 0.5)),  # default max 4096
    }
    for name, call in cases.items():
        with pytest.raises(adaspace.InvalidArgument, match=".") as ei:
            call()
        assert ei.value.code == grpc.StatusCode.INVALID_ARGUMENT, name
    # A length that is not a multiple of dims, past the client's own check: the server's
    # in-band INVALID_ARGUMENT.
    bad = pb.NearestActionsRequest(session_id=s.id, proto_actions=[0.1, 0.2, 0.3], k=1, request_id=10**6)
    with pytest.raises(adaspace.InvalidArgument):
        s._decode(s._round_trip(bad), 1, 3)
    # An unknown session id on the same stream: in-band NOT_FOUND.
    ghost = pb.NearestActionsRequest(
        session_id="00000000-0000-4000-8000-000000000000", proto_actions=[0.1, 0.2], k=1, request_id=10**6 + 1
    )
    with pytest.raises(adaspace.NotFound):
        s._decode(s._round_trip(ghost), 1, 2)
    # Nothing was recorded by the rejected requests, and the same stream still answers.
    assert s.stats().recorded_samples == 1
    assert s.nearest([0.5, 0.5]).k == 1
    assert s._stream is stream
    s.delete()


def test_malformed_session_id_is_invalid_argument(real_client):
    with pytest.raises(adaspace.InvalidArgument):
        real_client.session("not-a-uuid")


def test_unknown_session_is_not_found_everywhere(real_client):
    ghost = "00000000-0000-4000-8000-000000000000"
    with pytest.raises(adaspace.NotFound) as ei:
        real_client.session(ghost)
    assert ei.value.code == grpc.StatusCode.NOT_FOUND and ei.value.message
    with pytest.raises(adaspace.NotFound):
        real_client.delete(ghost)
    gone = real_client.create_session([0.0], [1.0], 7)
    gone.delete()
    s = adaspace.Session(real_client, gone.info)  # a fresh handle on the deleted session
    for call in (lambda: s.nearest([0.5]), s.adapt, s.action_set, s.stats):
        with pytest.raises(adaspace.NotFound):
            call()
    with pytest.raises(adaspace.NotFound):
        w = s.watch()
        w.next(timeout=30)


# -- security --------------------------------------------------------------------------


def test_bearer_token_auth(start_server, tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text("py-s3cret\n")
    server = start_server(tmp_path / "auth-data", args=["--auth-token-file", str(token_file)])
    with adaspace.Client(server.target) as c:
        with pytest.raises(adaspace.Unauthenticated):
            c.list_sessions()
    with adaspace.Client(server.target, token="wrong") as c:
        with pytest.raises(adaspace.Unauthenticated):
            c.create_session([0.0], [1.0], 7)
    with adaspace.Client(server.target, token="py-s3cret") as c:
        s = c.create_session([0.0], [1.0], 7)
        assert s.nearest([0.5]).k == 1
        with adaspace.Client(server.target, token="wrong") as bad:
            h = adaspace.Session(bad, s.info)
            with pytest.raises(adaspace.Unauthenticated):
                h.nearest([0.5])


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl CLI not installed")
def test_tls_with_a_root_certificate(start_server, tmp_path):
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
         "-keyout", str(key), "-out", str(cert), "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True, capture_output=True,
    )
    server = start_server(tmp_path / "tls-data", args=["--tls-cert", str(cert), "--tls-key", str(key)])
    with adaspace.Client(server.target, tls=str(cert)) as c:
        s = c.create_session([0.0], [1.0], 7)
        assert s.nearest([0.5]).k == 1
    with adaspace.Client(server.target, timeout=5) as c:  # plaintext to a TLS port
        with pytest.raises(adaspace.Unavailable):
            c.list_sessions()


# -- gymnasium -------------------------------------------------------------------------


def test_gym_wrapper_snaps_actions_onto_the_set(real_client):
    gym = pytest.importorskip("gymnasium")
    from adaspace.gym import ActionMapper, SnapToActionSet, session_from_box

    env = SnapToActionSet(gym.make("Pendulum-v1"), real_client, 15, adaptation="manual")
    try:
        points = set(env.session.action_set().points[:, 0].astype(np.float32).tolist())
        env.reset(seed=0)
        for t in range(20):
            _, _, _, _, info = env.step(np.array([np.sin(t)], dtype=np.float32) * 2)
            assert info["adaspace_version"] == 1
            assert float(env.mapper.last.actions[0, 0, 0]) in points
        assert env.session.stats().recorded_samples == 20
    finally:
        env.close()  # deletes the session it created (tests/test_gym.py)

    box = gym.spaces.Box(low=-1.0, high=1.0, shape=(2, 2), dtype=np.float32)
    s = session_from_box(real_client, box, 300, adaptation="off")
    assert s.dims == 4
    m = ActionMapper(s, box, record=False)
    a = m(np.zeros((2, 2)))
    assert a.shape == (2, 2) and a.dtype == np.float32 and box.contains(a)
    cands, keys = m.candidates(np.zeros((2, 2)), k=4)
    assert cands.shape == (4, 2, 2) and keys.shape == (4,)
    assert m.map_batch(np.zeros((5, 2, 2))).shape == (5, 2, 2)
    s.delete()


# -- the example and the benchmark keep working ----------------------------------------

HERE = __import__("pathlib").Path(__file__).resolve().parents[1]


def test_pendulum_example_shows_a_swap(real_server, tmp_path):
    pytest.importorskip("gymnasium")
    import sys

    out = subprocess.run(
        [sys.executable, str(HERE / "examples" / "gym_pendulum.py"), "--target", real_server.target,
         "--episodes", "6", "--adapt-every", "1000", "--plot", str(tmp_path / "p.png")],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "swap -> version 2" in out.stdout, out.stdout + "\n--- server log ---\n" + real_server.log_tail()
    # The text states what the set can hold: 15 uniform points top out at 1.75, and the
    # default depth limit (24) at 2 - 4/2^25, never 2.
    assert "the largest 1.75;" in out.stdout and "representable torque is 1.99999988, never 2" in out.stdout
    session_id = out.stdout.split("session ", 1)[1].split(":", 1)[0]
    with adaspace.Client(real_server.target) as client:  # env.close() deleted it
        assert session_id not in {s.id for s in client.list_sessions()}


def test_latency_bench_runs(real_server):
    import json
    import sys

    out = subprocess.run(
        [sys.executable, str(HERE / "bench_latency.py"), "--target", real_server.target,
         "--iters", "50", "--warmup", "5", "--json"],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    names = [r["name"] for r in rows]
    for row in ("nearest B=1 [tcp]", "nearest B=256 [tcp]", "Ping (transport floor) [tcp]"):
        assert row in names, names
    assert {r["transport"] for r in rows} <= {"tcp", "in-process"}
    assert all(r["p50_us"] > 0 for r in rows)


def test_latency_bench_compares_tcp_and_a_unix_socket_in_one_run():
    import json
    import sys

    # No --target: it starts its own server on both transports.
    out = subprocess.run(
        [sys.executable, str(HERE / "bench_latency.py"), "--iters", "50", "--warmup", "5", "--json"],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    rows = {json.loads(line)["name"]: json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")}
    for transport in ("tcp", "unix"):
        for row in ("nearest B=1", "nearest B=256", "Ping (transport floor)"):
            assert rows[f"{row} [{transport}]"]["transport"] == transport


def test_a_local_server_leaves_no_unclosed_file_under_warnings_as_errors(tmp_path):
    # A fresh interpreter with every warning an error: a pipe left for the garbage
    # collector prints "Exception ignored ... ResourceWarning: unclosed file" there.
    script = (
        "import gc, adaspace\n"
        "with adaspace.LocalServer(binary=BINARY, transport='tcp') as server:\n"
        "    with adaspace.Client(server.target) as client:\n"
        "        client.create_session([0.0], [1.0], 3, adaptation='off').nearest([0.5])\n"
        "del server\n"
        "gc.collect()\n"
        "print('done')\n"
    ).replace("BINARY", repr(server_binary()))
    out = subprocess.run(
        [sys.executable, "-X", "dev", "-W", "error", "-c", script],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )
    assert out.returncode == 0 and out.stdout == "done\n", out.stdout + out.stderr
    assert "Warning" not in out.stderr, out.stderr
