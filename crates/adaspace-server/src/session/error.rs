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
    /// `id` is already bounded ([`echo`]): a client may send megabytes.
    #[error("session_id {id} is not a session id (a UUID or <node>.<UUID>)")]
    BadId { id: String },
    /// The id names another node and this replica does not hold it: the client routed
    /// it wrong. Clients find the owner in the message's last words (`send the call to
    /// node N`) or the `adaspace-owner-node` trailer.
    #[error("session {id} is owned by node {owner}, {}: send the call to node {owner}", this_node(.here.as_deref()))]
    WrongNode { id: String, owner: String, here: Option<String> },
    /// The session was moved away from this replica (`adaspace drain`).
    #[error("session {id} moved to node {owner}: send the call to node {owner}")]
    Moved { id: String, owner: String },
    /// Sealed by an export in progress: it answers queries but does not change.
    #[error("session {id} is being moved (sealed by an export for {secs} s more): it answers queries but does not adapt or change its policy until the move ends")]
    Sealed { id: String, secs: u64 },
    /// ImportSession of an id this replica already holds.
    #[error("session {id} already exists on this node")]
    IdTaken { id: String },
    #[error("moved_to: {0}")]
    BadNodeId(super::BadNodeId),
    /// A move transition its state does not allow (`session::moves`).
    #[error(transparent)]
    Move(super::moves::MoveRefused),
    /// ImportSession data that is not a whole adaspace export.
    #[error("data is not a valid adaspace session export: {why}")]
    BadExport { why: String },
    #[error("session {id} not found")]
    NotFound { id: String },
    /// The session was deleted while the call ran (an adaptation above all): whatever it
    /// would have changed was dropped with the session. NOT_FOUND, like any call on it
    /// afterwards.
    #[error("session {id} was deleted during the call; nothing was swapped")]
    Deleted { id: String },
    /// `got` is already bounded ([`echo`]).
    #[error("name must be 1..={max} characters of [A-Za-z0-9._-], got {got}")]
    BadName { got: String, max: usize },
    #[error("{field} is required")]
    Missing { field: &'static str },
    /// Actions travel as float32: a box float32 cannot hold would answer with infinities
    /// or collapse an axis to one value.
    #[error("{field}[{axis}] = {got}: {why}")]
    BeyondFloat32 { field: &'static str, axis: usize, got: String, why: String },
    #[error("name {name:?} is already used by session {id}")]
    NameTaken { name: String, id: String },
    #[error("sessions limit reached: at most {max} live sessions")]
    TooManySessions { max: usize },
    #[error("memory budget reached: --max-total-points {budget}, {used} points in use by {sessions} sessions, this session asks for {asked}")]
    OverBudget { budget: u64, used: u64, sessions: usize, asked: u64 },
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
    /// Versions never wrap: at the last one a session serves on but cannot swap.
    #[error(
        "session {id} is at version {max}, the last one: it serves on but cannot adapt any more"
    )]
    LastVersion { id: String, max: u64 },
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
    #[error("session {id} could not be persisted, nothing was swapped: {cause}")]
    Persist { id: String, cause: StoreError },
    #[error("a background task of the session failed: {0}")]
    Worker(tokio::task::JoinError),
}

// By hand, not `#[from]`: the message holds the cause, and a `source()` too would print
// it twice wherever the chain is printed.
impl From<super::BadNodeId> for SessionError {
    fn from(e: super::BadNodeId) -> Self {
        Self::BadNodeId(e)
    }
}

/// Where a wrong-node call landed, as `WrongNode` says it: a node-less server has no id
/// to name.
fn this_node(here: Option<&str>) -> String {
    match here {
        Some(node) => format!("not this node ({node})"),
        None => "and this server has no node id (--node-id; it is a single-node server)".into(),
    }
}

/// The most characters of a client-supplied string a message repeats.
pub const ECHO_CHARS: usize = 64;

/// A client-supplied string as an error message may show it: quoted, at most
/// [`ECHO_CHARS`] characters, and its length when it was cut. A status message travels in
/// a header (`grpc-message`); echoing a 100 000-character value whole made the transport
/// refuse the header and the client saw RESOURCE_EXHAUSTED instead of our status.
pub fn echo(s: &str) -> String {
    let n = s.chars().count();
    if n <= ECHO_CHARS {
        format!("{s:?}")
    } else {
        let head: String = s.chars().take(ECHO_CHARS).collect();
        format!("{:?}… ({n} chars)", head)
    }
}

/// The core's, shared with the embedded mode's messages.
pub use adaspace_core::echo_f64;

impl From<adaspace_session::AdaptError> for SessionError {
    fn from(e: adaspace_session::AdaptError) -> Self {
        match e {
            adaspace_session::AdaptError::LastVersion { id, max } => Self::LastVersion { id, max },
            adaspace_session::AdaptError::Space(e) => Self::Space(e),
        }
    }
}

impl From<adaspace_core::BeyondFloat32> for SessionError {
    fn from(e: adaspace_core::BeyondFloat32) -> Self {
        Self::BeyondFloat32 { field: e.field, axis: e.axis, got: e.got, why: e.why }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn echoes_are_bounded() {
        assert_eq!(echo("abc"), "\"abc\"");
        let long = "x".repeat(100_000);
        let e = echo(&long);
        assert_eq!(e, format!("\"{}\"… (100000 chars)", "x".repeat(64)));
        assert_eq!(echo_f64(1e308), "1e308");
        assert_eq!(echo_f64(-1e-300), "-1e-300");
        assert_eq!(echo_f64(0.25), "0.25");
    }
}
