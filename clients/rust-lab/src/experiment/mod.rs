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
//! The parts, each importing only those before it: `statistics.rs` (ratios and
//! intervals on plain numbers), `protocol.rs` (a cell's two evaluations), `summary.rs`
//! (the runs over seeds per cell), `output.rs` writes the tables and `figures.rs` draws them;
//! `config.rs` holds
//! the configuration every part reads, and this module the entry point [`run_experiment`].
//!
//! [`train`]: adaspace_agent::agent::train
//! [`GrpcActionSpace::adapt_now`]: adaspace_agent::grpc_space::GrpcActionSpace::adapt_now

pub mod composites;
mod config;
pub(crate) mod figures;
pub mod multi_report;
mod output;
mod protocol;
mod statistics;
mod summary;

use std::path::PathBuf;

pub use config::{ExperimentConfig, NeighbourRule, PolicyOptions, SHARED_TRAIN_K_RATIO};
pub use output::results_csv_header;
pub use protocol::{evaluate_trace, Adaptation, EpisodeStat, EvalTrace, RunResult};
pub use statistics::{geometric_ci, mean_ci, ratios, t_quantile_975, Ratios};
pub use summary::{
    log_ratio_cells, size_comparisons, CellSummary, LogRatioCell, RunRatios, SizeComparison,
};

use crate::LabError;
use adaspace_agent::env::{EnvOptions, RewardKind};
use adaspace_agent::progress::Progress;
use statistics::mean;

/// What an experiment produced.
#[derive(Debug)]
pub struct ExperimentOutput {
    pub runs: Vec<RunResult>,
    pub cells: Vec<CellSummary>,
}

/// Runs the whole grid and writes `results.csv`, `results.json`, `runs.csv`,
/// `episodes.csv` and the figures to `cfg.out`.
pub fn run_experiment(cfg: &ExperimentConfig) -> Result<ExperimentOutput, LabError> {
    check(cfg)?;
    let opts = EnvOptions { reward: RewardKind::Precision, ..cfg.env_options.clone() };
    std::fs::create_dir_all(cfg.out.join("figures"))
        .map_err(|source| LabError::Io { path: cfg.out.clone(), cause: source })?;
    let total = cfg.sizes.len() * cfg.k_ratios.len() * cfg.seeds as usize;
    let mut bar = Progress::new(total as u64, "runs", cfg.progress);
    let mut runs = Vec::with_capacity(total);
    let agents_dir = cfg.out.join("agents");
    for seed in 0..cfg.seeds {
        // With a shared training size, this seed's one agent (saved for later use).
        let shared = match (cfg.checkpoints.get(seed as usize), cfg.train_size) {
            (Some(path), _) => Some(protocol::load_agent(cfg, &opts, path, seed)?),
            (None, Some(size)) => {
                bar.set_message(format!("training seed {seed} on {size} points"));
                let trained = protocol::train_agent(cfg, &opts, size, SHARED_TRAIN_K_RATIO, seed)
                    .map_err(|e| LabError::Cell {
                    size,
                    k_ratio: SHARED_TRAIN_K_RATIO,
                    seed,
                    cause: Box::new(e),
                })?;
                std::fs::create_dir_all(&agents_dir)
                    .map_err(|source| LabError::Io { path: agents_dir.clone(), cause: source })?;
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
                .map_err(|e| LabError::Cell {
                    size,
                    k_ratio,
                    seed,
                    cause: Box::new(e),
                })?;
                let line = format!(
                    "size {size} K ratio {k_ratio} seed {seed}: mean |theta| uniform {:.5} adaptive {:.5}, ratio after first adaptation {:.3}",
                    mean(&run.uniform.tilts),
                    mean(&run.adaptive.tilts),
                    run.tilt.average
                );
                bar.println(&line);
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
    bar.finish();
    let cells = CellSummary::grid(&cfg.sizes, &cfg.k_ratios, &runs);
    output::write_outputs(cfg, &opts, &runs, &cells)?;
    let ratios: Vec<RunRatios> = runs.iter().map(RunRatios::from).collect();
    let ratio_cells = log_ratio_cells(&ratios);
    for name in ["ratio_vs_size.png", "ratio_vs_size.svg"] {
        figures::ratio_figure(&cfg.out.join("figures").join(name), &ratio_cells)?;
    }
    Ok(ExperimentOutput { runs, cells })
}

/// Redraws a finished experiment's grid figures (`figures/ratio_vs_size.{png,svg}`) from
/// the `runs.csv` in `dir` (one row per run: the log-scale intervals need the seeds'
/// ratios, which results.csv has only averaged), without re-running anything; returns
/// the files written.
/// The per-run figures (`reward_*`, `distribution_*`) need the step-by-step traces,
/// which the experiment does not keep: only a re-run draws those.
pub fn redraw_figures(dir: &std::path::Path) -> Result<Vec<PathBuf>, LabError> {
    let cells = log_ratio_cells(&output::read_runs_csv(&dir.join("runs.csv"))?);
    let figures = dir.join("figures");
    std::fs::create_dir_all(&figures)
        .map_err(|source| LabError::Io { path: figures.clone(), cause: source })?;
    let paths = [figures.join("ratio_vs_size.png"), figures.join("ratio_vs_size.svg")];
    for path in &paths {
        figures::ratio_figure(path, &cells)?;
    }
    Ok(paths.to_vec())
}

/// Refuses a configuration that cannot produce a comparison, before any work: an empty
/// grid, for one, would only fail at the figures after every run.
fn check(cfg: &ExperimentConfig) -> Result<(), LabError> {
    if cfg.sizes.is_empty() || cfg.k_ratios.is_empty() || cfg.seeds == 0 {
        return Err(LabError::Config("need at least one size, one K ratio and one seed".into()));
    }
    if !cfg.checkpoints.is_empty() && cfg.checkpoints.len() as u64 != cfg.seeds {
        return Err(LabError::Config(format!(
            "{} checkpoints for {} seeds: each checkpoint is one seed",
            cfg.checkpoints.len(),
            cfg.seeds
        )));
    }
    if !(0.0..=0.9).contains(&cfg.coverage) {
        return Err(LabError::Config(format!(
            "coverage must be in [0, 0.9], got {}",
            cfg.coverage
        )));
    }
    if !(cfg.k_ratios.iter().all(|&r| r > 0.0 && r <= 1.0)) {
        return Err(LabError::Config(format!("K ratios must be in (0, 1]: {:?}", cfg.k_ratios)));
    }
    if !(cfg.adapt_every > 0 && cfg.eval_steps > cfg.adapt_every) {
        return Err(LabError::Config(format!(
            "the evaluation ({} steps) must be longer than --adapt-every ({}), or nothing adapts",
            cfg.eval_steps, cfg.adapt_every
        )));
    }
    Ok(())
}
