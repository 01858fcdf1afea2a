"""Bad input raises the same typed exception, with the same message, from the embedded
session as from the gRPC client talking to the real server; nothing is changed by a
refused call, and the session goes on answering."""

from __future__ import annotations

import numpy as np
import pytest

import adaspace
from adaspace_embedded import Session as Embedded

NAN = float("nan")


def raised(call):
    try:
        call()
    except (adaspace.AdaspaceError, ValueError, TypeError) as exc:
        return exc
    pytest.fail("no exception was raised")


def same_error(remote_call, local_call, ids=(), message=True):
    a, b = raised(remote_call), raised(local_call)
    assert type(a) is type(b), (a, b)
    if isinstance(a, adaspace.AdaspaceError):
        assert a.code == b.code
    if message:
        text = lambda e: _strip(str(e), ids)  # noqa: E731
        assert text(a) == text(b)
    return b


def _strip(s, ids):
    for i in ids:
        s = s.replace(i, "<id>")
    return s


BASE = dict(low=[-1.0, -1.0], high=[1.0, 1.0], size=15)

BAD_SPECS = [
    dict(low=[1.0], high=[0.0], size=7),
    dict(low=[0.0, NAN], high=[1.0, 1.0], size=7),
    dict(low=[0.0] * 65, high=[1.0] * 65, size=7),
    dict(low=[0.0] * 17, high=[1.0] * 17, size=7, split="full"),
    dict(low=[0.0] * 17, high=[1.0] * 17, size=100, min_level=7),
    dict(low=[0.0] * 17, high=[1.0] * 17, size=7, expansion="thesis"),
    dict(BASE, split="quad"),
    dict(BASE, split="widest", min_level=4),
    dict(low=[-1e39], high=[1e39], size=7),
    dict(low=[1e-300], high=[2e-300], size=7),
    dict(BASE, size=0),
    dict(BASE, size=2**21),
    dict(BASE, size=-1),
    dict(BASE, size=True),
    dict(BASE, error_fn="cubic"),
    dict(BASE, error_fn="power"),
    dict(BASE, error_fn=-1.0),
    dict(BASE, name="a b"),
    dict(BASE, name="x" * 200),
    dict(BASE, max_depth=99),
    dict(BASE, adaptation="sometimes"),
    dict(BASE, adapt_every=-1),
    dict(BASE, max_iterations=5000),
    dict(BASE, preset_samples=[[0.0, NAN]]),
    dict(BASE, preset_samples=[[0.0, 0.1, 0.2]]),
]


@pytest.mark.parametrize("spec", BAD_SPECS, ids=lambda s: ",".join(f"{k}={v!r}"[:30] for k, v in s.items()))
def test_bad_specs_raise_the_same_error(client, spec):
    same_error(lambda: client.create_session(**spec), lambda: Embedded(**spec))


BAD_QUERIES = [
    ([0.1], {}),
    ([[0.1, 0.2, 0.3]], {}),
    (np.zeros((2, 2, 2)), {}),
    (np.zeros((0, 2)), {}),
    ([NAN, 0.0], {}),
    ([[0.0, 0.0], [float("inf"), 0.0]], {}),
    ([0.1, 0.2], {"k": 0}),
    ([0.1, 0.2], {"k": 16}),
    ([0.1, 0.2], {"k": True}),
    ([0.1, 0.2], {"k": 1.5}),
    ([0.1, 0.2], {"k": -1}),
    ([0.1, 0.2], {"k": 2**32}),
    ([0.1, 0.2], {"k": "3"}),
]


@pytest.mark.parametrize("query,kwargs", BAD_QUERIES, ids=lambda v: repr(v)[:30])
def test_bad_queries_raise_the_same_error_and_leave_the_session_usable(client, query, kwargs):
    remote, local = client.create_session(**BASE), Embedded(**BASE)
    same_error(lambda: remote.nearest(query, **kwargs), lambda: local.nearest(query, **kwargs), ids=(remote.id, local.id))
    a, b = remote.nearest([0.2, 0.3], k=3), local.nearest([0.2, 0.3], k=3)
    np.testing.assert_array_equal(a.keys, b.keys)
    assert local.stats().queries == remote.stats().queries == 1
    local.close()


def test_bad_adapt_and_policy_calls_raise_the_same_error(client):
    remote, local = client.create_session(**BASE, adaptation="off"), Embedded(**BASE, adaptation="off")
    ids = (remote.id, local.id)
    # The server names its RPC (UpdateSession), the embedded session its method.
    e = same_error(remote.adapt, local.adapt, ids, message=False)
    assert isinstance(e, adaspace.FailedPrecondition) and "policy mode is off" in str(e)
    for kwargs in (
        {"adaptation": "bogus"},
        {"max_iterations": 5000},
        {"adapt_every": -1},
        {"warmup": 2**64},
        {"split": "widest"},
        {"split": "bogus"},
    ):
        same_error(lambda: remote.update_policy(**kwargs), lambda: local.update_policy(**kwargs), ids)
    assert local.refresh().adaptation == remote.refresh().adaptation == "off"  # nothing changed
    for s in (remote, local):
        s.update_policy(adaptation="manual")
    for n in (5000, -1, 2**32):
        same_error(lambda: remote.adapt(max_iterations=n), lambda: local.adapt(max_iterations=n), ids)
    assert remote.adapt().samples == local.adapt().samples == 0
    local.close()


def test_a_closed_session_raises_stream_closed(client):
    remote, local = client.create_session(**BASE), Embedded(**BASE)
    remote.close()
    local.close()
    e = same_error(lambda: remote.nearest([0.0, 0.0]), lambda: local.nearest([0.0, 0.0]), (remote.id, local.id))
    assert isinstance(e, adaspace.StreamClosed)
    local.close()  # idempotent


def test_the_held_out_and_floor_policy_fields_are_validated_by_the_core():
    # The fields the core checks itself answer with the core's messages.
    with pytest.raises(adaspace.InvalidArgument, match=r"holdout_fraction must be in \[0, 0.9\], got 0.95"):
        Embedded(**BASE, holdout_fraction=0.95)
    with pytest.raises(adaspace.InvalidArgument, match="holdout_fraction"):
        Embedded(**BASE, holdout_fraction=NAN)
    with pytest.raises(adaspace.InvalidArgument, match="min_level = 2 keeps the full tree of levels 0..=2, 21 points"):
        Embedded(**BASE, min_level=2)
    with pytest.raises(adaspace.InvalidArgument, match='unknown expansion "wide"'):
        Embedded(**BASE, expansion="wide")
    s = Embedded(**BASE, adaptation="manual", min_level=1, expansion="thesis", holdout_fraction=0.0)
    assert s.policy["min_level"] == 1 and s.policy["expansion"] == "thesis" and s.policy["holdout_fraction"] == 0.0
    with pytest.raises(adaspace.InvalidArgument, match="min_level = 3"):
        s.update_policy(min_level=3)
    assert s.policy["min_level"] == 1
    s.close()
