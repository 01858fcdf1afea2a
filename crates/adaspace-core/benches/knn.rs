//! Criterion benchmarks of the exact K-NN index: K=25 of 255 points in 1-D, K=100 of
//! 4681 in 3-D, small sets (scan vs k-d tree, which sets `SCAN_MAX_POINTS`), and index
//! build for 1 000 000 points.

use std::hint::black_box;

use adaspace_core::{Bounds, ErrorFn, Limits, PointSet, Scratch, Tree, TreeConfig};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::{rngs::StdRng, Rng, SeedableRng};

fn tree_set(dims: usize, size: usize) -> PointSet {
    let limits = Limits { max_size: 1 << 22, ..Limits::default() };
    let cfg = TreeConfig { dims, size, error_fn: ErrorFn::Square, max_depth: 24 };
    PointSet::from_tree(&Tree::new(cfg, &limits).unwrap(), &Bounds::unit(dims, &limits).unwrap(), 1)
}

fn queries(dims: usize, count: usize) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(11);
    (0..dims * count).map(|_| rng.random::<f64>()).collect()
}

fn query_bench(c: &mut Criterion, name: &str, set: &PointSet, k: usize) {
    let qs = queries(set.dims(), 1024);
    let mut scratch = Scratch::default();
    let mut i = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let q = &qs[i * set.dims()..(i + 1) * set.dims()];
            i = (i + 1) % 1024;
            black_box(set.nearest(black_box(q), k, &mut scratch).len())
        })
    });
}

fn knn(c: &mut Criterion) {
    query_bench(c, "knn 1d K=25 of 255", &tree_set(1, 255), 25);
    query_bench(c, "knn 3d K=100 of 4681", &tree_set(3, 4681), 100);
    query_bench(c, "knn 3d K=1 of 4681", &tree_set(3, 4681), 1);
    query_bench(c, "knn 4d K=25 of 4369", &tree_set(4, 4369), 25);
    // Where a scan stops paying: 2-D sets of 21 (scan) and 341 (k-d tree) points.
    query_bench(c, "knn 2d K=5 of 21", &tree_set(2, 21), 5);
    query_bench(c, "knn 2d K=5 of 85", &tree_set(2, 85), 5);
}

fn build(c: &mut Criterion) {
    let mut group = c.benchmark_group("index build");
    group.sample_size(10);
    let limits = Limits { max_size: 1 << 22, ..Limits::default() };
    let mut rng = StdRng::seed_from_u64(5);
    let unit: Vec<f64> = (0..3 * 1_000_000).map(|_| rng.random::<f64>()).collect();
    let bounds = Bounds::unit(3, &limits).unwrap();
    group.bench_function("point set of 1 000 000 points (3-D, sort + k-d tree)", |b| {
        b.iter(|| black_box(PointSet::from_unit_points(3, &unit, &bounds, 1).len()))
    });
    group.finish();
}

criterion_group!(benches, knn, build);
criterion_main!(benches);
