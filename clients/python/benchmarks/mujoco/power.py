#!/usr/bin/env python3
"""The power of the benchmark's decision rule (CRITERION.md), by simulation.

Each simulated experiment draws `--seeds` final returns per arm from normal
distributions with the given spread, applies the rule exactly as `analyze.py` does
(IQM, stratified bootstrap, 95% percentile CI) and counts how often it decides for the
hypothesis. Prints, for each true gap, the share of experiments in which

- H2 (adaptive beats uniform): the CI of IQM(adaptive) - IQM(uniform) lies above 0;
- H1 (adaptive reaches 90% of continuous): the IQM ratio adaptive / continuous is >= 0.9.

    python power.py --seeds 5 --sd 700 --mean 2000
"""

from __future__ import annotations

import argparse

import numpy as np

from iqm import iqm_rows, percentile_ci, stratified_bootstrap


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, nargs="+", default=[5, 10])
    p.add_argument("--sd", type=float, default=700.0, help="seed-to-seed sd of a final return")
    p.add_argument("--mean", type=float, default=2000.0, help="continuous TD3's mean final return")
    p.add_argument("--experiments", type=int, default=1000)
    p.add_argument("--reps", type=int, default=2000)
    a = p.parse_args()
    rng = np.random.default_rng(1)
    diff = lambda s: iqm_rows(s["adaptive"]) - iqm_rows(s["uniform"])  # noqa: E731
    for n in a.seeds:
        print(f"seeds per arm {n}, sd {a.sd:.0f}:")
        for gap in (0.0, 0.25, 0.5, 0.75, 1.0, 1.5):
            hits = 0
            for _ in range(a.experiments):
                ad = rng.normal(a.mean, a.sd, n)
                un = rng.normal(a.mean - gap * a.sd, a.sd, n)
                lo, _hi = percentile_ci(stratified_bootstrap({"adaptive": ad, "uniform": un}, diff, a.reps, rng))
                hits += lo > 0
            print(f"  H2: true gap {gap:.2f} sd ({gap * a.sd:.0f}): decided for in {hits / a.experiments:.0%}")
        for ratio in (0.8, 0.9, 1.0, 1.1):
            hits = 0
            for _ in range(a.experiments):
                ad = rng.normal(ratio * a.mean, a.sd, n)
                co = rng.normal(a.mean, a.sd, n)
                hits += iqm_rows(ad) / iqm_rows(co) >= 0.9
            print(f"  H1: true ratio {ratio:.2f}: point estimate >= 0.9 in {hits / a.experiments:.0%}")


if __name__ == "__main__":
    main()
