//! Single-query round-trip latency from Rust over each transport a server listens on
//! (TCP, a Unix socket), measured in one run, interleaved, so the machine's load falls
//! on every row alike: `NearestActions` with one proto-action per request and the
//! `Ping` floor, each over its own long-lived stream, as an agent would hold them.
//! `adaspace loadtest` measures TCP only (it refuses non-loopback targets, and a socket
//! has no address to check); this is the Rust row of the transport table in docs/benchmarks.md.
//!
//! ```text
//! adaspace serve --listen 127.0.0.1:50051 --listen unix:/tmp/adaspace.sock --metrics-listen off &
//! cargo run --release --example transport_latency -- \
//!     --target http://127.0.0.1:50051 --target unix:/tmp/adaspace.sock [--iters 20000] [--k 25] [--size 255]
//! ```

use std::time::{Duration, Instant};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use tokio::sync::mpsc;
use tokio_stream::{wrappers::ReceiverStream, StreamExt};
use tonic::{
    transport::{Channel, Endpoint},
    Streaming,
};

/// One request/response stream, used strictly one message at a time.
struct RoundTrip<Req, Resp> {
    tx: mpsc::Sender<Req>,
    rx: Streaming<Resp>,
}

impl<Req, Resp> RoundTrip<Req, Resp> {
    async fn once(&mut self, req: Req) -> Duration {
        let t0 = Instant::now();
        if self.tx.send(req).await.is_err() {
            panic!("the stream's request side closed");
        }
        match self.rx.next().await {
            Some(Ok(_)) => t0.elapsed(),
            other => panic!("stream answered {:?}", other.map(|r| r.map(|_| ()))),
        }
    }
}

/// The streams of one target, and its samples (µs) per row.
struct Target {
    name: String,
    nearest: RoundTrip<pb::NearestActionsRequest, pb::NearestActionsResponse>,
    ping: RoundTrip<pb::PingRequest, pb::PingResponse>,
    session: String,
    client: ActionSpaceClient<Channel>,
    samples: [Vec<f64>; 2],
}

async fn open(name: &str, size: u64) -> Target {
    let channel = Endpoint::from_shared(name.to_owned())
        .expect("target: http://HOST:PORT or unix:PATH")
        .tcp_nodelay(true)
        .connect()
        .await
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut client = ActionSpaceClient::new(channel);
    let off = pb::AdaptationPolicy {
        mode: pb::adaptation_policy::Mode::Off as i32,
        ..Default::default()
    };
    let session = client
        .create_session(pb::CreateSessionRequest {
            low: vec![0.0],
            high: vec![1.0],
            size,
            policy: Some(off),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .id;
    let (tx, rx) = mpsc::channel(1);
    let rx = client.nearest_actions(ReceiverStream::new(rx)).await.unwrap().into_inner();
    let nearest = RoundTrip { tx, rx };
    let (tx, rx) = mpsc::channel(1);
    let rx = client.ping(ReceiverStream::new(rx)).await.unwrap().into_inner();
    let ping = RoundTrip { tx, rx };
    Target { name: name.to_owned(), nearest, ping, session, client, samples: [vec![], vec![]] }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let mut targets = Vec::new();
    let (mut iters, mut warmup): (usize, usize) = (20_000, 1000);
    let (mut k, mut size): (u32, u64) = (25, 255);
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{flag} needs a value"));
        match flag.as_str() {
            "--target" => targets.push(value()),
            "--iters" => iters = value().parse().unwrap(),
            "--k" => k = value().parse().unwrap(),
            "--size" => size = value().parse().unwrap(),
            "--warmup" => warmup = value().parse().unwrap(),
            _ => panic!("unknown flag {flag} (--target URL… --iters N --k K --size P --warmup N)"),
        }
    }
    assert!(!targets.is_empty(), "give at least one --target");
    let mut open_targets = Vec::new();
    for t in &targets {
        open_targets.push(open(t, size).await);
    }
    let mut x = 0.37f32;
    let mut query = |session: &str| {
        // A different proto-action each time (a cheap LCG), never recorded.
        x = (x * 7.31 + 0.123).fract();
        pb::NearestActionsRequest {
            session_id: session.to_owned(),
            proto_actions: vec![x],
            k,
            record: Some(false),
            request_id: 0,
        }
    };
    for t in &mut open_targets {
        for _ in 0..warmup {
            t.nearest.once(query(&t.session)).await;
            t.ping.once(pb::PingRequest::default()).await;
        }
    }
    // Blocks of 100 calls per row, rows and targets in turn.
    let block: usize = 100;
    for _ in 0..iters.div_ceil(block) {
        for t in &mut open_targets {
            for _ in 0..block {
                let d = t.nearest.once(query(&t.session)).await;
                t.samples[0].push(d.as_secs_f64() * 1e6);
            }
            for _ in 0..block {
                let d = t.ping.once(pb::PingRequest::default()).await;
                t.samples[1].push(d.as_secs_f64() * 1e6);
            }
        }
    }
    let names: Vec<&str> = open_targets.iter().map(|t| t.name.as_str()).collect();
    println!(
        "size={size} K={k} B=1, {} round trips per row; {names:?}",
        iters.div_ceil(block) * block
    );
    println!("{:44} {:>9} {:>9} {:>9}", "", "p50 µs", "p90 µs", "p99 µs");
    for t in &mut open_targets {
        for (row, s) in ["NearestActions B=1", "Ping"].iter().zip(t.samples.iter_mut()) {
            s.sort_by(f64::total_cmp);
            let (p50, p90, p99) = (percentile(s, 0.5), percentile(s, 0.9), percentile(s, 0.99));
            let transport = if t.name.starts_with("unix:") { "unix" } else { "tcp" };
            println!("{:44} {p50:9.1} {p90:9.1} {p99:9.1}", format!("{row} [{transport}]"));
        }
        let _ = t
            .client
            .delete_session(pb::DeleteSessionRequest { session_id: t.session.clone() })
            .await;
    }
}
