//! The states a session goes through when it moves between replicas, and the check of
//! every transition against them (ExportSession, ImportSession, CompleteMove,
//! UnsealSession). On one node a session is in exactly one [`MoveState`]:
//!
//! | state | source side | destination side |
//! |---|---|---|
//! | `Absent` | never here, or deleted | before the import |
//! | `Live` | served and adapting | `imported_from` = the exporting node |
//! | `Sealed` | exported for a move: answers, does not adapt or change policy | (also, if it is exported onward) |
//! | `MovedTo` | a redirect to the node that imported it, at the version it moved at | — |
//!
//! The transitions and what refuses the others:
//!
//! - export: `Live`/`Sealed` → `Sealed` (the seal is at most [`MAX_SEAL_SECS`]);
//!   `MovedTo` → FAILED_PRECONDITION naming the owner.
//! - unseal: `Sealed` → `Live`; `Live` stays (OK); `MovedTo` FAILED_PRECONDITION.
//! - import of an export made by node Y at version v: `Absent` → `Live` (from Y);
//!   `MovedTo {X, w}` → `Live` (from Y, redirect dropped) only if Y is not this node and
//!   v ≥ w: an old export replayed into the node that moved the session away is refused
//!   and keeps its redirect; `Live` here with the same state → unchanged (answered OK
//!   again, an interrupted move's rerun); `Live` at a lower version → replaced (the
//!   leftover of a move that never completed: the source never redirected to it);
//!   otherwise ALREADY_EXISTS.
//! - complete to node X at version v with X's receipt: `Sealed`/`Live` → `MovedTo {X, v}`
//!   only if X is not this node (INVALID_ARGUMENT), the receipt is X's for this session
//!   at v (FAILED_PRECONDITION otherwise: X never imported it), and the session is still
//!   at v (ABORTED otherwise, naming the versions that would be lost); `MovedTo {X, _}` →
//!   unchanged, OK (a repeated or concurrent call never clears the winner's redirect);
//!   `MovedTo {Z}` → FAILED_PRECONDITION; `Absent` → NOT_FOUND.
//!
//! The receipt: the export carries a key the source keeps in memory for the session; the
//! importer answers HMAC-SHA256(key, its node id, session id, version). The source checks
//! it against its key, so a CompleteMove naming a node that never imported this session
//! (a mistaken `moved_to`, a stale call) is refused. It guards against mistakes, not
//! against a caller allowed to call DeleteSession anyway: whoever holds the export holds
//! the key.

use ring::hmac;

/// The longest seal an export may ask for, in seconds (one hour): a drain moves a
/// session in well under that; a forgotten seal must not freeze a session for years.
pub const MAX_SEAL_SECS: u32 = 3600;

/// The per-session secret an export carries, from which receipts are made.
pub type MoveKey = [u8; 32];

/// Where a session stands on this node as far as moves are concerned (see the module
/// documentation for the transitions).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MoveState {
    /// Not held here and no redirect.
    Absent,
    /// Held and adapting here; `imported_from`: the node this process imported it from.
    Live { imported_from: Option<String> },
    /// Held here, sealed by an export for `secs` more seconds.
    Sealed { secs: u64, imported_from: Option<String> },
    /// Moved away to node `to` at `version`.
    MovedTo { to: String, version: u64 },
}

impl std::fmt::Display for MoveState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Absent => write!(f, "absent"),
            Self::Live { imported_from: None } => write!(f, "live"),
            Self::Live { imported_from: Some(y) } => write!(f, "live (imported from node {y})"),
            Self::Sealed { secs, .. } => write!(f, "sealed for {secs} s"),
            Self::MovedTo { to, version } => write!(f, "moved to node {to} at version {version}"),
        }
    }
}

/// What an import does, once [`check_import`] allowed it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImportAs {
    /// A new session here (absent, or coming back to a node that redirected it).
    New,
    /// The same state is live here already: nothing changes, the receipt is answered.
    Unchanged,
    /// An older copy is live here: it is replaced.
    Replace,
}

/// Why a transition is refused. Each names the session and both sides of the conflict.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MoveRefused {
    #[error("moved_to: {to} is this node: a session cannot move to the node it is on")]
    ToSelf { to: String },
    #[error("session {id} moved from this node to node {to} at version {moved_at}; this export was made by this node itself at version {version}, before the move: refused (the session is served by node {to})")]
    OwnOldExport { id: String, to: String, moved_at: u64, version: u64 },
    #[error("session {id} moved from this node to node {to} at version {moved_at}; this export (from node {from}, version {version}) is older than that: refused (the session is served by node {to})")]
    OlderThanMove { id: String, to: String, from: String, moved_at: u64, version: u64 },
    #[error("session {id} already exists on this node at version {here}, and this export (version {version}) is neither the same state nor newer")]
    Held { id: String, here: u64, version: u64 },
    #[error("session {id}: import_receipt is not node {to}'s receipt for version {version} of this session (node {to} never imported it, or imported another export): nothing was deleted")]
    NotImported { id: String, to: String, version: u64 },
    #[error("session {id} is at version {here} on this node but the move carried version {version}: completing it would lose versions {}..={here} (the seal lapsed and it adapted); nothing was deleted: export it again", version + 1)]
    MovedPast { id: String, version: u64, here: u64 },
    #[error("session {id} already moved to node {owner}: send the call to node {owner}")]
    MovedElsewhere { id: String, owner: String },
}

/// Checks an import of `id` (exported by node `from` at `version`) into a node `here`
/// in state `state`; `live_version` is the version held here when it is live and
/// `same_state` whether that copy is exactly the exported one.
pub fn check_import(
    id: &str,
    here: Option<&str>,
    state: &MoveState,
    from: &str,
    version: u64,
    live_version: u64,
    same_state: bool,
) -> Result<ImportAs, MoveRefused> {
    match state {
        MoveState::Absent => Ok(ImportAs::New),
        MoveState::MovedTo { to, version: moved_at } => {
            let (id, to, moved_at) = (id.to_owned(), to.clone(), *moved_at);
            if here.is_some_and(|h| h == from) {
                Err(MoveRefused::OwnOldExport { id, to, moved_at, version })
            } else if version < moved_at {
                Err(MoveRefused::OlderThanMove { id, to, from: from.to_owned(), moved_at, version })
            } else {
                Ok(ImportAs::New)
            }
        }
        MoveState::Live { .. } | MoveState::Sealed { .. } => {
            if same_state && version == live_version {
                Ok(ImportAs::Unchanged)
            } else if version > live_version {
                Ok(ImportAs::Replace)
            } else {
                Err(MoveRefused::Held { id: id.to_owned(), here: live_version, version })
            }
        }
    }
}

/// What a CompleteMove does, once [`check_complete`] allowed it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompleteAs {
    /// Redirect written, session deleted.
    Move,
    /// It already moved there: OK, nothing changes.
    AlreadyMoved,
}

/// Checks a CompleteMove of `id` to node `to` at `version` on node `here` in `state`,
/// before anything is written. `receipt_ok`: the receipt is `to`'s for `version`;
/// `live_version`: the version held here when live. `None` state means NOT_FOUND (the
/// caller answers its own error for absent sessions).
pub fn check_complete(
    id: &str,
    here: Option<&str>,
    state: &MoveState,
    to: &str,
    version: u64,
    receipt_ok: bool,
    live_version: u64,
) -> Result<Option<CompleteAs>, MoveRefused> {
    if here == Some(to) {
        return Err(MoveRefused::ToSelf { to: to.to_owned() });
    }
    let id = id.to_owned();
    match state {
        MoveState::Absent => Ok(None),
        MoveState::MovedTo { to: owner, .. } if owner == to => Ok(Some(CompleteAs::AlreadyMoved)),
        MoveState::MovedTo { to: owner, .. } => {
            Err(MoveRefused::MovedElsewhere { id, owner: owner.clone() })
        }
        MoveState::Live { .. } | MoveState::Sealed { .. } => {
            if !receipt_ok {
                Err(MoveRefused::NotImported { id, to: to.to_owned(), version })
            } else if live_version != version {
                Err(MoveRefused::MovedPast { id, version, here: live_version })
            } else {
                Ok(Some(CompleteAs::Move))
            }
        }
    }
}

fn receipt_message(node: &str, id: &str, version: u64) -> Vec<u8> {
    let mut m = b"adaspace import receipt\0".to_vec();
    m.extend_from_slice(node.as_bytes());
    m.push(0);
    m.extend_from_slice(id.as_bytes());
    m.push(0);
    m.extend_from_slice(&version.to_le_bytes());
    m
}

/// The receipt node `node` answers for importing `id` at `version` from an export
/// carrying `key`.
pub fn receipt(key: &MoveKey, node: &str, id: &str, version: u64) -> Vec<u8> {
    let key = hmac::Key::new(hmac::HMAC_SHA256, key);
    hmac::sign(&key, &receipt_message(node, id, version)).as_ref().to_vec()
}

/// Whether `got` is [`receipt`]`(key, node, id, version)` (compared in constant time).
pub fn receipt_holds(key: &MoveKey, node: &str, id: &str, version: u64, got: &[u8]) -> bool {
    let key = hmac::Key::new(hmac::HMAC_SHA256, key);
    hmac::verify(&key, &receipt_message(node, id, version), got).is_ok()
}

/// A fresh key for a session's exports.
pub fn new_key() -> MoveKey {
    rand::random()
}

#[cfg(test)]
mod tests {
    use super::*;

    const ID: &str = "a.6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f";

    #[test]
    fn receipts_bind_node_session_and_version() {
        let key = new_key();
        let r = receipt(&key, "b", ID, 7);
        assert!(receipt_holds(&key, "b", ID, 7, &r));
        assert!(!receipt_holds(&key, "c", ID, 7, &r));
        assert!(!receipt_holds(&key, "b", ID, 8, &r));
        assert!(!receipt_holds(&new_key(), "b", ID, 7, &r));
        assert!(!receipt_holds(&key, "b", ID, 7, b""));
    }

    #[test]
    fn every_import_transition() {
        let moved = MoveState::MovedTo { to: "b".into(), version: 10 };
        let live = MoveState::Live { imported_from: None };
        let here = Some("a");
        assert_eq!(check_import(ID, here, &MoveState::Absent, "c", 1, 0, false), Ok(ImportAs::New));
        // This node's own old export, replayed after the move: refused.
        let own = check_import(ID, here, &moved, "a", 10, 0, false).unwrap_err();
        assert!(matches!(own, MoveRefused::OwnOldExport { .. }), "{own}");
        // Older than the move, from anywhere: refused; at or past it: the session is back.
        let old = check_import(ID, here, &moved, "b", 9, 0, false).unwrap_err();
        assert!(matches!(old, MoveRefused::OlderThanMove { .. }), "{old}");
        assert_eq!(check_import(ID, here, &moved, "b", 10, 0, false), Ok(ImportAs::New));
        assert_eq!(check_import(ID, here, &live, "c", 5, 5, true), Ok(ImportAs::Unchanged));
        assert_eq!(check_import(ID, here, &live, "c", 6, 5, false), Ok(ImportAs::Replace));
        let held = check_import(ID, here, &live, "c", 5, 5, false).unwrap_err();
        assert_eq!(held, MoveRefused::Held { id: ID.into(), here: 5, version: 5 });
        assert!(check_import(ID, here, &live, "c", 4, 5, false).is_err());
    }

    #[test]
    fn every_complete_transition() {
        let sealed = MoveState::Sealed { secs: 30, imported_from: None };
        let here = Some("a");
        let to_self = check_complete(ID, here, &sealed, "a", 3, true, 3).unwrap_err();
        assert_eq!(
            to_self.to_string(),
            "moved_to: a is this node: a session cannot move to the node it is on"
        );
        assert_eq!(check_complete(ID, here, &sealed, "b", 3, true, 3), Ok(Some(CompleteAs::Move)));
        let forged = check_complete(ID, here, &sealed, "b", 3, false, 3).unwrap_err();
        assert!(matches!(forged, MoveRefused::NotImported { .. }));
        let past = check_complete(ID, here, &sealed, "b", 28, true, 78).unwrap_err();
        assert!(past.to_string().contains("would lose versions 29..=78"), "{past}");
        let moved = MoveState::MovedTo { to: "b".into(), version: 3 };
        assert_eq!(
            check_complete(ID, here, &moved, "b", 3, false, 0),
            Ok(Some(CompleteAs::AlreadyMoved))
        );
        assert!(check_complete(ID, here, &moved, "c", 3, true, 0).is_err());
        assert_eq!(check_complete(ID, here, &MoveState::Absent, "b", 3, true, 0), Ok(None));
    }
}
