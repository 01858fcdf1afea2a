"""Safe adaptation through the Python client against the real server: the held-out
fraction, the coverage floor and the expansion mode round-trip, are validated with the
server's precise messages, and do what they promise (a refused swap on noise, a floor that
keeps the box covered)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import adaspace


def test_the_new_policy_fields_round_trip_and_default(real_client):
    s = real_client.create_session([0.0], [1.0], 63, adaptation="manual")
    assert (s.info.holdout_fraction, s.info.min_level, s.info.expansion) == (0.2, 0, "demand")
    s.delete()
    s = real_client.create_session(
        [0.0], [1.0], 63, adaptation="manual", holdout_fraction=0.0, min_level=3, expansion="thesis"
    )
    assert (s.info.holdout_fraction, s.info.min_level, s.info.expansion) == (0.0, 3, "thesis")
    # update_policy keeps what it is not given, and changes what it is.
    s.update_policy(adaptation="auto")
    assert (s.info.holdout_fraction, s.info.min_level, s.info.expansion) == (0.0, 3, "thesis")
    s.update_policy(holdout_fraction=0.5, min_level=1, expansion="demand")
    assert (s.info.holdout_fraction, s.info.min_level, s.info.expansion) == (0.5, 1, "demand")
    assert real_client.session(s.id).info.min_level == 1
    s.delete()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"holdout_fraction": 0.95}, "holdout_fraction must be in [0, 0.9], got 0.95"),
        ({"holdout_fraction": -0.1}, "holdout_fraction must be in [0, 0.9], got -0.1"),
        ({"holdout_fraction": math.nan}, "holdout_fraction must be in [0, 0.9], got NaN"),
        (
            {"min_level": 6},
            "min_level = 6 keeps the full tree of levels 0..=6, 127 points, which does not fit in size = 63",
        ),
        ({"min_level": 30}, "min_level = 30 must not exceed max_depth = 24"),
    ],
)
def test_bad_policy_fields_are_invalid_argument_and_create_nothing(real_client, kwargs, message):
    before = {i.id for i in real_client.list_sessions()}
    with pytest.raises(adaspace.InvalidArgument) as ei:
        real_client.create_session([0.0], [1.0], 63, **kwargs)
    assert ei.value.message == message
    assert {i.id for i in real_client.list_sessions()} == before
    s = real_client.create_session([0.0], [1.0], 63, adaptation="manual")
    with pytest.raises(adaspace.InvalidArgument) as ei:
        s.update_policy(**kwargs)
    assert ei.value.message == message
    assert (s.refresh().holdout_fraction, s.info.min_level) == (0.2, 0)
    s.delete()


def test_an_unknown_expansion_is_refused_before_any_call(real_client):
    with pytest.raises(adaspace.InvalidArgument, match="expansion must be one of"):
        real_client.create_session([0.0], [1.0], 63, expansion="greedy")


def test_noise_is_refused_and_the_report_says_why(real_client):
    s = real_client.create_session([0.0, 0.0], [1.0, 1.0], 341, error_fn="direct", adaptation="manual")
    before = s.action_set()
    rng = np.random.default_rng(3)
    for rows in np.split(rng.uniform(size=(5000, 2)), 10):
        s.nearest(rows, k=1)
    report = s.adapt()
    assert (report.swapped, report.stop_reason) == (False, "not_better"), report
    assert report.holdout_samples == 1000
    assert report.holdout_error_after == report.holdout_error_before
    assert any(it.changed and it.holdout_mean_error is not None for it in report.iterations)
    assert s.stats().refused_swaps == 1
    np.testing.assert_array_equal(s.action_set().keys, before.keys)
    s.delete()


def test_the_floor_keeps_the_box_covered_under_a_narrow_peak(real_client):
    s = real_client.create_session([-2.0], [2.0], 63, adaptation="manual", min_level=3)
    rng = np.random.default_rng(11)
    for rows in np.split(rng.uniform(0.79, 0.81, size=(5000, 1)), 10):
        s.nearest(rows, k=1)
    assert s.adapt().swapped
    aset = s.action_set()
    assert len(aset) == 63 and int((aset.levels <= 3).sum()) == 15
    # Every point of the box is within 1/16 of its width of an action.
    grid = np.linspace(-2.0, 2.0, 4001)
    nearest = np.abs(grid[:, None] - aset.points[:, 0][None, :]).min(axis=1)
    assert nearest.max() <= 4.0 / 16 + 1e-9
    s.delete()
