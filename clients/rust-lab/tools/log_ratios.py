#!/usr/bin/env python3
"""Re-aggregate the 1-D experiment's runs.csv on the log scale.

Usage: tools/log_ratios.py results/cartpole-well/runs.csv [more runs.csv ...]
Per (size, K) cell: the geometric mean over seeds of abs_theta_ratio_avg with a
Student-t 95% CI on the log ratios, and whether the CI excludes 1. Standard library only.
"""
import csv
import math
import sys
from collections import defaultdict

# Two-sided 97.5% Student-t quantiles for df 1..30.
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042]

for path in sys.argv[1:]:
    cells = defaultdict(list)
    for row in csv.DictReader(open(path)):
        r = float(row["abs_theta_ratio_avg"])
        if r > 0 and math.isfinite(r):
            cells[(int(row["points"]), int(row["k"]))].append(math.log(r))
    better = worse = 0
    print(f"{path}: {len(cells)} cells")
    print("| points | K | seeds | geometric mean | 95% CI | |")
    print("| --- | --- | --- | --- | --- | --- |")
    for (points, k), logs in sorted(cells.items()):
        n = len(logs)
        m = sum(logs) / n
        if n < 2:
            print(f"| {points} | {k} | {n} | {math.exp(m):.3f} | n/a | |")
            continue
        sd = math.sqrt(sum((x - m) ** 2 for x in logs) / (n - 1))
        h = T975[min(n - 1, 30) - 1] * sd / math.sqrt(n)
        lo, hi = math.exp(m - h), math.exp(m + h)
        mark = "better" if hi < 1 else ("worse" if lo > 1 else "")
        better += mark == "better"
        worse += mark == "worse"
        print(f"| {points} | {k} | {n} | {math.exp(m):.3f} | [{lo:.3f}, {hi:.3f}] | {mark} |")
    print(f"CI below 1 in {better} cells, above 1 in {worse}.\n")
