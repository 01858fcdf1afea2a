"""Pickling and fork(), as the README documents them: a session cannot be pickled (it
owns a thread and lives in this process); a child of fork() gets a copy that answers
queries from the set it had at the fork, and refuses to record, adapt or change policy,
since the adaptation thread was not copied. The parent is unaffected."""

from __future__ import annotations

import copy
import os
import pickle

import numpy as np
import pytest

import adaspace
from adaspace_embedded import Session


def test_pickling_is_refused_with_the_reason():
    s = Session(low=[0.0], high=[1.0], size=31)
    with pytest.raises(TypeError, match="cannot be pickled: it owns an adaptation thread"):
        pickle.dumps(s)
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(s._core)
    with pytest.raises(TypeError, match="cannot be pickled"):
        copy.deepcopy(s)
    s.close()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork() is POSIX")
def test_a_forked_child_answers_from_the_inherited_set_and_refuses_to_adapt():
    s = Session(low=[0.0], high=[1.0], size=63, adaptation="manual")
    rng = np.random.default_rng(0)
    s.nearest(rng.normal(0.8, 0.02, size=(3000, 1)).astype(np.float32))
    assert s.adapt().swapped
    probe = np.linspace(0, 1, 50, dtype=np.float32).reshape(-1, 1)
    expected = s.nearest(probe, k=3, record=False)
    before = s.stats()

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report through the pipe, never return into pytest
        code = 1
        try:
            got = s.nearest(probe, k=3)  # record=True, yet nothing may be recorded
            outcome = [s.forked_copy, got.version, got.keys.tolist(), s.stats().recorded_samples]
            for call in (s.adapt, lambda: s.update_policy(adaptation="auto")):
                try:
                    call()
                    outcome.append("no error")
                except adaspace.FailedPrecondition as exc:
                    outcome.append("fork()" in str(exc))
            s.close()  # must not wait for a thread the child does not have
            os.write(w, pickle.dumps(outcome))
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    forked, version, keys, recorded, adapt_refused, policy_refused = pickle.loads(data)
    assert forked is True and adapt_refused is True and policy_refused is True
    assert version == expected.version and keys == expected.keys.tolist()
    assert recorded == before.recorded_samples
    # The parent's session and its thread are untouched.
    assert not s.forked_copy
    s.nearest(rng.normal(0.2, 0.02, size=(3000, 1)).astype(np.float32))
    assert s.adapt().samples == 3000
    s.close()


def test_a_session_made_in_the_child_is_a_full_session():
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            s = Session(low=[0.0], high=[1.0], size=31, adaptation="manual")
            s.nearest(np.full((500, 1), 0.9, dtype=np.float32))
            os.write(w, pickle.dumps([s.forked_copy, s.adapt().samples]))
            s.close()
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert pickle.loads(data) == [False, 500]
