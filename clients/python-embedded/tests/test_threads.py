"""Adaptation runs on the session's own thread while other threads query: queries keep
being answered, each from one whole version, and the GIL is not held while the core
works (another Python thread makes progress during a long `adapt()`)."""

from __future__ import annotations

import threading
import time

import numpy as np

from adaspace_embedded import Session


def test_queries_go_on_while_the_background_thread_adapts():
    s = Session(low=[0.0, 0.0], high=[1.0, 1.0], size=1365, adaptation="auto", adapt_every=4000)
    stop = threading.Event()
    failures = []
    seen = {"versions": {}, "points": {}}

    def feeder():
        # Per round, 4000 rows of a cluster that moves: they cross adapt_every and wake
        # the worker; the next round starts once that adaptation is counted, so the
        # checkers query through every adaptation.
        rng = np.random.default_rng(1)
        try:
            for i in range(5):
                c = 0.1 + 0.8 * i / 4
                for _ in range(8):
                    s.nearest(np.clip(rng.normal(c, 0.03, size=(500, 2)), 0, 1).astype(np.float32), k=1)
                deadline = time.monotonic() + 120
                while s.stats().adaptations < i + 1 and not stop.is_set():
                    assert time.monotonic() < deadline, "the worker did not adapt"
                    time.sleep(0.002)
        except BaseException as exc:
            failures.append(exc)
        finally:
            stop.set()

    def checker():
        rng = np.random.default_rng(2)
        versions = seen["versions"].setdefault(threading.get_ident(), [])
        try:
            while not stop.is_set():
                q = rng.uniform(0, 1, size=(16, 2)).astype(np.float32)
                r = s.nearest(q, k=8, record=False)
                versions.append(r.version)
                # Nearest first, and within a version a key always names the same point (a
                # torn read would mix two versions' points; refinement moves a node's point
                # from one version to the next, so only the version and key together name it).
                assert np.all(np.diff(r.distances, axis=1) >= 0)
                for key, action in zip(r.keys.ravel().tolist(), r.actions.reshape(-1, 2)):
                    prev = seen["points"].setdefault((r.version, key), action.copy())
                    np.testing.assert_array_equal(prev, action)
        except BaseException as exc:  # reported by the main thread
            failures.append(exc)
            stop.set()

    threads = [threading.Thread(target=feeder), threading.Thread(target=checker), threading.Thread(target=checker)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures
    stats = s.stats()
    # The checkers recorded nothing; each of the feeder's rounds was adapted on.
    assert stats.recorded_samples == 20_000
    assert stats.adaptations == 5 and stats.swaps >= 2
    # Per thread (two threads' appends interleave): a version once seen is never undone.
    for versions in seen["versions"].values():
        assert versions == sorted(versions), "a thread saw the set go back to an older version"
        assert len(set(versions)) >= 2, "no swap happened while the checkers were querying"
    s.close()


def test_the_gil_is_released_while_adapting():
    rng = np.random.default_rng(5)
    s = Session(low=[0.0] * 3, high=[1.0] * 3, size=4681, adaptation="manual", max_iterations=20)
    for _ in range(10):
        s.nearest(rng.beta(2, 5, size=(4000, 3)).astype(np.float32))
    started, done = threading.Event(), threading.Event()
    report = []

    def adapt():
        started.set()
        report.append(s.adapt())
        done.set()

    t = threading.Thread(target=adapt)
    t.start()
    started.wait()
    # Python code on this thread while the other is inside adapt(): impossible if the
    # extension held the GIL for the whole adaptation (it would only run once it returned).
    steps_during = 0
    while not done.is_set():
        steps_during += 1
        s.nearest([0.5, 0.5, 0.5], record=False)
    t.join()
    assert report[0].samples == 40_000
    assert steps_during > 0
    s.close()
