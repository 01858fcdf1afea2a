//! Refined sessions through the real session engine (state, buffer, adapter), driven
//! synchronously with a host that keeps the last record it was asked to write: what is
//! served, what the swap rule compares, and what the record restores.

use adaspace_core::{Bounds, ErrorFn, Expansion, Holdout, Limits, PointSet, Tree, UpdateRules};
use adaspace_session::{AdaptError, Adapter, Host, SessionState};
use adaspace_store::{decode, encode, Counters, Policy, PolicyMode, SessionRecord, SessionSpec};
use rand::{rngs::SmallRng, Rng, SeedableRng};

#[derive(Default)]
struct LastRecord {
    saved: Option<SessionRecord>,
}

impl Host for LastRecord {
    type Error = AdaptError;

    fn save(&mut self, rec: &SessionRecord) -> Result<(), AdaptError> {
        self.saved = Some(rec.clone());
        Ok(())
    }
}

fn spec(size: usize) -> SessionSpec {
    let limits = Limits::default();
    SessionSpec {
        bounds: Bounds::new(vec![-1.0, 0.0], vec![1.0, 4.0], &limits).unwrap(),
        size,
        error_fn: ErrorFn::Direct,
        max_depth: 12,
        name: String::new(),
        idle_ttl_secs: 0,
    }
}

fn session(policy: Policy) -> (SessionState, Adapter) {
    session_of(policy, 85)
}

fn session_of(policy: Policy, size: usize) -> (SessionState, Adapter) {
    let spec = spec(size);
    let tree = Tree::with_rules(spec.tree_config(), policy.rules, &Limits::default()).unwrap();
    let set = PointSet::from_tree(&tree, &spec.bounds, 1);
    let state = SessionState::new("s".into(), 0, spec, policy, set, &Counters::default(), 1 << 20);
    (state, Adapter::new(tree))
}

fn manual(refine_steps: u32) -> Policy {
    Policy { mode: PolicyMode::Manual, refine_steps, ..Policy::default() }
}

/// A ring of radius 0.3 about the centre of the unit square: its k-means points lie
/// off any lattice.
fn ring(rng: &mut SmallRng, rows: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(rows * 2);
    for _ in 0..rows {
        let a = rng.random::<f64>() * std::f64::consts::TAU;
        let r = 0.3 + 0.03 * (rng.random::<f64>() - 0.5);
        out.push(0.5 + r * a.cos());
        out.push(0.5 + r * a.sin());
    }
    out
}

fn lattice(s: &SessionState, tree_record: &SessionRecord) -> PointSet {
    let tree = tree_record.restore_tree(&Limits::default()).unwrap();
    PointSet::from_tree(&tree, &s.spec.bounds, 0)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_refining_session_serves_points_off_the_lattice_that_its_record_restores_bit_for_bit() {
    let mut rng = SmallRng::seed_from_u64(1);
    let (s, mut a) = session(manual(4));
    let mut host = LastRecord::default();
    let mut swaps = 0;
    for _ in 0..4 {
        s.record(&ring(&mut rng, 5_000), 0);
        let report = a.adapt(&s, None, &mut host).unwrap();
        assert!(report.refine.is_some(), "a refining policy refines every round");
        swaps += u32::from(report.swapped);
    }
    assert!(swaps >= 1);
    let served = s.current_arc();
    let rec = host.saved.clone().unwrap();
    assert_eq!(rec.version, served.version());
    // Off the lattice, every point still one of the tree's nodes (same keys and levels).
    let grid = lattice(&s, &rec);
    assert_ne!(served.unit_points(), grid.unit_points());
    let mut keys = served.keys().to_vec();
    let mut grid_keys = grid.keys().to_vec();
    keys.sort_unstable();
    grid_keys.sort_unstable();
    assert_eq!(keys, grid_keys);
    // Better than its own lattice on fresh samples.
    let fresh = ring(&mut rng, 20_000);
    let refined_me = served.mean_error(&fresh, ErrorFn::Direct);
    assert!(refined_me < grid.mean_error(&fresh, ErrorFn::Direct), "{refined_me}");
    // The file's bytes give the same set back, bit for bit, box coordinates included.
    let back = decode::<SessionRecord>(&encode(&rec).unwrap()).unwrap();
    let tree = back.restore_tree(&Limits::default()).unwrap();
    let restored = back.restore_set(&tree).unwrap();
    assert_eq!(bits(restored.unit_points()), bits(served.unit_points()));
    assert_eq!(bits(restored.box_points()), bits(served.box_points()));
    assert_eq!((restored.keys(), restored.levels()), (served.keys(), served.levels()));
    assert_eq!(restored.version(), served.version());
    // And the record written now (a policy change, a stop) holds the same points.
    assert_eq!(a.record_now(&s).refined, rec.refined);
}

#[test]
fn a_session_without_refinement_serves_its_lattice_and_records_no_points() {
    let mut rng = SmallRng::seed_from_u64(2);
    let (s, mut a) = session(manual(0));
    let mut host = LastRecord::default();
    for _ in 0..3 {
        s.record(&ring(&mut rng, 5_000), 0);
        let report = a.adapt(&s, None, &mut host).unwrap();
        assert!(report.refine.is_none());
    }
    let rec = host.saved.clone().unwrap();
    assert!(rec.refined.is_none());
    assert_eq!(s.current_arc().unit_points(), lattice(&s, &rec).unit_points());
    assert!(a.record_now(&s).refined.is_none());
}

/// The swap rule judges a refined candidate against the set being served, not against
/// the tree's lattice: every swap is better than the set it replaced on that batch's
/// held-out samples, and a refused round leaves the served set as it was.
#[test]
fn every_refined_swap_beats_the_served_set_on_the_held_out_samples() {
    let mut rng = SmallRng::seed_from_u64(3);
    let (s, mut a) = session(manual(2));
    let mut host = LastRecord::default();
    let holdout = Holdout::DEFAULT;
    let (mut swapped, mut refused) = (0, 0);
    for _ in 0..12 {
        let batch = ring(&mut rng, 3_000);
        let held = holdout.split(&batch, 2).1;
        let before = s.current_arc();
        s.record(&batch, 0);
        let report = a.adapt(&s, None, &mut host).unwrap();
        let after = s.current_arc();
        let (was, now) =
            (before.mean_error(&held, ErrorFn::Direct), after.mean_error(&held, ErrorFn::Direct));
        assert!((report.holdout_error_before - was).abs() < 1e-12, "{report:?} {was}");
        if report.swapped {
            swapped += 1;
            assert!(now < was, "swapped to a worse set: {now} >= {was}");
            assert!((report.holdout_error_after - now).abs() < 1e-12);
        } else {
            refused += 1;
            assert_eq!(before.version(), after.version());
        }
    }
    assert!(swapped >= 2, "{swapped} swaps, {refused} refused");
}

/// Raising the coverage floor on a refined session grows the set and keeps every
/// surviving node's refined point.
#[test]
fn a_raised_floor_keeps_the_refined_points() {
    let mut rng = SmallRng::seed_from_u64(4);
    let (s, mut a) = session_of(manual(4), 341);
    let mut host = LastRecord::default();
    for _ in 0..3 {
        s.record(&ring(&mut rng, 5_000), 0);
        a.adapt(&s, None, &mut host).unwrap();
    }
    let before = s.current_arc();
    let rules = UpdateRules { expansion: Expansion::Demand, min_level: 3 };
    s.set_policy(Policy { rules, ..s.policy() });
    a.policy_changed(&s, &mut host).unwrap();
    let after = s.current_arc();
    assert!(after.version() > before.version());
    let point_of = |set: &PointSet| {
        (0..set.len())
            .map(|i| (set.keys()[i], bits(&set.unit_point(i))))
            .collect::<std::collections::HashMap<_, _>>()
    };
    let (old, new) = (point_of(&before), point_of(&after));
    let kept = old.iter().filter(|(k, p)| new.get(k) == Some(p)).count();
    let surviving = old.keys().filter(|k| new.contains_key(k)).count();
    assert_eq!(kept, surviving);
    assert!(surviving > 0);
    let rec = host.saved.clone().unwrap();
    let tree = rec.restore_tree(&Limits::default()).unwrap();
    assert_eq!(bits(rec.restore_set(&tree).unwrap().unit_points()), bits(after.unit_points()));
}
