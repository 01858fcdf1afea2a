"""A 17-D session (Humanoid-v5's action dimensions, past the 2^n split's 16) served end
to end by the real server with its default flags: created with the binary split the
dims default to, queried, adapted, the server restarted, queried again, every answer
checked against a brute-force scan of the session's own action set; and the split's
refusals (a split the dims cannot use, a floor that does not fit, dims past the
limit), each naming the field and the limit with nothing created."""

from __future__ import annotations

import numpy as np
import pytest

import adaspace

DIMS = 17
LOW, HIGH = -0.4 * np.ones(DIMS), 0.4 * np.ones(DIMS)


def brute_force(action_set, queries, k):
    """Keys and unit-cube distances of each query's k nearest points, by distance then
    point index (the order the server answers in)."""
    width = HIGH - LOW
    points = (action_set.points - LOW) / width
    unit = (queries.astype(np.float32).astype(np.float64) - LOW) / width
    keys, dists = [], []
    for q in unit:
        d = np.sqrt(((points - q) ** 2).sum(axis=1))
        order = np.argsort(d, kind="stable")[:k]
        keys.append(action_set.keys[order])
        dists.append(d[order])
    return np.array(keys), np.array(dists)


def check_exact(session, queries, k=8):
    got = session.nearest(queries, k=k, record=False)
    want_keys, want_dists = brute_force(session.action_set(), queries, k)
    np.testing.assert_array_equal(got.keys, want_keys)
    np.testing.assert_allclose(got.distances, want_dists, rtol=1e-5, atol=1e-6)
    assert got.actions.shape == (len(queries), k, DIMS)


def test_a_17_dim_session_is_served_end_to_end_and_exact_across_a_restart(start_server, tmp_path):
    rng = np.random.default_rng(17)
    data = tmp_path / "high-dims"
    queries = rng.uniform(LOW, HIGH, size=(64, DIMS))
    near = np.clip(rng.normal(0.1, 0.05, size=(64, DIMS)), LOW, HIGH)
    server = start_server(data)
    with adaspace.Client(server.target, timeout=60) as c:
        s = c.create_session(LOW, HIGH, 2000, adaptation="manual", name="humanoid")
        assert (s.info.dims, s.info.split, s.info.points) == (DIMS, "widest", 1023)
        check_exact(s, queries)
        samples = np.clip(rng.normal(0.1, 0.05, size=(20_000, DIMS)), LOW, HIGH).astype(np.float32)
        for batch in np.array_split(samples, 20):
            s.nearest(batch, k=1)
        report = s.adapt(max_iterations=3)
        assert report.swapped and report.version_after == 2
        assert report.mean_error_after < report.mean_error_before
        assert s.refresh().points == 2000
        check_exact(s, near)
        check_exact(s, queries)
        with pytest.raises(adaspace.InvalidArgument, match="split = full cannot change"):
            s.update_policy(split="full")
        assert s.refresh().version == 2
        assert s.update_policy(adaptation="auto").split == "widest"
        before = s.action_set()
    assert server.stop() == 0

    server2 = start_server(data)
    with adaspace.Client(server2.target, timeout=60) as c:
        s2 = c.session(s.id)
        assert (s2.info.split, s2.info.version, s2.info.points) == ("widest", 2, 2000)
        after = s2.action_set()
        np.testing.assert_array_equal(after.keys, before.keys)
        np.testing.assert_array_equal(after.points, before.points)
        check_exact(s2, near)
        check_exact(s2, queries)


REFUSED = [
    (dict(low=np.zeros(65), high=np.ones(65), size=100), r"dims must be in 1\.\.=64, got 65"),
    (dict(low=LOW, high=HIGH, size=100, split="full"), "split = full supports dims up to 16, got dims = 17"),
    (
        dict(low=LOW, high=HIGH, size=254, min_level=7),
        r"min_level = 7 keeps the full tree of levels 0\.\.=7, 255 points, which does not fit in size = 254",
    ),
    (
        dict(low=LOW, high=HIGH, size=100, expansion="thesis"),
        "split = widest supports expansion = demand only, got expansion = thesis",
    ),
    (
        dict(low=[0.0, 0.0], high=[1.0, 1.0], size=30, split="widest", min_level=4),
        r"min_level = 4 keeps the full tree of levels 0\.\.=4, 31 points, which does not fit in size = 30",
    ),
]


@pytest.mark.parametrize("spec,message", REFUSED, ids=[m[:40] for _, m in REFUSED])
def test_what_a_split_cannot_serve_is_refused_naming_the_field_and_nothing_is_created(real_client, spec, message):
    before = len(real_client.list_sessions())
    with pytest.raises(adaspace.InvalidArgument, match=message):
        real_client.create_session(**spec)
    assert len(real_client.list_sessions()) == before


def test_64_dims_are_served_and_a_lower_max_dims_refuses_past_it(start_server, tmp_path):
    server = start_server(tmp_path / "max-dims-20", args=("--max-dims", "20"))
    with adaspace.Client(server.target, timeout=60) as c:
        with pytest.raises(adaspace.InvalidArgument, match=r"dims must be in 1\.\.=20, got 21"):
            c.create_session(np.zeros(21), np.ones(21), 100)
        assert c.create_session(np.zeros(20), np.ones(20), 100).info.split == "widest"
    default = start_server(tmp_path / "default-flags")
    with adaspace.Client(default.target, timeout=60) as c:
        s = c.create_session(np.zeros(64), np.ones(64), 200)
        assert (s.info.dims, s.info.split, s.info.points) == (64, "widest", 127)
        r = s.nearest(np.full(64, 0.3), k=3)
        assert r.actions.shape == (1, 3, 64)
