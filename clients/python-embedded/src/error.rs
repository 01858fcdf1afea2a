//! The one error type of the embedded session. Each variant names the field or the limit
//! and says which of the gRPC client's exceptions it raises ([`Code`]), so a program sees
//! the same exception class whichever kind of session it uses. The messages are the
//! server's where the same check fails there
//! (`crates/adaspace-server/src/session/error.rs`).

use std::path::PathBuf;

use adaspace_core::SpaceError;
use adaspace_store::FileError;

/// The `adaspace.errors` class a variant raises (the gRPC status the server would send).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Code {
    InvalidArgument,
    FailedPrecondition,
    DeadlineExceeded,
    DataLoss,
    Internal,
    NotFound,
    /// `adaspace.StreamClosed`: the gRPC client's error for a closed handle.
    StreamClosed,
}

impl Code {
    /// The class name in `adaspace.errors`.
    pub fn class_name(self) -> &'static str {
        match self {
            Self::InvalidArgument => "InvalidArgument",
            Self::FailedPrecondition => "FailedPrecondition",
            Self::DeadlineExceeded => "DeadlineExceeded",
            Self::DataLoss => "DataLoss",
            Self::NotFound => "NotFound",
            Self::Internal => "Internal",
            Self::StreamClosed => "StreamClosed",
        }
    }
}

/// Why the embedded session refused a call. Nothing was changed when one is returned.
#[derive(Debug, thiserror::Error)]
pub enum EmbedError {
    /// The core refused a value (box, size, depth, error function, holdout, floor, batch).
    #[error(transparent)]
    Space(#[from] SpaceError),
    #[error("name must be 1..={max} characters of [A-Za-z0-9._-], got {got}")]
    BadName { got: String, max: usize },
    /// Actions come back as float32, as on the wire: a box float32 cannot hold would
    /// answer with infinities or collapse an axis.
    #[error(transparent)]
    BeyondFloat32(#[from] adaspace_core::BeyondFloat32),
    #[error("{field} must be in {min}..={max}, got {got}")]
    OutOfRange { field: &'static str, got: u64, min: u64, max: u64 },
    /// A value the gRPC client refuses before sending (its message, too).
    #[error("{0}")]
    Client(String),
    #[error("k = {k} is above the session size {size}")]
    KAboveSize { k: u64, size: usize },
    #[error("proto_actions is empty: send at least one proto-action of {dims} values")]
    EmptyBatch { dims: usize },
    #[error("policy mode is off: session {id} never adapts (update_policy to change it)")]
    AdaptationOff { id: String },
    /// The server's `LastVersion`: versions never wrap.
    #[error(
        "session {id} is at version {max}, the last one: it serves on but cannot adapt any more"
    )]
    LastVersion { id: String, max: u64 },
    #[error("adaptation of session {id} did not finish within the call deadline; it goes on in the background")]
    Deadline { id: String },
    #[error("session {id} handle is closed")]
    Closed { id: String },
    /// `fork()` copies memory, not threads: the child has the set but no worker.
    #[error("session {id} was inherited through fork(): this process has no adaptation thread for it, so it answers queries from the set it had at the fork but does not record, adapt or change policy; create the session in this process (or share one through the gRPC server)")]
    Forked { id: String },
    #[error("the adaptation thread of session {id} is gone")]
    WorkerGone { id: String },
    /// The server's `Persist`, with its message: durable before visible, so a failed
    /// write changes nothing (at creation: no session).
    #[error("session {id} could not be persisted, nothing was swapped: {cause}")]
    Persist { id: String, cause: FileError },
    /// The file holds another session than the constructor describes.
    #[error("{path} holds session {id} with another spec ({diff}; file vs asked): pass the spec it was made with, or open it with Session.open(path), or use another path")]
    SpecMismatch { path: PathBuf, id: String, diff: String },
    /// The file is damaged or is not one this build can serve: decoding or the server's
    /// restore checks refused it. Nothing was changed, the file included.
    #[error("{path} is not a session file this build can serve: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    /// The file could not be read (permissions, a directory, an I/O error).
    #[error("cannot read the session file: {cause}")]
    Unreadable { cause: FileError },
    #[error("no session file at {path}")]
    NoFile { path: PathBuf },
    /// The path may not be used: it is not a regular file, or a running server holds
    /// its directory (the message names the server's pid).
    #[error("{cause}")]
    Unusable { cause: FileError },
}

impl From<adaspace_session::AdaptError> for EmbedError {
    fn from(e: adaspace_session::AdaptError) -> Self {
        match e {
            adaspace_session::AdaptError::LastVersion { id, max } => Self::LastVersion { id, max },
            adaspace_session::AdaptError::Space(e) => Self::Space(e),
        }
    }
}

impl EmbedError {
    pub fn code(&self) -> Code {
        match self {
            Self::Space(SpaceError::Snapshot { .. }) => Code::DataLoss,
            Self::Space(_)
            | Self::BadName { .. }
            | Self::BeyondFloat32(_)
            | Self::OutOfRange { .. }
            | Self::Client(_)
            | Self::KAboveSize { .. }
            | Self::EmptyBatch { .. } => Code::InvalidArgument,
            Self::AdaptationOff { .. } | Self::Forked { .. } | Self::LastVersion { .. } => {
                Code::FailedPrecondition
            }
            Self::Deadline { .. } => Code::DeadlineExceeded,
            Self::Closed { .. } => Code::StreamClosed,
            Self::SpecMismatch { .. } | Self::Unusable { .. } => Code::FailedPrecondition,
            Self::Corrupt { .. } => Code::DataLoss,
            Self::NoFile { .. } => Code::NotFound,
            Self::WorkerGone { .. } | Self::Persist { .. } | Self::Unreadable { .. } => {
                Code::Internal
            }
        }
    }
}
