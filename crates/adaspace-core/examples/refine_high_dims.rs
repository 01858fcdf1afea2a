//! The refinement's quality in many dimensions: on the 6/8/17/32-D sets of
//! `benches/support/distributions.rs` (a concentrated unimodal Gaussian, a mixture,
//! samples near a 2-D manifold; the seeds of `examples/high_dims.rs`), k = 1024, the
//! driver (10 iterations, default held-out fraction, each dims' default split) and then
//! the refinement at each step count, against KMeans's held-out error with the same k
//! (`docs/measurements/high-dims-quality.csv`, scikit-learn) and the uniform tree's.
//!
//! `cargo run --release -p adaspace-core --example refine_high_dims -- [OUT.csv]`

use std::{collections::HashMap, fmt::Write as _, fs, time::Instant};

use adaspace_core::{
    adapt_with,
    refine::{refine, RefineOptions},
    AdaptOptions, Bounds, ErrorFn, Limits, Split, Tree, TreeConfig, UpdateRules,
};

#[path = "../benches/support/distributions.rs"]
mod distributions;
use distributions::samples;

const KMEANS: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/measurements/high-dims-quality.csv");
const STEPS: [u32; 3] = [2, 8, 32];

/// KMeans's test error per (dims, distribution).
fn kmeans() -> HashMap<(usize, String), f64> {
    let text = fs::read_to_string(KMEANS).expect("docs/measurements/high-dims-quality.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name| header.iter().position(|h| *h == name).unwrap();
    let (d, k, m) = (col("dims"), col("distribution"), col("kmeans_test_me"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            ((f[d].parse().unwrap(), f[k].to_owned()), f[m].parse().unwrap())
        })
        .collect()
}

fn main() {
    let out = std::env::args().nth(1);
    let limits = Limits { max_dims: Limits::HARD_MAX_DIMS, max_size: 1 << 20, ..Limits::default() };
    let options = AdaptOptions { max_iterations: 10, ..AdaptOptions::default() };
    let kmeans = kmeans();
    let k = 1024;
    let mut csv = String::from(
        "dims,distribution,k,split,refine_steps,kept_step,uniform_tree_test_me,lattice_test_me,\
         refined_test_me,kmeans_test_me,lattice_ratio,refined_ratio,adapt_seconds,refine_seconds\n",
    );
    println!("| dims | set | split | lattice / KMeans | refined (steps: kept) / KMeans | uniform tree / KMeans | refine s |");
    println!("|---|---|---|---|---|---|---|");
    for dims in [6usize, 8, 17, 32] {
        for (s, kind) in ["unimodal", "mixture", "manifold"].into_iter().enumerate() {
            let seed = 100 * dims as u64 + s as u64;
            let train = samples(kind, dims, 20_000, seed, 1);
            let test = samples(kind, dims, 20_000, seed, 2);
            let split = Split::default_for(dims);
            let cfg = TreeConfig { dims, size: k, error_fn: ErrorFn::Direct, max_depth: 24 };
            let mut tree = Tree::with_split(cfg, split, UpdateRules::default(), &limits).unwrap();
            let uniform = tree.mean_error(&test);
            let started = Instant::now();
            adapt_with(&mut tree, &train, &options);
            let adapt_seconds = started.elapsed().as_secs_f64();
            let lattice = tree.mean_error(&test);
            let km = kmeans[&(dims, kind.to_owned())];
            let (fit, held) = options.holdout.split(&train, dims);
            let unit = Bounds::unit(dims, &limits).unwrap();
            for steps in STEPS {
                let started = Instant::now();
                let r = refine(
                    &tree,
                    &fit,
                    &held,
                    &RefineOptions { max_steps: steps, ..RefineOptions::default() },
                );
                let refine_seconds = started.elapsed().as_secs_f64();
                let refined = r.point_set(&unit, 1).mean_error(&test, ErrorFn::Direct);
                writeln!(
                    csv,
                    "{dims},{kind},{k},{split},{steps},{},{uniform:.6},{lattice:.6},{refined:.6},{km:.6},{:.3},{:.3},{adapt_seconds:.3},{refine_seconds:.3}",
                    r.report.best_step,
                    lattice / km,
                    refined / km,
                )
                .unwrap();
                println!(
                    "| {dims} | {kind} | {split} | {:.2} | {:.2} ({steps}: {}) | {:.2} | {refine_seconds:.2} |",
                    lattice / km,
                    refined / km,
                    r.report.best_step,
                    uniform / km,
                );
            }
        }
    }
    match out {
        Some(path) => fs::write(path, csv).expect("output file"),
        None => eprint!("{csv}"),
    }
}
