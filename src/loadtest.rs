//! `adaspace loadtest`: drives a running server on loopback and reports throughput and
//! round-trip latency for NearestActions, with `Ping` (the transport floor) measured in
//! the same run, and NearestActions again while adaptations are swapping.
//!
//! It creates its own session and deletes it at the end. Each phase runs S concurrent
//! closed-loop streams (send, wait for the answer, send the next) for the duration or
//! until the request budget is spent, whichever comes first:
//! 1. `ping`: S Ping streams;
//! 2. `nearest`: S NearestActions streams, session in manual mode (samples are recorded,
//!    as in production, but nothing adapts);
//! 3. `nearest_adapting` (with `--adapt-every N`): the same, session in auto mode
//!    adapting every N recorded samples, so swaps happen while it is measured.
//!
//! Queries are pre-generated (no RNG on the measured path) from a distribution that
//! drifts, so every adaptation has something new to do.
//!
//! `--soak` runs only the adapting phase, for up to an hour, and reports every
//! `--interval` seconds: p50/p99/max latency (from a log-linear histogram of 1.6%
//! resolution, since a soak's hundreds of millions of latencies do not fit in memory),
//! requests, swaps, and the server's resident memory (`--server-pid`, from
//! `/proc/PID/status`). Its exit status is the soak's verdict: any RPC or in-band error
//! ends the run at once (so a finished soak had none), RSS after the first interval (the
//! warm-up) may grow at most `--max-rss-growth`, and each interval's p99 may be at most
//! `--max-p99-ratio` times the first interval's.

use std::{
    net::SocketAddr,
    path::PathBuf,
    time::{Duration, Instant},
};

use clap::Args;
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde::Serialize;
use tokio::sync::mpsc;
use tokio_stream::{wrappers::ReceiverStream, StreamExt};
use tonic::{
    metadata::MetadataValue,
    service::{interceptor::InterceptedService, Interceptor},
    transport::{Channel, Endpoint},
    Request, Status,
};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};

/// `adaspace loadtest`: measure a running server.
#[derive(Debug, Clone, Args)]
pub struct LoadtestArgs {
    /// The server, e.g. http://127.0.0.1:50051 (loopback only).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub target: String,
    /// Concurrent streams per phase (1..=256).
    #[arg(long, default_value_t = 1)]
    pub streams: usize,
    /// Proto-actions per request (1..=65536).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Nearest discrete actions per proto-action.
    #[arg(long, default_value_t = 25)]
    pub k: u32,
    /// Dimensions of the session's box [-1, 1]^n.
    #[arg(long, default_value_t = 1)]
    pub dims: usize,
    /// Session size k (discrete actions).
    #[arg(long, default_value_t = 255)]
    pub size: u64,
    /// Seconds per phase (0 < D <= 300).
    #[arg(long, default_value_t = 5.0)]
    pub duration: f64,
    /// Also measure while adapting every N recorded samples (0: skip that phase).
    #[arg(long, default_value_t = 0)]
    pub adapt_every: u64,
    /// Requests per phase at most, over all streams.
    #[arg(long, default_value_t = 5_000_000)]
    pub max_requests: u64,
    /// Bearer token file, for a server started with --auth-token-file.
    #[arg(long)]
    pub auth_token_file: Option<PathBuf>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Soak: only the adapting phase (needs --adapt-every), --duration up to 3600 s,
    /// reported per --interval; the exit status is the verdict. --max-requests does not
    /// apply.
    #[arg(long)]
    pub soak: bool,
    /// Soak: seconds per reported interval; the first one is the warm-up.
    #[arg(long, default_value_t = 60.0)]
    pub interval: f64,
    /// Soak: the server's pid, to sample its RSS (Linux /proc) at every interval's end.
    #[arg(long)]
    pub server_pid: Option<u32>,
    /// Soak: the largest allowed RSS growth after the warm-up, as a fraction.
    #[arg(long, default_value_t = 0.10)]
    pub max_rss_growth: f64,
    /// Soak: the largest allowed interval p99 over the first interval's (0: unchecked).
    #[arg(long, default_value_t = 1.5)]
    pub max_p99_ratio: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadtestError {
    #[error("--{flag} must be {range}, got {got}")]
    Arg { flag: &'static str, range: &'static str, got: String },
    #[error("--target {0}: only loopback targets (127.0.0.0/8, ::1, localhost) are load-tested")]
    NotLoopback(String),
    #[error("reading --auth-token-file: {0}")]
    Token(std::io::Error),
    #[error("connecting to {target}: {source}")]
    Connect { target: String, source: tonic::transport::Error },
    #[error("{call}: {status}")]
    Rpc { call: &'static str, status: Status },
    #[error("a stream task failed: {0}")]
    Task(String),
    #[error("reading the server's RSS from /proc/{pid}/status: {source}")]
    Rss { pid: u32, source: std::io::Error },
    #[error("soak failed: {0}")]
    Soak(String),
}

fn rpc(call: &'static str) -> impl FnOnce(Status) -> LoadtestError {
    move |status| LoadtestError::Rpc { call, status }
}

/// Latency summary of one phase, microseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Phase {
    pub name: &'static str,
    pub streams: usize,
    pub requests: u64,
    pub proto_actions: u64,
    pub seconds: f64,
    pub requests_per_sec: f64,
    pub proto_actions_per_sec: f64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Adaptations run and action-set swaps made during the phase.
    pub adaptations: u64,
    pub swaps: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub target: String,
    pub dims: usize,
    pub size: u64,
    pub k: u32,
    pub batch: usize,
    pub adapt_every: u64,
    pub phases: Vec<Phase>,
    /// With `--soak`: the per-interval figures and the verdict.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub soak: Option<Soak>,
}

/// One reported interval of a soak.
#[derive(Debug, Clone, Serialize)]
pub struct Interval {
    /// Seconds since the soak started, at the interval's end.
    pub end_s: f64,
    pub requests: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
    /// Adaptations and swaps in the interval.
    pub adaptations: u64,
    pub swaps: u64,
    /// The server's VmRSS at the interval's end (with `--server-pid`).
    pub rss_mib: Option<f64>,
    /// Of which private memory (RssAnon): the heap, where a leak would show.
    pub rss_anon_mib: Option<f64>,
    /// The machine's 1-minute load average at the interval's end.
    pub load1: Option<f64>,
}

/// A soak's figures and verdict.
#[derive(Debug, Clone, Serialize)]
pub struct Soak {
    pub streams: usize,
    pub seconds: f64,
    /// Always 0 in a finished soak: the first error ends the run with that error.
    pub errors: u64,
    pub rss_start_mib: Option<f64>,
    /// RSS after the first interval (the warm-up).
    pub rss_warm_mib: Option<f64>,
    pub rss_max_after_warm_mib: Option<f64>,
    /// `rss_max_after_warm / rss_warm - 1`: the verdict's figure.
    pub rss_growth: Option<f64>,
    /// The same for RssAnon alone (reported, not judged).
    pub rss_anon_growth: Option<f64>,
    /// The largest interval p99 over the first interval's.
    pub p99_ratio: f64,
    pub intervals: Vec<Interval>,
    /// Every criterion broken, empty when the soak passed.
    pub failures: Vec<String>,
}

#[derive(Clone)]
struct Auth(Option<MetadataValue<tonic::metadata::Ascii>>);

impl Interceptor for Auth {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

type Client = ActionSpaceClient<InterceptedService<Channel, Auth>>;

fn check(args: &LoadtestArgs) -> Result<(), LoadtestError> {
    let bad = |flag, range, got: String| Err(LoadtestError::Arg { flag, range, got });
    if !(1..=256).contains(&args.streams) {
        return bad("streams", "in 1..=256", args.streams.to_string());
    }
    if !(1..=65536).contains(&args.batch) {
        return bad("batch", "in 1..=65536", args.batch.to_string());
    }
    if args.k == 0 {
        return bad("k", ">= 1", "0".into());
    }
    if args.soak {
        if !(args.duration > 0.0 && args.duration <= 3600.0) {
            return bad("duration", "in (0, 3600] seconds with --soak", args.duration.to_string());
        }
        if !(args.interval > 0.0 && args.interval <= args.duration) {
            return bad("interval", "in (0, --duration] seconds", args.interval.to_string());
        }
        if args.adapt_every == 0 {
            return bad("adapt-every", ">= 1 with --soak (a soak adapts throughout)", "0".into());
        }
    } else if !(args.duration > 0.0 && args.duration <= 300.0) {
        return bad("duration", "in (0, 300] seconds", args.duration.to_string());
    }
    if args.max_requests == 0 {
        return bad("max-requests", ">= 1", "0".into());
    }
    // Decided without DNS: an IP literal on loopback, or `localhost`.
    let target = args.target.as_str();
    let hostport = target.split("://").nth(1).unwrap_or(target).trim_end_matches('/');
    let loopback = match hostport.parse::<SocketAddr>() {
        Ok(a) => a.ip().is_loopback(),
        Err(_) => hostport
            .rsplit_once(':')
            .is_some_and(|(h, p)| h == "localhost" && p.parse::<u16>().is_ok()),
    };
    if !loopback {
        return Err(LoadtestError::NotLoopback(target.into()));
    }
    Ok(())
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let i = ((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i] as f64 / 1000.0
}

fn summarize(
    name: &'static str,
    streams: usize,
    mut lat_ns: Vec<u64>,
    rows: u64,
    secs: f64,
    (swaps, adaptations): (u64, u64),
) -> Phase {
    lat_ns.sort_unstable();
    let requests = lat_ns.len() as u64;
    Phase {
        name,
        streams,
        requests,
        proto_actions: requests * rows,
        seconds: secs,
        requests_per_sec: requests as f64 / secs,
        proto_actions_per_sec: (requests * rows) as f64 / secs,
        p50_us: percentile(&lat_ns, 0.50),
        p90_us: percentile(&lat_ns, 0.90),
        p99_us: percentile(&lat_ns, 0.99),
        max_us: lat_ns.last().map_or(0.0, |&v| v as f64 / 1000.0),
        adaptations,
        swaps,
    }
}

/// Latencies of one soak interval in log-linear buckets: exact below 64 ns, then 64
/// buckets per power of two (at most 1/64 = 1.6% wide). Shared by every stream: one
/// relaxed increment per request, nothing kept per request.
struct Histogram {
    counts: Vec<std::sync::atomic::AtomicU64>,
}

impl Histogram {
    const SUB: u32 = 6;
    const BUCKETS: usize = 64 + (64 - Self::SUB as usize) * 64;

    fn new() -> Self {
        Self { counts: (0..Self::BUCKETS).map(|_| 0.into()).collect() }
    }

    fn index(ns: u64) -> usize {
        if ns < 64 {
            return ns as usize;
        }
        let e = 63 - ns.leading_zeros();
        let m = (ns >> (e - Self::SUB)) & 63;
        64 + (e - Self::SUB) as usize * 64 + m as usize
    }

    /// The middle of bucket `i`, in nanoseconds.
    fn value(i: usize) -> f64 {
        if i < 64 {
            return i as f64;
        }
        let (e, m) = ((i - 64) / 64 + Self::SUB as usize, (i - 64) % 64);
        let width = 1u64 << (e - Self::SUB as usize);
        ((64 + m as u64) * width) as f64 + width as f64 / 2.0
    }

    fn record(&self, ns: u64) {
        self.counts[Self::index(ns)].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }

    /// (count, p50, p99, max), microseconds.
    fn summary(&self) -> (u64, f64, f64, f64) {
        let counts: Vec<u64> =
            self.counts.iter().map(|c| c.load(std::sync::atomic::Ordering::Relaxed)).collect();
        let total: u64 = counts.iter().sum();
        let at = |p: f64| {
            let rank = ((total as f64 * p).ceil() as u64).clamp(1, total.max(1));
            let mut seen = 0;
            for (i, c) in counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    return Self::value(i) / 1000.0;
                }
            }
            0.0
        };
        let max = counts.iter().rposition(|&c| c > 0).map_or(0.0, |i| Self::value(i) / 1000.0);
        (
            total,
            if total == 0 { 0.0 } else { at(0.5) },
            if total == 0 { 0.0 } else { at(0.99) },
            max,
        )
    }
}

/// The per-interval histograms of a soak; a latency counts in the interval its request
/// was sent in.
struct Intervals {
    start: Instant,
    every: Duration,
    hists: Vec<Histogram>,
}

impl Intervals {
    fn record(&self, sent: Instant, ns: u64) {
        let i = (sent.duration_since(self.start).as_secs_f64() / self.every.as_secs_f64()) as usize;
        self.hists[i.min(self.hists.len() - 1)].record(ns);
    }
}

/// The server's memory from `/proc/PID/status`, MiB: (VmRSS, RssAnon). RssAnon is the
/// heap and other private memory; the rest of VmRSS is mostly the binary's own pages,
/// which grow as code paths first run and never leak.
fn rss_mib(pid: u32) -> Result<(f64, f64), LoadtestError> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .map_err(|source| LoadtestError::Rss { pid, source })?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map(|kb| kb / 1024.0)
            .ok_or_else(|| LoadtestError::Rss {
                pid,
                source: std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("no {name} line"),
                ),
            })
    };
    Ok((field("VmRSS:")?, field("RssAnon:")?))
}

/// The 1-minute load average, to read latencies by: the machine may be shared.
fn load1() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split(' ').next()?.parse().ok()
}

/// The soak's figures and verdict from its intervals.
fn judge(
    args: &LoadtestArgs,
    seconds: f64,
    rss_start: Option<f64>,
    intervals: Vec<Interval>,
) -> Soak {
    let rss_warm = intervals.first().and_then(|i| i.rss_mib);
    let rss_max = intervals.iter().skip(1).filter_map(|i| i.rss_mib).reduce(f64::max);
    let rss_growth = rss_warm.zip(rss_max).map(|(w, m)| m / w - 1.0);
    let anon_warm = intervals.first().and_then(|i| i.rss_anon_mib);
    let anon_max = intervals.iter().skip(1).filter_map(|i| i.rss_anon_mib).reduce(f64::max);
    let rss_anon_growth = anon_warm.zip(anon_max).map(|(w, m)| m / w - 1.0);
    let first_p99 = intervals.first().map_or(0.0, |i| i.p99_us);
    let worst = intervals.iter().map(|i| i.p99_us).fold(0.0, f64::max);
    let p99_ratio = if first_p99 > 0.0 { worst / first_p99 } else { 0.0 };
    let mut failures = Vec::new();
    if let Some(g) = rss_growth {
        if g > args.max_rss_growth {
            failures.push(format!(
                "RSS grew {:.1}% after the warm-up ({:.1} -> {:.1} MiB), over --max-rss-growth {}",
                g * 100.0,
                rss_warm.unwrap_or_default(),
                rss_max.unwrap_or_default(),
                args.max_rss_growth
            ));
        }
    }
    if args.max_p99_ratio > 0.0 && p99_ratio > args.max_p99_ratio {
        failures.push(format!(
            "an interval's p99 is {p99_ratio:.2}x the first interval's ({worst:.0} vs {first_p99:.0} µs), over --max-p99-ratio {}",
            args.max_p99_ratio
        ));
    }
    if intervals.iter().any(|i| i.requests == 0) {
        failures.push("an interval answered no request".into());
    }
    Soak {
        streams: args.streams,
        seconds,
        errors: 0,
        rss_start_mib: rss_start,
        rss_warm_mib: rss_warm,
        rss_max_after_warm_mib: rss_max,
        rss_growth,
        rss_anon_growth,
        p99_ratio,
        intervals,
        failures,
    }
}

/// The soak's verdict as the command's result: an error naming every broken criterion.
pub fn verdict(report: &Report) -> Result<(), LoadtestError> {
    match &report.soak {
        Some(s) if !s.failures.is_empty() => Err(LoadtestError::Soak(s.failures.join("; "))),
        _ => Ok(()),
    }
}

/// Pre-generated requests for one stream: a peaked distribution around 0, which
/// [`nearest_stream`] shifts as it goes.
fn requests(
    seed: u64,
    dims: usize,
    batch: usize,
    k: u32,
    session: &str,
    count: usize,
) -> Vec<pb::NearestActionsRequest> {
    let mut rng = StdRng::seed_from_u64(seed);
    (0..count)
        .map(|i| {
            let proto_actions = (0..batch * dims)
                .map(|_| rng.random_range(-0.25f32..0.25) + rng.random_range(-0.25f32..0.25))
                .collect();
            pb::NearestActionsRequest {
                session_id: session.to_owned(),
                proto_actions,
                k,
                record: None,
                request_id: i as u64,
            }
        })
        .collect()
}

struct Budget {
    until: Instant,
    max_requests: u64,
    used: std::sync::atomic::AtomicU64,
}

impl Budget {
    fn take(&self) -> bool {
        Instant::now() < self.until
            && self.used.fetch_add(1, std::sync::atomic::Ordering::Relaxed) < self.max_requests
    }
}

/// One closed-loop NearestActions stream. The centre of the queries drifts by
/// `0.5 sin(2π t / period)` with `t` the coordinates sent by all streams (estimated as
/// this stream's times `streams`), so every adaptation window sees a new distribution.
async fn nearest_stream(
    mut client: Client,
    reqs: Vec<pb::NearestActionsRequest>,
    budget: std::sync::Arc<Budget>,
    streams: usize,
    period: f64,
    soak: Option<std::sync::Arc<Intervals>>,
) -> Result<Vec<u64>, LoadtestError> {
    let (tx, rx) = mpsc::channel(1);
    let mut responses = client
        .nearest_actions(ReceiverStream::new(rx))
        .await
        .map_err(rpc("NearestActions"))?
        .into_inner();
    let mut lat = Vec::new();
    let mut i = 0;
    let mut sent = 0.0;
    while budget.take() {
        let mut req = reqs[i % reqs.len()].clone();
        i += 1;
        let offset = (0.5 * (std::f64::consts::TAU * sent * streams as f64 / period).sin()) as f32;
        for v in &mut req.proto_actions {
            *v = (*v + offset).clamp(-1.0, 1.0);
        }
        sent += req.proto_actions.len() as f64;
        let start = Instant::now();
        if tx.send(req).await.is_err() {
            break;
        }
        let resp = responses
            .next()
            .await
            .ok_or_else(|| LoadtestError::Task("NearestActions stream ended".into()))?
            .map_err(rpc("NearestActions"))?;
        let ns = start.elapsed().as_nanos() as u64;
        match &soak {
            Some(iv) => iv.record(start, ns),
            None => lat.push(ns),
        }
        if let Some(e) = resp.error {
            return Err(LoadtestError::Task(format!("in-band error {}: {}", e.code, e.message)));
        }
    }
    Ok(lat)
}

async fn ping_stream(
    mut client: Client,
    budget: std::sync::Arc<Budget>,
) -> Result<Vec<u64>, LoadtestError> {
    let (tx, rx) = mpsc::channel(1);
    let mut responses =
        client.ping(ReceiverStream::new(rx)).await.map_err(rpc("Ping"))?.into_inner();
    let mut lat = Vec::new();
    let mut id = 0;
    while budget.take() {
        id += 1;
        let start = Instant::now();
        if tx.send(pb::PingRequest { request_id: id, payload: Vec::new() }).await.is_err() {
            break;
        }
        responses
            .next()
            .await
            .ok_or_else(|| LoadtestError::Task("Ping stream ended".into()))?
            .map_err(rpc("Ping"))?;
        lat.push(start.elapsed().as_nanos() as u64);
    }
    Ok(lat)
}

async fn run_phase<F, Fut>(
    clients: &[Client],
    streams: usize,
    args: &LoadtestArgs,
    mut make: F,
) -> Result<(Vec<u64>, f64), LoadtestError>
where
    F: FnMut(usize, Client, std::sync::Arc<Budget>) -> Fut,
    Fut: std::future::Future<Output = Result<Vec<u64>, LoadtestError>> + Send + 'static,
{
    let started = Instant::now();
    let budget = std::sync::Arc::new(Budget {
        until: started + Duration::from_secs_f64(args.duration),
        max_requests: args.max_requests,
        used: 0.into(),
    });
    let tasks: Vec<_> = (0..streams)
        .map(|s| tokio::spawn(make(s, clients[s % clients.len()].clone(), budget.clone())))
        .collect();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.map_err(|e| LoadtestError::Task(e.to_string()))??);
    }
    Ok((all, started.elapsed().as_secs_f64()))
}

/// (swaps, adaptations) so far.
async fn swaps(client: &mut Client, id: &str) -> Result<(u64, u64), LoadtestError> {
    let s = client
        .get_stats(pb::GetStatsRequest { session_id: id.into() })
        .await
        .map_err(rpc("GetStats"))?
        .into_inner();
    Ok((s.swaps, s.adaptations))
}

/// Runs the load test and returns its report.
pub async fn run(args: &LoadtestArgs) -> Result<Report, LoadtestError> {
    check(args)?;
    let token = match &args.auth_token_file {
        Some(p) => {
            let raw = std::fs::read_to_string(p).map_err(LoadtestError::Token)?;
            let v = format!("Bearer {}", raw.trim()).parse().map_err(|_| {
                LoadtestError::Token(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    "token is not ASCII",
                ))
            })?;
            Some(v)
        }
        None => None,
    };
    let endpoint = Endpoint::from_shared(args.target.clone())
        .map_err(|e| LoadtestError::Connect { target: args.target.clone(), source: e })?
        .tcp_nodelay(true);
    // Streams share a few connections, as agents in a handful of processes would.
    let mut clients = Vec::new();
    for _ in 0..args.streams.min(4) {
        let ch = endpoint
            .connect()
            .await
            .map_err(|e| LoadtestError::Connect { target: args.target.clone(), source: e })?;
        clients.push(
            ActionSpaceClient::with_interceptor(ch, Auth(token.clone()))
                .max_decoding_message_size(usize::MAX),
        );
    }
    let mut control = clients[0].clone();
    let manual = pb::AdaptationPolicy {
        mode: pb::adaptation_policy::Mode::Manual as i32,
        ..Default::default()
    };
    let session = control
        .create_session(pb::CreateSessionRequest {
            low: vec![-1.0; args.dims],
            high: vec![1.0; args.dims],
            size: args.size,
            policy: Some(manual),
            name: format!("loadtest-{}", std::process::id()),
            ..Default::default()
        })
        .await
        .map_err(rpc("CreateSession"))?
        .into_inner();
    let id = session.id.clone();
    let (result, soak) = if args.soak {
        match soak(args, &clients, &mut control, &id).await {
            Ok(s) => (Ok(Vec::new()), Some(s)),
            Err(e) => (Err(e), None),
        }
    } else {
        (phases(args, &clients, &mut control, &id).await, None)
    };
    // Clean up even when a phase failed.
    let _ = control.delete_session(pb::DeleteSessionRequest { session_id: id }).await;
    let phases = result?;
    Ok(Report {
        target: args.target.clone(),
        dims: args.dims,
        size: args.size,
        k: args.k,
        batch: args.batch,
        adapt_every: args.adapt_every,
        phases,
        soak,
    })
}

async fn set_auto(control: &mut Client, id: &str, adapt_every: u64) -> Result<(), LoadtestError> {
    let auto = pb::AdaptationPolicy {
        mode: pb::adaptation_policy::Mode::Auto as i32,
        adapt_every,
        ..Default::default()
    };
    control
        .update_session(pb::UpdateSessionRequest { session_id: id.into(), policy: Some(auto) })
        .await
        .map_err(rpc("UpdateSession"))?;
    Ok(())
}

/// `--soak`: S adapting streams for the whole duration, sampled every interval.
async fn soak(
    args: &LoadtestArgs,
    clients: &[Client],
    control: &mut Client,
    id: &str,
) -> Result<Soak, LoadtestError> {
    let s = args.streams;
    let period = (8 * args.adapt_every * args.dims as u64) as f64;
    let pools: Vec<_> =
        (0..s).map(|i| requests(i as u64, args.dims, args.batch, args.k, id, 512)).collect();
    set_auto(control, id, args.adapt_every).await?;
    let rss_start = args.server_pid.map(rss_mib).transpose()?.map(|r| r.0);
    let every = Duration::from_secs_f64(args.interval);
    let n = (args.duration / args.interval).ceil() as usize;
    let started = Instant::now();
    let iv = std::sync::Arc::new(Intervals {
        start: started,
        every,
        hists: (0..n).map(|_| Histogram::new()).collect(),
    });
    let budget = std::sync::Arc::new(Budget {
        until: started + Duration::from_secs_f64(args.duration),
        max_requests: u64::MAX,
        used: 0.into(),
    });
    let mut tasks = tokio::task::JoinSet::new();
    for i in 0..s {
        let (c, b, iv) = (clients[i % clients.len()].clone(), budget.clone(), iv.clone());
        tasks.spawn(nearest_stream(c, pools[i].clone(), b, s, period, Some(iv)));
    }
    // Sample at every interval's end while the streams run; a stream that fails ends
    // the soak at once with its error.
    let mut intervals = Vec::with_capacity(n);
    let mut last = swaps(control, id).await?;
    let duration = Duration::from_secs_f64(args.duration);
    for i in 0..n {
        let end = started + every.mul_f64((i + 1) as f64).min(duration);
        let sleep = tokio::time::sleep_until(end.into());
        tokio::pin!(sleep);
        loop {
            tokio::select! {
                () = &mut sleep => break,
                Some(done) = tasks.join_next() => {
                    done.map_err(|e| LoadtestError::Task(e.to_string()))??;
                }
            }
        }
        let rss = args.server_pid.map(rss_mib).transpose()?;
        let now = swaps(control, id).await?;
        let (requests, p50, p99, max) = iv.hists[i].summary();
        intervals.push(Interval {
            end_s: started.elapsed().as_secs_f64(),
            requests,
            p50_us: p50,
            p99_us: p99,
            max_us: max,
            adaptations: now.1 - last.1,
            swaps: now.0 - last.0,
            rss_mib: rss.map(|r| r.0),
            rss_anon_mib: rss.map(|r| r.1),
            load1: load1(),
        });
        last = now;
    }
    while let Some(done) = tasks.join_next().await {
        done.map_err(|e| LoadtestError::Task(e.to_string()))??;
    }
    Ok(judge(args, started.elapsed().as_secs_f64(), rss_start, intervals))
}

async fn phases(
    args: &LoadtestArgs,
    clients: &[Client],
    control: &mut Client,
    id: &str,
) -> Result<Vec<Phase>, LoadtestError> {
    let s = args.streams;
    let pool = 512;
    // Eight adaptation windows per drift cycle (or 100 000 proto-actions without one).
    let window = if args.adapt_every > 0 { args.adapt_every } else { 12_500 };
    let period = (8 * window * args.dims as u64) as f64;
    let pools: Vec<_> =
        (0..s).map(|i| requests(i as u64, args.dims, args.batch, args.k, id, pool)).collect();
    let mut out = Vec::new();

    let (lat, secs) = run_phase(clients, s, args, |_, c, b| ping_stream(c, b)).await?;
    out.push(summarize("ping", s, lat, 0, secs, (0, 0)));

    let before = swaps(control, id).await?;
    let (lat, secs) = run_phase(clients, s, args, |i, c, b| {
        nearest_stream(c, pools[i].clone(), b, s, period, None)
    })
    .await?;
    let after = swaps(control, id).await?;
    out.push(summarize(
        "nearest",
        s,
        lat,
        args.batch as u64,
        secs,
        (after.0 - before.0, after.1 - before.1),
    ));

    if args.adapt_every > 0 {
        set_auto(control, id, args.adapt_every).await?;
        let before = swaps(control, id).await?;
        let (lat, secs) = run_phase(clients, s, args, |i, c, b| {
            nearest_stream(c, pools[i].clone(), b, s, period, None)
        })
        .await?;
        let after = swaps(control, id).await?;
        out.push(summarize(
            "nearest_adapting",
            s,
            lat,
            args.batch as u64,
            secs,
            (after.0 - before.0, after.1 - before.1),
        ));
    }
    Ok(out)
}

/// The human-readable table.
pub fn render(r: &Report) -> String {
    if let Some(soak) = &r.soak {
        return render_soak(r, soak);
    }
    let mut s = format!(
        "adaspace loadtest {}: dims {} size {} K {} batch {} adapt_every {}\n{:<17} {:>7} {:>9} {:>13} {:>9} {:>9} {:>9} {:>9} {:>11}\n",
        r.target, r.dims, r.size, r.k, r.batch, r.adapt_every,
        "phase", "streams", "requests", "actions/s", "p50 µs", "p90 µs", "p99 µs", "max µs", "adapt/swap"
    );
    for p in &r.phases {
        s += &format!(
            "{:<17} {:>7} {:>9} {:>13.0} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>11}\n",
            p.name,
            p.streams,
            p.requests,
            p.proto_actions_per_sec,
            p.p50_us,
            p.p90_us,
            p.p99_us,
            p.max_us,
            format!("{}/{}", p.adaptations, p.swaps)
        );
    }
    s
}

fn render_soak(r: &Report, s: &Soak) -> String {
    let mib = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.1}"));
    let mut out = format!(
        "adaspace loadtest --soak {}: {} streams, dims {} size {} K {} batch {} adapt_every {}, {:.0} s\n{:>7} {:>10} {:>9} {:>9} {:>9} {:>11} {:>9} {:>9} {:>6}\n",
        r.target, s.streams, r.dims, r.size, r.k, r.batch, r.adapt_every, s.seconds,
        "end s", "requests", "p50 µs", "p99 µs", "max µs", "adapt/swap", "RSS MiB", "anon MiB", "load1"
    );
    for i in &s.intervals {
        out += &format!(
            "{:>7.0} {:>10} {:>9.1} {:>9.1} {:>9.1} {:>11} {:>9} {:>9} {:>6}\n",
            i.end_s,
            i.requests,
            i.p50_us,
            i.p99_us,
            i.max_us,
            format!("{}/{}", i.adaptations, i.swaps),
            mib(i.rss_mib),
            mib(i.rss_anon_mib),
            i.load1.map_or("-".to_owned(), |l| format!("{l:.1}"))
        );
    }
    out += &format!(
        "errors {}; RSS start {} MiB, after warm-up {} MiB, max after {} MiB ({}; anon {}); p99 worst/first {:.2}x\n",
        s.errors,
        mib(s.rss_start_mib),
        mib(s.rss_warm_mib),
        mib(s.rss_max_after_warm_mib),
        s.rss_growth.map_or("-".to_owned(), |g| format!("{:+.1}%", g * 100.0)),
        s.rss_anon_growth.map_or("-".to_owned(), |g| format!("{:+.1}%", g * 100.0)),
        s.p99_ratio
    );
    out += &if s.failures.is_empty() {
        "soak: PASS\n".to_owned()
    } else {
        format!("soak: FAIL: {}\n", s.failures.join("; "))
    };
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<u64> = (1..=100).map(|i| i * 1000).collect();
        assert_eq!(
            (percentile(&v, 0.5), percentile(&v, 0.9), percentile(&v, 0.99)),
            (50.0, 90.0, 99.0)
        );
        assert_eq!(percentile(&[7000], 0.99), 7.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }

    #[test]
    fn only_loopback_targets() {
        let args = |t: &str| LoadtestArgs {
            target: t.into(),
            streams: 1,
            batch: 1,
            k: 1,
            dims: 1,
            size: 3,
            duration: 1.0,
            adapt_every: 0,
            max_requests: 1,
            auth_token_file: None,
            json: false,
            soak: false,
            interval: 60.0,
            server_pid: None,
            max_rss_growth: 0.1,
            max_p99_ratio: 1.5,
        };
        assert!(check(&args("http://127.0.0.1:1")).is_ok());
        assert!(check(&args("http://[::1]:1")).is_ok());
        assert!(matches!(check(&args("http://10.1.2.3:1")), Err(LoadtestError::NotLoopback(_))));
        assert!(matches!(check(&args("http://8.8.8.8:50051")), Err(LoadtestError::NotLoopback(_))));
        assert!(matches!(
            check(&args("http://example.com:80")),
            Err(LoadtestError::NotLoopback(_))
        ));
        assert!(check(&args("http://localhost:50051")).is_ok());
        let mut a = args("http://127.0.0.1:1");
        a.streams = 0;
        assert_eq!(check(&a).unwrap_err().to_string(), "--streams must be in 1..=256, got 0");
        let mut a = args("http://127.0.0.1:1");
        a.soak = true;
        assert!(check(&a).unwrap_err().to_string().starts_with("--interval must be"));
        a.interval = 0.5;
        assert!(check(&a).unwrap_err().to_string().starts_with("--adapt-every must be"));
        a.adapt_every = 10;
        a.duration = 600.0;
        assert!(check(&a).is_ok(), "a soak may run past the phases' 300 s");
    }

    #[test]
    fn the_histogram_is_within_its_bucket_width() {
        let h = Histogram::new();
        for ns in 1..=100_000u64 {
            h.record(ns * 1000);
        }
        let (n, p50, p99, max) = h.summary();
        assert_eq!(n, 100_000);
        for (got, want) in [(p50, 50_000.0), (p99, 99_000.0), (max, 100_000.0)] {
            assert!((got - want).abs() / want < 1.0 / 64.0, "{got} vs {want}");
        }
        // Every value lands in the bucket whose range holds it.
        for ns in [0, 1, 63, 64, 65, 127, 128, 1 << 20, (1 << 20) + 12345, u64::MAX / 3] {
            let i = Histogram::index(ns);
            let mid = Histogram::value(i);
            assert!((mid - ns as f64).abs() <= (ns as f64 / 64.0).max(0.5), "{ns}: {mid}");
        }
        assert_eq!(Histogram::index(u64::MAX), Histogram::BUCKETS - 1);
    }

    #[test]
    fn the_soak_verdict_names_what_broke() {
        let args = LoadtestArgs {
            target: String::new(),
            streams: 2,
            batch: 1,
            k: 1,
            dims: 1,
            size: 3,
            duration: 3.0,
            adapt_every: 10,
            max_requests: 1,
            auth_token_file: None,
            json: false,
            soak: true,
            interval: 1.0,
            server_pid: Some(1),
            max_rss_growth: 0.1,
            max_p99_ratio: 1.5,
        };
        let iv = |p99_us, rss| Interval {
            end_s: 0.0,
            requests: 10,
            p50_us: 1.0,
            p99_us,
            max_us: p99_us,
            adaptations: 1,
            swaps: 1,
            rss_mib: Some(rss),
            rss_anon_mib: Some(rss / 2.0),
            load1: None,
        };
        let ok =
            judge(&args, 3.0, Some(8.0), vec![iv(100.0, 20.0), iv(140.0, 21.0), iv(90.0, 21.9)]);
        assert!(ok.failures.is_empty(), "{:?}", ok.failures);
        assert!((ok.rss_growth.unwrap() - 0.095).abs() < 1e-9);
        let bad = judge(&args, 3.0, Some(8.0), vec![iv(100.0, 20.0), iv(160.0, 23.0)]);
        assert_eq!(bad.failures.len(), 2, "{:?}", bad.failures);
        assert!(bad.failures[0].contains("RSS grew 15.0%"), "{:?}", bad.failures);
        assert!(bad.failures[1].contains("1.60x"), "{:?}", bad.failures);
    }
}
