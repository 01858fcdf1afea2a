"""The scheduled mode and decayed statistics through the Python client against the real
server: the fields round-trip, bad values are refused with the server's messages and
change nothing, and a scheduled session's stats say why it adapted or skipped."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import adaspace


def test_the_schedule_fields_round_trip_and_update_policy_keeps_them(real_client):
    s = real_client.create_session(
        [0.0, 0.0], [1.0, 1.0], 85, adaptation="scheduled", min_interval=500, decay_half_life=2500.0
    )
    assert (s.info.adaptation, s.info.min_interval, s.info.max_interval) == ("scheduled", 500, 50_000)
    assert s.info.decay_half_life == 2500.0
    s.update_policy(max_interval=4000)
    assert (s.info.min_interval, s.info.max_interval, s.info.decay_half_life) == (500, 4000, 2500.0)
    s.update_policy(decay_half_life="off")
    assert s.info.decay_half_life is None
    assert real_client.session(s.id).info.max_interval == 4000
    s.delete()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"min_interval": 99}, "min_interval must be in 100..=1000000000000 samples, got 99"),
        ({"min_interval": 600, "max_interval": 550}, "max_interval = 550 must not be below min_interval = 600"),
        ({"decay_half_life": 0.0}, "decay_half_life must be in [1, 1000000000000] samples, got 0"),
        ({"decay_half_life": math.nan}, "decay_half_life must be in [1, 1000000000000] samples, got NaN"),
    ],
)
def test_bad_schedules_and_half_lives_are_invalid_argument_and_change_nothing(real_client, kwargs, message):
    before = {i.id for i in real_client.list_sessions()}
    with pytest.raises(adaspace.InvalidArgument) as ei:
        real_client.create_session([0.0], [1.0], 63, adaptation="scheduled", **kwargs)
    assert ei.value.message == message
    assert {i.id for i in real_client.list_sessions()} == before
    s = real_client.create_session([0.0], [1.0], 63, adaptation="scheduled", min_interval=700)
    with pytest.raises(adaspace.InvalidArgument) as ei:
        s.update_policy(**kwargs)
    assert ei.value.message == message
    info = s.refresh()
    assert (info.min_interval, info.max_interval, info.decay_half_life) == (700, 70_000, None)
    s.delete()


def test_a_scheduled_session_reports_why_it_adapted(real_client):
    s = real_client.create_session([0.0, 0.0], [1.0, 1.0], 85, adaptation="scheduled", min_interval=1000)
    assert s.stats().last_schedule_decision == "none"
    rng = np.random.default_rng(5)
    for _ in range(4):
        s.nearest(rng.normal(0.3, 0.05, size=(250, 2)).clip(0, 1), k=8)
    # The first check adapts (no baseline yet); the worker runs it in the background.
    deadline = time.monotonic() + 60
    while s.stats().adaptations == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    stats = s.stats()
    assert stats.adaptations == 1
    assert stats.last_schedule_decision == "no_baseline"
    s.delete()
