//! The scheduled mode and decayed statistics as a client sees them: the policy's
//! intervals and half-life are validated (INVALID_ARGUMENT naming the field and the
//! limit, nothing created or changed) and round-trip; a scheduled session adapts, then
//! skips while its actor stays put, and adapts again when it moves, which its stats and
//! the decision metric say.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

const SCHEDULED: i32 = pb::adaptation_policy::Mode::Scheduled as i32;
type Decision = pb::session_stats::ScheduleDecision;

async fn create(
    c: &mut ActionSpaceClient<Channel>,
    policy: pb::AdaptationPolicy,
) -> Result<pb::Session, tonic::Status> {
    let req = pb::CreateSessionRequest {
        low: vec![0.0, 0.0],
        high: vec![1.0, 1.0],
        size: 85,
        policy: Some(policy),
        ..Default::default()
    };
    c.create_session(req).await.map(|r| r.into_inner())
}

fn scheduled(min_interval: u64, max_interval: u64) -> pb::AdaptationPolicy {
    pb::AdaptationPolicy { mode: SCHEDULED, min_interval, max_interval, ..Default::default() }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_schedules_and_half_lives_are_refused_naming_the_field_and_change_nothing() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let decay = |h: f64| pb::AdaptationPolicy { decay_half_life: Some(h), ..scheduled(0, 0) };
    let cases: Vec<(pb::AdaptationPolicy, &str)> = vec![
        (scheduled(99, 0), "min_interval must be in 100..=1000000000000 samples, got 99"),
        (scheduled(0, 50), "max_interval must be in 100..=1000000000000 samples, got 50"),
        (
            scheduled(2_000_000_000_000, 0),
            "min_interval must be in 100..=1000000000000 samples, got 2000000000000",
        ),
        (scheduled(5_000, 4_000), "max_interval = 4000 must not be below min_interval = 5000"),
        (scheduled(0, 9_999), "max_interval = 9999 must not be below min_interval = 10000"),
        (decay(0.0), "decay_half_life must be in [1, 1000000000000] samples, got 0"),
        (decay(f64::NAN), "decay_half_life must be in [1, 1000000000000] samples, got NaN"),
        (decay(-3.0), "decay_half_life must be in [1, 1000000000000] samples, got -3"),
        (decay(2e12), "decay_half_life must be in [1, 1000000000000] samples, got 2000000000000"),
        // The checks hold in every mode, not only the scheduled one.
        (
            pb::AdaptationPolicy { mode: AUTO, decay_half_life: Some(0.5), ..Default::default() },
            "decay_half_life must be in [1, 1000000000000] samples, got 0.5",
        ),
        (
            pb::AdaptationPolicy { mode: MANUAL, min_interval: 7, ..Default::default() },
            "min_interval must be in 100..=1000000000000 samples, got 7",
        ),
    ];
    for (p, want) in &cases {
        let err = create(&mut c, *p).await.unwrap_err();
        assert_eq!((err.code(), err.message()), (Code::InvalidArgument, *want));
    }
    assert!(list(&mut c).await.is_empty());
    assert_eq!(session_files(dir.path()), 0);

    let good = pb::AdaptationPolicy { decay_half_life: Some(2_500.0), ..scheduled(500, 0) };
    let s = create(&mut c, good).await.unwrap();
    let before = s.spec.as_ref().unwrap().policy.unwrap();
    // Resolved: the default maximum is 100 times the minimum.
    assert_eq!(
        (before.mode, before.min_interval, before.max_interval, before.decay_half_life),
        (SCHEDULED, 500, 50_000, Some(2_500.0))
    );
    for (p, want) in &cases {
        let req = pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(*p) };
        let err = c.update_session(req).await.unwrap_err();
        assert_eq!((err.code(), err.message()), (Code::InvalidArgument, *want));
    }
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap();
    assert_eq!(got.into_inner().spec.unwrap().policy, Some(before));
    // The policy survives a restart (the session file's format 3).
    drop(c);
    server.terminate();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id }).await.unwrap();
    assert_eq!(got.into_inner().spec.unwrap().policy, Some(before));
}

/// Records `min_interval` (1 000) samples around `centre` in 4 requests, then waits
/// until the worker has made the check they are due for (an adaptation or a skip), so
/// the test sees every check, however far behind the worker runs.
async fn one_check(
    c: &mut ActionSpaceClient<Channel>,
    stream: &mut Stream,
    rng: &mut StdRng,
    id: &str,
    centre: &[f32],
) -> pb::SessionStats {
    let before = stats(c, id).await;
    for _ in 0..4 {
        let resp = stream.ask(query(id, cluster(rng, centre, 0.06, 250), 8)).await;
        assert!(resp.error.is_none(), "{:?}", resp.error);
    }
    let seen = before.adaptations + before.skipped_adaptations;
    guard("a scheduled check", async {
        loop {
            let st = stats(c, id).await;
            if st.adaptations + st.skipped_adaptations > seen {
                return st;
            }
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scheduled_session_skips_while_its_actor_stays_and_adapts_when_it_moves() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = create(&mut c, scheduled(1_000, 0)).await.unwrap();
    let mut stream = Stream::open(&mut c).await;
    let mut rng = StdRng::seed_from_u64(24);
    // The same cluster until two checks in a row found the set as good as it was (the
    // first ones adapt: no baseline yet, then converging while each adaptation swaps).
    let mut settled = None;
    let mut last = None;
    for _ in 0..100 {
        let st = one_check(&mut c, &mut stream, &mut rng, &s.id, &[0.3, 0.3]).await;
        if st.skipped_adaptations >= 2 {
            settled = Some(st);
            break;
        }
        last = Some(st);
    }
    let Some(settled) = settled else {
        panic!("the schedule never skipped on a stationary stream: {last:?}")
    };
    assert!(settled.adaptations >= 1, "{settled:?}");
    assert_eq!(settled.last_schedule_decision, Decision::Stable as i32, "{settled:?}");
    assert!(settled.schedule_error_rise <= 3.0, "{settled:?}");
    let metrics = scrape(server.metrics_addr()).await;
    let decided = |d: &str| {
        metric_value(&metrics, &format!("adaspace_schedule_decisions_total{{decision=\"{d}\"}}"))
    };
    assert_eq!(decided("no_baseline"), 1.0);
    assert!(decided("stable") >= 2.0);

    // The actor moves: the set's error rises beyond its noise and the session adapts.
    let mut moved = None;
    for _ in 0..100 {
        let st = one_check(&mut c, &mut stream, &mut rng, &s.id, &[0.75, 0.7]).await;
        if st.adaptations > settled.adaptations {
            moved = Some(st);
            break;
        }
    }
    let moved = moved.expect("the schedule never adapted to a moved actor");
    let metrics = scrape(server.metrics_addr()).await;
    let rose = metric_value(&metrics, "adaspace_schedule_decisions_total{decision=\"error_rose\"}");
    assert!(rose >= 1.0, "{moved:?}");
}
