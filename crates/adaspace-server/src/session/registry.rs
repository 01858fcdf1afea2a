//! The registry of live sessions: creation (with the sessions limit and unique names),
//! lookup, deletion, restore from the store on start, the idle-TTL reaper, and shutdown
//! of every worker.

use std::{
    collections::HashMap,
    sync::{
        atomic::{AtomicBool, AtomicU64, Ordering},
        Arc, Mutex, RwLock,
    },
};

use tokio::sync::{broadcast, mpsc, Notify};

mod transfer;

use super::{
    export::Exported, now_ms, redirects::Redirects, worker::Worker, Counters, NodeId, Policy,
    Session, SessionError, SessionId, SessionRecord, SessionSpec, SessionState,
};
use crate::{
    limits::ServerLimits,
    metric,
    store::{Store, StoreError},
};
use adaspace_core::{adapt_with, PointSet, Tree};

/// How often the reaper looks for sessions idle past their TTL: TTLs are whole seconds.
const REAP_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// Why a stored session that decoded is still not restored (the file is moved aside).
#[derive(Debug, thiserror::Error)]
enum RestoreError {
    #[error("its id is not a session id (a UUID or <node>.<UUID>) in canonical form")]
    NotAUuid,
    /// The checks the embedded mode runs on a file too (`SessionRecord::restore_tree`).
    #[error(transparent)]
    Record(#[from] adaspace_store::record::RecordError),
    #[error("its name {name:?} is used by another restored session")]
    NameTaken { name: String },
}

/// A validated CreateSession request.
#[derive(Debug, Clone)]
pub struct NewSession {
    pub spec: SessionSpec,
    pub policy: Policy,
    /// Preset samples in unit-cube coordinates (packed rows); may be empty.
    pub preset_unit: Vec<f64>,
}

#[derive(Debug, Default)]
struct Inner {
    sessions: HashMap<String, Arc<Session>>,
    /// name -> id; `None` while a creation holding the name is in flight.
    names: HashMap<String, Option<String>>,
    /// Creations in flight, counted against the sessions limit.
    reserved: usize,
    /// The sum of live sessions' sizes and of creations in flight: what the memory
    /// budget (`--max-total-points`) is measured against.
    points: u64,
    /// Ids of imports in flight, so two imports of one id cannot both succeed.
    importing: std::collections::HashSet<String>,
}

#[derive(Debug)]
pub struct Registry {
    inner: RwLock<Inner>,
    store: Store,
    limits: ServerLimits,
    shutting_down: AtomicBool,
    /// Spreads hot-path writers over buffer shards.
    next_hint: AtomicU64,
    /// This replica's node id: new session ids name it; `None` issues plain UUIDs.
    node: Option<NodeId>,
    /// Sessions that moved away from this replica, and where to.
    redirects: Arc<Redirects>,
    /// Held by every import and CompleteMove, so the checks of a move's state and the
    /// transition they allow are one step (`transfer`).
    moving: tokio::sync::Mutex<()>,
}

/// Undoes a reservation unless the creation completed.
struct Reservation<'a> {
    registry: &'a Registry,
    name: String,
    points: u64,
    /// The id of an import.
    id: Option<String>,
    done: bool,
}

impl Drop for Reservation<'_> {
    fn drop(&mut self) {
        if !self.done {
            let mut inner = self.registry.write();
            inner.reserved -= 1;
            inner.points -= self.points;
            if !self.name.is_empty() {
                inner.names.remove(&self.name);
            }
        }
        if let Some(id) = &self.id {
            self.registry.write().importing.remove(id);
        }
    }
}

impl Registry {
    fn write(&self) -> std::sync::RwLockWriteGuard<'_, Inner> {
        self.inner.write().unwrap_or_else(|p| p.into_inner())
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Inner> {
        self.inner.read().unwrap_or_else(|p| p.into_inner())
    }

    /// Restores every session in `store`; files that cannot be restored are moved aside.
    /// Must run inside a tokio runtime (it spawns the workers).
    pub fn restore(store: Store, limits: ServerLimits) -> Result<Arc<Self>, StoreError> {
        Self::restore_on(store, limits, None)
    }

    /// [`Registry::restore`] for the replica `node`: the sessions it creates get ids
    /// naming it, and it redirects calls for sessions of other nodes.
    pub fn restore_on(
        store: Store,
        limits: ServerLimits,
        node: Option<NodeId>,
    ) -> Result<Arc<Self>, StoreError> {
        let registry = Arc::new(Self {
            inner: RwLock::default(),
            redirects: Arc::new(Redirects::load(store.dir())),
            store: store.clone(),
            limits,
            shutting_down: AtomicBool::new(false),
            next_hint: AtomicU64::new(0),
            node,
            moving: tokio::sync::Mutex::new(()),
        });
        for (path, rec) in store.load_all::<SessionRecord>()? {
            match registry.restore_one(rec) {
                Ok(()) => {}
                Err(reason) => store.quarantine(&path, &reason),
            }
        }
        let (n, points) = {
            let inner = registry.read();
            (inner.sessions.len(), inner.points)
        };
        if points > limits.max_total_points {
            // As with the sessions limit: the budget governs creation, and stored sessions
            // are the user's data. They all serve; creation waits for deletions.
            tracing::warn!(
                points,
                max_total_points = limits.max_total_points,
                "restored sessions hold more points than the max_total_points limit allows; no new \
                 session can be created until some are deleted"
            );
        }
        if n > limits.max_sessions {
            // The limit governs creation; a stored session is the user's data and is never
            // dropped because a flag changed.
            tracing::warn!(
                sessions = n,
                max_sessions = limits.max_sessions,
                "restored more sessions than the max_sessions limit allows; no new session can be \
                 created until some are deleted"
            );
        }
        metrics::gauge!(metric::SESSIONS).set(n as f64);
        tracing::info!(sessions = n, dir = %store.dir().display(), "restored sessions");
        Ok(registry)
    }

    /// The checks a record from outside the process (a file, an import) must pass
    /// before it serves; its tree, rebuilt.
    fn check_record(&self, rec: &SessionRecord) -> Result<(Tree, PointSet), RestoreError> {
        // Live ids are keyed in canonical form; this build only ever wrote that form.
        if SessionId::parse(&rec.id).map(|p| p.canonical).as_deref() != Some(rec.id.as_str()) {
            return Err(RestoreError::NotAUuid);
        }
        // Serde skipped the constructors' checks: run them again.
        let tree = rec.restore_tree(&self.limits.space)?;
        let set = rec.restore_set(&tree)?;
        Ok((tree, set))
    }

    fn restore_one(&self, rec: SessionRecord) -> Result<(), RestoreError> {
        let (tree, set) = self.check_record(&rec)?;
        let mut inner = self.write();
        if !rec.spec.name.is_empty() && inner.names.contains_key(&rec.spec.name) {
            return Err(RestoreError::NameTaken { name: rec.spec.name });
        }
        let session =
            self.spawn(rec.id, rec.created_at_ms, rec.spec, rec.policy, tree, set, &rec.counters);
        if !session.spec.name.is_empty() {
            inner.names.insert(session.spec.name.clone(), Some(session.id.clone()));
        }
        // Counted against the budget, never refused for it: see `restore`.
        inner.points += session.spec.size as u64;
        inner.sessions.insert(session.id.clone(), session);
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn spawn(
        &self,
        id: String,
        created_at_ms: u64,
        spec: SessionSpec,
        policy: Policy,
        tree: Tree,
        set: PointSet,
        counters: &Counters,
    ) -> Arc<Session> {
        let (tx, rx) = mpsc::channel(16);
        let (events, _) = broadcast::channel(64);
        let state = SessionState::new(
            id,
            created_at_ms,
            spec,
            policy,
            set,
            counters,
            self.limits.buffer_samples,
        );
        let session = Arc::new(Session {
            state,
            trigger: Notify::new(),
            events,
            commands: tx,
            file_lock: Mutex::new(false),
            deleted: AtomicBool::new(false),
            store: self.store.clone(),
            last_used_ms: AtomicU64::new(super::mono_ms()),
            sealed_until_ms: AtomicU64::new(0),
            in_progress: Default::default(),
            moving: Default::default(),
        });
        tokio::spawn(Worker::new(session.clone(), tree, rx).run());
        session
    }

    pub fn limits(&self) -> &ServerLimits {
        &self.limits
    }

    /// A per-caller starting point for buffer shards.
    pub fn hint(&self) -> usize {
        self.next_hint.fetch_add(1, Ordering::Relaxed) as usize
    }

    /// This replica's node id (`None`: single-node).
    pub fn node(&self) -> Option<&NodeId> {
        self.node.as_ref()
    }

    /// Live sessions and the sum of their sizes (creations in flight included).
    pub fn load(&self) -> (usize, u64) {
        let inner = self.read();
        (inner.sessions.len(), inner.points)
    }

    /// A client's session id parsed: a UUID (any form the uuid crate reads: hyphenated,
    /// simple, braced, urn; any case) or `<node>.<UUID>`; its canonical form (hyphenated
    /// lower case, the form ids are issued in) is the registry key. Neither form:
    /// INVALID_ARGUMENT.
    fn key(id: &str) -> Result<SessionId, SessionError> {
        SessionId::parse(id).ok_or_else(|| SessionError::BadId { id: super::echo(id) })
    }

    /// Why `id` is not here: it moved away (a redirect), it names another node (the
    /// client routed it wrong), or it does not exist. Never NOT_FOUND for a session
    /// another node owns.
    fn missing(&self, id: SessionId) -> SessionError {
        if let Some(moved) = self.redirects.get(&id.canonical) {
            return SessionError::Moved { id: id.canonical, owner: moved.to };
        }
        match id.node {
            Some(owner) if Some(&owner) != self.node.as_ref() => SessionError::WrongNode {
                id: id.canonical,
                owner: owner.to_string(),
                here: self.node.as_ref().map(|n| n.to_string()),
            },
            _ => SessionError::NotFound { id: id.canonical },
        }
    }

    /// The live session `id`, marked used (its idle clock restarts).
    pub fn get(&self, id: &str) -> Result<Arc<Session>, SessionError> {
        let key = Self::key(id)?;
        let found = self.read().sessions.get(&key.canonical).cloned();
        match found {
            Some(s) => {
                s.touch();
                Ok(s)
            }
            None => Err(self.missing(key)),
        }
    }

    /// Live sessions, oldest first.
    pub fn list(&self) -> Vec<Arc<Session>> {
        let mut all: Vec<_> = self.read().sessions.values().cloned().collect();
        all.sort_by(|a, b| a.created_at_ms.cmp(&b.created_at_ms).then_with(|| a.id.cmp(&b.id)));
        all
    }

    fn reserve(
        &self,
        name: &str,
        size: u64,
        id: Option<&str>,
    ) -> Result<Reservation<'_>, SessionError> {
        if self.shutting_down.load(Ordering::Acquire) {
            return Err(SessionError::ShuttingDown);
        }
        let mut inner = self.write();
        if let Some(id) = id {
            if inner.sessions.contains_key(id) || inner.importing.contains(id) {
                return Err(SessionError::IdTaken { id: id.to_owned() });
            }
        }
        if inner.sessions.len() + inner.reserved >= self.limits.max_sessions {
            return Err(SessionError::TooManySessions { max: self.limits.max_sessions });
        }
        let budget = self.limits.max_total_points;
        if inner.points.saturating_add(size) > budget {
            return Err(SessionError::OverBudget {
                budget,
                used: inner.points,
                sessions: inner.sessions.len() + inner.reserved,
                asked: size,
            });
        }
        if !name.is_empty() {
            if let Some(holder) = inner.names.get(name) {
                return Err(SessionError::NameTaken {
                    name: name.to_owned(),
                    id: holder.clone().unwrap_or_else(|| "(being created)".into()),
                });
            }
            inner.names.insert(name.to_owned(), None);
        }
        if let Some(id) = id {
            inner.importing.insert(id.to_owned());
        }
        inner.reserved += 1;
        inner.points += size;
        Ok(Reservation {
            registry: self,
            name: name.to_owned(),
            points: size,
            id: id.map(str::to_owned),
            done: false,
        })
    }

    /// Creates a session: the initial uniform tree, adapted to the preset samples if
    /// there are any, persisted before it is visible.
    pub async fn create(&self, new: NewSession) -> Result<Arc<Session>, SessionError> {
        let mut reservation = self.reserve(&new.spec.name, new.spec.size as u64, None)?;
        let cfg = new.spec.tree_config();
        let limits = self.limits.space;
        let policy = new.policy;
        let preset = new.preset_unit;
        let tree = tokio::task::spawn_blocking(move || {
            let mut tree = Tree::with_split(cfg, policy.split, policy.rules, &limits)?;
            if !preset.is_empty() {
                adapt_with(&mut tree, &preset, &policy.adapt_options(policy.max_iterations));
            }
            Ok::<_, SessionError>(tree)
        })
        .await
        .map_err(SessionError::Worker)??;
        let id = SessionId::generate(self.node.as_ref()).canonical;
        let rec = SessionRecord {
            id: id.clone(),
            created_at_ms: now_ms(),
            spec: new.spec,
            policy: new.policy,
            version: 1,
            tree: tree.snapshot(),
            counters: Counters::default(),
            refined: None,
        };
        let store = self.store.clone();
        let rec = tokio::task::spawn_blocking(move || store.save(&rec).map(|()| rec))
            .await
            .map_err(SessionError::Worker)?
            .map_err(|source| {
                metrics::counter!(metric::PERSIST_FAILURES).increment(1);
                tracing::error!(id, error = %source, "persisting a new session failed; not created");
                SessionError::Persist { id: id.clone(), cause: source }
            })?;
        let set = PointSet::from_tree(&tree, &rec.spec.bounds, 1);
        let mut inner = self.write();
        let session =
            self.spawn(rec.id, rec.created_at_ms, rec.spec, rec.policy, tree, set, &rec.counters);
        inner.reserved -= 1;
        reservation.done = true;
        if !session.spec.name.is_empty() {
            inner.names.insert(session.spec.name.clone(), Some(session.id.clone()));
        }
        inner.sessions.insert(session.id.clone(), session.clone());
        metrics::gauge!(metric::SESSIONS).set(inner.sessions.len() as f64);
        drop(inner);
        tracing::info!(id = %session.id, name = %session.spec.name, dims = session.spec.dims(),
            size = session.spec.size, "session created");
        Ok(session)
    }

    /// Deletes a session: its file first, then its registry entry; its streams get
    /// NOT_FOUND from their next request, its watchers end. When the file cannot be
    /// removed (a failing disk) nothing is deleted: the session keeps serving and the
    /// caller gets the error, rather than an OK for a session a restart would bring back.
    pub async fn delete(&self, id: &str) -> Result<(), SessionError> {
        let key = Self::key(id)?;
        match self.remove(&key.canonical, |_| true).await {
            Some(r) => r,
            None => Err(self.missing(key)),
        }
    }

    /// Recreates an exported session under its id, version, counters and policy:
    /// checked like a restored file (INVALID_ARGUMENT if it fails), refused if the id
    /// is live here (ALREADY_EXISTS) or over the sessions limit or the memory budget
    /// (RESOURCE_EXHAUSTED), persisted before it is visible. A redirect this replica
    /// kept for the id (it moved away and now comes back) is dropped. The move checks
    /// run before it (`transfer::import_moved`).
    async fn import(&self, exported: Exported) -> Result<Arc<Session>, SessionError> {
        let Exported { record: rec, samples, .. } = exported;
        // What CreateSession would refuse, an import refuses too (the record decoded
        // without any constructor's checks), and its version must be able to advance;
        // then the checks a restored file passes (its tree).
        super::check_imported(&rec, &self.limits)
            .map_err(|e| SessionError::BadExport { why: format!("its session: {e}") })?;
        let (tree, set) = self
            .check_record(&rec)
            .map_err(|e| SessionError::BadExport { why: format!("its session: {e}") })?;
        let n = rec.spec.dims();
        if samples.len() % n != 0 || samples.iter().any(|v| !(0.0..=1.0).contains(v)) {
            return Err(SessionError::BadExport {
                why: format!("its samples are not rows of {n} unit-cube values"),
            });
        }
        let mut reservation = self.reserve(&rec.spec.name, rec.spec.size as u64, Some(&rec.id))?;
        let store = self.store.clone();
        let rec = tokio::task::spawn_blocking(move || store.save(&rec).map(|()| rec))
            .await
            .map_err(SessionError::Worker)?
            .map_err(|source| {
                metrics::counter!(metric::PERSIST_FAILURES).increment(1);
                SessionError::Persist {
                    id: reservation.id.clone().unwrap_or_default(),
                    cause: source,
                }
            })?;
        let _ = self.set_redirect(&rec.id, None).await;
        let session =
            self.spawn(rec.id, rec.created_at_ms, rec.spec, rec.policy, tree, set, &rec.counters);
        // Buffered before it is visible, over every shard: up to this node's capacity.
        session.restore_samples(&samples);
        let mut inner = self.write();
        inner.reserved -= 1;
        inner.importing.remove(&session.id);
        reservation.done = true;
        reservation.id = None;
        if !session.spec.name.is_empty() {
            inner.names.insert(session.spec.name.clone(), Some(session.id.clone()));
        }
        inner.sessions.insert(session.id.clone(), session.clone());
        metrics::gauge!(metric::SESSIONS).set(inner.sessions.len() as f64);
        drop(inner);
        tracing::info!(id = %session.id, version = session.current().version(),
            samples = session.stats().buffer_fill, "session imported");
        Ok(session)
    }

    /// Deletes every session idle past its TTL, with a log line and a count each.
    pub async fn expire_idle(&self) {
        let idle: Vec<Arc<Session>> =
            self.read().sessions.values().filter(|s| s.is_expired()).cloned().collect();
        for s in idle {
            // Checked again: a request may have used it since.
            let (ttl, idle_ms) = (s.spec.idle_ttl_secs, s.idle_ms());
            if let Some(result) = self.remove(&s.id, Session::is_expired).await {
                match result {
                    Ok(()) => {
                        metrics::counter!(metric::EXPIRED_SESSIONS).increment(1);
                        tracing::info!(id = %s.id, name = %s.spec.name, idle_ttl_secs = ttl,
                            idle_secs = idle_ms / 1000, "session expired (idle), deleted");
                    }
                    Err(e) => {
                        tracing::error!(id = %s.id, error = %e, "deleting the expired session failed")
                    }
                }
            }
        }
    }

    /// Runs [`Self::expire_idle`] every second until the registry is dropped or shuts
    /// down. Must run inside a tokio runtime.
    pub fn spawn_reaper(self: &Arc<Self>) {
        let registry = Arc::downgrade(self);
        tokio::spawn(async move {
            let mut every = tokio::time::interval(REAP_EVERY);
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                every.tick().await;
                let Some(r) = registry.upgrade() else { return };
                if r.shutting_down.load(Ordering::Acquire) {
                    return;
                }
                r.expire_idle().await;
            }
        });
    }

    /// Removes session `key` if it is live and `cond` holds for it: its file first, then
    /// its registry entry; its streams get NOT_FOUND from their next request, its
    /// watchers end. When the file cannot be removed (a failing disk) nothing is deleted:
    /// the session keeps serving and the caller gets the error, rather than an OK for a
    /// session a restart would bring back. `None`: not removed (absent, or `cond` false).
    async fn remove(
        &self,
        key: &str,
        cond: fn(&Session) -> bool,
    ) -> Option<Result<(), SessionError>> {
        let id = key;
        let session = {
            let inner = self.read();
            let session = inner.sessions.get(id)?;
            if !cond(session) {
                return None;
            }
            session.clone()
        };
        let s = session.clone();
        let removed = match tokio::task::spawn_blocking(move || s.delete_file_if(cond)).await {
            Ok(Ok(false)) => return None,
            Ok(r) => r,
            Err(e) => return Some(Err(SessionError::Worker(e))),
        };
        if let Err(source) = removed {
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            tracing::error!(id, error = %source, "removing a deleted session's file failed; \
                the session is not deleted");
            return Some(Err(SessionError::Persist { id: id.to_owned(), cause: source }));
        }
        {
            let mut inner = self.write();
            // A concurrent delete of the same session may have got here first.
            if inner.sessions.remove(id).is_none() {
                return Some(Err(SessionError::NotFound { id: id.to_owned() }));
            }
            inner.points -= session.spec.size as u64;
            if !session.spec.name.is_empty() {
                inner.names.remove(&session.spec.name);
            }
            metrics::gauge!(metric::SESSIONS).set(inner.sessions.len() as f64);
        }
        let _ = session.events.send(super::SessionEvent::Deleted);
        session.stop(false).await;
        tracing::info!(id, "session deleted");
        Some(Ok(()))
    }

    /// Refuses new sessions, stops every worker after its current job, and persists
    /// every session a last time.
    pub async fn shutdown(&self) {
        self.shutting_down.store(true, Ordering::Release);
        let all = self.list();
        for s in &all {
            s.stop(true).await;
        }
        tracing::info!(sessions = all.len(), "sessions persisted");
    }
}

/// What a scrape renders of each live session (telemetry reads the sessions through
/// this, never the session module itself).
impl crate::telemetry::MeteredSession for Session {
    fn series_label(&self) -> &str {
        if self.spec().name.is_empty() {
            self.id()
        } else {
            &self.spec().name
        }
    }

    fn series_stats(&self) -> super::StatsView {
        self.stats()
    }
}

impl crate::telemetry::SessionList for Registry {
    fn metered(&self) -> Vec<Arc<dyn crate::telemetry::MeteredSession>> {
        self.list().into_iter().map(|s| s as Arc<dyn crate::telemetry::MeteredSession>).collect()
    }
}
