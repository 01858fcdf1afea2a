//! The one error type of the session layer and the request validation in front of it.
//! Each variant names the field or the limit; `grpc::status` maps each to exactly one
//! gRPC code. Nothing was changed when one of these is returned.

use crate::store::StoreError;
use adaspace_core::SpaceError;

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The core refused a value (box, size, depth, error function, batch values).
    #[error(transparent)]
    Space(#[from] SpaceError),
    #[error("session_id {id:?} is not a session id (a UUID)")]
    BadId { id: String },
    #[error("session {id} not found")]
    NotFound { id: String },
    #[error("name must be 1..={max} characters of [A-Za-z0-9._-], got {got:?}")]
    BadName { got: String, max: usize },
    #[error("name {name:?} is already used by session {id}")]
    NameTaken { name: String, id: String },
    #[error("sessions limit reached: at most {max} live sessions")]
    TooManySessions { max: usize },
    #[error("{field} must be in {min}..={max}, got {got}")]
    OutOfRange { field: &'static str, got: u64, min: u64, max: u64 },
    #[error("k = {k} is above the session size {size}")]
    KAboveSize { k: u32, size: usize },
    #[error("the response would take up to {bytes} bytes, above the message limit of {max} bytes (--max-message-bytes): send fewer proto-actions or a smaller k")]
    ResponseTooLarge { bytes: u64, max: usize },
    #[error("proto_actions is empty: send at least one proto-action of {dims} values")]
    EmptyBatch { dims: usize },
    #[error("{field}: unknown enum value {value}")]
    UnknownEnum { field: &'static str, value: i32 },
    #[error("policy mode is off: session {id} never adapts (UpdateSession to change it)")]
    AdaptationOff { id: String },
    #[error("adaptation of session {id} did not finish within the call deadline; it goes on in the background")]
    Deadline { id: String },
    #[error(
        "the call deadline leaves under {min_ms} ms to adapt session {id}; nothing was started"
    )]
    DeadlineTooShort { id: String, min_ms: u64 },
    #[error("the server is shutting down")]
    ShuttingDown,
    #[error("session {id} could not be persisted, nothing was swapped: {source}")]
    Persist { id: String, source: StoreError },
    #[error("a background task of the session failed: {0}")]
    Worker(#[source] tokio::task::JoinError),
}
