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
    /// Serve adaptive action spaces over gRPC.
    Serve(adaspace::config::ServeArgs),
    /// Measure a running server: throughput and latency, Ping, and while adapting.
    Loadtest(adaspace::loadtest::LoadtestArgs),
    /// Ask a server whether it is serving (grpc.health.v1); exit 0 only on SERVING.
    Health(adaspace::health::HealthArgs),
    /// Move every session of a replica to another (node maintenance).
    Drain(adaspace::drain::DrainArgs),
}

fn main() -> std::process::ExitCode {
    let result = match Cli::parse().command {
        Command::Adapt(args) => adaspace::adapt_cmd::run(&args).map_err(Into::into),
        Command::Serve(args) => serve(&args),
        Command::Loadtest(args) => loadtest(&args),
        Command::Health(args) => health(&args),
        Command::Drain(args) => drain(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The error's own chain, not anyhow's Debug form: a user mistake is one clear
            // line, never a backtrace (even with RUST_BACKTRACE set).
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn health(args: &adaspace::health::HealthArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(adaspace::health::probe(args))?;
    println!("SERVING");
    Ok(())
}

fn drain(args: &adaspace::drain::DrainArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    runtime.block_on(adaspace::drain::run(args))?;
    Ok(())
}

fn loadtest(args: &adaspace::loadtest::LoadtestArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let report = runtime.block_on(adaspace::loadtest::run(args))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", adaspace::loadtest::render(&report));
    }
    // A soak's figures are printed whether or not it passed; its verdict is the status.
    adaspace::loadtest::verdict(&report)?;
    Ok(())
}

fn serve(args: &adaspace::config::ServeArgs) -> anyhow::Result<()> {
    let cfg = args.to_config()?;
    adaspace_server::telemetry::init_tracing(args.log_format.into());
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    // The signal handlers go in before `serve` prints its listening line (see
    // `shutdown_signal`), inside the runtime they need.
    runtime.block_on(async {
        let shutdown = adaspace_server::server::shutdown_signal();
        adaspace_server::server::serve(cfg, shutdown).await
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::Cli;

    /// Every visible argument (options and positionals) of `cmd` and of its
    /// subcommands at any depth that has no help text, as "path --name".
    fn undocumented(cmd: &clap::Command, path: &str) -> Vec<String> {
        let path = format!("{path} {}", cmd.get_name()).trim().to_owned();
        let mut missing: Vec<String> = cmd
            .get_arguments()
            .filter(|a| !a.is_hide_set() && a.get_help().is_none() && a.get_long_help().is_none())
            .map(|a| format!("{path} --{}", a.get_id()))
            .collect();
        for sub in cmd.get_subcommands().filter(|s| !s.is_hide_set()) {
            missing.extend(undocumented(sub, &path));
        }
        missing
    }

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn every_option_has_a_help_text() {
        // Built as the binary builds it, so clap's own --help/--version are in the tree.
        let mut cli = Cli::command();
        cli.build();
        let missing = undocumented(&cli, "");
        assert!(missing.is_empty(), "options without help: {missing:#?}");
        // The walk reaches nested subcommands' options and positionals and skips hidden
        // ones: otherwise the check above could pass without having looked.
        let probe = clap::Command::new("p").arg(clap::Arg::new("top").long("top")).subcommand(
            clap::Command::new("a").subcommand(
                clap::Command::new("b")
                    .arg(clap::Arg::new("deep").long("deep"))
                    .arg(clap::Arg::new("file"))
                    .arg(clap::Arg::new("secret").long("secret").hide(true))
                    .arg(clap::Arg::new("ok").long("ok").help("documented")),
            ),
        );
        assert_eq!(undocumented(&probe, ""), ["p --top", "p a b --deep", "p a b --file"]);
    }
}
