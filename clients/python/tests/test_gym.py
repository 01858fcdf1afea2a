"""The gymnasium wrappers against the REAL server: the executed action in `info`,
sessions deleted on `close()`, the deprecated old name, and the vector wrapper's one
session and one batched round trip per step."""

from __future__ import annotations

import warnings
from typing import Any, List

import numpy as np
import pytest

import adaspace

gym = pytest.importorskip("gymnasium")

from adaspace.gym import (  # noqa: E402
    ADASPACE_ACTION_KEY,
    ADASPACE_KEY_KEY,
    ADASPACE_VERSION_KEY,
    DiscreteActionWrapper,
    SnapToActionSet,
    VectorSnapToActionSet,
)


class Recorder(gym.Wrapper):
    """Under the adaspace wrapper: remembers the actions the env really received."""

    def __init__(self, env: Any):
        super().__init__(env)
        self.received: List[np.ndarray] = []

    def step(self, action: Any):
        self.received.append(np.array(action, copy=True))
        return self.env.step(action)


def pendulum(**kwargs: Any) -> Recorder:
    return Recorder(gym.make("Pendulum-v1", **kwargs))


def test_info_carries_the_executed_action(real_client):
    env = SnapToActionSet(pendulum(), real_client, 15, adaptation="manual")
    try:
        action_set = env.session.action_set()
        key_of = {float(p): int(k) for p, k in zip(action_set.points[:, 0].astype(np.float32), action_set.keys)}
        env.reset(seed=0)
        moved = 0
        for t in range(20):
            proto = np.array([np.sin(t) * 2], dtype=np.float32)
            _, _, _, _, info = env.step(proto)
            executed = info[ADASPACE_ACTION_KEY]
            assert executed.shape == (1,) and executed.dtype == np.float32
            np.testing.assert_array_equal(executed, env.env.received[-1])
            assert float(executed[0]) in key_of and info[ADASPACE_KEY_KEY] == key_of[float(executed[0])]
            assert env.action_space.contains(executed)
            assert info[ADASPACE_VERSION_KEY] == 1
            moved += not np.array_equal(executed, proto)
        assert moved > 0  # the proto-actions were snapped, not passed through
        assert ADASPACE_ACTION_KEY == "adaspace_action"
        assert env.session.stats().recorded_samples == 20
    finally:
        env.close()


def test_close_deletes_the_session_the_wrapper_created(start_server):
    server = start_server()
    with adaspace.Client(server.target, timeout=30) as client:
        wrappers = [SnapToActionSet(gym.make("Pendulum-v1"), client, 7) for _ in range(3)]
        assert len(client.list_sessions()) == 3
        for env in wrappers:
            env.reset(seed=0)
            env.step(env.action_space.sample())
            env.close()
        assert client.list_sessions() == []
        wrappers[0].close()  # idempotent: no NotFound from a second delete

        # A session passed in belongs to the caller: neither deleted nor closed.
        session = client.create_session([-2.0], [2.0], 7)
        env = SnapToActionSet(gym.make("Pendulum-v1"), session=session)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
        assert [s.id for s in client.list_sessions()] == [session.id]
        assert session.nearest([0.0]).k == 1

        kept = SnapToActionSet(gym.make("Pendulum-v1"), client, 7, delete_on_close=False)
        kept.close()
        assert {s.id for s in client.list_sessions()} == {session.id, kept.session.id}

        # Deleted by hand before close(): close() does not fail.
        gone = SnapToActionSet(gym.make("Pendulum-v1"), client, 7)
        gone.session.delete()
        gone.close()


def test_old_name_warns_once_and_still_works(real_client):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = DiscreteActionWrapper(gym.make("Pendulum-v1"), real_client, 7, adaptation="off")
    try:
        deprecations = [w for w in caught if issubclass(w.category, DeprecationWarning)]
        assert len(deprecations) == 1 and "SnapToActionSet" in str(deprecations[0].message)
        assert isinstance(env, SnapToActionSet)
        assert isinstance(env.action_space, gym.spaces.Box)  # not Discrete, whatever the old name said
        env.reset(seed=0)
        assert ADASPACE_ACTION_KEY in env.step(env.action_space.sample())[4]
    finally:
        env.close()


def counting(session: adaspace.Session) -> List[int]:
    """Count the session handle's `nearest` calls (one call = one round trip); returns
    the list of batch sizes sent."""
    batches: List[int] = []
    inner = session.nearest

    def nearest(proto_actions: Any, *args: Any, **kwargs: Any):
        batches.append(int(np.asarray(proto_actions).reshape(-1, session.dims).shape[0]))
        return inner(proto_actions, *args, **kwargs)

    session.nearest = nearest  # type: ignore[method-assign]
    return batches


def test_vector_wrapper_one_session_one_round_trip_per_step(start_server):
    server = start_server()
    with adaspace.Client(server.target, timeout=30) as client:
        venv = gym.vector.SyncVectorEnv([pendulum for _ in range(4)])
        env = VectorSnapToActionSet(venv, client, 15, adaptation="manual")
        assert len(client.list_sessions()) == 1
        assert env.single_action_space == venv.single_action_space  # still Box
        points = set(env.session.action_set().points[:, 0].astype(np.float32).tolist())
        batches = counting(env.session)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for step in range(1, 6):
            _, _, _, _, infos = env.step(rng.uniform(-2, 2, size=(4, 1)).astype(np.float32))
            assert batches == [4] * step  # one round trip per step, all 4 sub-envs in it
            assert env.session.stats().queries == 4 * step
            executed = infos[ADASPACE_ACTION_KEY]
            assert executed.shape == (4, 1) and executed.dtype == np.float32
            assert infos["_" + ADASPACE_ACTION_KEY].all()
            for i, sub in enumerate(venv.envs):
                np.testing.assert_array_equal(executed[i], sub.received[-1])
                assert float(executed[i, 0]) in points
            assert infos[ADASPACE_KEY_KEY].dtype == np.uint64
            assert (infos[ADASPACE_VERSION_KEY] == 1).all()
        env.close()
        env.close()
        assert client.list_sessions() == []


def test_vector_wrapper_skips_sub_envs_being_autoreset(real_client):
    # Episodes of 2 steps: the default next-step autoreset resets every sub-env on step
    # 3 instead of stepping it, so nothing is queried for it and its mask is False.
    venv = gym.vector.SyncVectorEnv([lambda: pendulum(max_episode_steps=2) for _ in range(3)])
    env = VectorSnapToActionSet(venv, real_client, 15, adaptation="manual")
    try:
        batches = counting(env.session)
        env.reset(seed=0)
        action = np.ones((3, 1), dtype=np.float32)
        masks = []
        for _ in range(4):
            infos = env.step(action)[4]
            masks.append(infos["_" + ADASPACE_ACTION_KEY].tolist())
        assert masks == [[True] * 3, [True] * 3, [False] * 3, [True] * 3]
        assert batches == [3, 3, 3]
        assert env.session.stats().recorded_samples == 9
        assert [len(sub.received) for sub in venv.envs] == [3, 3, 3]
    finally:
        env.close()


def test_vector_wrapper_over_async_workers(real_client):
    # The queries happen in this process, so the worker processes need no Client.
    venv = gym.vector.AsyncVectorEnv([lambda: gym.make("Pendulum-v1") for _ in range(2)])
    env = VectorSnapToActionSet(venv, real_client, 15, adaptation="off")
    try:
        batches = counting(env.session)
        env.reset(seed=0)
        infos = env.step(np.full((2, 1), 2.0, dtype=np.float32))[4]
        assert batches == [2]
        np.testing.assert_array_equal(infos[ADASPACE_ACTION_KEY], np.full((2, 1), 1.75, dtype=np.float32))
    finally:
        env.close()
    with pytest.raises(adaspace.NotFound):
        real_client.session(env.session.id)


def test_the_coverage_floor_keeps_large_torques_reachable(real_client):
    # An actor that only ever asks for small torques: with a floor of level 2 the set
    # still offers actions within 4 / 8 of every torque in [-2, 2] after adapting.
    env = SnapToActionSet(gym.make("Pendulum-v1"), real_client, 31, adaptation="manual", min_level=2)
    try:
        assert env.session.info.min_level == 2
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(2000):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-0.05, 0.05, size=(1,)).astype(np.float32))
            if terminated or truncated:
                env.reset()
        assert env.session.adapt().swapped
        points = env.session.action_set().points[:, 0]
        torques = np.linspace(-2.0, 2.0, 401)
        assert np.abs(torques[:, None] - points[None, :]).min(axis=1).max() <= 0.5 + 1e-6
    finally:
        env.close()


def test_sessions_the_helper_creates_update_once_per_adaptation(real_client):
    # The agent-facing default: one tree update per adaptation (10 made trained agents
    # fall); an explicit value still wins, and 0 asks for the server's default (also 1).
    env = SnapToActionSet(gym.make("Pendulum-v1"), real_client, 31, adaptation="manual")
    explicit = SnapToActionSet(gym.make("Pendulum-v1"), real_client, 31, adaptation="manual", max_iterations=4)
    try:
        assert env.session.info.max_iterations == 1
        assert explicit.session.info.max_iterations == 4
        env.reset(seed=0)
        for _ in range(300):
            _, _, terminated, truncated, _ = env.step(np.array([1.5], dtype=np.float32))
            if terminated or truncated:
                env.reset()
        assert len(env.session.adapt().iterations) <= 1
    finally:
        env.close()
        explicit.close()
