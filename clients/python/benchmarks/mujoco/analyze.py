#!/usr/bin/env python3
"""Recomputes every number of the MuJoCo benchmark from the committed per-evaluation
CSVs in `results/` (CRITERION.md says what is computed and how it is decided):

- per cell (task, k) and arm: finished seeds, IQM of the final evaluation return with its
  95% stratified-bootstrap CI, the secondary score (last five evaluations), steps, wall
  time per run;
- per cell: H1 (IQM ratio adaptive / continuous) and H2 (IQM difference adaptive -
  uniform) with CIs and the decision of the pre-registered rule, once every arm of the
  cell has the same number of finished seeds (otherwise the cell is marked partial);
- learning-curve figures per task (`results/curves_<task>.png`): the IQM over seeds of
  the evaluation return at each evaluation step, per arm (unfinished runs drawn thin).

Writes `results/summary.md` and `results/summary.json`; prints the summary.

    python analyze.py [--results results] [--reps 50000]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from iqm import iqm, iqm_rows, percentile_ci, stratified_bootstrap

HERE = Path(__file__).resolve().parent
REQUIRED_SEEDS = 5


def load_runs(results: Path) -> List[Dict[str, Any]]:
    runs = []
    for meta_path in sorted(results.glob("*/*/s*/meta.json")):
        d = meta_path.parent
        meta = json.loads(meta_path.read_text())
        evals: Dict[int, List[float]] = {}
        with open(d / "evals.csv", newline="") as f:
            for r in csv.DictReader(f):
                evals.setdefault(int(r["global_step"]), []).append(float(r["return"]))
        steps = sorted(evals)
        curve = np.array([np.mean(evals[s]) for s in steps])
        cfg = meta["config"]
        finished = meta.get("status") == "finished" and bool(steps) and steps[-1] == cfg["total_steps"]
        # Steps reached and wall time so far: the last logged training episode's.
        with open(d / "episodes.csv", newline="") as f:
            last_episode = None
            for last_episode in csv.DictReader(f):
                pass
        runs.append(
            dict(
                steps_reached=int(last_episode["global_step"]) if last_episode else 0,
                wall_so_far_s=float(last_episode["wall_time"]) if last_episode else 0.0,
                code_versions=len(meta.get("code_sha256", {})),
                env=cfg["env_id"], arm=cfg["arm"], size=cfg["size"], k=cfg["k"], seed=cfg["seed"], label=d.parent.name,
                finished=finished, steps=steps, curve=curve, total_steps=cfg["total_steps"],
                final=float(curve[-1]) if finished else None,
                last5=float(curve[-5:].mean()) if finished and len(curve) >= 5 else None,
                wall_time_s=meta.get("wall_time_s"),
            )
        )
    return runs


def ci_of(strata: Dict[str, List[float]], fn: Any, reps: int) -> List[float]:
    return list(percentile_ci(stratified_bootstrap(strata, fn, reps, np.random.default_rng(0))))


def arm_summary(runs: List[Dict[str, Any]], reps: int) -> Dict[str, Any]:
    done = [r for r in runs if r["finished"]]
    out: Dict[str, Any] = dict(seeds_finished=len(done), seeds_started=len(runs))
    if done:
        finals = [r["final"] for r in done]
        out.update(
            iqm_final=iqm(finals), ci_final=ci_of({"a": finals}, lambda s: iqm_rows(s["a"]), reps),
            finals=finals, seeds=[r["seed"] for r in done], steps=done[0]["total_steps"],
            wall_time_min_median=float(np.median([r["wall_time_s"] for r in done])) / 60 if all(r["wall_time_s"] for r in done) else None,
        )
        last5 = [r["last5"] for r in done if r["last5"] is not None]
        if last5:
            out.update(iqm_last5=iqm(last5), ci_last5=ci_of({"a": last5}, lambda s: iqm_rows(s["a"]), reps))
    return out


def decide(cell: Dict[str, Any], reps: int) -> Optional[Dict[str, Any]]:
    ad, un, co = (cell["arms"].get(a, {}) for a in ("adaptive", "uniform", "continuous"))
    n = [x.get("seeds_finished", 0) for x in (ad, un, co)]
    if min(n) < REQUIRED_SEEDS or len(set(n)) != 1:
        return dict(partial=True, seeds_finished=n)
    a, u, c = ad["finals"], un["finals"], co["finals"]
    ratio = iqm(a) / iqm(c)
    ratio_ci = ci_of({"a": a, "c": c}, lambda s: iqm_rows(s["a"]) / iqm_rows(s["c"]), reps)
    diff = iqm(a) - iqm(u)
    diff_ci = ci_of({"a": a, "u": u}, lambda s: iqm_rows(s["a"]) - iqm_rows(s["u"]), reps)
    h1 = "confirmed" if ratio_ci[0] >= 0.9 else "met" if ratio >= 0.9 else "not met"
    h2 = "decided for" if diff_ci[0] > 0 else "decided against" if diff_ci[1] < 0 else "inconclusive"
    return dict(partial=False, seeds=n[0], h1_ratio=ratio, h1_ci=ratio_ci, h1=h1, h2_diff=diff, h2_ci=diff_ci, h2=h2)


def figure(runs: List[Dict[str, Any]], env: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    labels = sorted({r["label"] for r in runs if r["env"] == env}, key=lambda s: (s != "continuous", s))
    for i, label in enumerate(labels):
        color = f"C{i}"
        group = [r for r in runs if r["env"] == env and r["label"] == label]
        for r in group:
            ax.plot(r["steps"], r["curve"], color=color, lw=0.5, alpha=0.35)
        common = min(len(r["steps"]) for r in group)
        if common:
            steps = group[0]["steps"][:common]
            mat = np.stack([r["curve"][:common] for r in group])
            n_done = sum(r["finished"] for r in group)
            ax.plot(steps, iqm_rows(mat.T), color=color, lw=2, label=f"{label} (IQM of {len(group)} runs, {n_done} finished)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return (10 episodes)")
    ax.set_title(f"{env}: Wolpertinger-TD3 on adaspace sets vs continuous TD3")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fmt(x: Optional[float], ci: Optional[List[float]] = None, digits: int = 0) -> str:
    if x is None:
        return "-"
    s = f"{x:.{digits}f}"
    return f"{s} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else s


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(HERE / "results"))
    p.add_argument("--reps", type=int, default=50_000)
    p.add_argument("--no-figures", action="store_true")
    a = p.parse_args()
    results = Path(a.results)
    runs = load_runs(results)
    cells: Dict[str, Dict[str, Any]] = {}
    sizes = sorted({(r["env"], r["size"]) for r in runs if r["arm"] != "continuous"})
    for env, size in sizes:
        cell = dict(env=env, size=size, arms={})
        for arm in ("adaptive", "uniform", "continuous"):
            group = [r for r in runs if r["env"] == env and r["arm"] == arm and (arm == "continuous" or r["size"] == size)]
            if group:
                cell["arms"][arm] = arm_summary(group, a.reps)
                if arm != "continuous":
                    cell["k"] = group[0]["k"]
        cell["decision"] = decide(cell, a.reps)
        cells[f"{env} k={size}"] = cell
    lines = ["# MuJoCo benchmark: summary (written by analyze.py from the per-evaluation CSVs)", ""]
    lines += ["| task | k (K) | arm | finished / started | final return, IQM [95% CI] | last 5 evals, IQM [95% CI] | steps | wall time per run (median) |", "| --- | --- | --- | --- | --- | --- | ---: | ---: |"]
    for cell in cells.values():
        for arm, s in cell["arms"].items():
            wt = s.get("wall_time_min_median")
            lines.append(
                f"| {cell['env']} | {cell['size']} ({cell.get('k', '-')}) | {arm} | {s['seeds_finished']} / {s['seeds_started']} | "
                f"{fmt(s.get('iqm_final'), s.get('ci_final'))} | {fmt(s.get('iqm_last5'), s.get('ci_last5'))} | {s.get('steps', '-')} | "
                f"{'-' if wt is None else f'{wt:.0f} min'} |"
            )
    lines += ["", "| task | k | H1: IQM adaptive / continuous [95% CI] | H1 | H2: IQM adaptive - uniform [95% CI] | H2 |", "| --- | --- | --- | --- | --- | --- |"]
    for cell in cells.values():
        d = cell["decision"]
        if d["partial"]:
            lines.append(f"| {cell['env']} | {cell['size']} | partial: finished seeds (adaptive, uniform, continuous) = {d['seeds_finished']} | - | - | - |")
        else:
            lines.append(f"| {cell['env']} | {cell['size']} | {fmt(d['h1_ratio'], d['h1_ci'], 3)} | {d['h1']} | {fmt(d['h2_diff'], d['h2_ci'])} | {d['h2']} |")
    going = [r for r in runs if not r["finished"]]
    if going:
        lines += ["", "Runs not finished (interim, left out of the tables above; their curves are in the figures):", ""]
        lines += [
            "| task | arm | seed | steps reached / budget | last evaluation at step | its mean return (10 episodes) | mean of the last 5 evaluations | wall time so far |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for r in going:
            last = (r["steps"][-1], f"{r['curve'][-1]:.0f}") if r["steps"] else ("-", "-")
            last5 = f"{r['curve'][-5:].mean():.0f}" if len(r["curve"]) >= 5 else "-"
            lines.append(
                f"| {r['env']} | {r['label']} | {r['seed']} | {r['steps_reached']} / {r['total_steps']} | {last[0]} | {last[1]} | {last5} | "
                f"{r['wall_so_far_s'] / 60:.0f} min |"
            )
    text = "\n".join(lines) + "\n"
    (results / "summary.md").write_text(text)
    (results / "summary.json").write_text(json.dumps(cells, indent=1, default=float))
    print(text)
    if not a.no_figures:
        for env in sorted({r["env"] for r in runs}):
            figure(runs, env, results / f"curves_{env}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
