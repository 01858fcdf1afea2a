//! The registry's side of moving sessions between replicas: ImportSession with the move
//! checks, CompleteMove, UnsealSession, and the redirects they write. Every transition
//! is checked against the states of `session::moves` while the registry's move lock is
//! held, so two calls for one session (two drains at once) see each other's result:
//! the second CompleteMove finds the redirect the first wrote and answers OK, and never
//! takes it back.

use std::sync::Arc;

use super::Registry;
use crate::{
    session::{
        moves::{self, CompleteAs, ImportAs, MoveRefused, MoveState},
        redirects::{Redirect, FILE},
        Exported, NodeId, Session, SessionError,
    },
    store::StoreError,
};

/// How long CompleteMove seals the session while it checks the version and deletes it:
/// no adaptation may start between the check and the deletion. Released at once if it
/// refuses.
const COMPLETE_HOLD_SECS: u64 = 60;

impl From<MoveRefused> for SessionError {
    fn from(e: MoveRefused) -> Self {
        match e {
            MoveRefused::MovedElsewhere { id, owner } => Self::Moved { id, owner },
            other => Self::Move(other),
        }
    }
}

impl Registry {
    fn here(&self) -> Option<&str> {
        self.node.as_ref().map(NodeId::as_str)
    }

    /// Session `canonical`'s move state here, and the session if it is live.
    fn move_state_of(&self, canonical: &str) -> (MoveState, Option<Arc<Session>>) {
        if let Some(s) = self.read().sessions.get(canonical).cloned() {
            return (s.move_state(), Some(s));
        }
        match self.redirects.get(canonical) {
            Some(Redirect { to, version }) => (MoveState::MovedTo { to, version }, None),
            None => (MoveState::Absent, None),
        }
    }

    /// ImportSession: the move checks (`moves::check_import`), then the import, and the
    /// receipt for CompleteMove on the source (empty for an export without a key).
    pub async fn import_moved(
        &self,
        exported: Exported,
    ) -> Result<(Arc<Session>, Vec<u8>), SessionError> {
        let _moving = self.moving.lock().await;
        let id = exported.record.id.clone();
        let version = exported.record.version;
        let (state, live) = self.move_state_of(&id);
        let (live_version, same) = match &live {
            Some(s) => {
                let now = s.record_now().await?;
                let same = now.version == version
                    && now.tree == exported.record.tree
                    && now.spec == exported.record.spec
                    && now.policy == exported.record.policy;
                (now.version, same)
            }
            None => (0, false),
        };
        let how = moves::check_import(
            &id,
            self.here(),
            &state,
            &exported.source_node,
            version,
            live_version,
            same,
        )?;
        let from = exported.source_node.clone();
        let key = exported.move_key;
        let session = match (how, live) {
            (ImportAs::Unchanged, Some(s)) => s,
            (ImportAs::Replace, Some(old)) => {
                tracing::info!(
                    id,
                    here = live_version,
                    version,
                    "an older copy is replaced by a newer export"
                );
                match self.remove(old.id(), |_| true).await {
                    Some(Ok(())) | None => {}
                    Some(Err(e)) => return Err(e),
                }
                self.import(exported).await?
            }
            _ => self.import(exported).await?,
        };
        session.set_imported_from(&from);
        let receipt = match key {
            Some(key) => moves::receipt(&key, self.here().unwrap_or(""), &id, version),
            None => Vec::new(),
        };
        Ok((session, receipt))
    }

    /// CompleteMove: once node `to` imported session `id` at `version` (its `receipt`
    /// proves it), the redirect is on disk first, then the session is deleted here, so a
    /// crash between the two leaves it live here (a live session wins over a redirect)
    /// and nothing lost. Refused, with nothing changed, when `to` is this node, the
    /// receipt is not `to`'s, or the session adapted past `version`. If the deletion
    /// fails while the session is still live here, the redirect is taken back; a
    /// redirect for a session that is gone is never taken back.
    pub async fn complete_move(
        &self,
        id: &str,
        to: &NodeId,
        version: u64,
        receipt: &[u8],
    ) -> Result<(), SessionError> {
        let key = Self::key(id)?;
        let canonical = key.canonical.clone();
        let _moving = self.moving.lock().await;
        let (state, live) = self.move_state_of(&canonical);
        let receipt_ok = live.as_ref().is_some_and(|s| {
            moves::receipt_holds(s.move_key(), to.as_str(), &canonical, version, receipt)
        });
        let check = |live_version| {
            moves::check_complete(
                &canonical,
                self.here(),
                &state,
                to.as_str(),
                version,
                receipt_ok,
                live_version,
            )
        };
        // The version is checked again below, once no adaptation can be in flight.
        match check(version)? {
            None => return Err(self.missing(key)),
            Some(CompleteAs::AlreadyMoved) => return Ok(()),
            Some(CompleteAs::Move) => {}
        }
        let session = live.expect("a live session is the only one that moves");
        let before = session.hold_seal(COMPLETE_HOLD_SECS);
        let done = async {
            let here_version = session.record_now().await?.version;
            check(here_version)?;
            let redirect = Redirect { to: to.as_str().to_owned(), version };
            self.set_redirect(&canonical, Some(&redirect)).await?;
            match self.remove(&canonical, |_| true).await {
                Some(Ok(())) => Ok(()),
                failed => {
                    if self.read().sessions.contains_key(&canonical) {
                        let _ = self.set_redirect(&canonical, None).await;
                    }
                    failed.unwrap_or_else(|| Err(SessionError::NotFound { id: canonical.clone() }))
                }
            }
        }
        .await;
        match &done {
            Ok(()) => tracing::info!(id = %canonical, to = %to, version, "session moved away"),
            Err(_) => session.release_seal(before),
        }
        done
    }

    /// UnsealSession: the session adapts and takes policy changes again.
    pub fn unseal(&self, id: &str) -> Result<Arc<Session>, SessionError> {
        let session = self.get(id)?;
        if session.sealed_secs() > 0 {
            tracing::info!(id = %session.id(), "session unsealed");
        }
        session.unseal();
        Ok(session)
    }

    pub(super) async fn set_redirect(
        &self,
        id: &str,
        to: Option<&Redirect>,
    ) -> Result<(), SessionError> {
        // Blocking file work (write, fsync, rename) off the runtime.
        let (redirects, key, to) = (self.redirects.clone(), id.to_owned(), to.cloned());
        let result = tokio::task::spawn_blocking(move || redirects.set(&key, to.as_ref()))
            .await
            .map_err(SessionError::Worker)?;
        result.map_err(|source| SessionError::Persist {
            id: id.to_owned(),
            cause: StoreError::Io {
                op: "writing",
                path: self.store.dir().join(FILE),
                cause: source,
            },
        })
    }
}
