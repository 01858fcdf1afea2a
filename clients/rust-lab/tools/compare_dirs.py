#!/usr/bin/env python3
"""Paired per-unit log ratio of one arm between two result directories (the n-D composites).

Usage: tools/compare_dirs.py DIR_A ARM_A DIR_B ARM_B
Prints the geometric mean of A/B over common units with a Student-t 95% CI, and falls.
For arms with the same label run under different options (e.g. --holdout-fraction).
"""
import csv, math, sys
from collections import defaultdict

T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086]

def units(d, arm):
    acc, falls = defaultdict(lambda: [0.0, 0]), 0
    for r in csv.DictReader(open(f"{d}/episodes.csv")):
        if r["arm"] != arm:
            continue
        n = int(r["steady_steps"])
        a = acc[(r.get("unit", ""), r["seed"])]
        a[0] += float(r["steady_abs_theta"]) * n
        a[1] += n
        falls += r["fell"] == "1"
    return {k: s / n for k, (s, n) in acc.items() if n}, falls

a, fa = units(sys.argv[1], sys.argv[2])
b, fb = units(sys.argv[3], sys.argv[4])
logs = [math.log(a[k] / b[k]) for k in a if k in b]
n = len(logs); m = sum(logs) / n
sd = math.sqrt(sum((x - m) ** 2 for x in logs) / (n - 1))
h = T975[n - 2] * sd / math.sqrt(n)
print(f"{n} units: A/B = {math.exp(m):.3f} [{math.exp(m - h):.3f}, {math.exp(m + h):.3f}]; falls A {fa}, B {fb}")
