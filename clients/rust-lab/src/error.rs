//! The lab's one error type. Running an agent (its networks, its action set, its
//! simulator) fails with the agent's [`AgentError`], which this wraps; the variants here
//! are what only the lab does: reading and writing result files, drawing, parsing its
//! command-line specs (arms, composites, comparisons).

use std::path::PathBuf;

use adaspace_agent::action_space::ActionSpaceError;
use adaspace_agent::agent::AgentError;
use adaspace_agent::ddpg::DdpgError;
use adaspace_agent::env::EnvError;

use crate::experiment::composites::ReadError;
use crate::multicart::MultiCartError;

/// Why an experiment, an evaluation or a report stopped.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// The agent, its action set or its simulator failed.
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Poles(#[from] MultiCartError),
    /// A configuration that cannot run (the message names the setting and the limit).
    #[error("{0}")]
    Config(String),
    #[error("no checkpoints given")]
    NoCheckpoints,
    #[error("{path}: {cause}")]
    Io { path: PathBuf, cause: std::io::Error },
    #[error("writing results: {0}")]
    Write(std::io::Error),
    #[error("writing {path}: {cause}")]
    Csv { path: PathBuf, cause: csv::Error },
    #[error("writing results.json: {0}")]
    Json(serde_json::Error),
    #[error("drawing {path}: {reason}")]
    Draw { path: PathBuf, reason: String },
    /// A result file this lab wrote does not read back (`reason` names line and column).
    #[error("reading {path}: {reason}")]
    Results { path: PathBuf, reason: String },
    #[error("{path}: {cause}")]
    Episodes { path: PathBuf, cause: ReadError },
    #[error("{path}, line {line}: {reason}")]
    SetFile { path: PathBuf, line: usize, reason: String },
    #[error(
        "bad arm {0:?}: expected uniform:SIZE, adaptive:SIZE:ITERATIONS or grid:PER_AXIS, \
         optionally followed by :reach and/or :floorLEVEL (floor: adaptive arms only)"
    )]
    Arm(String),
    #[error("bad composite {0:?}: expected agent seeds joined by '+', e.g. 4+5+6")]
    Composite(String),
    #[error("bad training run {0:?}: expected LABEL=DIR")]
    TrainingRun(String),
    #[error("bad comparison {0:?}: expected ARM_A=ARM_B")]
    Comparison(String),
    #[error("no rows for the floor arm {0:?}")]
    NoFloor(String),
    /// One cell of the experiment's grid failed.
    #[error("size {size}, K ratio {k_ratio}, seed {seed}: {cause}")]
    Cell { size: u64, k_ratio: f64, seed: u64, cause: Box<LabError> },
}

// The cause is written into each message above, so no variant also returns it as its
// `source()`: a chain printer (anyhow's `{:#}`) would print it twice.
impl From<std::io::Error> for LabError {
    fn from(e: std::io::Error) -> Self {
        Self::Write(e)
    }
}

impl From<serde_json::Error> for LabError {
    fn from(e: serde_json::Error) -> Self {
        Self::Json(e)
    }
}

// The agent's parts fail with their own errors; `?` lifts them through the agent's.
impl From<DdpgError> for LabError {
    fn from(e: DdpgError) -> Self {
        Self::Agent(e.into())
    }
}

impl From<ActionSpaceError> for LabError {
    fn from(e: ActionSpaceError) -> Self {
        Self::Agent(e.into())
    }
}

impl From<EnvError> for LabError {
    fn from(e: EnvError) -> Self {
        Self::Agent(e.into())
    }
}

/// A `map_err` for an I/O failure on `path`.
pub(crate) fn io_error(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> LabError {
    let path = path.to_path_buf();
    move |source| LabError::Io { path, cause: source }
}
