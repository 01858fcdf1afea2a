//! The server, assembled in one place: [`Server::bind`] opens the data directory and
//! restores every session, binds the metrics listener and the gRPC listeners (TCP and/or
//! Unix-domain sockets, [`ListenAddr`]), and starts serving ActionSpace (behind the
//! optional bearer auth), grpc.health.v1 (always open) and reflection (v1 and v1alpha),
//! over optional TLS on TCP. `adaspace serve`, the integration tests and the agent's
//! embedded server all start it through this one entry point.
//!
//! Unix sockets serve the same services behind the same auth, in plaintext: TLS between
//! two processes of one host would protect nothing the socket file's permissions do not.
//! A stale socket file (left by a server that was killed) is replaced only if it is a
//! socket and nothing answers on it; the file is removed when the server stops.
//!
//! Shutdown ([`Running::shutdown`]): health turns NOT_SERVING, the listeners stop
//! accepting, open streams end with UNAVAILABLE, in-flight calls get the grace period to
//! finish, every worker finishes its current job and persists its session.

use std::{
    fmt,
    future::Future,
    io::Write,
    net::SocketAddr,
    os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt},
    path::{Path, PathBuf},
    str::FromStr,
    sync::Arc,
    time::Duration,
};

use tokio::{
    net::{TcpListener, UnixListener},
    sync::watch,
    task::{JoinHandle, JoinSet},
};
use tokio_stream::wrappers::UnixListenerStream;
use tonic::{
    service::interceptor::InterceptedService,
    transport::{server::TcpIncoming, Identity, ServerTlsConfig},
};
use tonic_health::{server::HealthReporter, ServingStatus};

use adaspace_proto::{v1::action_space_server::ActionSpaceServer, FILE_DESCRIPTOR_SET};

use crate::{
    grpc::{auth::BearerAuth, Service},
    limits::ServerLimits,
    session::{NodeId, Registry},
    store::{Store, StoreError},
    telemetry::{self, TelemetryError},
};

/// Everything the server needs, validated (the CLI builds it from flags; see `config`).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// The gRPC listeners, at least one: each a TCP address or a Unix socket path.
    pub listen: Vec<ListenAddr>,
    /// The Prometheus endpoint; `None` = off.
    pub metrics_listen: Option<SocketAddr>,
    /// Connections the Prometheus endpoint serves at once, at most: lowered to
    /// 1/[`METRICS_FD_SHARE`] of the descriptor limit when that is smaller ([`FdBudget`]).
    pub metrics_max_connections: usize,
    /// A plaintext TCP listener serving grpc.health.v1 alone, for probes that can carry
    /// neither TLS nor a token (kubelet's `grpc` probe); `None` = off. It exposes only
    /// SERVING / NOT_SERVING.
    pub health_listen: Option<SocketAddr>,
    pub data_dir: PathBuf,
    pub tls: Option<TlsFiles>,
    /// The bearer token every ActionSpace call must carry; `None` = open.
    pub auth_token: Option<String>,
    /// How long in-flight calls get to finish after shutdown begins.
    pub shutdown_grace: Duration,
    pub limits: ServerLimits,
    /// This replica's node id (`--node-id`): session ids it issues name it. `None`: a
    /// single-node server issuing plain UUIDs.
    pub node_id: Option<NodeId>,
}

impl ServerConfig {
    /// A server for this host only: `127.0.0.1:0` (a free port), metrics off, no TLS or
    /// auth, default limits, a 1 s grace.
    pub fn local(data_dir: impl Into<PathBuf>) -> Self {
        Self {
            listen: vec![ListenAddr::Tcp(SocketAddr::from(([127, 0, 0, 1], 0)))],
            metrics_listen: None,
            metrics_max_connections: telemetry::DEFAULT_METRICS_MAX_CONNECTIONS,
            health_listen: None,
            data_dir: data_dir.into(),
            tls: None,
            auth_token: None,
            shutdown_grace: Duration::from_secs(1),
            limits: ServerLimits::default(),
            node_id: None,
        }
    }
}

/// Where a gRPC listener listens: `HOST:PORT` (TCP) or `unix:PATH` (a Unix-domain socket;
/// `unix:///abs/path` is accepted too, as gRPC's naming spells it). Displayed the same
/// way, which is how `adaspace serve` announces it and how clients (tonic, grpcio) take it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ListenAddr {
    Tcp(SocketAddr),
    Unix(PathBuf),
}

/// The longest Unix socket path the kernel takes: `sun_path` is 108 bytes on Linux,
/// NUL included.
pub const MAX_UNIX_PATH_BYTES: usize = 107;

/// Why a `--listen` value was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ListenParseError {
    #[error("{0:?}: `unix:` needs a socket path (unix:/run/adaspace/adaspace.sock)")]
    EmptyPath(String),
    #[error(
        "{value:?}: a Unix socket path is at most {MAX_UNIX_PATH_BYTES} bytes, this one is {len}"
    )]
    PathTooLong { value: String, len: usize },
    #[error("{value:?}: not HOST:PORT (an IP address and a port) nor unix:PATH: {reason}")]
    Invalid { value: String, reason: String },
}

impl FromStr for ListenAddr {
    type Err = ListenParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if let Some(rest) = s.strip_prefix("unix:") {
            // `unix:///abs` (URI form) and `unix:/abs` or `unix:rel` (gRPC's short form).
            let path = rest.strip_prefix("//").unwrap_or(rest);
            if path.is_empty() {
                return Err(ListenParseError::EmptyPath(s.into()));
            }
            if path.len() > MAX_UNIX_PATH_BYTES {
                return Err(ListenParseError::PathTooLong { value: s.into(), len: path.len() });
            }
            return Ok(Self::Unix(PathBuf::from(path)));
        }
        s.parse()
            .map(Self::Tcp)
            .map_err(|e| ListenParseError::Invalid { value: s.into(), reason: e.to_string() })
    }
}

impl fmt::Display for ListenAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Tcp(a) => write!(f, "{a}"),
            Self::Unix(p) => write!(f, "unix:{}", p.display()),
        }
    }
}

/// A Unix socket file this server created: removed when dropped (on shutdown, or when
/// the `Running` is dropped), but only if the path still names the same file, so a
/// socket another server has since bound there is left alone.
#[derive(Debug)]
struct SocketFile {
    path: PathBuf,
    dev: u64,
    ino: u64,
}

impl Drop for SocketFile {
    fn drop(&mut self) {
        match std::fs::symlink_metadata(&self.path) {
            Ok(m) if m.dev() == self.dev && m.ino() == self.ino => {
                if let Err(e) = std::fs::remove_file(&self.path) {
                    tracing::warn!(path = %self.path.display(), error = %e, "could not remove the socket file");
                }
            }
            _ => {}
        }
    }
}

/// Binds a Unix socket at `path`, replacing a stale one: an existing file is removed
/// only if it is a socket and connecting to it is refused (its server is gone). Anything
/// else there (a regular file, a directory, a socket something answers on) is an error,
/// never deleted. The socket is made `0660`: its owner and group may connect.
async fn bind_unix(path: &Path) -> Result<(UnixListener, SocketFile), ServerError> {
    let addr = ListenAddr::Unix(path.to_owned());
    let bind_err = |source| ServerError::Bind { addr: addr.clone(), cause: source };
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(bind_err(e)),
        Ok(m) if !m.file_type().is_socket() => {
            return Err(ServerError::NotASocket { path: path.to_owned() })
        }
        Ok(_) => match tokio::net::UnixStream::connect(path).await {
            Ok(_) => return Err(ServerError::SocketInUse { path: path.to_owned() }),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                tracing::warn!(path = %path.display(), "removing a stale socket file (nothing listens on it)");
                std::fs::remove_file(path).map_err(bind_err)?;
            }
            Err(e) => return Err(bind_err(e)),
        },
    }
    let listener = UnixListener::bind(path).map_err(bind_err)?;
    let meta = std::fs::symlink_metadata(path).map_err(bind_err)?;
    // From here on the file is ours: the guard removes it on every way out.
    let file = SocketFile { path: path.to_owned(), dev: meta.dev(), ino: meta.ino() };
    // Explicit rather than the umask's: connecting needs write permission on the file.
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660)).map_err(bind_err)?;
    Ok((listener, file))
}

/// A PEM certificate chain and its private key.
#[derive(Clone)]
pub struct TlsFiles {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
}

impl std::fmt::Debug for TlsFiles {
    // The key must never reach a log line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlsFiles").field("cert_pem", &self.cert_pem.len()).finish_non_exhaustive()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("data directory: {0}")]
    Store(StoreError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    #[error("--listen: no listener given")]
    NoListener,
    #[error("binding --listen {addr}: {cause}")]
    Bind { addr: ListenAddr, cause: std::io::Error },
    #[error("binding --health-listen {addr}: {cause}")]
    HealthBind { addr: SocketAddr, cause: std::io::Error },
    #[error("--listen unix:{}: the path exists and is not a socket; not removing it", path.display())]
    NotASocket { path: PathBuf },
    #[error("--listen unix:{}: another process is listening on this socket", path.display())]
    SocketInUse { path: PathBuf },
    #[error("TLS (--tls-cert/--tls-key): {}", crate::error_chain(.0))]
    Tls(tonic::transport::Error),
    #[error("reflection descriptor set: {0}")]
    Reflection(tonic_reflection::server::Error),
    #[error("gRPC transport: {}", crate::error_chain(.0))]
    Transport(tonic::transport::Error),
    #[error("the gRPC server task failed: {0}")]
    Task(tokio::task::JoinError),
}

// By hand rather than `#[from]`: each message above holds its cause, and `#[from]` would
// make it the `source()` as well, so `adaspace serve` printed every cause twice
// (`Address already in use (os error 98): Address already in use (os error 98)`).
impl From<StoreError> for ServerError {
    fn from(e: StoreError) -> Self {
        Self::Store(e)
    }
}

impl From<tonic_reflection::server::Error> for ServerError {
    fn from(e: tonic_reflection::server::Error) -> Self {
        Self::Reflection(e)
    }
}

impl From<tonic::transport::Error> for ServerError {
    fn from(e: tonic::transport::Error) -> Self {
        Self::Transport(e)
    }
}

impl From<tokio::task::JoinError> for ServerError {
    fn from(e: tokio::task::JoinError) -> Self {
        Self::Task(e)
    }
}

/// The share of the descriptor limit the unauthenticated `/metrics` port may hold: one
/// in this many. The rest stays for the gRPC listeners, the health-only listener and the
/// data directory's files, so idle metrics connections cannot starve them.
pub const METRICS_FD_SHARE: u64 = 8;

/// The descriptors this process may open (RLIMIT_NOFILE) and the share `/metrics` gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FdBudget {
    /// The soft limit found at start (`None`: unlimited).
    pub found: Option<u64>,
    /// The soft limit in force: raised to the hard limit when that was allowed.
    pub limit: Option<u64>,
    /// The hard limit (`None`: unlimited).
    pub hard: Option<u64>,
    /// `/metrics` connections at once: the asked cap, or 1/[`METRICS_FD_SHARE`] of the
    /// limit when that is smaller (at least 1).
    pub metrics_max_connections: usize,
}

/// Where an unlimited hard limit is raised to: the kernel's default `fs.nr_open`, above
/// which setrlimit fails.
const UNLIMITED_NOFILE: u64 = 1 << 20;

impl FdBudget {
    /// Raises the soft descriptor limit to the hard one (a service manager's or a
    /// container's default soft limit of 1 024 is often far below what it allows) and
    /// splits the result. A refused raise keeps the limit found, with a warning.
    pub fn raise(metrics_max_connections: usize) -> Self {
        use rustix::process::{getrlimit, setrlimit, Resource};
        let found = getrlimit(Resource::Nofile);
        let target = found.maximum.unwrap_or(UNLIMITED_NOFILE);
        let mut limit = found.current;
        if found.current.is_some_and(|soft| soft < target) {
            let raised = rustix::process::Rlimit { current: Some(target), maximum: found.maximum };
            match setrlimit(Resource::Nofile, raised) {
                Ok(()) => limit = Some(target),
                Err(e) => tracing::warn!(error = %e, soft = ?found.current, hard = ?found.maximum,
                    "could not raise the file descriptor limit; keeping the soft limit"),
            }
        }
        Self::split(found.current, limit, found.maximum, metrics_max_connections)
    }

    fn split(found: Option<u64>, limit: Option<u64>, hard: Option<u64>, asked: usize) -> Self {
        let share = limit.map_or(usize::MAX, |l| (l / METRICS_FD_SHARE).max(1) as usize);
        Self { found, limit, hard, metrics_max_connections: asked.clamp(1, share) }
    }
}

/// SIGTERM or SIGINT, whichever comes first.
///
/// The handlers are installed when this is *called*, not when the future is first
/// polled: `serve` prints its listening line before it polls `shutdown`, and a tool that
/// sends SIGTERM right after reading that line must not meet the default action (exit
/// by signal, nothing persisted). Call it inside the runtime, before `serve`.
pub fn shutdown_signal() -> impl Future<Output = ()> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let term = signal(SignalKind::terminate());
        let int = signal(SignalKind::interrupt());
        async move {
            match (term, int) {
                (Ok(mut term), Ok(mut int)) => tokio::select! {
                    _ = term.recv() => tracing::info!("SIGTERM received"),
                    _ = int.recv() => tracing::info!("SIGINT received"),
                },
                (term, int) => {
                    let e = term.err().or(int.err()).map(|e| e.to_string()).unwrap_or_default();
                    tracing::warn!(error = %e, "no signal handlers; falling back to ctrl-c");
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        }
    }
    #[cfg(not(unix))]
    async {
        let _ = tokio::signal::ctrl_c().await;
        tracing::info!("ctrl-c received");
    }
}

/// The server's entry point.
#[derive(Debug)]
pub struct Server;

impl Server {
    /// Restores the sessions of `cfg.data_dir`, binds every listener and starts serving
    /// in the background. Must run inside a tokio runtime.
    pub async fn bind(cfg: ServerConfig) -> Result<Running, ServerError> {
        let store = Store::open(&cfg.data_dir)?;
        Self::bind_with_store(cfg, store).await
    }

    /// [`Server::bind`] over a store the caller opened: the fault-injection tests pass one
    /// with [`crate::store::StoreFaults`]. `store` must be opened on `cfg.data_dir`.
    pub async fn bind_with_store(cfg: ServerConfig, store: Store) -> Result<Running, ServerError> {
        let registry = Registry::restore_on(store, cfg.limits, cfg.node_id.clone())?;
        registry.spawn_reaper();

        let methods = Arc::new(telemetry::rpc::Methods::from_descriptor_sets(&[
            FILE_DESCRIPTOR_SET,
            tonic_health::pb::FILE_DESCRIPTOR_SET,
            tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET,
            tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET,
        ]));
        let fds = FdBudget::raise(cfg.metrics_max_connections);
        let shown = |n: Option<u64>| n.map_or_else(|| "unlimited".to_owned(), |n| n.to_string());
        tracing::info!(limit = %shown(fds.limit), found = %shown(fds.found), hard = %shown(fds.hard),
            metrics_max_connections = fds.metrics_max_connections,
            "file descriptors: /metrics serves at most metrics_max_connections at once; the rest of the limit is kept for gRPC, health and the data directory");
        if fds.metrics_max_connections < cfg.metrics_max_connections && cfg.metrics_listen.is_some()
        {
            tracing::warn!(
                asked = cfg.metrics_max_connections,
                max = fds.metrics_max_connections,
                "--metrics-max-connections lowered to 1/{METRICS_FD_SHARE} of the descriptor limit"
            );
        }
        let metrics_addr = match cfg.metrics_listen {
            Some(addr) => {
                let bound = telemetry::serve_metrics(
                    addr,
                    registry.clone(),
                    &methods,
                    cfg.limits.max_batch,
                    fds.metrics_max_connections,
                )
                .await?;
                tracing::info!(%bound, "metrics listening on http://{bound}/metrics");
                Some(bound)
            }
            None => None,
        };

        if cfg.listen.is_empty() {
            return Err(ServerError::NoListener);
        }
        // Every listener is bound before anything serves, so a bad one fails the start.
        let mut tcp = Vec::new();
        let mut unix = Vec::new();
        let mut bound = Vec::new();
        let mut socket_files = Vec::new();
        for want in &cfg.listen {
            match want {
                ListenAddr::Tcp(addr) => {
                    let bind_err = |source| ServerError::Bind { addr: want.clone(), cause: source };
                    let listener = TcpListener::bind(addr).await.map_err(bind_err)?;
                    bound.push(ListenAddr::Tcp(listener.local_addr().map_err(bind_err)?));
                    tcp.push(listener);
                }
                ListenAddr::Unix(path) => {
                    let (listener, file) = bind_unix(path).await?;
                    bound.push(want.clone());
                    unix.push(listener);
                    socket_files.push(file);
                }
            }
        }

        let (health, health_svc) = tonic_health::server::health_reporter();
        health.set_serving::<ActionSpaceServer<Service>>().await;
        // Both reflection versions: grpcurl before 1.9, Postman, Evans and Python's
        // grpcio-reflection still speak only v1alpha.
        let reflection_builder = || {
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        };
        let reflection = reflection_builder().build_v1()?;
        let reflection_alpha = reflection_builder().build_v1alpha()?;

        let (drain_tx, drain_rx) = watch::channel(false);
        let service = Service::new(registry.clone(), drain_rx.clone());
        let max = cfg.limits.max_message_bytes;
        let api = ActionSpaceServer::new(service)
            .max_decoding_message_size(max)
            .max_encoding_message_size(max);
        let auth = BearerAuth::new(cfg.auth_token.as_deref());

        // One router per listener kind: TLS applies to TCP only (see the module doc).
        let router = |tls: Option<&TlsFiles>| -> Result<_, ServerError> {
            let mut builder = tonic::transport::Server::builder();
            if let Some(tls) = tls {
                let identity = Identity::from_pem(&tls.cert_pem, &tls.key_pem);
                builder = builder
                    .tls_config(ServerTlsConfig::new().identity(identity))
                    .map_err(ServerError::Tls)?;
            }
            // Outermost, so auth refusals and unknown paths are counted too. Without a
            // recorder (metrics off) its counts go nowhere.
            Ok(builder
                .layer(telemetry::rpc::RpcMetricsLayer::new(methods.clone()))
                .add_service(health_svc.clone())
                .add_service(InterceptedService::new(reflection.clone(), auth.clone()))
                .add_service(InterceptedService::new(reflection_alpha.clone(), auth.clone()))
                .add_service(InterceptedService::new(api.clone(), auth.clone())))
        };
        let stop_accepting = |mut drain: watch::Receiver<bool>| async move {
            let _ = drain.wait_for(|d| *d).await;
        };
        let mut servers = JoinSet::new();
        for listener in tcp {
            // Nagle would hold each small response for the peer's delayed ACK (~40 ms).
            let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
            servers.spawn(
                router(cfg.tls.as_ref())?
                    .serve_with_incoming_shutdown(incoming, stop_accepting(drain_rx.clone())),
            );
        }
        for listener in unix {
            let incoming = UnixListenerStream::new(listener);
            servers.spawn(
                router(None)?
                    .serve_with_incoming_shutdown(incoming, stop_accepting(drain_rx.clone())),
            );
        }
        let health_addr = match cfg.health_listen {
            Some(addr) => {
                let bind_err = |source| ServerError::HealthBind { addr, cause: source };
                let listener = TcpListener::bind(addr).await.map_err(bind_err)?;
                let bound = listener.local_addr().map_err(bind_err)?;
                let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
                servers.spawn(
                    tonic::transport::Server::builder()
                        .layer(telemetry::rpc::RpcMetricsLayer::new(methods.clone()))
                        .add_service(health_svc.clone())
                        .serve_with_incoming_shutdown(incoming, stop_accepting(drain_rx.clone())),
                );
                tracing::info!(%bound, "health (grpc.health.v1 only, plaintext) listening on {bound}");
                Some(bound)
            }
            None => None,
        };
        // One task for all listeners: the first to fail ends it, and aborting it (the
        // grace period over) drops the set, which aborts the others.
        let serving = tokio::spawn(async move {
            while let Some(r) = servers.join_next().await {
                r??;
            }
            Ok(())
        });
        let listening: Vec<String> = bound.iter().map(ToString::to_string).collect();
        tracing::info!(listen = ?listening, tls = cfg.tls.is_some(), auth = cfg.auth_token.is_some(),
            node_id = cfg.node_id.as_ref().map_or("none", |n| n.as_str()),
            data_dir = %cfg.data_dir.display(), "serving");
        Ok(Running {
            listeners: bound,
            socket_files,
            metrics_addr,
            health_addr,
            registry,
            health,
            drain: drain_tx,
            serving,
            grace: cfg.shutdown_grace,
        })
    }
}

/// A bound, serving server. Dropping it without [`Running::shutdown`] stops accepting
/// but does not persist; call `shutdown` to keep the promise that sessions survive.
#[derive(Debug)]
pub struct Running {
    /// As bound: TCP with its real port, in `--listen` order.
    listeners: Vec<ListenAddr>,
    /// Removed (each only if still ours) when the listeners are closed.
    socket_files: Vec<SocketFile>,
    metrics_addr: Option<SocketAddr>,
    health_addr: Option<SocketAddr>,
    registry: Arc<Registry>,
    health: HealthReporter,
    drain: watch::Sender<bool>,
    serving: JoinHandle<Result<(), ServerError>>,
    grace: Duration,
}

impl Running {
    /// The first TCP listener's bound address (the real port when the config asked for
    /// port 0).
    ///
    /// # Panics
    ///
    /// If the server listens on Unix sockets only (never for [`ServerConfig::local`]);
    /// [`Running::listeners`] has every listener.
    pub fn addr(&self) -> SocketAddr {
        self.listeners
            .iter()
            .find_map(|l| match l {
                ListenAddr::Tcp(a) => Some(*a),
                ListenAddr::Unix(_) => None,
            })
            .expect("Running::addr on a server without a TCP listener")
    }

    /// Every gRPC listener as bound, in the configuration's order.
    pub fn listeners(&self) -> &[ListenAddr] {
        &self.listeners
    }

    /// The bound health-only address, when `health_listen` is set.
    pub fn health_addr(&self) -> Option<SocketAddr> {
        self.health_addr
    }

    /// The bound `/metrics` address, when metrics are on.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.metrics_addr
    }

    /// Serves until `signal` completes (or the transport ends on its own), then shuts
    /// down as [`Running::shutdown`] does.
    pub async fn run_until(mut self, signal: impl Future<Output = ()>) -> Result<(), ServerError> {
        tokio::select! {
            r = &mut self.serving => {
                // The transport ended on its own: still persist what we have.
                self.socket_files.clear();
                self.registry.shutdown().await;
                return r?;
            }
            () = signal => {}
        }
        self.shutdown().await
    }

    /// Drains: health NOT_SERVING, no new connections, open streams end, in-flight calls
    /// get the grace period; then every worker persists its session.
    pub async fn shutdown(mut self) -> Result<(), ServerError> {
        tracing::info!(grace = ?self.grace, "draining");
        telemetry::set_draining();
        self.health.set_service_status("", ServingStatus::NotServing).await;
        self.health.set_not_serving::<ActionSpaceServer<Service>>().await;
        let _ = self.drain.send(true);
        let ended = match tokio::time::timeout(self.grace, &mut self.serving).await {
            Ok(r) => Some(r),
            Err(_) => {
                tracing::warn!("grace period over; closing the remaining connections");
                self.serving.abort();
                None
            }
        };
        // Nothing accepts any more: a client now finds no socket file rather than a dead one.
        self.socket_files.clear();
        self.registry.shutdown().await;
        tracing::info!("stopped");
        match ended {
            Some(r) => r?,
            None => Ok(()),
        }
    }
}

/// `adaspace serve`: binds, prints exactly `adaspace listening on ADDR` for each
/// listener, in `--listen` order, as the first stdout lines (the contract with tests and
/// tools; logs go to stderr; a Unix socket prints as `unix:PATH`), serves until
/// `shutdown` completes, then drains and persists.
pub async fn serve(
    cfg: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServerError> {
    let running = Server::bind(cfg).await?;
    {
        let mut out = std::io::stdout().lock();
        for addr in running.listeners() {
            let _ = writeln!(out, "adaspace listening on {addr}");
        }
        let _ = out.flush();
    }
    running.run_until(shutdown).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_get_an_eighth_of_the_descriptors_at_most() {
        let split =
            |limit, asked| FdBudget::split(limit, limit, limit, asked).metrics_max_connections;
        assert_eq!(split(Some(1024), 64), 64);
        assert_eq!(split(Some(256), 64), 32);
        assert_eq!(split(Some(4), 64), 1);
        assert_eq!(split(None, 64), 64);
        assert_eq!(split(Some(1 << 20), 0), 1);
    }

    #[test]
    fn the_soft_limit_is_raised_to_the_hard_one() {
        let fds = FdBudget::raise(64);
        let now = rustix::process::getrlimit(rustix::process::Resource::Nofile);
        assert_eq!(fds.limit, now.current);
        assert_eq!(fds.hard, now.maximum);
        // An unlimited hard limit is raised to the kernel's default nr_open, which a
        // host may have lowered (the raise is then refused and logged).
        if now.maximum.is_some() {
            assert_eq!(now.current, now.maximum);
        }
    }
}
