//! A session's life without adaptation: create, look up, answer NearestActions exactly as
//! brute force over GetActionSet does, and delete (lookups, watches, streams and the
//! session file all see it go).

use adaspace_proto::v1 as pb;
use rand::{rngs::StdRng, Rng, SeedableRng};
use tonic::Code;

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn created_sessions_answer_like_brute_force_and_record_nothing_when_asked() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let (low, high) = (vec![-2.0, 0.0], vec![2.0, 10.0]);
    let s = c
        .create_session(spec(low.clone(), high.clone(), 21, AUTO, 3000))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((s.version, s.points, s.dims), (1, 21, 2));
    uuid::Uuid::parse_str(&s.id).unwrap();
    let got = c
        .get_session(pb::GetSessionRequest { session_id: s.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got, s);
    let v1 = action_set(&mut c, &s.id).await;
    assert_eq!(v1.points.len(), 42);

    // Results equal brute force over GetActionSet, without recording.
    let bounds = bounds(&low, &high);
    let mut rng = StdRng::seed_from_u64(7);
    let mut stream = Stream::open(&mut c).await;
    for i in 0..50 {
        let b = 1 + i % 9;
        let pa: Vec<f32> = (0..b)
            .flat_map(|_| [rng.random_range(-2.5..2.5f32), rng.random_range(-1.0..11.0f32)])
            .collect();
        let mut req = query(&s.id, pa, 1 + (i % 7) as u32);
        req.record = Some(false);
        req.request_id = i as u64;
        let resp = stream.ask(req.clone()).await;
        assert_eq!((resp.request_id, resp.version, resp.error.clone()), (i as u64, 1, None));
        assert_eq!(resp.keys.len(), b * req.k as usize);
        check_brute_force(&resp, &req, &v1, &bounds).unwrap_or_else(|e| panic!("request {i}: {e}"));
    }
    let stats = stats(&mut c, &s.id).await;
    assert_eq!((stats.recorded_samples, stats.buffer_fill, stats.version), (0, 0, 1));
    let answered: u64 = (0..50).map(|i| 1 + i % 9).sum();
    assert_eq!(stats.queries, answered, "unrecorded queries are still counted");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delete_ends_lookups_watches_and_streams_and_removes_the_file() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c
        .create_session(spec(vec![-2.0, 0.0], vec![2.0, 10.0], 21, AUTO, 3000))
        .await
        .unwrap()
        .into_inner();
    let mut watch = c
        .watch_action_set(pb::WatchActionSetRequest {
            session_id: s.id.clone(),
            include_points: true,
        })
        .await
        .unwrap()
        .into_inner();
    let mut stream = Stream::open(&mut c).await;
    let resp = stream.ask(query(&s.id, vec![1.5, 8.5], 3)).await;
    assert_eq!((resp.error, resp.keys.len()), (None, 3));
    assert_eq!(session_files(dir.path()), 1, "the session's file");

    // Delete: gone for lookups, the watch ends with NOT_FOUND (a client can tell it from
    // a clean end), the stream answers NOT_FOUND in band.
    c.delete_session(pb::DeleteSessionRequest { session_id: s.id.clone() }).await.unwrap();
    let end = guard("watch end", tokio_stream::StreamExt::next(&mut watch)).await;
    let err = end.expect("the watch ended without a status").unwrap_err();
    assert_eq!(err.code(), Code::NotFound, "{err:?}");
    assert_eq!(err.message(), format!("session {} was deleted", s.id));
    assert!(guard("watch closed", tokio_stream::StreamExt::next(&mut watch)).await.is_none());
    let resp = stream.ask(query(&s.id, vec![0.0, 0.0], 1)).await;
    assert_eq!(resp.error.unwrap().code, Code::NotFound as i32);
    let err = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    assert!(list(&mut c).await.is_empty());
    assert_eq!(session_files(dir.path()), 0, "the file is gone");
}
