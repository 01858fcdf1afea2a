//! The scheduled mode and decayed statistics, through the real session engine (state,
//! buffer, adapter) driven synchronously with a host that has no file.

use adaspace_core::{Bounds, ErrorFn, HalfLife, Limits, PointSet, Scratch, Tree};
use adaspace_session::{AdaptError, Adapter, Host, ScheduleDecision, SessionState};
use adaspace_store::{Counters, Policy, PolicyMode, SessionRecord, SessionSpec};
use rand::{rngs::SmallRng, Rng, SeedableRng};

#[derive(Default)]
struct NoFile {
    decisions: Vec<ScheduleDecision>,
}

impl Host for NoFile {
    type Error = AdaptError;

    fn save(&mut self, _rec: &SessionRecord) -> Result<(), AdaptError> {
        Ok(())
    }

    fn decided(&mut self, decision: ScheduleDecision) {
        self.decisions.push(decision);
    }
}

fn session(policy: Policy) -> (SessionState, Adapter) {
    let limits = Limits::default();
    let spec = SessionSpec {
        bounds: Bounds::new(vec![0.0, 0.0], vec![1.0, 1.0], &limits).unwrap(),
        size: 85,
        error_fn: ErrorFn::Square,
        max_depth: 12,
        name: String::new(),
        idle_ttl_secs: 0,
    };
    let tree = Tree::with_rules(spec.tree_config(), policy.rules, &limits).unwrap();
    let set = PointSet::from_tree(&tree, &spec.bounds, 1);
    let state = SessionState::new("s".into(), 0, spec, policy, set, &Counters::default(), 1 << 20);
    (state, Adapter::new(tree))
}

fn scheduled(min_interval: u64, max_interval: u64) -> Policy {
    Policy { mode: PolicyMode::Scheduled, min_interval, max_interval, ..Policy::default() }
}

/// A Gaussian blob at `centre` (sd 0.08), clamped to the unit square.
fn blob(rng: &mut SmallRng, centre: [f64; 2], rows: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(rows * 2);
    for _ in 0..rows {
        for c in centre {
            // Box-Muller.
            let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
            let z = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
            out.push((c + 0.08 * z).clamp(0.0, 1.0));
        }
    }
    out
}

/// Records `rows` in batches of 1 000, answering each as a query with K = 8 (so the
/// reach window fills), and runs the auto trigger after each batch.
fn drive(s: &SessionState, a: &mut Adapter, host: &mut NoFile, rows: &[f64]) -> u64 {
    let mut adapted = 0;
    let mut scratch = Scratch::default();
    for chunk in rows.chunks(1000) {
        let set = s.current_arc();
        s.answer(&set, chunk, 8, &mut scratch);
        s.record(chunk, 0);
        if a.adapt_due(s, host).unwrap().is_some() {
            adapted += 1;
        }
    }
    adapted
}

#[test]
fn a_stationary_stream_stops_adapting_and_a_moved_one_adapts_again() {
    let mut rng = SmallRng::seed_from_u64(7);
    let (s, mut a) = session(scheduled(4_000, 1_000_000));
    let mut host = NoFile::default();
    // Converge: the first check has no baseline and adapts, then more while each
    // adaptation swaps in a better set.
    let first = drive(&s, &mut a, &mut host, &blob(&mut rng, [0.3, 0.3], 40_000));
    assert_eq!(host.decisions[0], ScheduleDecision::NoBaseline);
    assert_eq!(host.decisions[1], ScheduleDecision::Converging);
    assert!(first >= 2, "{first}");
    // The same distribution for 100 checks: at most a handful of adaptations.
    host.decisions.clear();
    let stationary = drive(&s, &mut a, &mut host, &blob(&mut rng, [0.3, 0.3], 400_000));
    let stable = host.decisions.iter().filter(|d| **d == ScheduleDecision::Stable).count();
    assert!(stationary <= 3, "{stationary} adaptations: {:?}", host.decisions);
    assert!(stable >= 95, "{stable} checks skipped: {:?}", host.decisions);
    let view = s.stats().schedule;
    assert_eq!(view.last_decision, ScheduleDecision::Stable);
    assert!(view.skipped >= 95 && view.error_rise.abs() < 3.0, "{view:?}");
    // The actor moves: the serving set's error rises beyond its noise.
    host.decisions.clear();
    let moved = drive(&s, &mut a, &mut host, &blob(&mut rng, [0.7, 0.6], 8_000));
    assert!(moved >= 1, "{:?}", host.decisions);
    assert_eq!(host.decisions.iter().find(|d| d.adapts()), Some(&ScheduleDecision::ErrorRose));
}

#[test]
fn the_maximum_interval_adapts_whatever_the_signal_says() {
    let mut rng = SmallRng::seed_from_u64(8);
    let (s, mut a) = session(scheduled(1_000, 3_000));
    let mut host = NoFile::default();
    drive(&s, &mut a, &mut host, &blob(&mut rng, [0.5, 0.5], 30_000));
    // Checks at 1 000 and 2 000 samples after each adaptation, an adaptation at 3 000.
    let max = host.decisions.iter().filter(|d| **d == ScheduleDecision::MaxInterval).count();
    assert!(max >= 5, "{:?}", host.decisions);
    assert!(host.decisions.iter().all(|d| matches!(
        d,
        ScheduleDecision::NoBaseline
            | ScheduleDecision::Stable
            | ScheduleDecision::MaxInterval
            | ScheduleDecision::Converging
            | ScheduleDecision::ErrorRose
    )));
}

#[test]
fn auto_adapts_on_its_interval_and_manual_and_off_never_on_the_trigger() {
    let mut rng = SmallRng::seed_from_u64(9);
    let auto = Policy { adapt_every: 5_000, ..Policy::default() };
    let (s, mut a) = session(auto);
    let mut host = NoFile::default();
    assert_eq!(drive(&s, &mut a, &mut host, &blob(&mut rng, [0.5, 0.5], 20_000)), 4);
    assert!(host.decisions.iter().all(|d| *d == ScheduleDecision::Interval));
    assert_eq!(s.stats().schedule.last_decision, ScheduleDecision::Interval);
    a.adapt(&s, None, &mut host).unwrap();
    assert_eq!(s.stats().schedule.last_decision, ScheduleDecision::Manual);
    for mode in [PolicyMode::Manual, PolicyMode::Off] {
        let (s, mut a) = session(Policy { mode, adapt_every: 1_000, ..Policy::default() });
        let mut host = NoFile::default();
        assert_eq!(drive(&s, &mut a, &mut host, &blob(&mut rng, [0.5, 0.5], 5_000)), 0);
        assert!(host.decisions.is_empty());
    }
}

#[test]
fn decayed_statistics_keep_past_batches_and_a_session_without_decay_keeps_none() {
    let mut rng = SmallRng::seed_from_u64(10);
    let decayed = Policy {
        adapt_every: 2_000,
        decay: Some(HalfLife::new(2_000.0).unwrap()),
        ..Policy::default()
    };
    let (s, mut a) = session(decayed);
    let mut host = NoFile::default();
    drive(&s, &mut a, &mut host, &blob(&mut rng, [0.4, 0.4], 20_000));
    // Half-life = one batch: four past batches weigh at least 1/16.
    assert_eq!(a.decayed_batches(), 4);
    s.set_policy(Policy { decay: None, ..decayed });
    drive(&s, &mut a, &mut host, &blob(&mut rng, [0.4, 0.4], 2_000));
    assert_eq!(a.decayed_batches(), 0);
}

#[test]
fn a_small_move_after_a_long_stable_stretch_is_seen_on_the_newest_samples() {
    let mut rng = SmallRng::seed_from_u64(11);
    let (s, mut a) = session(scheduled(4_000, 10_000_000));
    let mut host = NoFile::default();
    drive(&s, &mut a, &mut host, &blob(&mut rng, [0.3, 0.3], 40_000));
    // A long stable stretch: its samples stay buffered (nothing adapts), 100 checks.
    host.decisions.clear();
    drive(&s, &mut a, &mut host, &blob(&mut rng, [0.3, 0.3], 400_000));
    let adapted = host.decisions.iter().filter(|d| d.adapts()).count();
    assert!(adapted <= 3, "{:?}", host.decisions);
    // The actor moves by one standard deviation: by the second check after the move,
    // the newest samples are all from the moved actor. A check measuring every sample
    // since the last adaptation would see 2% of them among the stable stretch's.
    host.decisions.clear();
    drive(&s, &mut a, &mut host, &blob(&mut rng, [0.38, 0.3], 8_000));
    assert!(
        host.decisions.contains(&ScheduleDecision::ErrorRose),
        "{:?}, rise {}",
        host.decisions,
        s.stats().schedule.error_rise
    );
}
