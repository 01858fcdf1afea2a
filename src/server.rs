//! `adaspace serve`: assembles the server and runs it until a shutdown signal.
//!
//! Start: open the data directory and restore every session, bind the metrics listener,
//! bind the gRPC listener and print exactly `adaspace listening on ADDR` as the first
//! stdout line (logs go to stderr), then serve ActionSpace (behind the optional bearer
//! auth), grpc.health.v1 (always open) and reflection v1, over optional TLS.
//!
//! Shutdown: health turns NOT_SERVING, the listener stops accepting, open streams end
//! with UNAVAILABLE, in-flight calls get the grace period to finish, every worker
//! finishes its current job and persists its session, and `serve` returns `Ok`.

use std::{future::Future, io::Write, net::SocketAddr};

use tokio::{net::TcpListener, sync::watch};
use tonic::{
    service::interceptor::InterceptedService,
    transport::{server::TcpIncoming, Identity, Server, ServerTlsConfig},
};
use tonic_health::ServingStatus;

use crate::{
    config::Config,
    grpc::{auth::BearerAuth, Service},
    session::Registry,
    store::{Store, StoreError},
    telemetry::{self, TelemetryError},
};
use adaspace_proto::{v1::action_space_server::ActionSpaceServer, FILE_DESCRIPTOR_SET};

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

/// Runs the server until `shutdown` completes, then drains and persists.
pub async fn serve(cfg: Config, shutdown: impl Future<Output = ()>) -> Result<(), ServerError> {
    let store = Store::open(&cfg.data_dir)?;
    let registry = Registry::restore(store, cfg.limits)?;

    if let Some(addr) = cfg.metrics_listen {
        let bound = telemetry::serve_metrics(addr).await?;
        tracing::info!(%bound, "metrics listening on http://{bound}/metrics");
    }

    let listener = TcpListener::bind(cfg.listen)
        .await
        .map_err(|source| ServerError::Bind { addr: cfg.listen, source })?;
    let addr =
        listener.local_addr().map_err(|source| ServerError::Bind { addr: cfg.listen, source })?;

    let (health, health_svc) = tonic_health::server::health_reporter();
    health.set_serving::<ActionSpaceServer<Service>>().await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;

    let (drain_tx, drain_rx) = watch::channel(false);
    let service = Service::new(registry.clone(), drain_rx.clone());
    let max = cfg.limits.max_message_bytes;
    let api = ActionSpaceServer::new(service)
        .max_decoding_message_size(max)
        .max_encoding_message_size(max);
    let auth = BearerAuth::new(cfg.auth_token.as_deref());

    let mut builder = Server::builder();
    if let Some(tls) = &cfg.tls {
        let identity = Identity::from_pem(&tls.cert_pem, &tls.key_pem);
        builder = builder
            .tls_config(ServerTlsConfig::new().identity(identity))
            .map_err(ServerError::Tls)?;
    }
    let router = builder
        .add_service(health_svc)
        .add_service(InterceptedService::new(reflection, auth.clone()))
        .add_service(InterceptedService::new(api, auth));

    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    let mut stop_accepting = drain_rx.clone();
    let serving = router.serve_with_incoming_shutdown(incoming, async move {
        let _ = stop_accepting.wait_for(|d| *d).await;
    });
    tokio::pin!(serving);

    // The contract with tests and tools: this exact line, first, on stdout.
    {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "adaspace listening on {addr}");
        let _ = out.flush();
    }
    tracing::info!(%addr, tls = cfg.tls.is_some(), auth = cfg.auth_token.is_some(),
        data_dir = %cfg.data_dir.display(), "serving");

    tokio::pin!(shutdown);
    tokio::select! {
        r = &mut serving => {
            // The transport ended on its own: still persist what we have.
            registry.shutdown().await;
            return r.map_err(Into::into);
        }
        () = &mut shutdown => {}
    }

    tracing::info!(grace = ?cfg.shutdown_grace, "draining");
    health.set_service_status("", ServingStatus::NotServing).await;
    health.set_not_serving::<ActionSpaceServer<Service>>().await;
    let _ = drain_tx.send(true);
    match tokio::time::timeout(cfg.shutdown_grace, &mut serving).await {
        Ok(r) => r?,
        Err(_) => tracing::warn!("grace period over; closing the remaining connections"),
    }
    registry.shutdown().await;
    tracing::info!("stopped");
    Ok(())
}
