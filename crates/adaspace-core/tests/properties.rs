//! Property tests of the pure core against its invariants and a brute-force K-NN oracle:
//! after any sequence of feeds and updates the tree stays a valid tree of its split
//! (2^n-ary or binary) of at most k distinct lattice nodes, and every K-NN answer
//! equals sorting all points.

use std::collections::HashSet;

use adaspace_core::{
    adapt_with, testing::brute_force_nearest, AdaptOptions, Bounds, ErrorFn, Expansion, Holdout,
    Limits, PointSet, Scratch, Split, Tree, TreeConfig, UpdateRules,
};

/// Largest dims the scenarios draw (the binary split's go past the 2^n tree's 4).
const MAX_DIMS: usize = 8;

fn limits() -> Limits {
    Limits { max_dims: Limits::HARD_MAX_DIMS, ..Limits::default() }
}
use proptest::prelude::*;

fn error_fn() -> impl Strategy<Value = ErrorFn> {
    prop_oneof![
        Just(ErrorFn::Direct),
        Just(ErrorFn::Square),
        Just(ErrorFn::Sqrt),
        (0.1f64..4.0).prop_map(ErrorFn::Power),
    ]
}

/// A sample coordinate: mostly uniform, sometimes exactly on the lattice (split planes,
/// points, corners), where ties and boundary cases live.
fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => 0.0f64..=1.0,
        1 => (0u32..=16).prop_map(|i| i as f64 / 16.0),
        1 => 0.2f64..0.3,
    ]
}

#[derive(Debug, Clone)]
struct Scenario {
    cfg: TreeConfig,
    split: Split,
    rules: UpdateRules,
    /// Each step feeds one batch of samples and then updates.
    batches: Vec<Vec<f64>>,
}

impl Scenario {
    fn tree(&self) -> Tree {
        Tree::with_split(self.cfg, self.split, self.rules, &limits()).unwrap()
    }
}

/// The 2^n tree up to 4 dims in both modes, or the binary split up to 8 dims (demand
/// mode only), half and half.
fn shape() -> impl Strategy<Value = (usize, Split, Expansion)> {
    let expansion = prop_oneof![Just(Expansion::Demand), Just(Expansion::Thesis)];
    prop_oneof![
        (1usize..=4, expansion).prop_map(|(d, e)| (d, Split::Full, e)),
        (1usize..=MAX_DIMS).prop_map(|d| (d, Split::Widest, Expansion::Demand)),
    ]
}

fn scenario() -> impl Strategy<Value = Scenario> {
    (shape(), 1usize..300, error_fn(), 2u32..12, 1usize..5, 0u32..3).prop_flat_map(
        |((dims, split, expansion), size, error_fn, max_depth, steps, min_level)| {
            let cfg = TreeConfig { dims, size, error_fn, max_depth };
            // A floor that does not fit is refused (tested elsewhere): use none then.
            let mut rules = UpdateRules { expansion, min_level };
            if rules.validate_for(&cfg, split).is_err() {
                rules.min_level = 0;
            }
            let batch = prop::collection::vec(prop::collection::vec(coord(), dims), 0..120)
                .prop_map(|rows| rows.concat());
            prop::collection::vec(batch, steps).prop_map(move |batches| Scenario {
                cfg,
                split,
                rules,
                batches,
            })
        },
    )
}

/// Every node of levels `0..=min_level` is there.
fn check_floor(tree: &Tree, min_level: u32) -> Result<(), TestCaseError> {
    let mut at_or_above = 0u64;
    tree.for_each_node(|n| at_or_above += u64::from(n.level() as u32 <= min_level));
    prop_assert_eq!(at_or_above, tree.split().full_size(tree.dims(), min_level).unwrap());
    Ok(())
}

/// Level and lattice coordinate of one axis of a binary node's heap code.
fn decode(code: u32) -> (u32, u32) {
    let l = 31 - code.leading_zeros();
    (l, code ^ (1 << l))
}

/// Nodes the depth limit lets a tree of this split hold at most.
fn room(cfg: &TreeConfig, split: Split) -> u64 {
    let height = match split {
        Split::Full => cfg.max_depth,
        Split::Widest => (cfg.dims as u32 * cfg.max_depth).min(255),
    };
    split.full_size(cfg.dims, height).unwrap_or(u64::MAX)
}

fn check_tree_invariants(tree: &Tree) -> Result<(), TestCaseError> {
    if tree.split() == Split::Widest {
        return check_binary_invariants(tree);
    }
    let cfg = *tree.config();
    prop_assert!(tree.len() <= cfg.size, "size {} above k {}", tree.len(), cfg.size);
    let mut keys = HashSet::new();
    tree.for_each_node(|n| {
        keys.insert((n.level(), n.coords().to_vec()));
    });
    prop_assert_eq!(keys.len(), tree.len(), "two nodes share a key, so a point");
    let mut roots = 0;
    let mut failure = None;
    tree.for_each_node(|n| {
        let level = n.level();
        if level as u32 > cfg.max_depth {
            failure = Some(format!("node at level {level} beyond max depth {}", cfg.max_depth));
        }
        // Lattice coordinates below 2^level: the cell lies inside the unit cube, and
        // distinct keys of one level are distinct, hence non-overlapping, cells.
        if n.coords().iter().any(|&c| (c as u64) >= 1u64 << level) {
            failure = Some(format!("node {:?} at level {level} is off the lattice", n.coords()));
        }
        let mut p = vec![0.0; cfg.dims];
        n.write_point(&mut p);
        if p.iter().any(|&x| !(0.0..=1.0).contains(&x)) {
            failure = Some(format!("point {p:?} outside the unit cube"));
        }
        match n.parent_coords() {
            None => roots += 1,
            Some((pl, pc)) => {
                let expected: Vec<u32> = n.coords().iter().map(|c| c >> 1).collect();
                if pl + 1 != level || pc != expected.as_slice() {
                    failure = Some("parent link does not match the key".into());
                } else if !keys.contains(&(pl, pc.to_vec())) {
                    failure = Some(format!("parent of {:?} missing", n.coords()));
                }
            }
        }
    });
    prop_assert_eq!(roots, 1);
    if let Some(f) = failure {
        return Err(TestCaseError::fail(f));
    }
    Ok(())
}

/// The binary split's form of [`check_tree_invariants`]: every node's heap codes name a
/// box within the depth limit whose halvings add up to its level, and it halves its
/// parent along exactly one axis, the same axis for both children.
fn check_binary_invariants(tree: &Tree) -> Result<(), TestCaseError> {
    let cfg = *tree.config();
    prop_assert!(tree.len() <= cfg.size, "size {} above k {}", tree.len(), cfg.size);
    let mut keys = std::collections::HashMap::new();
    tree.for_each_node(|n| {
        keys.insert(n.coords().to_vec(), n.level());
    });
    prop_assert_eq!(keys.len(), tree.len(), "two nodes share a box, so a point");
    let mut points = HashSet::new();
    let mut axis_of_parent = std::collections::HashMap::new();
    let mut failure = None;
    let mut roots = 0;
    tree.for_each_node(|n| {
        let levels: Vec<u32> = n.coords().iter().map(|&c| decode(c).0).collect();
        if n.coords().contains(&0) || levels.iter().any(|&l| l > cfg.max_depth) {
            failure = Some(format!("node {:?} is off the lattice", n.coords()));
            return;
        }
        if levels.iter().sum::<u32>() != n.level() as u32 {
            failure = Some(format!("node {:?} is not at level {}", n.coords(), n.level()));
        }
        let mut p = vec![0.0; cfg.dims];
        n.write_point(&mut p);
        if p.iter().any(|&x| !(0.0..=1.0).contains(&x)) {
            failure = Some(format!("point {p:?} outside the unit cube"));
        }
        points.insert(p.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        match n.parent_coords() {
            None => roots += 1,
            Some((pl, pc)) => {
                let differ: Vec<usize> =
                    (0..cfg.dims).filter(|&j| pc[j] != n.coords()[j]).collect();
                if pl + 1 != n.level()
                    || differ.len() != 1
                    || pc[differ[0]] != n.coords()[differ[0]] >> 1
                {
                    failure = Some("parent link does not halve the parent".into());
                } else if !keys.contains_key(pc) {
                    failure = Some(format!("parent of {:?} missing", n.coords()));
                } else if *axis_of_parent.entry(pc.to_vec()).or_insert(differ[0]) != differ[0] {
                    failure = Some(format!("parent {pc:?} split along two axes"));
                }
            }
        }
    });
    prop_assert_eq!(roots, 1);
    prop_assert_eq!(points.len(), tree.len(), "two nodes share a point");
    if let Some(f) = failure {
        return Err(TestCaseError::fail(f));
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn feeds_and_updates_keep_the_tree_valid(s in scenario()) {
        let limits = limits();
        let mut tree = s.tree();
        check_tree_invariants(&tree)?;
        // Where the depth limit allows k points, the demand mode holds exactly k after
        // every update.
        let k = (s.cfg.size as u64).min(room(&s.cfg, s.split)) as usize;
        for batch in &s.batches {
            let before = tree.len();
            tree.feed(batch);
            let report = tree.update();
            prop_assert_eq!(report.size, tree.len());
            prop_assert_eq!(report.unplaced, s.cfg.size - tree.len());
            prop_assert_eq!(before + report.expanded - report.pruned, tree.len());
            if s.rules.expansion == Expansion::Demand {
                prop_assert_eq!(tree.len(), k, "the demand mode must hold k points");
            }
            check_tree_invariants(&tree)?;
            check_floor(&tree, s.rules.min_level)?;
            let back =
                Tree::from_snapshot_with_rules(&tree.snapshot(), s.rules, &limits).unwrap();
            prop_assert_eq!(back.fingerprint(), tree.fingerprint());
            prop_assert_eq!(back.len(), tree.len());
        }
    }

    #[test]
    fn the_trees_exact_search_equals_brute_force(
        s in scenario(), queries in prop::collection::vec(prop::collection::vec(coord(), MAX_DIMS), 1..40)
    ) {
        let limits = limits();
        let mut tree = s.tree();
        for batch in &s.batches {
            let set = PointSet::from_tree(&tree, &Bounds::unit(s.cfg.dims, &limits).unwrap(), 0);
            let want = |rows: &[f64]| -> Vec<f64> {
                rows.chunks_exact(s.cfg.dims)
                    .map(|x| s.cfg.error_fn.of_squared(brute_force_nearest(set.unit_points(), s.cfg.dims, x, 1)[0].dist2))
                    .collect()
            };
            let mut got = Vec::new();
            // The exact errors a feed reports are those of the set it was fed to.
            tree.feed_exact(batch, &mut got);
            prop_assert_eq!(&got, &want(batch));
            let q: Vec<f64> = queries.iter().flat_map(|q| q[..s.cfg.dims].to_vec()).collect();
            tree.exact_errors(&q, &mut got);
            prop_assert_eq!(&got, &want(&q));
            tree.update();
        }
    }

    #[test]
    fn a_sample_is_counted_once_at_a_node_no_nearer_than_the_exact_nearest(
        s in scenario(), x in prop::collection::vec(coord(), MAX_DIMS)
    ) {
        let limits = limits();
        let mut tree = Tree::with_split(s.cfg, s.split, UpdateRules::default(), &limits).unwrap();
        for batch in &s.batches {
            tree.feed(batch);
            tree.update();
        }
        let x = &x[..s.cfg.dims];
        // Demand mode (Tree::new): the nearest node on the walk takes the sample's error.
        let before = errors(&tree);
        let report = tree.feed(x);
        prop_assert_eq!(report.samples, 1);
        let after = errors(&tree);
        let changed: Vec<_> = before.iter().zip(&after).filter(|(a, b)| a != b).collect();
        prop_assert!(changed.len() <= 1, "one sample changed {} nodes", changed.len());
        let added: f64 = after.iter().sum::<f64>() - before.iter().sum::<f64>();
        prop_assert!((added - report.walk_mean_error).abs() <= 1e-12);
        let set = PointSet::from_tree(&tree, &Bounds::unit(s.cfg.dims, &limits).unwrap(), 0);
        let exact = set.mean_error(x, s.cfg.error_fn);
        prop_assert!(report.walk_mean_error >= exact - 1e-12);
    }

    #[test]
    fn the_driver_never_ends_worse_than_it_started(
        s in scenario(), iterations in 1u32..6, fraction in prop_oneof![Just(0.0), 0.05f64..0.9]
    ) {
        let limits = limits();
        let mut tree = s.tree();
        let start = tree.fingerprint();
        let samples = s.batches.concat();
        let options = AdaptOptions { max_iterations: iterations, holdout: Holdout::new(fraction).unwrap() };
        let run = adapt_with(&mut tree, &samples, &options);
        let out = &run.outcome;
        if fraction == 0.0 {
            // Without validation: never worse on the samples themselves.
            prop_assert!(out.final_mean_error <= out.initial_mean_error);
            prop_assert_eq!(run.holdout.samples, 0);
        } else if out.changed {
            // With validation, a new shape only when the held-out samples say it is
            // better by more than their noise.
            let test = run.holdout.comparison.unwrap();
            prop_assert!(test.better && run.holdout.error_after < run.holdout.error_before);
        } else {
            prop_assert_eq!(tree.fingerprint(), start);
            prop_assert_eq!(out.final_mean_error, out.initial_mean_error);
            prop_assert_eq!(run.holdout.error_after, run.holdout.error_before);
        }
        let set = PointSet::from_tree(&tree, &Bounds::unit(s.cfg.dims, &limits).unwrap(), 0);
        prop_assert!((set.mean_error(&samples, s.cfg.error_fn) - out.final_mean_error).abs() <= 1e-12);
        check_tree_invariants(&tree)?;
    }

    #[test]
    fn knn_equals_brute_force_on_adapted_sets(
        s in scenario(), queries in prop::collection::vec(prop::collection::vec(coord(), MAX_DIMS), 1..20),
        k in 1usize..40,
    ) {
        let limits = limits();
        let mut tree = s.tree();
        for batch in &s.batches {
            tree.feed(batch);
            tree.update();
        }
        let set = PointSet::from_tree(&tree, &Bounds::unit(s.cfg.dims, &limits).unwrap(), 0);
        let mut scratch = Scratch::default();
        for q in &queries {
            let q = &q[..s.cfg.dims];
            let got = set.nearest(q, k, &mut scratch).to_vec();
            let want = brute_force_nearest(set.unit_points(), s.cfg.dims, q, k.min(set.len()));
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn knn_equals_brute_force_on_arbitrary_points(
        dims in 1usize..=6,
        raw in prop::collection::vec(coord(), 6..3000),
        queries in prop::collection::vec(coord(), 6..120),
        k in 1usize..64,
    ) {
        let mut pts: Vec<Vec<f64>> = raw.chunks_exact(dims).map(|c| c.to_vec()).collect();
        pts.sort_by(|a, b| a.partial_cmp(b).unwrap());
        pts.dedup();
        let unit = pts.concat();
        let set = PointSet::from_unit_points(
            dims, &unit, &Bounds::unit(dims, &Limits::default()).unwrap(), 0,
        );
        let mut scratch = Scratch::default();
        for q in queries.chunks_exact(dims) {
            let got = set.nearest(q, k, &mut scratch).to_vec();
            let want = brute_force_nearest(set.unit_points(), dims, q, k.min(set.len()));
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn knn_equals_brute_force_in_high_dims(
        dims in 5usize..=40,
        rows in 49usize..400,
        seed in prop::collection::vec(coord(), 40 * 400),
        queries in prop::collection::vec(coord(), 40 * 8),
        k in prop_oneof![Just(1usize), 1usize..80],
        coarse in any::<bool>(),
    ) {
        // Clustered rows (a row's tail repeats its head), so boxes of blocks differ in
        // size; on a coarse lattice, many distances tie exactly at the K-th.
        let snap = |v: f64| if coarse { (v * 4.0).round() / 4.0 } else { v };
        let mut pts: Vec<Vec<f64>> = seed
            .chunks_exact(40)
            .take(rows)
            .map(|c| {
                (0..dims).map(|j| snap(if j >= 3 && c[j] < 0.5 { c[j % 3] } else { c[j] })).collect()
            })
            .collect();
        pts.sort_by(|a, b| a.partial_cmp(b).unwrap());
        pts.dedup();
        let unit = pts.concat();
        let limits = limits();
        let set = PointSet::from_unit_points(dims, &unit, &Bounds::unit(dims, &limits).unwrap(), 0);
        let mut scratch = Scratch::default();
        for q in queries.chunks_exact(40) {
            let q: Vec<f64> = q[..dims].iter().map(|&v| snap(v)).collect();
            let q = q.as_slice();
            let got = set.nearest(q, k, &mut scratch).to_vec();
            let want = brute_force_nearest(set.unit_points(), dims, q, k.min(set.len()));
            prop_assert_eq!(got, want);
            prop_assert_eq!(set.nearest_dist2(q), brute_force_nearest(set.unit_points(), dims, q, 1)[0].dist2);
        }
    }

    #[test]
    fn normalization_round_trips(
        dims in 1usize..=64,
        seed in prop::collection::vec((-1e6f64..1e6, 1e-3f64..1e6, 0.0f64..=1.0), 64),
    ) {
        let seed = &seed[..dims];
        let low: Vec<f64> = seed.iter().map(|s| s.0).collect();
        let high: Vec<f64> = seed.iter().map(|s| s.0 + s.1).collect();
        let b = Bounds::new(low.clone(), high.clone(), &limits()).unwrap();
        let unit: Vec<f64> = seed.iter().map(|s| s.2).collect();
        let mut boxed = vec![0.0; dims];
        b.to_box(&unit, &mut boxed);
        let mut back = vec![0.0; dims];
        b.to_unit(&boxed, &mut back);
        for j in 0..dims {
            prop_assert!(boxed[j] >= low[j] - 1e-9 && boxed[j] <= high[j] + 1e-9);
            prop_assert!((back[j] - unit[j]).abs() <= 1e-9, "axis {j}: {} vs {}", back[j], unit[j]);
        }
    }
}

fn errors(tree: &Tree) -> Vec<f64> {
    let mut v = Vec::new();
    tree.for_each_node(|n| v.push(n.error()));
    v
}
