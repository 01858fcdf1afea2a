//! The Prometheus endpoint of the real binary: scrapes are answered in full while other
//! clients hold connections open without ever finishing a request, and the server closes
//! those connections at its header read timeout instead of keeping them forever.

use std::time::Instant;

use tokio::{
    io::{AsyncReadExt, AsyncWriteExt},
    net::TcpStream,
};

use adaspace::telemetry::{CONNECTION_TIMEOUT, HEADER_READ_TIMEOUT};

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_that_never_send_a_request_neither_block_scrapes_nor_stay_connected() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    c.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap();
    let addr = server.metrics_addr();
    // Silent connections, and ones that stop in the middle of the request head.
    let opened = Instant::now();
    let mut stalled = Vec::new();
    for i in 0..16 {
        let mut conn = TcpStream::connect(addr).await.unwrap();
        if i % 2 == 1 {
            conn.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n").await.unwrap();
        }
        stalled.push(conn);
    }

    // Meanwhile every scrape gets the whole exposition...
    for _ in 0..3 {
        let metrics = scrape(addr).await;
        assert!(metrics.contains("content-type: text/plain; version=0.0.4"), "{metrics}");
        assert_eq!(metric_value(&metrics, "adaspace_sessions"), 1.0);
    }
    // ...while the stalled connections are still open and unanswered.
    for (i, conn) in stalled.iter().enumerate() {
        let err = conn.try_read(&mut [0; 64]).unwrap_err();
        assert_eq!(err.kind(), std::io::ErrorKind::WouldBlock, "connection {i}");
    }

    // The server drops the stalled connections: EOF (or a reset), not a response.
    for (i, mut conn) in stalled.into_iter().enumerate() {
        let mut got = Vec::new();
        let read = guard("stalled connection closed", conn.read_to_end(&mut got)).await;
        assert!(read.is_err() || !got.starts_with(b"HTTP/1.1 200"), "connection {i}: {got:?}");
    }
    // By the header read timeout, not the connection one (nor anything else).
    let waited = opened.elapsed();
    assert!(
        waited >= HEADER_READ_TIMEOUT && waited < CONNECTION_TIMEOUT,
        "closed after {waited:?}"
    );
}
