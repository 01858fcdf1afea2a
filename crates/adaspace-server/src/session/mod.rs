//! Sessions: one adaptive action space each. A [`Session`] is the `adaspace-session`
//! crate's [`SessionState`] (its immutable spec, the current [`PointSet`] behind an
//! `ArcSwap`, the sample buffer the hot path records into without waiting, the policy,
//! the counters) plus what the server adds: the worker's wake-up and commands, the
//! watchers, the file lock, the idle clock, the seal and the move bookkeeping. One
//! background worker per session (`worker`) runs the session's `Adapter` (which owns
//! the tree, adapts it, persists, and swaps the next set in); the [`Registry`] holds the
//! live sessions.

mod error;
mod export;
mod ids;
pub mod moves;
mod redirects;
mod registry;
mod validate;
mod worker;

use std::sync::{
    atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering},
    Arc, Mutex,
};

use tokio::sync::{broadcast, mpsc, oneshot, Notify};

pub use error::{echo, echo_f64, SessionError, ECHO_CHARS};
// The session's persisted types live with the file format, and its state and adapter in
// the session crate, which the embedded mode shares; they are re-exported so the rest of
// the server names them as its own.
pub use adaspace_session::{
    decide_swap, now_ms, AdaptReport, AdaptStop, DistanceMedians, RecentDistances, SessionState,
    StatsView, SwapDecision,
};
pub use adaspace_store::{Counters, Policy, PolicyMode, SessionRecord, SessionSpec};
pub use export::{decode_export, encode_export, Exported};
pub use ids::{BadNodeId, NodeId, SessionId, MAX_NODE_ID_CHARS};
pub use redirects::FILE as REDIRECTS_FILE;
pub use registry::{NewSession, Registry};
pub use validate::{check_imported, check_name, check_policy, check_spec, MAX_NAME_LEN};

use crate::store::Store;
use adaspace_core::PointSet;

/// One swap of a session's action set, as WatchActionSet reports it.
#[derive(Debug, Clone)]
pub struct SwapEvent {
    pub set: Arc<PointSet>,
    pub mean_error_before: f64,
    pub mean_error_after: f64,
    pub swapped_at_ms: u64,
}

/// What a session's watchers hear.
#[derive(Debug, Clone)]
pub enum SessionEvent {
    Swapped(Arc<SwapEvent>),
    Deleted,
}

/// Milliseconds on a monotonic clock that starts with the process: the idle clock.
pub(crate) fn mono_ms() -> u64 {
    static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    START.get_or_init(std::time::Instant::now).elapsed().as_millis() as u64
}

/// Work in progress on a session ([`Session::busy`]); its end is a use.
#[derive(Debug)]
pub struct Busy<'a>(&'a Session);

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        // Touched before the count drops, so the reaper never sees the work over with
        // the clock still at its start.
        self.0.touch();
        self.0.in_progress.fetch_sub(1, Ordering::AcqRel);
    }
}

/// One live session. Shared by the registry, the streams using it and its worker.
#[derive(Debug)]
pub struct Session {
    /// What the embedded mode's sessions are too: spec, set, policy, buffer, counters.
    state: SessionState,
    /// Wakes the worker: auto threshold crossed or policy changed.
    trigger: Notify,
    events: broadcast::Sender<SessionEvent>,
    commands: mpsc::Sender<worker::Command>,
    /// Held for every write of this session's file and for its deletion, so a write
    /// never resurrects a deleted session. The flag is the deletion.
    file_lock: Mutex<bool>,
    deleted: AtomicBool,
    store: Store,
    /// [`mono_ms`] of the last request or call that used the session (the idle TTL's
    /// clock; starts at creation or restore).
    last_used_ms: AtomicU64,
    /// [`mono_ms`] until which an export sealed the session: it answers, but neither
    /// adapts nor changes policy, so the copy taken stays exact while it moves.
    sealed_until_ms: AtomicU64,
    /// Pieces of work in progress ([`Session::busy`]).
    in_progress: AtomicU32,
    /// What moves of this session need on this node (`moves`).
    moving: MoveTrack,
}

/// A session's move bookkeeping, in memory only: a restart forgets it, and a move then
/// starts over with a fresh export (the receipts of exports before the restart no longer
/// verify, which refuses their CompleteMove and deletes nothing).
struct MoveTrack {
    /// The key this node's exports of the session carry.
    key: moves::MoveKey,
    /// The node this process imported the session from.
    imported_from: Mutex<Option<String>>,
}

impl std::fmt::Debug for MoveTrack {
    // The key stays out of every log line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MoveTrack").field("imported_from", &self.imported_from).finish()
    }
}

impl Default for MoveTrack {
    fn default() -> Self {
        Self { key: moves::new_key(), imported_from: Mutex::new(None) }
    }
}

impl std::ops::Deref for Session {
    type Target = SessionState;

    fn deref(&self) -> &SessionState {
        &self.state
    }
}

impl Session {
    pub fn id(&self) -> &str {
        &self.state.id
    }

    pub fn created_at_ms(&self) -> u64 {
        self.state.created_at_ms
    }

    pub fn spec(&self) -> &SessionSpec {
        &self.state.spec
    }

    /// Marks the session used now (its idle clock restarts).
    #[inline]
    pub fn touch(&self) {
        self.last_used_ms.store(mono_ms(), Ordering::Relaxed);
    }

    /// Marks work on the session in progress until the guard drops (an Adapt call, an
    /// adaptation, an export): the idle TTL never reaps a session with work in progress,
    /// and its idle clock restarts when the work ends.
    pub fn busy(&self) -> Busy<'_> {
        self.in_progress.fetch_add(1, Ordering::AcqRel);
        Busy(self)
    }

    /// Milliseconds since the session was last used: since its last request, the end of
    /// its last piece of work, or the end of its seal, whichever is latest (0 while work
    /// is in progress or a seal is in force).
    pub fn idle_ms(&self) -> u64 {
        if self.in_progress.load(Ordering::Acquire) > 0 {
            return 0;
        }
        let used = self.last_used_ms.load(Ordering::Relaxed);
        let sealed = self.sealed_until_ms.load(Ordering::Acquire);
        mono_ms().saturating_sub(used.max(sealed))
    }

    /// Whether the session has been idle past its TTL (never, for a TTL of 0). The rule
    /// (docs/api.md, "Idle TTL"): each request or call naming the session is a use, at its
    /// instant; work in progress (an Adapt, an adaptation, an export) and a seal in
    /// force are use for as long as they last. An open stream between requests is not.
    pub fn is_expired(&self) -> bool {
        let ttl = self.spec.idle_ttl_secs;
        ttl > 0 && self.idle_ms() >= ttl.saturating_mul(1000)
    }

    /// Seconds the session stays sealed by an export (0: not sealed).
    pub fn sealed_secs(&self) -> u64 {
        self.sealed_until_ms.load(Ordering::Acquire).saturating_sub(mono_ms()).div_ceil(1000)
    }

    /// Lifts an export's seal now (UnsealSession, or a drain that did not move it).
    pub fn unseal(&self) {
        self.sealed_until_ms.store(0, Ordering::Release);
    }

    /// Seals the session for `secs` more (never shortening a seal); the seal before.
    fn hold_seal(&self, secs: u64) -> u64 {
        self.sealed_until_ms.fetch_max(mono_ms().saturating_add(secs * 1000), Ordering::AcqRel)
    }

    /// Puts back the seal [`Self::hold_seal`] returned.
    fn release_seal(&self, before: u64) {
        self.sealed_until_ms.store(before, Ordering::Release);
    }

    /// The key this node's exports of the session carry (`moves`).
    pub fn move_key(&self) -> &moves::MoveKey {
        &self.moving.key
    }

    /// The session's state as far as moves are concerned (it is live here).
    pub fn move_state(&self) -> moves::MoveState {
        let imported_from = self.moving.imported_from.lock().unwrap_or_else(|p| p.into_inner());
        match self.sealed_secs() {
            0 => moves::MoveState::Live { imported_from: imported_from.clone() },
            secs => moves::MoveState::Sealed { secs, imported_from: imported_from.clone() },
        }
    }

    fn set_imported_from(&self, node: &str) {
        *self.moving.imported_from.lock().unwrap_or_else(|p| p.into_inner()) =
            Some(node.to_owned());
    }

    /// The record the session's file would hold now, taken by its worker after any
    /// adaptation in progress (so tree and version agree).
    async fn record_now(&self) -> Result<SessionRecord, SessionError> {
        let (reply, rx) = oneshot::channel();
        self.commands
            .send(worker::Command::Export { reply })
            .await
            .map_err(|_| SessionError::ShuttingDown)?;
        rx.await.map_err(|_| SessionError::ShuttingDown)
    }

    /// Refuses a change while sealed.
    pub fn check_unsealed(&self) -> Result<(), SessionError> {
        match self.sealed_secs() {
            0 => Ok(()),
            secs => Err(SessionError::Sealed { id: self.id.clone(), secs }),
        }
    }

    /// The session's full state, for ExportSession: the record its file would hold now
    /// (taken by its worker, after any adaptation in progress, so tree and version
    /// agree) and, with `include_samples`, a copy of its buffered samples (which stay
    /// buffered). With `seal_secs > 0` it stops adapting for that long first, so no
    /// swap can follow the copy.
    pub async fn export(
        &self,
        include_samples: bool,
        seal_secs: u32,
    ) -> Result<(SessionRecord, Vec<f64>), SessionError> {
        let _busy = self.busy();
        if seal_secs > 0 {
            let until = mono_ms().saturating_add(u64::from(seal_secs) * 1000);
            self.sealed_until_ms.fetch_max(until, Ordering::AcqRel);
        }
        let (reply, rx) = oneshot::channel();
        self.commands
            .send(worker::Command::Export { reply })
            .await
            .map_err(|_| SessionError::ShuttingDown)?;
        let record = rx.await.map_err(|_| SessionError::ShuttingDown)?;
        // A copy: the samples stay buffered here, for the adaptation the source runs if
        // the move does not complete.
        let samples = if include_samples { self.state.buffered_samples() } else { Vec::new() };
        Ok((record, samples))
    }

    pub fn is_deleted(&self) -> bool {
        self.deleted.load(Ordering::Acquire)
    }

    pub fn subscribe(&self) -> broadcast::Receiver<SessionEvent> {
        self.events.subscribe()
    }

    /// Records proto-actions (unit-cube rows) for the next adaptation, on the hot path:
    /// never waits ([`SessionState::record`]), and wakes the worker when the `auto`
    /// threshold is crossed. Returns the rows kept.
    #[inline]
    pub fn record(&self, unit_rows: &[f64], hint: usize) -> u64 {
        let recorded = self.state.record(unit_rows, hint);
        if recorded.wake {
            // A stored permit, not a wake-up per request: the worker coalesces.
            self.trigger.notify_one();
        }
        recorded.kept
    }

    /// Replaces the policy; the worker re-checks the auto trigger and persists it.
    pub fn set_policy(&self, policy: Policy) {
        self.state.set_policy(policy);
        self.trigger.notify_one();
    }

    /// Runs an adaptation now (the worker does it between its other jobs) and waits for
    /// the report.
    pub async fn adapt_now(
        &self,
        max_iterations: Option<u32>,
    ) -> Result<AdaptReport, SessionError> {
        if self.policy().mode == PolicyMode::Off {
            return Err(SessionError::AdaptationOff { id: self.id.clone() });
        }
        self.check_unsealed()?;
        // From the call's start (it may wait behind the worker's other jobs) to its end;
        // the worker holds its own while it adapts, past a caller's deadline.
        let _busy = self.busy();
        let (reply, rx) = oneshot::channel();
        // The worker is gone when the server shuts down, or when the session was deleted
        // after the caller found it: the second is NOT_FOUND, not UNAVAILABLE.
        let gone = || match self.is_deleted() {
            true => SessionError::Deleted { id: self.id.clone() },
            false => SessionError::ShuttingDown,
        };
        self.commands
            .send(worker::Command::Adapt { max_iterations, reply })
            .await
            .map_err(|_| gone())?;
        rx.await.map_err(|_| gone())?
    }

    /// Stops the worker after the job it is on; with `persist`, it writes the session a
    /// last time first.
    pub(crate) async fn stop(&self, persist: bool) {
        let (reply, rx) = oneshot::channel();
        if self.commands.send(worker::Command::Stop { persist, reply }).await.is_ok() {
            let _ = rx.await;
        }
    }

    /// Removes the session's file and marks it deleted, so later writes are skipped, if
    /// `cond` still holds once the file is locked (the reaper's check, made again as
    /// late as it can be); `Ok(false)`: it did not, nothing removed. When the removal
    /// fails the session is not marked: its writes go on.
    pub(crate) fn delete_file_if(
        &self,
        cond: fn(&Session) -> bool,
    ) -> Result<bool, crate::store::StoreError> {
        let mut deleted = self.file_lock.lock().unwrap_or_else(|p| p.into_inner());
        if !cond(self) {
            return Ok(false);
        }
        self.store.remove(&self.id)?;
        *deleted = true;
        self.deleted.store(true, Ordering::Release);
        Ok(true)
    }

    /// Writes `rec` unless the session was deleted; `Ok(false)`: deleted, nothing
    /// written (a write must never resurrect the file). Blocking: call off the runtime.
    fn save(&self, rec: &SessionRecord) -> Result<bool, crate::store::StoreError> {
        let deleted = self.file_lock.lock().unwrap_or_else(|p| p.into_inner());
        if *deleted {
            return Ok(false);
        }
        self.store.save(rec).map(|()| true)
    }
}
