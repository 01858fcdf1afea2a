//! The real action space: a [`DiscreteActionSpace`] over the adaspace server's gRPC API.
//!
//! [`GrpcActionSpace`] creates one session (the environment's action box, a size, an
//! error function and an adaptation policy) and answers every
//! [`DiscreteActionSpace::nearest`] over *one* long-lived bidirectional `NearestActions`
//! stream: requests go into an mpsc channel that feeds the request stream, and the call
//! waits for the matching response.
//! The agent's loop is synchronous and CPU-bound, so the client owns a small tokio
//! runtime and blocks on it per call rather than making the whole agent async.
//!
//! Without a server URL, `GrpcActionSpace::embedded` (the `embedded` feature, on by
//! default) starts the adaspace server in-process on an ephemeral loopback port, through
//! the same `adaspace_server::server::Server::bind` that `adaspace serve` runs, and still
//! talks gRPC to it: the agent exercises exactly the path a remote agent would. Without the
//! feature the agent does not link the server at all, and a URL is required.

use std::time::Duration;

use adaspace_proto::routing::RoutingClient;
use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient as GrpcClient};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Streaming};

use crate::action_space::{ActionSpaceError, DiscreteActionSpace};

#[cfg(feature = "embedded")]
pub use embedded::EmbeddedServer;

/// Largest message either side accepts; a K × n answer for one proto-action is tiny, but
/// `GetActionSet` on a large set is not.
const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// What session to create.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    /// Discrete actions the set holds at most (the initial set is the largest full tree
    /// that fits: 255 points in 1-D for 255, 85 in 2-D).
    pub size: u64,
    pub error_function: pb::ErrorFunction,
    pub policy: pb::AdaptationPolicy,
    /// Optional session name (must be unique among the server's live sessions).
    pub name: String,
}

impl SessionConfig {
    /// A session that never adapts (the thesis's uniform baseline), squared-distance error.
    pub fn uniform(low: &[f64], high: &[f64], size: u64) -> Self {
        Self {
            low: low.to_vec(),
            high: high.to_vec(),
            size,
            error_function: pb::ErrorFunction {
                kind: pb::error_function::Kind::Square as i32,
                power: 0.0,
            },
            policy: policy_off(),
            name: String::new(),
        }
    }
}

/// Adaptation off: the initial uniform tree for ever.
pub fn policy_off() -> pb::AdaptationPolicy {
    pb::AdaptationPolicy { mode: pb::adaptation_policy::Mode::Off as i32, ..Default::default() }
}

/// Adaptation only on an explicit [`GrpcActionSpace::adapt_now`]: the caller decides
/// exactly when the set changes (the experiment adapts every N proto-actions itself, so
/// the adaptation step indices are known exactly, not inferred from version bumps).
pub fn policy_manual() -> pb::AdaptationPolicy {
    pb::AdaptationPolicy { mode: pb::adaptation_policy::Mode::Manual as i32, ..Default::default() }
}

/// Adapt every `every` recorded proto-actions, after `warmup` ignored ones.
pub fn policy_auto(every: u64, warmup: u64) -> pb::AdaptationPolicy {
    pb::AdaptationPolicy {
        mode: pb::adaptation_policy::Mode::Auto as i32,
        adapt_every: every,
        warmup,
        max_iterations: 0,
        ..Default::default()
    }
}

/// The scheduled mode: a check every `every / 4` recorded proto-actions (at least the
/// server's minimum, 100), adapting only when the serving set went stale; the maximum
/// interval is the server's default (100 checks).
pub fn policy_scheduled(every: u64) -> pb::AdaptationPolicy {
    pb::AdaptationPolicy {
        mode: pb::adaptation_policy::Mode::Scheduled as i32,
        min_interval: (every / 4).max(100),
        max_interval: 0,
        ..Default::default()
    }
}

/// A failure of `call` that no status reported (the stream ended under it, a
/// connection that could not be made), under the code a gRPC client would see for it.
fn failure(call: &'static str, code: Code, message: impl Into<String>) -> ActionSpaceError {
    ActionSpaceError::Service { call, code, message: message.into() }
}

/// The replica of `targets` a session named `name` belongs on (the least-loaded when
/// unnamed), as the routing client places it.
async fn place(targets: &[String], name: &str) -> Result<String, ActionSpaceError> {
    let router = RoutingClient::connect(targets)
        .await
        .map_err(|e| failure("GetServerInfo", Code::Unavailable, e.to_string()))?;
    let node = if name.is_empty() {
        router.least_loaded().await.map_err(|s| ActionSpaceError::status("GetServerInfo", &s))?
    } else {
        router.node_for_name(name).to_owned()
    };
    Ok(router.target(&node).expect("a node of the router").to_owned())
}

/// The adaspace server as the agent's action space, over gRPC.
#[derive(Debug)]
pub struct GrpcActionSpace {
    // Field order is drop order: the stream and client go before the runtime they use.
    requests: Option<mpsc::Sender<pb::NearestActionsRequest>>,
    responses: Option<Streaming<pb::NearestActionsResponse>>,
    /// `None` only while dropping: the connection must close before an embedded server
    /// shuts down, or its graceful shutdown waits for it.
    client: Option<GrpcClient<Channel>>,
    session_id: String,
    dims: usize,
    /// The session's size: the server refuses a K above it, the trait promises min(k, len).
    size: u64,
    version: u64,
    points: usize,
    next_request: u64,
    /// Whether queries are recorded for adaptation (the server's `record` flag).
    pub record: bool,
    coverage: Option<Coverage>,
    /// Where the session lives, so a second session can be opened on the same server.
    url: String,
    #[cfg(feature = "embedded")]
    server: Option<EmbeddedServer>,
    runtime: Runtime,
}

impl GrpcActionSpace {
    /// Connects to a running server at `url` (e.g. `http://127.0.0.1:50051`, or
    /// `unix:/run/adaspace/adaspace.sock` for one on this host: tonic's `Endpoint` dials
    /// Unix sockets itself) and creates a session there; the session is deleted when this
    /// is dropped.
    ///
    /// Several replicas (`URL,URL,...`): the session is created on the replica the
    /// routing client (`adaspace_proto::routing`) places it on (its name's hash, or the
    /// least-loaded when unnamed), and served from there; the stream does not follow a
    /// later move of the session (`adaspace drain` during a run ends it with an error).
    pub fn connect(url: &str, session: &SessionConfig) -> Result<Self, ActionSpaceError> {
        let runtime = runtime()?;
        let url = if url.contains(',') {
            let targets: Vec<String> = url.split(',').map(|t| t.trim().to_owned()).collect();
            runtime.block_on(place(&targets, &session.name))?
        } else {
            url.to_owned()
        };
        let client = runtime.block_on(connect(url.clone()))?;
        Self::open(runtime, client, url, session)
    }

    /// Starts an in-process server on an ephemeral loopback port and creates a session on
    /// it over gRPC; the server stops when this is dropped.
    #[cfg(feature = "embedded")]
    pub fn embedded(session: &SessionConfig) -> Result<Self, ActionSpaceError> {
        let runtime = runtime()?;
        let server = runtime.block_on(EmbeddedServer::start())?;
        let url = server.url();
        let client = runtime.block_on(connect(url.clone()))?;
        let mut space = Self::open(runtime, client, url, session)?;
        space.server = Some(server);
        Ok(space)
    }

    /// A session on the server at `url`, or without one on an embedded server;
    /// [`ActionSpaceError::NoServer`] when this build has none to start.
    pub fn connect_or_embedded(
        url: Option<&str>,
        session: &SessionConfig,
    ) -> Result<Self, ActionSpaceError> {
        match url {
            Some(url) => Self::connect(url, session),
            #[cfg(feature = "embedded")]
            None => Self::embedded(session),
            #[cfg(not(feature = "embedded"))]
            None => Err(ActionSpaceError::NoServer),
        }
    }

    fn open(
        runtime: Runtime,
        mut client: GrpcClient<Channel>,
        url: String,
        cfg: &SessionConfig,
    ) -> Result<Self, ActionSpaceError> {
        let req = pb::CreateSessionRequest {
            low: cfg.low.clone(),
            high: cfg.high.clone(),
            size: cfg.size,
            error_function: Some(cfg.error_function),
            policy: Some(cfg.policy),
            name: cfg.name.clone(),
            ..Default::default()
        };
        let (session, requests, responses) = runtime.block_on(async {
            let session = client
                .create_session(req)
                .await
                .map_err(|s| ActionSpaceError::status("CreateSession", &s))?
                .into_inner();
            // A small buffer is enough: the agent has one request in flight at a time.
            let (tx, rx) = mpsc::channel(4);
            let responses = client
                .nearest_actions(ReceiverStream::new(rx))
                .await
                .map_err(|s| ActionSpaceError::status("NearestActions", &s))?
                .into_inner();
            Ok::<_, ActionSpaceError>((session, tx, responses))
        })?;
        Ok(Self {
            requests: Some(requests),
            responses: Some(responses),
            client: Some(client),
            session_id: session.id,
            dims: session.dims as usize,
            size: session.spec.map_or(cfg.size, |s| s.size),
            version: session.version,
            points: session.points as usize,
            next_request: 0,
            record: true,
            coverage: None,
            url,
            #[cfg(feature = "embedded")]
            server: None,
            runtime,
        })
    }

    /// Record uniformly drawn points of the box beside the agent's own proto-actions, so
    /// that they make up `fraction` (in `[0, 1)`) of what the session adapts to: the set
    /// then keeps points everywhere, and a proto-action the recent ones never visited
    /// still finds actions near it (thesis 4.2.2: "there must always be discrete actions
    /// close to any proto-action"). The points ride in the same request as a recorded
    /// query (its answers for them are dropped), so they cost no round trip. Seeded:
    /// runs repeat.
    pub fn set_coverage(&mut self, fraction: f64, low: &[f64], high: &[f64], seed: u64) {
        self.coverage = (fraction > 0.0).then(|| Coverage {
            per_query: fraction.min(0.99) / (1.0 - fraction.min(0.99)),
            low: low.to_vec(),
            high: high.to_vec(),
            rng: StdRng::seed_from_u64(seed),
        });
    }

    pub fn session_id(&self) -> &str {
        &self.session_id
    }

    /// The server's URL (an embedded server's loopback address included).
    pub fn url(&self) -> &str {
        &self.url
    }

    /// A handle for one unary call (cheap: a channel handle clone).
    fn grpc(&self) -> Result<GrpcClient<Channel>, ActionSpaceError> {
        self.client
            .clone()
            .ok_or_else(|| failure("gRPC", Code::Unavailable, "the client is closed"))
    }

    /// The embedded server's address, if this client started one.
    #[cfg(feature = "embedded")]
    pub fn embedded_addr(&self) -> Option<std::net::SocketAddr> {
        self.server.as_ref().map(EmbeddedServer::addr)
    }

    /// All current discrete actions (box coordinates) and the set's version.
    pub fn action_set(&mut self) -> Result<(Vec<Vec<f64>>, u64), ActionSpaceError> {
        let req = pb::GetActionSetRequest { session_id: self.session_id.clone() };
        let set = self
            .runtime
            .block_on(self.grpc()?.get_action_set(req))
            .map_err(|s| ActionSpaceError::status("GetActionSet", &s))?
            .into_inner();
        let n = (set.dims as usize).max(1);
        Ok((set.points.chunks(n).map(<[f64]>::to_vec).collect(), set.version))
    }

    /// The session's counters (`GetStats`): recorded samples, adaptations, swaps,
    /// refused swaps, the current version.
    pub fn stats(&mut self) -> Result<pb::SessionStats, ActionSpaceError> {
        let req = pb::GetStatsRequest { session_id: self.session_id.clone() };
        Ok(self
            .runtime
            .block_on(self.grpc()?.get_stats(req))
            .map_err(|s| ActionSpaceError::status("GetStats", &s))?
            .into_inner())
    }

    /// Replaces the session's adaptation policy (e.g. turn adaptation on for evaluation).
    pub fn set_policy(&mut self, policy: pb::AdaptationPolicy) -> Result<(), ActionSpaceError> {
        let req =
            pb::UpdateSessionRequest { session_id: self.session_id.clone(), policy: Some(policy) };
        self.runtime
            .block_on(self.grpc()?.update_session(req))
            .map_err(|s| ActionSpaceError::status("UpdateSession", &s))?;
        Ok(())
    }

    /// Runs an adaptation on the buffered proto-actions now and waits for its report.
    pub fn adapt_now(&mut self) -> Result<pb::AdaptReport, ActionSpaceError> {
        self.adapt_iterations(0)
    }

    /// [`Self::adapt_now`] with at most `max_iterations` tree updates (0: the session's
    /// policy, whose default is the thesis's one update per adaptation).
    pub fn adapt_iterations(
        &mut self,
        max_iterations: u32,
    ) -> Result<pb::AdaptReport, ActionSpaceError> {
        let req = pb::AdaptRequest { session_id: self.session_id.clone(), max_iterations };
        let report = self
            .runtime
            .block_on(self.grpc()?.adapt(req))
            .map_err(|s| ActionSpaceError::status("Adapt", &s))?
            .into_inner();
        self.refresh()?;
        Ok(report)
    }

    /// Re-reads the session's version and point count.
    fn refresh(&mut self) -> Result<(), ActionSpaceError> {
        let req = pb::GetSessionRequest { session_id: self.session_id.clone() };
        let s = self
            .runtime
            .block_on(self.grpc()?.get_session(req))
            .map_err(|s| ActionSpaceError::status("GetSession", &s))?
            .into_inner();
        self.version = s.version;
        self.points = s.points as usize;
        Ok(())
    }
}

fn runtime() -> Result<Runtime, ActionSpaceError> {
    // One worker: the agent's own thread does the network math and blocks in `block_on`
    // for each lookup; the worker carries the HTTP/2 connections (and the embedded
    // server), so a 2-core machine keeps a core for each.
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("adaspace-grpc")
        .enable_all()
        .build()
        .map_err(|e| ActionSpaceError::Local { what: "tokio runtime", reason: e.to_string() })
}

async fn connect(url: String) -> Result<GrpcClient<Channel>, ActionSpaceError> {
    let channel = Endpoint::from_shared(url.clone())
        .map_err(|e| failure("connect", Code::InvalidArgument, format!("server URL {url:?}: {e}")))?
        .tcp_nodelay(true)
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .map_err(|e| failure("connect", Code::Unavailable, format!("{url}: {e}")))?;
    Ok(GrpcClient::new(channel)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES))
}

impl DiscreteActionSpace for GrpcActionSpace {
    fn nearest(&mut self, proto: &[f32], k: usize) -> Result<Vec<Vec<f32>>, ActionSpaceError> {
        if proto.len() != self.dims {
            return Err(ActionSpaceError::Dim { expected: self.dims, got: proto.len() });
        }
        if k == 0 {
            return Err(ActionSpaceError::ZeroK);
        }
        self.next_request += 1;
        let id = self.next_request;
        let mut rows = proto.to_vec();
        if let (true, Some(c)) = (self.record, self.coverage.as_mut()) {
            c.draw_into(&mut rows);
        }
        let req = pb::NearestActionsRequest {
            session_id: self.session_id.clone(),
            proto_actions: rows,
            k: u32::try_from((k as u64).min(self.size)).unwrap_or(u32::MAX),
            record: Some(self.record),
            request_id: id,
        };
        let (Some(tx), Some(rx)) = (self.requests.as_ref(), self.responses.as_mut()) else {
            return Err(failure("NearestActions", Code::Unavailable, "the stream has ended"));
        };
        let resp = self.runtime.block_on(async {
            tx.send(req)
                .await
                .map_err(|_| failure("NearestActions", Code::Unavailable, "the stream closed"))?;
            rx.message()
                .await
                .map_err(|s| ActionSpaceError::status("NearestActions", &s))?
                .ok_or_else(|| {
                    failure("NearestActions", Code::Unavailable, "the server ended the stream")
                })
        });
        let resp = match resp {
            Ok(r) => r,
            Err(e) => {
                // A broken stream does not come back; later calls fail at once.
                self.requests = None;
                self.responses = None;
                return Err(e);
            }
        };
        if let Some(err) = resp.error {
            // An in-band error answers this request only; the stream stays usable.
            return Err(failure("NearestActions", Code::from_i32(err.code), err.message));
        }
        if resp.request_id != id {
            return Err(failure(
                "NearestActions",
                Code::Internal,
                format!("response {} to request {id}", resp.request_id),
            ));
        }
        if resp.version != self.version {
            // A swap: the set's size may have changed too.
            self.refresh()?;
            self.version = resp.version;
        }
        // Row 0 is the agent's; any further rows were coverage points.
        let first = (resp.k as usize * self.dims).min(resp.actions.len());
        Ok(resp.actions[..first].chunks(self.dims).map(<[f32]>::to_vec).collect())
    }

    fn version(&self) -> u64 {
        self.version
    }

    fn len(&self) -> usize {
        self.points
    }
}

/// Uniform points of the box recorded beside the agent's ([`GrpcActionSpace::set_coverage`]).
#[derive(Debug)]
struct Coverage {
    /// Expected points per recorded query: `f / (1 − f)` makes them a fraction `f`.
    per_query: f64,
    low: Vec<f64>,
    high: Vec<f64>,
    rng: StdRng,
}

impl Coverage {
    fn draw_into(&mut self, rows: &mut Vec<f32>) {
        let whole = self.per_query.floor();
        let extra = whole as usize + usize::from(self.rng.random::<f64>() < self.per_query - whole);
        for _ in 0..extra {
            for (l, h) in self.low.iter().zip(&self.high) {
                rows.push(self.rng.random_range(*l..=*h) as f32);
            }
        }
    }
}

impl Drop for GrpcActionSpace {
    fn drop(&mut self) {
        // Ending the request stream lets the server finish the call cleanly.
        self.requests = None;
        self.responses = None;
        let req = pb::DeleteSessionRequest { session_id: self.session_id.clone() };
        let client = self.client.take();
        self.runtime.block_on(async move {
            if let Some(mut client) = client {
                // Best effort: an external server keeps no stale session; a failure here
                // (server gone) changes nothing for the agent.
                let _ =
                    tokio::time::timeout(Duration::from_secs(2), client.delete_session(req)).await;
            }
        });
        // Only now: the connection closed above, which the server's graceful shutdown
        // would otherwise wait for.
        #[cfg(feature = "embedded")]
        if let Some(server) = self.server.take() {
            // Nobody to return it to from a drop, and the sessions are temporary anyway;
            // still worth a line, since it means the server did not stop cleanly.
            if let Err(e) = self.runtime.block_on(server.shutdown()) {
                eprintln!("{e}");
            }
        }
    }
}

#[cfg(all(test, not(feature = "embedded")))]
mod tests {
    use super::*;

    #[test]
    fn without_the_embedded_feature_a_url_is_required() {
        let session = SessionConfig::uniform(&[0.0], &[1.0], 7);
        let err = GrpcActionSpace::connect_or_embedded(None, &session).unwrap_err();
        assert_eq!(err, ActionSpaceError::NoServer);
        assert!(err.to_string().contains("--server"), "{err}");
    }
}

/// `--server unix:PATH`: the agent's client over a Unix socket, against the server
/// library started in this process on a socket only (no TCP listener).
#[cfg(all(test, feature = "embedded"))]
mod unix_socket_tests {
    use adaspace_server::server::{ListenAddr, Server, ServerConfig};

    use super::*;

    #[test]
    fn the_agent_queries_a_server_over_a_unix_socket() {
        let dir = tempfile::tempdir().unwrap();
        let sock = dir.path().join("adaspace.sock");
        let config = ServerConfig {
            listen: vec![ListenAddr::Unix(sock.clone())],
            ..ServerConfig::local(dir.path().join("data"))
        };
        let server_rt = runtime().unwrap();
        let running = server_rt.block_on(Server::bind(config)).unwrap();
        let url = format!("unix:{}", sock.display());
        let mut space =
            GrpcActionSpace::connect(&url, &SessionConfig::uniform(&[0.0], &[1.0], 255)).unwrap();
        let actions = space.nearest(&[0.3], 5).unwrap();
        assert_eq!(actions.len(), 5);
        // The nearest of 255 uniform points is within half a cell of the query.
        assert!((actions[0][0] - 0.3).abs() <= 0.5 / 255.0 + 1e-6, "{actions:?}");
        drop(space);
        server_rt.block_on(running.shutdown()).unwrap();
        assert!(!sock.exists(), "the socket file outlived the server");
    }
}

#[cfg(feature = "embedded")]
mod embedded {
    use std::net::SocketAddr;

    use adaspace_server::limits::ServerLimits;
    use adaspace_server::server::{Running, Server, ServerConfig};

    use super::MAX_MESSAGE_BYTES;
    use crate::action_space::ActionSpaceError;

    fn local(what: &'static str, e: impl std::fmt::Display) -> ActionSpaceError {
        ActionSpaceError::Local { what, reason: e.to_string() }
    }

    /// An adaspace server running inside this process on a loopback port.
    #[derive(Debug)]
    pub struct EmbeddedServer {
        running: Running,
        /// Session snapshots go here; removed when the server is dropped.
        _data_dir: tempfile::TempDir,
    }

    impl EmbeddedServer {
        /// Starts the server on `127.0.0.1:0` through the entry point `adaspace serve`
        /// uses ([`Server::bind`]); must run inside a tokio runtime.
        pub async fn start() -> Result<Self, ActionSpaceError> {
            let data_dir = tempfile::tempdir().map_err(|e| local("embedded data dir", e))?;
            let config = ServerConfig {
                limits: ServerLimits { max_message_bytes: MAX_MESSAGE_BYTES, ..Default::default() },
                ..ServerConfig::local(data_dir.path())
            };
            let running =
                Server::bind(config).await.map_err(|e| local("starting the embedded server", e))?;
            Ok(Self { running, _data_dir: data_dir })
        }

        pub fn addr(&self) -> SocketAddr {
            self.running.addr()
        }

        pub fn url(&self) -> String {
            format!("http://{}", self.addr())
        }

        /// Drains (open streams end with UNAVAILABLE), then stops the session workers,
        /// as `adaspace serve` does on a signal.
        pub async fn shutdown(self) -> Result<(), ActionSpaceError> {
            self.running.shutdown().await.map_err(|e| local("stopping the embedded server", e))
        }
    }
}
