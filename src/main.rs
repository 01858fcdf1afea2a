//! The `adaspace` command: a thin clap front over the library.

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "adaspace", version, about = "Adaptive discrete action spaces for RL agents")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Adapt a discrete set to a CSV file of samples and report each iteration.
    Adapt(adaspace::adapt_cmd::AdaptArgs),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Adapt(args) => Ok(adaspace::adapt_cmd::run(&args)?),
    }
}
