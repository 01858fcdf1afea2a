#!/usr/bin/env python3
"""The schedule against the fixed interval: two `experiment` output directories of the
same agents (the same --checkpoints and grid), one run with --adapt-every N (the fixed
interval), one with --scheduled (the session's own trigger, a check every N / 4).

Usage: tools/compare_schedule.py FIXED_DIR SCHEDULED_DIR

Per (size, K ratio), over the seeds: the paired ratio scheduled / fixed of the adaptive
evaluation's mean |theta| and mean reward over the whole evaluation (both runs start on
the same uniform set, so they differ only from the first adaptation on), as a geometric
mean with its Student-t 95% CI on the log scale; then all cells pooled per seed (a
seed's agent serves every cell, so the seed is the unit); and the
adaptations each arm made (set swaps for the scheduled arm, calls for the fixed one).
"""
import csv, math, sys

T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
        2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
        2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def runs(d):
    return {(r["size"], r["k_ratio"], r["seed"]): r for r in csv.DictReader(open(f"{d}/runs.csv"))}


def geo(logs):
    n = len(logs)
    m = sum(logs) / n
    if n < 2:
        return f"{math.exp(m):.3f} (1 seed)"
    sd = math.sqrt(sum((x - m) ** 2 for x in logs) / (n - 1))
    h = (T975[n - 2] if n - 2 < len(T975) else 1.96) * sd / math.sqrt(n)
    return f"{math.exp(m):.3f} [{math.exp(m - h):.3f}, {math.exp(m + h):.3f}]"


def count(r):
    return len([s for s in r["adaptation_steps"].split(";") if s])


fixed, sched = runs(sys.argv[1]), runs(sys.argv[2])
keys = sorted(set(fixed) & set(sched), key=lambda k: (int(k[0]), float(k[1]), int(k[2])))
cells = sorted({k[:2] for k in keys}, key=lambda c: (int(c[0]), float(c[1])))
print("| size | K ratio | seeds | abs theta scheduled / fixed | reward scheduled / fixed "
      "| adaptations fixed | set swaps scheduled |")
print("|---:|---:|---:|---|---|---:|---:|")
by_seed = {}
for c in cells:
    ks = [k for k in keys if k[:2] == c]
    lt = [math.log(float(sched[k]["adaptive_abs_theta"]) / float(fixed[k]["adaptive_abs_theta"])) for k in ks]
    lr = [math.log(float(sched[k]["adaptive_reward"]) / float(fixed[k]["adaptive_reward"])) for k in ks]
    for k, t, r in zip(ks, lt, lr):
        by_seed.setdefault(k[2], []).append((t, r))
    nf = sum(count(fixed[k]) for k in ks) / len(ks)
    ns = sum(count(sched[k]) for k in ks) / len(ks)
    print(f"| {c[0]} | {c[1]} | {len(ks)} | {geo(lt)} | {geo(lr)} | {nf:.1f} | {ns:.1f} |")
# A seed's agent serves every cell: the cells of a seed are one unit, not independent.
all_t = [sum(t for t, _ in v) / len(v) for v in by_seed.values()]
all_r = [sum(r for _, r in v) / len(v) for v in by_seed.values()]
print(f"| all (per seed, cells averaged) | | {len(all_t)} | {geo(all_t)} | {geo(all_r)} | | |")
