"""The scheduled mode and decayed statistics in the embedded mode: validated as the
server validates them (the same messages, nothing changed), reported in the policy, and
a scheduled session's stats say why it adapted or skipped."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import adaspace
from adaspace_embedded import Session


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"min_interval": 99}, "min_interval must be in 100..=1000000000000 samples, got 99"),
        ({"min_interval": 600, "max_interval": 550}, "max_interval = 550 must not be below min_interval = 600"),
        ({"decay_half_life": 0.0}, "decay_half_life must be in [1, 1000000000000] samples, got 0"),
        ({"decay_half_life": math.nan}, "decay_half_life must be in [1, 1000000000000] samples, got NaN"),
    ],
)
def test_bad_schedules_and_half_lives_are_refused_and_change_nothing(kwargs, message):
    with pytest.raises(adaspace.InvalidArgument) as ei:
        Session([0.0], [1.0], 63, adaptation="scheduled", **kwargs)
    assert ei.value.message == message
    with Session([0.0], [1.0], 63, adaptation="scheduled", min_interval=700) as s:
        with pytest.raises(adaspace.InvalidArgument) as ei:
            s.update_policy(**kwargs)
        assert ei.value.message == message
        p = s.policy
        assert (p["min_interval"], p["max_interval"], p["decay_half_life"]) == (700, 70_000, None)


def test_a_scheduled_session_adapts_skips_and_says_why():
    with Session([0.0, 0.0], [1.0, 1.0], 85, adaptation="scheduled", min_interval=1000, decay_half_life=1000.0) as s:
        assert s.policy["decay_half_life"] == 1000.0
        rng = np.random.default_rng(6)
        seen = []
        for _ in range(200):
            before = s.stats()
            for _ in range(4):
                s.nearest(rng.normal(0.3, 0.05, size=(250, 2)).clip(0, 1).astype(np.float32), k=8)
            # Wait (bounded) for the thread to make the check these samples are due for.
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                st = s.stats()
                if st.adaptations + st.skipped_adaptations > before.adaptations + before.skipped_adaptations:
                    break
                time.sleep(0.005)
            seen.append(st.last_schedule_decision)
            if st.skipped_adaptations >= 2:
                break
        assert seen[0] == "no_baseline"
        assert seen[-1] == "stable", seen
        s.update_policy(decay_half_life="off")
        assert s.policy["decay_half_life"] is None
