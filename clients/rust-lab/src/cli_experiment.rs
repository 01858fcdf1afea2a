//! The `experiment`, `figures` and `learning-curve` subcommands: the thesis's
//! uniform-vs-adaptive evaluation over a grid of set sizes and K ratios, redrawing its
//! grid figures from a finished run's runs.csv, and the learning curve of `train` runs.

use std::path::PathBuf;

use adaspace_agent::agent::DEFAULT_TRAIN_EVERY;
use adaspace_agent::cli::{EnvArgs, ThreadArgs};
use adaspace_agent::ddpg::DdpgConfig;
use adaspace_agent::env::RewardKind;
use adaspace_lab::experiment::{run_experiment, ExperimentConfig, NeighbourRule};
use anyhow::Context;
use clap::{Args, ValueEnum};

use crate::cli_multi::PolicyArgs;

#[derive(Debug, Args)]
pub(crate) struct FiguresArgs {
    /// Experiment output directories (comma-separated), each holding the runs.csv
    /// that `experiment` wrote; the figures go to its figures/.
    #[arg(long, value_delimiter = ',', required = true)]
    results: Vec<PathBuf>,
}

pub(crate) fn run_figures_cmd(args: &FiguresArgs) -> anyhow::Result<()> {
    for dir in &args.results {
        for path in adaspace_lab::experiment::redraw_figures(dir)? {
            println!("{}", path.display());
        }
    }
    Ok(())
}

#[derive(Debug, Args)]
pub(crate) struct ExperimentArgs {
    #[command(flatten)]
    pub(crate) env: EnvArgs,
    /// Set sizes (session sizes; the server's initial set is the largest full tree that fits).
    #[arg(long, value_delimiter = ',', default_value = "31,63")]
    sizes: Vec<u64>,
    /// K as fractions of the set size.
    #[arg(long, value_delimiter = ',', default_value = "0.1,0.2")]
    k_ratios: Vec<f64>,
    /// Training seeds per (size, K ratio): 0, 1, ...
    #[arg(long, default_value_t = 2)]
    seeds: u64,
    /// Training steps per agent (small by default: an under-trained agent; raise for a
    /// well-trained one).
    #[arg(long, default_value_t = 3_000)]
    train_steps: usize,
    /// Steps of random actions before each agent starts learning.
    #[arg(long, default_value_t = 1_000)]
    warmup: usize,
    /// One network update every this many training steps.
    #[arg(long, default_value_t = DEFAULT_TRAIN_EVERY)]
    train_every: usize,
    /// Greedy evaluation (3 episodes) every this many training steps, the best networks
    /// kept for the experiment; 0 = use the networks as training left them.
    #[arg(long, default_value_t = 0)]
    train_eval_every: usize,
    /// Train one agent per seed on a uniform set of this size (K = 10%) and evaluate it
    /// over the whole grid, instead of one agent per (size, K ratio, seed).
    #[arg(long)]
    train_size: Option<u64>,
    /// Evaluate these trained agents (`train` checkpoints, comma-separated; one per seed)
    /// instead of training; --seeds defaults to their number.
    #[arg(long, value_delimiter = ',')]
    checkpoints: Vec<PathBuf>,
    /// The adaptive evaluation's candidates: the K nearest (the thesis), or also every
    /// point within the reach the K nearest have on the uniform set (at most 4K).
    #[arg(long, value_enum, default_value = "nearest")]
    adaptive_neighbours: NeighbourArg,
    /// Fraction (0-0.9) of the adaptive set's samples drawn uniformly over the box, so
    /// it keeps points everywhere; 0 = only the agent's proto-actions (the thesis).
    #[arg(long, default_value_t = 0.0)]
    coverage: f64,
    /// Environment steps of each evaluation (uniform and adaptive alike).
    #[arg(long, default_value_t = 2_000)]
    eval_steps: usize,
    /// Proto-actions between adaptations during the adaptive evaluation.
    #[arg(long, default_value_t = 250)]
    adapt_every: usize,
    /// The adaptive session schedules its own adaptations (the scheduled mode: a check
    /// every --adapt-every / 4 proto-actions, adapting only when the set went stale)
    /// instead of adapting every --adapt-every.
    #[arg(long)]
    scheduled: bool,
    /// Soft target-update rate τ of the trained agents (as for `train`).
    #[arg(long, default_value_t = 0.005)]
    tau: f64,
    /// Actor learning rate of the trained agents (as for `train`).
    #[arg(long, default_value_t = 1e-3)]
    actor_lr: f64,
    /// A running adaspace server; default: an embedded one per run (builds without the
    /// `embedded` feature require this).
    #[arg(long)]
    #[cfg_attr(not(feature = "embedded"), arg(required = true))]
    server: Option<String>,
    /// Output directory for the tables (CSV, JSON), figures/ and agents/.
    #[arg(long, default_value = "runs/experiment")]
    out: PathBuf,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    threads: ThreadArgs,
    /// Refused with a reason: the experiment measures precision, so its reward is fixed.
    #[arg(long, hide = true, value_parser = refuse_reward)]
    reward: Option<String>,
    #[command(flatten)]
    policy: PolicyArgs,
}

fn refuse_reward(_: &str) -> Result<String, String> {
    Err("the experiment always uses the precision reward (it measures precision); drop --reward"
        .to_owned())
}

pub(crate) fn run_experiment_cmd(args: &ExperimentArgs) -> anyhow::Result<()> {
    args.threads.apply();
    let cfg = ExperimentConfig {
        env: args.env.kind(),
        env_options: args.env.options(RewardKind::Precision),
        sizes: args.sizes.clone(),
        k_ratios: args.k_ratios.clone(),
        seeds: if args.checkpoints.is_empty() { args.seeds } else { args.checkpoints.len() as u64 },
        ddpg: DdpgConfig { tau: args.tau, actor_lr: args.actor_lr, ..DdpgConfig::default() },
        train_steps: args.train_steps,
        warmup_steps: args.warmup,
        train_every: args.train_every,
        batch_size: 64,
        train_eval_every: args.train_eval_every,
        train_size: args.train_size,
        coverage: args.coverage,
        policy: args.policy.options(),
        adaptive_neighbours: match args.adaptive_neighbours {
            NeighbourArg::Nearest => NeighbourRule::Nearest,
            NeighbourArg::UniformReach => NeighbourRule::UniformReach,
        },
        checkpoints: args.checkpoints.clone(),
        eval_steps: args.eval_steps,
        adapt_every: args.adapt_every,
        scheduled: args.scheduled,
        server: args.server.clone(),
        out: args.out.clone(),
        progress: !args.quiet,
    };
    run_experiment(&cfg)?;
    // stdout is results.csv itself, header and rows, so it can be piped or compared;
    // where the files went is a message, on stderr.
    let table = args.out.join("results.csv");
    let text =
        std::fs::read_to_string(&table).with_context(|| format!("reading {}", table.display()))?;
    print!("{text}");
    eprintln!("results in {}", args.out.display());
    Ok(())
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum NeighbourArg {
    Nearest,
    UniformReach,
}

#[derive(Debug, Args)]
pub(crate) struct LearningCurveArgs {
    /// `adaspace-agent train --out` directories (comma-separated), each with its
    /// metrics.csv and evaluations.csv; several overlay in one figure.
    #[arg(long, value_delimiter = ',', required = true)]
    runs: Vec<PathBuf>,
    /// Where learning_curve.png and .svg go; default the first run's directory.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub(crate) fn run_learning_curve_cmd(args: &LearningCurveArgs) -> anyhow::Result<()> {
    let curves = args
        .runs
        .iter()
        .map(|dir| adaspace_lab::learning_curve::read_run(dir))
        .collect::<Result<Vec<_>, _>>()?;
    let out = args.out.clone().unwrap_or_else(|| args.runs[0].clone());
    for path in adaspace_lab::learning_curve::draw(&out, &curves)? {
        println!("{}", path.display());
    }
    Ok(())
}
