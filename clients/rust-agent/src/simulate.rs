//! Replay an action sequence through a simulator and write the state trajectory as CSV.
//!
//! This is how the physics is checked against other simulators (gymnasium, MuJoCo): the
//! same start state and the same actions must give the same rows. The episode rules are
//! ignored on purpose, so a trajectory never stops early at a fallen pole.

use std::io::{self, BufRead, Write};

use crate::env::{Env, EnvError};

/// Errors from reading actions or running them.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    #[error("line {line}: {message}")]
    BadLine { line: usize, message: String },
    #[error("line {line}: action has {got} components, {env} takes {expected}")]
    ActionDim { line: usize, env: &'static str, expected: usize, got: usize },
    // The inner error is part of the message, not a `source`, so it is not printed twice.
    #[error("initial state: {0}")]
    State(EnvError),
    #[error("initial state: {0:?} is not a number")]
    StateParse(String),
    #[error("line {line}: {error}")]
    Step { line: usize, error: EnvError },
    #[error(transparent)]
    Io(#[from] io::Error),
}

/// One action read from the input, with the line it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    pub line: usize,
    pub values: Vec<f64>,
}

/// Parse actions, one per line, comma-separated components. Blank lines are skipped;
/// every other line must hold exactly `dim` numbers.
pub fn read_actions(
    input: impl BufRead,
    env: &'static str,
    dim: usize,
) -> Result<Vec<Action>, SimulateError> {
    let mut actions = Vec::new();
    for (i, line) in input.lines().enumerate() {
        let line_no = i + 1;
        let text = line?;
        let text = text.trim();
        if text.is_empty() {
            continue;
        }
        let values = text
            .split(',')
            .map(|field| {
                let field = field.trim();
                field.parse::<f64>().map_err(|_| SimulateError::BadLine {
                    line: line_no,
                    message: format!("{field:?} is not a number"),
                })
            })
            .collect::<Result<Vec<f64>, _>>()?;
        if values.len() != dim {
            return Err(SimulateError::ActionDim {
                line: line_no,
                env,
                expected: dim,
                got: values.len(),
            });
        }
        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
            return Err(SimulateError::BadLine {
                line: line_no,
                message: format!("{v} is not a finite number"),
            });
        }
        actions.push(Action { line: line_no, values });
    }
    Ok(actions)
}

/// Parse a comma-separated state given on the command line.
pub fn parse_state(text: &str) -> Result<Vec<f64>, SimulateError> {
    text.split(',')
        .map(|f| {
            f.trim().parse::<f64>().map_err(|_| SimulateError::StateParse(f.trim().to_owned()))
        })
        .collect()
}

/// Where the trajectory starts.
#[derive(Debug, Clone, PartialEq)]
pub enum Start {
    /// An explicit state, in the order of the environment's state names.
    State(Vec<f64>),
    /// The environment's random reset, seeded or not.
    Reset(Option<u64>),
}

/// Run `actions` from `start` and write the header, the initial state and one row per
/// action to `out`. Floats are written in Rust's shortest round-trip form, so a reader
/// gets the exact `f64` back.
pub fn simulate(
    env: &mut dyn Env,
    start: Start,
    actions: &[Action],
    mut out: impl Write,
) -> Result<(), SimulateError> {
    match start {
        Start::State(s) => env.set_state(&s).map_err(SimulateError::State)?,
        Start::Reset(seed) => {
            env.reset(seed);
        }
    }
    writeln!(out, "{}", env.state_names().join(","))?;
    write_row(&mut out, &env.state())?;
    for a in actions {
        let step =
            env.step(&a.values).map_err(|error| SimulateError::Step { line: a.line, error })?;
        write_row(&mut out, &step.obs)?;
    }
    out.flush()?;
    Ok(())
}

fn write_row(out: &mut impl Write, row: &[f64]) -> io::Result<()> {
    let mut first = true;
    for v in row {
        if !first {
            out.write_all(b",")?;
        }
        first = false;
        write!(out, "{v}")?;
    }
    out.write_all(b"\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{make_env, EnvKind, EnvOptions};

    fn run(kind: EnvKind, start: Start, input: &str) -> Result<String, SimulateError> {
        let mut env = make_env(kind, &EnvOptions::default());
        let actions = read_actions(input.as_bytes(), env.name(), env.action_dim())?;
        let mut out = Vec::new();
        simulate(env.as_mut(), start, &actions, &mut out)?;
        Ok(String::from_utf8(out).unwrap())
    }

    #[test]
    fn cartpole_csv_has_header_initial_state_and_one_row_per_action() {
        let csv =
            run(EnvKind::CartPole, Start::State(vec![0.0, 0.0, 0.0, 0.0]), "10\n\n-10\n0.5\n")
                .unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "x,x_dot,theta,theta_dot");
        assert_eq!(lines[1], "0,0,0,0");
        assert_eq!(lines.len(), 5);
        // Row 2 is one Euler step from rest under 10 N; it must parse back exactly.
        let row: Vec<f64> = lines[2].split(',').map(|v| v.parse().unwrap()).collect();
        let want = crate::env::cartpole::euler_step(&nalgebra::Vector4::zeros(), 10.0);
        assert_eq!(row, want.as_slice());
    }

    #[test]
    fn does_not_stop_when_the_pole_falls() {
        let input = "0\n".repeat(300);
        let csv = run(EnvKind::CartPole, Start::State(vec![0.0, 0.0, 0.1, 0.0]), &input).unwrap();
        assert_eq!(csv.lines().count(), 302);
        let last: Vec<f64> =
            csv.lines().last().unwrap().split(',').map(|v| v.parse().unwrap()).collect();
        assert!(last[2].abs() > 1.0, "{last:?}");
    }

    #[test]
    fn errors_name_the_line() {
        let err = run(EnvKind::CartPole, Start::Reset(Some(0)), "1\n\n2,3\n").unwrap_err();
        assert!(
            matches!(err, SimulateError::ActionDim { line: 3, expected: 1, got: 2, .. }),
            "{err}"
        );
        assert!(err.to_string().starts_with("line 3:"), "{err}");

        let err = run(EnvKind::CartPole2d, Start::Reset(Some(0)), "1,2\n1,x\n").unwrap_err();
        assert!(matches!(err, SimulateError::BadLine { line: 2, .. }), "{err}");

        let err = run(EnvKind::InvertedPendulum, Start::Reset(Some(0)), "nan\n").unwrap_err();
        assert!(matches!(err, SimulateError::BadLine { line: 1, .. }), "{err}");
    }

    #[test]
    fn wrong_state_length_is_rejected() {
        let err = run(EnvKind::CartPole2d, Start::State(vec![0.0; 4]), "").unwrap_err();
        assert!(
            matches!(err, SimulateError::State(EnvError::StateDim { expected: 8, got: 4, .. })),
            "{err}"
        );
    }

    #[test]
    fn seeded_reset_is_reproducible() {
        let a = run(EnvKind::InvertedPendulum, Start::Reset(Some(42)), "1\n-1\n").unwrap();
        let b = run(EnvKind::InvertedPendulum, Start::Reset(Some(42)), "1\n-1\n").unwrap();
        let c = run(EnvKind::InvertedPendulum, Start::Reset(Some(43)), "1\n-1\n").unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.starts_with("x,theta,x_dot,theta_dot\n"));
    }
}
