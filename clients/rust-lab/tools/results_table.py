#!/usr/bin/env python3
"""Markdown tables for the README from an `adaspace-lab experiment` output directory.

Usage: results_table.py DIR   (reads DIR/results.csv and DIR/size_comparison.csv)
"""
import csv
import sys
from pathlib import Path


def fmt(mean: str, ci: str, digits: int) -> str:
    m = float(mean)
    if ci in ("", "n/a"):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} ± {float(ci):.{digits}f}"


def flag(mean: str, ci: str) -> str:
    """' ✔' when the 95% CI lies below 1 (adaptive better), ' ✘' when above."""
    if ci in ("", "n/a"):
        return ""
    m, c = float(mean), float(ci)
    if m + c < 1:
        return " ✔"
    if m - c > 1:
        return " ✘"
    return ""


def main() -> None:
    d = Path(sys.argv[1])
    rows = list(csv.DictReader(open(d / "results.csv")))
    print("| size | K | mean \\|θ\\| uniform (mrad) | adaptive (mrad) | \\|θ\\| ratio avg | \\|θ\\| ratio best | reward ratio avg |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        u = fmt(str(1e3 * float(r["uniform_abs_theta"])), str(1e3 * float(r["uniform_abs_theta_ci95"])) if r["uniform_abs_theta_ci95"] != "n/a" else "n/a", 2)
        a = fmt(str(1e3 * float(r["adaptive_abs_theta"])), str(1e3 * float(r["adaptive_abs_theta_ci95"])) if r["adaptive_abs_theta_ci95"] != "n/a" else "n/a", 2)
        ra = fmt(r["abs_theta_ratio_avg"], r["abs_theta_ratio_avg_ci95"], 2) + flag(r["abs_theta_ratio_avg"], r["abs_theta_ratio_avg_ci95"])
        rb = fmt(r["abs_theta_ratio_best"], r["abs_theta_ratio_best_ci95"], 2)
        rr = fmt(r["reward_ratio_avg"], r["reward_ratio_avg_ci95"], 3)
        print(f"| {r['points']} | {r['k']} | {u} | {a} | {ra} | {rb} | {rr} |")
    comp = d / "size_comparison.csv"
    if comp.exists():
        rows = list(csv.DictReader(open(comp)))
        if rows:
            print()
            print("| K ratio | adaptive at | uniform at | \\|θ\\| ratio (adaptive / uniform) |")
            print("| --- | --- | --- | --- |")
            for r in rows:
                ratio = fmt(r["abs_theta_ratio"], r["abs_theta_ratio_ci95"], 2)
                print(f"| {r['k_ratio']} | {r['points']} | {r['larger_points']} | {ratio}{flag(r['abs_theta_ratio'], r['abs_theta_ratio_ci95'])} |")


if __name__ == "__main__":
    main()
