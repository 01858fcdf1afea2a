//! `adaspace health`: a gRPC health probe (grpc.health.v1) in the same binary, so a
//! container needs no extra probe tool. Exit status 0 only when the service answers
//! SERVING; the Dockerfile's HEALTHCHECK and scripts use it.

use std::time::Duration;

use clap::Args;
use tonic::transport::Endpoint;
use tonic_health::pb::{
    health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest,
};

/// `adaspace health`: ask a server whether it is serving.
#[derive(Debug, Clone, Args)]
pub struct HealthArgs {
    /// The server to ask: http://HOST:PORT or unix:PATH (no TLS: the probe runs beside
    /// the server, as a container's HEALTHCHECK does).
    #[arg(long, env = "ADASPACE_HEALTH_TARGET", default_value = "http://127.0.0.1:50051")]
    pub target: String,
    /// The service to ask about; empty = the server as a whole.
    #[arg(long, default_value = "")]
    pub service: String,
    /// Seconds to wait for the answer, connecting included.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_secs: f64,
}

/// Why the probe did not see SERVING.
#[derive(Debug, thiserror::Error)]
pub enum HealthError {
    #[error("--target {target}: not a valid endpoint: {source}")]
    Target { target: String, source: tonic::transport::Error },
    #[error("--timeout-secs must be in (0, 3600], got {0}")]
    Timeout(f64),
    #[error("{target}: cannot connect: {source}")]
    Connect { target: String, source: tonic::transport::Error },
    #[error("{target}: health check failed: {code:?}: {message}")]
    Rpc { target: String, code: tonic::Code, message: String },
    #[error("{target}: service {service:?} is {status}")]
    NotServing { target: String, service: String, status: &'static str },
}

/// Asks once; `Ok` only for SERVING.
pub async fn probe(args: &HealthArgs) -> Result<(), HealthError> {
    if !(args.timeout_secs > 0.0 && args.timeout_secs <= 3600.0) {
        return Err(HealthError::Timeout(args.timeout_secs));
    }
    let timeout = Duration::from_secs_f64(args.timeout_secs);
    let target = args.target.clone();
    let endpoint = Endpoint::from_shared(target.clone())
        .map_err(|source| HealthError::Target { target: target.clone(), source })?
        .connect_timeout(timeout)
        .timeout(timeout);
    let channel = endpoint
        .connect()
        .await
        .map_err(|source| HealthError::Connect { target: target.clone(), source })?;
    let answer = HealthClient::new(channel)
        .check(HealthCheckRequest { service: args.service.clone() })
        .await
        .map_err(|s| HealthError::Rpc {
            target: target.clone(),
            code: s.code(),
            message: s.message().to_owned(),
        })?
        .into_inner();
    match ServingStatus::try_from(answer.status) {
        Ok(ServingStatus::Serving) => Ok(()),
        other => Err(HealthError::NotServing {
            target,
            service: args.service.clone(),
            status: other.map_or("an unknown status", |s| s.as_str_name()),
        }),
    }
}
