//! adaspace-server: the gRPC server as a library, over the pure core (`adaspace-core`),
//! the session engine (`adaspace-session`), the session file (`adaspace-store`) and the
//! generated API (`adaspace-proto`). It has no command line: `adaspace serve` (the root
//! package) parses its flags into a [`server::ServerConfig`], and the reference agent's
//! `embedded` feature builds one in code.
//!
//! Module map (see ARCHITECTURE.md for the invariants):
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

pub mod grpc;
pub mod limits;
pub mod metric;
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
