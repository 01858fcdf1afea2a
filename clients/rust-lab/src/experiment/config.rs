//! What one experiment run is configured with: the grid, the training and evaluation
//! budgets, the adaptive session's settings. Every part of the experiment reads it and it
//! imports none of them.

use std::path::PathBuf;

use adaspace_agent::ddpg::DdpgConfig;
use adaspace_agent::env::{EnvKind, EnvOptions};
use adaspace_proto::v1 as pb;

/// Everything one experiment run needs.
#[derive(Debug, Clone)]
pub struct ExperimentConfig {
    pub env: EnvKind,
    /// The reward is forced to precision: the experiment measures precision.
    pub env_options: EnvOptions,
    pub sizes: Vec<u64>,
    pub k_ratios: Vec<f64>,
    pub seeds: u64,
    pub ddpg: DdpgConfig,
    pub train_steps: usize,
    pub warmup_steps: usize,
    pub train_every: usize,
    pub batch_size: usize,
    /// Greedy evaluation of 3 episodes every this many training steps, keeping the best
    /// networks for the experiment (as `train` does); 0 = evaluate the last networks.
    /// DDPG's returns are not monotone in training time, so the best checkpoint is the
    /// better-trained agent for the same budget.
    pub train_eval_every: usize,
    /// Train each seed's agent once, on a uniform set of this size (K = ⌊0.1 × size⌋),
    /// and evaluate that one agent over the whole grid; `None` trains one agent per
    /// (size, K ratio, seed) on the set it is evaluated on. One agent per seed makes the
    /// cells of a seed differ only in the evaluation set, so sizes compare paired.
    pub train_size: Option<u64>,
    /// Trained agents (checkpoints from `train`) to evaluate instead of training: the
    /// i-th is seed i, and `seeds` must equal their number.
    pub checkpoints: Vec<PathBuf>,
    /// How the adaptive evaluation picks the critic's candidates: the K nearest (the
    /// thesis), or by the reach the K nearest have on the uniform set.
    pub adaptive_neighbours: NeighbourRule,
    /// Fraction of the adaptive session's samples drawn uniformly over the box
    /// ([`GrpcActionSpace::set_coverage`]); 0 = only the agent's proto-actions (thesis).
    ///
    /// [`GrpcActionSpace::set_coverage`]: adaspace_agent::grpc_space::GrpcActionSpace::set_coverage
    pub coverage: f64,
    /// The server-side settings of the adaptive session (floor, held-out validation,
    /// expansion); unset fields keep the server's defaults.
    pub policy: PolicyOptions,
    /// Environment steps of each evaluation (episodes restart within the budget).
    pub eval_steps: usize,
    /// Proto-actions between adaptations in the adaptive evaluation.
    pub adapt_every: usize,
    /// The adaptive session schedules its own adaptations (the scheduled mode, a check
    /// every `adapt_every / 4` proto-actions) instead of adapting every `adapt_every`.
    pub scheduled: bool,
    /// A running server; `None` starts one in-process (the `embedded` feature).
    pub server: Option<String>,
    pub out: PathBuf,
    pub progress: bool,
}

/// The server-side adaptation settings an adaptive session pins (`AdaptationPolicy`'s
/// `min_level`, `holdout_fraction`, `expansion`); unset = the server's defaults.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolicyOptions {
    /// The coverage floor: no cell at a level <= this is pruned; 0 = none.
    pub min_level: u32,
    /// Held-out validation fraction; `None` = the server's default (0.2), 0 = off.
    pub holdout_fraction: Option<f64>,
    /// The `Expansion` enum value; `None` = the server's default (demand).
    pub expansion: Option<pb::adaptation_policy::Expansion>,
}

impl PolicyOptions {
    /// Writes the set options into `policy`.
    pub fn apply(&self, policy: &mut pb::AdaptationPolicy) {
        policy.min_level = self.min_level;
        policy.holdout_fraction = self.holdout_fraction;
        if let Some(e) = self.expansion {
            policy.expansion = e as i32;
        }
    }
}

/// Which candidates the critic scores in the adaptive evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NeighbourRule {
    /// The K nearest, as on the uniform set (the thesis).
    #[default]
    Nearest,
    /// The K nearest plus every point within the distance the K-th nearest has on the
    /// uniform set of the same size (from the box's centre), at most 4K in all
    /// ([`RadiusNeighbours`](adaspace_agent::agent::RadiusNeighbours)).
    UniformReach,
}

/// K ratio of the shared training run ([`ExperimentConfig::train_size`]).
pub const SHARED_TRAIN_K_RATIO: f64 = 0.1;
