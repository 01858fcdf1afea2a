"""The benchmark's statistics (iqm.py): the IQM is scipy's 25% trimmed mean (rliable's
definition), and the stratified bootstrap resamples each stratum on its own and matches
the exact bootstrap distribution of a small sample."""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from iqm import iqm, iqm_rows, percentile_ci, stratified_bootstrap  # noqa: E402


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 10, 13])
def test_iqm_is_the_25_percent_trimmed_mean(n: int) -> None:
    x = np.random.default_rng(n).normal(size=n) * 100
    a = np.sort(x)
    cut = int(0.25 * n)
    assert iqm(x) == pytest.approx(a[cut : n - cut].mean())
    stats = pytest.importorskip("scipy.stats")
    assert iqm(x) == pytest.approx(stats.trim_mean(x, 0.25))


def test_iqm_of_five_drops_the_extremes() -> None:
    assert iqm([100.0, 1.0, 2.0, 3.0, -100.0]) == pytest.approx(2.0)
    np.testing.assert_allclose(iqm_rows(np.array([[1, 2, 3, 4], [0, 0, 10, 10]])), [2.5, 5.0])


def test_strata_are_resampled_separately_and_keep_their_sizes() -> None:
    seen = {}

    def stat(s):
        seen.update({k: v.shape for k, v in s.items()})
        assert set(np.unique(s["a"])) <= {1.0, 2.0, 3.0} and set(np.unique(s["b"])) <= {10.0, 20.0}
        return iqm_rows(s["a"]) - iqm_rows(s["b"])

    out = stratified_bootstrap({"a": [1.0, 2.0, 3.0], "b": [10.0, 20.0]}, stat, reps=1000)
    assert seen == {"a": (1000, 3), "b": (1000, 2)}
    assert out.shape == (1000,)
    # A stratum of identical scores has no spread: the difference's CI is exact.
    lo, hi = percentile_ci(stratified_bootstrap({"a": [5.0] * 4, "b": [2.0] * 6}, lambda s: iqm_rows(s["a"]) - iqm_rows(s["b"]), 500))
    assert lo == hi == 3.0


def test_matches_the_exact_bootstrap_distribution() -> None:
    x = np.array([0.0, 1.0, 4.0, 9.0])
    exact = np.array([iqm(x[list(i)]) for i in itertools.product(range(4), repeat=4)])  # all 4^4 resamples
    mc = stratified_bootstrap({"x": x}, lambda s: iqm_rows(s["x"]), reps=200_000, rng=np.random.default_rng(7))
    for q in (0.025, 0.25, 0.5, 0.75, 0.975):
        assert np.quantile(mc, q) == pytest.approx(np.quantile(exact, q), abs=0.26)
    assert mc.mean() == pytest.approx(exact.mean(), abs=0.02)
