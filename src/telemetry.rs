//! Logs and metrics: the tracing subscriber (text or JSON lines on stderr, `RUST_LOG`
//! filter, `info` by default), every metric name in one place, and the Prometheus
//! endpoint on its own listener.
//!
//! The endpoint is a minimal HTTP/1.1 responder on a listener we bind ourselves (rather
//! than the exporter's), so port 0 works and the bound address can be logged.

use std::net::SocketAddr;

use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use tokio::{
    io::{AsyncReadExt, AsyncWriteExt},
    net::TcpListener,
};

/// Metric names. Latencies are seconds, as Prometheus convention has it.
pub mod metric {
    /// Counter: proto-actions answered by NearestActions.
    pub const QUERIES: &str = "adaspace_queries_total";
    /// Counter: NearestActions requests answered, by outcome (`ok`, `error`).
    pub const REQUESTS: &str = "adaspace_requests_total";
    /// Histogram: server time per NearestActions request, decode to encode excluded.
    pub const REQUEST_SECONDS: &str = "adaspace_request_seconds";
    /// Histogram: proto-actions per NearestActions request.
    pub const BATCH_SIZE: &str = "adaspace_batch_size";
    /// Counter: proto-actions kept in a sample buffer for adaptation.
    pub const RECORDED_SAMPLES: &str = "adaspace_recorded_samples_total";
    /// Gauge: samples waiting in all buffers.
    pub const BUFFER_FILL: &str = "adaspace_buffer_fill";
    /// Counter: adaptations run, by trigger (`auto`, `manual`).
    pub const ADAPTATIONS: &str = "adaspace_adaptations_total";
    /// Histogram: wall time of one adaptation, take to swap.
    pub const ADAPTATION_SECONDS: &str = "adaspace_adaptation_seconds";
    /// Counter: new action sets swapped in.
    pub const SWAPS: &str = "adaspace_swaps_total";
    /// Counter: new action sets refused as worse than the current one.
    pub const REFUSED_SWAPS: &str = "adaspace_refused_swaps_total";
    /// Counter: snapshot writes that failed (the swap was then not made).
    pub const PERSIST_FAILURES: &str = "adaspace_persist_failures_total";
    /// Gauge: sample mean error of the last set swapped in.
    pub const SAMPLE_MEAN_ERROR: &str = "adaspace_sample_mean_error";
    /// Gauge: live sessions.
    pub const SESSIONS: &str = "adaspace_sessions";
}

/// Installs the global tracing subscriber; a second call is a no-op.
/// How log lines on stderr are formatted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    Text,
    Json,
}

pub fn init_tracing(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi);
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder.json().flatten_event(true).try_init(),
    };
}

#[derive(Debug, thiserror::Error)]
pub enum TelemetryError {
    #[error("metrics recorder: {0}")]
    Recorder(String),
    #[error("binding --metrics-listen {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
}

/// Installs the Prometheus recorder and binds the metrics listener. Returns the bound
/// address; the endpoint is served until the runtime ends.
pub async fn serve_metrics(addr: SocketAddr) -> Result<SocketAddr, TelemetryError> {
    let handle = PrometheusBuilder::new()
        .set_buckets(&[
            5e-6, 1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 5e-3, 0.025, 0.1, 0.5, 2.5, 10.0,
        ])
        .map_err(|e| TelemetryError::Recorder(e.to_string()))?
        .install_recorder()
        .map_err(|e| TelemetryError::Recorder(e.to_string()))?;
    describe();
    let listener =
        TcpListener::bind(addr).await.map_err(|source| TelemetryError::Bind { addr, source })?;
    let bound = listener.local_addr().map_err(|source| TelemetryError::Bind { addr, source })?;
    tokio::spawn(accept_loop(listener, handle));
    Ok(bound)
}

fn describe() {
    use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
    describe_counter!(metric::QUERIES, "proto-actions answered by NearestActions");
    describe_counter!(metric::REQUESTS, "NearestActions requests, by outcome");
    describe_histogram!(metric::REQUEST_SECONDS, Unit::Seconds, "server time per request");
    describe_histogram!(metric::BATCH_SIZE, "proto-actions per NearestActions request");
    describe_counter!(metric::RECORDED_SAMPLES, "proto-actions buffered for adaptation");
    describe_gauge!(metric::BUFFER_FILL, "samples waiting in sample buffers");
    describe_counter!(metric::ADAPTATIONS, "adaptations run, by trigger");
    describe_histogram!(metric::ADAPTATION_SECONDS, Unit::Seconds, "adaptation wall time");
    describe_counter!(metric::SWAPS, "action sets swapped in");
    describe_counter!(metric::REFUSED_SWAPS, "action sets refused as worse");
    describe_counter!(metric::PERSIST_FAILURES, "failed snapshot writes");
    describe_gauge!(metric::SAMPLE_MEAN_ERROR, "sample mean error of the last swapped set");
    describe_gauge!(metric::SESSIONS, "live sessions");
}

async fn accept_loop(listener: TcpListener, handle: PrometheusHandle) {
    loop {
        let Ok((mut conn, _)) = listener.accept().await else { continue };
        let handle = handle.clone();
        tokio::spawn(async move {
            // Read the request head (bounded); any path gets the metrics.
            let mut buf = [0u8; 4096];
            let mut len = 0;
            while len < buf.len() {
                match conn.read(&mut buf[len..]).await {
                    Ok(0) | Err(_) => return,
                    Ok(n) => len += n,
                }
                if buf[..len].windows(4).any(|w| w == b"\r\n\r\n") {
                    break;
                }
            }
            handle.run_upkeep();
            let body = handle.render();
            let head = format!(
                "HTTP/1.1 200 OK\r\ncontent-type: text/plain; version=0.0.4\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                body.len()
            );
            let _ = conn.write_all(head.as_bytes()).await;
            let _ = conn.write_all(body.as_bytes()).await;
            let _ = conn.shutdown().await;
        });
    }
}
