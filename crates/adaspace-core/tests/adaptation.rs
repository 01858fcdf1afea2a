//! What adaptation promises, end to end through the driver with its default held-out
//! validation: never worse than the uniform tree on fresh samples of a flat PDF; the
//! size stays k when samples pile up on a bound, on corners or on one interior point;
//! the coverage floor holds; the benchmark sets stay at their README figures.

use adaspace_core::{
    adapt, adapt_with, samples::parse_csv, AdaptOptions, ErrorFn, Expansion, Holdout, Limits,
    StopReason, Tree, TreeConfig, UpdateRules,
};
use rand::{rngs::StdRng, Rng, SeedableRng};

fn cfg(dims: usize, size: usize) -> TreeConfig {
    TreeConfig { dims, size, error_fn: ErrorFn::Direct, max_depth: 24 }
}

fn uniform(dims: usize, count: usize, rng: &mut StdRng) -> Vec<f64> {
    (0..dims * count).map(|_| rng.random::<f64>()).collect()
}

/// Flat PDFs: the adapted set (20 000 training samples, default holdout) is never worse
/// than the uniform tree it started from on 50 000 fresh samples. This is the case the
/// thesis calls its weak spot (5.1.3); without validation the 3-D tree ends 3-4% worse.
#[test]
fn on_uniform_samples_the_adapted_set_is_never_worse_than_the_uniform_tree() {
    let l = Limits::default();
    for (dims, size) in [(1, 255), (2, 1365), (3, 4681), (4, 4369)] {
        for seed in [1u64, 2] {
            let mut rng = StdRng::seed_from_u64(seed * 100 + dims as u64);
            let train = uniform(dims, 20_000, &mut rng);
            let test = uniform(dims, 50_000, &mut rng);
            let mut tree = Tree::new(cfg(dims, size), &l).unwrap();
            let uniform_me = tree.mean_error(&test);
            let out = adapt(&mut tree, &train, 10);
            let adapted_me = tree.mean_error(&test);
            assert!(
                adapted_me <= uniform_me,
                "dims {dims} seed {seed}: adapted {adapted_me} > uniform {uniform_me} ({:?})",
                out.stop
            );
        }
    }
}

/// `(name, dims, k, samples)`: every sample at one place.
fn piles() -> Vec<(&'static str, usize, usize, Vec<f64>)> {
    let corners = [[0.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 1.0]];
    vec![
        ("1-D at the upper bound", 1, 255, vec![1.0; 20_000]),
        ("2-D on the four corners", 2, 341, (0..20_000).flat_map(|i| corners[i % 4]).collect()),
        ("3-D at (0.3, 0.3, 0.3)", 3, 4681, [0.3; 3].repeat(20_000)),
    ]
}

#[test]
fn samples_piled_on_a_bound_corners_or_one_point_keep_k_points_and_lower_the_error() {
    let l = Limits::default();
    for (name, dims, k, samples) in piles() {
        let mut tree = Tree::new(cfg(dims, k), &l).unwrap();
        assert_eq!(tree.len(), k, "{name}: the full tree is the start");
        let out = adapt(&mut tree, &samples, 10);
        assert_eq!(tree.len(), k, "{name}: {out:?}");
        assert!(out.iterations.iter().all(|r| r.size == k && r.unplaced == 0), "{name}");
        // Strictly below the uniform tree's error, the interior case included.
        assert!(out.changed && out.final_mean_error < out.initial_mean_error, "{name}: {out:?}");
        assert!(out.final_mean_error < 0.01 * out.initial_mean_error, "{name}: {out:?}");
    }
}

#[test]
fn where_k_points_cannot_be_placed_under_the_depth_limit_the_report_says_so() {
    // Depth 5 holds at most 63 points in 1-D.
    let shallow = TreeConfig { max_depth: 5, ..cfg(1, 255) };
    let mut tree = Tree::new(shallow, &Limits::default()).unwrap();
    assert_eq!(tree.len(), 63);
    let out = adapt(&mut tree, &[1.0; 1000], 3);
    assert_eq!(out.final_size, 63);
    assert!(out.iterations.iter().all(|r| r.unplaced == 255 - 63), "{out:?}");
}

/// With min_level 3, a 1-D set adapted to a narrow peak keeps all 15 points of levels
/// 0-3, so every point of [0, 1] is within 1/16 of a discrete action, in both modes;
/// without the floor the peak draws them away.
#[test]
fn the_coverage_floor_keeps_levels_0_to_3_under_a_narrow_peak() {
    let l = Limits::default();
    let mut rng = StdRng::seed_from_u64(7);
    let peak: Vec<f64> = (0..20_000).map(|_| 0.71 + 0.002 * rng.random::<f64>()).collect();
    for (expansion, min_level) in [
        (Expansion::Demand, 0),
        (Expansion::Demand, 3),
        (Expansion::Thesis, 0),
        (Expansion::Thesis, 3),
    ] {
        let rules = UpdateRules { expansion, min_level };
        let mut tree = Tree::with_rules(cfg(1, 63), rules, &l).unwrap();
        // A session adapting again and again to the same peak.
        for _ in 0..6 {
            adapt(&mut tree, &peak, 10);
        }
        let mut points = Vec::new();
        let mut floor = 0;
        tree.for_each_node(|n| {
            let mut p = [0.0];
            n.write_point(&mut p);
            points.push(p[0]);
            floor += usize::from(n.level() <= 3);
        });
        points.sort_by(f64::total_cmp);
        let mut reach: f64 = points[0].max(1.0 - points[points.len() - 1]);
        for w in points.windows(2) {
            reach = reach.max((w[1] - w[0]) / 2.0);
        }
        if min_level == 3 {
            assert_eq!(floor, 15, "{expansion}");
            assert!(
                reach <= 1.0 / 16.0,
                "{expansion}: a point of [0, 1] is {reach} from every action"
            );
        } else if expansion == Expansion::Demand {
            assert!(floor < 15 && reach > 1.0 / 16.0, "without a floor: {floor} {reach}");
        }
    }
}

/// The benchmark sets (the quality table of docs/results.md): the test ME stays within 0.5% of the
/// figures before validation and the size guarantee, or better.
#[test]
fn the_benchmark_sets_keep_their_quality() {
    let read = |set: &str, file: &str, dims: usize| {
        let path = format!("{}/../../benches/data/{set}/{file}", env!("CARGO_MANIFEST_DIR"));
        parse_csv(&std::fs::read_to_string(path).unwrap(), dims).unwrap()
    };
    for (set, dims, size, readme) in [
        ("1d-bimodal", 1, 127, 0.0012979),
        ("2d-lobe", 2, 341, 0.0072991),
        ("4d-product", 4, 4369, 0.0383537),
    ] {
        let mut tree = Tree::new(cfg(dims, size), &Limits::default()).unwrap();
        adapt(&mut tree, &read(set, "train.csv", dims), 10);
        let me = tree.mean_error(&read(set, "test.csv", dims));
        assert!(me <= readme * 1.005, "{set}: test ME {me} vs README {readme}");
    }
}

#[test]
fn without_validation_the_driver_keeps_its_old_rule() {
    // Holdout 0: adapt on all samples, keep the best by their error, never worse.
    let mut rng = StdRng::seed_from_u64(3);
    let train = uniform(3, 20_000, &mut rng);
    let mut tree = Tree::new(cfg(3, 4681), &Limits::default()).unwrap();
    let options = AdaptOptions { max_iterations: 10, holdout: Holdout::OFF };
    let run = adapt_with(&mut tree, &train, &options);
    assert_eq!(run.holdout.samples, 0);
    assert!(run.holdout.comparison.is_none());
    assert!(run.outcome.iterations.iter().all(|r| r.holdout_mean_error.is_none()));
    assert!(run.outcome.final_mean_error <= run.outcome.initial_mean_error);
    // On the samples it adapted on, a flat PDF still looks like structure.
    assert!(run.outcome.changed);
    assert_ne!(run.outcome.stop, StopReason::NotBetter);
}
