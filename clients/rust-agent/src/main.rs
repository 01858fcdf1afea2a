//! adaspace-agent: command line of the reference agent and simulators.

use std::fs::File;
use std::io::{self, BufReader, BufWriter};
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Parser, Subcommand, ValueEnum};
use rand::rngs::StdRng;
use rand::SeedableRng;

use adaspace_agent::action_space::{DiscreteActionSpace, UniformGrid};
use adaspace_agent::agent::{
    evaluate, train, ActionScale, EvalRecord, TrainConfig, Wolpertinger, DEFAULT_NOISE_SCALE,
    DEFAULT_TRAIN_EVERY,
};
use adaspace_agent::cli::{EnvArgs, EnvChoice, ThreadArgs};
use adaspace_agent::ddpg::{Ddpg, DdpgConfig};
use adaspace_agent::env::{make_env, Env, EnvOptions, RewardKind};
use adaspace_agent::grpc_space::{policy_off, policy_scheduled, GrpcActionSpace, SessionConfig};
use adaspace_agent::simulate::{parse_state, read_actions, simulate, Start};
use adaspace_proto::v1 as pb;

#[derive(Debug, Parser)]
#[command(
    name = "adaspace-agent",
    version,
    about = "Reference Wolpertinger agent and simulators for adaspace"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Replay actions through a simulator and print the state trajectory as CSV.
    Simulate(SimulateArgs),
    /// Train a Wolpertinger agent on a discrete action set: uniform by default, or one
    /// the server adapts to the agent's proto-actions (--adaptation auto).
    Train(TrainArgs),
    /// Evaluate a trained agent (no exploration noise).
    Evaluate(EvaluateArgs),
}

/// The discrete action set and how the agent uses it.
#[derive(Debug, Args)]
struct SpaceArgs {
    /// Number of discrete actions. On the server: the largest full tree that fits (255
    /// in 1-D, 85 in 2-D for 255); with --local-grid: round(points^(1/n)) per axis.
    #[arg(long, default_value_t = 255)]
    points: usize,
    /// Nearest neighbours the critic chooses among (overrides --k-ratio).
    #[arg(long)]
    k: Option<usize>,
    /// K as a fraction of the set size, rounded down (thesis: 0.1 to 0.3; 255 points give K = 25).
    #[arg(long, default_value_t = 0.1)]
    k_ratio: f64,
    /// A running adaspace server (e.g. http://127.0.0.1:50051, or
    /// unix:/run/adaspace/adaspace.sock on this host), or several replicas separated by
    /// commas (the session goes where the routing client places it); default: start one
    /// in-process on a loopback port and talk gRPC to it (builds without the `embedded`
    /// feature require this or --local-grid).
    #[arg(long, conflicts_with = "local_grid")]
    #[cfg_attr(not(feature = "embedded"), arg(required_unless_present = "local_grid"))]
    server: Option<String>,
    /// Answer nearest-action queries from a local uniform grid instead of the server
    /// (no gRPC; for speed comparisons).
    #[arg(long)]
    local_grid: bool,
}

impl SpaceArgs {
    /// The set, with `policy` for the server's session (a local grid never adapts).
    fn build(
        &self,
        env: &dyn Env,
        policy: pb::AdaptationPolicy,
    ) -> anyhow::Result<(Box<dyn DiscreteActionSpace>, usize)> {
        let space: Box<dyn DiscreteActionSpace> = if self.local_grid {
            let low: Vec<f32> = env.action_low().iter().map(|&v| v as f32).collect();
            let high: Vec<f32> = env.action_high().iter().map(|&v| v as f32).collect();
            Box::new(UniformGrid::with_size(&low, &high, self.points)?)
        } else {
            let session = SessionConfig {
                policy,
                ..SessionConfig::uniform(env.action_low(), env.action_high(), self.points as u64)
            };
            Box::new(GrpcActionSpace::connect_or_embedded(self.server.as_deref(), &session)?)
        };
        let k = self
            .k
            .unwrap_or_else(|| (self.k_ratio * space.len() as f64).floor() as usize)
            .clamp(1, space.len().max(1));
        Ok((space, k))
    }

    fn describe(&self) -> String {
        match (&self.server, self.local_grid) {
            (_, true) => "a local uniform grid".to_owned(),
            (Some(url), false) => format!("the adaspace server at {url}"),
            (None, false) => "an embedded adaspace server (gRPC on loopback)".to_owned(),
        }
    }
}

#[derive(Debug, Args)]
struct TrainArgs {
    #[command(flatten)]
    env: EnvArgs,
    #[command(flatten)]
    reward: RewardArgs,
    #[command(flatten)]
    space: SpaceArgs,
    #[command(flatten)]
    adaptation: AdaptationArgs,
    /// Most environment steps to train for.
    #[arg(long, default_value_t = 100_000)]
    steps: usize,
    /// Steps of random actions before learning starts.
    #[arg(long, default_value_t = 1_000)]
    warmup: usize,
    /// One network update every this many environment steps (see README for why 4).
    #[arg(long, default_value_t = DEFAULT_TRAIN_EVERY)]
    train_every: usize,
    /// Transitions per network update.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Replay buffer capacity (transitions; the oldest are dropped).
    #[arg(long, default_value_t = 100_000)]
    replay: usize,
    /// Stop when a periodic greedy evaluation averages this return; default 95% of the
    /// step limit with the survival reward, never with the precision reward.
    #[arg(long)]
    solved_return: Option<f64>,
    /// Train for all --steps even once solved.
    #[arg(long)]
    no_early_stop: bool,
    /// Greedy evaluation every this many steps (0 = never); the best is kept as the checkpoint.
    #[arg(long, default_value_t = 2_000)]
    eval_every: usize,
    /// Episodes per periodic evaluation.
    #[arg(long, default_value_t = 5)]
    periodic_eval_episodes: usize,
    /// Soft target-update rate τ (thesis 0.001: the targets then trail the networks by
    /// ~1000 updates, and cart-pole had not balanced after 37k steps; see README).
    #[arg(long, default_value_t = 0.005)]
    tau: f64,
    /// Actor learning rate (thesis 1e-4).
    #[arg(long, default_value_t = 1e-3)]
    actor_lr: f64,
    /// Critic learning rate.
    #[arg(long, default_value_t = DdpgConfig::default().critic_lr)]
    critic_lr: f64,
    /// Discount factor γ.
    #[arg(long, default_value_t = DdpgConfig::default().gamma)]
    gamma: f64,
    /// Exploration noise scale at the end of the warm-up (1 = OU with σ 0.2; the
    /// default 0.3 is σ 0.06, see README).
    #[arg(long, default_value_t = DEFAULT_NOISE_SCALE)]
    noise_start: f64,
    /// Exploration noise scale after --noise-decay-steps.
    #[arg(long, default_value_t = DEFAULT_NOISE_SCALE)]
    noise_end: f64,
    /// Steps after the warm-up over which the noise scale goes linearly from
    /// --noise-start to --noise-end.
    #[arg(long, default_value_t = 10_000)]
    noise_decay_steps: usize,
    /// Seed of the networks' initialisation, the exploration noise, the replay sampling
    /// and the training episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory for metrics.csv and agent.safetensors.
    #[arg(long, default_value = "runs/train")]
    out: PathBuf,
    /// Greedy evaluation episodes after training.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// No progress bar (on a terminal) or progress lines (otherwise); the periodic
    /// evaluations are printed either way.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    threads: ThreadArgs,
}

#[derive(Debug, Args)]
struct EvaluateArgs {
    #[command(flatten)]
    env: EnvArgs,
    #[command(flatten)]
    reward: RewardArgs,
    #[command(flatten)]
    space: SpaceArgs,
    /// A checkpoint written by `train`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Greedy (noise-free) episodes to run.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the first episode's start state (episode i uses seed + i; the default is
    /// the one `train`'s final evaluation uses).
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    #[command(flatten)]
    threads: ThreadArgs,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum RewardName {
    Survival,
    Precision,
}

/// The reward, for the subcommands that let it be chosen.
#[derive(Debug, Args)]
struct RewardArgs {
    /// Reward: +1 per step, or the thesis's precision reward 1 - |θ|/θ_max.
    #[arg(long, value_enum, default_value = "survival")]
    reward: RewardName,
}

impl RewardArgs {
    fn kind(&self) -> RewardKind {
        match self.reward {
            RewardName::Survival => RewardKind::Survival,
            RewardName::Precision => RewardKind::Precision,
        }
    }
}

/// Only the physics: the replay ignores the episode rules and the reward.
#[derive(Debug, Args)]
struct SimulateArgs {
    #[command(flatten)]
    env: EnvChoice,
    /// Actions, one per line, components separated by commas ("-" for stdin).
    #[arg(long)]
    actions: PathBuf,
    /// Initial state, comma-separated in the order of the CSV header; default a random reset.
    #[arg(long, allow_hyphen_values = true)]
    state: Option<String>,
    /// Seed of the random reset (ignored with --state).
    #[arg(long)]
    seed: Option<u64>,
}

fn run_simulate(args: &SimulateArgs) -> anyhow::Result<()> {
    let mut env = make_env(args.env.env.into(), &EnvOptions::default());
    let actions = if args.actions.as_os_str() == "-" {
        read_actions(io::stdin().lock(), env.name(), env.action_dim())
    } else {
        let file = File::open(&args.actions)
            .with_context(|| format!("opening {}", args.actions.display()))?;
        read_actions(BufReader::new(file), env.name(), env.action_dim())
    }
    .with_context(|| format!("reading {}", args.actions.display()))?;
    let start = match &args.state {
        Some(s) => Start::State(parse_state(s)?),
        None => Start::Reset(args.seed),
    };
    simulate(env.as_mut(), start, &actions, io::BufWriter::new(io::stdout().lock()))?;
    Ok(())
}

/// How `train`'s session adapts (the server's adaptation policy).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AdaptationMode {
    /// The server adapts every --adapt-every recorded proto-actions.
    Auto,
    /// The server checks every --adapt-every / 4 recorded proto-actions and adapts only
    /// when the set went stale (its error on the newest proto-actions rose beyond its
    /// noise, or it is still converging): the scheduled mode.
    Scheduled,
    /// Proto-actions are recorded; the set changes only when someone calls Adapt on the
    /// session (another client of --server, e.g. the Python client or grpcurl).
    Manual,
    /// The uniform set for the whole run (the thesis's baseline).
    Off,
}

/// How a node of the session's tree expands (the policy's split).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SplitArg {
    /// Along every axis: 2^n children (the thesis's tree); up to 16 dims.
    Full,
    /// Along one axis: a binary tree whose size moves one point at a time; any dims.
    Widest,
}

#[derive(Debug, Args)]
struct AdaptationArgs {
    /// Whether the server adapts the set to the agent's proto-actions while it trains.
    #[arg(long, value_enum, default_value = "off")]
    adaptation: AdaptationMode,
    /// Recorded proto-actions between automatic adaptations (--adaptation auto).
    #[arg(long, default_value_t = 10_000)]
    adapt_every: u64,
    /// Recorded proto-actions ignored before the first adaptation (the random warm-up
    /// steps' actions are recorded too; thesis 4.2.1).
    #[arg(long, default_value_t = 0)]
    adapt_warmup: u64,
    /// Tree updates per adaptation at most: 1, the thesis's schedule, by default (10 per
    /// adaptation made trained agents fall: README "Multi-dimensional cart-pole"); 0 = the
    /// server's default, also 1.
    #[arg(long, default_value_t = 1)]
    adapt_iterations: u32,
    /// How the session's tree expands; unset: the server's default (full up to 16 dims,
    /// widest above).
    #[arg(long, value_enum)]
    split: Option<SplitArg>,
    /// Refinement steps per adaptation (points move off the tree's lattice towards
    /// k-means); 0 = off; unset: the server's default (1).
    #[arg(long)]
    refine_steps: Option<u32>,
}

impl AdaptationArgs {
    fn policy(&self) -> pb::AdaptationPolicy {
        use pb::adaptation_policy::{Mode, Split};
        let split = match self.split {
            None => Split::Unspecified,
            Some(SplitArg::Full) => Split::Full,
            Some(SplitArg::Widest) => Split::Widest,
        } as i32;
        let mode = match self.adaptation {
            AdaptationMode::Auto => Mode::Auto,
            AdaptationMode::Scheduled => {
                return pb::AdaptationPolicy {
                    warmup: self.adapt_warmup,
                    max_iterations: self.adapt_iterations,
                    split,
                    ..policy_scheduled(self.adapt_every)
                }
            }
            AdaptationMode::Manual => Mode::Manual,
            AdaptationMode::Off => return pb::AdaptationPolicy { split, ..policy_off() },
        };
        pb::AdaptationPolicy {
            mode: mode as i32,
            adapt_every: self.adapt_every,
            warmup: self.adapt_warmup,
            max_iterations: self.adapt_iterations,
            split,
            refine_steps: self.refine_steps,
            ..Default::default()
        }
    }
}

fn build_agent(
    env: &dyn Env,
    space: &SpaceArgs,
    policy: pb::AdaptationPolicy,
    ddpg: DdpgConfig,
    seed: u64,
) -> anyhow::Result<Wolpertinger<Box<dyn DiscreteActionSpace>>> {
    let (grid, k) = space.build(env, policy)?;
    let ddpg =
        Ddpg::new(env.state_dim(), env.action_dim(), ddpg, &mut StdRng::seed_from_u64(seed))?;
    let scale = ActionScale::new(env.action_low(), env.action_high());
    Ok(Wolpertinger::new(ddpg, grid, scale, k))
}

fn run_train(args: &TrainArgs) -> anyhow::Result<()> {
    args.threads.apply();
    let opts = args.env.options(args.reward.kind());
    let mut env = make_env(args.env.kind(), &opts);
    let ddpg = DdpgConfig {
        tau: args.tau,
        actor_lr: args.actor_lr,
        critic_lr: args.critic_lr,
        gamma: args.gamma,
        ..DdpgConfig::default()
    };
    if args.space.local_grid && args.adaptation.adaptation != AdaptationMode::Off {
        anyhow::bail!("--local-grid never adapts; drop --adaptation or --local-grid");
    }
    let policy = args.adaptation.policy();
    let mut agent = build_agent(env.as_ref(), &args.space, policy, ddpg, args.seed)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let metrics_path = args.out.join("metrics.csv");
    let checkpoint = args.out.join("agent.safetensors");
    let last = args.out.join("last.safetensors");
    let eval_path = args.out.join("evaluations.csv");
    let mut metrics = BufWriter::new(
        File::create(&metrics_path)
            .with_context(|| format!("creating {}", metrics_path.display()))?,
    );
    let solved_return = if args.no_early_stop {
        None
    } else {
        args.solved_return.or_else(|| {
            let limit = env.max_steps()?;
            (opts.reward == RewardKind::Survival).then(|| 0.95 * f64::from(limit))
        })
    };
    let cfg = TrainConfig {
        batch_size: args.batch,
        replay_capacity: args.replay,
        warmup_steps: args.warmup,
        train_every: args.train_every,
        max_steps: args.steps,
        eval_every: args.eval_every,
        eval_episodes: args.periodic_eval_episodes,
        eval_solved_return: solved_return,
        best_checkpoint: Some(checkpoint.clone()),
        noise_start: args.noise_start,
        noise_end: args.noise_end,
        noise_decay_steps: args.noise_decay_steps,
        seed: args.seed,
        progress: !args.quiet,
        ..TrainConfig::default()
    };
    eprintln!(
        "training on {} with {} discrete actions from {} (adaptation {:?}), K = {}, up to {} steps{}",
        env.name(),
        agent.space.len(),
        args.space.describe(),
        args.adaptation.adaptation,
        agent.k,
        args.steps,
        solved_return.map_or(String::new(), |r| format!(
            ", until a greedy evaluation every {} steps averages {r}",
            args.eval_every
        ))
    );
    let summary = train(&mut agent, env.as_mut(), &cfg, Some(&mut metrics))?;
    io::Write::flush(&mut metrics)?;
    eprintln!(
        "the action set ended at version {} with {} points (version 1 is the uniform set)",
        agent.space.version(),
        agent.space.len()
    );
    agent.ddpg.save(&last)?;
    let mut evals = BufWriter::new(
        File::create(&eval_path).with_context(|| format!("creating {}", eval_path.display()))?,
    );
    io::Write::write_all(&mut evals, format!("{}\n", EvalRecord::CSV_HEADER).as_bytes())?;
    for e in &summary.evaluations {
        io::Write::write_all(&mut evals, format!("{}\n", e.csv_row()).as_bytes())?;
    }
    io::Write::flush(&mut evals)?;
    match summary.best_eval {
        // The final evaluation is of the policy the checkpoint holds.
        Some(i) => {
            let best = &summary.evaluations[i];
            println!(
                "best periodic evaluation: mean return {:.1} at {} steps (kept in {})",
                best.mean_return,
                best.total_steps,
                checkpoint.display()
            );
            agent.ddpg.load(&checkpoint)?;
        }
        None => agent.ddpg.save(&checkpoint)?,
    }
    println!(
        "steps {} updates {} episodes {} time {:.1} s throughput {:.0} steps/s",
        summary.total_steps,
        summary.updates,
        summary.episodes.len(),
        summary.seconds,
        summary.steps_per_second()
    );
    match summary.solved_at {
        Some((secs, steps)) => println!("solved after {secs:.1} s ({steps} steps)"),
        None if solved_return.is_some() => println!("not solved within {} steps", args.steps),
        None => {}
    }
    report_eval(&mut agent, env.as_mut(), args.eval_episodes, 1_000_000)?;
    println!("metrics {}  checkpoint {}", metrics_path.display(), checkpoint.display());
    // The agent links no plotting crate; the lab draws the curve from these files.
    println!(
        "learning curve: cargo run --release -p adaspace-lab -- learning-curve --runs {}",
        args.out.display()
    );
    Ok(())
}

fn report_eval(
    agent: &mut Wolpertinger<impl DiscreteActionSpace>,
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<()> {
    if episodes == 0 {
        return Ok(());
    }
    let eval = evaluate(agent, env, episodes, seed)?;
    println!(
        "evaluation over {} episodes: mean return {:.2}, mean |theta| {:.5} rad, lengths {:?}",
        episodes,
        eval.mean_return(),
        eval.mean_tilt(),
        eval.lengths
    );
    Ok(())
}

fn run_evaluate(args: &EvaluateArgs) -> anyhow::Result<()> {
    args.threads.apply();
    let mut env = make_env(args.env.kind(), &args.env.options(args.reward.kind()));
    let mut agent = build_agent(env.as_ref(), &args.space, policy_off(), DdpgConfig::default(), 0)?;
    agent.ddpg.load(Path::new(&args.checkpoint))?;
    report_eval(&mut agent, env.as_mut(), args.episodes, args.seed)
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Simulate(args) => run_simulate(args),
        Command::Train(args) => run_train(args),
        Command::Evaluate(args) => run_evaluate(args),
    }
}

#[cfg(test)]
#[path = "main_tests.rs"]
mod tests;
