"""gymnasium integration: build an adaspace session from a `Box` action space and turn
an agent's continuous proto-actions into the session's discrete actions.

- `session_from_box(client, space, size, ...)`: a session whose box is the space's bounds.
- `ActionMapper(session, space)`: proto-action(s) -> nearest discrete action(s), shaped
  and typed like the space (`mapper(a)`), or the K candidates for a Wolpertinger-style
  critic (`mapper.candidates(a, k)`).
- `SnapToActionSet(env, client, size, ...)`: a `gymnasium.ActionWrapper` that does the
  mapping inside `env.step`, so an unmodified continuous-action agent acts on the
  adaptive discrete set; `info[ADASPACE_ACTION_KEY]` is the action the env executed.
- `VectorSnapToActionSet(vector_env, client, size, ...)`: the same for a gymnasium
  `VectorEnv`, with one session for all sub-environments and one batched `nearest` call
  per step.
- `DiscreteActionWrapper`: the old name of `SnapToActionSet` (deprecated).

Everything here takes any `adaspace.types.SessionProtocol`: a gRPC `Session` or an
embedded one (`adaspace.embedded.Session`, in-process; pass it as `session=`).

Sessions the wrappers create: deleted on `close()`, when the wrapper is garbage-collected
and at interpreter exit (a `weakref.finalize`), and given an idle TTL of
`WRAPPER_IDLE_TTL_SECONDS` on the server (`idle_ttl_seconds=` overrides it, 0 = never)
for the runs that die without running Python's exit handlers. `reach_bounds=True` lets the
set reach the box's bounds (see `session_from_box`).

Only the wrappers need gymnasium installed (`pip install gymnasium`; from a checkout,
`pip install './clients/python[gym]'`); the mapper works with anything that has `low`,
`high`, `shape` and `dtype` like a `Box`.
"""

from __future__ import annotations

import warnings
import weakref
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from .client import Client, Session
from .errors import InvalidArgument, NotFound
from .types import NearestResult, SessionProtocol

__all__ = [
    "ADASPACE_ACTION_KEY",
    "ADASPACE_KEY_KEY",
    "ADASPACE_VERSION_KEY",
    "MAX_DIMS",
    "FULL_SPLIT_MAX_DIMS",
    "WRAPPER_IDLE_TTL_SECONDS",
    "box_bounds",
    "check_action_space",
    "reach_bounds_box",
    "session_from_box",
    "ActionMapper",
    "SnapToActionSet",
    "VectorSnapToActionSet",
    "DiscreteActionWrapper",
]

#: `info` key of the discrete action the environment executed, shaped and typed like the
#: action space (a vector env: (num_envs, *shape), with the usual "_" + key mask). An
#: off-policy learner should store this, not the proto-action it passed to `step`: the
#: reward and next observation belong to the executed action.
ADASPACE_ACTION_KEY = "adaspace_action"
#: `info` key of the executed action's stable key in the session's tree (uint64).
ADASPACE_KEY_KEY = "adaspace_key"
#: `info` key of the action-set version that answered (int): it changes on every swap.
ADASPACE_VERSION_KEY = "adaspace_version"
#: The most action dimensions a session can have (the server's hard limit; its
#: `--max-dims` can lower it, and then the server's refusal names the space too).
#: Above 16 (`FULL_SPLIT_MAX_DIMS`) the session's tree uses the binary "widest" split.
MAX_DIMS = 64
#: The most dimensions of the 2^n ("full") split, and of `reach_bounds`.
FULL_SPLIT_MAX_DIMS = 16
#: The idle TTL (seconds) of the sessions the wrappers create: a run killed without
#: `close()` or exit handlers (SIGKILL, OOM, a lost node) leaves its session for at most
#: this long after its last query. An hour outlasts evaluation pauses and checkpoints.
WRAPPER_IDLE_TTL_SECONDS = 3600

_DESCRIPTION_CHARS = 200


def _describe(space: Any) -> str:
    """The space as its repr, cut short: a message names it without echoing a huge one."""
    text = repr(space)
    return text if len(text) <= _DESCRIPTION_CHARS else text[: _DESCRIPTION_CHARS - 3] + "..."


def check_action_space(space: Any, where: str = "adaspace") -> Tuple[np.ndarray, np.ndarray]:
    """The flat (row-major) low/high of a bounded `Box`-like space of at most `MAX_DIMS`
    dimensions; `InvalidArgument` naming the space otherwise. Nothing is created."""
    if not all(hasattr(space, attr) for attr in ("low", "high", "shape")):
        raise InvalidArgument(f"{where} needs a Box action space (low, high, shape), got {_describe(space)}")
    shape = tuple(space.shape or ())
    dims = int(np.prod(shape)) if shape else 1
    if dims > MAX_DIMS:
        raise InvalidArgument(
            f"{where}: the action space {_describe(space)} has {dims} dimensions; "
            f"a session has at most {MAX_DIMS}"
        )
    low = np.broadcast_to(np.asarray(space.low, dtype=np.float64), shape).ravel()
    high = np.broadcast_to(np.asarray(space.high, dtype=np.float64), shape).ravel()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise InvalidArgument(
            f"{where}: the action space {_describe(space)} is unbounded; discretising it "
            "needs finite low and high on every dimension"
        )
    if not np.all(low < high):
        raise InvalidArgument(f"{where}: the action space {_describe(space)} has low >= high on some dimension")
    return low, high


def box_bounds(space: Any) -> Tuple[np.ndarray, np.ndarray]:
    """Flat (row-major) low/high of a `Box`-like space; the box must be bounded."""
    return check_action_space(space, "box_bounds")


def _full_tree_points(dims: int, level: int) -> int:
    """Points of the full tree down to `level`: the uniform set levels 0..level."""
    return sum(2 ** (dims * lvl) for lvl in range(level + 1))


def reach_bounds_box(low: Any, high: Any, level: int) -> Tuple[np.ndarray, np.ndarray]:
    """The box whose level-`level` cell centres' outermost coordinates are `low` and
    `high`: each axis widened by the factor 1 / (1 - 2**-level) around its middle.

    A session's points are cell centres, so over the action box itself the outermost
    point of level L sits half a level-L cell inside each bound (1 - 2**-L of the
    half-width: 0.875 at L = 3). Over this box those centres land on the bounds; points
    of deeper levels that fall outside the action box are clipped onto it by the mapper.
    """
    if isinstance(level, bool) or int(level) < 1:
        raise InvalidArgument(f"reach_bounds: the level must be at least 1 (level 0 is the box's centre); got {level!r}")
    lo = np.asarray(low, dtype=np.float64)
    hi = np.asarray(high, dtype=np.float64)
    half_widening = (hi - lo) / 2.0 * (1.0 / (1.0 - 2.0 ** -int(level)) - 1.0)
    return lo - half_widening, hi + half_widening


def _reach_level(reach_bounds: Union[bool, int], dims: int, size: int, min_level: int) -> int:
    """Which level's outer centres land on the bounds: an explicit level, else the
    coverage floor (never pruned, so the bounds stay reachable after every adaptation),
    else the deepest level the initial uniform set holds completely."""
    if not isinstance(reach_bounds, bool):
        return int(reach_bounds)
    if min_level > 0:
        return min_level
    level = 0
    while _full_tree_points(dims, level + 1) <= size:
        level += 1
    if level == 0:
        raise InvalidArgument(
            f"reach_bounds: {size} points in {dims} dimensions hold no complete level below "
            f"the root (that needs {_full_tree_points(dims, 1)}); the bounds cannot be reached"
        )
    return level


def session_from_box(
    client: Client, space: Any, size: int, *, reach_bounds: Union[bool, int] = False, **kwargs: Any
) -> Session:
    """Create a session over `space`'s bounds with `size` discrete actions.

    `kwargs` go to `Client.create_session` (error_fn, adaptation, adapt_every, warmup,
    preset_samples, name, max_iterations, holdout_fraction, min_level, expansion, split,
    idle_ttl_seconds). For an agent, `min_level` is the setting that keeps every control
    reachable: the adapted set then never leaves a region of the box without actions.
    `max_iterations` is 1 unless given (one tree update per adaptation, the thesis's
    schedule and the server's default: more made trained agents fall). A
    multi-dimensional Box of shape S becomes a session of prod(S) dims, flattened
    row-major. The space is checked (`check_action_space`) before anything is created.

    `reach_bounds`: the points are cell centres, so a set over the box itself cannot
    reach its bounds (Pendulum-v1, 31 points: at most 1.875 of 2). True creates the
    session over a box widened so that one level's outermost centres land exactly on the
    bounds (`reach_bounds_box`): the coverage floor's level when `min_level` is set (the
    bounds then stay reachable after every adaptation), else the deepest level the
    initial set holds completely; an int chooses the level. The session's box is then
    the widened one (`session.low/high`); actions outside the space are clipped onto it
    by `ActionMapper`. What changes in the tree's geometry: every cell is wider by the
    factor 1 / (1 - 2**-L) (L = 3: 8/7), so each level's resolution is coarser by that
    factor, and the cells of deeper levels in the margin collapse onto the bounds.
    """
    low, high = check_action_space(space, "session_from_box")
    if reach_bounds is not False:
        split = kwargs.get("split")
        if split == "widest" or (split is None and low.size > FULL_SPLIT_MAX_DIMS):
            # A binary level halves one axis, so no level puts every axis's outer
            # centres on the bounds: the widening is the 2^n split's only.
            raise InvalidArgument(
                f"reach_bounds needs the full split (at most {FULL_SPLIT_MAX_DIMS} dimensions); "
                f"this session of {low.size} dimensions would use split 'widest'"
            )
        level = _reach_level(reach_bounds, low.size, int(size), int(kwargs.get("min_level") or 0))
        low, high = reach_bounds_box(low, high, level)
    # One tree update per adaptation, stated rather than left to the server (whose
    # default is the same) so an older server behaves the same: for an agent acting
    # through the set, up to 10 made trained agents fall (reference agent,
    # multi-cart-pole; docs/results.md, "When does adapting pay").
    kwargs.setdefault("max_iterations", 1)
    return client.create_session(low, high, size, **kwargs)


class ActionMapper:
    """Maps proto-actions to the nearest discrete actions of a session.

    `space` (optional) gives the output shape/dtype and clipping bounds; without it
    actions come back flat float32. `record` says whether queries feed adaptation (turn
    it off for evaluation rollouts). `last` holds the last `NearestResult` (keys,
    distances, version) for logging.
    """

    def __init__(self, session: SessionProtocol, space: Any = None, record: bool = True):
        self.session = session
        self.space = space
        self.record = record
        self.last: Optional[NearestResult] = None
        if space is not None:
            n = int(np.prod(space.shape)) if space.shape else 1
            if n != session.dims:
                raise InvalidArgument(f"space has {n} dims but session {session.id} has {session.dims}")
            self._shape: Tuple[int, ...] = tuple(space.shape)
            self._dtype = np.dtype(space.dtype)
            self._low, self._high = box_bounds(space)
        else:
            self._shape = (session.dims,)
            self._dtype = np.dtype(np.float32)
            self._low = self._high = None  # type: ignore[assignment]

    def _query(self, proto_actions: Any, k: int, record: Optional[bool]) -> NearestResult:
        x = np.asarray(proto_actions, dtype=np.float32).reshape(-1, self.session.dims)
        self.last = self.session.nearest(x, k=k, record=self.record if record is None else record)
        return self.last

    def _shape_out(self, actions: np.ndarray, lead: Tuple[int, ...]) -> np.ndarray:
        if self._low is not None:
            # float32 rounding on the wire can land a hair outside the box; gymnasium's
            # `contains` (and some envs' asserts) would then reject the action.
            actions = np.clip(actions, self._low.astype(np.float32), self._high.astype(np.float32))
        return actions.astype(self._dtype, copy=False).reshape(*lead, *self._shape)

    def __call__(self, proto_action: Any, record: Optional[bool] = None) -> np.ndarray:
        """The nearest discrete action to one proto-action, shaped like the space."""
        result = self._query(proto_action, 1, record)
        if result.actions.shape[0] != 1:
            raise InvalidArgument(f"expected one proto-action, got {result.actions.shape[0]}")
        return self._shape_out(result.actions[0, 0], ())

    def map_batch(self, proto_actions: Any, record: Optional[bool] = None) -> np.ndarray:
        """The nearest discrete action for each row of a (B, *shape) batch: (B, *shape)."""
        result = self._query(proto_actions, 1, record)
        return self._shape_out(result.actions[:, 0], (result.actions.shape[0],))

    def candidates(self, proto_action: Any, k: int, record: Optional[bool] = None) -> Tuple[np.ndarray, np.ndarray]:
        """The k nearest discrete actions to one proto-action: ((K, *shape) actions, (K,)
        keys), nearest first. K < k when the set holds fewer points."""
        result = self._query(proto_action, k, record)
        return self._shape_out(result.actions[0], (result.k,)), result.keys[0]


def _open_session(
    wrapper: str, space: Any, client: Optional[Client], size: Optional[int], session: Optional[SessionProtocol], kwargs: Dict[str, Any]
) -> Tuple[SessionProtocol, bool]:
    """The wrapper's session and whether the wrapper created it (and so owns it). The
    space and the arguments are checked before anything is created."""
    check_action_space(space, wrapper)
    if session is not None:
        if kwargs or size is not None:
            raise InvalidArgument(f"{wrapper}: size= and session options only apply when it creates the session")
        return session, False
    if client is None or size is None:
        raise InvalidArgument(f"{wrapper}: pass session=, or client= and size= to create one")
    kwargs = dict(kwargs)
    kwargs.setdefault("idle_ttl_seconds", WRAPPER_IDLE_TTL_SECONDS)
    try:
        return session_from_box(client, space, size, **kwargs), True
    except InvalidArgument as exc:
        # The server's refusal (a --max-dims below MAX_DIMS, a floor too deep for the
        # size) says which field; this says which space it was about.
        raise InvalidArgument(f"{wrapper} over {_describe(space)}: {exc}") from None


def _delete_abandoned(session: SessionProtocol) -> None:
    """The finalizer of a wrapper dropped without `close()`: delete its session. Best
    effort, since it may run at interpreter exit, after the client was closed or with
    the server gone; the session's idle TTL covers those cases."""
    try:
        session.delete()
    except Exception:  # noqa: BLE001 - nothing can be raised to anyone from a finalizer
        pass


class _SessionOwner:
    """close() semantics shared by the wrappers: a session the wrapper created is deleted
    on the server (otherwise every run leaves one behind, and they pile up on disk until
    the server's session limit refuses new ones); a session passed in belongs to the
    caller and is left alone, handle included. A created session is also deleted when
    the wrapper is garbage-collected or the interpreter exits without `close()`."""

    session: SessionProtocol
    delete_on_close: bool
    _owns_session: bool
    _session_released: bool = False
    _finalizer: Optional[weakref.finalize] = None

    def _adopt_session(self, session: SessionProtocol, owns: bool, delete_on_close: Optional[bool]) -> None:
        self.session, self._owns_session = session, owns
        self.delete_on_close = owns if delete_on_close is None else bool(delete_on_close)
        if owns and self.delete_on_close:
            # The callback holds the session, never the wrapper, or it would keep the
            # wrapper alive for ever.
            self._finalizer = weakref.finalize(self, _delete_abandoned, session)

    def _release_session(self) -> None:
        if self._session_released:
            return
        self._session_released = True
        if self._finalizer is not None:
            self._finalizer.detach()
        if not self._owns_session:
            return
        if self.delete_on_close:
            try:
                self.session.delete()
            except NotFound:  # deleted already (by hand, or by another client): same result
                pass
        else:
            self.session.close()


try:
    import gymnasium as _gymnasium
except ImportError:  # the wrappers are the only part that needs gymnasium
    _gymnasium = None  # type: ignore[assignment]

_INSTALL_GYMNASIUM = "pip install gymnasium (from a checkout: pip install './clients/python[gym]')"


def _check_box(wrapper: str, space: Any) -> None:
    if not isinstance(space, _gymnasium.spaces.Box):
        raise InvalidArgument(f"{wrapper} needs a Box action space, got {_describe(space)}")


if _gymnasium is not None:

    class SnapToActionSet(_gymnasium.ActionWrapper, _gymnasium.utils.RecordConstructorArgs, _SessionOwner):
        """Snap each continuous action passed to `step` onto the session's adaptive
        discrete set; the action space stays the env's `Box`.

        Named for what it does: gymnasium's own `DiscretizeAction` replaces the action
        space with `Discrete(n)` (the agent picks an index on a fixed grid), whereas here
        the agent keeps emitting continuous proto-actions and the set they snap to
        adapts on the server to where they fall. An agent that wants the set itself
        (e.g. a Wolpertinger critic over `mapper.candidates`) uses `self.mapper`.

        Creates a session over the env's `Box` (`client=`, `size=` and
        `session_from_box` options, `reach_bounds=` included), or uses `session=`.
        `step`'s `info` gains `ADASPACE_ACTION_KEY` (the executed action, shaped and
        typed like the space: what an off-policy learner should store),
        `ADASPACE_KEY_KEY` and `ADASPACE_VERSION_KEY`. `close()` deletes a session the
        wrapper created (`delete_on_close=False` keeps it) and never one it was given;
        so does garbage collection or the interpreter's exit without `close()`. A
        created session's idle TTL is `WRAPPER_IDLE_TTL_SECONDS` unless
        `idle_ttl_seconds=` says otherwise. `record=False` queries without feeding
        adaptation (evaluation rollouts).

        The constructor's arguments are recorded (gymnasium's `RecordConstructorArgs`),
        so `env.spec` recreates the wrapper (`check_env` does): with `client=` the new
        wrapper creates its own session, with `session=` it shares that one.
        """

        def __init__(
            self,
            env: Any,
            client: Optional[Client] = None,
            size: Optional[int] = None,
            *,
            session: Optional[SessionProtocol] = None,
            record: bool = True,
            delete_on_close: Optional[bool] = None,
            **session_kwargs: Any,
        ):
            # Not deep-copied: the client and session are handles on a live connection.
            _gymnasium.utils.RecordConstructorArgs.__init__(
                self,
                _disable_deepcopy=True,
                client=client,
                size=size,
                session=session,
                record=record,
                delete_on_close=delete_on_close,
                **session_kwargs,
            )
            _gymnasium.ActionWrapper.__init__(self, env)
            name = type(self).__name__
            _check_box(name, env.action_space)
            self._adopt_session(
                *_open_session(name, env.action_space, client, size, session, session_kwargs), delete_on_close
            )
            try:
                self.mapper = ActionMapper(self.session, env.action_space, record=record)
            except BaseException:
                self._release_session()
                raise

        def action(self, action: Any) -> np.ndarray:
            """The nearest discrete action of the current set, shaped like the space."""
            return self.mapper(action)

        def step(self, action: Any) -> Tuple[Any, Any, bool, bool, Dict[str, Any]]:
            executed = self.action(action)
            obs, reward, terminated, truncated, info = self.env.step(executed)
            last = self.mapper.last
            assert last is not None  # set by the query just made
            info = dict(info)
            # A copy: the env (or a later wrapper) may modify the array it was given.
            info[ADASPACE_ACTION_KEY] = np.array(executed, copy=True)
            info[ADASPACE_KEY_KEY] = int(last.keys[0, 0])
            info[ADASPACE_VERSION_KEY] = last.version
            return obs, reward, terminated, truncated, info

        def close(self) -> None:
            """Close the env, then delete the session if this wrapper created it
            (idempotent)."""
            try:
                super().close()
            finally:
                self._release_session()

    class DiscreteActionWrapper(SnapToActionSet):
        """Deprecated: the old name of `SnapToActionSet`. The name suggested a `Discrete`
        action space (gymnasium's `DiscretizeAction`), which this never returned."""

        def __init__(self, *args: Any, **kwargs: Any):
            warnings.warn(
                "adaspace.gym.DiscreteActionWrapper is deprecated: use SnapToActionSet "
                "(same arguments; the action space stays Box, it is not gymnasium's Discrete)",
                DeprecationWarning,
                stacklevel=2,
            )
            super().__init__(*args, **kwargs)

else:

    class SnapToActionSet:  # type: ignore[no-redef]
        """Placeholder: needs gymnasium (`pip install gymnasium`)."""

        def __init__(self, *args: Any, **kwargs: Any):
            raise ImportError(f"adaspace.gym.SnapToActionSet needs gymnasium: {_INSTALL_GYMNASIUM}")

    DiscreteActionWrapper = SnapToActionSet  # type: ignore[misc,assignment]


if _gymnasium is not None and hasattr(_gymnasium.vector, "VectorActionWrapper"):

    class VectorSnapToActionSet(_gymnasium.vector.VectorActionWrapper, _SessionOwner):
        """`SnapToActionSet` for a gymnasium (>= 1.0) `VectorEnv`: one session shared by
        all sub-environments and ONE batched `nearest` call per `step`.

        Wrapping each sub-env in `SnapToActionSet` instead would make one session and one
        round trip per sub-env per step, and the sets would adapt separately to a
        fraction of the experience each. The single and batched action spaces stay the
        env's `Box`.

        `infos` (gymnasium's dict of arrays) gain `ADASPACE_ACTION_KEY` ((num_envs,
        *shape), the executed actions), `ADASPACE_KEY_KEY` ((num_envs,) uint64) and
        `ADASPACE_VERSION_KEY` ((num_envs,) int64), each with its `"_" + key` mask. In
        the default next-step autoreset mode a sub-env that ended on the previous step
        is reset rather than stepped: its proto-action is neither queried nor recorded
        (as with `SnapToActionSet` on that sub-env, whose step is not called) and its mask
        entry is False. `close()` as in `SnapToActionSet`.
        """

        def __init__(
            self,
            env: Any,
            client: Optional[Client] = None,
            size: Optional[int] = None,
            *,
            session: Optional[SessionProtocol] = None,
            record: bool = True,
            delete_on_close: Optional[bool] = None,
            **session_kwargs: Any,
        ):
            super().__init__(env)
            name = type(self).__name__
            space = env.single_action_space
            _check_box(name, space)
            self._adopt_session(*_open_session(name, space, client, size, session, session_kwargs), delete_on_close)
            try:
                self.mapper = ActionMapper(self.session, space, record=record)
            except BaseException:
                self._release_session()
                raise
            mode = env.metadata.get("autoreset_mode")
            # gymnasium 1.0 has no autoreset_mode and always resets on the next step.
            self._next_step_autoreset = mode is None or getattr(mode, "value", mode) == "NextStep"
            self._resetting = np.zeros(env.num_envs, dtype=np.bool_)
            self._stepping = np.ones(env.num_envs, dtype=np.bool_)

        def reset(self, *, seed: Any = None, options: Optional[Dict[str, Any]] = None) -> Tuple[Any, Dict[str, Any]]:
            obs, infos = self.env.reset(seed=seed, options=options)
            mask = (options or {}).get("reset_mask")
            if mask is None:
                self._resetting[:] = False
            else:
                self._resetting[np.asarray(mask, dtype=np.bool_)] = False
            return obs, infos

        def actions(self, actions: Any) -> np.ndarray:
            """(num_envs, *shape) proto-actions -> the executed discrete actions, with one
            batched query for the sub-envs that step. Rows of sub-envs being reset are
            ignored by the env; they get the proto-action clipped into the box."""
            space = self.single_action_space
            proto = np.asarray(actions).reshape(self.num_envs, *space.shape)
            self._stepping = ~self._resetting if self._next_step_autoreset else np.ones(self.num_envs, dtype=np.bool_)
            executed = np.clip(proto, space.low, space.high).astype(space.dtype)
            if self._stepping.any():
                executed[self._stepping] = self.mapper.map_batch(proto[self._stepping])
            return executed

        def step(self, actions: Any) -> Tuple[Any, Any, Any, Any, Dict[str, Any]]:
            executed = self.actions(actions)
            obs, rewards, terminations, truncations, infos = self.env.step(executed)
            stepping = self._stepping
            n = self.num_envs
            infos = dict(infos)
            shown = np.zeros_like(executed)
            shown[stepping] = executed[stepping]
            keys = np.zeros(n, dtype=np.uint64)
            versions = np.zeros(n, dtype=np.int64)
            if stepping.any():
                last = self.mapper.last
                assert last is not None  # set by the query in actions()
                keys[stepping] = last.keys[:, 0]
                versions[stepping] = last.version
            for key, value in ((ADASPACE_ACTION_KEY, shown), (ADASPACE_KEY_KEY, keys), (ADASPACE_VERSION_KEY, versions)):
                infos[key] = value
                infos["_" + key] = stepping.copy()
            if self._next_step_autoreset:
                self._resetting = np.logical_or(terminations, truncations)
            return obs, rewards, terminations, truncations, infos

        def close(self, **kwargs: Any) -> None:
            """Close the vector env, then delete the session if this wrapper created it
            (idempotent)."""
            try:
                super().close(**kwargs)
            finally:
                self._release_session()

else:

    class VectorSnapToActionSet:  # type: ignore[no-redef]
        """Placeholder: needs gymnasium >= 1.0 (`pip install 'gymnasium>=1.0'`)."""

        def __init__(self, *args: Any, **kwargs: Any):
            raise ImportError(
                "adaspace.gym.VectorSnapToActionSet needs gymnasium >= 1.0: pip install 'gymnasium>=1.0' "
                "(from a checkout: pip install './clients/python[gym]')"
            )
