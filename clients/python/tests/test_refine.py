"""The refinement's step count through the Python client against the real server: it
round-trips, update_policy keeps or changes it, and a value over the limit is refused
with the server's message and changes nothing."""

from __future__ import annotations

import pytest

import adaspace


def test_refine_steps_round_trip_and_update_policy_keeps_them(real_client):
    s = real_client.create_session([0.0, 0.0], [1.0, 1.0], 85, adaptation="manual")
    assert s.info.refine_steps == 1
    s.update_policy(warmup=3)
    assert (s.info.warmup, s.info.refine_steps) == (3, 1)
    s.update_policy(refine_steps=0)
    assert s.info.refine_steps == 0
    assert real_client.session(s.id).info.refine_steps == 0
    s.delete()
    t = real_client.create_session([0.0], [1.0], 63, refine_steps=5)
    assert t.info.refine_steps == 5
    t.delete()


def test_refine_steps_over_the_limit_are_invalid_argument_and_change_nothing(real_client):
    before = {i.id for i in real_client.list_sessions()}
    message = "policy.refine_steps must be in 0..=64, got 65"
    with pytest.raises(adaspace.InvalidArgument) as ei:
        real_client.create_session([0.0], [1.0], 63, refine_steps=65)
    assert ei.value.message == message
    assert {i.id for i in real_client.list_sessions()} == before
    s = real_client.create_session([0.0], [1.0], 63, refine_steps=3)
    with pytest.raises(adaspace.InvalidArgument) as ei:
        s.update_policy(refine_steps=65)
    assert ei.value.message == message
    assert s.refresh().refine_steps == 3
    s.delete()
