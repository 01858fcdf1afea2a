"""The embedded session gives the server's answers: for the same spec, policy and
samples, the same points, keys, versions, reports and counters, through queries,
manual and automatic adaptation, preset samples and the policy fields. Both run the one
session engine (crates/adaspace-session); what this compares end to end is everything
around it that is written twice: the gRPC conversions and the server's validation on one
side, the PyO3 bindings on the other.

Samples reach the adapt driver in buffer order, which the held-out split depends on.
The buffer is the server's (8 shards, the writer's hint rotated per recorded call), and
a fresh server's first stream starts its hint where a fresh embedded session does, so
each test uses one gRPC handle on a fresh server."""

from __future__ import annotations

import time

import numpy as np
import pytest

from adaspace_embedded import Session as Embedded


def same_answer(a, b):
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_array_equal(a.distances, b.distances)
    assert (a.version, a.k, a.k_truncated) == (b.version, b.k, b.k_truncated)
    assert a.actions.dtype == b.actions.dtype and a.keys.dtype == b.keys.dtype
    assert a.distances.dtype == b.distances.dtype


def same_set(grpc_session, embedded):
    a, b = grpc_session.action_set(), embedded.action_set()
    assert (a.version, a.dims) == (b.version, b.dims)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.keys, b.keys)
    np.testing.assert_array_equal(a.levels, b.levels)
    assert a.points.dtype == b.points.dtype and a.levels.dtype == b.levels.dtype


REPORT_FIELDS = (
    "samples", "mean_error_before", "mean_error_after", "size_before", "size_after", "pruned",
    "expanded", "swapped", "stop_reason", "version_before", "version_after",
)
STATS_FIELDS = (
    "queries", "recorded_samples", "buffer_fill", "buffer_capacity", "adaptations", "swaps",
    "refused_swaps", "last_mean_error", "best_mean_error", "version", "points",
    "resolution_p50", "reach_p50",
)


def same_report(a, b):
    assert {f: getattr(a, f) for f in REPORT_FIELDS} == {f: getattr(b, f) for f in REPORT_FIELDS}
    assert [(i.iteration, i.size, i.pruned, i.expanded, i.changed, i.sample_mean_error) for i in a.iterations] == [
        (i.iteration, i.size, i.pruned, i.expanded, i.changed, i.sample_mean_error) for i in b.iterations
    ]


def same_stats(a, b):
    assert {f: getattr(a, f) for f in STATS_FIELDS} == {f: getattr(b, f) for f in STATS_FIELDS}


def both(client, **spec):
    return client.create_session(**spec), Embedded(**spec)


def drifting(rng, dims, rounds, rows):
    """Per round, a narrow cluster that moves across the box: every round adapts."""
    for r in range(rounds):
        centre = -1.5 + 3.0 * r / max(rounds - 1, 1)
        yield np.clip(rng.normal(centre, 0.2, size=(rows, dims)), -2, 2).astype(np.float32)


@pytest.mark.parametrize(
    "dims,size,k,error_fn",
    [(1, 255, 25, "square"), (2, 341, 8, "direct"), (3, 585, 5, "sqrt")],
)
def test_manual_adaptation_matches_the_server(client, dims, size, k, error_fn):
    spec = dict(low=[-2.0] * dims, high=[2.0] * dims, size=size, error_fn=error_fn, adaptation="manual")
    remote, local = both(client, **spec)
    rng = np.random.default_rng(dims)
    same_set(remote, local)
    swaps = 0
    for batch in drifting(rng, dims, rounds=4, rows=3000):
        # One recorded batch per round: the whole round lands in one shard on both.
        same_answer(remote.nearest(batch, k=k), local.nearest(batch, k=k))
        a, b = remote.adapt(), local.adapt()
        same_report(a, b)
        swaps += a.swapped
        same_set(remote, local)
        probe = rng.uniform(-2.5, 2.5, size=(64, dims)).astype(np.float32)
        same_answer(remote.nearest(probe, k=k, record=False), local.nearest(probe, k=k, record=False))
    assert swaps >= 2, "the samples were meant to move the set"
    same_stats(remote.stats(), local.stats())
    local.close()


def test_preset_samples_and_warmup_match_the_server(client):
    rng = np.random.default_rng(7)
    preset = rng.normal(0.5, 0.3, size=(4000, 2)).astype(np.float32)
    remote, local = both(
        client, low=[-1, -1], high=[1, 1], size=341, preset_samples=preset, adaptation="manual", warmup=500
    )
    same_set(remote, local)
    batch = rng.normal(-0.5, 0.2, size=(2500, 2)).astype(np.float32)
    same_answer(remote.nearest(batch, k=3), local.nearest(batch, k=3))
    same_stats(remote.stats(), local.stats())  # 500 warm-up rows counted, not buffered
    same_report(remote.adapt(max_iterations=3), local.adapt(max_iterations=3))
    same_set(remote, local)
    local.close()


def wait_for_adaptations(session, n, timeout=120.0):
    deadline = time.monotonic() + timeout
    while session.stats().adaptations < n:
        assert time.monotonic() < deadline, f"no {n} adaptations within {timeout} s"
        time.sleep(0.01)


def test_automatic_adaptation_matches_the_server(client):
    remote, local = both(client, low=[0.0], high=[1.0], size=127, adaptation="auto", adapt_every=2000)
    rng = np.random.default_rng(3)
    for i, batch in enumerate(drifting(rng, 1, rounds=3, rows=2500)):
        batch = (batch + 2) / 4  # into [0, 1]
        same_answer(remote.nearest(batch, k=4), local.nearest(batch, k=4))
        # Past adapt_every: each worker adapts on its own. The counter moves before the
        # swap is published, so a manual adapt() is the barrier: queued behind the
        # automatic one, it finds the buffer already taken.
        for s in (remote, local):
            wait_for_adaptations(s, i + 1)
            assert s.adapt().samples == 0
        same_set(remote, local)
    assert local.stats().swaps >= 1
    same_stats(remote.stats(), local.stats())
    local.close()


def test_policy_changes_match_the_server(client):
    remote, local = both(client, low=[-1.0], high=[1.0], size=63, adaptation="off")
    rng = np.random.default_rng(11)
    batch = rng.normal(0.4, 0.05, size=(1500, 1)).astype(np.float32)
    same_answer(remote.nearest(batch, k=2), local.nearest(batch, k=2))  # off: nothing kept
    for s in (remote, local):
        s.update_policy(adaptation="manual", max_iterations=4)
    a, b = remote.refresh(), local.refresh()
    assert (a.adaptation, a.adapt_every, a.warmup, a.max_iterations) == (
        b.adaptation, b.adapt_every, b.warmup, b.max_iterations,
    )
    same_answer(remote.nearest(batch, k=2), local.nearest(batch, k=2))
    same_report(remote.adapt(), local.adapt())
    same_set(remote, local)
    same_stats(remote.stats(), local.stats())
    local.close()


@pytest.mark.parametrize(
    "holdout_fraction,min_level,expansion",
    [(0.0, 2, "thesis"), (0.5, 0, "demand"), (0.2, 3, "demand")],
)
def test_the_held_out_and_floor_policy_fields_match_the_server(client, holdout_fraction, min_level, expansion):
    spec = dict(
        low=[-2.0], high=[2.0], size=255, adaptation="manual", max_iterations=10,
        holdout_fraction=holdout_fraction, min_level=min_level, expansion=expansion,
    )
    remote, local = both(client, **spec)
    rng = np.random.default_rng(min_level)
    for batch in drifting(rng, 1, rounds=3, rows=4000):
        same_answer(remote.nearest(batch, k=5), local.nearest(batch, k=5))
        a, b = remote.adapt(), local.adapt()
        same_report(a, b)
        # `raw`: the proto message over gRPC, the native report's dict embedded.
        held = ("holdout_samples", "holdout_error_before", "holdout_error_after")
        assert [getattr(a.raw, f) for f in held] == [b.raw[f] for f in held]
        assert a.raw.holdout_samples == (int(4000 * holdout_fraction) if holdout_fraction else 0)
        same_set(remote, local)
    # Raising the floor live grows its levels at once: a new version on both.
    for s in (remote, local):
        s.update_policy(min_level=4)
    # The floor is completed by the worker; a manual adapt() (no samples) waits for it.
    assert remote.adapt().samples == local.adapt().samples == 0
    same_set(remote, local)
    assert np.sum(local.action_set().levels <= 4) == 31
    same_stats(remote.stats(), local.stats())
    local.close()
