"""Latency of `Session.nearest` from Python: round trip for one proto-action and for a
batch of 256 (p50/p90/p99), the `Ping` floor over the same kind of persistent stream,
and scikit-learn's in-process `KDTree.query` on the same point set as the anchor (that
row is skipped when scikit-learn is not installed).

    python bench_latency.py                         # starts a local server (LocalServer)
    python bench_latency.py --target 127.0.0.1:50051 --dims 1 --size 255 --k 25 --json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from typing import Callable, Dict, List

import numpy as np

import adaspace


def measure(fns: Dict[str, Callable[[], object]], iters: int, warmup: int, block: int = 50) -> Dict[str, np.ndarray]:
    """Time each function `iters` times, interleaved in blocks of `block` calls, so load
    from other processes on this shared machine falls on all rows alike."""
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
    return {name: us / 1000.0 for name, us in out.items()}  # µs


def summary(name: str, us: np.ndarray, per_call: int) -> Dict[str, float]:
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return {
        "name": name,
        "batch": per_call,
        "p50_us": float(p50),
        "p90_us": float(p90),
        "p99_us": float(p99),
        "mean_us": float(us.mean()),
        "proto_actions_per_s": float(per_call * 1e6 / us.mean()),
    }


def run(client: adaspace.Client, args: argparse.Namespace) -> List[Dict[str, float]]:
    low, high = np.zeros(args.dims), np.ones(args.dims)
    session = client.create_session(low, high, args.size, adaptation="off")
    rng = np.random.default_rng(0)
    one = rng.uniform(0, 1, size=(1, args.dims)).astype(np.float32)
    batch = rng.uniform(0, 1, size=(args.batch, args.dims)).astype(np.float32)
    rows = []
    try:
        k = min(args.k, session.info.points)
        single = {"nearest B=1": lambda: session.nearest(one, k, record=False)}
        batched = {f"nearest B={args.batch}": lambda: session.nearest(batch, k, record=False)}
        pinger = client.pinger()
        single["Ping (transport floor)"] = lambda: pinger.ping(b"")
        try:
            from sklearn.neighbors import KDTree
        except ImportError:
            print("scikit-learn not installed: KDTree rows skipped (pip install scikit-learn)")
        else:
            points = session.action_set().points  # box = unit cube here, as in `nearest`
            tree = KDTree(points)
            q1, qb = one.astype(np.float64), batch.astype(np.float64)
            single["sklearn KDTree.query B=1 (in-process)"] = lambda: tree.query(q1, k=k)
            batched[f"sklearn KDTree.query B={args.batch} (in-process)"] = lambda: tree.query(qb, k=k)
        timings = measure(single, args.iters, args.warmup)
        timings.update(measure(batched, max(args.iters // 4, 50), args.warmup // 4 + 1, block=10))
        pinger.close()
        order = ["nearest B=1", f"nearest B={args.batch}", "Ping (transport floor)"]
        order += [name for name in timings if name not in order]
        for name in order:
            rows.append(summary(name, timings[name], args.batch if f"B={args.batch}" in name else 1))
    finally:
        session.delete()
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", help="host:port of a running server (default: start one locally)")
    p.add_argument("--token")
    p.add_argument("--dims", type=int, default=1)
    p.add_argument("--size", type=int, default=255, help="discrete actions in the set")
    p.add_argument("--k", type=int, default=25)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--iters", type=int, default=5000)
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--json", action="store_true", help="print one JSON object per row")
    args = p.parse_args()

    if args.target:
        with adaspace.Client(args.target, token=args.token) as client:
            rows = run(client, args)
    else:
        with adaspace.LocalServer() as server, adaspace.Client(server.target) as client:
            rows = run(client, args)

    if args.json:
        for row in rows:
            print(json.dumps({**row, "dims": args.dims, "size": args.size, "k": args.k}))
        return
    print(
        f"dims={args.dims} size={args.size} K={args.k}  python {platform.python_version()}  "
        f"grpcio {__import__('grpc').__version__}"
    )
    print(f"{'':42s} {'p50 µs':>9s} {'p90 µs':>9s} {'p99 µs':>9s} {'proto-actions/s':>16s}")
    for r in rows:
        print(f"{r['name']:42s} {r['p50_us']:9.1f} {r['p90_us']:9.1f} {r['p99_us']:9.1f} {r['proto_actions_per_s']:16,.0f}")


if __name__ == "__main__":
    main()
