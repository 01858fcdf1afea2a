//! Session-affine routing over several replicas, with no lookup service: a session id
//! names its owner node (`<node>.<uuid>`), so every call goes straight to the replica
//! that holds it.
//!
//! - [`RoutingClient::connect`] asks every target `GetServerInfo` once, to learn which
//!   target is which node.
//! - `CreateSession` goes, for a named session, to the node the name hashes to (FNV-1a
//!   64 of the name's UTF-8 bytes, modulo the number of nodes, over the node ids sorted
//!   as strings: the Python client computes the same), so a job that recreates its
//!   session by name lands on the same replica; an unnamed one to the least-loaded node
//!   (fewest points in use per `GetServerInfo`, ties by node id).
//! - Every other call by the id's node. A replica that does not hold the session answers
//!   FAILED_PRECONDITION naming the owner in the [`OWNER_NODE_TRAILER`] trailer (in
//!   band, `RpcStatus.owner_node`): [`RoutingClient::call`] follows it (a session that
//!   moved with `adaspace drain`) and remembers where the session now is. It follows at
//!   most [`MAX_HOPS`] redirects, and stops at once when one leads back to a node it
//!   already asked (two replicas each saying the other holds the session): a loop is
//!   FAILED_PRECONDITION naming the nodes in the order they were asked.
//! - Plain-UUID ids (single-node servers, sessions from before node ids) go to the first
//!   target unless a redirect taught otherwise.

use std::{
    collections::{BTreeMap, HashMap},
    future::Future,
    sync::{Arc, Mutex},
};

use tonic::{transport::Channel, Code, Status};

use crate::{
    v1::{self as pb, action_space_client::ActionSpaceClient},
    OWNER_NODE_TRAILER,
};

/// How many redirects one call follows before giving up (a moved session is one hop).
pub const MAX_HOPS: usize = 3;

/// Why a routing client could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RoutingError {
    #[error("{target}: not a valid endpoint: {cause}")]
    Target { target: String, cause: tonic::codegen::http::uri::InvalidUri },
    #[error("{target}: GetServerInfo: {status}")]
    Info { target: String, status: Status },
    #[error("{target} has no node id (--node-id): with several targets every replica needs one")]
    NoNodeId { target: String },
    #[error("{a} and {b} are both node {node}")]
    Duplicate { node: String, a: String, b: String },
    #[error("no targets")]
    Empty,
}

/// FNV-1a 64: the name → node hash (stable across languages and releases).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The node a FAILED_PRECONDITION names as the session's owner, if it is one: read from
/// the [`OWNER_NODE_TRAILER`] trailer, never from the message (whose wording is for
/// people and may change).
pub fn owner_of(status: &Status) -> Option<String> {
    if status.code() != Code::FailedPrecondition {
        return None;
    }
    let owner = status.metadata().get(OWNER_NODE_TRAILER)?.to_str().ok()?;
    valid_node(owner).then(|| owner.to_owned())
}

/// The owner an in-band NearestActions error names (`RpcStatus.owner_node`), if it is a
/// FAILED_PRECONDITION naming one.
pub fn owner_in_band(status: &pb::RpcStatus) -> Option<String> {
    let named = status.code == Code::FailedPrecondition as i32 && valid_node(&status.owner_node);
    named.then(|| status.owner_node.clone())
}

/// Node ids are `[a-z0-9-]+`; anything else is not a node this client could know.
fn valid_node(node: &str) -> bool {
    !node.is_empty()
        && node.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

/// The node part of a session id (`None` for a plain UUID).
pub fn node_of(session_id: &str) -> Option<&str> {
    session_id.split_once('.').map(|(n, _)| n)
}

/// A client over several replicas that routes each call to the session's owner.
#[derive(Debug, Clone)]
pub struct RoutingClient {
    /// node id → client; a single target without a node id is under "".
    nodes: BTreeMap<String, (String, ActionSpaceClient<Channel>)>,
    /// Sessions that were found elsewhere than their id says (moved): id → node.
    moved: Arc<Mutex<HashMap<String, String>>>,
}

impl RoutingClient {
    /// Connects to every target (`http://host:port`) and learns its node id.
    pub async fn connect(targets: &[String]) -> Result<Self, RoutingError> {
        if targets.is_empty() {
            return Err(RoutingError::Empty);
        }
        let mut nodes: BTreeMap<String, (String, ActionSpaceClient<Channel>)> = BTreeMap::new();
        for target in targets {
            let channel = Channel::from_shared(target.clone())
                .map_err(|source| RoutingError::Target { target: target.clone(), cause: source })?
                .connect_lazy();
            let mut client = ActionSpaceClient::new(channel)
                .max_decoding_message_size(usize::MAX)
                .max_encoding_message_size(usize::MAX);
            let info = client
                .get_server_info(pb::GetServerInfoRequest {})
                .await
                .map_err(|status| RoutingError::Info { target: target.clone(), status })?
                .into_inner();
            if info.node_id.is_empty() && targets.len() > 1 {
                return Err(RoutingError::NoNodeId { target: target.clone() });
            }
            if let Some((other, _)) = nodes.get(&info.node_id) {
                return Err(RoutingError::Duplicate {
                    node: info.node_id,
                    a: other.clone(),
                    b: target.clone(),
                });
            }
            nodes.insert(info.node_id, (target.clone(), client));
        }
        Ok(Self { nodes, moved: Arc::default() })
    }

    /// The node ids, sorted.
    pub fn node_ids(&self) -> Vec<&str> {
        self.nodes.keys().map(String::as_str).collect()
    }

    /// The client of node `node`.
    pub fn node(&self, node: &str) -> Option<ActionSpaceClient<Channel>> {
        self.nodes.get(node).map(|(_, c)| c.clone())
    }

    /// The address of node `node`, as it was given.
    pub fn target(&self, node: &str) -> Option<&str> {
        self.nodes.get(node).map(|(t, _)| t.as_str())
    }

    /// The node a session named `name` is created on.
    pub fn node_for_name(&self, name: &str) -> &str {
        let i = (fnv1a64(name.as_bytes()) % self.nodes.len() as u64) as usize;
        self.nodes.keys().nth(i).expect("i < len")
    }

    /// The node calls for `session_id` go to now.
    pub fn node_for_session(&self, session_id: &str) -> String {
        let moved = self.moved.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(n) = moved.get(session_id) {
            return n.clone();
        }
        match node_of(session_id) {
            Some(n) if self.nodes.contains_key(n) => n.to_owned(),
            // A plain UUID, or a node we were not given: the first target (whose answer
            // names the owner if it is not).
            _ => self.nodes.keys().next().expect("not empty").clone(),
        }
    }

    /// Remembers that `session_id` is now on `node` (a redirect was followed).
    pub fn learn(&self, session_id: &str, node: &str) {
        let mut moved = self.moved.lock().unwrap_or_else(|p| p.into_inner());
        moved.insert(session_id.to_owned(), node.to_owned());
    }

    /// The client for `session_id`.
    pub fn for_session(&self, session_id: &str) -> ActionSpaceClient<Channel> {
        let node = self.node_for_session(session_id);
        self.node(&node).unwrap_or_else(|| self.nodes.values().next().expect("not empty").1.clone())
    }

    /// Creates a session on the node its name hashes to, or the least-loaded if unnamed.
    pub async fn create_session(
        &self,
        req: pb::CreateSessionRequest,
    ) -> Result<pb::Session, Status> {
        let node = if req.name.is_empty() {
            self.least_loaded().await?
        } else {
            self.node_for_name(&req.name).to_owned()
        };
        let mut c = self.node(&node).expect("a known node");
        Ok(c.create_session(req).await?.into_inner())
    }

    /// The node with the fewest points in use (ties: the smaller node id).
    pub async fn least_loaded(&self) -> Result<String, Status> {
        let mut best: Option<(u64, String)> = None;
        for (node, (_, c)) in &self.nodes {
            let info = c.clone().get_server_info(pb::GetServerInfoRequest {}).await?.into_inner();
            if best.as_ref().is_none_or(|(p, _)| info.points_in_use < *p) {
                best = Some((info.points_in_use, node.clone()));
            }
        }
        Ok(best.expect("not empty").1)
    }

    /// Runs `f` against the replica that owns `session_id`, following (and
    /// remembering) a FAILED_PRECONDITION that names another owner.
    pub async fn call<T, F, Fut>(&self, session_id: &str, mut f: F) -> Result<T, Status>
    where
        F: FnMut(ActionSpaceClient<Channel>) -> Fut,
        Fut: Future<Output = Result<T, Status>>,
    {
        let mut node = self.node_for_session(session_id);
        let mut asked = vec![node.clone()];
        loop {
            let client = self.node(&node).expect("a known node");
            let status = match f(client).await {
                Err(s) => s,
                ok => return ok,
            };
            let owner = match owner_of(&status) {
                Some(owner) if owner != node && self.nodes.contains_key(&owner) => owner,
                _ => return Err(status),
            };
            if asked.contains(&owner) {
                asked.push(owner);
                return Err(Status::failed_precondition(format!(
                    "session {session_id}: redirect loop between nodes {}: each says another \
                     holds the session (last: {})",
                    asked.join(" -> "),
                    status.message()
                )));
            }
            if asked.len() > MAX_HOPS {
                return Err(Status::failed_precondition(format!(
                    "session {session_id}: more than {MAX_HOPS} redirects ({}); last: {}",
                    asked.join(" -> "),
                    status.message()
                )));
            }
            self.learn(session_id, &owner);
            asked.push(owner.clone());
            node = owner;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owners_are_read_from_the_trailer_and_the_in_band_field_not_the_message() {
        let mut wrong = Status::failed_precondition("reworded: ask elsewhere");
        wrong.metadata_mut().insert(OWNER_NODE_TRAILER, "eu-3".parse().unwrap());
        assert_eq!(owner_of(&wrong).as_deref(), Some("eu-3"));
        // The English phrase alone names no owner.
        let phrase_only = Status::failed_precondition("session x moved: send the call to node 1");
        assert_eq!(owner_of(&phrase_only), None);
        let mut not_a_redirect = Status::not_found("session x not found");
        not_a_redirect.metadata_mut().insert(OWNER_NODE_TRAILER, "1".parse().unwrap());
        assert_eq!(owner_of(&not_a_redirect), None);
        let in_band = pb::RpcStatus {
            code: Code::FailedPrecondition as i32,
            message: "reworded".into(),
            owner_node: "2".into(),
        };
        assert_eq!(owner_in_band(&in_band).as_deref(), Some("2"));
        assert_eq!(owner_in_band(&pb::RpcStatus { owner_node: String::new(), ..in_band }), None);
        assert_eq!(node_of("2.6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f"), Some("2"));
        assert_eq!(node_of("6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f"), None);
        // The published vectors of FNV-1a 64, so the Python client can check the same.
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
