//! Node ids and the two forms of session id, so that a session id names the replica
//! that owns it and any client can route a call by the id alone (no lookup service).
//!
//! A replica with a node id issues `<node>.<uuid>`; one without (a single-node server)
//! issues a plain UUID, as every build before node ids did, and both forms are accepted
//! everywhere. Ids are compared in canonical form: the node part as given (it is
//! lower-case by construction), the UUID part hyphenated lower-case whatever form the
//! client sent it in (simple, braced, urn, any case: the hardening rule kept as it was).

use std::fmt;

/// The longest node id: a StatefulSet ordinal is a few digits, a hand-chosen name is
/// short; 32 keeps session ids (node + `.` + 36) well within one log field.
pub const MAX_NODE_ID_CHARS: usize = 32;

/// A replica's node id: 1..=[`MAX_NODE_ID_CHARS`] characters of `[a-z0-9-]`. No `.`:
/// it separates the node from the UUID in a session id.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(String);

/// Why a node id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("node id must be 1..={MAX_NODE_ID_CHARS} characters of [a-z0-9-], got {got}")]
pub struct BadNodeId {
    /// Already bounded (`echo`).
    pub got: String,
}

impl NodeId {
    pub fn new(s: &str) -> Result<Self, BadNodeId> {
        let ok = !s.is_empty()
            && s.len() <= MAX_NODE_ID_CHARS
            && s.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if ok {
            Ok(Self(s.to_owned()))
        } else {
            Err(BadNodeId { got: super::echo(s) })
        }
    }

    /// The StatefulSet ordinal of a pod's hostname (`adaspace-2` → `2`): the digits
    /// after the last `-`. `None` when the hostname has none (a laptop, a plain
    /// container): that server is single-node and issues plain UUIDs.
    pub fn from_hostname(hostname: &str) -> Option<Self> {
        let (_, ordinal) = hostname.trim().rsplit_once('-')?;
        if ordinal.is_empty() || !ordinal.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        Self::new(ordinal).ok()
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A parsed session id: the owner node it names (none for a plain UUID) and its
/// canonical string, the registry's key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionId {
    pub node: Option<NodeId>,
    pub canonical: String,
}

impl SessionId {
    /// A new id for a session created on `node`.
    pub fn generate(node: Option<&NodeId>) -> Self {
        let uuid = uuid::Uuid::new_v4().hyphenated().to_string();
        match node {
            Some(n) => Self { node: Some(n.clone()), canonical: format!("{n}.{uuid}") },
            None => Self { node: None, canonical: uuid },
        }
    }

    /// Exactly the two forms: a UUID, or `<node>.<uuid>` with a valid node id (upper
    /// case in the node part is folded, as it is in the UUID part). `None` otherwise.
    pub fn parse(id: &str) -> Option<Self> {
        let uuid = |s: &str| uuid::Uuid::parse_str(s).ok().map(|u| u.hyphenated().to_string());
        match id.split_once('.') {
            None => Some(Self { node: None, canonical: uuid(id)? }),
            Some((node, rest)) => {
                let node = NodeId::new(&node.to_ascii_lowercase()).ok()?;
                let u = uuid(rest)?;
                Some(Self { canonical: format!("{node}.{u}"), node: Some(node) })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_ids_are_validated() {
        assert_eq!(NodeId::new("2").unwrap().as_str(), "2");
        assert!(NodeId::new("eu-west-1a").is_ok());
        for bad in ["", "A", "a.b", "a_b", &"x".repeat(33), "é"] {
            assert!(NodeId::new(bad).is_err(), "{bad:?}");
        }
        assert_eq!(NodeId::from_hostname("adaspace-2\n"), NodeId::new("2").ok());
        assert_eq!(NodeId::from_hostname("adaspace-12"), NodeId::new("12").ok());
        assert_eq!(NodeId::from_hostname("vm"), None);
        assert_eq!(NodeId::from_hostname("web-x2"), None);
        assert_eq!(NodeId::from_hostname("trailing-"), None);
    }

    #[test]
    fn exactly_the_two_forms_parse() {
        let u = "6F1C2A3E-9B7D-4E21-8F00-5A4B3C2D1E0F";
        let plain = SessionId::parse(u).unwrap();
        assert_eq!(plain.node, None);
        assert_eq!(plain.canonical, u.to_ascii_lowercase());
        let simple = SessionId::parse(&u.replace('-', "")).unwrap();
        assert_eq!(simple, plain);
        let owned = SessionId::parse(&format!("2.{u}")).unwrap();
        assert_eq!(owned.node, NodeId::new("2").ok());
        assert_eq!(owned.canonical, format!("2.{}", u.to_ascii_lowercase()));
        assert_eq!(
            SessionId::parse(&format!("N1.{u}")).unwrap().canonical.split('.').next(),
            Some("n1")
        );
        for bad in ["", "x", "2.", ".6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f", "a.b.c", "2.not-a-uuid"]
        {
            assert!(SessionId::parse(bad).is_none(), "{bad:?}");
        }
        assert!(SessionId::parse(&format!("a.b.{u}")).is_none());
        let n = NodeId::new("7").unwrap();
        let g = SessionId::generate(Some(&n));
        assert_eq!(SessionId::parse(&g.canonical), Some(g.clone()));
        assert!(g.canonical.starts_with("7."));
        assert_eq!(SessionId::parse(&SessionId::generate(None).canonical).unwrap().node, None);
    }
}
