//! The command-line options that the agent's binary (`train`, `evaluate`, `simulate`)
//! and the lab's (`experiment`) share, so both accept the same simulators under the same
//! names with the same episode rules.

use clap::builder::{EnumValueParser, TypedValueParser};
use clap::{Args, ValueEnum};

use crate::env::{EnvKind, EnvOptions, RewardKind};

/// For the subcommands that run the networks.
#[derive(Debug, Args)]
pub struct ThreadArgs {
    /// CPU threads for the network math. One is fastest for these small matrices on a
    /// shared machine; more only help with large batches or hidden layers.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

impl ThreadArgs {
    /// Call before any thread exists: candle reads its thread count from the environment
    /// at every matrix product.
    pub fn apply(&self) {
        std::env::set_var("RAYON_NUM_THREADS", self.threads.max(1).to_string());
    }
}

/// The simulators by their command-line names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EnvName {
    /// gymnasium's CartPole-v1 physics with a continuous force.
    Cartpole,
    /// A spherical pendulum on a cart moving in the plane (2-D force).
    Cartpole2d,
    /// A model of MuJoCo's InvertedPendulum-v5 (a pole on a sliding cart), not
    /// gymnasium's swing-up Pendulum-v1.
    InvertedPendulum,
    /// The former name of inverted-pendulum, accepted with a warning.
    #[value(hide = true)]
    Pendulum,
}

impl EnvName {
    /// What to print when a name is accepted only for compatibility.
    pub fn deprecation(self) -> Option<&'static str> {
        (self == Self::Pendulum).then_some(
            "warning: --env pendulum is MuJoCo's InvertedPendulum, not gymnasium's \
             Pendulum-v1; call it --env inverted-pendulum",
        )
    }
}

impl From<EnvName> for EnvKind {
    fn from(e: EnvName) -> Self {
        match e {
            EnvName::Cartpole => EnvKind::CartPole,
            EnvName::Cartpole2d => EnvKind::CartPole2d,
            EnvName::InvertedPendulum | EnvName::Pendulum => EnvKind::InvertedPendulum,
        }
    }
}

/// Parses a simulator name, warning on stderr (once, at parsing) about a former name.
fn env_name_parser() -> impl TypedValueParser<Value = EnvName> {
    EnumValueParser::<EnvName>::new().map(|name| {
        if let Some(warning) = name.deprecation() {
            eprintln!("{warning}");
        }
        name
    })
}

/// Which simulator (every subcommand that runs one).
#[derive(Debug, Args)]
pub struct EnvChoice {
    /// Which simulator.
    #[arg(long, value_parser = env_name_parser())]
    pub env: EnvName,
}

/// The simulator and its episode rules, for the subcommands that run episodes.
#[derive(Debug, Args)]
pub struct EnvArgs {
    #[command(flatten)]
    pub env: EnvChoice,
    /// No termination at the track's ends (cartpole, cartpole2d).
    #[arg(long)]
    pub unbounded_track: bool,
    /// Termination angle in radians (default 0.2).
    #[arg(long)]
    pub angle_limit: Option<f64>,
    /// Episode step limit; 0 for none (default: 500 for the cart-poles, 1000 for
    /// inverted-pendulum).
    #[arg(long)]
    pub max_steps: Option<u32>,
}

impl EnvArgs {
    pub fn kind(&self) -> EnvKind {
        self.env.env.into()
    }

    pub fn options(&self, reward: RewardKind) -> EnvOptions {
        EnvOptions {
            reward,
            unbounded_track: self.unbounded_track,
            angle_limit: self.angle_limit,
            max_steps: self.max_steps,
        }
    }
}

/// For the binaries' tests: every visible argument (options and positionals) of `cmd` and of its
/// subcommands at any depth that has no help text, as "path --name".
pub fn undocumented(cmd: &clap::Command, path: &str) -> Vec<String> {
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

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Probe {
        #[command(flatten)]
        env: EnvArgs,
    }

    #[test]
    fn inverted_pendulum_is_the_name_and_pendulum_a_hidden_alias() {
        let new = Probe::try_parse_from(["p", "--env", "inverted-pendulum"]).unwrap();
        let old = Probe::try_parse_from(["p", "--env", "pendulum"]).unwrap();
        assert_eq!(new.env.kind(), EnvKind::InvertedPendulum);
        assert_eq!(old.env.kind(), EnvKind::InvertedPendulum);
        assert_eq!(new.env.env.env.deprecation(), None);
        assert!(old.env.env.env.deprecation().unwrap().contains("inverted-pendulum"));
        let help = <Probe as clap::CommandFactory>::command().render_long_help().to_string();
        assert!(help.contains("inverted-pendulum"), "{help}");
        // The former name is hidden: no possible-value line of its own.
        assert!(!help.lines().any(|l| l.trim_start().starts_with("- pendulum")), "{help}");
    }

    #[test]
    fn undocumented_walks_every_depth_and_skips_hidden_arguments() {
        // The walk reaches nested subcommands' options and positionals, and skips hidden
        // ones: otherwise a binary's check could pass without having looked.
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
