//! Logs and metrics: the tracing subscriber (text or JSON lines on stderr, `RUST_LOG`
//! filter, `info` by default), every metric name in one place, and the Prometheus
//! endpoint on its own listener.
//!
//! The endpoint is hyper's HTTP/1.1 server on a listener we bind ourselves (rather than
//! the exporter's `http-listener`, which binds internally, so a port-0 address could not
//! be logged, and runs hyper without a timer, so its header read timeout never fires).
//! Every connection gets [`HEADER_READ_TIMEOUT`] to send its request head and
//! [`CONNECTION_TIMEOUT`] in all; one request per connection. A client that connects and
//! says nothing is dropped then, instead of holding its socket and task forever.

use std::{convert::Infallible, net::SocketAddr, time::Duration};

use hyper::{
    body::Incoming,
    header::{HeaderValue, CONTENT_TYPE},
    server::conn::http1,
    service::service_fn,
    Request, Response,
};
use hyper_util::rt::{TokioIo, TokioTimer};
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle};
use tokio::net::TcpListener;

/// Time a metrics client has, once connected, to send its whole request head. Scrapers
/// send it at once; the clock runs from the accept, so trickling bytes does not extend
/// it.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// Time one metrics connection may last in all, head, render and response included: a
/// client that sends its request and never reads the answer is cut here.
pub const CONNECTION_TIMEOUT: Duration = Duration::from_secs(30);
/// How often histogram samples are drained into their buckets when nobody scrapes
/// (until then each sample is kept, 24 bytes apiece). The exporter's own default.
const UPKEEP_EVERY: Duration = Duration::from_secs(5);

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
    let bound = serve_endpoint(addr, handle.clone(), Timeouts::DEFAULT).await?;
    // install_recorder, unlike the exporter's install, leaves upkeep to us.
    tokio::spawn(async move {
        let mut every = tokio::time::interval(UPKEEP_EVERY);
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            every.tick().await;
            handle.run_upkeep();
        }
    });
    Ok(bound)
}

#[derive(Debug, Clone, Copy)]
struct Timeouts {
    header_read: Duration,
    connection: Duration,
}

impl Timeouts {
    const DEFAULT: Self = Self { header_read: HEADER_READ_TIMEOUT, connection: CONNECTION_TIMEOUT };
}

/// Binds `addr` and serves `handle`'s exposition on it from a spawned task.
async fn serve_endpoint(
    addr: SocketAddr,
    handle: PrometheusHandle,
    timeouts: Timeouts,
) -> Result<SocketAddr, TelemetryError> {
    let listener =
        TcpListener::bind(addr).await.map_err(|source| TelemetryError::Bind { addr, source })?;
    let bound = listener.local_addr().map_err(|source| TelemetryError::Bind { addr, source })?;
    tokio::spawn(accept_loop(listener, handle, timeouts));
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

async fn accept_loop(listener: TcpListener, handle: PrometheusHandle, timeouts: Timeouts) {
    loop {
        let conn = match listener.accept().await {
            Ok((conn, _)) => conn,
            Err(e) => {
                // Out of file descriptors, most likely: wait for some to close rather
                // than spin on the error.
                tracing::warn!(error = %e, "metrics listener: accept failed");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        let handle = handle.clone();
        tokio::spawn(async move {
            // Any method and path get the metrics.
            let service = service_fn(move |_: Request<Incoming>| {
                let response = exposition(&handle);
                async move { Ok::<_, Infallible>(response) }
            });
            let serving = http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(timeouts.header_read)
                .keep_alive(false)
                .serve_connection(TokioIo::new(conn), service);
            // A timeout, a malformed request or a reset ends this connection only.
            let _ = tokio::time::timeout(timeouts.connection, serving).await;
        });
    }
}

fn exposition(handle: &PrometheusHandle) -> Response<String> {
    handle.run_upkeep();
    let mut response = Response::new(handle.render());
    response
        .headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4"));
    response
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use tokio::{
        io::{AsyncReadExt, AsyncWriteExt},
        net::TcpStream,
    };

    use super::*;

    const SHORT: Timeouts =
        Timeouts { header_read: Duration::from_millis(300), connection: Duration::from_secs(3) };
    /// Hang guard: fails a test instead of letting it hang.
    const GUARD: Duration = Duration::from_secs(20);

    /// An endpoint with `SHORT` timeouts over a recorder of its own (not the global one)
    /// that has counted one query.
    async fn endpoint() -> SocketAddr {
        let recorder = PrometheusBuilder::new().build_recorder();
        let handle = recorder.handle();
        metrics::with_local_recorder(&recorder, || metrics::counter!(metric::QUERIES).increment(1));
        serve_endpoint("127.0.0.1:0".parse().unwrap(), handle, SHORT).await.unwrap()
    }

    /// One whole response to a `GET /metrics`.
    async fn scrape(addr: SocketAddr) -> String {
        let mut conn = TcpStream::connect(addr).await.unwrap();
        conn.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n").await.unwrap();
        let mut text = String::new();
        tokio::time::timeout(GUARD, conn.read_to_string(&mut text)).await.unwrap().unwrap();
        text
    }

    /// Reads `conn` to its end (or a reset) and returns what came, failing after `GUARD`.
    async fn until_closed(conn: &mut TcpStream) -> Vec<u8> {
        let mut got = Vec::new();
        let read = tokio::time::timeout(GUARD, conn.read_to_end(&mut got));
        let _ = read.await.expect("the server kept the connection open");
        got
    }

    #[tokio::test]
    async fn silent_clients_neither_block_scrapes_nor_stay_connected() {
        let addr = endpoint().await;
        let opened = Instant::now();
        let mut silent = TcpStream::connect(addr).await.unwrap();
        let mut half = TcpStream::connect(addr).await.unwrap();
        half.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n").await.unwrap();

        let text = scrape(addr).await;
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"), "{text}");
        let head = text.to_ascii_lowercase();
        assert!(head.contains("content-type: text/plain; version=0.0.4\r\n"), "{text}");
        assert!(head.contains("connection: close\r\n"), "{text}");
        assert!(text.contains("adaspace_queries_total 1\n"), "{text}");
        // Answered while both stalled clients were still connected and unanswered.
        for conn in [&silent, &half] {
            let err = conn.try_read(&mut [0; 16]).unwrap_err();
            assert_eq!(err.kind(), std::io::ErrorKind::WouldBlock);
        }

        for conn in [&mut silent, &mut half] {
            let got = until_closed(conn).await;
            assert!(!got.starts_with(b"HTTP/1.1 200"), "{}", String::from_utf8_lossy(&got));
        }
        let waited = opened.elapsed();
        assert!(waited >= SHORT.header_read, "closed after {waited:?}, before the timeout");
        assert!(waited < SHORT.connection, "closed after {waited:?}: not the header timeout");
    }

    #[tokio::test]
    async fn trickling_a_request_head_does_not_extend_the_header_timeout() {
        let addr = endpoint().await;
        let mut conn = TcpStream::connect(addr).await.unwrap();
        let opened = Instant::now();
        conn.write_all(b"GET /metrics HTTP/1.1\r\n").await.unwrap();
        // One header byte every 50 ms, for longer than the header timeout allows.
        for _ in 0..40 {
            tokio::time::sleep(Duration::from_millis(50)).await;
            if conn.write_all(b"x").await.is_err() {
                break;
            }
        }
        let got = until_closed(&mut conn).await;
        assert!(!got.starts_with(b"HTTP/1.1 200"), "{}", String::from_utf8_lossy(&got));
        let waited = opened.elapsed();
        assert!(waited < SHORT.connection, "closed after {waited:?}: not the header timeout");
    }

    #[tokio::test]
    async fn any_path_gets_the_metrics_and_the_connection_then_closes() {
        let addr = endpoint().await;
        let mut conn = TcpStream::connect(addr).await.unwrap();
        conn.write_all(b"GET / HTTP/1.1\r\nhost: x\r\n\r\n").await.unwrap();
        let text = String::from_utf8(until_closed(&mut conn).await).unwrap();
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"), "{text}");
        assert!(text.contains("\nadaspace_queries_total 1\n"), "{text}");
    }
}
