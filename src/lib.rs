//! adaspace: the command line over the server library (`adaspace-server`), the pure core
//! (`adaspace-core`) and the generated API (`adaspace-proto`). Nothing here is linked by
//! the server library or by the agent's embedded server: clap stays in this package.
//!
//! Module map (see ARCHITECTURE.md for the invariants):
//! - [`adapt_cmd`]: `adaspace adapt`, offline adaptation of a sample file.
//! - [`plot`]: figures for `adaspace adapt --plot` (the default `plot` feature).
//! - [`config`]: `adaspace serve` flags and `ADASPACE_*` variables, validated once into
//!   the server library's `ServerConfig`.
//! - [`dial`]: how `health`, `drain` and `loadtest` reach a server (targets, TLS, token).
//! - [`health`]: `adaspace health`, the gRPC health probe.
//! - [`drain`]: `adaspace drain`, moving every session of a replica to another.
//! - [`loadtest`]: `adaspace loadtest`, the load generator and latency report.

pub mod adapt_cmd;
pub mod config;
pub mod dial;
pub mod drain;
pub mod health;
pub mod loadtest;
#[cfg(feature = "plot")]
pub mod plot;
