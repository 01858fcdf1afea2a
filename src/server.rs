//! The server, assembled in one place: [`Server::bind`] opens the data directory and
//! restores every session, binds the metrics listener and the gRPC listener, and starts
//! serving ActionSpace (behind the optional bearer auth), grpc.health.v1 (always open)
//! and reflection (v1 and v1alpha), over optional TLS. `adaspace serve`, the integration tests and the
//! agent's embedded server all start it through this one entry point.
//!
//! Shutdown ([`Running::shutdown`]): health turns NOT_SERVING, the listener stops
//! accepting, open streams end with UNAVAILABLE, in-flight calls get the grace period to
//! finish, every worker finishes its current job and persists its session.

use std::{future::Future, io::Write, net::SocketAddr, path::PathBuf, sync::Arc, time::Duration};

use tokio::{net::TcpListener, sync::watch, task::JoinHandle};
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
    pub listen: SocketAddr,
    /// The Prometheus endpoint; `None` = off.
    pub metrics_listen: Option<SocketAddr>,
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
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            metrics_listen: None,
            data_dir: data_dir.into(),
            tls: None,
            auth_token: None,
            shutdown_grace: Duration::from_secs(1),
            limits: ServerLimits::default(),
            node_id: None,
        }
    }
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
    Store(#[from] StoreError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    #[error("binding --listen {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("TLS (--tls-cert/--tls-key): {0}")]
    Tls(tonic::transport::Error),
    #[error("reflection descriptor set: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("gRPC transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error("the gRPC server task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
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
        let metrics_addr = match cfg.metrics_listen {
            Some(addr) => {
                let bound = telemetry::serve_metrics(
                    addr,
                    registry.clone(),
                    &methods,
                    cfg.limits.max_batch,
                )
                .await?;
                tracing::info!(%bound, "metrics listening on http://{bound}/metrics");
                Some(bound)
            }
            None => None,
        };

        let listener = TcpListener::bind(cfg.listen)
            .await
            .map_err(|source| ServerError::Bind { addr: cfg.listen, source })?;
        let addr = listener
            .local_addr()
            .map_err(|source| ServerError::Bind { addr: cfg.listen, source })?;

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

        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = &cfg.tls {
            let identity = Identity::from_pem(&tls.cert_pem, &tls.key_pem);
            builder = builder
                .tls_config(ServerTlsConfig::new().identity(identity))
                .map_err(ServerError::Tls)?;
        }
        // Outermost, so auth refusals and unknown paths are counted too. Without a
        // recorder (metrics off) its counts go nowhere.
        let router = builder
            .layer(telemetry::rpc::RpcMetricsLayer::new(methods))
            .add_service(health_svc)
            .add_service(InterceptedService::new(reflection, auth.clone()))
            .add_service(InterceptedService::new(reflection_alpha, auth.clone()))
            .add_service(InterceptedService::new(api, auth));

        // Nagle would hold each small response for the peer's delayed ACK (~40 ms).
        let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
        let mut stop_accepting = drain_rx;
        let serving = tokio::spawn(router.serve_with_incoming_shutdown(incoming, async move {
            let _ = stop_accepting.wait_for(|d| *d).await;
        }));
        tracing::info!(%addr, tls = cfg.tls.is_some(), auth = cfg.auth_token.is_some(),
            node_id = cfg.node_id.as_ref().map_or("none", |n| n.as_str()), data_dir = %cfg.data_dir.display(), "serving");
        Ok(Running {
            addr,
            metrics_addr,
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
    addr: SocketAddr,
    metrics_addr: Option<SocketAddr>,
    registry: Arc<Registry>,
    health: HealthReporter,
    drain: watch::Sender<bool>,
    serving: JoinHandle<Result<(), tonic::transport::Error>>,
    grace: Duration,
}

impl Running {
    /// The bound gRPC address (the real port when the config asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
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
                self.registry.shutdown().await;
                return Ok(r??);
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
        self.registry.shutdown().await;
        tracing::info!("stopped");
        match ended {
            Some(r) => Ok(r??),
            None => Ok(()),
        }
    }
}

/// `adaspace serve`: binds, prints exactly `adaspace listening on ADDR` as the first
/// stdout line (the contract with tests and tools; logs go to stderr), serves until
/// `shutdown` completes, then drains and persists.
pub async fn serve(
    cfg: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServerError> {
    let running = Server::bind(cfg).await?;
    {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "adaspace listening on {}", running.addr());
        let _ = out.flush();
    }
    running.run_until(shutdown).await
}
