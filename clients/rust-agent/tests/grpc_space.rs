//! The agent's gRPC action space against a real adaspace server (embedded in-process):
//! every `nearest` answer must be the K nearest points of the server's own action set
//! (`GetActionSet`) by brute force, before and after an adaptation swaps the set.

use adaspace_agent::action_space::{ActionSpaceError, DiscreteActionSpace};
use adaspace_agent::grpc_space::{EmbeddedServer, GrpcActionSpace, SessionConfig};
use adaspace_core::testing::brute_force_nearest;
use adaspace_core::{Bounds, Limits};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Checks `nearest` against the workspace's brute-force oracle over `set` (box
/// coordinates, as `GetActionSet` returns them) for 200 random proto-actions.
fn check_against_brute_force(
    space: &mut GrpcActionSpace,
    set: &[Vec<f64>],
    low: &[f64],
    high: &[f64],
    k: usize,
    rng: &mut StdRng,
) {
    let dims = low.len();
    // The server's metric: Euclidean in the unit cube of the session's box.
    let bounds = Bounds::new(low.to_vec(), high.to_vec(), &Limits::default()).unwrap();
    let to_unit = |p: &[f64]| {
        let mut u = vec![0.0; dims];
        bounds.to_unit(p, &mut u);
        u
    };
    let unit: Vec<f64> = set.iter().flat_map(|p| to_unit(p)).collect();
    let dist2 = |i: usize, q: &[f64]| -> f64 {
        unit[i * dims..(i + 1) * dims].iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum()
    };
    for _ in 0..200 {
        let proto: Vec<f32> =
            low.iter().zip(high).map(|(&l, &h)| rng.random_range(l..h) as f32).collect();
        let q = to_unit(&proto.iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
        let want = brute_force_nearest(&unit, dims, &q, k);
        let got = space.nearest(&proto, k).unwrap();
        assert_eq!(got.len(), k.min(set.len()));
        assert_eq!(got.len(), want.len());
        let mut seen = Vec::new();
        for (i, (a, w)) in got.iter().zip(&want).enumerate() {
            // Each answer is a point of the set (f32 on the wire, f64 in GetActionSet)...
            let member = set
                .iter()
                .position(|p| p.iter().zip(a).all(|(p, a)| (*p as f32) == *a))
                .unwrap_or_else(|| panic!("{a:?} is not in the action set"));
            assert!(!seen.contains(&member), "{a:?} returned twice");
            seen.push(member);
            // ...and the i-th answer is as far as the oracle's i-th, so the list is the K
            // nearest in order; only equidistant points may trade places. (The distances
            // agree to rounding: both sides are f64 from the same unit coordinates.)
            let d = dist2(member, &q);
            assert!(
                (d - w.dist2).abs() <= 1e-12,
                "answer {i} for {proto:?}: d² {d} vs {}",
                w.dist2
            );
        }
    }
}

#[test]
fn embedded_server_answers_the_k_nearest_of_its_action_set() {
    let mut rng = StdRng::seed_from_u64(11);
    for (low, high, size, k) in [
        (vec![-10.0], vec![10.0], 255, 25),
        (vec![-10.0, -5.0], vec![10.0, 5.0], 255, 20),
        (vec![-3.0], vec![3.0], 15, 30), // K above the set size: everything, nearest first
    ] {
        let mut space = GrpcActionSpace::embedded(&SessionConfig::uniform(&low, &high, size))
            .expect("embedded server");
        assert!(space.embedded_addr().unwrap().ip().is_loopback());
        let (set, version) = space.action_set().unwrap();
        assert_eq!(version, 1);
        assert_eq!(set.len(), space.len());
        check_against_brute_force(&mut space, &set, &low, &high, k, &mut rng);
        assert_eq!(space.version(), 1);
    }
}

#[test]
fn version_and_answers_follow_an_adaptation() {
    let (low, high) = (vec![-10.0], vec![10.0]);
    let mut cfg = SessionConfig::uniform(&low, &high, 63);
    cfg.policy = adaspace_proto::v1::AdaptationPolicy {
        mode: adaspace_proto::v1::adaptation_policy::Mode::Manual as i32,
        ..Default::default()
    };
    let mut space = GrpcActionSpace::embedded(&cfg).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    // Proto-actions crowded around 3 N: the adapted set must move points there.
    for _ in 0..2000 {
        space.nearest(&[3.0 + rng.random_range(-0.5f32..0.5)], 1).unwrap();
    }
    let report = space.adapt_now().unwrap();
    assert!(report.swapped, "{report:?}");
    assert_eq!(space.version(), report.version_after);
    let (set, version) = space.action_set().unwrap();
    assert_eq!(version, report.version_after);
    assert_eq!(set.len(), space.len());
    check_against_brute_force(&mut space, &set, &low, &high, 6, &mut rng);
}

#[test]
fn connects_to_a_running_server_by_url() {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let server = rt.block_on(EmbeddedServer::start()).unwrap();
    let (low, high) = (vec![0.0], vec![1.0]);
    {
        let mut space =
            GrpcActionSpace::connect(&server.url(), &SessionConfig::uniform(&low, &high, 7))
                .unwrap();
        // A 7-point tree holds i/8 for i = 1..7: 0.5 is nearest 0.51, then 0.625, then 0.375.
        let got = space.nearest(&[0.51], 3).unwrap();
        assert_eq!(got, vec![vec![0.5], vec![0.625], vec![0.375]]);
        assert_eq!(
            space.nearest(&[0.5, 0.5], 1),
            Err(ActionSpaceError::Dim { expected: 1, got: 2 })
        );
        assert_eq!(space.nearest(&[0.5], 0), Err(ActionSpaceError::ZeroK));
    }
    rt.block_on(server.shutdown()).unwrap();
}

#[test]
fn unreachable_server_is_a_service_error() {
    // Port 1 on loopback: nothing listens there in a test environment.
    let err =
        GrpcActionSpace::connect("http://127.0.0.1:1", &SessionConfig::uniform(&[0.0], &[1.0], 7))
            .unwrap_err();
    // Unavailable, as gRPC reports a server it cannot reach: the code a caller retries on.
    assert!(
        matches!(
            err,
            ActionSpaceError::Service { call: "connect", code: tonic::Code::Unavailable, .. }
        ),
        "{err:?}"
    );
    assert_eq!(err.code(), Some(tonic::Code::Unavailable));
}

#[test]
fn coverage_points_are_recorded_beside_the_agents_and_keep_the_set_spread() {
    let (low, high) = (vec![-10.0], vec![10.0]);
    let mut cfg = SessionConfig::uniform(&low, &high, 31);
    cfg.policy = adaspace_proto::v1::AdaptationPolicy {
        mode: adaspace_proto::v1::adaptation_policy::Mode::Manual as i32,
        ..Default::default()
    };
    let crowd = |space: &mut GrpcActionSpace, rng: &mut StdRng| {
        for _ in 0..1000 {
            let got = space.nearest(&[3.0 + rng.random_range(-0.1f32..0.1)], 2).unwrap();
            // The answers are the agent's row's: near 3 N, whatever rode along.
            assert_eq!(got.len(), 2);
            assert!(got.iter().all(|a| (a[0] - 3.0).abs() < 2.0), "{got:?}");
        }
    };
    // Points in the outer quarters of the box, [-10, -5) and (5, 10].
    let outer = |set: &[Vec<f64>]| set.iter().filter(|p| p[0].abs() > 5.0).count();

    let mut plain = GrpcActionSpace::embedded(&cfg).unwrap();
    crowd(&mut plain, &mut StdRng::seed_from_u64(1));
    let report = plain.adapt_now().unwrap();
    assert_eq!(report.samples, 1000);
    let plain_outer = outer(&plain.action_set().unwrap().0);

    let mut covered = GrpcActionSpace::embedded(&cfg).unwrap();
    // Half the samples uniform: exactly one coverage point per query.
    covered.set_coverage(0.5, &low, &high, 7);
    crowd(&mut covered, &mut StdRng::seed_from_u64(1));
    let report = covered.adapt_now().unwrap();
    assert_eq!(report.samples, 2000);
    let covered_outer = outer(&covered.action_set().unwrap().0);
    assert!(covered_outer > plain_outer, "{covered_outer} vs {plain_outer} outer points");

    // Unrecorded queries carry no coverage points.
    covered.record = false;
    crowd(&mut covered, &mut StdRng::seed_from_u64(2));
    assert_eq!(covered.adapt_now().unwrap().samples, 0);
}

#[test]
fn adapt_iterations_caps_the_tree_updates() {
    // The same crowded proto-actions on two 2-D sessions: up to 10 tree updates run
    // several, `adapt_iterations(1)` exactly one (the thesis's schedule).
    let (low, high) = (vec![-10.0, -10.0], vec![10.0, 10.0]);
    let mut cfg = SessionConfig::uniform(&low, &high, 341);
    cfg.policy = adaspace_agent::grpc_space::policy_manual();
    let mut reports = Vec::new();
    for one in [false, true] {
        let mut space = GrpcActionSpace::embedded(&cfg).unwrap();
        let mut rng = StdRng::seed_from_u64(9);
        for _ in 0..2000 {
            let p = [3.0 + rng.random_range(-0.5f32..0.5), rng.random_range(-0.5f32..0.5)];
            space.nearest(&p, 1).unwrap();
        }
        reports.push(space.adapt_iterations(if one { 1 } else { 10 }).unwrap());
    }
    assert!(reports[0].iterations.len() > 1, "{:?}", reports[0]);
    assert_eq!(reports[1].iterations.len(), 1, "{:?}", reports[1]);
    assert!(reports[1].swapped && reports[1].mean_error_after < reports[1].mean_error_before);
}
