"""Latency of `Session.nearest` from Python: round trip for one proto-action and for a
batch of 256 (p50/p90/p99), the `Ping` floor over the same kind of persistent stream,
and scikit-learn's in-process `KDTree.query` on the same point set as the anchor (that
row is skipped when scikit-learn is not installed), over each transport given, all rows
interleaved in one run so the machine's load falls on them alike.

    python bench_latency.py                         # a local server on TCP and a Unix socket
    python bench_latency.py --transport unix        # ... on the socket only
    python bench_latency.py --target 127.0.0.1:50051 --target unix:/run/adaspace.sock --json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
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


def transport_of(target: str) -> str:
    return "unix" if target.startswith("unix:") else "tcp"


def run(clients: Dict[str, adaspace.Client], args: argparse.Namespace) -> List[Dict[str, float]]:
    """`clients`: one per transport, all on the same server (the first makes the session)."""
    low, high = np.zeros(args.dims), np.ones(args.dims)
    first = next(iter(clients.values()))
    session = first.create_session(low, high, args.size, adaptation="off")
    rng = np.random.default_rng(0)
    one = rng.uniform(0, 1, size=(1, args.dims)).astype(np.float32)
    batch = rng.uniform(0, 1, size=(args.batch, args.dims)).astype(np.float32)
    rows = []
    pingers = []
    try:
        k = min(args.k, session.info.points)
        single: Dict[str, Callable[[], object]] = {}
        batched: Dict[str, Callable[[], object]] = {}
        for transport, client in clients.items():
            s = client.session(session.id)
            single[f"nearest B=1 [{transport}]"] = lambda s=s: s.nearest(one, k, record=False)
            batched[f"nearest B={args.batch} [{transport}]"] = lambda s=s: s.nearest(batch, k, record=False)
            pinger = client.pinger()
            pingers.append(pinger)
            single[f"Ping (transport floor) [{transport}]"] = lambda p=pinger: p.ping(b"")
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
        for name in timings:
            row = summary(name, timings[name], args.batch if f"B={args.batch}" in name else 1)
            row["transport"] = name.rsplit("[", 1)[1].rstrip("]") if name.endswith("]") else "in-process"
            rows.append(row)
        # The anchor's ratio: each row's p50 over sklearn's B=1 p50.
        anchor = next((r["p50_us"] for r in rows if r["name"].startswith("sklearn KDTree.query B=1 ")), None)
        for r in rows:
            r["p50_over_sklearn_b1"] = r["p50_us"] / anchor if anchor else float("nan")
    finally:
        for pinger in pingers:
            pinger.close()
        session.delete()
    return rows


def run_on(targets: List[str], args: argparse.Namespace) -> List[Dict[str, float]]:
    names = [transport_of(t) for t in targets]
    if len(set(names)) != len(names):
        raise SystemExit(f"one target per transport, got {targets}")
    clients = {name: adaspace.Client(t, token=args.token) for name, t in zip(names, targets)}
    try:
        return run(clients, args)
    finally:
        for c in clients.values():
            c.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--target",
        action="append",
        help="host:port or unix:PATH of a running server; repeat for several transports of the "
        "same server (default: start one locally)",
    )
    p.add_argument(
        "--transport",
        choices=["both", "tcp", "unix"],
        default="both",
        help="for the local server: listen on TCP, a Unix socket, or both (default)",
    )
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
        targets = args.target
        rows = run_on(targets, args)
    else:
        listen = {"tcp": ["127.0.0.1:0"], "unix": None, "both": ["127.0.0.1:0", None]}[args.transport]
        with tempfile.TemporaryDirectory(prefix="adaspace-bench-") as tmp:
            sock = "unix:" + os.path.join(tmp, "adaspace.sock")
            listen = [sock if x is None else x for x in listen]
            with adaspace.LocalServer(listen=listen) as server:
                rows = run_on(server.targets, args)

    if args.json:
        for row in rows:
            print(json.dumps({**row, "dims": args.dims, "size": args.size, "k": args.k}))
        return
    print(
        f"dims={args.dims} size={args.size} K={args.k}  python {platform.python_version()}  "
        f"grpcio {__import__('grpc').__version__}"
    )
    print(f"{'':50s} {'p50 µs':>9s} {'p90 µs':>9s} {'p99 µs':>9s} {'p50/sklearn':>11s} {'proto-actions/s':>16s}")
    for r in rows:
        print(
            f"{r['name']:50s} {r['p50_us']:9.1f} {r['p90_us']:9.1f} {r['p99_us']:9.1f} "
            f"{r['p50_over_sklearn_b1']:11.2f} {r['proto_actions_per_s']:16,.0f}"
        )


if __name__ == "__main__":
    main()
