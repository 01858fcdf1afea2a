#!/usr/bin/env python3
"""One row per multi-train run (adaptation during training) from its summary.txt
and log: training.csv for a results directory.

Usage: tools/multi_train_summary.py ROOT > training.csv   (ROOT/{off,auto}/sS, ROOT/logs)
"""
import glob, os, re, sys

root = sys.argv[1]
print("arm,seed,steps,updates,episodes,seconds,wall_s,best_eval_steps,best_mean_return,"
      "best_mean_abs_theta,best_falls,best_version,recorded,adaptations,swaps,refused,final_version")
for path in sorted(glob.glob(f"{root}/*/s*/summary.txt")):
    arm, seed = path.split("/")[-3], path.split("/")[-2][1:]
    t = open(path).read()
    g = lambda pat: re.search(pat, t).group(1)
    log = f"{root}/logs/{arm}-s{seed}.log"
    wall = ""
    if os.path.exists(log):
        m = re.search(r"^wall (\d+) s", open(log).read(), re.M)
        wall = m.group(1) if m else ""
    print(",".join([arm, seed, g(r"steps (\d+)"), g(r"updates (\d+)"), g(r"episodes (\d+)"),
                    g(r"seconds ([\d.]+)"), wall, g(r"best_eval steps (\d+)"),
                    g(r"mean_return ([\d.]+)"), g(r"mean_abs_theta ([\d.]+)"),
                    g(r"best_eval .* falls (\d+)"), g(r"best_eval .* version (\d+)"),
                    g(r"recorded (\d+)"), g(r"adaptations (\d+)"), g(r"swaps (\d+)"),
                    g(r"refused (\d+)"), g(r"session .* version (\d+)")]))
