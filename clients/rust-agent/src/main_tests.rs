//! Tests of the command line (`main.rs`): argument parsing into configs and policies,
//! help text on every option, and the subcommands run end to end on small inputs.

use clap::CommandFactory;

use super::*;

fn train_args(extra: &[&str]) -> TrainArgs {
    let args = ["a", "train", "--env", "pendulum"].iter().chain(extra).copied();
    match Cli::try_parse_from(args).unwrap().command {
        Command::Train(t) => t,
        other => panic!("{other:?}"),
    }
}

#[test]
fn train_builds_the_session_policy_from_its_adaptation_options() {
    use pb::adaptation_policy::Mode;
    assert_eq!(train_args(&[]).adaptation.policy(), policy_off());
    let auto = train_args(&["--adaptation", "auto", "--adapt-every", "500"]);
    let p = auto.adaptation.policy();
    assert_eq!((p.mode, p.adapt_every, p.warmup, p.max_iterations), (Mode::Auto as i32, 500, 0, 1));
    let manual =
        train_args(&["--adaptation", "manual", "--adapt-warmup", "7", "--adapt-iterations", "3"]);
    let p = manual.adaptation.policy();
    assert_eq!((p.mode, p.warmup, p.max_iterations), (Mode::Manual as i32, 7, 3));
    let grid = train_args(&["--adaptation", "auto", "--local-grid"]);
    let err = run_train(&grid).unwrap_err().to_string();
    assert!(err.contains("--local-grid never adapts"), "{err}");
}

/// `--adaptation auto` on the embedded server: the set the agent queries is swapped
/// for an adapted one (its version moves past 1) once enough proto-actions arrive.
#[cfg(feature = "embedded")]
#[test]
fn train_with_auto_adaptation_queries_a_set_the_server_adapts() {
    let args = train_args(&["--adaptation", "auto", "--adapt-every", "200"]);
    let env = make_env(EnvKind::Pendulum, &EnvOptions::default());
    let mut agent =
        build_agent(env.as_ref(), &args.space, args.adaptation.policy(), DdpgConfig::default(), 0)
            .unwrap();
    let mut rng = StdRng::seed_from_u64(1);
    // Proto-actions near +1.5 (the box is [-2, 2]); bounded, never timed.
    for _ in 0..20_000 {
        let x = 1.5 + rand::Rng::random_range(&mut rng, -0.2f32..0.2);
        agent.space.nearest(&[x], 1).unwrap();
        if agent.space.version() > 1 {
            return;
        }
    }
    panic!("20 000 proto-actions at adapt_every 200 and the set never changed");
}

#[test]
fn the_command_line_is_consistent() {
    Cli::command().debug_assert();
}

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
fn every_option_has_a_help_text() {
    // Built as the binary builds it, so clap's own --help/--version are in the tree.
    let mut cli = Cli::command();
    cli.build();
    let missing = undocumented(&cli, "");
    assert!(missing.is_empty(), "options without help: {missing:#?}");
    // The walk reaches nested subcommands' options and positionals, and skips hidden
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

#[test]
fn simulate_takes_only_what_the_replay_uses() {
    let ok = Cli::try_parse_from(["a", "simulate", "--env", "cartpole", "--actions", "-"]);
    assert!(ok.is_ok(), "{ok:?}");
    for extra in [&["--reward", "precision"][..], &["--max-steps", "5"], &["--threads", "2"]] {
        let args = ["a", "simulate", "--env", "cartpole", "--actions", "-"];
        let err = Cli::try_parse_from(args.iter().chain(extra)).unwrap_err();
        assert_eq!(err.kind(), clap::error::ErrorKind::UnknownArgument, "{extra:?}");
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
        "pendulum",
        "--unbounded-track",
        "--max-steps",
        "7",
    ])
    .unwrap();
    let Command::Experiment(args) = cli.command else { panic!("{cli:?}") };
    let opts = args.env.options(RewardKind::Precision);
    assert!(opts.unbounded_track);
    assert_eq!(opts.max_steps, Some(7));
    assert_eq!(args.env.kind(), EnvKind::Pendulum);
}
