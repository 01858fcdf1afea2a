//! The thesis's experiment (5.2.1): does adapting the action set during evaluation make
//! the *same* trained agent more precise than the uniform set of the same size?
//!
//! Per (size, K ratio, seed): take a Wolpertinger agent trained on a uniform adaspace
//! session (adaptation off) with the ordinary [`train`] loop (one per cell, one per seed
//! with [`ExperimentConfig::train_size`], or given as checkpoints), then evaluate those
//! networks twice for the same number of environment steps from the same episode seeds,
//! without exploration noise and with the precision reward:
//!
//! - (a) on the uniform set it was trained on;
//! - (b) on a fresh session of the same size in manual mode, calling
//!   [`GrpcActionSpace::adapt_now`] every `adapt_every` proto-actions. Adapting from the
//!   client (not the server's auto mode) makes the adaptation step indices exact.
//!
//! Until the first adaptation both runs see identical sets, so they are identical step
//! for step; the comparison is only meaningful after it, which is why the ratios are
//! defined on steps from the first adaptation on:
//!
//! - *average* ratio: adaptive mean / uniform mean over steps `a₁..T`;
//! - *best* ratio: the best of the per-window ratios over the windows between
//!   consecutive adaptations (`[aᵢ, aᵢ₊₁)`, last one to `T`), best meaning highest for
//!   reward and lowest for |θ| (the thesis reported both).
//!
//! Aggregates over seeds carry a 95% confidence interval from Student's t (none with
//! one seed: one run says nothing about its spread).
//!
//! The parts: `protocol.rs` runs a cell's two evaluations, `statistics.rs` turns them
//! into ratios and intervals, `output.rs` writes the tables and `figures.rs` draws them;
//! this module holds the configuration, the errors and the entry point [`run_experiment`].
//!
//! [`train`]: crate::agent::train
//! [`GrpcActionSpace::adapt_now`]: crate::grpc_space::GrpcActionSpace::adapt_now

pub mod composites;
mod figures;
pub mod multi_report;
mod output;
mod protocol;
mod statistics;

use std::path::PathBuf;

use adaspace_proto::v1 as pb;
use indicatif::{ProgressBar, ProgressStyle};

pub use output::results_csv_header;
pub use protocol::{evaluate_trace, Adaptation, EpisodeStat, EvalTrace, RunResult};
pub use statistics::{
    mean_ci, ratios, size_comparisons, t_quantile_975, CellSummary, Ratios, SizeComparison,
};

use crate::action_space::ActionSpaceError;
use crate::agent::AgentError;
use crate::ddpg::{DdpgConfig, DdpgError};
use crate::env::{EnvKind, EnvOptions, RewardKind};
use statistics::mean;

/// Why an experiment stopped. A failed run names its grid cell.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{0}")]
    Config(String),
    #[error("{path}: {cause}")]
    Create { path: PathBuf, cause: std::io::Error },
    #[error("writing results: {0}")]
    Write(std::io::Error),
    #[error("writing {path}: {cause}")]
    Csv { path: PathBuf, cause: csv::Error },
    #[error("writing results.json: {0}")]
    Json(serde_json::Error),
    #[error("drawing {path}: {reason}")]
    Draw { path: PathBuf, reason: String },
    #[error("reading {path}: {reason}")]
    Results { path: PathBuf, reason: String },
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Networks(#[from] DdpgError),
    #[error(transparent)]
    ActionSpace(#[from] ActionSpaceError),
    #[error("size {size}, K ratio {k_ratio}, seed {seed}: {cause}")]
    Run { size: u64, k_ratio: f64, seed: u64, cause: Box<ExperimentError> },
}

// By hand, not `#[from]`: the messages hold the cause; a `source()` too would print it
// twice wherever the chain is printed.
impl From<std::io::Error> for ExperimentError {
    fn from(e: std::io::Error) -> Self {
        Self::Write(e)
    }
}

impl From<serde_json::Error> for ExperimentError {
    fn from(e: serde_json::Error) -> Self {
        Self::Json(e)
    }
}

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
    /// [`GrpcActionSpace::set_coverage`]: crate::grpc_space::GrpcActionSpace::set_coverage
    pub coverage: f64,
    /// The server-side settings of the adaptive session (floor, held-out validation,
    /// expansion); unset fields keep the server's defaults.
    pub policy: PolicyOptions,
    /// Environment steps of each evaluation (episodes restart within the budget).
    pub eval_steps: usize,
    /// Proto-actions between adaptations in the adaptive evaluation.
    pub adapt_every: usize,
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
    /// ([`RadiusNeighbours`](crate::agent::RadiusNeighbours)).
    UniformReach,
}

/// K ratio of the shared training run ([`ExperimentConfig::train_size`]).
pub const SHARED_TRAIN_K_RATIO: f64 = 0.1;

/// What an experiment produced.
#[derive(Debug)]
pub struct ExperimentOutput {
    pub runs: Vec<RunResult>,
    pub cells: Vec<CellSummary>,
}

/// Runs the whole grid and writes `results.csv`, `results.json`, `runs.csv`,
/// `episodes.csv` and the figures to `cfg.out`.
pub fn run_experiment(cfg: &ExperimentConfig) -> Result<ExperimentOutput, ExperimentError> {
    check(cfg)?;
    let opts = EnvOptions { reward: RewardKind::Precision, ..cfg.env_options.clone() };
    std::fs::create_dir_all(cfg.out.join("figures"))
        .map_err(|source| ExperimentError::Create { path: cfg.out.clone(), cause: source })?;
    let total = cfg.sizes.len() * cfg.k_ratios.len() * cfg.seeds as usize;
    let bar = progress_bar(cfg.progress, total as u64);
    let mut runs = Vec::with_capacity(total);
    let agents_dir = cfg.out.join("agents");
    for seed in 0..cfg.seeds {
        // With a shared training size, this seed's one agent (saved for later use).
        let shared = match (cfg.checkpoints.get(seed as usize), cfg.train_size) {
            (Some(path), _) => Some(protocol::load_agent(cfg, &opts, path, seed)?),
            (None, Some(size)) => {
                bar.set_message(format!("training seed {seed} on {size} points"));
                let trained = protocol::train_agent(cfg, &opts, size, SHARED_TRAIN_K_RATIO, seed)
                    .map_err(|e| ExperimentError::Run {
                    size,
                    k_ratio: SHARED_TRAIN_K_RATIO,
                    seed,
                    cause: Box::new(e),
                })?;
                std::fs::create_dir_all(&agents_dir).map_err(|source| ExperimentError::Create {
                    path: agents_dir.clone(),
                    cause: source,
                })?;
                trained.ddpg.save(&agents_dir.join(format!("seed{seed}.safetensors")))?;
                Some(trained)
            }
            (None, None) => None,
        };
        for &size in &cfg.sizes {
            for &k_ratio in &cfg.k_ratios {
                bar.set_message(format!("size {size} K ratio {k_ratio} seed {seed}"));
                let run = (|| {
                    let own;
                    let trained = match &shared {
                        Some(t) => t,
                        None => {
                            own = protocol::train_agent(cfg, &opts, size, k_ratio, seed)?;
                            &own
                        }
                    };
                    protocol::evaluate_pair(cfg, &opts, trained, size, k_ratio, seed)
                })()
                .map_err(|e| ExperimentError::Run {
                    size,
                    k_ratio,
                    seed,
                    cause: Box::new(e),
                })?;
                // A hidden bar drops println; --quiet still reports each run.
                let line = format!(
                    "size {size} K ratio {k_ratio} seed {seed}: mean |theta| uniform {:.5} adaptive {:.5}, ratio after first adaptation {:.3}",
                    mean(&run.uniform.tilts),
                    mean(&run.adaptive.tilts),
                    run.tilt.average
                );
                if cfg.progress {
                    bar.println(line);
                } else {
                    eprintln!("{line}");
                }
                figures::reward_figure(&cfg.out.join("figures"), &run)?;
                figures::distribution_figure(
                    &cfg.out.join("figures"),
                    &run,
                    figures::action_axis(cfg.env),
                )?;
                runs.push(run);
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    let cells = CellSummary::grid(&cfg.sizes, &cfg.k_ratios, &runs);
    output::write_outputs(cfg, &opts, &runs, &cells)?;
    figures::ratio_figure(&cfg.out.join("figures").join("ratio_vs_size.png"), &cells)?;
    figures::ratio_figure(&cfg.out.join("figures").join("ratio_vs_size.svg"), &cells)?;
    Ok(ExperimentOutput { runs, cells })
}

/// Redraws a finished experiment's grid figures (`figures/ratio_vs_size.{png,svg}`) from
/// the `results.csv` in `dir`, without re-running anything; returns the files written.
/// The per-run figures (`reward_*`, `distribution_*`) need the step-by-step traces,
/// which the experiment does not keep: only a re-run draws those.
pub fn redraw_figures(dir: &std::path::Path) -> Result<Vec<PathBuf>, ExperimentError> {
    let cells = output::read_results_csv(&dir.join("results.csv"))?;
    let figures = dir.join("figures");
    std::fs::create_dir_all(&figures)
        .map_err(|source| ExperimentError::Create { path: figures.clone(), cause: source })?;
    let paths = [figures.join("ratio_vs_size.png"), figures.join("ratio_vs_size.svg")];
    for path in &paths {
        figures::ratio_figure(path, &cells)?;
    }
    Ok(paths.to_vec())
}

/// Refuses a configuration that cannot produce a comparison, before any work: an empty
/// grid, for one, would only fail at the figures after every run.
fn check(cfg: &ExperimentConfig) -> Result<(), ExperimentError> {
    if cfg.sizes.is_empty() || cfg.k_ratios.is_empty() || cfg.seeds == 0 {
        return Err(ExperimentError::Config(
            "need at least one size, one K ratio and one seed".into(),
        ));
    }
    if !cfg.checkpoints.is_empty() && cfg.checkpoints.len() as u64 != cfg.seeds {
        return Err(ExperimentError::Config(format!(
            "{} checkpoints for {} seeds: each checkpoint is one seed",
            cfg.checkpoints.len(),
            cfg.seeds
        )));
    }
    if !(0.0..=0.9).contains(&cfg.coverage) {
        return Err(ExperimentError::Config(format!(
            "coverage must be in [0, 0.9], got {}",
            cfg.coverage
        )));
    }
    if !(cfg.k_ratios.iter().all(|&r| r > 0.0 && r <= 1.0)) {
        return Err(ExperimentError::Config(format!(
            "K ratios must be in (0, 1]: {:?}",
            cfg.k_ratios
        )));
    }
    if !(cfg.adapt_every > 0 && cfg.eval_steps > cfg.adapt_every) {
        return Err(ExperimentError::Config(format!(
            "the evaluation ({} steps) must be longer than --adapt-every ({}), or nothing adapts",
            cfg.eval_steps, cfg.adapt_every
        )));
    }
    Ok(())
}

fn progress_bar(shown: bool, runs: u64) -> ProgressBar {
    if !shown {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(runs);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
}
