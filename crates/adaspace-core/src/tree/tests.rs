//! Unit tests of the tree: the thesis's worked examples, ids, snapshots, the exact
//! search, the update's size guarantees and the coverage floor.

use super::*;
use crate::{Bounds, PointSet, SnapshotReason};

fn cfg(dims: usize, size: usize) -> TreeConfig {
    TreeConfig { dims, size, error_fn: ErrorFn::Direct, max_depth: 20 }
}

fn points(t: &Tree) -> Vec<Vec<f64>> {
    let mut v = Vec::new();
    t.for_each_node(|n| {
        let mut p = vec![0.0; t.dims()];
        n.write_point(&mut p);
        v.push(p);
    });
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v
}

fn find<'a>(t: &'a Tree, p: &[f64]) -> Option<NodeRef<'a>> {
    let mut found = None;
    t.for_each_node(|n| {
        let mut q = vec![0.0; t.dims()];
        n.write_point(&mut q);
        if q == p {
            found = Some(n);
        }
    });
    found
}

#[test]
fn thesis_1d_tree_of_height_two() {
    let t = Tree::new(cfg(1, 7), &Limits::default()).unwrap();
    let got: Vec<f64> = points(&t).into_iter().map(|p| p[0]).collect();
    assert_eq!(got, vec![0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875]);
}

#[test]
fn thesis_search_example_x_0_3() {
    for expansion in [Expansion::Demand, Expansion::Thesis] {
        let rules = UpdateRules { expansion, ..Default::default() };
        let mut t = Tree::with_rules(cfg(1, 7), rules, &Limits::default()).unwrap();
        t.feed(&[0.3]);
        let n25 = find(&t, &[0.25]).unwrap();
        assert!((n25.error() - 0.05).abs() < 1e-12);
        // The root's record for the branch towards node 0.25 is dist(0.5, 0.3) = 0.2.
        assert!((n25.prune_error() - 0.2).abs() < 1e-12);
        assert_eq!(find(&t, &[0.5]).unwrap().error(), 0.0);
        assert_eq!(find(&t, &[0.375]).unwrap().error(), 0.0);
    }
}

#[test]
fn thesis_3d_1000_starts_at_585() {
    let t = Tree::new(cfg(3, 1000), &Limits::default()).unwrap();
    assert_eq!(t.len(), 585);
    assert_eq!(full_tree_size(3, 3), Some(585));
}

#[test]
fn sixteen_dims_small_k_is_just_the_root_and_fills_one_budget_at_a_time() {
    let mut t = Tree::new(cfg(16, 100), &Limits::default()).unwrap();
    assert_eq!(t.len(), 1);
    t.feed(&[0.1; 16]);
    let r = t.update();
    assert_eq!(r.size, 100);
    assert_eq!(r.expanded, 99);
}

#[test]
fn key_ids_are_distinct() {
    let t = Tree::new(cfg(2, 341), &Limits::default()).unwrap();
    let mut ids = Vec::new();
    t.for_each_node(|n| ids.push(n.id()));
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), 341);
}

#[test]
fn update_moves_points_towards_the_samples() {
    let mut t = Tree::new(cfg(1, 15), &Limits::default()).unwrap();
    let samples: Vec<f64> = (0..200).map(|i| 0.8 + 0.1 * (i as f64 / 200.0)).collect();
    for _ in 0..5 {
        t.feed(&samples);
        t.update();
    }
    let pts = points(&t);
    let near = pts.iter().filter(|p| p[0] >= 0.75).count();
    assert!(near > 8, "most of 15 points should gather in [0.75, 1]: {pts:?}");
    assert_eq!(t.len(), 15);
}

#[test]
fn snapshot_round_trips_and_names_what_is_wrong() {
    let mut t = Tree::new(cfg(2, 50), &Limits::default()).unwrap();
    t.feed(&[0.1, 0.2, 0.9, 0.9, 0.15, 0.22]);
    t.update();
    let snap = t.snapshot();
    let back = Tree::from_snapshot(&snap, &Limits::default()).unwrap();
    assert_eq!(points(&back), points(&t));
    assert_eq!(back.fingerprint(), t.fingerprint());

    let err = |s: &TreeSnapshot| match Tree::from_snapshot(s, &Limits::default()) {
        Err(SpaceError::Snapshot { reason }) => reason,
        other => panic!("expected a snapshot error, got {other:?}"),
    };
    // Room for one more node, so that the node count is not what is wrong.
    let mut snap = snap;
    snap.config.size += 1;
    let mut orphan = snap.clone();
    orphan.levels.push(5);
    orphan.coords.extend([31, 31]);
    assert_eq!(err(&orphan), SnapshotReason::Orphan { node: snap.levels.len() });
    let mut dup = snap.clone();
    dup.levels.push(dup.levels[1]);
    dup.coords.extend([dup.coords[2], dup.coords[3]]);
    assert_eq!(err(&dup), SnapshotReason::Duplicate { node: snap.levels.len() });
    let mut ragged = snap.clone();
    ragged.coords.pop();
    assert!(matches!(err(&ragged), SnapshotReason::CoordsLength { dims: 2, .. }));
    let mut off = snap.clone();
    off.coords[2] = 7;
    assert_eq!(err(&off), SnapshotReason::OffLattice { node: 1, level: 1 });
    let mut rootless = snap;
    rootless.levels[0] = 1;
    assert_eq!(err(&rootless), SnapshotReason::FirstNotRoot);
}

/// The exact search against a brute-force scan of every point, on trees of every shape
/// the updates make (the property tests cover random ones).
#[test]
fn exact_errors_equal_a_scan_of_every_point() {
    let l = Limits::default();
    for (dims, size) in [(1, 63), (2, 200), (3, 585), (4, 500)] {
        let mut t = Tree::new(cfg(dims, size), &l).unwrap();
        let samples: Vec<f64> =
            (0..dims * 600).map(|i| ((i * 7919 + 13) % 1000) as f64 / 1000.0).collect();
        let peak: Vec<f64> = samples.iter().map(|v| 0.2 + 0.1 * v).collect();
        for _ in 0..3 {
            t.feed(&peak);
            t.update();
            let set = PointSet::from_tree(&t, &Bounds::unit(dims, &l).unwrap(), 0);
            let mut got = Vec::new();
            t.exact_errors(&samples, &mut got);
            for (x, e) in samples.chunks_exact(dims).zip(&got) {
                let want = set.nearest_dist2(x).sqrt();
                assert_eq!(*e, want, "dims {dims} x {x:?}");
            }
        }
    }
}

#[test]
fn a_raised_floor_is_completed_and_then_kept() {
    let l = Limits::default();
    let mut t = Tree::new(cfg(1, 15), &l).unwrap();
    let peak: Vec<f64> = (0..400).map(|i| 0.9 + 0.01 * (i as f64 / 400.0)).collect();
    for _ in 0..6 {
        t.feed(&peak);
        t.update();
    }
    assert!(find(&t, &[0.0625]).is_none(), "the peak should have drawn level 3 away from 0");
    t.set_rules(UpdateRules { min_level: 2, ..Default::default() }).unwrap();
    assert_eq!(t.len(), 15);
    for _ in 0..6 {
        t.feed(&peak);
        t.update();
        for p in [0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875] {
            assert!(find(&t, &[p]).is_some(), "floor point {p} lost");
        }
    }
    assert_eq!(
        t.set_rules(UpdateRules { min_level: 4, ..Default::default() }),
        Err(SpaceError::MinLevelSize { min_level: 4, floor_size: 31, size: 15 })
    );
    assert_eq!(t.rules().min_level, 2, "a refused rule changes nothing");
}

#[test]
fn the_floor_must_fit_in_size_and_depth() {
    let l = Limits::default();
    let rules = |min_level| UpdateRules { min_level, ..Default::default() };
    assert_eq!(
        Tree::with_rules(cfg(2, 84), rules(3), &l).unwrap_err(),
        SpaceError::MinLevelSize { min_level: 3, floor_size: 85, size: 84 }
    );
    assert!(Tree::with_rules(cfg(2, 85), rules(3), &l).is_ok());
    let shallow = TreeConfig { max_depth: 3, ..cfg(1, 1000) };
    assert_eq!(
        Tree::with_rules(shallow, rules(4), &l).unwrap_err(),
        SpaceError::MinLevelDepth { min_level: 4, max_depth: 3 }
    );
    let msg = Tree::with_rules(cfg(2, 84), rules(3), &l).unwrap_err().to_string();
    assert!(msg.contains("min_level = 3") && msg.contains("85") && msg.contains("84"), "{msg}");
}

#[test]
fn expansion_names_parse_and_print() {
    for e in [Expansion::Demand, Expansion::Thesis] {
        assert_eq!(e.to_string().parse::<Expansion>().unwrap(), e);
    }
    assert_eq!(
        "greedy".parse::<Expansion>(),
        Err(SpaceError::ExpansionName { got: "greedy".into() })
    );
}

fn wide_limits() -> Limits {
    Limits { max_dims: Limits::HARD_MAX_DIMS, ..Limits::default() }
}

#[test]
fn dims_past_the_limit_and_splits_that_cannot_serve_them_are_refused_by_name() {
    let l = wide_limits();
    let msg = Tree::new(cfg(65, 100), &l).unwrap_err().to_string();
    assert_eq!(msg, "dims must be in 1..=64, got 65");
    let full = Tree::with_split(cfg(17, 100), Split::Full, UpdateRules::default(), &l);
    assert_eq!(full.unwrap_err().to_string(), "split = full supports dims up to 16, got dims = 17");
    let thesis = UpdateRules { expansion: Expansion::Thesis, min_level: 0 };
    assert_eq!(
        Tree::with_split(cfg(3, 100), Split::Widest, thesis, &l).unwrap_err(),
        SpaceError::SplitExpansion { split: "widest", expansion: "thesis" }
    );
    // A binary floor of depth 7 is 255 nodes.
    let floor = UpdateRules { min_level: 7, ..Default::default() };
    assert_eq!(
        Tree::with_split(cfg(17, 254), Split::Widest, floor, &l).unwrap_err(),
        SpaceError::MinLevelSize { min_level: 7, floor_size: 255, size: 254 }
    );
    assert!(Tree::with_split(cfg(17, 255), Split::Widest, floor, &l).is_ok());
    assert_eq!("widest".parse::<Split>().unwrap(), Split::Widest);
    assert!(matches!("quad".parse::<Split>(), Err(SpaceError::SplitName { .. })));
}

#[test]
fn a_request_gets_the_default_split_at_creation_and_keeps_the_built_one_after() {
    use Split::{Full, Widest};
    assert_eq!(Split::resolve(None, 16, None), Ok(Full));
    assert_eq!(Split::resolve(None, 17, None), Ok(Widest));
    assert_eq!(Split::resolve(Some(Widest), 3, None), Ok(Widest));
    assert_eq!(Split::resolve(None, 3, Some(Widest)), Ok(Widest));
    assert_eq!(Split::resolve(Some(Widest), 3, Some(Widest)), Ok(Widest));
    let e = Split::resolve(Some(Full), 3, Some(Widest)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "split = full cannot change: the session's tree was built with split = widest"
    );
}

#[test]
fn a_binary_tree_in_64_dims_grows_one_point_at_a_time_towards_its_samples() {
    let l = wide_limits();
    let mut t = Tree::new(cfg(64, 40), &l).unwrap();
    assert_eq!(t.split(), Split::Widest);
    // Full to height 4: 31 nodes, the axes halved in turn.
    assert_eq!(t.len(), 31);
    let mut x = vec![0.5; 64];
    x[63] = 0.9;
    let before = t.mean_error(&x);
    t.feed(&x.repeat(10));
    let r = t.update();
    // Exactly k: 64-D children come one at a time, where the 2^n split's would be 2^64.
    assert_eq!((r.size, t.len()), (40, 40));
    for _ in 0..3 {
        t.feed(&x.repeat(10));
        assert_eq!(t.update().size, 40);
    }
    assert!(t.mean_error(&x) < before, "adapting must bring a point nearer the sample");
    let back = Tree::from_snapshot(&t.snapshot(), &l).unwrap();
    assert_eq!(back.split(), Split::Widest);
    assert_eq!(back.fingerprint(), t.fingerprint());
    assert_eq!(points(&back), points(&t));
}

#[test]
fn the_binary_split_halves_the_axis_along_which_the_samples_spread() {
    let l = wide_limits();
    let mut t = Tree::with_split(cfg(3, 3), Split::Widest, UpdateRules::default(), &l).unwrap();
    assert_eq!(t.len(), 3, "root and its two halves along axis 0");
    // Samples in the upper half of axis 0, spread along axis 2 only: the leaf they end
    // at is halved along axis 2.
    let samples: Vec<f64> =
        (0..40).flat_map(|i| [0.75, 0.5, if i % 2 == 0 { 0.05 } else { 0.95 }]).collect();
    t.cfg.size = 4;
    t.feed(&samples);
    t.update();
    let pts = points(&t);
    assert!(pts.iter().any(|p| p[..2] == [0.75, 0.5] && (p[2] == 0.25 || p[2] == 0.75)), "{pts:?}");
}

#[test]
fn a_binary_snapshot_names_what_is_wrong() {
    let l = wide_limits();
    let t = Tree::with_split(cfg(2, 7), Split::Widest, UpdateRules::default(), &l).unwrap();
    let mut snap = t.snapshot();
    assert_eq!(snap.split(), Split::Widest);
    snap.config.size += 2;
    let err = |s: &TreeSnapshot| match Tree::from_snapshot(s, &l) {
        Err(SpaceError::Snapshot { reason }) => reason,
        other => panic!("expected a snapshot error, got {other:?}"),
    };
    // The root (codes 1, 1) was halved along axis 0 into (2, 1) and (3, 1): a child
    // that halves it along axis 1 contradicts that.
    let mut across = snap.clone();
    across.levels.push(1);
    across.coords.extend([1, 2]);
    assert_eq!(err(&across), SnapshotReason::SplitAxis { node: 7 });
    let mut wrong_level = snap.clone();
    wrong_level.levels.push(2);
    wrong_level.coords.extend([4, 2]);
    assert_eq!(err(&wrong_level), SnapshotReason::OffLattice { node: 7, level: 2 });
    let mut orphan = snap;
    orphan.levels.push(5);
    orphan.coords.extend([8, 4]);
    assert_eq!(err(&orphan), SnapshotReason::Orphan { node: 7 });
}

/// The binary walk keeps per-axis terms instead of probing each node: it must give the
/// probing walk's nodes, distances and clearances bit for bit.
#[test]
fn the_binary_walk_equals_the_probing_walk() {
    let l = wide_limits();
    for (dims, size) in [(1, 40), (3, 300), (17, 600)] {
        let mut t =
            Tree::with_split(cfg(dims, size), Split::Widest, UpdateRules::default(), &l).unwrap();
        let samples: Vec<f64> =
            (0..dims * 800).map(|i| ((i * 7919 + 13) % 1000) as f64 / 1000.0).collect();
        let peak: Vec<f64> = samples.iter().map(|v| 0.3 + 0.2 * v * v).collect();
        let (mut fast, mut probed) = (Vec::new(), Vec::new());
        for _ in 0..4 {
            t.feed(&peak);
            t.update();
            for x in samples.chunks_exact(dims).chain(peak.chunks_exact(dims)) {
                let (a, b) = (t.walk(x, &mut fast), t.walk_probing(x, &mut probed));
                let key = |w: &feed::Walk| {
                    (w.end, w.missing, w.best, w.best_d2.to_bits(), w.best_parent_d2.to_bits())
                };
                assert_eq!(key(&a), key(&b), "dims {dims} x {x:?}");
                assert_eq!(fast, probed, "dims {dims} x {x:?}");
            }
        }
    }
}
