"""`nearest` latency in one run: the embedded session vs scikit-learn's in-process
`KDTree.query` vs the gRPC client, on the same point set (default: 1-D, 255 points,
K = 25), for one proto-action and for a batch of 256 (p50/p90/p99 per call).

    python clients/python-embedded/bench_embedded.py            # starts a local server
    python clients/python-embedded/bench_embedded.py --json

Needs scikit-learn (`pip install scikit-learn`) and the `adaspace` binary
(`cargo build --release`; found as `LocalServer` finds it, or $ADASPACE_BIN).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Callable, Dict, List

import numpy as np

import adaspace
from adaspace_embedded import Session as Embedded


def measure(fns: Dict[str, Callable[[], object]], iters: int, warmup: int, block: int) -> Dict[str, np.ndarray]:
    """Each function `iters` times, interleaved in blocks of `block` calls, so load from
    other processes on this shared machine falls on every row alike (µs per call)."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    out = {name: np.empty(iters, dtype=np.float64) for name in fns}
    clock = time.perf_counter_ns
    for start in range(0, iters, block):
        stop = min(start + block, iters)
        for name, fn in fns.items():
            samples = out[name]
            for i in range(start, stop):
                t0 = clock()
                fn()
                samples[i] = clock() - t0
    return {name: v / 1000.0 for name, v in out.items()}


def run(client: adaspace.Client, args: argparse.Namespace) -> List[Dict[str, object]]:
    low, high = np.zeros(args.dims), np.ones(args.dims)
    remote = client.create_session(low, high, args.size, adaptation="off")
    local = Embedded(low, high, args.size, adaptation="off")
    from sklearn.neighbors import KDTree

    points = local.action_set().points  # the box is the unit cube: box = unit coordinates
    np.testing.assert_array_equal(points, remote.action_set().points)
    tree = KDTree(points)
    rng = np.random.default_rng(0)
    k = min(args.k, args.size)
    rows = []
    try:
        for batch in (1, args.batch):
            x = rng.uniform(0, 1, size=(batch, args.dims)).astype(np.float32)
            x64 = x.astype(np.float64)
            # The same answer from all three (keys aside, sklearn has none).
            a, b = local.nearest(x, k, record=False), remote.nearest(x, k, record=False)
            np.testing.assert_array_equal(a.keys, b.keys)
            fns = {
                "embedded": lambda: local.nearest(x, k, record=False),
                "embedded, record=True": lambda: local.nearest(x, k),
                "sklearn KDTree.query": lambda: tree.query(x64, k=k),
                "gRPC client": lambda: remote.nearest(x, k, record=False),
            }
            if batch > 1:
                del fns["embedded, record=True"]
            iters = args.iters if batch == 1 else max(args.iters // 5, 100)
            timings = measure(fns, iters, args.warmup if batch == 1 else args.warmup // 5 + 1, 50 if batch == 1 else 10)
            sk = float(np.percentile(timings["sklearn KDTree.query"], 50))
            for name, us in timings.items():
                p50, p90, p99 = np.percentile(us, [50, 90, 99])
                rows.append(
                    {"name": name, "batch": batch, "p50_us": float(p50), "p90_us": float(p90), "p99_us": float(p99),
                     "vs_sklearn_p50": sk / float(p50)}
                )
    finally:
        local.close()
        remote.delete()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dims", type=int, default=1)
    p.add_argument("--size", type=int, default=255)
    p.add_argument("--k", type=int, default=25)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--iters", type=int, default=5000)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    with adaspace.LocalServer() as server, adaspace.Client(server.target) as client:
        client.wait_ready()
        rows = run(client, args)
    if args.json:
        for r in rows:
            print(json.dumps({**r, "dims": args.dims, "size": args.size, "k": args.k}))
        return
    import sklearn

    print(
        f"dims={args.dims} size={args.size} K={args.k}  python {platform.python_version()}  numpy {np.__version__}  "
        f"scikit-learn {sklearn.__version__}  grpcio {__import__('grpc').__version__}  cpus {os.cpu_count()}"
    )
    print(f"| nearest | B | p50 µs | p90 µs | p99 µs | sklearn p50 / this p50 |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['name']} | {r['batch']} | {r['p50_us']:.1f} | {r['p90_us']:.1f} | {r['p99_us']:.1f} | "
            f"{r['vs_sklearn_p50']:.2f}× |"
        )


if __name__ == "__main__":
    main()
