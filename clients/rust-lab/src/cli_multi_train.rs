//! The `multi-train` and `multi-train-eval` subcommands: a composite trained in the n-D
//! task, with the set adapting during training or not, and its evaluation.

use std::path::PathBuf;

use adaspace_lab::multi::{Arm, EvalConfig as MultiEval};
use adaspace_lab::multi_train::{
    evaluate_trained, parse_comparison, summary_text, train_composite, MultiTrainConfig,
    TrainAdaptation, TrainedEval, TrainedRuns,
};
use clap::{Args, ValueEnum};

use super::cli_multi::PolicyArgs;
use adaspace_agent::cli::ThreadArgs;

/// Whether the training session adapts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum TrainAdaptationArg {
    /// The uniform tree throughout.
    Off,
    /// Uniform for --warmup recorded proto-actions, then the server adapts automatically
    /// every --adapt-every (noise-free proto-actions only).
    Auto,
}

#[derive(Debug, Args)]
pub(crate) struct MultiTrainArgs {
    /// Poles, = action dimensions (2 or 3).
    #[arg(long, default_value_t = 2)]
    poles: usize,
    /// Size of the n-D session the composite acts through (341 in 2-D, 585 in 3-D are
    /// full trees).
    #[arg(long)]
    size: u64,
    /// Neighbours the composite critic scores; default 10% of --size.
    #[arg(long)]
    k: Option<usize>,
    /// off: the session stays uniform; auto: uniform for the warm-up, then the server
    /// adapts to the recorded noise-free proto-actions.
    #[arg(long, value_enum)]
    adaptation: TrainAdaptationArg,
    /// Recorded proto-actions (one per step, random warm-up steps included) the server
    /// ignores before the first adaptation (auto only).
    #[arg(long, default_value_t = 4_000)]
    warmup: u64,
    /// Recorded proto-actions between automatic adaptations (auto only).
    #[arg(long, default_value_t = 1_000)]
    adapt_every: u64,
    /// Tree updates per adaptation at most (auto only; 1 = the thesis's).
    #[arg(long, default_value_t = 1)]
    adapt_iterations: u32,
    #[command(flatten)]
    policy: PolicyArgs,
    /// Environment steps in all.
    #[arg(long, default_value_t = 12_000)]
    steps: usize,
    /// Steps of random actions (snapped to the set) before learning starts.
    #[arg(long, default_value_t = 1_000)]
    random_steps: usize,
    /// Step limit of a training and a periodic-evaluation episode.
    #[arg(long, default_value_t = 500)]
    max_steps: u32,
    /// Greedy evaluation every this many steps (0 = never); the best is the checkpoint.
    #[arg(long, default_value_t = 2_000)]
    eval_every: usize,
    /// Episodes per periodic evaluation.
    #[arg(long, default_value_t = 5)]
    eval_episodes: usize,
    /// Seed of the networks, the noise, the replay sampling and the training episodes;
    /// the same seed in both arms starts the same networks on the same first episode.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A running adaspace server; default: an embedded one.
    #[arg(long)]
    server: Option<String>,
    /// Output directory: cartpole-s{i}/agent.safetensors per pole, trained-set.csv,
    /// metrics.csv, evaluations.csv, summary.txt, last/.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    threads: ThreadArgs,
}

pub(crate) fn run_multi_train_cmd(args: &MultiTrainArgs) -> anyhow::Result<()> {
    args.threads.apply();
    let adaptation = match args.adaptation {
        TrainAdaptationArg::Off => TrainAdaptation::Off,
        TrainAdaptationArg::Auto => TrainAdaptation::Auto {
            warmup: args.warmup,
            every: args.adapt_every,
            iterations: args.adapt_iterations,
        },
    };
    let mut cfg = MultiTrainConfig::new(args.poles, args.size, adaptation, args.seed);
    if let Some(k) = args.k {
        cfg.k = k;
    }
    cfg.policy = args.policy.options();
    cfg.steps = args.steps;
    cfg.random_steps = args.random_steps;
    cfg.max_steps = args.max_steps;
    cfg.eval_every = args.eval_every;
    cfg.eval_episodes = args.eval_episodes;
    cfg.server = args.server.clone();
    cfg.out = args.out.clone();
    let summary = train_composite(&cfg)?;
    print!("{}", summary_text(&cfg, &summary));
    Ok(())
}

#[derive(Debug, Args)]
pub(crate) struct MultiTrainEvalArgs {
    /// Poles, = action dimensions (2 or 3).
    #[arg(long, default_value_t = 2)]
    poles: usize,
    /// Comma-separated training arms LABEL=DIR; seed S's composite is DIR/sS (as written
    /// by multi-train --out DIR/sS).
    #[arg(long, value_delimiter = ',', required = true)]
    runs: Vec<String>,
    /// Comma-separated training seeds; seed S's composites run multi's evaluation
    /// episodes of seed S in every arm (paired). Seeds not trained in every arm are skipped.
    #[arg(long, value_delimiter = ',', required = true)]
    seeds: Vec<u64>,
    /// Comma-separated set arms as for multi (uniform:SIZE, adaptive:SIZE:ITERATIONS,
    /// grid:PER_AXIS, ...).
    #[arg(long, value_delimiter = ',', required = true)]
    arms: Vec<String>,
    /// Also evaluate each composite on the frozen set it was selected on (trained-set.csv).
    #[arg(long)]
    trained_set: bool,
    /// Comma-separated comparisons ARM_A=ARM_B (labels TRAINING/SET) for report.md, with
    /// Holm's correction over the list.
    #[arg(long, value_delimiter = ',')]
    compare: Vec<String>,
    /// Keep the rows of an existing OUT/episodes.csv and evaluate only the seeds it lacks.
    #[arg(long)]
    resume: bool,
    /// Neighbours the critics score, the same in every arm.
    #[arg(long)]
    k: usize,
    /// Evaluation episodes per (arm, seed).
    #[arg(long, default_value_t = 6)]
    episodes: usize,
    /// Step limit of an evaluation episode.
    #[arg(long, default_value_t = 500)]
    max_steps: u32,
    /// Adaptive arms adapt before every this-many-th proto-action (counted over the run).
    #[arg(long, default_value_t = 500)]
    adapt_every: usize,
    #[command(flatten)]
    policy: PolicyArgs,
    /// A running adaspace server; default: an embedded one per (arm, seed).
    #[arg(long)]
    server: Option<String>,
    /// Output directory (episodes.csv, table.md, report.md).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    threads: ThreadArgs,
}

pub(crate) fn run_multi_train_eval_cmd(args: &MultiTrainEvalArgs) -> anyhow::Result<()> {
    args.threads.apply();
    let run = TrainedEval {
        eval: MultiEval {
            poles: args.poles,
            k: args.k,
            episodes: args.episodes,
            max_steps: args.max_steps,
            adapt_every: args.adapt_every,
            server: args.server.clone(),
            policy: args.policy.options(),
        },
        runs: args.runs.iter().map(|r| TrainedRuns::parse(r)).collect::<Result<_, _>>()?,
        seeds: args.seeds.clone(),
        arms: args.arms.iter().map(|a| Arm::parse(a)).collect::<Result<_, _>>()?,
        trained_set: args.trained_set,
        compare: args.compare.iter().map(|c| parse_comparison(c)).collect::<Result<_, _>>()?,
        resume: args.resume,
        out: args.out.clone(),
    };
    print!("{}", evaluate_trained(&run)?);
    Ok(())
}
