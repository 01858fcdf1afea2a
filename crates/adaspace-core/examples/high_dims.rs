//! The high-dimensional measurement of the core: generates the 6/8/17/32-D sample sets
//! (a concentrated unimodal Gaussian, a mixture, samples near a 2-D manifold) from fixed
//! seeds, adapts a tree of each split to each with the driver, and writes the data and
//! the tree's held-out errors for `benches/high_dims_anchor.py`, which adds KMeans with
//! the same k and writes the table. It also times one whole 17-D adaptation.
//!
//! `cargo run --release -p adaspace-core --example high_dims -- OUT_DIR`

use std::{fmt::Write as _, fs, path::PathBuf, time::Instant};

use adaspace_core::{
    adapt_with, baseline::UniformGrid, samples::to_csv, AdaptOptions, ErrorFn, Limits, Split, Tree,
    TreeConfig, UpdateRules,
};

#[path = "../benches/support/distributions.rs"]
mod distributions;
use distributions::samples;

fn main() {
    let out: PathBuf = std::env::args().nth(1).unwrap_or_else(|| "target/high-dims".into()).into();
    fs::create_dir_all(&out).expect("output directory");
    let limits = Limits { max_dims: Limits::HARD_MAX_DIMS, max_size: 1 << 20, ..Limits::default() };
    let options = AdaptOptions { max_iterations: 10, ..AdaptOptions::default() };
    let mut csv = String::from(
        "dims,distribution,k,split,train,test,initial_test_me,adapted_test_me,grid_test_me,adapt_seconds\n",
    );
    // The benchmark sets: each split at the README's k, adapted as in its quality table.
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/../../benches/data");
    let mut bench = String::from("set,dims,k,split,test_me\n");
    for (set, dims, k) in [("1d-bimodal", 1, 127), ("2d-lobe", 2, 341), ("4d-product", 4, 4369)] {
        let read = |file: &str| {
            let text = fs::read_to_string(format!("{data}/{set}/{file}")).expect("bench data");
            adaspace_core::samples::parse_csv(&text, dims).expect("valid csv")
        };
        let (train, test) = (read("train.csv"), read("test.csv"));
        for split in [Split::Full, Split::Widest] {
            let cfg = TreeConfig { dims, size: k, error_fn: ErrorFn::Direct, max_depth: 24 };
            let mut tree = Tree::with_split(cfg, split, UpdateRules::default(), &limits).unwrap();
            adapt_with(&mut tree, &train, &options);
            let me = tree.mean_error(&test);
            writeln!(bench, "{set},{dims},{k},{split},{me:.7}").unwrap();
            eprintln!("{set} {split}: test ME {me:.7}");
        }
    }
    fs::write(out.join("core-benchmark-sets.csv"), bench).unwrap();

    for dims in [6usize, 8, 17, 32] {
        for (s, kind) in ["unimodal", "mixture", "manifold"].into_iter().enumerate() {
            let seed = 100 * dims as u64 + s as u64;
            let train = samples(kind, dims, 20_000, seed, 1);
            let test = samples(kind, dims, 20_000, seed, 2);
            let name = format!("{dims}d-{kind}");
            fs::write(out.join(format!("{name}-train.csv")), to_csv(&train, dims)).unwrap();
            fs::write(out.join(format!("{name}-test.csv")), to_csv(&test, dims)).unwrap();
            let k = 1024;
            let grid =
                UniformGrid::new(dims, k, &limits).unwrap().mean_error(&test, ErrorFn::Direct);
            let splits: &[Split] = if dims <= Split::FULL_MAX_DIMS {
                &[Split::Full, Split::Widest]
            } else {
                &[Split::Widest]
            };
            for &split in splits {
                let cfg = TreeConfig { dims, size: k, error_fn: ErrorFn::Direct, max_depth: 24 };
                let mut tree =
                    Tree::with_split(cfg, split, UpdateRules::default(), &limits).unwrap();
                let initial = tree.mean_error(&test);
                let started = Instant::now();
                adapt_with(&mut tree, &train, &options);
                let seconds = started.elapsed().as_secs_f64();
                let adapted = tree.mean_error(&test);
                writeln!(
                    csv,
                    "{dims},{kind},{k},{split},20000,20000,{initial:.6},{adapted:.6},{grid:.6},{seconds:.3}"
                )
                .unwrap();
                eprintln!("{name} {split}: initial {initial:.5} adapted {adapted:.5} grid {grid:.5} ({seconds:.2} s)");
            }
        }
    }
    fs::write(out.join("core-quality.csv"), csv).unwrap();
}
