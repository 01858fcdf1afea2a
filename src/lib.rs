//! adaspace: an adaptive discrete action space for reinforcement-learning agents.
//!
//! Module map (see ARCHITECTURE.md for the invariants):
//! - [`space`]: the pure core: bounds, error functions, the adaptive tree, the adapt
//!   driver, point sets with exact K-NN, uniform baselines.
//! - [`samples`]: CSV sample files for the `adapt` command.
//! - [`proto`]: generated protobuf/gRPC types.

pub mod proto;
pub mod samples;
pub mod space;
