//! adaspace-lab: command line of the experiments run with the reference agent.

use clap::{Parser, Subcommand};

mod cli_experiment;
mod cli_multi;
mod cli_multi_train;
use cli_experiment::{run_experiment_cmd, run_figures_cmd, ExperimentArgs, FiguresArgs};
use cli_multi::{run_multi_cmd, run_multi_report_cmd, MultiArgs, MultiReportArgs};
use cli_multi_train::{
    run_multi_train_cmd, run_multi_train_eval_cmd, MultiTrainArgs, MultiTrainEvalArgs,
};

#[derive(Debug, Parser)]
#[command(
    name = "adaspace-lab",
    version,
    about = "Experiments with the adaspace reference agent: the thesis's uniform-vs-adaptive \
             evaluation, n-D cart-pole composites, their tables and figures"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The thesis's experiment (5.2.1): train on a uniform set, evaluate the same agent
    /// on the uniform set and on a set adapting during evaluation; tables and figures.
    /// Always with the precision reward, which is what it measures. stdout is results.csv.
    Experiment(ExperimentArgs),
    /// Redraw finished experiments' grid figures (figures/ratio_vs_size.png and .svg)
    /// from their runs.csv, without re-running them. The per-run figures need the
    /// step-by-step traces the results do not keep; only a re-run draws those.
    Figures(FiguresArgs),
    /// n cart-poles under one n-D action: a composite of trained 1-D agents evaluated on
    /// several discrete sets (uniform, adaptive, a local product grid) with paired
    /// seeds; writes episodes.csv and table.md. Precision reward, unbounded tracks.
    Multi(MultiArgs),
    /// The equal-budget grid's report from `multi` runs' episodes.csv files: ratios with
    /// CIs and Holm-adjusted p-values, the efficiency table and figure.
    MultiReport(MultiReportArgs),
    /// Train a composite of n 1-D agents inside the n-D cart-pole task, acting through
    /// one n-D session that stays uniform (--adaptation off) or adapts after a warm-up to
    /// the noise-free proto-actions (--adaptation auto).
    MultiTrain(MultiTrainArgs),
    /// Evaluate multi-train composites of several training arms on paired episodes
    /// (multi's protocol); writes episodes.csv, table.md and report.md.
    MultiTrainEval(MultiTrainEvalArgs),
    /// Draw the learning curve of `adaspace-agent train` runs (their metrics.csv and
    /// evaluations.csv), several runs overlaid: learning_curve.png and .svg.
    LearningCurve(cli_experiment::LearningCurveArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Experiment(args) => run_experiment_cmd(args),
        Command::Figures(args) => run_figures_cmd(args),
        Command::Multi(args) => run_multi_cmd(args),
        Command::MultiReport(args) => run_multi_report_cmd(args),
        Command::MultiTrain(args) => run_multi_train_cmd(args),
        Command::MultiTrainEval(args) => run_multi_train_eval_cmd(args),
        Command::LearningCurve(args) => cli_experiment::run_learning_curve_cmd(args),
    }
}

#[cfg(test)]
#[path = "main_tests.rs"]
mod tests;
