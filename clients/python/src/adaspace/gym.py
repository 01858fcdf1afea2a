"""gymnasium integration: build an adaspace session from a `Box` action space and turn
an agent's continuous proto-actions into the session's discrete actions.

- `session_from_box(client, space, size, ...)`: a session whose box is the space's bounds.
- `ActionMapper(session, space)`: proto-action(s) -> nearest discrete action(s), shaped
  and typed like the space (`mapper(a)`), or the K candidates for a Wolpertinger-style
  critic (`mapper.candidates(a, k)`).
- `DiscreteActionWrapper(env, client, size, ...)`: a `gymnasium.ActionWrapper` that does
  the mapping inside `env.step`, so an unmodified continuous-action agent acts on the
  adaptive discrete set.

Only the wrapper needs gymnasium installed (`pip install 'adaspace[gym]'`); the mapper
works with anything that has `low`, `high`, `shape` and `dtype` like a `Box`.
"""

from __future__ import annotations

from typing import Any, Optional, Tuple

import numpy as np

from .client import Client, Session
from .errors import InvalidArgument
from .types import NearestResult

__all__ = ["box_bounds", "session_from_box", "ActionMapper", "DiscreteActionWrapper"]


def box_bounds(space: Any) -> Tuple[np.ndarray, np.ndarray]:
    """Flat (row-major) low/high of a `Box`-like space; the box must be bounded."""
    low = np.broadcast_to(np.asarray(space.low, dtype=np.float64), space.shape).ravel()
    high = np.broadcast_to(np.asarray(space.high, dtype=np.float64), space.shape).ravel()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise InvalidArgument(
            "the action space must be bounded (finite low/high) to discretise it; "
            f"got low={space.low}, high={space.high}"
        )
    return low, high


def session_from_box(client: Client, space: Any, size: int, **kwargs: Any) -> Session:
    """Create a session over `space`'s bounds with `size` discrete actions.

    `kwargs` go to `Client.create_session` (error_fn, adaptation, adapt_every, warmup,
    preset_samples, name, max_iterations, ...). A multi-dimensional Box of shape S becomes
    a session of prod(S) dims, flattened row-major.
    """
    low, high = box_bounds(space)
    return client.create_session(low, high, size, **kwargs)


class ActionMapper:
    """Maps proto-actions to the nearest discrete actions of a session.

    `space` (optional) gives the output shape/dtype and clipping bounds; without it
    actions come back flat float32. `record` says whether queries feed adaptation (turn
    it off for evaluation rollouts). `last` holds the last `NearestResult` (keys,
    distances, version) for logging.
    """

    def __init__(self, session: Session, space: Any = None, record: bool = True):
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


try:
    import gymnasium as _gymnasium
except ImportError:  # the wrapper is the only part that needs gymnasium
    _gymnasium = None  # type: ignore[assignment]


if _gymnasium is not None:

    class DiscreteActionWrapper(_gymnasium.ActionWrapper):
        """Snap each continuous action passed to `step` onto the session's discrete set.

        Creates a session over the env's `Box` action space (or uses `session=`); the
        action space seen by the agent is unchanged (continuous proto-actions). `info`
        from `step` gains `adaspace_version` and `adaspace_key`.
        """

        def __init__(
            self,
            env: Any,
            client: Optional[Client] = None,
            size: Optional[int] = None,
            *,
            session: Optional[Session] = None,
            record: bool = True,
            **session_kwargs: Any,
        ):
            super().__init__(env)
            if not isinstance(env.action_space, _gymnasium.spaces.Box):
                raise InvalidArgument(f"DiscreteActionWrapper needs a Box action space, got {env.action_space}")
            if session is None:
                if client is None or size is None:
                    raise InvalidArgument("pass session=, or client= and size= to create one")
                session = session_from_box(client, env.action_space, size, **session_kwargs)
            self.session = session
            self.mapper = ActionMapper(session, env.action_space, record=record)

        def action(self, action: Any) -> np.ndarray:
            return self.mapper(action)

        def step(self, action: Any):
            obs, reward, terminated, truncated, info = super().step(action)
            last = self.mapper.last
            if last is not None:
                info = dict(info)
                info["adaspace_version"] = last.version
                info["adaspace_key"] = int(last.keys[0, 0])
            return obs, reward, terminated, truncated, info

else:

    class DiscreteActionWrapper:  # type: ignore[no-redef]
        """Placeholder: install gymnasium (`pip install 'adaspace[gym]'`) to use it."""

        def __init__(self, *args: Any, **kwargs: Any):
            raise ImportError("adaspace.gym.DiscreteActionWrapper needs gymnasium: pip install 'adaspace[gym]'")
