"""The gymnasium helper takes an embedded session where it takes a gRPC one."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from adaspace.gym import (  # noqa: E402
    ADASPACE_ACTION_KEY,
    ADASPACE_KEY_KEY,
    ADASPACE_VERSION_KEY,
    ActionMapper,
    SnapToActionSet,
    box_bounds,
)
from adaspace_embedded import Session  # noqa: E402


def test_snap_wrapper_and_mapper_over_an_embedded_session():
    env = gym.make("Pendulum-v1")
    low, high = box_bounds(env.action_space)
    session = Session(low, high, size=31, adaptation="auto", adapt_every=200)
    wrapped = SnapToActionSet(env, session=session)
    wrapped.reset(seed=0)
    initial = session.action_set()
    _, _, _, _, info = wrapped.step(np.array([1.7], dtype=np.float32))
    assert info[ADASPACE_VERSION_KEY] == 1
    i = int(np.flatnonzero(initial.keys == info[ADASPACE_KEY_KEY])[0])
    assert info[ADASPACE_ACTION_KEY][0] == np.float32(initial.points[i, 0])
    before = abs(float(info[ADASPACE_ACTION_KEY][0]) - 1.7)
    for _ in range(299):
        _, _, terminated, truncated, info = wrapped.step(np.array([1.7], dtype=np.float32))
        if terminated or truncated:
            wrapped.reset()
    # The wrapper's steps were recorded and crossed adapt_every; a manual adapt() waits
    # for the automatic one (queued behind it), so the set has adapted by now.
    session.adapt()
    assert session.stats().adaptations >= 1
    _, _, _, _, info = wrapped.step(np.array([1.7], dtype=np.float32))
    assert info[ADASPACE_VERSION_KEY] > 1
    assert abs(float(info[ADASPACE_ACTION_KEY][0]) - 1.7) < before
    mapper = ActionMapper(session, env.action_space, record=False)
    actions, keys = mapper.candidates([0.0], k=4)
    assert actions.shape == (4, 1) and keys.dtype == np.uint64
    wrapped.close()  # a session it was given is the caller's: left open
    assert session.nearest([0.0], record=False).version > 1
    session.close()
