//! Criterion benchmarks of the high-dimensional targets, one thread: exact K = 64
//! nearest neighbours in an adapted 17-D set of k = 65 536 points and a 6-D set of
//! k = 4 161, queries drawn from the training distribution; and the whole adaptation
//! (driver, 3 iterations, 20 000 samples) of the 17-D tree. Before timing, each K-NN
//! case writes its points and queries (raw little-endian f64) and a one-line
//! description to `$ADASPACE_BENCH_DATA` (default `target/high-dims`) so that
//! `benches/high_dims_anchor.py` times scikit-learn's KDTree and a numpy scan on the
//! same data; the point set's bytes per point at k = 10^6 (17-D) are printed.

#[path = "support/distributions.rs"]
mod distributions;

use std::{fs, hint::black_box, path::PathBuf};

use adaspace_core::{
    adapt_with, AdaptOptions, Bounds, ErrorFn, Limits, PointSet, Scratch, Split, Tree, TreeConfig,
    UpdateRules,
};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use distributions::samples;

fn limits() -> Limits {
    Limits { max_dims: Limits::HARD_MAX_DIMS, max_size: 1 << 22, ..Limits::default() }
}

fn out_dir() -> PathBuf {
    let dir = std::env::var("ADASPACE_BENCH_DATA").map(PathBuf::from).unwrap_or_else(|_| {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../target/high-dims"))
    });
    fs::create_dir_all(&dir).expect("bench data directory");
    dir
}

fn raw(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A tree of `k` points adapted (3 iterations) to 20 000 unimodal samples.
fn adapted(dims: usize, k: usize, split: Split) -> (Tree, Vec<f64>) {
    let cfg = TreeConfig { dims, size: k, error_fn: ErrorFn::Square, max_depth: 24 };
    let mut tree = Tree::with_split(cfg, split, UpdateRules::default(), &limits()).unwrap();
    let train = samples("unimodal", dims, 20_000, 7, 1);
    adapt_with(&mut tree, &train, &AdaptOptions { max_iterations: 3, ..Default::default() });
    (tree, train)
}

fn knn_case(c: &mut Criterion, name: &str, dims: usize, k: usize) {
    let (tree, _) = adapted(dims, k, Split::default_for(dims));
    let set = PointSet::from_tree(&tree, &Bounds::unit(dims, &limits()).unwrap(), 1);
    let queries = samples("unimodal", dims, 1024, 7, 3);
    let dir = out_dir();
    fs::write(dir.join(format!("{name}-points.f64")), raw(set.unit_points())).unwrap();
    fs::write(dir.join(format!("{name}-queries.f64")), raw(&queries)).unwrap();
    fs::write(dir.join(format!("{name}.txt")), format!("{dims} {} 64\n", set.len())).unwrap();
    let mut scratch = Scratch::default();
    let mut i = 0;
    c.bench_function(
        &format!("knn {name} K=64 of {} (adapted, queries from the samples)", set.len()),
        |b| {
            b.iter(|| {
                let q = &queries[i * dims..(i + 1) * dims];
                i = (i + 1) % 1024;
                black_box(set.nearest(black_box(q), 64, &mut scratch).len())
            })
        },
    );
}

fn knn(c: &mut Criterion) {
    knn_case(c, "17d", 17, 65_536);
    knn_case(c, "6d", 6, 4_161);
}

fn adapt_17d(c: &mut Criterion) {
    let mut group = c.benchmark_group("adapt");
    group.sample_size(10);
    let dims = 17;
    let cfg = TreeConfig { dims, size: 65_536, error_fn: ErrorFn::Direct, max_depth: 24 };
    let fresh = Tree::with_split(cfg, Split::Widest, UpdateRules::default(), &limits()).unwrap();
    let train = samples("unimodal", dims, 20_000, 7, 1);
    let options = AdaptOptions { max_iterations: 3, ..Default::default() };
    group.bench_function("driver 3 iterations 17d k=65536 20k samples", |b| {
        b.iter_batched(
            || fresh.clone(),
            |mut t| black_box(adapt_with(&mut t, &train, &options)),
            BatchSize::LargeInput,
        )
    });
    group.finish();
}

fn memory(_: &mut Criterion) {
    let dims = 17;
    let len = 1_000_000;
    let unit = samples("unimodal", dims, len, 9, 1);
    let set = PointSet::from_unit_points(dims, &unit, &Bounds::unit(dims, &limits()).unwrap(), 1);
    eprintln!(
        "point set 17-D, {} points: {:.1} bytes per point (points, keys, levels and index)",
        set.len(),
        set.heap_bytes() as f64 / set.len() as f64
    );
}

criterion_group!(benches, knn, adapt_17d, memory);
criterion_main!(benches);
