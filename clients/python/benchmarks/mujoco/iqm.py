"""Interquartile mean and stratified bootstrap confidence intervals, the method of the
rliable package (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical
Precipice"), in numpy only.

- `iqm(x)`: the mean of the middle 50% of the scores, as rliable's
  `metrics.aggregate_iqm` (scipy's `trim_mean(x, 0.25)`: drop floor(n/4) scores at each
  end, average the rest).
- `stratified_bootstrap(strata, statistic, reps, rng)`: resample the runs of each stratum
  (one stratum per task, or per arm and task) with replacement, independently, and
  apply `statistic` to each resample; rliable's `StratifiedBootstrap`.
- `percentile_ci(samples, size)`: the percentile interval of the bootstrap distribution
  (rliable's default `method="percentile"`, 95%).
"""

from __future__ import annotations

from typing import Callable, Dict, Sequence, Tuple

import numpy as np


def iqm_rows(x: np.ndarray) -> np.ndarray:
    """Interquartile mean along the last axis: scipy.stats.trim_mean(x, 0.25, axis=-1)."""
    a = np.sort(np.asarray(x, dtype=np.float64), axis=-1)
    n = a.shape[-1]
    if n == 0:
        raise ValueError("iqm of no scores")
    cut = int(0.25 * n)
    return a[..., cut : n - cut].mean(axis=-1)


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean of a set of scores."""
    return float(iqm_rows(np.asarray(x, dtype=np.float64).ravel()))


def stratified_bootstrap(
    strata: Dict[str, Sequence[float]],
    statistic: Callable[[Dict[str, np.ndarray]], np.ndarray],
    reps: int = 50_000,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """`reps` values of `statistic` over resamples that draw, within every stratum
    separately, as many runs as it has, with replacement. `statistic` gets each
    stratum's resamples as a (reps, n_stratum) array and returns (reps,) values."""
    rng = np.random.default_rng(0) if rng is None else rng
    arrays = {k: np.asarray(v, dtype=np.float64).ravel() for k, v in strata.items()}
    resampled = {k: v[rng.integers(0, v.size, size=(reps, v.size))] for k, v in arrays.items()}
    return np.asarray(statistic(resampled), dtype=np.float64)


def percentile_ci(samples: np.ndarray, size: float = 0.95) -> Tuple[float, float]:
    lo = (1.0 - size) / 2.0
    return float(np.quantile(samples, lo)), float(np.quantile(samples, 1.0 - lo))
