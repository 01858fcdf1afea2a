//! The thesis mode against the thesis author's reference implementation: from the
//! initial tree, one feed of each benchmark set's `train.csv` (direct error function)
//! and one update must give the reference's point set, with a Jaccard overlap of at
//! least 0.98. The reference's point sets (`benches/data/<set>/reference_points_1update.csv`)
//! were produced by running the reference's own code on the same files, started from
//! the same initial tree (see `docs/ALGORITHM.md`, "The thesis mode").

use std::collections::HashSet;

use adaspace_core::{
    samples::parse_csv, ErrorFn, Expansion, Limits, Tree, TreeConfig, UpdateRules,
};

fn read(set: &str, file: &str, dims: usize) -> Vec<f64> {
    let path = format!("{}/../../benches/data/{set}/{file}", env!("CARGO_MANIFEST_DIR"));
    parse_csv(&std::fs::read_to_string(&path).expect("bench data"), dims).expect("valid csv")
}

/// Points as exact integers on the 2^-30 lattice (every node point is dyadic).
fn keys(points: &[f64], dims: usize) -> HashSet<Vec<i64>> {
    points
        .chunks_exact(dims)
        .map(|p| p.iter().map(|v| (v * (1u64 << 30) as f64) as i64).collect())
        .collect()
}

fn one_thesis_update(dims: usize, size: usize, train: &[f64]) -> Vec<f64> {
    let cfg = TreeConfig { dims, size, error_fn: ErrorFn::Direct, max_depth: 24 };
    let rules = UpdateRules { expansion: Expansion::Thesis, min_level: 0 };
    let mut tree = Tree::with_rules(cfg, rules, &Limits::default()).unwrap();
    tree.feed(train);
    tree.update();
    let mut out = Vec::new();
    let mut p = vec![0.0; dims];
    tree.for_each_node(|n| {
        n.write_point(&mut p);
        out.extend_from_slice(&p);
    });
    out
}

#[test]
fn one_update_reproduces_the_reference_on_every_benchmark_set() {
    for (set, dims, size) in [("1d-bimodal", 1, 127), ("2d-lobe", 2, 341), ("4d-product", 4, 4369)]
    {
        let ours = keys(&one_thesis_update(dims, size, &read(set, "train.csv", dims)), dims);
        let reference = keys(&read(set, "reference_points_1update.csv", dims), dims);
        let jaccard =
            ours.intersection(&reference).count() as f64 / ours.union(&reference).count() as f64;
        eprintln!("{set}: ours {} reference {} jaccard {jaccard:.4}", ours.len(), reference.len());
        assert!(jaccard >= 0.98, "{set}: Jaccard overlap {jaccard:.4} below 0.98");
    }
}
