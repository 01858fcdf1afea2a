#!/usr/bin/env python3
"""Steps per second of each arm of the agent, measured in one invocation on the same
machine: every arm trains `--learning-steps` steps of the task after `--random-steps`
random ones and one unmeasured window of learning steps in which the jitted steps compile
(the agent's own code, embedded mode), one arm after the other, and the measured steps'
wall rate and CPU time per step are read from the agent's progress lines.

    python bench_arms.py --env-id Hopper-v5 --size 73 --learning-steps 2000

CPU ms per step is what a step costs; steps/s also depends on what else the machine runs
(printed: the load average before each arm). `--agents A.py B.py` runs every arm with each
agent file in turn, interleaved (arm by arm), to compare two versions of the agent in one
invocation; `--profile` adds the agent's per-part breakdown (`--profile` of the agent).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile

import numpy as np
from pathlib import Path
from typing import Dict, List

AGENT = Path(__file__).resolve().parent / "wolpertinger_td3.py"
LINE = re.compile(r"step (\d+)/\d+ .* (\d+) steps/s ([\d.]+) ms CPU/step")
PROFILE = re.compile(r"step (\d+) profile, CPU ms per step: (.*)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-id", default="Hopper-v5")
    p.add_argument("--size", type=int, default=73)
    p.add_argument("--random-steps", type=int, default=1000)
    p.add_argument("--learning-steps", type=int, default=2000)
    p.add_argument("--arms", nargs="+", default=["continuous", "uniform", "adaptive", "snap"])
    p.add_argument("--agents", nargs="+", type=Path, default=[AGENT], help="agent files to run (default: the one beside this script)")
    p.add_argument("--profile", action="store_true", help="print the agent's CPU breakdown of a learning step")
    p.add_argument(
        "--repeats", type=int, default=1,
        help="run the whole sequence this many times and report each (arm, agent)'s median: on a shared machine CPU time per step drifts with the load",
    )
    a = p.parse_args()
    if a.learning_steps % a.random_steps:
        p.error("--learning-steps must be a multiple of --random-steps (the progress window)")
    # The first learning window compiles the jitted steps (seconds of CPU): it is run but
    # not measured. One window past the measured ones, so the final evaluation falls
    # outside them.
    w = a.random_steps
    start = a.random_steps + w
    total = start + a.learning_steps + w
    print(f"{a.env_id}, set of {a.size}, {a.learning_steps} learning steps measured per arm after {a.random_steps} random ones and {w} unmeasured learning steps (jit compilation)")
    measured: Dict[tuple, List[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for arm, agent in ((arm, agent) for _ in range(a.repeats) for arm in a.arms for agent in a.agents):
            load = os.getloadavg()[0]
            cmd = [
                sys.executable, str(agent), "--env-id", a.env_id, "--arm", arm, "--size", str(a.size),
                "--learning-starts", str(a.random_steps), "--total-steps", str(total), "--progress-every", str(a.random_steps),
                "--eval-every", str(10 * total), "--eval-episodes", "1", "--adapt-every", str(max(1, a.learning_steps // 4)),
                "--checkpoint-every", str(10 * total), "--no-plot", "--run-dir", str(Path(tmp) / f"{arm}-{len(os.listdir(tmp))}"),
            ]
            if a.profile and "--profile" in agent.read_text():  # an older agent has no --profile
                cmd.append("--profile")
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                print(proc.stderr[-2000:], file=sys.stderr)
                return 1
            # Progress windows of the measured learning steps only (not the random phase,
            # not the compiling window, not the final evaluation).
            rows = [(int(s), int(r), float(c)) for s, r, c in (m.groups() for m in map(LINE.search, proc.stderr.splitlines()) if m)]
            rows = [r for r in rows if start < r[0] <= start + a.learning_steps]
            wall = sum(a.random_steps / max(r[1], 1) for r in rows)
            cpu = sum(r[2] for r in rows) / len(rows)
            who = f" {agent.name:24s}" if len(a.agents) > 1 else ""
            print(f"  {arm:10s}{who} {a.learning_steps / wall:6.1f} steps/s  {cpu:6.2f} ms CPU/step   (load average {load:.1f} before)", flush=True)
            measured.setdefault((arm, agent), []).append(cpu)
            parts: Dict[str, List[float]] = {}
            for m in filter(None, map(PROFILE.search, proc.stderr.splitlines())):
                if start < int(m.group(1)) <= start + a.learning_steps:
                    fields = m.group(2).split()
                    for name, value in zip(fields[::2], fields[1::2]):
                        parts.setdefault(name, []).append(float(value))
            if parts:
                print("      CPU ms per step: " + ", ".join(f"{k} {sum(v) / len(v):.3f}" for k, v in parts.items()), flush=True)
    if a.repeats > 1 or len(a.agents) > 1:
        print("median CPU ms per learning step" + (f" over {a.repeats} repeats" if a.repeats > 1 else ""))
        for arm in a.arms:
            med = [float(np.median(measured[(arm, agent)])) for agent in a.agents]
            ratios = "".join(f", {a.agents[0].name} / {agent.name} = {med[0] / m:.2f}" for agent, m in zip(a.agents[1:], med[1:]))
            print(f"  {arm:10s} " + "  ".join(f"{agent.name} {m:.2f}" for agent, m in zip(a.agents, med)) + ratios)
    return 0


if __name__ == "__main__":
    sys.exit(main())
