"""The gymnasium conventions of the wrappers, against the REAL server: `check_env` and the
spec round trip, sessions that go away with a dropped wrapper or an exiting process, the
idle TTL of the sessions they create, bad action spaces refused before anything is
created, the option that lets a set reach the box's bounds, and install hints that name
a command that works."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import adaspace

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from adaspace.gym import (  # noqa: E402
    ADASPACE_ACTION_KEY,
    MAX_DIMS,
    WRAPPER_IDLE_TTL_SECONDS,
    SnapToActionSet,
    VectorSnapToActionSet,
    reach_bounds_box,
)

CLIENT_SRC = Path(adaspace.__file__).resolve().parents[1]


def session_ids(client: adaspace.Client) -> set:
    return {s.id for s in client.list_sessions()}


@pytest.fixture
def client(start_server):
    server = start_server()
    with adaspace.Client(server.target, timeout=30) as c:
        yield c


def test_check_env_passes_and_the_spec_recreates_the_wrapper(client):
    env = SnapToActionSet(gym.make("Pendulum-v1"), client, 15, adaptation="manual")
    try:
        def warned(target: Any) -> set:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                check_env(target, skip_render_check=True)
            # Said of any wrapped env (check_env recommends checking the raw one).
            return {str(w.message) for w in caught if "different from the unwrapped version" not in str(w.message)}

        # The wrapper adds no warning to those of the env it wraps (Pendulum's bounds
        # are not [-1, 1], which check_env mentions for both).
        assert warned(env) <= warned(env.unwrapped)
        # The close check recreated the wrapper from the spec and closed it: its own
        # session came and went; the original's is still there.
        assert session_ids(client) == {env.session.id}
        spec = env.spec
        assert spec is not None and spec.additional_wrappers[-1].name == "SnapToActionSet"
        assert spec.additional_wrappers[-1].kwargs["size"] == 15
        again = spec.make()
        try:
            assert isinstance(again, SnapToActionSet) and again.session.id != env.session.id
            assert again.session.info.size == 15 and again.session.info.adaptation == "manual"
        finally:
            again.close()
        # An outer wrapper's spec deep-copies this one's arguments, the client included.
        outer = gym.wrappers.RescaleAction(env, -1.0, 1.0)
        assert outer.spec is not None
        assert [w.name for w in outer.spec.additional_wrappers][-2:] == ["SnapToActionSet", "RescaleAction"]
    finally:
        env.close()
    assert session_ids(client) == set()


MUJOCO_TASKS = ["InvertedPendulum-v5", "Hopper-v5"]


@pytest.mark.parametrize("task", MUJOCO_TASKS)
def test_check_env_passes_on_mujoco_tasks(client, task):
    pytest.importorskip("mujoco")
    env = SnapToActionSet(gym.make(task), client, 73 if task == "Hopper-v5" else 15)
    try:
        check_env(env, skip_render_check=True)
        env.reset(seed=0)
        info = env.step(env.action_space.sample())[4]
        assert env.action_space.contains(info[ADASPACE_ACTION_KEY])
    finally:
        env.close()
    assert session_ids(client) == set()


def test_check_env_failing_leaves_no_session(client):
    class NotRecreatable(gym.Wrapper):
        """A wrapper without RecordConstructorArgs: the spec cannot remake it."""

    env = SnapToActionSet(NotRecreatable(gym.make("Pendulum-v1")), client, 15)
    with pytest.raises(ValueError, match="RecordConstructorArgs"):
        check_env(env, skip_render_check=True)
    del env
    gc.collect()
    assert session_ids(client) == set()


def test_a_dropped_wrapper_deletes_its_session(client):
    env = SnapToActionSet(gym.make("Pendulum-v1"), client, 15)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    venv = VectorSnapToActionSet(gym.make_vec("Pendulum-v1", num_envs=2), client, 15)
    kept = SnapToActionSet(gym.make("Pendulum-v1"), client, 15, delete_on_close=False)
    given = client.create_session([-2.0], [2.0], 7)
    borrowing = SnapToActionSet(gym.make("Pendulum-v1"), session=given)
    assert len(session_ids(client)) == 4
    kept_id = kept.session.id
    del env, venv, kept, borrowing
    gc.collect()
    # The two the wrappers owned are gone; the kept one and the caller's stay.
    assert session_ids(client) == {kept_id, given.id}
    assert given.nearest([0.0]).k == 1


def test_a_process_that_exits_without_close_leaves_no_session(start_server):
    server = start_server()
    script = textwrap.dedent(
        f"""
        import gymnasium as gym
        import adaspace
        from adaspace.gym import SnapToActionSet, VectorSnapToActionSet

        client = adaspace.Client({server.target!r}, timeout=30)
        env = SnapToActionSet(gym.make("Pendulum-v1"), client, 15)
        envs = VectorSnapToActionSet(gym.make_vec("Pendulum-v1", num_envs=2), client, 15)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        print(len(client.list_sessions()), flush=True)
        # No close(): the interpreter exits with both wrappers alive.
        """
    )
    environment = dict(os.environ, PYTHONPATH=str(CLIENT_SRC))
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=environment
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["2"]
    with adaspace.Client(server.target, timeout=30) as client:
        assert client.list_sessions() == []


def test_wrapper_sessions_carry_an_idle_ttl(client):
    default = SnapToActionSet(gym.make("Pendulum-v1"), client, 15)
    never = SnapToActionSet(gym.make("Pendulum-v1"), client, 15, idle_ttl_seconds=0)
    vector = VectorSnapToActionSet(gym.make_vec("Pendulum-v1", num_envs=2), client, 15, idle_ttl_seconds=60)
    try:
        assert WRAPPER_IDLE_TTL_SECONDS == 3600
        assert default.session.info.idle_ttl_seconds == WRAPPER_IDLE_TTL_SECONDS
        assert default.session.refresh().idle_ttl_seconds == WRAPPER_IDLE_TTL_SECONDS
        assert never.session.info.idle_ttl_seconds == 0
        assert vector.session.info.idle_ttl_seconds == 60
    finally:
        for env in (default, never, vector):
            env.close()


class ConstantEnv(gym.Env):
    """An env whose action space is whatever the test gives it."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, action_space: Any):
        self.action_space = action_space

    def reset(self, *, seed: Any = None, options: Any = None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action: Any):
        return np.zeros(1, np.float32), 0.0, False, False, {}


BAD_SPACES = {
    "discrete": (gym.spaces.Discrete(5), "needs a Box action space, got Discrete(5)"),
    "dict": (gym.spaces.Dict({"a": gym.spaces.Box(-1, 1, (1,))}), "needs a Box action space, got Dict("),
    "unbounded": (gym.spaces.Box(-np.inf, np.inf, (2,), np.float32), "is unbounded"),
    "half-bounded": (gym.spaces.Box(np.array([-1.0, 0.0]), np.array([1.0, np.inf]), dtype=np.float64), "is unbounded"),
    "too many dims": (gym.spaces.Box(-0.4, 0.4, (65,), np.float32), f"has 65 dimensions; a session has at most {MAX_DIMS}"),
}


@pytest.mark.parametrize("name", sorted(BAD_SPACES))
def test_bad_action_spaces_are_refused_before_any_session(client, name):
    space, message = BAD_SPACES[name]
    with pytest.raises(adaspace.InvalidArgument) as caught:
        SnapToActionSet(ConstantEnv(space), client, 15)
    assert message in str(caught.value)
    if isinstance(space, gym.spaces.Box):
        assert repr(space)[:40] in str(caught.value)  # names the space
        vector = gym.vector.SyncVectorEnv([lambda: ConstantEnv(space)])
        with pytest.raises(adaspace.InvalidArgument, match=message.split(";")[0].replace("(", r"\(")):
            VectorSnapToActionSet(vector, client, 15)
    assert client.list_sessions() == []


def test_a_server_refusal_names_the_space_and_leaves_nothing(client):
    # A floor deeper than the size holds: the server refuses; the message says which space.
    with pytest.raises(adaspace.InvalidArgument) as caught:
        SnapToActionSet(gym.make("Pendulum-v1"), client, 7, min_level=4)
    assert "SnapToActionSet over Box(-2.0, 2.0, (1,), float32)" in str(caught.value)
    assert "min_level" in str(caught.value)
    assert client.list_sessions() == []


def executed(env: Any, proto: Any) -> np.ndarray:
    return env.step(np.asarray(proto, dtype=np.float32))[4][ADASPACE_ACTION_KEY]


def test_the_set_reaches_the_bounds_only_with_reach_bounds(client):
    inside = SnapToActionSet(gym.make("Pendulum-v1"), client, 31, adaptation="off")
    reach = SnapToActionSet(gym.make("Pendulum-v1"), client, 31, adaptation="off", reach_bounds=True)
    box3 = ConstantEnv(gym.spaces.Box(-1.0, 1.0, (3,), np.float32))
    hopper_like = SnapToActionSet(box3, client, 585, adaptation="off")
    hopper_reach = SnapToActionSet(ConstantEnv(box3.action_space), client, 585, adaptation="off", reach_bounds=True)
    try:
        for env in (inside, reach, hopper_like, hopper_reach):
            env.reset(seed=0)
        # The points are cell centres: over the box itself the finest level's outermost
        # centre is half a cell inside each bound.
        assert executed(inside, [2.0])[0] == pytest.approx(1.875)
        assert executed(inside, [-2.0])[0] == pytest.approx(-1.875)
        np.testing.assert_allclose(executed(hopper_like, [5.0, 5.0, 5.0]), [0.875] * 3)
        # Over the widened box those centres land on the bounds; nothing leaves the box.
        assert executed(reach, [2.0])[0] == 2.0 and executed(reach, [-2.0])[0] == -2.0
        np.testing.assert_array_equal(executed(hopper_reach, [5.0, 5.0, 5.0]), [1.0] * 3)
        np.testing.assert_array_equal(executed(hopper_reach, [-1.0, 1.0, -1.0]), [-1.0, 1.0, -1.0])
        # The widening: level 4 (31 points in 1-D) by 16/15, level 3 (585 in 3-D) by 8/7.
        np.testing.assert_allclose(reach.session.high, [2.0 * 16 / 15])
        np.testing.assert_allclose(hopper_reach.session.low, [-8 / 7] * 3)
        points = reach.session.action_set().points[:, 0]
        assert np.isclose(points, 2.0).sum() == 1 and np.isclose(points, -2.0).sum() == 1
        for _ in range(50):
            assert reach.action_space.contains(executed(reach, reach.action_space.sample() * 1.5))
    finally:
        for env in (inside, reach, hopper_like, hopper_reach):
            env.close()


def test_reach_bounds_aligns_the_coverage_floor(client):
    # With a floor, its level is the one aligned: never pruned, so the bounds stay
    # reachable after adapting to actions that never go near them.
    env = SnapToActionSet(gym.make("Pendulum-v1"), client, 31, adaptation="manual", min_level=2, reach_bounds=True)
    try:
        np.testing.assert_allclose(env.session.high, [2.0 * 4 / 3])
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(500):
            executed(env, rng.uniform(-0.05, 0.05, size=1))
        assert env.session.adapt().swapped
        assert executed(env, [2.0])[0] == 2.0 and executed(env, [-2.0])[0] == -2.0
    finally:
        env.close()


def test_reach_bounds_box_and_its_refusals(client):
    low, high = reach_bounds_box([-1.0, 0.0], [1.0, 4.0], 1)
    np.testing.assert_allclose(low, [-2.0, -2.0])  # level 1: twice as wide
    np.testing.assert_allclose(high, [2.0, 6.0])
    with pytest.raises(adaspace.InvalidArgument, match="at least 1"):
        reach_bounds_box([-1.0], [1.0], 0)
    with pytest.raises(adaspace.InvalidArgument, match="no complete level below the root"):
        SnapToActionSet(ConstantEnv(gym.spaces.Box(-1.0, 1.0, (3,), np.float32)), client, 8, reach_bounds=True)
    assert client.list_sessions() == []


def test_a_hand_written_agent_loop_through_gymnasiums_wrappers(client):
    # What an off-the-shelf continuous agent sees (Stable-Baselines3 needs PyTorch, not
    # affordable in CI): actions in [-1, 1] through RescaleAction, episode statistics on
    # top, a deterministic tanh actor, and a replay buffer of the executed actions.
    snap = SnapToActionSet(gym.make("Pendulum-v1", max_episode_steps=40), client, 31, reach_bounds=True)
    env = gym.wrappers.RecordEpisodeStatistics(gym.wrappers.RescaleAction(snap, -1.0, 1.0))
    weights = np.array([[-3.0, 0.5, -1.0]])
    points = set(snap.session.action_set().points[:, 0].clip(-2.0, 2.0).astype(np.float32).tolist())
    buffer = []
    try:
        obs, _ = env.reset(seed=0)
        episodes = 0
        while episodes < 2:
            action = np.tanh(weights @ obs).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            executed = info[ADASPACE_ACTION_KEY]
            assert float(executed[0]) in points  # a point of the set, in the env's units
            buffer.append((executed, reward))
            if terminated or truncated:
                assert info["episode"]["l"] == 40
                episodes += 1
                obs, _ = env.reset()
        assert len(buffer) == 80
        # A saturated actor reaches the bounds: +1 -> 2.0 N m, -1 -> -2.0.
        assert executed_through(env, 1.0) == 2.0 and executed_through(env, -1.0) == -2.0
    finally:
        env.close()
    assert client.list_sessions() == []


def executed_through(env: Any, action: float) -> float:
    return float(env.step(np.array([action], dtype=np.float32))[4][ADASPACE_ACTION_KEY][0])


def test_without_gymnasium_the_message_names_a_command_that_works():
    script = textwrap.dedent(
        """
        import sys
        sys.modules["gymnasium"] = None  # as if not installed
        from adaspace.gym import SnapToActionSet, VectorSnapToActionSet
        for wrapper in (SnapToActionSet, VectorSnapToActionSet):
            try:
                wrapper(None)
            except ImportError as exc:
                print(exc)
        """
    )
    environment = dict(os.environ, PYTHONPATH=str(CLIENT_SRC))
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, env=environment)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 2
    assert "pip install gymnasium" in lines[0] and "pip install 'gymnasium>=1.0'" in lines[1]
    for line in lines:
        assert "adaspace[" not in line  # nothing named adaspace is on a package registry
        assert "pip install './clients/python[gym]'" in line
