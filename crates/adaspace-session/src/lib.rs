//! One adaspace session, without a runtime: what the server's sessions and the embedded
//! Python mode both are, written once.
//!
//! - [`SessionState`]: the spec, the published [`PointSet`] behind an `ArcSwap`, the
//!   policy, the sample buffer, the recent-distance window and the counters. The hot
//!   path ([`SessionState::answer`], [`SessionState::record`]) reads the set through a
//!   guard and records without waiting: it never takes a lock a worker holds.
//! - [`Adapter`]: the one owner of the session's tree. Synchronously it brings the
//!   tree's rules in line with the policy, runs an adaptation round, applies the swap
//!   rule, persists through its [`Host`], and publishes the next set (durable before
//!   visible); the host hears what was published.
//! - [`SampleBuffer`], [`RecentDistances`], the swap rule ([`decide_swap`]) and the
//!   scheduled mode's signal ([`ScheduleDecision`]): the runtime pieces around the
//!   core's algorithm.
//!
//! No tokio, no transport, no CLI, no metrics crate (`tests/architecture.rs` checks):
//! the server wraps an adapter in its tokio worker and reports metrics from the
//! [`Host`] calls; the embedded mode runs one on a plain thread.
//!
//! [`PointSet`]: adaspace_core::PointSet

mod adapter;
mod answer;
mod buffer;
mod recent;
mod refined;
mod schedule;
mod state;
mod swap;

pub use adapter::{AdaptError, AdaptReport, AdaptStop, Adapter, Host, Published, SwapCause};
pub use answer::{nearest, Answer};
pub use buffer::SampleBuffer;
pub use recent::{DistanceMedians, RecentDistances};
pub use schedule::{ScheduleDecision, ScheduleView, ERROR_RISE_Z, REACH_COLLAPSE};
pub use state::{Recorded, SessionState, StatsView};
pub use swap::{best_mean_error, decide_swap, key_diff, SwapDecision};

/// Milliseconds since the Unix epoch: the session's creation and swap times.
pub fn now_ms() -> u64 {
    use std::time::{SystemTime, UNIX_EPOCH};
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}
