//! adaspace: an adaptive discrete action space for reinforcement-learning agents.
//!
//! Module map (see ARCHITECTURE.md for the invariants):
//! - [`space`]: the pure core: bounds, error functions, the adaptive tree, the adapt
//!   driver, point sets with exact K-NN, uniform baselines.
//! - [`samples`]: CSV sample files for the `adapt` command.
//! - [`adapt_cmd`]: `adaspace adapt`, offline adaptation of a sample file.
//! - [`plot`]: figures for `adaspace adapt --plot`.
//! - [`proto`]: generated protobuf/gRPC types.

pub mod adapt_cmd;
pub mod plot;
pub mod proto;
pub mod samples;
pub mod space;
