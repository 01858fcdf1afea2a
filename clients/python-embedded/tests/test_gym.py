"""The gymnasium helper takes an embedded session where it takes a gRPC one."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from adaspace.gym import ADASPACE_ACTION_KEY, ADASPACE_VERSION_KEY, ActionMapper, SnapToActionSet, box_bounds  # noqa: E402
from adaspace_embedded import Session  # noqa: E402


def test_snap_wrapper_and_mapper_over_an_embedded_session():
    env = gym.make("Pendulum-v1")
    low, high = box_bounds(env.action_space)
    session = Session(low, high, size=31, adaptation="auto", adapt_every=200)
    wrapped = SnapToActionSet(env, session=session)
    wrapped.reset(seed=0)
    points = set(session.action_set().points.ravel().astype(np.float32).tolist())
    versions = set()
    for _ in range(300):
        _, _, terminated, truncated, info = wrapped.step(np.array([1.7], dtype=np.float32))
        versions.add(info[ADASPACE_VERSION_KEY])
        if terminated or truncated:
            wrapped.reset()
    # The first action came from the initial set; 300 recorded steps adapted it.
    assert len(versions) >= 2 or session.stats().adaptations >= 1
    mapper = ActionMapper(session, env.action_space, record=False)
    actions, keys = mapper.candidates([0.0], k=4)
    assert actions.shape == (4, 1) and keys.dtype == np.uint64
    wrapped.close()  # a session it was given is closed, not deleted
    assert float(info[ADASPACE_ACTION_KEY][0]) in points or versions != {1}
