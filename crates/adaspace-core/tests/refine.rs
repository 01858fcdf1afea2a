//! Property tests of the refinement (`adaspace_core::refine`) against a brute-force
//! oracle: it never raises the training error, keeps its points in the unit cube,
//! distinct and as many as it was given, is deterministic, keeps the tree's keys, and
//! the point set it gives answers K-NN exactly.

use std::collections::HashSet;

use adaspace_core::{
    adapt_with,
    refine::{adapt_refined, refine, refine_from, refine_points, RefineOptions},
    testing::brute_force_nearest,
    AdaptOptions, Bounds, ErrorFn, Holdout, Limits, Scratch, Tree, TreeConfig,
};
use proptest::prelude::*;

fn limits() -> Limits {
    Limits { max_dims: Limits::HARD_MAX_DIMS, ..Limits::default() }
}

/// Mean `EF` from each sample to its nearest point, by sorting all points.
fn oracle_error(points: &[f64], dims: usize, samples: &[f64], error_fn: ErrorFn) -> f64 {
    let count = samples.len() / dims;
    let total: f64 = samples
        .chunks_exact(dims)
        .map(|x| error_fn.of_squared(brute_force_nearest(points, dims, x, 1)[0].dist2))
        .sum();
    total / count.max(1) as f64
}

fn error_fn() -> impl Strategy<Value = ErrorFn> {
    prop_oneof![
        Just(ErrorFn::Direct),
        Just(ErrorFn::Square),
        Just(ErrorFn::Sqrt),
        (0.1f64..4.0).prop_map(ErrorFn::Power),
    ]
}

/// A coordinate: mostly uniform, sometimes on a coarse grid (coinciding samples and
/// samples on a point, where the weights of the direct error are capped), sometimes
/// on the bounds.
fn coord() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => 0.0f64..=1.0,
        2 => (0u32..=8).prop_map(|i| i as f64 / 8.0),
        1 => Just(0.0),
        1 => Just(1.0),
    ]
}

/// `dims`, distinct points, training samples and held-out samples.
fn scenario() -> impl Strategy<Value = (usize, Vec<f64>, Vec<f64>, Vec<f64>)> {
    (1usize..=4).prop_flat_map(|dims| {
        (
            Just(dims),
            prop::collection::vec(prop::collection::vec(coord(), dims), 1..60),
            prop::collection::vec(coord(), dims..=dims * 300),
            prop::collection::vec(coord(), 0..=dims * 60),
        )
            .prop_map(|(dims, points, train, held)| {
                let mut seen = HashSet::new();
                let points: Vec<f64> = points
                    .into_iter()
                    .filter(|p| seen.insert(p.iter().map(|v| v.to_bits()).collect::<Vec<_>>()))
                    .flatten()
                    .collect();
                let cut = |v: Vec<f64>| {
                    let n = v.len() / dims * dims;
                    v[..n].to_vec()
                };
                (dims, points, cut(train), cut(held))
            })
    })
}

fn assert_valid_points(before: &[f64], after: &[f64], dims: usize) {
    assert_eq!(before.len(), after.len(), "as many points as given");
    assert!(after.iter().all(|v| (0.0..=1.0).contains(v)), "points in the unit cube");
    let distinct: HashSet<Vec<u64>> =
        after.chunks_exact(dims).map(|p| p.iter().map(|v| v.to_bits()).collect()).collect();
    assert_eq!(distinct.len(), after.len() / dims, "points stay distinct");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn refinement_never_raises_the_training_error(
        (dims, points, train, _held) in scenario(),
        error_fn in error_fn(),
        steps in 1u32..6,
    ) {
        let options = RefineOptions { max_steps: steps, ..RefineOptions::default() };
        let (after, report) = refine_points(dims, &points, &train, &[], error_fn, &options);
        assert_valid_points(&points, &after, dims);
        let (e0, e1) = (
            oracle_error(&points, dims, &train, error_fn),
            oracle_error(&after, dims, &train, error_fn),
        );
        // The sums run in another order than the oracle's: room for rounding only.
        prop_assert!(e1 <= e0 * (1.0 + 1e-12) + 1e-300, "{e1} > {e0}");
        prop_assert!((report.train_error_before - e0).abs() <= 1e-12 * e0.max(1e-300));
        prop_assert!((report.train_error_after - e1).abs() <= 1e-12 * e1.max(1e-300));
        prop_assert_eq!(report.moved == 0, after == points);
    }

    #[test]
    fn held_out_samples_gate_the_refinement(
        (dims, points, train, held) in scenario(),
        error_fn in error_fn(),
    ) {
        prop_assume!(!held.is_empty());
        let options = RefineOptions::default();
        let (after, report) = refine_points(dims, &points, &train, &held, error_fn, &options);
        assert_valid_points(&points, &after, dims);
        let (h0, h1) = (
            oracle_error(&points, dims, &held, error_fn),
            oracle_error(&after, dims, &held, error_fn),
        );
        if after == points {
            prop_assert_eq!(report.best_step, 0);
        } else {
            // Kept only when the paired test on the held-out samples says better.
            let test = report.comparison.expect("a kept step was tested");
            prop_assert!(test.better);
            prop_assert!(h1 < h0, "{h1} >= {h0}");
            prop_assert!((report.held_error_after - h1).abs() <= 1e-12 * h1.max(1e-300));
        }
        // Deterministic: a restart recomputing from the same tree and samples gets the
        // same points, bit for bit.
        let again = refine_points(dims, &points, &train, &held, error_fn, &options).0;
        prop_assert_eq!(again, after);
    }

    #[test]
    fn a_refined_tree_keeps_its_keys_and_answers_knn_exactly(
        dims in 1usize..=4,
        size in 5usize..200,
        seed in 0u64..1000,
        k in 1usize..12,
    ) {
        let cfg = TreeConfig { dims, size, error_fn: ErrorFn::Direct, max_depth: 12 };
        let mut tree = Tree::new(cfg, &limits()).unwrap();
        // A lumpy sample cloud from a small LCG: dense near a corner, sparse elsewhere.
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let samples: Vec<f64> = (0..600 * dims).map(|_| { let u = next(); u * u }).collect();
        let adapt = AdaptOptions { max_iterations: 3, holdout: Holdout::DEFAULT };
        let (_, refined) = adapt_refined(&mut tree, &samples, &adapt, &RefineOptions::default());
        let bounds = Bounds::unit(dims, &limits()).unwrap();
        let lattice = adaspace_core::PointSet::from_tree(&tree, &bounds, 1);
        let set = refined.point_set(&bounds, 2);
        let keys = |k: &[u64]| { let mut k = k.to_vec(); k.sort_unstable(); k };
        prop_assert_eq!(keys(set.keys()), keys(lattice.keys()));
        prop_assert_eq!(set.len(), tree.len());
        let mut scratch = Scratch::default();
        for _ in 0..50 {
            let q: Vec<f64> = (0..dims).map(|_| next()).collect();
            let want = brute_force_nearest(set.unit_points(), dims, &q, k.min(set.len()));
            prop_assert_eq!(set.nearest(&q, k, &mut scratch).to_vec(), &want[..]);
            // The refinement's own pass: a nearest point, whichever of a tie.
            let one = set.nearest_one_with(&q, &mut scratch);
            prop_assert_eq!(one.dist2, want[0].dist2);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 100, ..ProptestConfig::default() })]

    #[test]
    fn a_warm_start_from_any_serving_set_gives_a_valid_refined_set(
        dims in 1usize..=3,
        size in 5usize..120,
        seed in 0u64..1000,
        warm_points in prop::collection::vec(coord(), 3..=150),
        on_centres in prop::collection::vec(any::<bool>(), 50),
    ) {
        let cfg = TreeConfig { dims, size, error_fn: ErrorFn::Square, max_depth: 12 };
        let tree = Tree::new(cfg, &limits()).unwrap();
        let bounds = Bounds::unit(dims, &limits()).unwrap();
        let lattice = adaspace_core::PointSet::from_tree(&tree, &bounds, 1);
        // A serving set keyed like the tree: some of its points arbitrary, some on a
        // lattice centre (its own node's or another's), some keys the tree lacks.
        let mut unit = Vec::new();
        let mut keys = Vec::new();
        let mut seen = HashSet::new();
        for (i, p) in warm_points.chunks_exact(dims).enumerate() {
            let j = (i * 7 + seed as usize) % lattice.len();
            let p: Vec<f64> = if on_centres[i % on_centres.len()] {
                lattice.unit_point((j + i) % lattice.len()).to_vec()
            } else {
                p.to_vec()
            };
            let key = if i % 5 == 4 { u64::MAX - i as u64 } else { lattice.keys()[j] };
            if seen.insert(p.iter().map(|v| v.to_bits()).collect::<Vec<_>>()) && !keys.contains(&key) {
                unit.extend_from_slice(&p);
                keys.push(key);
            }
        }
        let levels = vec![0; keys.len()];
        let warm = adaspace_core::PointSet::from_keyed_points(dims, unit, keys, levels, &bounds, 1);
        let mut state = seed;
        let samples: Vec<f64> = (0..300 * dims)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 53) as f64
            })
            .collect();
        let refined = refine_from(&tree, Some(&warm), &samples, &[], &RefineOptions::default());
        assert_valid_points(lattice.unit_points(), refined.unit_points(), dims);
        let mut got = refined.keys().to_vec();
        got.sort_unstable();
        let mut want = lattice.keys().to_vec();
        want.sort_unstable();
        prop_assert_eq!(got, want);
        let r = refined.report;
        prop_assert!(r.train_error_after <= r.train_error_before, "{r:?}");
    }
}

#[test]
fn a_point_moves_onto_a_pile_of_samples() {
    // Every sample at one spot off the lattice: its nearest point moves onto it (the
    // Weiszfeld step of the direct error reaches the pile in one step), the error goes
    // to zero, and no other point moves (the others have no samples).
    let cfg = TreeConfig { dims: 2, size: 21, error_fn: ErrorFn::Direct, max_depth: 12 };
    let tree = Tree::new(cfg, &limits()).unwrap();
    let pile: Vec<f64> = [0.3, 0.41].repeat(500);
    let refined = refine(&tree, &pile, &[], &RefineOptions::default());
    let before = adaspace_core::PointSet::from_tree(&tree, &Bounds::unit(2, &limits()).unwrap(), 1);
    let moved: Vec<&[f64]> = refined
        .unit_points()
        .chunks_exact(2)
        .filter(|p| !before.unit_points().chunks_exact(2).any(|q| q == *p))
        .collect();
    assert_eq!(moved, vec![&[0.3, 0.41][..]]);
    assert_eq!(refined.report.moved, 1);
    assert_eq!(refined.report.train_error_after, 0.0);
    assert!(refined.report.train_error_before > 0.0);
}

#[test]
fn on_clustered_samples_refinement_beats_the_adapted_tree_on_fresh_samples() {
    // Four tight clusters whose centres sit off the lattice: the refined set is kept by
    // the held-out test and is better on samples neither the tree nor the refinement saw.
    let centres = [[0.13, 0.29], [0.61, 0.77], [0.83, 0.21], [0.37, 0.55]];
    let draw = |seed: u64, count: usize| {
        let mut state = seed;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..count)
            .flat_map(|i| {
                let c = centres[i % 4];
                [c[0] + 0.04 * (next() - 0.5), c[1] + 0.04 * (next() - 0.5)]
            })
            .collect::<Vec<f64>>()
    };
    let (train, test) = (draw(1, 4000), draw(2, 4000));
    let cfg = TreeConfig { dims: 2, size: 85, error_fn: ErrorFn::Direct, max_depth: 16 };
    let mut tree = Tree::new(cfg, &limits()).unwrap();
    let (_, refined) =
        adapt_refined(&mut tree, &train, &AdaptOptions::default(), &RefineOptions::default());
    let bounds = Bounds::unit(2, &limits()).unwrap();
    assert!(refined.report.best_step > 0, "{:?}", refined.report);
    let adapted = tree.mean_error(&test);
    let refined_me = refined.point_set(&bounds, 2).mean_error(&test, ErrorFn::Direct);
    assert!(refined_me < 0.97 * adapted, "refined {refined_me} vs adapted {adapted}");
    // Refinement leaves the tree as the driver left it.
    let mut again = Tree::new(cfg, &limits()).unwrap();
    adapt_with(&mut again, &train, &AdaptOptions::default());
    assert_eq!(again.fingerprint(), tree.fingerprint());
}

#[test]
fn a_non_finite_sample_moves_no_point_off_the_box() {
    // The session refuses such samples; the refinement must not turn one into a NaN
    // point either (a move is kept only if its error is lower, and NaN is not lower).
    for dims in [1usize, 2, 3] {
        let points: Vec<f64> = (0..5 * dims).map(|i| ((i * 7) % 11) as f64 / 11.0).collect();
        let mut train: Vec<f64> = (0..40 * dims).map(|i| ((i * 13) % 17) as f64 / 17.0).collect();
        train[dims] = f64::NAN;
        let held: Vec<f64> = (0..40 * dims).map(|i| ((i * 5) % 19) as f64 / 19.0).collect();
        for held in [&held[..], &[]] {
            let options = RefineOptions::default();
            let (after, _) = refine_points(dims, &points, &train, held, ErrorFn::Direct, &options);
            assert!(after.iter().all(|v| (0.0..=1.0).contains(v)), "dims {dims}: {after:?}");
        }
    }
}
