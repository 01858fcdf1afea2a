//! Tests of the command line (`main.rs`): argument parsing into configs and policies,
//! help text on every option, and the subcommands run end to end on small inputs.

use clap::CommandFactory;

use super::*;

fn train_args(extra: &[&str]) -> TrainArgs {
    let args = ["a", "train", "--env", "inverted-pendulum"].iter().chain(extra).copied();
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
    use pb::adaptation_policy::Split;
    assert_eq!(p.split, Split::Unspecified as i32);
    let widest = train_args(&["--adaptation", "auto", "--split", "widest"]);
    assert_eq!(widest.adaptation.policy().split, Split::Widest as i32);
    let off_full = train_args(&["--split", "full"]).adaptation.policy();
    assert_eq!((off_full.mode, off_full.split), (Mode::Off as i32, Split::Full as i32));
    let scheduled = train_args(&["--adaptation", "scheduled", "--adapt-every", "8000"]);
    let p = scheduled.adaptation.policy();
    assert_eq!(
        (p.mode, p.min_interval, p.max_interval, p.max_iterations),
        (Mode::Scheduled as i32, 2_000, 0, 1)
    );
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
    let env = make_env(adaspace_agent::env::EnvKind::InvertedPendulum, &EnvOptions::default());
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

#[test]
fn every_option_has_a_help_text() {
    // Built as the binary builds it, so clap's own --help/--version are in the tree.
    let mut cli = Cli::command();
    cli.build();
    let missing = adaspace_agent::cli::undocumented(&cli, "");
    assert!(missing.is_empty(), "options without help: {missing:#?}");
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
