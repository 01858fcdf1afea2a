//! The unauthenticated `/metrics` port cannot starve the service: a server under a low
//! descriptor limit, flooded with more idle metrics connections than the limit allows,
//! refuses those beyond its cap at once (503) and keeps answering new gRPC connections
//! and health probes throughout.

use tokio::{io::AsyncReadExt, net::TcpStream};
use tonic_health::pb::{
    health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest,
};

use crate::harness::*;

/// The soft and hard descriptor limit the server runs under.
const FD_LIMIT: u32 = 256;
/// Idle connections opened to `/metrics`: more than the whole limit.
const FLOOD: usize = 320;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "waits out the 10 s header read timeout: scripts/test-all runs it with --ignored"]
async fn idle_metrics_connections_beyond_the_cap_are_refused_and_grpc_still_answers() {
    let dir = temp_dir();
    let server = Server::start_with_fd_limit(dir.path(), FD_LIMIT, &[]);
    let line = server.wait_for_log("file descriptors:");
    assert!(line.contains(&format!("limit={FD_LIMIT}")), "{line}");
    let cap: usize = line
        .split("metrics_max_connections=")
        .nth(1)
        .and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no cap in {line:?}"));
    // An eighth of the limit: the rest is kept for gRPC, health and the data directory.
    assert_eq!(cap, FD_LIMIT as usize / 8, "{line}");

    let metrics = server.metrics_addr();
    let mut flood = Vec::with_capacity(FLOOD);
    for _ in 0..FLOOD {
        flood.push(guard("connect to /metrics", TcpStream::connect(metrics)).await.unwrap());
    }

    // While every flood connection is open: a new gRPC connection is served, and so is a
    // health probe on another new one.
    let mut c = guard("gRPC connect", server.client()).await;
    let s = guard("CreateSession", c.create_session(spec(vec![0.0], vec![1.0], 7, MANUAL, 0)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(list(&mut c).await.len(), 1, "{}", s.id);
    let mut health = HealthClient::new(guard("health connect", server.channel()).await);
    let status = guard("health", health.check(HealthCheckRequest { service: String::new() }))
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(status, ServingStatus::Serving as i32);

    // Each flood connection was either held (a slot; closed later by the header timeout,
    // unanswered) or refused at once with a 503: at most `cap` were held.
    let mut refused = 0;
    for conn in &mut flood {
        let mut got = Vec::new();
        let _ = guard("flood connection closed", conn.read_to_end(&mut got)).await;
        if got.starts_with(b"HTTP/1.1 503 Service Unavailable\r\n") {
            refused += 1;
        } else {
            assert!(!got.starts_with(b"HTTP/1.1 200"), "{}", String::from_utf8_lossy(&got));
        }
    }
    assert!(refused >= FLOOD - cap, "{refused} of {FLOOD} refused with a cap of {cap}");
    // The slots came back: a scrape is served again.
    let text = scrape(metrics).await;
    assert_eq!(metric_value(&text, "adaspace_sessions "), 1.0, "{text}");
}
