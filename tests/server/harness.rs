//! The harness every server test shares: the built `adaspace` binary started on loopback
//! TCP with ephemeral ports and its own data directory, clients for it, request builders,
//! and the brute-force check of NearestActions answers (the core's oracle,
//! `adaspace_core::testing::brute_force_nearest`, over the unit-cube images of the points).
//!
//! Waits are on events (a log line, a watch event, a response, process exit); the only
//! timeouts are hang guards that fail a test instead of letting it hang.

use std::{
    io::{BufRead, BufReader},
    net::SocketAddr,
    path::Path,
    process::{Child, ChildStdout, Command, ExitStatus, Stdio},
    sync::{Arc, Condvar, Mutex},
    time::{Duration, Instant},
};

use adaspace_core::{testing::brute_force_nearest, Bounds, Limits};
use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, Rng};
use tokio::sync::mpsc;
use tokio_stream::{wrappers::ReceiverStream, StreamExt};
use tonic::{transport::Channel, Status, Streaming};

pub const GUARD: Duration = Duration::from_secs(120);

pub const AUTO: i32 = pb::adaptation_policy::Mode::Auto as i32;
pub const MANUAL: i32 = pb::adaptation_policy::Mode::Manual as i32;
pub const OFF: i32 = pb::adaptation_policy::Mode::Off as i32;

/// Awaits `f`, failing the test with `what` if it takes longer than [`GUARD`].
pub async fn guard<T>(what: &str, f: impl std::future::Future<Output = T>) -> T {
    tokio::time::timeout(GUARD, f).await.unwrap_or_else(|_| panic!("hang guard: {what}"))
}

/// A fresh temporary directory (a data directory, or a place for certificates and tokens).
pub fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

/// The server's stderr lines so far, and a signal for each new one.
#[derive(Default)]
struct Log {
    lines: Mutex<Vec<String>>,
    grew: Condvar,
}

/// One `adaspace serve` process; killed when dropped.
pub struct Server {
    child: Child,
    pub addr: SocketAddr,
    log: Arc<Log>,
    _stdout: BufReader<ChildStdout>,
}

impl Server {
    /// Starts `adaspace serve` on `127.0.0.1:0` (gRPC and metrics) over `data_dir`, with
    /// `extra` flags, and returns once it has printed its listening address.
    pub fn start(data_dir: &Path, extra: &[&str]) -> Self {
        Self::start_at("127.0.0.1:0", data_dir, extra)
    }

    /// [`Server::start`] on `listen`: a restarted replica comes back on its address, as
    /// a pod does behind its stable DNS name.
    pub fn start_at(listen: &str, data_dir: &Path, extra: &[&str]) -> Self {
        Self::spawn(Command::new(env!("CARGO_BIN_EXE_adaspace")), listen, data_dir, extra)
    }

    /// [`Server::start`] with at most `fd_limit` open file descriptors (soft and hard:
    /// the shell's `ulimit -n`, so the server cannot raise it), as a service manager's
    /// or a container's limit would have it.
    pub fn start_with_fd_limit(data_dir: &Path, fd_limit: u32, extra: &[&str]) -> Self {
        let mut sh = Command::new("sh");
        sh.arg("-c")
            .arg(format!("ulimit -n {fd_limit} && exec \"$0\" \"$@\""))
            .arg(env!("CARGO_BIN_EXE_adaspace"));
        Self::spawn(sh, "127.0.0.1:0", data_dir, extra)
    }

    fn spawn(mut command: Command, listen: &str, data_dir: &Path, extra: &[&str]) -> Self {
        let mut child = command
            .args(["serve", "--listen", listen, "--metrics-listen", "127.0.0.1:0"])
            .arg("--data-dir")
            .arg(data_dir)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn adaspace");
        let log = Arc::new(Log::default());
        let sink = log.clone();
        let pipe = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                eprintln!("[server] {line}");
                sink.lines.lock().unwrap().push(line);
                sink.grew.notify_all();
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
        Self { child, addr, log, _stdout: stdout }
    }

    /// The server process's pid.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub async fn client(&self) -> ActionSpaceClient<Channel> {
        ActionSpaceClient::connect(format!("http://{}", self.addr)).await.unwrap()
    }

    /// A plaintext channel to the gRPC listener.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(format!("http://{}", self.addr)).unwrap().connect().await.unwrap()
    }

    /// The first stderr line containing `text`, waiting for it (blocking) if it has not
    /// been read yet.
    pub fn wait_for_log(&self, text: &str) -> String {
        let deadline = Instant::now() + GUARD;
        let mut lines = self.log.lines.lock().unwrap();
        loop {
            if let Some(line) = lines.iter().find(|l| l.contains(text)) {
                return line.clone();
            }
            let left = deadline.checked_duration_since(Instant::now());
            let left = left.unwrap_or_else(|| panic!("hang guard: log line {text:?}"));
            lines = self.log.grew.wait_timeout(lines, left).unwrap().0;
        }
    }

    /// The metrics address, from the server's log line.
    pub fn metrics_addr(&self) -> SocketAddr {
        let line = self.wait_for_log("metrics listening on http://");
        let rest = line.split("metrics listening on http://").nth(1).unwrap();
        rest.split('/').next().unwrap().parse().unwrap()
    }

    pub fn send_sigterm(&self) {
        // A syscall, not the `kill` program: a minimal Debian has none without procps.
        let pid = rustix::process::Pid::from_raw(self.child.id() as i32).expect("a live pid");
        rustix::process::kill_process(pid, rustix::process::Signal::TERM).expect("SIGTERM");
    }

    /// SIGTERM, then the exit status.
    pub fn terminate(mut self) -> ExitStatus {
        self.send_sigterm();
        self.child.wait().unwrap()
    }

    /// Waits (blocking) for the process to exit on its own.
    pub fn wait(mut self) -> ExitStatus {
        self.child.wait().unwrap()
    }

    /// SIGKILL: no chance to persist anything.
    pub fn kill_9(mut self) {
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

/// Two replicas on loopback, each over its own data directory: the source and the
/// destination of a move. The servers are declared first so they are killed before
/// their directories go; a test restarting a node starts it again over `dirs[i]`.
pub struct TwoNodes {
    pub one: Server,
    pub two: Server,
    pub dirs: [tempfile::TempDir; 2],
}

/// Two replicas with node ids 1 and 2 and no other flags.
pub fn two_nodes() -> TwoNodes {
    two_nodes_with(["1", "2"], [&[]; 2])
}

/// Two replicas with node ids `ids`, each started with its own `extra` flags.
pub fn two_nodes_with(ids: [&str; 2], extra: [&[&str]; 2]) -> TwoNodes {
    let dirs = [temp_dir(), temp_dir()];
    let start = |i: usize| {
        let mut flags = vec!["--node-id", ids[i]];
        flags.extend_from_slice(extra[i]);
        Server::start(dirs[i].path(), &flags)
    };
    let (one, two) = (start(0), start(1));
    TwoNodes { one, two, dirs }
}

/// A manual one-dimensional session of `size` points created on `c`, and its export
/// without samples, sealed for `seal_seconds` (0: not sealed).
pub async fn created_and_exported(
    c: &mut ActionSpaceClient<Channel>,
    size: u64,
    seal_seconds: u32,
) -> (String, pb::SessionExport) {
    let created = c.create_session(spec(vec![0.0], vec![1.0], size, MANUAL, 0)).await.unwrap();
    let id = created.into_inner().id;
    let req =
        pb::ExportSessionRequest { session_id: id.clone(), include_samples: false, seal_seconds };
    (id, c.export_session(req).await.unwrap().into_inner())
}

/// The `*.session` files in a data directory.
pub fn session_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "session"))
        .count()
}

/// Every file name in a data directory, sorted.
pub fn file_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// One NearestActions stream, used request by request.
pub struct Stream {
    tx: mpsc::Sender<pb::NearestActionsRequest>,
    rx: Streaming<pb::NearestActionsResponse>,
}

impl Stream {
    pub async fn open(client: &mut ActionSpaceClient<Channel>) -> Self {
        let (tx, rx) = mpsc::channel(4);
        let rx = client.nearest_actions(ReceiverStream::new(rx)).await.unwrap().into_inner();
        Self { tx, rx }
    }

    /// Sends `req` and returns its response (which must come, and be a message).
    pub async fn ask(&mut self, req: pb::NearestActionsRequest) -> pb::NearestActionsResponse {
        self.tx.send(req).await.unwrap();
        guard("stream response", self.rx.next()).await.expect("stream ended").expect("stream error")
    }

    /// Half-closes the request side and reads the response stream to its end, so the
    /// server ends the call with OK (dropping a `Stream` may instead reset it, which the
    /// server counts as CANCELLED).
    pub async fn finish(mut self) {
        let Self { tx, .. } = &mut self;
        drop(std::mem::replace(tx, mpsc::channel(1).0));
        while let Some(item) = self.next().await {
            item.expect("stream error while finishing");
        }
    }

    /// The next item of the response stream, whatever it is (`None`: it ended cleanly).
    pub async fn next(&mut self) -> Option<Result<pb::NearestActionsResponse, Status>> {
        guard("stream item", self.rx.next()).await
    }
}

pub fn query(session: &str, proto_actions: Vec<f32>, k: u32) -> pb::NearestActionsRequest {
    pb::NearestActionsRequest {
        session_id: session.into(),
        proto_actions,
        k,
        record: None,
        request_id: 0,
    }
}

pub fn spec(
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
        policy: Some(pb::AdaptationPolicy { mode, adapt_every, ..Default::default() }),
        ..Default::default()
    }
}

pub async fn action_set(c: &mut ActionSpaceClient<Channel>, id: &str) -> pb::ActionSet {
    c.get_action_set(pb::GetActionSetRequest { session_id: id.into() }).await.unwrap().into_inner()
}

pub async fn stats(c: &mut ActionSpaceClient<Channel>, id: &str) -> pb::SessionStats {
    c.get_stats(pb::GetStatsRequest { session_id: id.into() }).await.unwrap().into_inner()
}

pub async fn list(c: &mut ActionSpaceClient<Channel>) -> Vec<pb::Session> {
    c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner().sessions
}

/// `rows` proto-actions uniformly within `spread` of `centre` on every axis.
pub fn cluster(rng: &mut StdRng, centre: &[f32], spread: f32, rows: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * centre.len());
    for _ in 0..rows {
        for &c in centre {
            out.push(c + rng.random_range(-spread..spread));
        }
    }
    out
}

/// Points of `set` for which `f` holds.
pub fn count_in(set: &pb::ActionSet, f: impl Fn(&[f64]) -> bool) -> usize {
    set.points.chunks_exact(set.dims as usize).filter(|p| f(p)).count()
}

/// The box `[low, high]` a session was created with.
pub fn bounds(low: &[f64], high: &[f64]) -> Bounds {
    Bounds::new(low.to_vec(), high.to_vec(), &Limits::default()).unwrap()
}

/// Checks every row of `resp` (the answer to `req`) against brute force over `set` (the
/// session's box is `bounds`): `k` is `min(req.k, points)`; per row, the keys are the
/// brute-force keys in order (ties by position in the set), each distance is the
/// unit-cube distance within 1e-5, and each action is the set's point, exactly.
/// The first difference is the error.
pub fn check_brute_force(
    resp: &pb::NearestActionsResponse,
    req: &pb::NearestActionsRequest,
    set: &pb::ActionSet,
    bounds: &Bounds,
) -> Result<(), String> {
    let n = set.dims as usize;
    assert_eq!(n, bounds.dims(), "the set and the box disagree on dims");
    let points = set.keys.len();
    let k = resp.k as usize;
    if k != (req.k as usize).min(points) {
        return Err(format!("k = {k} for a request of k = {} over {points} points", req.k));
    }
    let rows = req.proto_actions.len() / n;
    let lens = (resp.keys.len(), resp.distances.len(), resp.actions.len());
    if lens != (rows * k, rows * k, rows * k * n) {
        return Err(format!(
            "{rows} rows of k = {k} answered with (keys, distances, actions) {lens:?}"
        ));
    }
    let mut unit = vec![0.0; set.points.len()];
    for (p, u) in set.points.chunks_exact(n).zip(unit.chunks_exact_mut(n)) {
        bounds.to_unit(p, u);
    }
    let mut q_unit = vec![0.0; n];
    for (r, q) in req.proto_actions.chunks_exact(n).enumerate() {
        bounds.to_unit(q, &mut q_unit);
        let want = brute_force_nearest(&unit, n, &q_unit, k);
        for (j, nb) in want.iter().enumerate() {
            let (at, i) = (r * k + j, nb.index as usize);
            let (key, d) = (set.keys[i], nb.dist2.sqrt());
            if resp.keys[at] != key {
                return Err(format!(
                    "row {r}, neighbour {j}: key {:#x}, want {key:#x}",
                    resp.keys[at]
                ));
            }
            if (resp.distances[at] as f64 - d).abs() > 1e-5 {
                return Err(format!(
                    "row {r}, neighbour {j}: distance {}, want {d}",
                    resp.distances[at]
                ));
            }
            let point = &set.points[i * n..(i + 1) * n];
            let got = &resp.actions[at * n..(at + 1) * n];
            if point.iter().zip(got).any(|(p, g)| (*p as f32) != *g) {
                return Err(format!("row {r}, neighbour {j}: action {got:?}, want {point:?}"));
            }
        }
    }
    Ok(())
}

/// `GET /metrics` over a fresh connection: the whole response, head included, read to
/// the end (the endpoint closes the connection after answering).
pub async fn scrape(addr: SocketAddr) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut conn = tokio::net::TcpStream::connect(addr).await.unwrap();
    conn.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n").await.unwrap();
    let mut body = String::new();
    guard("scrape", conn.read_to_string(&mut body)).await.unwrap();
    assert!(body.starts_with("HTTP/1.1 200 OK"), "{body}");
    body
}

/// The value of the first sample line of `name` in a scrape.
pub fn metric_value(metrics: &str, name: &str) -> f64 {
    let line =
        metrics.lines().find(|l| l.starts_with(name)).unwrap_or_else(|| panic!("{name} missing"));
    line.rsplit(' ').next().unwrap().parse().unwrap()
}
