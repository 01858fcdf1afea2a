//! adaspace: the server and command line over the pure core (`adaspace-core`) and the
//! generated API (`adaspace-proto`).
//!
//! Module map (see ARCHITECTURE.md for the invariants):
//! - [`adapt_cmd`]: `adaspace adapt`, offline adaptation of a sample file.
//! - [`plot`]: figures for `adaspace adapt --plot` (the default `plot` feature).
//! - [`config`]: `adaspace serve` flags and `ADASPACE_*` variables, validated once.
//! - [`dial`]: how `health`, `drain` and `loadtest` reach a server (targets, TLS, token).
//! - [`health`]: `adaspace health`, the gRPC health probe.
//! - [`drain`]: `adaspace drain`, moving every session of a replica to another.
//! - [`limits`]: `ServerLimits`, every size limit a request is checked against.
//! - [`metric`]: every metric name (a leaf module: it imports nothing).
//! - [`telemetry`]: tracing subscriber, the Prometheus endpoint (per-session gauges
//!   through [`telemetry::SessionList`], which the session registry implements).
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
pub mod dial;
pub mod drain;
pub mod grpc;
pub mod health;
pub mod limits;
pub mod loadtest;
pub mod metric;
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

/// An error and its causes in one line (`a: b: c`), for errors whose own message is
/// terse and whose detail is in their `source()` chain (tonic's transport errors say
/// "transport error" and keep the OS error below). The error types of this tree carry
/// their cause in their message and return no `source()` of their own, so nothing is
/// printed twice whether one prints the message alone or walks the chain (`{e:#}`).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        let more = cause.to_string();
        // Some errors repeat their cause in their own message: say it once.
        if !text.ends_with(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        next = cause.source();
    }
    text
}
