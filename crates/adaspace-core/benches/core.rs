//! Criterion benchmarks of the tree: one feed + update of the 4-D benchmark set
//! (k = 4369, 20 000 samples), the `adapt` driver's single iteration on it, and one
//! update at k = 1 000 000 (n = 3) after 1 000 000 samples, with k log k scaling points.
//! Also prints the tree's heap bytes per point at k = 1 000 000.

use std::hint::black_box;

use adaspace_core::{adapt, samples::parse_csv, ErrorFn, Limits, Tree, TreeConfig};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use rand::{rngs::StdRng, Rng, SeedableRng};

fn bench_set(name: &str, dims: usize) -> Vec<f64> {
    let path = format!("{}/../../benches/data/{name}/train.csv", env!("CARGO_MANIFEST_DIR"));
    parse_csv(&std::fs::read_to_string(path).expect("bench data"), dims).expect("valid csv")
}

/// A peaked 3-D PDF: a mixture of a few narrow Gaussians, so adaptation has work to do.
fn peaked_samples(count: usize, seed: u64) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    let centres = [[0.3, 0.6, 0.2], [0.7, 0.3, 0.8], [0.5, 0.5, 0.5]];
    let mut out = Vec::with_capacity(count * 3);
    for i in 0..count {
        let c = centres[i % centres.len()];
        for x in c {
            // Box-Muller: one normal draw per axis, sigma 0.08, clamped to the cube.
            let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
            let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            out.push((x + 0.08 * z).clamp(0.0, 1.0));
        }
    }
    out
}

fn feed_update_4d(c: &mut Criterion) {
    let limits = Limits::default();
    let samples = bench_set("4d-product", 4);
    let cfg = TreeConfig { dims: 4, size: 4369, error_fn: ErrorFn::Direct, max_depth: 24 };
    let fresh = Tree::new(cfg, &limits).unwrap();
    // An adapted tree: what a running session feeds and updates.
    let mut adapted = fresh.clone();
    adapt(&mut adapted, &samples, 5);
    c.bench_function("feed+update 4d k=4369 20k samples (initial tree)", |b| {
        b.iter_batched(
            || fresh.clone(),
            |mut t| {
                t.feed(black_box(&samples));
                black_box(t.update())
            },
            BatchSize::LargeInput,
        )
    });
    c.bench_function("feed+update 4d k=4369 20k samples (adapted tree)", |b| {
        b.iter_batched(
            || adapted.clone(),
            |mut t| {
                t.feed(black_box(&samples));
                black_box(t.update())
            },
            BatchSize::LargeInput,
        )
    });
    c.bench_function("adapt driver 1 iteration 4d k=4369 (with exact ME)", |b| {
        b.iter_batched(
            || fresh.clone(),
            |mut t| black_box(adapt(&mut t, &samples, 1)),
            BatchSize::LargeInput,
        )
    });
}

fn update_large(c: &mut Criterion) {
    let limits = Limits { max_size: 1 << 22, ..Limits::default() };
    let mut group = c.benchmark_group("update n=3 after k samples");
    group.sample_size(10);
    for k in [62_500usize, 250_000, 1_000_000] {
        let samples = peaked_samples(k, 7);
        let cfg = TreeConfig { dims: 3, size: k, error_fn: ErrorFn::Square, max_depth: 24 };
        // Bring the tree to k points first, as a running session would be: the first
        // updates prune much of the uniform start, so it takes a few to fill up.
        let mut tree = Tree::new(cfg, &limits).unwrap();
        for _ in 0..6 {
            tree.feed(&samples);
            tree.update();
        }
        tree.feed(&samples);
        let fed = tree;
        if k == 1_000_000 {
            eprintln!(
                "tree k={k}: {} points, {:.1} heap bytes per point",
                fed.len(),
                fed.heap_bytes() as f64 / fed.len() as f64
            );
        }
        group.bench_function(format!("update k={k}"), |b| {
            b.iter_batched(|| fed.clone(), |mut t| black_box(t.update()), BatchSize::LargeInput)
        });
        group.bench_function(format!("feed k={k} samples"), |b| {
            b.iter_batched(
                || fed.clone(),
                |mut t| black_box(t.feed(&samples)),
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, feed_update_4d, update_large);
criterion_main!(benches);
