//! adaspace-agent: the bundled reference agent and simulators for adaspace.
//!
//! - [`env`](mod@env): cart-pole (1-D and 2-D) and MuJoCo-style inverted-pendulum simulators;
//! - [`simulate`]: replay an action sequence through a simulator and print the states;
//! - [`action_space`]: the K-nearest-actions seam to the adaspace server, and a local grid;
//! - [`grpc_space`]: that seam over the adaspace server's gRPC API (remote or embedded);
//! - [`ddpg`], [`replay`], [`noise`]: the DDPG learner on candle;
//! - [`agent`]: the Wolpertinger agent, its training loop and evaluation;
//! - [`progress`]: how a long run reports its progress (a bar on a terminal, lines otherwise);
//! - [`cli`]: the command-line options the agent's binary shares with the lab's.
//!
//! The experiments built on this (the thesis's uniform-vs-adaptive evaluation, the n-D
//! cart-pole composites, their tables and figures) are the `adaspace-lab` crate, which
//! depends on this one and never the reverse.

pub mod action_space;
pub mod agent;
pub mod cli;
pub mod ddpg;
pub mod env;
pub mod grpc_space;
pub mod noise;
pub mod progress;
pub mod replay;
pub mod simulate;
