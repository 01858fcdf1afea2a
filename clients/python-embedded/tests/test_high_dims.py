"""A 17-D session (Humanoid-v5's action dimensions, past the 2^n split's 16) served end
to end in process: created with the binary split the dims default to, queried, adapted,
closed and reopened from its file, queried again, every answer checked against a
brute-force scan of the session's own action set."""

from __future__ import annotations

import numpy as np
import pytest

import adaspace
from adaspace_embedded import Session

DIMS = 17
LOW, HIGH = -0.4 * np.ones(DIMS), 0.4 * np.ones(DIMS)


def brute_force(action_set, queries, k):
    """Keys and unit-cube distances of each query's k nearest points, by distance then
    point index (the order the session answers in)."""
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


def test_a_17_dim_session_is_served_end_to_end_and_exact_across_a_reopen(tmp_path):
    rng = np.random.default_rng(17)
    path = tmp_path / "humanoid.session"
    queries = rng.uniform(LOW, HIGH, size=(64, DIMS))
    with Session(LOW, HIGH, size=2000, adaptation="manual", path=path) as s:
        assert (s.info.dims, s.info.split, s.policy["split"]) == (DIMS, "widest", "widest")
        # The binary split's initial tree: full to the largest height within k.
        assert s.info.points == 1023
        check_exact(s, queries)
        samples = np.clip(rng.normal(0.1, 0.05, size=(20_000, DIMS)), LOW, HIGH).astype(np.float32)
        for batch in np.array_split(samples, 20):
            s.nearest(batch, k=1)
        report = s.adapt(max_iterations=3)
        assert report.swapped and report.version_after == 2
        assert report.mean_error_after < report.mean_error_before
        # The binary split keeps the size exactly k.
        assert s.refresh().points == 2000
        near = np.clip(rng.normal(0.1, 0.05, size=(64, DIMS)), LOW, HIGH)
        check_exact(s, near)
        check_exact(s, queries)
        with pytest.raises(adaspace.InvalidArgument, match="split = full cannot change"):
            s.update_policy(split="full")
        assert s.update_policy(adaptation="auto", split="widest").split == "widest"
        want = s.action_set()
    with Session.open(path) as again:
        assert (again.info.split, again.info.version, again.info.points) == ("widest", 2, 2000)
        got = again.action_set()
        np.testing.assert_array_equal(got.keys, want.keys)
        np.testing.assert_array_equal(got.points, want.points)
        check_exact(again, near)
        check_exact(again, queries)


def test_64_dims_is_the_limit_and_each_split_refuses_what_it_cannot_serve():
    with Session(np.zeros(64), np.ones(64), size=200) as s:
        assert (s.info.dims, s.info.split, s.info.points) == (64, "widest", 127)
        assert s.nearest(np.full(64, 0.3), k=3).k == 3
    with pytest.raises(adaspace.InvalidArgument, match=r"dims must be in 1\.\.=64, got 65"):
        Session(np.zeros(65), np.ones(65), size=200)
    with pytest.raises(adaspace.InvalidArgument, match="split = full supports dims up to 16, got dims = 17"):
        Session(LOW, HIGH, size=200, split="full")
    # The floor's full tree under the binary split: levels 0..=7 are 255 points.
    with pytest.raises(adaspace.InvalidArgument, match="min_level = 7 keeps the full tree of levels 0..=7, 255 points"):
        Session(LOW, HIGH, size=254, min_level=7)
    with Session(LOW, HIGH, size=255, min_level=7) as s:
        assert s.info.points == 255
    # Below 17 dims the binary split is a choice.
    with Session([0.0, 0.0], [1.0, 1.0], size=20, split="widest") as s:
        assert (s.info.split, s.info.points) == ("widest", 15)
