#!/usr/bin/env python3
"""Runs the MuJoCo benchmark grid (CRITERION.md), `--jobs` runs at a time, in priority
order, skipping finished runs and resuming interrupted ones: rerun the same command after
any interruption and it carries on.

Order: the primary cell first (Hopper-v5 at 73 points: adaptive, uniform and continuous
TD3, interleaved by seed so a partial cell stays balanced), then Hopper-v5 at 585,
HalfCheetah-v5 at 65 (with its continuous TD3) and at 4 161; seeds 0-4 of every cell
before seeds 5-9. Continuous TD3 has no set, so one run per seed serves both budgets.

Each run writes `<root>/<env>/<arm>-<size>/s<seed>/` (`continuous/s<seed>` for TD3):
the agent's CSVs, meta.json, checkpoint/ and train.log (its progress lines). The driver
logs to stderr and `<root>/driver.log`.

    nohup python grid.py --root runs/mujoco --jobs 2 > /dev/null 2>&1 &
    python grid.py --root runs/mujoco --list          # the grid and each run's state
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

AGENT = Path(__file__).resolve().parents[2] / "agents" / "wolpertinger_td3.py"
STEPS = {"Hopper-v5": 200_000, "HalfCheetah-v5": 200_000}
# (env, size) cells in priority order; the first is the primary cell.
CELLS = [("Hopper-v5", 73), ("Hopper-v5", 585), ("HalfCheetah-v5", 65), ("HalfCheetah-v5", 4161)]
# K where it is not the agent's default ceil(0.1 k) (CRITERION.md, amendment: 417
# candidates per target would cost about a day of one core per run).
K_OVERRIDE = {("HalfCheetah-v5", 4161): 64}


def grid(seed_blocks: List[range], cells: List[tuple]) -> List[Dict]:
    runs: List[Dict] = []
    seen = set()
    for seeds in seed_blocks:
        for env, size in cells:
            for seed in seeds:
                for arm in ("adaptive", "uniform", "continuous"):
                    label = "continuous" if arm == "continuous" else f"{arm}-{size}"
                    if (env, label, seed) in seen:
                        continue
                    seen.add((env, label, seed))
                    runs.append(dict(env=env, arm=arm, size=size, seed=seed, label=label))
    return runs


def run_dir(root: Path, run: Dict) -> Path:
    return root / run["env"] / run["label"] / f"s{run['seed']}"


def status(root: Path, run: Dict) -> str:
    d = run_dir(root, run)
    meta = d / "meta.json"
    if meta.exists():
        m = json.loads(meta.read_text())
        if m.get("status") == "finished" and m.get("steps", 0) >= STEPS[run["env"]]:
            return "finished"
    if (d / "checkpoint").exists() or (d / "checkpoint.old").exists():
        return "resumable"
    return "new"


def command(root: Path, run: Dict, server: Optional[str]) -> List[str]:
    cmd = [
        sys.executable, str(AGENT), "--env-id", run["env"], "--arm", run["arm"], "--size", str(run["size"]),
        "--seed", str(run["seed"]), "--total-steps", str(STEPS[run["env"]]), "--run-dir", str(run_dir(root, run)),
    ]
    if run["arm"] != "continuous" and (run["env"], run["size"]) in K_OVERRIDE:
        cmd += ["--k", str(K_OVERRIDE[(run["env"], run["size"])])]
    if server:
        cmd += ["--server", server]
    return cmd


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", default="runs/mujoco")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--seeds", type=int, default=10, help="seeds per arm (in blocks of 5)")
    p.add_argument("--cells", default="all", help="'primary' for the first cell only, or 'all'")
    p.add_argument("--server", default=None, help="pass --server ADDR to every run (default: embedded)")
    p.add_argument("--list", action="store_true", help="print the grid and each run's state, run nothing")
    a = p.parse_args()
    root = Path(a.root).resolve()
    root.mkdir(parents=True, exist_ok=True)
    blocks = [range(s, min(s + 5, a.seeds)) for s in range(0, a.seeds, 5)]
    runs = grid(blocks, CELLS[:1] if a.cells == "primary" else CELLS)
    if a.list:
        for r in runs:
            print(f"{status(root, r):10s} {run_dir(root, r)}")
        return 0
    log = open(root / "driver.log", "a")

    def say(msg: str) -> None:
        line = f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())}Z {msg}"
        print(line, file=sys.stderr, flush=True)
        log.write(line + "\n")
        log.flush()

    todo = [r for r in runs if status(root, r) != "finished"]
    say(f"grid: {len(runs)} runs, {len(runs) - len(todo)} finished, {len(todo)} to do, {a.jobs} at a time")
    running: List[tuple] = []
    failures: Dict[str, int] = {}
    while todo or running:
        while todo and len(running) < a.jobs:
            r = todo.pop(0)
            d = run_dir(root, r)
            d.mkdir(parents=True, exist_ok=True)
            out = open(d / "train.log", "a")
            say(f"start {d} ({status(root, r)})")
            proc = subprocess.Popen(command(root, r, a.server), stdout=out, stderr=subprocess.STDOUT)
            running.append((proc, r, out, time.time()))
        time.sleep(5)
        for item in list(running):
            proc, r, out, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            out.close()
            d = run_dir(root, r)
            if proc.returncode == 0 and status(root, r) == "finished":
                say(f"done  {d} in {(time.time() - t0) / 60:.1f} min")
            else:
                n = failures[str(d)] = failures.get(str(d), 0) + 1
                say(f"FAIL  {d}: exit {proc.returncode} (attempt {n}; see its train.log)")
                if n < 2:
                    todo.insert(0, r)
    say("grid: nothing left to run")
    return 0


if __name__ == "__main__":
    sys.exit(main())
