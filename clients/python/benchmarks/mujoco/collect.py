#!/usr/bin/env python3
"""Copies the logs of finished runs from a grid's run root into `results/` (the committed
data): per run `episodes.csv`, `evals.csv`, `adapt.csv`, `meta.json` and `train.log`.
Never checkpoints, replay buffers or session files.

`--unfinished` also copies runs still going (their `meta.json` says `running` or
`stopped`), for the learning-curve figure; `analyze.py` leaves them out of every table.
A run copied unfinished is replaced when it is collected again.

    python collect.py --root runs/mujoco              # into ./results
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

HERE = Path(__file__).resolve().parent
FILES = ("episodes.csv", "evals.csv", "adapt.csv", "meta.json", "train.log")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", default="runs/mujoco", help="the grid's run root (grid.py --root)")
    p.add_argument("--out", default=str(HERE / "results"))
    p.add_argument("--unfinished", action="store_true", help="also copy runs that have not finished")
    a = p.parse_args()
    root, out = Path(a.root), Path(a.out)
    copied = 0
    for meta_path in sorted(root.glob("*/*/s*/meta.json")):
        run = meta_path.parent
        meta = json.loads(meta_path.read_text())
        finished = meta.get("status") == "finished"
        if not finished and not a.unfinished:
            continue
        dest = out / run.relative_to(root)
        # A finished run already collected stays as it is; anything else is refreshed.
        if (dest / "meta.json").exists() and json.loads((dest / "meta.json").read_text()).get("status") == "finished":
            continue
        dest.mkdir(parents=True, exist_ok=True)
        for name in FILES:
            if (run / name).exists():
                shutil.copy2(run / name, dest / name)
        # The run root is this machine's; the committed copy names the run by its place
        # under results/ instead.
        meta["config"]["run_dir"] = str(run.relative_to(root))
        (dest / "meta.json").write_text(json.dumps(meta, indent=1))
        copied += 1
        print(f"{'finished' if finished else meta.get('status', '?'):9s} {dest}")
    print(f"{copied} runs copied into {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
