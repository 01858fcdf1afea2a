//! Tests of the lab's command line (`main.rs`): argument parsing into configs, help text
//! on every option that describes the thing, and defaults that point where the
//! documented flow writes.

use adaspace_agent::env::RewardKind;
use clap::{CommandFactory, Parser};

use super::*;

#[test]
fn the_command_line_is_consistent() {
    Cli::command().debug_assert();
}

#[test]
fn every_option_has_a_help_text() {
    // Built as the binary builds it, so clap's own --help/--version are in the tree.
    let mut cli = Cli::command();
    cli.build();
    let missing = adaspace_agent::cli::undocumented(&cli, "");
    assert!(missing.is_empty(), "options without help: {missing:#?}");
}

/// The help describes each subcommand; none opens with a ticket reference.
#[test]
fn subcommand_help_describes_the_command() {
    for sub in Cli::command().get_subcommands() {
        let about = sub.get_about().map(ToString::to_string).unwrap_or_default();
        assert!(!about.is_empty(), "{} has no help", sub.get_name());
        assert!(
            !about.to_lowercase().starts_with("issue"),
            "{}'s help names a ticket: {about}",
            sub.get_name()
        );
    }
}

#[test]
fn the_experiment_keeps_the_precision_reward_and_the_env_rules() {
    for reward in ["survival", "precision"] {
        let args = ["a", "experiment", "--env", "cartpole", "--reward", reward];
        let err = Cli::try_parse_from(args).unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::ValueValidation);
        assert!(err.to_string().contains("always uses the precision reward"), "{err}");
    }
    let cli = Cli::try_parse_from([
        "a",
        "experiment",
        "--env",
        "inverted-pendulum",
        "--unbounded-track",
        "--max-steps",
        "7",
    ])
    .unwrap();
    let Command::Experiment(args) = cli.command else { panic!("{cli:?}") };
    let (kind, opts) = (args.env.kind(), args.env.options(RewardKind::Precision));
    assert!(opts.unbounded_track);
    assert_eq!(opts.max_steps, Some(7));
    assert_eq!(kind, adaspace_agent::env::EnvKind::InvertedPendulum);
}

/// `multi --composites` finds its agents, by default, where the documented way of
/// training them (tools/train-agents.sh) puts them.
#[test]
fn multi_looks_for_agents_where_train_agents_writes_them() {
    let script = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/train-agents.sh"),
    )
    .unwrap();
    let line = script.lines().find(|l| l.starts_with("A=")).expect("the script's A= line");
    assert_eq!(line, format!("A=${{AGENTS_DIR:-{}}}", cli_multi::DEFAULT_AGENTS_DIR));
    let cli = Cli::try_parse_from([
        "a",
        "multi",
        "--composites",
        "4+5",
        "--arms",
        "uniform:85",
        "--k",
        "8",
    ])
    .unwrap();
    let Command::Multi(args) = cli.command else { panic!("{cli:?}") };
    assert_eq!(args.agents_dir, std::path::Path::new(cli_multi::DEFAULT_AGENTS_DIR));
}
