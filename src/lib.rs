//! adaspace: an adaptive discrete action space for reinforcement-learning agents.
//!
//! Module map (see ARCHITECTURE.md for the invariants):
//! - [`space`]: the pure core: bounds, error functions, the adaptive tree, the adapt
//!   driver, point sets with exact K-NN, uniform baselines.
//! - [`samples`]: CSV sample files for the `adapt` command.
//! - [`adapt_cmd`]: `adaspace adapt`, offline adaptation of a sample file.
//! - [`plot`]: figures for `adaspace adapt --plot`.
//! - [`proto`]: generated protobuf/gRPC types.
//! - [`config`]: `adaspace serve` flags and `ADASPACE_*` variables, validated once.
//! - [`telemetry`]: tracing subscriber, metric names, the Prometheus endpoint.
//! - [`session`]: sessions (spec, current point set behind arc-swap, sample buffer,
//!   policy, counters), the registry, one adaptation worker per session.
//! - [`store`]: the versioned snapshot format, atomic writes, restore, quarantine.
//! - [`grpc`]: the ActionSpace service, proto/domain conversion with all request
//!   validation, the error-to-status map, bearer auth.
//! - [`server`]: `adaspace serve`: listeners, health, reflection, TLS, graceful shutdown.
//! - [`loadtest`]: `adaspace loadtest`, the load generator and latency report.

pub mod adapt_cmd;
pub mod config;
pub mod grpc;
pub mod loadtest;
pub mod plot;
pub mod proto;
pub mod samples;
pub mod server;
pub mod session;
pub mod space;
pub mod store;
pub mod telemetry;
