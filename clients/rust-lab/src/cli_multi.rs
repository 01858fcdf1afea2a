//! The `multi` and `multi-report` subcommands (the n-D cart-pole composites): their options, and the
//! server-side adaptation settings (`--min-level`, `--holdout-fraction`, `--expansion`)
//! that the adaptive sessions pin.

use std::path::PathBuf;

use adaspace_lab::experiment::multi_report::{report, ReportConfig};
use adaspace_lab::multi::{
    composites, run_multi, Arm, EvalConfig as MultiEval, MultiRun, PolicyOptions, Unit,
};
use adaspace_proto::v1::adaptation_policy::Expansion;
use clap::{Args, ValueEnum};

use adaspace_agent::cli::ThreadArgs;

/// The directory `tools/train-agents.sh` trains the 1-D agents into.
pub(crate) const DEFAULT_AGENTS_DIR: &str = "clients/rust-lab/agents";

#[derive(Debug, Args)]
pub(crate) struct MultiArgs {
    /// Poles, = action dimensions (2 or 3).
    #[arg(long, default_value_t = 2)]
    poles: usize,
    /// Comma-separated 1-D cartpole checkpoints of one composite (pole i uses the
    /// (i mod count)-th), evaluated on every --seeds seed. Or use --composites.
    #[arg(
        long,
        value_delimiter = ',',
        required_unless_present = "composites",
        conflicts_with = "composites"
    )]
    checkpoints: Vec<PathBuf>,
    /// Comma-separated composites, each the training seeds of its agents joined by '+'
    /// (e.g. 4+5+6,7+8+9: DIR/cartpole-sN/agent.safetensors with --agents-dir DIR); each
    /// composite is one unit of the statistics, composite i with evaluation seed i.
    #[arg(long, value_delimiter = ',')]
    composites: Vec<String>,
    /// Where --composites finds cartpole-sN/agent.safetensors; the default is where
    /// clients/rust-lab/tools/train-agents.sh writes them (from the repository root).
    #[arg(long, default_value = DEFAULT_AGENTS_DIR)]
    pub(crate) agents_dir: PathBuf,
    /// Comma-separated arms: uniform:SIZE (server session, adaptation off),
    /// adaptive:SIZE:ITERATIONS (manual session, at most ITERATIONS tree updates per
    /// adaptation), grid:PER_AXIS (a local product grid, ends included); each optionally
    /// followed by :reach (the K nearest plus every point within the K-th nearest's
    /// distance from the centre on the initial uniform set, at most 4K) and, for adaptive
    /// arms, :floorL (the server's coverage floor min_level = L).
    #[arg(long, value_delimiter = ',', required = true)]
    arms: Vec<String>,
    /// Neighbours the critics score, the same in every arm.
    #[arg(long)]
    k: usize,
    /// Comma-separated evaluation seeds of the --checkpoints composite; each has its own
    /// evaluation episodes, the same in every arm.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    seeds: Vec<u64>,
    /// Evaluation episodes per (arm, unit).
    #[arg(long, default_value_t = 4)]
    episodes: usize,
    /// Step limit of an episode.
    #[arg(long, default_value_t = 1000)]
    max_steps: u32,
    /// Adaptive arms adapt before every this-many-th proto-action (counted over the run).
    #[arg(long, default_value_t = 500)]
    adapt_every: usize,
    #[command(flatten)]
    policy: PolicyArgs,
    /// A running adaspace server; default: an embedded one per (arm, unit).
    #[arg(long)]
    server: Option<String>,
    /// Output directory (episodes.csv, table.md).
    #[arg(long, default_value = "runs/multi")]
    out: PathBuf,
    #[command(flatten)]
    threads: ThreadArgs,
}

/// The server-side adaptation settings the agent pins (unset = the server's defaults).
#[derive(Debug, Args)]
pub(crate) struct PolicyArgs {
    /// Coverage floor of adaptive sessions (the server's AdaptationPolicy.min_level): no
    /// cell at a level <= this is ever pruned. 0 = none. A multi arm's :floorL overrides it.
    #[arg(long, default_value_t = 0)]
    min_level: u32,
    /// Fraction of the buffered proto-actions the server holds out to validate an
    /// adaptation (AdaptationPolicy.holdout_fraction); 0 = off; unset = the server's
    /// default (0.2).
    #[arg(long)]
    holdout_fraction: Option<f64>,
    /// How the server grows the tree (AdaptationPolicy.expansion): demand or thesis;
    /// unset = the server's default.
    #[arg(long)]
    expansion: Option<ExpansionArg>,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum ExpansionArg {
    Demand,
    Thesis,
}

impl PolicyArgs {
    pub(crate) fn options(&self) -> PolicyOptions {
        PolicyOptions {
            min_level: self.min_level,
            holdout_fraction: self.holdout_fraction,
            expansion: self.expansion.map(|e| match e {
                ExpansionArg::Demand => Expansion::Demand,
                ExpansionArg::Thesis => Expansion::Thesis,
            }),
        }
    }
}

pub(crate) fn run_multi_cmd(args: &MultiArgs) -> anyhow::Result<()> {
    args.threads.apply();
    let arms = args.arms.iter().map(|a| Arm::parse(a)).collect::<Result<Vec<_>, _>>()?;
    let units = if args.composites.is_empty() {
        let label = args
            .checkpoints
            .iter()
            .map(|c| {
                let dir = c.parent().and_then(|d| d.file_name());
                dir.map_or_else(|| c.display().to_string(), |d| d.to_string_lossy().into_owned())
            })
            .collect::<Vec<_>>()
            .join("+");
        args.seeds
            .iter()
            .map(|&seed| Unit { label: label.clone(), checkpoints: args.checkpoints.clone(), seed })
            .collect()
    } else {
        composites(&args.agents_dir, &args.composites)?
    };
    let run = MultiRun {
        eval: MultiEval {
            poles: args.poles,
            k: args.k,
            episodes: args.episodes,
            max_steps: args.max_steps,
            adapt_every: args.adapt_every,
            server: args.server.clone(),
            policy: args.policy.options(),
        },
        units,
        arms,
        out: args.out.clone(),
    };
    print!("{}", run_multi(&run)?);
    Ok(())
}

#[derive(Debug, Args)]
pub(crate) struct MultiReportArgs {
    /// Comma-separated result directories, each with an episodes.csv from `multi`.
    #[arg(long, value_delimiter = ',', required = true)]
    inputs: Vec<PathBuf>,
    /// The precision floor's arm label.
    #[arg(long, default_value = "grid:64")]
    floor: String,
    /// Comma-separated SIZE=ARM pairs: the uniform(8s) arm of each nominal size.
    #[arg(long, value_delimiter = ',')]
    ceilings: Vec<String>,
    /// Comma-separated SIZE=ARM pairs named before the run as primary: reported, but
    /// left out of the Holm family.
    #[arg(long, value_delimiter = ',')]
    primary: Vec<String>,
    /// The report's and the figure's title.
    #[arg(long, default_value = "equal-budget grid")]
    title: String,
    /// Output directory (report.md, efficiency.png).
    #[arg(long)]
    out: PathBuf,
}

fn size_arm(s: &str) -> anyhow::Result<(u64, String)> {
    let (size, arm) =
        s.split_once('=').ok_or_else(|| anyhow::anyhow!("expected SIZE=ARM, got {s:?}"))?;
    Ok((size.parse()?, arm.to_owned()))
}

pub(crate) fn run_multi_report_cmd(args: &MultiReportArgs) -> anyhow::Result<()> {
    let cfg = ReportConfig {
        inputs: args.inputs.clone(),
        floor: args.floor.clone(),
        ceilings: args.ceilings.iter().map(|s| size_arm(s)).collect::<anyhow::Result<_>>()?,
        primary: args.primary.iter().map(|s| size_arm(s)).collect::<anyhow::Result<_>>()?,
        title: args.title.clone(),
        out: args.out.clone(),
    };
    print!("{}", report(&cfg)?);
    Ok(())
}
