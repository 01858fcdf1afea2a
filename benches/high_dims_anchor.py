"""Anchors of the high-dimensional measurements, in-process and on one thread.

K-NN: scikit-learn's KDTree and a brute-force numpy scan on the points and queries the
criterion bench `high_dims` wrote (its `*-points.f64`, `*-queries.f64`, `*.txt`), with
the bench's own figure read from criterion's estimates when present.
Quality: KMeans with the same k on the train/test sets that the core's `high_dims`
example wrote, beside its `core-quality.csv` and `core-benchmark-sets.csv`.

Writes `high-dims.md` and `high-dims-*.csv` to the output directory.

    python benches/high_dims_anchor.py DATA_DIR CRITERION_DIR OUT_DIR
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import csv  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from sklearn.cluster import KMeans  # noqa: E402
from sklearn.neighbors import KDTree  # noqa: E402

K = 64


def per_query(fn, queries, repeat=3):
    """Best of `repeat` mean seconds per query of fn(q) over the queries."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for q in queries:
            fn(q)
        best = min(best, (time.perf_counter() - start) / len(queries))
    return best


def criterion_mean(criterion_dir, case):
    """The bench's mean time per query (s), from criterion's estimates."""
    for path in pathlib.Path(criterion_dir).glob(f"knn {case}*/new/estimates.json"):
        return json.loads(path.read_text())["mean"]["point_estimate"] * 1e-9
    return None


def knn_rows(data, criterion_dir):
    rows = []
    for case in ("17d", "6d"):
        meta = data / f"{case}.txt"
        if not meta.exists():
            continue
        dims, k, _ = (int(v) for v in meta.read_text().split())
        points = np.fromfile(data / f"{case}-points.f64", dtype="<f8").reshape(k, dims)
        queries = np.fromfile(data / f"{case}-queries.f64", dtype="<f8").reshape(-1, dims)
        tree = KDTree(points)
        kd = per_query(lambda q: tree.query(q[None, :], k=K), queries[:200])

        def scan(q):
            d = ((points - q) ** 2).sum(axis=1)
            near = np.argpartition(d, K)[:K]
            return near[np.argsort(d[near], kind="stable")]

        brute = per_query(scan, queries[:200])
        # Both anchors find the same K (exactness is the Rust property tests' job).
        got = tree.query(queries[:1], k=K, return_distance=False)[0]
        assert set(got) == set(scan(queries[0])), "anchors disagree"
        ours = criterion_mean(criterion_dir, case)
        rows.append(
            {
                "case": case,
                "dims": dims,
                "k": k,
                "K": K,
                "adaspace_us": None if ours is None else round(ours * 1e6, 2),
                "kdtree_us": round(kd * 1e6, 1),
                "numpy_scan_us": round(brute * 1e6, 1),
            }
        )
    return rows


def mean_distance(points, centres):
    tree = KDTree(centres)
    d, _ = tree.query(points, k=1)
    return float(d.mean())


def quality_rows(data):
    rows = []
    by_set = {}
    with open(data / "core-quality.csv") as f:
        for r in csv.DictReader(f):
            by_set.setdefault((r["dims"], r["distribution"], r["k"]), []).append(r)
    for (dims, dist, k), results in by_set.items():
        name = f"{dims}d-{dist}"
        train = np.loadtxt(data / f"{name}-train.csv", delimiter=",", ndmin=2)
        test = np.loadtxt(data / f"{name}-test.csv", delimiter=",", ndmin=2)
        km = KMeans(n_clusters=int(k), n_init=1, max_iter=100, random_state=0).fit(train)
        km_me = mean_distance(test, km.cluster_centers_)
        for r in results:
            adapted = float(r["adapted_test_me"])
            rows.append(
                {
                    "dims": int(dims),
                    "distribution": dist,
                    "k": int(k),
                    "split": r["split"],
                    "adapted_test_me": adapted,
                    "kmeans_test_me": round(km_me, 6),
                    "ratio_to_kmeans": round(adapted / km_me, 3),
                    "uniform_tree_test_me": float(r["initial_test_me"]),
                    "grid_test_me": float(r["grid_test_me"]),
                    "adapt_seconds": float(r["adapt_seconds"]),
                }
            )
    return rows


def write_csv(path, rows):
    if not rows:
        return
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def table(rows):
    if not rows:
        return ""
    head = list(rows[0])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(r[h]) for h in head) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main():
    data, criterion_dir, out = (pathlib.Path(a) for a in sys.argv[1:4])
    out.mkdir(parents=True, exist_ok=True)
    knn = knn_rows(data, criterion_dir)
    write_csv(out / "high-dims-knn.csv", knn)
    quality = quality_rows(data) if (data / "core-quality.csv").exists() else []
    write_csv(out / "high-dims-quality.csv", quality)
    bench_sets = []
    if (data / "core-benchmark-sets.csv").exists():
        with open(data / "core-benchmark-sets.csv") as f:
            bench_sets = list(csv.DictReader(f))
    (out / "high-dims-anchors.md").write_text(
        "## K-NN (one thread, per query)\n\n"
        + table(knn)
        + "\n## Held-out quality (mean distance, k = 1024, 20 000 train / 20 000 test)\n\n"
        + table(quality)
        + "\n## Benchmark sets, both splits\n\n"
        + table(bench_sets)
    )
    print(table(knn))
    print(table(quality))
    print(table(bench_sets))


if __name__ == "__main__":
    main()
