//! Generated protobuf and gRPC types for `adaspace.v1`, plus the descriptor set that
//! server reflection serves. Generated at build time by this crate's `build.rs` from the repository's `proto/`; never edited by hand.

#![allow(missing_docs, clippy::all, clippy::pedantic, missing_debug_implementations)]

/// `adaspace.v1`: messages, the `ActionSpace` client and server.
pub mod v1 {
    tonic::include_proto!("adaspace.v1");
}

/// The encoded `FileDescriptorSet` of every file in `proto/`, for tonic-reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/adaspace_descriptor.bin"));

/// The trailer (response metadata) that names a session's owner node on a wrong-replica
/// FAILED_PRECONDITION; the in-band form is `RpcStatus.owner_node`. Routing clients read
/// this, never the status message, whose wording is for people.
pub const OWNER_NODE_TRAILER: &str = "adaspace-owner-node";

/// Session-affine routing over several replicas (`<node>.<uuid>` ids).
pub mod routing;
