//! Logs and metrics: the tracing subscriber (text or JSON lines on stderr, `RUST_LOG`
//! filter, `info` by default) and the Prometheus endpoint on its own listener. The metric
//! names are `crate::metric`'s, a leaf module everything that records a metric shares.
//!
//! What a scrape holds (docs/operations.md, "Metrics", lists every family):
//! - the recorder's families: counters (all registered at 0 when the endpoint starts, so
//!   an alert on a counter that has not moved yet can be written), gauges, histograms
//!   (latencies in seconds; `adaspace_batch_size` in powers of two up to the batch
//!   limit); the per-RPC families come from the tower layer in [`rpc`];
//! - `process_*` (CPU, RSS, virtual memory, open and max fds, threads, start time), from
//!   the `metrics-process` collector, refreshed at each scrape;
//! - the per-session gauges, rendered at each scrape from the live sessions, which it
//!   reads through [`SessionList`] (the session registry implements it, so telemetry
//!   never imports the session module that itself records metrics) ([`sessions`]).
//!
//! The endpoint is hyper's HTTP/1.1 server on a listener we bind ourselves (rather than
//! the exporter's `http-listener`, which binds internally, so a port-0 address could not
//! be logged, and runs hyper without a timer, so its header read timeout never fires).
//! Every connection gets [`HEADER_READ_TIMEOUT`] to send its request head and
//! [`CONNECTION_TIMEOUT`] in all; one request per connection. A client that connects and
//! says nothing is dropped then, instead of holding its socket and task forever.
//!
//! The port is unauthenticated, so it may hold only a few descriptors: at most
//! `max_connections` connections are served at once (the server derives the cap from its
//! descriptor limit, `server::FdBudget`); one more is answered `503` and closed at
//! once. A thousand idle connections to it once used up a 1 024-descriptor limit, and
//! new gRPC connections and health probes timed out until they went away.

pub mod rpc;
pub mod sessions;

use std::{
    convert::Infallible,
    net::SocketAddr,
    sync::{Arc, Weak},
    time::Duration,
};

use hyper::{
    body::Incoming,
    header::{HeaderValue, CONTENT_TYPE},
    server::conn::http1,
    service::service_fn,
    Request, Response,
};
use hyper_util::rt::{TokioIo, TokioTimer};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use tokio::{net::TcpListener, sync::Semaphore};

use crate::metric;
pub use sessions::{MeteredSession, SessionList};

/// Connections `/metrics` serves at once unless `--metrics-max-connections` says
/// otherwise: a few scrapers and a person with curl, with room to spare.
pub const DEFAULT_METRICS_MAX_CONNECTIONS: usize = 64;
/// Time a metrics client has, once connected, to send its whole request head. Scrapers
/// send it at once; the clock runs from the accept, so trickling bytes does not extend
/// it.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// Time one metrics connection may last in all, head, render and response included: a
/// client that sends its request and never reads the answer is cut here.
pub const CONNECTION_TIMEOUT: Duration = Duration::from_secs(30);
/// How often histogram samples are drained into their buckets. The exporter keeps every
/// observation raw until then (a 16-byte sample in 64-sample blocks, freed through an
/// epoch collector), so what it holds is rate × this interval: at the exporter's default
/// of 5 s and ~50 000 requests/s (two observations each) that was ~500 000 samples, and
/// the allocator kept the high-water mark of every throughput burst, so the server's RSS
/// crept over a soak. At 100 ms it is ~10 000 samples (~200 KiB); the drain does the same
/// work per sample either way, only in smaller pieces.
const UPKEEP_EVERY: Duration = Duration::from_millis(100);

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
    #[error("binding the metrics listener {addr}: {cause}")]
    Bind { addr: SocketAddr, cause: std::io::Error },
}

/// Latency buckets, seconds: 5 µs (a small NearestActions request) to 10 s.
const LATENCY_BUCKETS: &[f64] =
    &[5e-6, 1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 5e-3, 0.025, 0.1, 0.5, 2.5, 10.0];
/// Per-call buckets, seconds: unary calls from 100 µs, streams up to 10 minutes.
const CALL_BUCKETS: &[f64] = &[
    1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0,
    60.0, 600.0,
];

/// Powers of two from 1 to the first one at or above `max_batch` (the batch limit).
pub fn batch_buckets(max_batch: usize) -> Vec<f64> {
    let top = max_batch.clamp(1, 1 << 30).next_power_of_two();
    std::iter::successors(Some(1usize), |b| (*b < top).then_some(b * 2)).map(|b| b as f64).collect()
}

/// What the endpoint serves besides the recorder: the registry (per-session gauges)
/// and the process collector.
struct Scrape {
    handle: PrometheusHandle,
    process: metrics_process::Collector,
    /// Weak: the endpoint's task lives as long as the runtime, and must not keep the
    /// registry (and with it the data directory's lock) alive after the server shut
    /// down. Dangling in the endpoint's own unit tests.
    registry: Weak<dyn SessionList>,
}

/// Installs the Prometheus recorder, registers every family, and binds the metrics
/// listener. `methods` are the gRPC methods the server registers; `max_batch` the batch
/// limit (the top of `adaspace_batch_size`'s buckets); `max_connections` how many
/// connections it serves at once (at least 1). Returns the bound address; the endpoint is
/// served until the runtime ends.
pub async fn serve_metrics(
    addr: SocketAddr,
    registry: Arc<dyn SessionList>,
    methods: &rpc::Methods,
    max_batch: usize,
    max_connections: usize,
) -> Result<SocketAddr, TelemetryError> {
    let recorder =
        |e: metrics_exporter_prometheus::BuildError| TelemetryError::Recorder(e.to_string());
    let handle = PrometheusBuilder::new()
        .set_buckets(LATENCY_BUCKETS)
        .map_err(recorder)?
        .set_buckets_for_metric(Matcher::Full(metric::BATCH_SIZE.into()), &batch_buckets(max_batch))
        .map_err(recorder)?
        .set_buckets_for_metric(Matcher::Full(metric::GRPC_SECONDS.into()), CALL_BUCKETS)
        .map_err(recorder)?
        .install_recorder()
        .map_err(recorder)?;
    describe();
    register(&*registry, methods);
    let process = metrics_process::Collector::default();
    process.describe();
    let scrape =
        Arc::new(Scrape { handle: handle.clone(), process, registry: Arc::downgrade(&registry) });
    let bound = serve_endpoint(addr, scrape, Timeouts::DEFAULT, max_connections).await?;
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

/// Registers every family of the recorder with its starting value: counters at 0,
/// gauges at what they are now, `build_info` at 1.
fn register(registry: &dyn SessionList, methods: &rpc::Methods) {
    use metrics::{counter, gauge};
    for name in [
        metric::QUERIES,
        metric::RECORDED_SAMPLES,
        metric::SWAPS,
        metric::REFUSED_SWAPS,
        metric::PERSIST_FAILURES,
        metric::EXPIRED_SESSIONS,
    ] {
        counter!(name).absolute(0);
    }
    for outcome in ["ok", "error"] {
        counter!(metric::REQUESTS, "outcome" => outcome).absolute(0);
    }
    for trigger in ["auto", "manual"] {
        counter!(metric::ADAPTATIONS, "trigger" => trigger).absolute(0);
    }
    for decision in adaspace_session::ScheduleDecision::ALL {
        counter!(metric::SCHEDULE_DECISIONS, "decision" => decision.as_str()).absolute(0);
    }
    methods.register_zeroes();
    let sessions = registry.metered();
    gauge!(metric::SESSIONS).set(sessions.len() as f64);
    sessions::set_totals(registry);
    let last_swap =
        sessions.iter().map(|s| s.series_stats().counters.last_swap_at_ms).max().unwrap_or(0);
    gauge!(metric::LAST_SWAP).set(last_swap as f64 / 1000.0);
    gauge!(metric::DRAINING).set(0.0);
    gauge!(metric::BUILD_INFO, "version" => env!("CARGO_PKG_VERSION"),
        "git_sha" => option_env!("ADASPACE_GIT_SHA").unwrap_or("unknown"))
    .set(1.0);
}

/// Marks the server as draining in `adaspace_draining`.
pub fn set_draining() {
    metrics::gauge!(metric::DRAINING).set(1.0);
}

#[derive(Debug, Clone, Copy)]
struct Timeouts {
    header_read: Duration,
    connection: Duration,
}

impl Timeouts {
    const DEFAULT: Self = Self { header_read: HEADER_READ_TIMEOUT, connection: CONNECTION_TIMEOUT };
}

/// Binds `addr` and serves `handle`'s exposition on it from a spawned task, at most
/// `max_connections` connections at once.
async fn serve_endpoint(
    addr: SocketAddr,
    scrape: Arc<Scrape>,
    timeouts: Timeouts,
    max_connections: usize,
) -> Result<SocketAddr, TelemetryError> {
    let listener =
        TcpListener::bind(addr).await.map_err(|cause| TelemetryError::Bind { addr, cause })?;
    let bound = listener.local_addr().map_err(|cause| TelemetryError::Bind { addr, cause })?;
    tokio::spawn(accept_loop(listener, scrape, timeouts, max_connections.max(1)));
    Ok(bound)
}

/// What a connection beyond the cap gets before it is closed: an answer a scraper logs
/// (rather than a bare reset), small enough for any socket's send buffer.
const BUSY_RESPONSE: &[u8] = b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: text/plain\r\n\
content-length: 41\r\nconnection: close\r\n\r\ntoo many /metrics connections; try again\n";

fn describe() {
    use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
    describe_counter!(metric::QUERIES, "proto-actions answered by NearestActions");
    describe_counter!(metric::REQUESTS, "NearestActions request messages, by outcome");
    describe_histogram!(metric::REQUEST_SECONDS, Unit::Seconds, "server time per request");
    describe_histogram!(metric::BATCH_SIZE, "proto-actions per NearestActions request");
    describe_counter!(metric::RECORDED_SAMPLES, "proto-actions buffered for adaptation");
    describe_gauge!(metric::BUFFER_FILL, "samples waiting in sample buffers");
    describe_counter!(metric::ADAPTATIONS, "adaptations run, by trigger");
    describe_histogram!(metric::ADAPTATION_SECONDS, Unit::Seconds, "adaptation wall time");
    describe_counter!(metric::SWAPS, "action sets swapped in");
    describe_counter!(metric::REFUSED_SWAPS, "action sets refused as worse");
    describe_counter!(
        metric::SCHEDULE_DECISIONS,
        "why adaptations ran or scheduled checks skipped one, by decision"
    );
    describe_counter!(metric::PERSIST_FAILURES, "failed snapshot writes");
    describe_gauge!(metric::SESSIONS, "live sessions");
    describe_counter!(metric::EXPIRED_SESSIONS, "sessions deleted for being idle past their TTL");
    describe_gauge!(metric::LAST_SWAP, Unit::Seconds, "Unix time of the last swap of any session");
    describe_gauge!(metric::DRAINING, "1 while the server drains, else 0");
    describe_gauge!(metric::BUILD_INFO, "build of this server (always 1)");
    describe_counter!(metric::GRPC_REQUESTS, "gRPC calls ended, by method and status code");
    describe_histogram!(metric::GRPC_SECONDS, Unit::Seconds, "gRPC call time to its status");
    describe_gauge!(metric::GRPC_OPEN_STREAMS, "streaming gRPC calls open");
}

async fn accept_loop(
    listener: TcpListener,
    scrape: Arc<Scrape>,
    timeouts: Timeouts,
    max_connections: usize,
) {
    let slots = Arc::new(Semaphore::new(max_connections));
    // Logged when refusals start, not per connection: a flood must not flood the log.
    let mut refusing = false;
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
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            if !refusing {
                refusing = true;
                tracing::warn!(
                    max_connections,
                    "metrics listener: every connection slot is taken; refusing more with 503"
                );
            }
            // Never blocks: a fresh socket's send buffer holds the whole answer. Closed
            // when dropped, so the descriptor is back at once.
            let _ = conn.try_write(BUSY_RESPONSE);
            continue;
        };
        refusing = false;
        let scrape = scrape.clone();
        tokio::spawn(async move {
            let _slot = slot;
            // Any method and path get the metrics.
            let service = service_fn(move |_: Request<Incoming>| {
                let response = exposition(&scrape);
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

fn exposition(scrape: &Scrape) -> Response<String> {
    scrape.process.collect();
    scrape.handle.run_upkeep();
    let registry = scrape.registry.upgrade();
    if let Some(registry) = &registry {
        sessions::set_totals(&**registry);
    }
    let mut text = scrape.handle.render();
    if let Some(registry) = &registry {
        sessions::render(&**registry, &mut text);
    }
    let mut response = Response::new(text);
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

    /// A scrape's sessions where there are none.
    struct NoSessions;

    impl SessionList for NoSessions {
        fn metered(&self) -> Vec<Arc<dyn MeteredSession>> {
            Vec::new()
        }
    }

    const SHORT: Timeouts =
        Timeouts { header_read: Duration::from_millis(300), connection: Duration::from_secs(3) };
    /// Hang guard: fails a test instead of letting it hang.
    const GUARD: Duration = Duration::from_secs(20);

    /// An endpoint with `SHORT` timeouts over a recorder of its own (not the global one)
    /// that has counted one query.
    async fn endpoint() -> SocketAddr {
        endpoint_with(3).await
    }

    async fn endpoint_with(max_connections: usize) -> SocketAddr {
        let recorder = PrometheusBuilder::new().build_recorder();
        let handle = recorder.handle();
        metrics::with_local_recorder(&recorder, || metrics::counter!(metric::QUERIES).increment(1));
        let process = metrics_process::Collector::default();
        let scrape = Arc::new(Scrape { handle, process, registry: Weak::<NoSessions>::new() });
        let addr = "127.0.0.1:0".parse().unwrap();
        serve_endpoint(addr, scrape, SHORT, max_connections).await.unwrap()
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
    async fn connections_beyond_the_cap_get_503_at_once_and_slots_come_back() {
        let addr = endpoint_with(2).await;
        let mut held = Vec::new();
        for _ in 0..2 {
            let conn = TcpStream::connect(addr).await.unwrap();
            held.push(conn);
        }
        // Accepted in order: once a third connection is refused, both slots are taken.
        let mut extra = TcpStream::connect(addr).await.unwrap();
        let got = String::from_utf8(until_closed(&mut extra).await).unwrap();
        assert!(got.starts_with("HTTP/1.1 503 Service Unavailable\r\n"), "{got}");
        assert!(got.ends_with("\r\n\r\ntoo many /metrics connections; try again\n"), "{got}");
        let length: usize = got
            .lines()
            .find_map(|l| l.strip_prefix("content-length: "))
            .and_then(|v| v.trim().parse().ok())
            .unwrap();
        assert_eq!(length, got.split("\r\n\r\n").nth(1).unwrap().len());
        // The held ones are still open (unanswered), and their slots come back when the
        // header timeout closes them: then a scrape is served again.
        for conn in &held {
            let err = conn.try_read(&mut [0; 16]).unwrap_err();
            assert_eq!(err.kind(), std::io::ErrorKind::WouldBlock);
        }
        for conn in &mut held {
            until_closed(conn).await;
        }
        let text = scrape(addr).await;
        assert!(text.starts_with("HTTP/1.1 200 OK\r\n"), "{text}");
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
