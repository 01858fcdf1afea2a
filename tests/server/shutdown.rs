//! Graceful shutdown on SIGTERM: health turns NOT_SERVING, open NearestActions streams
//! end with UNAVAILABLE (so agents reconnect), the counters are written, and the process
//! exits 0.

use tokio_stream::StreamExt;
use tonic::Code;

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_turns_health_not_serving_ends_streams_persists_and_exits_zero() {
    use tonic_health::pb::{
        health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest,
    };
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c.create_session(spec(vec![0.0], vec![1.0], 15, MANUAL, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    stream.ask(query(&s.id, vec![0.2, 0.4, 0.6], 2)).await;
    let mut health = HealthClient::new(server.channel().await);
    let mut watch =
        health.watch(HealthCheckRequest { service: String::new() }).await.unwrap().into_inner();
    let first = guard("health", watch.next()).await.unwrap().unwrap();
    assert_eq!(first.status, ServingStatus::Serving as i32);

    server.send_sigterm();
    let next = guard("health update", watch.next()).await.unwrap().unwrap();
    assert_eq!(next.status, ServingStatus::NotServing as i32);
    // The open NearestActions stream ends with UNAVAILABLE, so agents reconnect.
    let end = stream.next().await.unwrap().unwrap_err();
    assert_eq!(end.code(), Code::Unavailable);
    drop((watch, health, stream, c));
    let status = tokio::task::spawn_blocking(move || server.wait()).await.unwrap();
    assert!(status.success(), "{status:?}");

    // The counters written at shutdown are back after a restart.
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.queries, st.recorded_samples), (3, 3));
}
