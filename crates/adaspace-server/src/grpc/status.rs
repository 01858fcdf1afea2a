//! The one map from domain errors to gRPC status codes. Exhaustive on purpose: a new
//! error variant does not compile until it has a code here.
//!
//! The rule: a request that is wrong in itself (shape, value, or over a per-request
//! limit the client can meet by changing it) is INVALID_ARGUMENT; a server capacity
//! (the sessions limit) is RESOURCE_EXHAUSTED; a name in use is ALREADY_EXISTS; an
//! absent session NOT_FOUND; a request the session's state refuses FAILED_PRECONDITION.

use tonic::{Code, Status};

use crate::session::{moves::MoveRefused, SessionError};
use adaspace_core::SpaceError;
use adaspace_proto::{v1::RpcStatus, OWNER_NODE_TRAILER};

pub fn code_of(e: &SessionError) -> Code {
    match e {
        SessionError::Space(s) => match s {
            SpaceError::Dims { .. }
            | SpaceError::BoundsLength { .. }
            | SpaceError::NonFiniteBound { .. }
            | SpaceError::EmptyAxis { .. }
            | SpaceError::Size { .. }
            | SpaceError::MaxDepth { .. }
            | SpaceError::Power { .. }
            | SpaceError::ErrorFnName { .. }
            | SpaceError::Ragged { .. }
            | SpaceError::NonFiniteValue { .. }
            | SpaceError::ZeroK
            | SpaceError::HoldoutFraction { .. }
            | SpaceError::HalfLife { .. }
            | SpaceError::Interval { .. }
            | SpaceError::IntervalOrder { .. }
            | SpaceError::MinLevelSize { .. }
            | SpaceError::MinLevelDepth { .. }
            | SpaceError::ExpansionName { .. }
            | SpaceError::SplitDims { .. }
            | SpaceError::SplitExpansion { .. }
            | SpaceError::SplitName { .. }
            | SpaceError::SplitChange { .. } => Code::InvalidArgument,
            // Only snapshots on disk are checked this way, never a request.
            SpaceError::Snapshot { .. } => Code::DataLoss,
        },
        SessionError::BadId { .. }
        | SessionError::BadExport { .. }
        | SessionError::BadNodeId(_)
        | SessionError::BadName { .. }
        | SessionError::OutOfRange { .. }
        | SessionError::KAboveSize { .. }
        | SessionError::EmptyBatch { .. }
        | SessionError::ResponseTooLarge { .. }
        | SessionError::UnknownEnum { .. }
        | SessionError::Missing { .. }
        | SessionError::BeyondFloat32 { .. } => Code::InvalidArgument,
        SessionError::NotFound { .. } | SessionError::Deleted { .. } => Code::NotFound,
        SessionError::NameTaken { .. } | SessionError::IdTaken { .. } => Code::AlreadyExists,
        SessionError::TooManySessions { .. } | SessionError::OverBudget { .. } => {
            Code::ResourceExhausted
        }
        // The wrong replica is never NOT_FOUND: the session exists, elsewhere, and the
        // client can be told where.
        SessionError::AdaptationOff { .. }
        | SessionError::LastVersion { .. }
        | SessionError::WrongNode { .. }
        | SessionError::Moved { .. }
        | SessionError::Sealed { .. } => Code::FailedPrecondition,
        SessionError::Deadline { .. } | SessionError::DeadlineTooShort { .. } => {
            Code::DeadlineExceeded
        }
        SessionError::Move(m) => match m {
            MoveRefused::ToSelf { .. } => Code::InvalidArgument,
            // The source moved on past the copy: retry the move from a fresh export.
            MoveRefused::MovedPast { .. } => Code::Aborted,
            MoveRefused::OwnOldExport { .. }
            | MoveRefused::OlderThanMove { .. }
            | MoveRefused::NotImported { .. }
            | MoveRefused::MovedElsewhere { .. } => Code::FailedPrecondition,
            MoveRefused::Held { .. } => Code::AlreadyExists,
        },
        SessionError::ShuttingDown => Code::Unavailable,
        SessionError::Persist { .. } | SessionError::Worker(_) => Code::Internal,
    }
}

/// The longest status message sent. Each variant already bounds what it echoes of the
/// client (`session::echo`); this is the backstop for a value echoed through a message
/// this crate does not format (the core's), since the message travels in a header
/// that the transport refuses past 16 KiB.
pub const MAX_MESSAGE_CHARS: usize = 1024;

/// `e`'s message, cut to [`MAX_MESSAGE_CHARS`] characters.
pub fn message_of(e: &SessionError) -> String {
    let mut m = e.to_string();
    if m.chars().count() > MAX_MESSAGE_CHARS {
        let n = m.chars().count();
        m = m.chars().take(MAX_MESSAGE_CHARS).collect();
        m.push_str(&format!("… (message cut, {n} chars)"));
    }
    m
}

/// The node that owns the session `e` is about, when `e` says the call went to the
/// wrong replica.
pub fn owner_of(e: &SessionError) -> Option<&str> {
    match e {
        SessionError::WrongNode { owner, .. } | SessionError::Moved { owner, .. } => Some(owner),
        _ => None,
    }
}

impl From<SessionError> for Status {
    fn from(e: SessionError) -> Self {
        let mut status = Status::new(code_of(&e), message_of(&e));
        if let Some(owner) = owner_of(&e) {
            // Node ids are [a-z0-9-]: always a valid header value.
            if let Ok(v) = owner.parse() {
                status.metadata_mut().insert(OWNER_NODE_TRAILER, v);
            }
        }
        status
    }
}

/// The in-band form, for a NearestActions response.
pub fn rpc_status(e: &SessionError) -> RpcStatus {
    RpcStatus {
        code: code_of(e) as i32,
        message: message_of(e),
        owner_node: owner_of(e).unwrap_or_default().to_owned(),
    }
}
