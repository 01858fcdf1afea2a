//! Integration tests of `adaspace serve`: the built binary, spawned on loopback TCP with
//! ephemeral ports and a temporary data directory, driven through the generated client.
//! Waits are on events (a watch event, a response, process exit); the only timeouts are
//! hang guards that fail a test instead of letting it hang.

use std::{
    collections::BTreeMap,
    io::{BufRead, BufReader},
    net::SocketAddr,
    path::Path,
    process::{Child, ChildStdout, Command, ExitStatus, Stdio},
    sync::{Arc, Mutex},
    time::Duration,
};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, Rng, SeedableRng};
use tokio::sync::mpsc;
use tokio_stream::{wrappers::ReceiverStream, StreamExt};
use tonic::{transport::Channel, Code, Streaming};

const GUARD: Duration = Duration::from_secs(120);

async fn guard<T>(what: &str, f: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(GUARD, f).await.unwrap_or_else(|_| panic!("hang guard: {what}"))
}

struct Server {
    child: Child,
    addr: SocketAddr,
    stderr: Arc<Mutex<Vec<String>>>,
    _stdout: BufReader<ChildStdout>,
}

impl Server {
    fn start(data_dir: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_adaspace"))
            .args(["serve", "--listen", "127.0.0.1:0", "--metrics-listen", "127.0.0.1:0"])
            .arg("--data-dir")
            .arg(data_dir)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn adaspace");
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let lines = stderr.clone();
        let pipe = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                eprintln!("[server] {line}");
                lines.lock().unwrap().push(line);
            }
        });
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        let mut first = String::new();
        stdout.read_line(&mut first).unwrap();
        let addr = first
            .strip_prefix("adaspace listening on ")
            .unwrap_or_else(|| panic!("first stdout line was {first:?}"))
            .trim()
            .parse()
            .unwrap();
        Self { child, addr, stderr, _stdout: stdout }
    }

    async fn client(&self) -> ActionSpaceClient<Channel> {
        ActionSpaceClient::connect(format!("http://{}", self.addr)).await.unwrap()
    }

    /// The metrics address, from the server's log line.
    fn metrics_addr(&self) -> SocketAddr {
        let lines = self.stderr.lock().unwrap();
        let line = lines.iter().find(|l| l.contains("metrics listening on http://")).unwrap();
        let rest = line.split("metrics listening on http://").nth(1).unwrap();
        rest.split('/').next().unwrap().parse().unwrap()
    }

    fn send_sigterm(&self) {
        let ok = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -TERM failed");
    }

    /// SIGTERM, then the exit status.
    fn terminate(mut self) -> ExitStatus {
        self.send_sigterm();
        self.child.wait().unwrap()
    }

    /// SIGKILL: no chance to persist anything.
    fn kill_9(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One NearestActions stream, used request by request.
struct Stream {
    tx: mpsc::Sender<pb::NearestActionsRequest>,
    rx: Streaming<pb::NearestActionsResponse>,
}

impl Stream {
    async fn open(client: &mut ActionSpaceClient<Channel>) -> Self {
        let (tx, rx) = mpsc::channel(4);
        let rx = client.nearest_actions(ReceiverStream::new(rx)).await.unwrap().into_inner();
        Self { tx, rx }
    }

    async fn ask(&mut self, req: pb::NearestActionsRequest) -> pb::NearestActionsResponse {
        self.tx.send(req).await.unwrap();
        guard("stream response", self.rx.next()).await.expect("stream ended").expect("stream error")
    }
}

fn query(session: &str, proto_actions: Vec<f32>, k: u32) -> pb::NearestActionsRequest {
    pb::NearestActionsRequest {
        session_id: session.into(),
        proto_actions,
        k,
        record: None,
        request_id: 0,
    }
}

fn spec(
    low: Vec<f64>,
    high: Vec<f64>,
    size: u64,
    mode: i32,
    adapt_every: u64,
) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        low,
        high,
        size,
        policy: Some(pb::AdaptationPolicy { mode, adapt_every, warmup: 0, max_iterations: 0 }),
        ..Default::default()
    }
}

const AUTO: i32 = pb::adaptation_policy::Mode::Auto as i32;
const MANUAL: i32 = pb::adaptation_policy::Mode::Manual as i32;
const OFF: i32 = pb::adaptation_policy::Mode::Off as i32;

/// The K nearest of `q` (box coordinates) by brute force over an action set: keys and
/// unit-cube distances, ties by index.
fn brute_force(
    set: &pb::ActionSet,
    low: &[f64],
    high: &[f64],
    q: &[f32],
    k: usize,
) -> Vec<(u64, f64)> {
    let n = set.dims as usize;
    let unit = |v: f64, j: usize| ((v - low[j]) / (high[j] - low[j])).clamp(0.0, 1.0);
    let mut all: Vec<(f64, usize)> = set
        .points
        .chunks_exact(n)
        .enumerate()
        .map(|(i, p)| {
            let d2: f64 = (0..n).map(|j| (unit(q[j] as f64, j) - unit(p[j], j)).powi(2)).sum();
            (d2, i)
        })
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    all.iter().take(k).map(|&(d2, i)| (set.keys[i], d2.sqrt())).collect()
}

/// Checks every row of a response against brute force over `set`.
fn matches_brute_force(
    resp: &pb::NearestActionsResponse,
    req: &pb::NearestActionsRequest,
    set: &pb::ActionSet,
    low: &[f64],
    high: &[f64],
) -> bool {
    let n = set.dims as usize;
    let k = resp.k as usize;
    for (r, q) in req.proto_actions.chunks_exact(n).enumerate() {
        let want = brute_force(set, low, high, q, k);
        for (j, (key, d)) in want.iter().enumerate() {
            let at = r * k + j;
            if resp.keys[at] != *key || (resp.distances[at] as f64 - d).abs() > 1e-5 {
                return false;
            }
            let i = set.keys.iter().position(|x| x == key).unwrap();
            let point = &set.points[i * n..(i + 1) * n];
            let got = &resp.actions[at * n..(at + 1) * n];
            if point.iter().zip(got).any(|(p, g)| (*p as f32) != *g) {
                return false;
            }
        }
    }
    true
}

fn cluster(rng: &mut StdRng, centre: &[f32], spread: f32, rows: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * centre.len());
    for _ in 0..rows {
        for &c in centre {
            out.push(c + rng.random_range(-spread..spread));
        }
    }
    out
}

fn count_in(set: &pb::ActionSet, f: impl Fn(&[f64]) -> bool) -> usize {
    set.points.chunks_exact(set.dims as usize).filter(|p| f(p)).count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lifecycle_brute_force_auto_and_manual_adaptation() {
    let dir = tempfile::tempdir().unwrap();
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
    let v1 = c
        .get_action_set(pb::GetActionSetRequest { session_id: s.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(v1.points.len(), 42);

    // Results equal brute force over GetActionSet, without recording.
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
        assert!(matches_brute_force(&resp, &req, &v1, &low, &high), "request {i}");
    }
    let stats =
        c.get_stats(pb::GetStatsRequest { session_id: s.id.clone() }).await.unwrap().into_inner();
    assert_eq!((stats.recorded_samples, stats.buffer_fill, stats.version), (0, 0, 1));

    // Auto adaptation: 3000 recorded samples near (1.5, 8.5) trigger a swap.
    let mut watch = c
        .watch_action_set(pb::WatchActionSetRequest {
            session_id: s.id.clone(),
            include_points: true,
        })
        .await
        .unwrap()
        .into_inner();
    let near = |p: &[f64]| p[0] > 0.0 && p[1] > 5.0;
    for _ in 0..30 {
        let resp = stream.ask(query(&s.id, cluster(&mut rng, &[1.5, 8.5], 0.4, 100), 3)).await;
        assert!(resp.error.is_none());
    }
    let ev = guard("first swap", watch.next()).await.unwrap().unwrap();
    assert_eq!(ev.version, 2);
    assert!(ev.mean_error_after < ev.mean_error_before, "{ev:?}");
    let v2 = ev.action_set.unwrap();
    assert_eq!(v2.version, 2);
    assert!(count_in(&v2, near) > count_in(&v1, near), "density did not move towards the queries");
    let now = c
        .get_action_set(pb::GetActionSetRequest { session_id: s.id.clone() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(now, v2);
    let req = query(&s.id, vec![1.4, 8.0, -1.0, 1.0], 4);
    let resp = stream.ask(pb::NearestActionsRequest { record: Some(false), ..req.clone() }).await;
    assert_eq!(resp.version, 2);
    assert!(matches_brute_force(&resp, &req, &v2, &low, &high));

    // Manual adaptation towards the opposite corner.
    let manual =
        pb::AdaptationPolicy { mode: MANUAL, adapt_every: 0, warmup: 0, max_iterations: 6 };
    let updated = c
        .update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: Some(manual) })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        updated.spec.unwrap().policy.unwrap(),
        pb::AdaptationPolicy { adapt_every: 10_000, ..manual }
    );
    for _ in 0..40 {
        stream.ask(query(&s.id, cluster(&mut rng, &[-1.5, 1.5], 0.4, 100), 1)).await;
    }
    let stats =
        c.get_stats(pb::GetStatsRequest { session_id: s.id.clone() }).await.unwrap().into_inner();
    assert_eq!(stats.buffer_fill, 4000, "manual mode buffers and does not adapt");
    assert_eq!(stats.version, 2);
    let report = c
        .adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 0 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(report.samples, 4000);
    assert!(report.swapped, "{report:?}");
    assert_eq!((report.version_before, report.version_after), (2, 3));
    assert!(report.mean_error_after < report.mean_error_before);
    assert!(report.pruned > 0 && report.expanded > 0, "{report:?}");
    assert!(!report.iterations.is_empty() && report.iterations.len() <= 6);
    let v3 = c
        .get_action_set(pb::GetActionSetRequest { session_id: s.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let ev = guard("second swap", watch.next()).await.unwrap().unwrap();
    assert_eq!((ev.version, ev.action_set.as_ref()), (3, Some(&v3)));
    let far = |p: &[f64]| p[0] < 0.0 && p[1] < 5.0;
    assert!(count_in(&v3, far) > count_in(&v2, far));
    let stats =
        c.get_stats(pb::GetStatsRequest { session_id: s.id.clone() }).await.unwrap().into_inner();
    assert_eq!((stats.version, stats.swaps, stats.buffer_fill), (3, 2, 0));
    assert_eq!(stats.recorded_samples, 7000);
    let first: u64 = (0..50).map(|i| 1 + i % 9).sum();
    assert_eq!(stats.queries, first + 3000 + 2 + 4000);
    assert_eq!(stats.last_mean_error, report.mean_error_after);
    assert!(stats.last_swap_at.is_some());

    // The Prometheus endpoint counts what happened.
    let metrics = scrape(server.metrics_addr()).await;
    let value = |name: &str| -> f64 {
        let line = metrics
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name} missing"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert_eq!(value("adaspace_queries_total"), stats.queries as f64);
    assert_eq!(value("adaspace_swaps_total"), 2.0);
    assert_eq!(value("adaspace_sessions"), 1.0);
    assert!(metrics.contains("adaspace_request_seconds_bucket"));

    // An empty buffer: a report that says so, no swap.
    let report = c
        .adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 3 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        (report.samples, report.swapped, report.stop_reason.as_str()),
        (0, false, "no_samples")
    );

    // Delete: gone for lookups, the watch ends, the stream answers NOT_FOUND in band.
    c.delete_session(pb::DeleteSessionRequest { session_id: s.id.clone() }).await.unwrap();
    assert!(guard("watch end", watch.next()).await.is_none());
    let resp = stream.ask(query(&s.id, vec![0.0, 0.0], 1)).await;
    assert_eq!(resp.error.unwrap().code, Code::NotFound as i32);
    let err = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    assert!(c
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .unwrap()
        .into_inner()
        .sessions
        .is_empty());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "the file is gone");
}

async fn scrape(addr: SocketAddr) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut conn = tokio::net::TcpStream::connect(addr).await.unwrap();
    conn.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n").await.unwrap();
    let mut body = String::new();
    conn.read_to_string(&mut body).await.unwrap();
    assert!(body.starts_with("HTTP/1.1 200 OK"), "{body}");
    body
}

async fn action_set(c: &mut ActionSpaceClient<Channel>, id: &str) -> pb::ActionSet {
    c.get_action_set(pb::GetActionSetRequest { session_id: id.into() }).await.unwrap().into_inner()
}

async fn stats(c: &mut ActionSpaceClient<Channel>, id: &str) -> pb::SessionStats {
    c.get_stats(pb::GetStatsRequest { session_id: id.into() }).await.unwrap().into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_ids_versions_points_and_shutdown_persists() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = StdRng::seed_from_u64(11);
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    // A: preset samples ("custom PDF" mode), then one manual swap.
    let mut a = spec(vec![0.0], vec![1.0], 31, MANUAL, 0);
    a.preset_samples = cluster(&mut rng, &[0.2], 0.05, 2000);
    a.name = "preset".into();
    a.error_function = Some(pb::ErrorFunction { kind: 4, power: 1.5 });
    let a = c.create_session(a).await.unwrap().into_inner();
    assert_eq!(a.version, 1);
    let uniform = {
        let u =
            c.create_session(spec(vec![0.0], vec![1.0], 31, OFF, 0)).await.unwrap().into_inner();
        action_set(&mut c, &u.id).await
    };
    let preset_set = action_set(&mut c, &a.id).await;
    let low = |s: &pb::ActionSet| s.points.iter().filter(|&&p| p < 0.4).count();
    assert!(low(&preset_set) > low(&uniform), "preset samples shaped the first set");
    let mut stream = Stream::open(&mut c).await;
    stream.ask(query(&a.id, cluster(&mut rng, &[0.8], 0.05, 2000), 2)).await;
    let r =
        c.adapt(pb::AdaptRequest { session_id: a.id.clone(), max_iterations: 0 }).await.unwrap();
    assert!(r.get_ref().swapped);
    // B: auto, 2-D, untouched except for its policy and counters.
    let b = c.create_session(spec(vec![-1.0, -1.0], vec![1.0, 1.0], 50, AUTO, 5000)).await.unwrap();
    let b = b.into_inner();
    stream.ask(query(&b.id, vec![0.1, 0.1, 0.2, 0.2, 0.3, 0.3], 3)).await;

    let before_sessions = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner();
    let a_v2 = action_set(&mut c, &a.id).await;
    assert_eq!(a_v2.version, 2);

    // kill -9 right after the swap: the swapped set was durable before it was visible.
    drop(stream);
    server.kill_9();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let after = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner();
    let ids = |l: &pb::ListSessionsResponse| {
        l.sessions.iter().map(|s| (s.id.clone(), s.version, s.points)).collect::<Vec<_>>()
    };
    assert_eq!(ids(&after), ids(&before_sessions));
    assert_eq!(action_set(&mut c, &a.id).await, a_v2);
    let got_a = c.get_session(pb::GetSessionRequest { session_id: a.id.clone() }).await.unwrap();
    assert_eq!(got_a.get_ref().spec, before_sessions.sessions[0].spec);
    assert_eq!(got_a.get_ref().created_at, a.created_at);

    // Graceful shutdown persists what no swap wrote: a policy change and counters.
    let manual =
        pb::AdaptationPolicy { mode: MANUAL, adapt_every: 123, warmup: 4, max_iterations: 5 };
    c.update_session(pb::UpdateSessionRequest { session_id: b.id.clone(), policy: Some(manual) })
        .await
        .unwrap();
    let mut stream = Stream::open(&mut c).await;
    stream.ask(query(&b.id, vec![0.5; 20], 1)).await;
    let b_stats = stats(&mut c, &b.id).await;
    assert_eq!(b_stats.queries, 10, "counters since the last write are lost on kill -9");
    drop(stream);
    let status = server.terminate();
    assert!(status.success(), "exit status {status:?}");

    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let got_b = c.get_session(pb::GetSessionRequest { session_id: b.id.clone() }).await.unwrap();
    assert_eq!(got_b.get_ref().spec.as_ref().unwrap().policy, Some(manual));
    let restored = stats(&mut c, &b.id).await;
    assert_eq!(
        (restored.queries, restored.recorded_samples),
        (b_stats.queries, b_stats.recorded_samples)
    );
    assert_eq!(action_set(&mut c, &a.id).await, a_v2);
    // The name is still taken after the restart.
    let mut dup = spec(vec![0.0], vec![1.0], 3, AUTO, 0);
    dup.name = "preset".into();
    assert_eq!(c.create_session(dup).await.unwrap_err().code(), Code::AlreadyExists);

    // A corrupt file is moved aside; the others still load.
    drop(c);
    assert!(server.terminate().success());
    std::fs::write(dir.path().join(format!("{}.session", uuid::Uuid::new_v4())), b"not a session")
        .unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    assert_eq!(
        c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions.len(),
        3
    );
    let moved = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().contains(".corrupt-"))
        .count();
    assert_eq!(moved, 1);
    assert!(server.stderr.lock().unwrap().iter().any(|l| l.contains("moved aside")));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_get_exact_statuses_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let limits = [
        "--max-sessions",
        "4",
        "--max-batch",
        "64",
        "--max-k",
        "32",
        "--max-size",
        "1000",
        "--max-message-bytes",
        "16384",
        "--max-preset-samples",
        "500",
    ];
    let server = Server::start(dir.path(), &limits);
    let mut c = server.client().await;
    let base = || spec(vec![0.0, 0.0], vec![1.0, 1.0], 21, MANUAL, 0);
    let s = c
        .create_session(pb::CreateSessionRequest { name: "taken".into(), ..base() })
        .await
        .unwrap()
        .into_inner();
    let t = c
        .create_session(spec(vec![0.0, 0.0], vec![1.0, 1.0], 25, OFF, 0))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((t.points, t.spec.as_ref().unwrap().size), (21, 25));

    type Edit = fn(&mut pb::CreateSessionRequest);
    let creates: &[(&str, Edit, Code, &str)] = &[
        (
            "no dims",
            |r| (r.low, r.high) = (vec![], vec![]),
            Code::InvalidArgument,
            "dims must be in 1..=16, got 0",
        ),
        (
            "17 dims",
            |r| (r.low, r.high) = (vec![0.0; 17], vec![1.0; 17]),
            Code::InvalidArgument,
            "dims must be in 1..=16, got 17",
        ),
        (
            "ragged box",
            |r| r.high = vec![1.0],
            Code::InvalidArgument,
            "low has 2 entries but high has 1",
        ),
        (
            "NaN low",
            |r| r.low[1] = f64::NAN,
            Code::InvalidArgument,
            "low[1] must be finite, got NaN",
        ),
        (
            "inf high",
            |r| r.high[0] = f64::INFINITY,
            Code::InvalidArgument,
            "high[0] must be finite, got inf",
        ),
        (
            "low >= high",
            |r| r.low[0] = 1.0,
            Code::InvalidArgument,
            "low[0] = 1 must be below high[0] = 1",
        ),
        ("size 0", |r| r.size = 0, Code::InvalidArgument, "size must be in 1..=1000, got 0"),
        (
            "size over limit",
            |r| r.size = 1001,
            Code::InvalidArgument,
            "size must be in 1..=1000, got 1001",
        ),
        (
            "depth over limit",
            |r| r.max_depth = 30,
            Code::InvalidArgument,
            "max_depth must be in 1..=24, got 30",
        ),
        (
            "power 0",
            |r| r.error_function = Some(pb::ErrorFunction { kind: 4, power: 0.0 }),
            Code::InvalidArgument,
            "error function power must be finite and > 0, got 0",
        ),
        (
            "unknown error fn",
            |r| r.error_function = Some(pb::ErrorFunction { kind: 9, power: 0.0 }),
            Code::InvalidArgument,
            "error_function.kind: unknown enum value 9",
        ),
        (
            "unknown mode",
            |r| r.policy.as_mut().unwrap().mode = 7,
            Code::InvalidArgument,
            "policy.mode: unknown enum value 7",
        ),
        (
            "iterations over limit",
            |r| r.policy.as_mut().unwrap().max_iterations = 1001,
            Code::InvalidArgument,
            "policy.max_iterations must be in 0..=1000, got 1001",
        ),
        (
            "bad name",
            |r| r.name = "has space".into(),
            Code::InvalidArgument,
            "name must be 1..=128 characters of [A-Za-z0-9._-]",
        ),
        (
            "long name",
            |r| r.name = "n".repeat(129),
            Code::InvalidArgument,
            "name must be 1..=128 characters of [A-Za-z0-9._-]",
        ),
        (
            "NaN preset",
            |r| r.preset_samples = vec![0.5, f32::NAN],
            Code::InvalidArgument,
            "preset_samples[1] must be finite, got NaN",
        ),
        (
            "ragged preset",
            |r| r.preset_samples = vec![0.5; 3],
            Code::InvalidArgument,
            "preset_samples has 3 values, which is not a multiple of dims = 2",
        ),
        (
            "preset over limit",
            |r| r.preset_samples = vec![0.5; 1002],
            Code::InvalidArgument,
            "preset_samples (proto-actions) must be in 0..=500, got 501",
        ),
        (
            "message over limit",
            |r| r.preset_samples = vec![0.5; 20_000],
            Code::OutOfRange,
            "decoded message length too large",
        ),
        (
            "name taken",
            |r| r.name = "taken".into(),
            Code::AlreadyExists,
            "name \"taken\" is already used by session",
        ),
    ];
    for (what, edit, code, msg) in creates {
        let mut req = base();
        edit(&mut req);
        let err = c.create_session(req).await.unwrap_err();
        assert_eq!((err.code(), what), (*code, what), "{err:?}");
        assert!(err.message().contains(msg), "{what}: {:?}", err.message());
    }

    let unknown = uuid::Uuid::new_v4().to_string();
    let bad_policy = Some(pb::AdaptationPolicy { mode: 5, ..Default::default() });
    // A deadline too short to adapt in: DEADLINE_EXCEEDED at once, from the server itself
    // (tonic's own timer would answer CANCELLED at 30 ms).
    let mut short =
        tonic::Request::new(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 0 });
    short.set_timeout(Duration::from_millis(30));
    let unary: Vec<(&str, Result<(), tonic::Status>, Code, String)> = vec![
        (
            "adapt deadline",
            c.adapt(short).await.map(drop),
            Code::DeadlineExceeded,
            "the call deadline leaves under 50 ms to adapt session".into(),
        ),
        (
            "get empty id",
            c.get_session(pb::GetSessionRequest { session_id: "".into() }).await.map(drop),
            Code::InvalidArgument,
            "session_id \"\" is not a session id (a UUID)".into(),
        ),
        (
            "get bad id",
            c.get_session(pb::GetSessionRequest { session_id: "nope".into() }).await.map(drop),
            Code::InvalidArgument,
            "session_id \"nope\" is not a session id".into(),
        ),
        (
            "get unknown",
            c.get_session(pb::GetSessionRequest { session_id: unknown.clone() }).await.map(drop),
            Code::NotFound,
            format!("session {unknown} not found"),
        ),
        (
            "delete unknown",
            c.delete_session(pb::DeleteSessionRequest { session_id: unknown.clone() })
                .await
                .map(drop),
            Code::NotFound,
            format!("session {unknown} not found"),
        ),
        (
            "update unknown",
            c.update_session(pb::UpdateSessionRequest {
                session_id: unknown.clone(),
                policy: None,
            })
            .await
            .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "update bad policy",
            c.update_session(pb::UpdateSessionRequest {
                session_id: s.id.clone(),
                policy: bad_policy,
            })
            .await
            .map(drop),
            Code::InvalidArgument,
            "policy.mode: unknown enum value 5".into(),
        ),
        (
            "adapt iterations",
            c.adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 1001 })
                .await
                .map(drop),
            Code::InvalidArgument,
            "max_iterations must be in 0..=1000, got 1001".into(),
        ),
        (
            "adapt off",
            c.adapt(pb::AdaptRequest { session_id: t.id.clone(), max_iterations: 0 })
                .await
                .map(drop),
            Code::FailedPrecondition,
            "policy mode is off".into(),
        ),
        (
            "adapt unknown",
            c.adapt(pb::AdaptRequest { session_id: unknown.clone(), max_iterations: 0 })
                .await
                .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "action set unknown",
            c.get_action_set(pb::GetActionSetRequest { session_id: unknown.clone() })
                .await
                .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "stats unknown",
            c.get_stats(pb::GetStatsRequest { session_id: unknown.clone() }).await.map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "watch unknown",
            c.watch_action_set(pb::WatchActionSetRequest {
                session_id: unknown.clone(),
                include_points: false,
            })
            .await
            .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
    ];
    for (what, got, code, msg) in unary {
        let err = got.unwrap_err();
        assert_eq!((err.code(), what), (code, what), "{err:?}");
        assert!(err.message().contains(&msg), "{what}: {:?}", err.message());
    }

    // In-band errors: each bad request gets its status, and the stream stays open.
    let mut stream = Stream::open(&mut c).await;
    let good = query(&s.id, vec![0.3, 0.3], 2);
    let cases: Vec<(&str, pb::NearestActionsRequest, Code, String)> = vec![
        (
            "NaN",
            query(&s.id, vec![0.1, f32::NAN], 1),
            Code::InvalidArgument,
            "proto_actions[1] must be finite, got NaN".into(),
        ),
        (
            "-inf",
            query(&s.id, vec![f32::NEG_INFINITY, 0.1], 1),
            Code::InvalidArgument,
            "proto_actions[0] must be finite, got -inf".into(),
        ),
        (
            "ragged",
            query(&s.id, vec![0.1; 3], 1),
            Code::InvalidArgument,
            "proto_actions has 3 values, which is not a multiple of dims = 2".into(),
        ),
        (
            "empty",
            query(&s.id, vec![], 1),
            Code::InvalidArgument,
            "proto_actions is empty: send at least one proto-action of 2 values".into(),
        ),
        (
            "k 0",
            query(&s.id, vec![0.1, 0.1], 0),
            Code::InvalidArgument,
            "k must be >= 1, got 0".into(),
        ),
        (
            "k over limit",
            query(&s.id, vec![0.1, 0.1], 33),
            Code::InvalidArgument,
            "k must be in 1..=32, got 33".into(),
        ),
        (
            "k over size",
            query(&s.id, vec![0.1, 0.1], 22),
            Code::InvalidArgument,
            "k = 22 is above the session size 21".into(),
        ),
        (
            "batch over limit",
            query(&s.id, vec![0.1; 130], 1),
            Code::InvalidArgument,
            "batch size (proto_actions / dims) must be in 1..=64, got 65".into(),
        ),
        (
            "response over message limit",
            query(&s.id, vec![0.1; 128], 21),
            Code::InvalidArgument,
            "the response would take up to 26944 bytes, above the message limit of 16384 bytes (--max-message-bytes): send fewer proto-actions or a smaller k".into(),
        ),
        (
            "unknown session",
            query(&unknown, vec![0.1, 0.1], 1),
            Code::NotFound,
            format!("session {unknown} not found"),
        ),
        (
            "bad id",
            query("x", vec![0.1, 0.1], 1),
            Code::InvalidArgument,
            "session_id \"x\" is not a session id (a UUID)".into(),
        ),
    ];
    for (i, (what, mut req, code, msg)) in cases.into_iter().enumerate() {
        req.request_id = 100 + i as u64;
        let resp = stream.ask(req).await;
        let err = resp.error.clone().unwrap_or_else(|| panic!("{what}: no error"));
        assert_eq!((err.code, what), (code as i32, what), "{err:?}");
        assert_eq!(err.message, msg, "{what}");
        assert_eq!(resp.request_id, 100 + i as u64);
        assert!(resp.actions.is_empty() && resp.keys.is_empty() && resp.distances.is_empty());
        let ok = stream.ask(good.clone()).await;
        assert!(ok.error.is_none() && ok.keys.len() == 2, "{what}: the stream did not recover");
    }
    // K above the points the set has now (but within its size): all points, flagged.
    let resp = stream.ask(query(&t.id, vec![0.5, 0.5], 25)).await;
    assert_eq!((resp.k, resp.k_truncated, resp.keys.len(), resp.error), (21, true, 21, None));

    // Nothing changed: the same sessions, versions, and counters of good requests only.
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill, st.version), (11, 11, 11, 1));
    let list = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner();
    assert_eq!(
        list.sessions.iter().map(|x| x.id.clone()).collect::<Vec<_>>(),
        [s.id.clone(), t.id.clone()]
    );

    // The sessions limit is a server capacity: RESOURCE_EXHAUSTED.
    c.create_session(base()).await.unwrap();
    c.create_session(base()).await.unwrap();
    let err = c.create_session(base()).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted);
    assert_eq!(err.message(), "sessions limit reached: at most 4 live sessions");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_streams_each_answer_from_exactly_one_version_while_swapping() {
    const STREAMS: usize = 32;
    const TARGET_VERSION: u64 = 4;
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let (low, high) = (vec![0.0, 0.0], vec![1.0, 1.0]);
    let mut req = spec(low.clone(), high.clone(), 85, AUTO, 1000);
    req.policy.as_mut().unwrap().max_iterations = 3;
    let s = c.create_session(req).await.unwrap().into_inner();

    // Every version's set: the first from GetActionSet, the rest from the watch.
    let sets = Arc::new(Mutex::new(BTreeMap::new()));
    let mut watch = c
        .watch_action_set(pb::WatchActionSetRequest {
            session_id: s.id.clone(),
            include_points: true,
        })
        .await
        .unwrap()
        .into_inner();
    let first = action_set(&mut c, &s.id).await;
    sets.lock().unwrap().insert(1, first);
    let (seen_tx, mut seen_rx) = tokio::sync::watch::channel(1u64);
    let watcher = {
        let sets = sets.clone();
        tokio::spawn(async move {
            while let Some(ev) = watch.next().await {
                let ev = ev.unwrap();
                sets.lock().unwrap().insert(ev.version, ev.action_set.unwrap());
                seen_tx.send_replace(ev.version);
            }
        })
    };

    let mut tasks = Vec::new();
    for t in 0..STREAMS {
        // Two connections, sixteen streams on each.
        let mut client = if t % 2 == 0 { c.clone() } else { server.client().await };
        let id = s.id.clone();
        tasks.push(tokio::spawn(async move {
            let mut rng = StdRng::seed_from_u64(t as u64);
            let mut stream = Stream::open(&mut client).await;
            let mut log = Vec::new();
            for i in 0..5000u64 {
                // The queries drift, so each adaptation finds a new shape to swap in.
                let phase = (i as f32 * 0.01 + t as f32 * 0.2).sin() * 0.4 + 0.5;
                let mut req = query(&id, cluster(&mut rng, &[phase, 1.0 - phase], 0.05, 4), 5);
                req.request_id = i;
                let resp = stream.ask(req.clone()).await;
                assert_eq!((resp.request_id, &resp.error), (i, &None));
                let version = resp.version;
                log.push((req, resp));
                if version >= TARGET_VERSION {
                    break;
                }
            }
            log
        }));
    }
    let mut logs = Vec::new();
    for t in tasks {
        logs.push(guard("stream task", t).await.unwrap());
    }
    let newest = logs.iter().flatten().map(|(_, r)| r.version).max().unwrap();
    assert!(newest >= TARGET_VERSION, "only reached version {newest}");
    guard("watch catches up", seen_rx.wait_for(|v| *v >= newest)).await.unwrap();

    let sets = sets.lock().unwrap();
    let mut by_version = BTreeMap::<u64, usize>::new();
    for log in &logs {
        let mut last = 0;
        for (req, resp) in log {
            assert!(resp.version >= last, "a stream went back in versions");
            last = resp.version;
            let set = sets.get(&resp.version).unwrap_or_else(|| panic!("no set {}", resp.version));
            assert!(
                matches_brute_force(resp, req, set, &low, &high),
                "response {} is not wholly from version {}",
                resp.request_id,
                resp.version
            );
            *by_version.entry(resp.version).or_default() += 1;
        }
    }
    assert!(by_version.len() >= 3, "responses spanned only versions {by_version:?}");
    drop(sets);
    watcher.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_verified_clients() {
    use tonic::transport::{Certificate, ClientTlsConfig};
    let dir = tempfile::tempdir().unwrap();
    let certs = tempfile::tempdir().unwrap();
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".into()]).unwrap();
    let (cert_pem, key_pem) = (ck.cert.pem(), ck.signing_key.serialize_pem());
    let (cert, key) = (certs.path().join("cert.pem"), certs.path().join("key.pem"));
    std::fs::write(&cert, &cert_pem).unwrap();
    std::fs::write(&key, &key_pem).unwrap();
    let server = Server::start(
        dir.path(),
        &["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap()],
    );
    let tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(&cert_pem))
        .domain_name("localhost");
    let channel = Channel::from_shared(format!("https://localhost:{}", server.addr.port()))
        .unwrap()
        .tls_config(tls)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut c = ActionSpaceClient::new(channel);
    let s = c.create_session(spec(vec![0.0], vec![1.0], 7, AUTO, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    let resp = stream.ask(query(&s.id, vec![0.1], 1)).await;
    assert_eq!((resp.keys.len(), resp.actions[0]), (1, 0.125));

    // Plaintext to a TLS listener gets nowhere.
    let plain = ActionSpaceClient::connect(format!("http://{}", server.addr)).await;
    if let Ok(mut plain) = plain {
        assert!(plain.list_sessions(pb::ListSessionsRequest {}).await.is_err());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bearer_auth_guards_the_api_but_not_health() {
    use tonic_health::pb::{health_check_response::ServingStatus, health_client::HealthClient};
    use tonic_reflection::pb::v1::{
        server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        ServerReflectionRequest,
    };
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "  s3cret-token\n").unwrap();
    let data = dir.path().join("data");
    let server = Server::start(&data, &["--auth-token-file", token_file.to_str().unwrap()]);
    let channel =
        Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();

    let with = |token: &'static str| {
        move |mut req: tonic::Request<()>| {
            req.metadata_mut().insert("authorization", token.parse().unwrap());
            Ok(req)
        }
    };
    let mut anonymous = ActionSpaceClient::new(channel.clone());
    let err = anonymous.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);
    let mut wrong = ActionSpaceClient::with_interceptor(channel.clone(), with("Bearer s3cret"));
    assert_eq!(
        wrong.list_sessions(pb::ListSessionsRequest {}).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    let mut good =
        ActionSpaceClient::with_interceptor(channel.clone(), with("Bearer s3cret-token"));
    let s = good.create_session(spec(vec![0.0], vec![1.0], 7, AUTO, 0)).await.unwrap().into_inner();
    assert_eq!(
        good.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions.len(),
        1
    );
    // A stream without the token is refused before any message.
    let (_tx, rx) = mpsc::channel::<pb::NearestActionsRequest>(1);
    let err = anonymous.nearest_actions(ReceiverStream::new(rx)).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);
    assert!(good.get_session(pb::GetSessionRequest { session_id: s.id }).await.is_ok());

    // Health is open, for both the server and the service.
    let mut health = HealthClient::new(channel.clone());
    for service in ["", "adaspace.v1.ActionSpace"] {
        let r = health
            .check(tonic_health::pb::HealthCheckRequest { service: service.into() })
            .await
            .unwrap();
        assert_eq!(r.into_inner().status, ServingStatus::Serving as i32, "{service:?}");
    }

    // Reflection is behind the token too, and lists the services.
    let list = || {
        tokio_stream::iter([ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        }])
    };
    let mut anon_reflection = ServerReflectionClient::new(channel.clone());
    assert_eq!(
        anon_reflection.server_reflection_info(list()).await.unwrap_err().code(),
        Code::Unauthenticated
    );
    let mut reflection =
        ServerReflectionClient::with_interceptor(channel, with("Bearer s3cret-token"));
    let mut replies = reflection.server_reflection_info(list()).await.unwrap().into_inner();
    let reply = replies.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(services)) = reply.message_response else {
        panic!("{reply:?}")
    };
    let names: Vec<_> = services.service.into_iter().map(|s| s.name).collect();
    assert!(names.contains(&"adaspace.v1.ActionSpace".to_owned()), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health".to_owned()), "{names:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_turns_health_not_serving_ends_streams_persists_and_exits_zero() {
    use tonic_health::pb::{
        health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest,
    };
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c.create_session(spec(vec![0.0], vec![1.0], 15, MANUAL, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    stream.ask(query(&s.id, vec![0.2, 0.4, 0.6], 2)).await;
    let mut health = HealthClient::new(
        Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap(),
    );
    let mut watch =
        health.watch(HealthCheckRequest { service: String::new() }).await.unwrap().into_inner();
    let first = guard("health", watch.next()).await.unwrap().unwrap();
    assert_eq!(first.status, ServingStatus::Serving as i32);

    server.send_sigterm();
    let next = guard("health update", watch.next()).await.unwrap().unwrap();
    assert_eq!(next.status, ServingStatus::NotServing as i32);
    // The open NearestActions stream ends with UNAVAILABLE, so agents reconnect.
    let end = guard("stream end", stream.rx.next()).await.unwrap().unwrap_err();
    assert_eq!(end.code(), Code::Unavailable);
    drop((watch, health, stream, c));
    let mut server = server;
    let status = tokio::task::spawn_blocking(move || server.child.wait().unwrap()).await.unwrap();
    assert!(status.success(), "{status:?}");

    // The counters written at shutdown are back after a restart.
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.queries, st.recorded_samples), (3, 3));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loadtest_reports_every_phase_and_cleans_up() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let target = format!("http://{}", server.addr);
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_adaspace"))
            .args(["loadtest", "--target", &target, "--streams", "3", "--batch", "4", "--k", "5"])
            .args(["--dims", "2", "--size", "85", "--duration", "30", "--max-requests", "600"])
            .args(["--adapt-every", "300", "--json"])
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let phases = report["phases"].as_array().unwrap();
    let names: Vec<_> = phases.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["ping", "nearest", "nearest_adapting"]);
    for p in phases {
        // The request budget, not the 30 s, ends each phase.
        assert_eq!(p["requests"], 600, "{p}");
        assert!(p["p50_us"].as_f64().unwrap() <= p["p99_us"].as_f64().unwrap());
    }
    assert_eq!(phases[1]["proto_actions"], 2400);
    assert_eq!(phases[1]["adaptations"], 0, "manual mode while measuring the baseline");
    // How many adaptations finish inside the phase is up to the scheduler; that they
    // happen at all is the lifecycle test's business.
    assert!(phases[2]["adaptations"].is_u64() && phases[2]["swaps"].is_u64());
    let mut c = server.client().await;
    assert!(c
        .list_sessions(pb::ListSessionsRequest {})
        .await
        .unwrap()
        .into_inner()
        .sessions
        .is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn warmup_samples_are_counted_not_buffered_and_off_buffers_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut req = spec(vec![0.0], vec![1.0], 15, MANUAL, 0);
    req.policy.as_mut().unwrap().warmup = 5;
    let warm = c.create_session(req).await.unwrap().into_inner();
    let off = c.create_session(spec(vec![0.0], vec![1.0], 15, OFF, 0)).await.unwrap().into_inner();
    let mut stream = Stream::open(&mut c).await;
    for id in [&warm.id, &off.id] {
        stream.ask(query(id, vec![0.1, 0.2, 0.3], 1)).await;
        stream.ask(query(id, vec![0.4, 0.5, 0.6, 0.7, 0.8], 1)).await;
    }
    let st = stats(&mut c, &warm.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill), (8, 8, 3));
    let report = c.adapt(pb::AdaptRequest { session_id: warm.id.clone(), max_iterations: 0 }).await;
    assert_eq!(report.unwrap().into_inner().samples, 3, "only the rows after the warm-up");
    let st = stats(&mut c, &off.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill), (8, 0, 0));
}
