//! Adaptation that never hurts, as a client sees it: held-out validation decides every
//! swap (and refuses one the held-out samples cannot tell from noise), the coverage floor
//! keeps the whole box covered, the thesis mode runs the core's thesis update, the
//! policy's new fields are validated, and resolution/reach follow the set as it adapts.

use adaspace_core::{
    adapt_with, AdaptOptions, ErrorFn, Expansion, Holdout, Limits, Tree, TreeConfig, UpdateRules,
};
use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, Rng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

const DEMAND: i32 = pb::adaptation_policy::Expansion::Demand as i32;
const THESIS: i32 = pb::adaptation_policy::Expansion::Thesis as i32;

fn unit_box(dims: usize) -> (Vec<f64>, Vec<f64>) {
    (vec![0.0; dims], vec![1.0; dims])
}

fn uniform_rows(rng: &mut StdRng, dims: usize, rows: usize) -> Vec<f32> {
    (0..rows * dims).map(|_| rng.random::<f32>()).collect()
}

/// Records `rows` (packed proto-actions) in requests of at most 500.
async fn record_all(stream: &mut Stream, id: &str, dims: usize, rows: &[f32]) {
    for chunk in rows.chunks(500 * dims) {
        let resp = stream.ask(query(id, chunk.to_vec(), 1)).await;
        assert!(resp.error.is_none(), "{:?}", resp.error);
    }
}

/// Mean distance from each test row to its nearest point of `set` (a unit-box session).
fn mean_distance(set: &pb::ActionSet, test: &[f32]) -> f64 {
    let n = set.dims as usize;
    let total: f64 = test
        .chunks_exact(n)
        .map(|q| {
            set.points
                .chunks_exact(n)
                .map(|p| p.iter().zip(q).map(|(a, b)| (a - *b as f64).powi(2)).sum::<f64>())
                .fold(f64::INFINITY, f64::min)
                .sqrt()
        })
        .sum();
    total / (test.len() / n) as f64
}

fn policy(mode: i32) -> pb::AdaptationPolicy {
    pb::AdaptationPolicy { mode, ..Default::default() }
}

async fn create(
    c: &mut ActionSpaceClient<Channel>,
    dims: usize,
    size: u64,
    policy: pb::AdaptationPolicy,
) -> pb::Session {
    let (low, high) = unit_box(dims);
    c.create_session(pb::CreateSessionRequest {
        low,
        high,
        size,
        policy: Some(policy),
        error_function: Some(pb::ErrorFunction {
            kind: pb::error_function::Kind::Direct as i32,
            power: 0.0,
        }),
        ..Default::default()
    })
    .await
    .unwrap()
    .into_inner()
}

async fn adapt(c: &mut ActionSpaceClient<Channel>, id: &str) -> pb::AdaptReport {
    adapt_iterations(c, id, 0).await
}

/// Up to 10 tree updates (the default is one): enough for a narrow peak to prune into
/// the tree's upper levels, which the floor tests need.
async fn adapt_iterations(
    c: &mut ActionSpaceClient<Channel>,
    id: &str,
    max_iterations: u32,
) -> pb::AdaptReport {
    c.adapt(pb::AdaptRequest { session_id: id.into(), max_iterations }).await.unwrap().into_inner()
}

/// The bar through the server: 20 000 uniform training samples, automatic
/// adaptation, full-tree sizes in 1-4 D; on fresh samples the served set is never worse
/// than the uniform tree it started from.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_uniform_samples_an_auto_adapting_session_is_never_worse_than_the_uniform_tree() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    for (dims, size) in [(1usize, 255u64), (2, 1365), (3, 4681), (4, 4369)] {
        let mut rng = StdRng::seed_from_u64(100 + dims as u64);
        let s = create(
            &mut c,
            dims,
            size,
            pb::AdaptationPolicy { mode: AUTO, adapt_every: 20_000, ..Default::default() },
        )
        .await;
        let uniform = action_set(&mut c, &s.id).await;
        let mut stream = Stream::open(&mut c).await;
        record_all(&mut stream, &s.id, dims, &uniform_rows(&mut rng, dims, 20_000)).await;
        let st = guard("the automatic adaptation", async {
            loop {
                let st = stats(&mut c, &s.id).await;
                if st.adaptations == 1 {
                    break st;
                }
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
        })
        .await;
        let served = action_set(&mut c, &s.id).await;
        assert_eq!(served.keys.len() as u64, size, "{dims}-D: the size stays k");
        let test = uniform_rows(&mut rng, dims, 20_000);
        let (before, after) = (mean_distance(&uniform, &test), mean_distance(&served, &test));
        // docs/results.md's table quotes these (`-- --nocapture`).
        eprintln!(
            "| {dims} | {size} | {before:.7} | {after:.7} | {:+.2}% | v{} |",
            (after - before) / before * 100.0,
            served.version
        );
        assert!(
            after <= before,
            "{dims}-D: adapted {after} worse than uniform {before} on fresh samples ({st:?})"
        );
        c.delete_session(pb::DeleteSessionRequest { session_id: s.id }).await.unwrap();
    }
}

/// A flat distribution gives the updates nothing but noise to follow: the shapes change,
/// none beats the serving set on the held-out samples, and the swap is refused, counted
/// and reported; the set and its version stay. Without refinement: refined points do
/// beat a tree's lattice on uniform samples, by more than the noise, which is a real
/// improvement rather than the noise this test is about.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_swap_the_held_out_samples_cannot_tell_from_noise_is_refused() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let lattice = pb::AdaptationPolicy { refine_steps: Some(0), ..policy(MANUAL) };
    let s = create(&mut c, 2, 341, lattice).await;
    let before = action_set(&mut c, &s.id).await;
    let mut stream = Stream::open(&mut c).await;
    let mut rng = StdRng::seed_from_u64(3);
    record_all(&mut stream, &s.id, 2, &uniform_rows(&mut rng, 2, 5_000)).await;
    let report = adapt(&mut c, &s.id).await;
    assert_eq!(
        (report.swapped, report.stop_reason.as_str(), report.version_after),
        (false, "not_better", 1),
        "{report:?}"
    );
    assert!(report.iterations.iter().any(|i| i.changed), "the updates changed the shape");
    assert_eq!(report.holdout_samples, 1_000);
    assert_eq!(report.holdout_error_after, report.holdout_error_before);
    assert_eq!(report.mean_error_after, report.mean_error_before);
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.adaptations, st.swaps, st.refused_swaps, st.version), (1, 0, 1, 1));
    assert_eq!(action_set(&mut c, &s.id).await, before);

    // Validation off: the samples the shapes were fitted to judge them; nothing is held
    // out and no shape gets a held-out figure.
    let off = pb::AdaptationPolicy { holdout_fraction: Some(0.0), ..lattice };
    c.update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(off) })
        .await
        .unwrap();
    record_all(&mut stream, &s.id, 2, &uniform_rows(&mut rng, 2, 5_000)).await;
    let report = adapt(&mut c, &s.id).await;
    assert!(report.mean_error_after <= report.mean_error_before, "{report:?}");
    assert_eq!(report.holdout_samples, 0);
    assert!(report.iterations.iter().all(|i| i.holdout_mean_error.is_none()));
}

/// Unit-interval gaps of a 1-D set: the distance from 0 to the first point, between
/// neighbours, and from the last point to 1.
fn largest_gap(set: &pb::ActionSet) -> (f64, f64, f64) {
    let mut x = set.points.clone();
    x.sort_by(f64::total_cmp);
    let inner = x.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    (x[0], inner, 1.0 - x[x.len() - 1])
}

fn floor_points(set: &pb::ActionSet, min_level: u32) -> usize {
    set.levels.iter().filter(|&&l| l <= min_level).count()
}

/// The floor example: a 1-D session adapted to a narrow peak keeps all 15 points
/// of levels 0-3, so every point of the box is within 1/16 of a discrete action; without
/// the floor the same samples leave gaps wider than that.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_coverage_floor_keeps_levels_0_to_3_under_a_narrow_peak() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut rng = StdRng::seed_from_u64(11);
    let peak: Vec<f32> = (0..5_000).map(|_| 0.7 + rng.random_range(-0.005f32..0.005)).collect();
    let mut gaps = Vec::new();
    for min_level in [0, 3] {
        let s = create(&mut c, 1, 63, pb::AdaptationPolicy { min_level, ..policy(MANUAL) }).await;
        let mut stream = Stream::open(&mut c).await;
        record_all(&mut stream, &s.id, 1, &peak).await;
        let report = adapt_iterations(&mut c, &s.id, 10).await;
        assert!(report.swapped, "{report:?}");
        let set = action_set(&mut c, &s.id).await;
        assert_eq!(set.keys.len(), 63);
        if min_level == 3 {
            assert_eq!(floor_points(&set, 3), 15, "levels 0-3: {:?}", set.levels);
        }
        gaps.push(largest_gap(&set));
    }
    let (first, inner, last) = gaps[1];
    assert!(first <= 1.0 / 16.0 && last <= 1.0 / 16.0 && inner <= 1.0 / 8.0, "{gaps:?}");
    let (first, inner, last) = gaps[0];
    assert!(first > 1.0 / 16.0 || last > 1.0 / 16.0 || inner > 1.0 / 8.0, "{gaps:?}");
}

/// Raising the floor on a live session completes it at once, as the next version.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn raising_the_floor_on_a_live_session_is_a_new_version_with_the_floor() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = create(&mut c, 1, 63, policy(MANUAL)).await;
    let mut stream = Stream::open(&mut c).await;
    let mut rng = StdRng::seed_from_u64(5);
    let peak: Vec<f32> = (0..5_000).map(|_| 0.2 + rng.random_range(-0.005f32..0.005)).collect();
    record_all(&mut stream, &s.id, 1, &peak).await;
    assert!(adapt_iterations(&mut c, &s.id, 10).await.swapped);
    let adapted = action_set(&mut c, &s.id).await;
    assert!(floor_points(&adapted, 3) < 15, "the peak pruned part of levels 0-3");
    let floor = pb::AdaptationPolicy { min_level: 3, ..policy(MANUAL) };
    let mut watch = c
        .watch_action_set(pb::WatchActionSetRequest {
            session_id: s.id.clone(),
            include_points: true,
        })
        .await
        .unwrap()
        .into_inner();
    c.update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(floor) })
        .await
        .unwrap();
    let ev = guard("the floor's swap", tokio_stream::StreamExt::next(&mut watch))
        .await
        .unwrap()
        .unwrap();
    let set = ev.action_set.unwrap();
    assert_eq!((ev.version, set.keys.len(), floor_points(&set, 3)), (3, 63, 15));
    assert_eq!(action_set(&mut c, &s.id).await, set);

    // It survives a restart with the policy.
    drop((stream, watch));
    assert!(server.terminate().success());
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    assert_eq!(action_set(&mut c, &s.id).await, set);
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id }).await.unwrap();
    assert_eq!(got.into_inner().spec.unwrap().policy.unwrap().min_level, 3);
}

/// The thesis mode over the wire is the core's thesis update: the same samples give the
/// same points as the core run directly (validation off, so nothing else decides).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_thesis_mode_serves_the_cores_thesis_update() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut rng = StdRng::seed_from_u64(9);
    let rows: Vec<f32> = (0..8_000)
        .map(|i| if i % 2 == 0 { rng.random_range(0.6f32..0.7) } else { rng.random::<f32>() })
        .collect();
    for (expansion, name) in [(THESIS, Expansion::Thesis), (DEMAND, Expansion::Demand)] {
        let p = pb::AdaptationPolicy {
            holdout_fraction: Some(0.0),
            expansion,
            max_iterations: 1,
            ..policy(MANUAL)
        };
        let s = create(&mut c, 2, 341, p).await;
        let mut stream = Stream::open(&mut c).await;
        record_all(&mut stream, &s.id, 2, &rows).await;
        adapt(&mut c, &s.id).await;
        let served = action_set(&mut c, &s.id).await;

        let cfg = TreeConfig { dims: 2, size: 341, error_fn: ErrorFn::Direct, max_depth: 24 };
        let rules = UpdateRules { expansion: name, min_level: 0 };
        let mut tree = Tree::with_rules(cfg, rules, &Limits::default()).unwrap();
        let unit: Vec<f64> = rows.iter().map(|&x| x as f64).collect();
        adapt_with(&mut tree, &unit, &AdaptOptions { max_iterations: 1, holdout: Holdout::OFF });
        let mut want = Vec::new();
        tree.for_each_node(|n| want.push(n.id()));
        let mut got = served.keys.clone();
        want.sort_unstable();
        got.sort_unstable();
        assert_eq!(got, want, "{name}: the served keys are the core's");
    }
}

/// Bad policy fields: INVALID_ARGUMENT naming the field and the limit; nothing is created
/// and a live session's policy is left as it was.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_policy_fields_are_refused_naming_the_field_and_change_nothing() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let cases: Vec<(pb::AdaptationPolicy, &str)> = vec![
        (pb::AdaptationPolicy { holdout_fraction: Some(0.95), ..policy(AUTO) }, "holdout_fraction must be in [0, 0.9], got 0.95"),
        (pb::AdaptationPolicy { holdout_fraction: Some(f64::NAN), ..policy(AUTO) }, "holdout_fraction must be in [0, 0.9], got NaN"),
        (pb::AdaptationPolicy { holdout_fraction: Some(-0.5), ..policy(AUTO) }, "holdout_fraction must be in [0, 0.9], got -0.5"),
        (pb::AdaptationPolicy { min_level: 6, ..policy(AUTO) }, "min_level = 6 keeps the full tree of levels 0..=6, 127 points, which does not fit in size = 63"),
        (pb::AdaptationPolicy { min_level: 30, ..policy(AUTO) }, "min_level = 30 must not exceed max_depth = 24"),
        (pb::AdaptationPolicy { expansion: 7, ..policy(AUTO) }, "policy.expansion: unknown enum value 7"),
    ];
    let (low, high) = unit_box(1);
    for (p, want) in &cases {
        let req = pb::CreateSessionRequest {
            low: low.clone(),
            high: high.clone(),
            size: 63,
            policy: Some(*p),
            ..Default::default()
        };
        let err = c.create_session(req).await.unwrap_err();
        assert_eq!((err.code(), err.message()), (Code::InvalidArgument, *want));
    }
    assert!(list(&mut c).await.is_empty());
    assert_eq!(session_files(dir.path()), 0);

    let s = create(&mut c, 1, 63, policy(MANUAL)).await;
    let before = s.spec.as_ref().unwrap().policy;
    for (p, want) in &cases {
        let req = pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(*p) };
        let err = c.update_session(req).await.unwrap_err();
        assert_eq!((err.code(), err.message()), (Code::InvalidArgument, *want));
    }
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id }).await.unwrap();
    assert_eq!(got.into_inner().spec.unwrap().policy, before);
}

/// Resolution (nearest) and reach (K-th) over recent queries shrink as the set adapts to
/// where the queries fall: the K nearest actions span a smaller region (thesis 5.2).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resolution_and_reach_shrink_as_the_set_adapts_to_the_queries() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = create(&mut c, 2, 341, policy(MANUAL)).await;
    let mut stream = Stream::open(&mut c).await;
    let mut rng = StdRng::seed_from_u64(21);
    // 80 requests of 64 rows: the 4096-row window holds only these queries.
    let mut ask = async |stream: &mut Stream, record: bool| {
        for _ in 0..80 {
            let rows = cluster(&mut rng, &[0.3, 0.6], 0.03, 64);
            let req = pb::NearestActionsRequest { record: Some(record), ..query(&s.id, rows, 10) };
            assert!(stream.ask(req).await.error.is_none());
        }
    };
    ask(&mut stream, true).await;
    let before = stats(&mut c, &s.id).await;
    assert!(before.resolution_p50 > 0.0 && before.reach_p50 > before.resolution_p50);
    assert!(adapt(&mut c, &s.id).await.swapped);
    ask(&mut stream, false).await;
    let after = stats(&mut c, &s.id).await;
    assert!(after.resolution_p50 < before.resolution_p50, "{before:?} -> {after:?}");
    assert!(after.reach_p50 < before.reach_p50, "{before:?} -> {after:?}");
}
