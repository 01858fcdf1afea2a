//! adaspace-agent: the bundled reference agent and simulators for adaspace.
//!
//! - [`env`](mod@env): cart-pole (1-D and 2-D) and MuJoCo-style inverted-pendulum simulators;
//! - [`simulate`]: replay an action sequence through a simulator and print the states;
//! - [`action_space`]: the K-nearest-actions seam to the adaspace server, and a local grid;
//! - [`grpc_space`]: that seam over the adaspace server's gRPC API (remote or embedded);
//! - [`ddpg`], [`replay`], [`noise`]: the DDPG learner on candle;
//! - [`agent`]: the Wolpertinger agent, its training loop and evaluation;
//! - [`multi`]: issue 13's n-D cart-pole experiment with a composite of 1-D agents;
//! - [`multi_train`]: that composite trained in the n-D task, adapting during training or not;
//! - [`experiment`]: the thesis's uniform-vs-adaptive evaluation (5.2.1), tables and figures.

pub mod action_space;
pub mod agent;
pub mod ddpg;
pub mod env;
pub mod experiment;
pub mod grpc_space;
pub mod multi;
pub mod multi_train;
pub mod noise;
pub mod replay;
pub mod simulate;
