//! adaspace-agent: the bundled reference agent and simulators for adaspace.
//!
//! - [`env`]: cart-pole (1-D and 2-D) and MuJoCo-style inverted-pendulum simulators;
//! - [`simulate`]: replay an action sequence through a simulator and print the states.

pub mod env;
pub mod simulate;
