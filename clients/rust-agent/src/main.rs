//! adaspace-agent: command line of the reference agent and simulators.

use std::fs::File;
use std::io::{self, BufReader};
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Parser, Subcommand, ValueEnum};

use adaspace_agent::env::{make_env, EnvKind, EnvOptions, RewardKind};
use adaspace_agent::simulate::{parse_state, read_actions, simulate, Start};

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
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum EnvName {
    Cartpole,
    Cartpole2d,
    Pendulum,
}

impl From<EnvName> for EnvKind {
    fn from(e: EnvName) -> Self {
        match e {
            EnvName::Cartpole => EnvKind::CartPole,
            EnvName::Cartpole2d => EnvKind::CartPole2d,
            EnvName::Pendulum => EnvKind::Pendulum,
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum RewardName {
    Survival,
    Precision,
}

/// Environment options shared by every subcommand that builds one.
#[derive(Debug, Args)]
struct EnvArgs {
    /// Which simulator.
    #[arg(long, value_enum)]
    env: EnvName,
    /// Reward: +1 per step, or the thesis's precision reward 1 - |θ|/θ_max.
    #[arg(long, value_enum, default_value = "survival")]
    reward: RewardName,
    /// No termination at the track's ends (cartpole, cartpole2d).
    #[arg(long)]
    unbounded_track: bool,
    /// Termination angle in radians (default 0.2).
    #[arg(long)]
    angle_limit: Option<f64>,
    /// Episode step limit; 0 for none (default: 500 for the cart-poles, 1000 for pendulum).
    #[arg(long)]
    max_steps: Option<u32>,
}

impl EnvArgs {
    fn options(&self) -> EnvOptions {
        EnvOptions {
            reward: match self.reward {
                RewardName::Survival => RewardKind::Survival,
                RewardName::Precision => RewardKind::Precision,
            },
            unbounded_track: self.unbounded_track,
            angle_limit: self.angle_limit,
            max_steps: self.max_steps,
        }
    }
}

#[derive(Debug, Args)]
struct SimulateArgs {
    #[command(flatten)]
    env: EnvArgs,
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
    let mut env = make_env(args.env.env.into(), &args.env.options());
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
    simulate(
        env.as_mut(),
        start,
        &actions,
        io::BufWriter::new(io::stdout().lock()),
    )?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Simulate(args) => run_simulate(args),
    }
}
