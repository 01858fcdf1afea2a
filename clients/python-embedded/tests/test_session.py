"""The embedded session's own behaviour: the issue-10 policy fields reach the core
(coverage floor, thesis mode, no validation), numpy in place, result types."""

from __future__ import annotations

import numpy as np

import adaspace
from adaspace_embedded import Session


def test_the_coverage_floor_keeps_levels_0_to_3_after_adapting_to_a_peak():
    s = Session(low=[0.0], high=[1.0], size=255, adaptation="manual", min_level=3, holdout_fraction=0.0)
    s.nearest(np.random.default_rng(0).normal(0.9, 0.005, size=(20_000, 1)).astype(np.float32))
    assert s.adapt().swapped
    levels = s.action_set().levels
    assert np.sum(levels <= 3) == 15  # every node of levels 0..3 is still there
    assert len(levels) == 255
    grid = np.linspace(0, 1, 1001, dtype=np.float32).reshape(-1, 1)
    assert float(s.nearest(grid, record=False).distances.max()) <= 1 / 16 + 1e-6
    s.close()


def test_results_are_the_grpc_clients_types_and_dtypes():
    s = Session(low=[-2.0, 0.0], high=[2.0, 1.0], size=85)
    r = s.nearest(np.zeros((3, 2), dtype=np.float32), k=5)
    assert isinstance(r, adaspace.NearestResult)
    assert r.actions.shape == (3, 5, 2) and r.actions.dtype == np.float32
    assert r.keys.dtype == np.uint64 and r.distances.dtype == np.float32
    assert r.best.shape == (3, 2)
    one = s.nearest([0.1, 0.2], k=2)
    assert one.actions.shape == (1, 2, 2)
    # float64 and non-contiguous inputs answer as their float32 values would.
    x64 = np.array([[0.123456789, 0.987654321]] * 2)[:, ::-1][:, ::-1]
    np.testing.assert_array_equal(s.nearest(x64, k=3).keys, s.nearest(x64.astype(np.float32), k=3).keys)
    assert isinstance(s.action_set(), adaspace.ActionSet)
    assert isinstance(s.stats(), adaspace.SessionStats)
    assert isinstance(s.info, adaspace.SessionInfo) and s.info.points == 85 and s.dims == 2
    s.update_policy(adaptation="manual")
    assert isinstance(s.adapt(), adaspace.AdaptReport)
    s.close()


def test_thesis_mode_and_no_validation_reach_the_driver():
    rng = np.random.default_rng(4)
    samples = rng.normal(0.3, 0.05, size=(5000, 1)).astype(np.float32)
    reports = {}
    for expansion in ("demand", "thesis"):
        s = Session(low=[0.0], high=[1.0], size=255, adaptation="manual", expansion=expansion, holdout_fraction=0.0)
        s.nearest(samples)
        reports[expansion] = (s.adapt(max_iterations=1), s.action_set())
        s.close()
    demand, thesis = reports["demand"], reports["thesis"]
    # Without validation the whole batch is adapted on; the thesis mode may shrink the set,
    # the demand mode keeps k.
    assert demand[0].size_after == 255
    assert not np.array_equal(demand[1].keys, thesis[1].keys)
