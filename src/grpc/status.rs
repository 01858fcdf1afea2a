//! The one map from domain errors to gRPC status codes. Exhaustive on purpose: a new
//! error variant does not compile until it has a code here.
//!
//! The rule: a request that is wrong in itself (shape, value, or over a per-request
//! limit the client can meet by changing it) is INVALID_ARGUMENT; a server capacity
//! (the sessions limit) is RESOURCE_EXHAUSTED; a name in use is ALREADY_EXISTS; an
//! absent session NOT_FOUND; a request the session's state refuses FAILED_PRECONDITION.

use tonic::{Code, Status};

use crate::session::SessionError;
use adaspace_core::SpaceError;
use adaspace_proto::v1::RpcStatus;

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
            | SpaceError::ZeroK => Code::InvalidArgument,
            // Only snapshots on disk are checked this way, never a request.
            SpaceError::Snapshot { .. } => Code::DataLoss,
        },
        SessionError::BadId { .. }
        | SessionError::BadName { .. }
        | SessionError::OutOfRange { .. }
        | SessionError::KAboveSize { .. }
        | SessionError::EmptyBatch { .. }
        | SessionError::ResponseTooLarge { .. }
        | SessionError::UnknownEnum { .. } => Code::InvalidArgument,
        SessionError::NotFound { .. } => Code::NotFound,
        SessionError::NameTaken { .. } => Code::AlreadyExists,
        SessionError::TooManySessions { .. } => Code::ResourceExhausted,
        SessionError::AdaptationOff { .. } => Code::FailedPrecondition,
        SessionError::Deadline { .. } | SessionError::DeadlineTooShort { .. } => {
            Code::DeadlineExceeded
        }
        SessionError::ShuttingDown => Code::Unavailable,
        SessionError::Persist { .. } | SessionError::Worker(_) => Code::Internal,
    }
}

impl From<SessionError> for Status {
    fn from(e: SessionError) -> Self {
        Status::new(code_of(&e), e.to_string())
    }
}

/// The in-band form, for a NearestActions response.
pub fn rpc_status(e: &SessionError) -> RpcStatus {
    RpcStatus { code: code_of(e) as i32, message: e.to_string() }
}
