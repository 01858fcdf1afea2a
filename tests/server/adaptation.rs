//! Adaptation as agents see it: recorded queries pull the action set's density towards
//! them, automatically every `adapt_every` samples or on Adapt in manual mode; swaps are
//! announced on the watch, counted in the stats and on the Prometheus endpoint; warm-up
//! samples are counted but not buffered, and `off` buffers nothing.

use adaspace_proto::v1 as pb;
use rand::{rngs::StdRng, SeedableRng};
use tokio_stream::StreamExt;

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_then_manual_adaptation_move_the_set_towards_the_queries() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let (low, high) = (vec![-2.0, 0.0], vec![2.0, 10.0]);
    let bounds = bounds(&low, &high);
    let s = c
        .create_session(spec(low.clone(), high.clone(), 21, AUTO, 3000))
        .await
        .unwrap()
        .into_inner();
    let v1 = action_set(&mut c, &s.id).await;
    let mut rng = StdRng::seed_from_u64(7);
    let mut stream = Stream::open(&mut c).await;

    // Auto adaptation: 3000 recorded samples near (1.5, 8.5) trigger a swap.
    let mut watch = c
        .watch_action_set(pb::WatchActionSetRequest {
            session_id: s.id.clone(),
            include_points: true,
        })
        .await
        .unwrap()
        .into_inner();
    let near = |p: &[f64]| p[0] > 0.0 && p[1] > 5.0;
    for _ in 0..30 {
        let resp = stream.ask(query(&s.id, cluster(&mut rng, &[1.5, 8.5], 0.4, 100), 3)).await;
        assert!(resp.error.is_none());
    }
    let ev = guard("first swap", watch.next()).await.unwrap().unwrap();
    assert_eq!(ev.version, 2);
    assert!(ev.mean_error_after < ev.mean_error_before, "{ev:?}");
    let v2 = ev.action_set.unwrap();
    assert_eq!(v2.version, 2);
    assert!(count_in(&v2, near) > count_in(&v1, near), "density did not move towards the queries");
    assert_eq!(action_set(&mut c, &s.id).await, v2);
    let req = query(&s.id, vec![1.4, 8.0, -1.0, 1.0], 4);
    let resp = stream.ask(pb::NearestActionsRequest { record: Some(false), ..req.clone() }).await;
    assert_eq!(resp.version, 2);
    check_brute_force(&resp, &req, &v2, &bounds).unwrap();

    // Manual adaptation towards the opposite corner.
    let manual = pb::AdaptationPolicy { mode: MANUAL, max_iterations: 6, ..Default::default() };
    let updated = c
        .update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(manual) })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        updated.spec.unwrap().policy.unwrap(),
        pb::AdaptationPolicy {
            adapt_every: 10_000,
            holdout_fraction: Some(0.2),
            expansion: pb::adaptation_policy::Expansion::Demand as i32,
            // The resolved split, as the session reports it back.
            split: pb::adaptation_policy::Split::Full as i32,
            min_interval: 10_000,
            max_interval: 1_000_000,
            refine_steps: Some(1),
            ..manual
        }
    );
    for _ in 0..40 {
        stream.ask(query(&s.id, cluster(&mut rng, &[-1.5, 1.5], 0.4, 100), 1)).await;
    }
    let st = stats(&mut c, &s.id).await;
    assert_eq!(st.buffer_fill, 4000, "manual mode buffers and does not adapt");
    assert_eq!(st.version, 2);
    let report = c
        .adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 0 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(report.samples, 4000);
    assert!(report.swapped, "{report:?}");
    assert_eq!((report.version_before, report.version_after), (2, 3));
    assert!(report.mean_error_after < report.mean_error_before);
    // Every fifth sample judged the swap, and the new set won on them.
    assert_eq!(report.holdout_samples, 800);
    assert!(report.holdout_error_after < report.holdout_error_before, "{report:?}");
    assert!(report.pruned > 0 && report.expanded > 0, "{report:?}");
    assert!(!report.iterations.is_empty() && report.iterations.len() <= 6);
    let v3 = action_set(&mut c, &s.id).await;
    let ev = guard("second swap", watch.next()).await.unwrap().unwrap();
    assert_eq!((ev.version, ev.action_set.as_ref()), (3, Some(&v3)));
    let far = |p: &[f64]| p[0] < 0.0 && p[1] < 5.0;
    assert!(count_in(&v3, far) > count_in(&v2, far));
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.version, st.swaps, st.buffer_fill), (3, 2, 0));
    assert_eq!(st.recorded_samples, 7000);
    assert_eq!(st.queries, 3000 + 2 + 4000);
    assert_eq!(st.last_mean_error, report.mean_error_after);
    assert!(st.last_swap_at.is_some());

    // The Prometheus endpoint counts what happened.
    let metrics = scrape(server.metrics_addr()).await;
    assert_eq!(metric_value(&metrics, "adaspace_queries_total"), st.queries as f64);
    assert_eq!(metric_value(&metrics, "adaspace_swaps_total"), 2.0);
    assert_eq!(metric_value(&metrics, "adaspace_sessions"), 1.0);
    assert!(metrics.contains("adaspace_request_seconds_bucket"));

    // The buffer the manual adaptation drained: a report that says so, no swap.
    let report = c
        .adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 3 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        (report.samples, report.swapped, report.stop_reason.as_str()),
        (0, false, "no_samples")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn warmup_samples_are_counted_not_buffered_and_off_buffers_nothing() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut req = spec(vec![0.0], vec![1.0], 15, MANUAL, 0);
    req.policy.as_mut().unwrap().warmup = 5;
    let warm = c.create_session(req).await.unwrap().into_inner();
    let off = c.create_session(spec(vec![0.0], vec![1.0], 15, OFF, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    for id in [&warm.id, &off.id] {
        stream.ask(query(id, vec![0.1, 0.2, 0.3], 1)).await;
        stream.ask(query(id, vec![0.4, 0.5, 0.6, 0.7, 0.8], 1)).await;
    }
    let st = stats(&mut c, &warm.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill), (8, 8, 3));
    let report = c.adapt(pb::AdaptRequest { session_id: warm.id.clone(), max_iterations: 0 }).await;
    assert_eq!(report.unwrap().into_inner().samples, 3, "only the rows after the warm-up");
    let st = stats(&mut c, &off.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill), (8, 0, 0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_raw_session_updates_its_tree_once_per_adaptation_by_default() {
    // A bare CreateSession (grpcurl, a client in another language) gets the schedule
    // that is safe for an agent acting through the set: one tree update per adaptation.
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let bare = pb::CreateSessionRequest {
        low: vec![0.0, 0.0],
        high: vec![1.0, 1.0],
        size: 85,
        ..Default::default()
    };
    let bare = c.create_session(bare).await.unwrap().into_inner();
    let manual = c
        .create_session(spec(vec![0.0, 0.0], vec![1.0, 1.0], 85, MANUAL, 0))
        .await
        .unwrap()
        .into_inner();
    for s in [&bare, &manual] {
        let policy = s.spec.as_ref().unwrap().policy.unwrap();
        assert_eq!(policy.max_iterations, 1, "{policy:?}");
    }
    let mut rng = StdRng::seed_from_u64(3);
    let mut stream = Stream::open(&mut c).await;
    for _ in 0..20 {
        stream.ask(query(&manual.id, cluster(&mut rng, &[0.8, 0.2], 0.05, 100), 1)).await;
    }
    let report = c
        .adapt(pb::AdaptRequest { session_id: manual.id.clone(), max_iterations: 0 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(report.samples, 2000);
    assert_eq!(report.iterations.len(), 1, "{report:?}");
}
