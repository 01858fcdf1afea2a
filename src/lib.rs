//! adaspace: the server and command line over the pure core (`adaspace-core`) and the
//! generated API (`adaspace-proto`).
//!
//! Module map (see ARCHITECTURE.md for the invariants):
//! - [`adapt_cmd`]: `adaspace adapt`, offline adaptation of a sample file.
//! - [`plot`]: figures for `adaspace adapt --plot` (the default `plot` feature).
//! - [`config`]: `adaspace serve` flags and `ADASPACE_*` variables, validated once.
//! - [`health`]: `adaspace health`, the gRPC health probe.
//! - [`drain`]: `adaspace drain`, moving every session of a replica to another.
//! - [`limits`]: `ServerLimits`, every size limit a request is checked against.
//! - [`telemetry`]: tracing subscriber, metric names, the Prometheus endpoint.
//! - [`session`]: sessions (spec, current point set behind arc-swap, sample buffer,
//!   policy, counters), the registry, one adaptation worker per session.
//! - [`store`]: the versioned snapshot format, atomic writes, restore, quarantine.
//! - [`grpc`]: the ActionSpace service, proto/domain conversion with all request
//!   validation, the error-to-status map, bearer auth.
//! - [`server`]: `Server::bind`, the one entry point: listeners, health, reflection, TLS,
//!   graceful shutdown.
//! - [`loadtest`]: `adaspace loadtest`, the load generator and latency report.

pub mod adapt_cmd;
pub mod config;
pub mod drain;
pub mod grpc;
pub mod health;
pub mod limits;
pub mod loadtest;
#[cfg(feature = "plot")]
pub mod plot;
pub mod server;
pub mod session;
pub mod store;
pub mod telemetry;

#[cfg(test)]
mod fuzz_tests;
#[cfg(test)]
mod model_tests;
