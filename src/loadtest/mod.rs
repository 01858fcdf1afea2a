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
//!
//! Here: the arguments, the connections and the closed-loop streams, the phases and
//! their report; [`soak`] the soak's intervals, memory samples and verdict; [`report`]
//! the human-readable tables.

mod report;
mod soak;

pub use report::render;
pub use soak::{verdict, Interval, Soak};

use std::{
    net::SocketAddr,
    time::{Duration, Instant},
};

use clap::Args;
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde::Serialize;
use tokio::sync::mpsc;
use tokio_stream::{wrappers::ReceiverStream, StreamExt};
use tonic::Status;

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};

use crate::dial::{Channel, DialArgs, DialError, Dialer};

/// `adaspace loadtest`: measure a running server.
#[derive(Debug, Clone, Args)]
pub struct LoadtestArgs {
    /// The server (loopback only): HOST:PORT, http://HOST:PORT, https://HOST:PORT or
    /// unix:PATH.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub target: String,
    #[command(flatten)]
    pub dial: DialArgs,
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
    #[error(transparent)]
    Dial(#[from] DialError),
    #[error("{call}: {status}")]
    Rpc { call: &'static str, status: Status },
    #[error("a stream task failed: {0}")]
    Task(String),
    #[error("reading the server's RSS from /proc/{pid}/status: {cause}")]
    Rss { pid: u32, cause: std::io::Error },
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

type Client = ActionSpaceClient<Channel>;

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
    // Decided without DNS: an IP literal on loopback, or `localhost`; a Unix socket is
    // on this host by definition.
    let target = args.target.as_str();
    if target.starts_with("unix:") {
        return Ok(());
    }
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
    soak: Option<std::sync::Arc<soak::Intervals>>,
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
    let mut dialer = Dialer::new(&args.target, &args.dial)?;
    dialer.endpoint = dialer.endpoint.tcp_nodelay(true);
    // Streams share a few connections, as agents in a handful of processes would.
    let mut clients = Vec::new();
    for _ in 0..args.streams.min(4) {
        let ch = dialer.connect(None).await?;
        clients.push(ActionSpaceClient::new(ch).max_decoding_message_size(usize::MAX));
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
        match soak::run(args, &clients, &mut control, &id).await {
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
            dial: DialArgs::default(),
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
}
