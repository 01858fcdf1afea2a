//! `adaspace health`: a gRPC health probe (grpc.health.v1) in the same binary, so a
//! container needs no extra probe tool. Exit status 0 only when the service answers
//! SERVING; the Dockerfile's HEALTHCHECK and scripts use it.

use std::time::Duration;

use clap::Args;
use tonic_health::pb::{
    health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest,
};

use crate::dial::{DialArgs, DialError, Dialer};

/// `adaspace health`: ask a server whether it is serving.
#[derive(Debug, Clone, Args)]
pub struct HealthArgs {
    /// The server to ask: HOST:PORT, http://HOST:PORT, https://HOST:PORT or unix:PATH
    /// (see --tls-ca for TLS).
    #[arg(long, env = "ADASPACE_HEALTH_TARGET", default_value = "http://127.0.0.1:50051")]
    pub target: String,
    #[command(flatten)]
    pub dial: DialArgs,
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
    #[error("--timeout-secs must be in (0, 3600], got {0}")]
    Timeout(f64),
    #[error(transparent)]
    Dial(#[from] DialError),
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
    let mut dialer = Dialer::new(&target, &args.dial)?;
    dialer.endpoint = dialer.endpoint.timeout(timeout);
    let channel = dialer.connect(Some(timeout)).await?;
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
