//! The embedded session: the server's session (`src/session/`) without the transport.
//! Queries read the current `PointSet` through an `ArcSwap` guard and record into the
//! sharded sample buffer without waiting; one background thread per session owns the
//! tree, adapts it, and publishes each new set with one pointer store. So, exactly as
//! in the server, a query never waits on adaptation.
//!
//! The adaptation is the server worker's (`src/session/worker.rs`): take the buffer,
//! run the core's driver, apply the core's swap rule, count the same counters. Given the
//! same spec, policy and samples in the same order, the points, keys and versions are
//! the server's.
//!
//! With a file (`path=`), the session is persisted as the server persists its own, in
//! the same format (`adaspace_store`): at creation, on every swap and policy change,
//! and when it stops; always durable before visible (write, then swap). Only the worker
//! writes after creation, so writes never race.

use std::{
    path::{Path, PathBuf},
    sync::{
        atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering},
        mpsc, Arc,
    },
    thread::JoinHandle,
    time::{Duration, Instant, SystemTime, UNIX_EPOCH},
};

use adaspace_core::{
    adapt_with, best_mean_error as best, decide_swap, key_diff, DistanceMedians, IterationReport,
    PointSet, RecentDistances, SampleBuffer, SwapDecision, Tree,
};
use adaspace_store::{
    Counters, DirHold, FileError, Policy, PolicyMode, SessionRecord, SessionSpec,
};
use arc_swap::ArcSwap;

use crate::{error::EmbedError, spec};

pub fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// The version a swap after `version` gets; refused at the last one (never wraps).
fn next_version(s: &Shared, version: u64) -> Result<u64, EmbedError> {
    SessionRecord::next_version(version).ok_or_else(|| EmbedError::LastVersion {
        id: s.id.clone(),
        max: SessionRecord::MAX_VERSION,
    })
}

/// The live counters (one implementation, with the file format).
type Stats = adaspace_store::LiveCounters;

/// What `stats()` reports.
#[derive(Debug, Clone, Copy)]
pub struct StatsView {
    pub counters: Counters,
    pub buffer_fill: u64,
    pub buffer_capacity: u64,
    pub dropped_samples: u64,
    pub version: u64,
    pub points: u64,
    pub distances: DistanceMedians,
    pub persist_failures: u64,
}

/// What one adaptation did (the server's `AdaptReport`, plus the held-out figures).
#[derive(Debug, Clone)]
pub struct AdaptReport {
    pub samples: u64,
    pub mean_error_before: f64,
    pub mean_error_after: f64,
    pub size_before: u64,
    pub size_after: u64,
    pub pruned: u64,
    pub expanded: u64,
    pub swapped: bool,
    pub stop_reason: &'static str,
    pub version_before: u64,
    pub version_after: u64,
    pub seconds: f64,
    pub iterations: Vec<IterationReport>,
    /// Held-out samples (0 without validation) and their mean error on the set serving
    /// before and after.
    pub holdout_samples: u64,
    pub holdout_error_before: f64,
    pub holdout_error_after: f64,
}

enum Command {
    Adapt {
        max_iterations: Option<u32>,
        reply: mpsc::Sender<Result<AdaptReport, EmbedError>>,
    },
    /// The auto threshold was crossed, or the policy changed.
    Wake,
    Stop,
}

/// What the query side and the worker share.
#[derive(Debug)]
pub struct Shared {
    pub id: String,
    pub created_at_ms: u64,
    pub spec: SessionSpec,
    /// The session's file, if it has one.
    pub path: Option<PathBuf>,
    policy: ArcSwap<Policy>,
    /// The policy changed since the worker last persisted it.
    policy_dirty: AtomicBool,
    set: ArcSwap<PointSet>,
    buffer: SampleBuffer,
    stats: Stats,
    recent: RecentDistances,
    since_adapt: AtomicU64,
    /// The buffer shard hint, rotated per recorded call as the server's stream does.
    hint: AtomicUsize,
    /// A `Wake` is queued and not yet handled: the hot path queues at most one.
    wake_pending: AtomicBool,
    commands: mpsc::Sender<CommandBox>,
}

/// One answered batch: row-major (B, K, n) actions and (B, K) keys and distances.
#[derive(Debug)]
pub struct Answer {
    pub actions: Vec<f32>,
    pub keys: Vec<u64>,
    pub distances: Vec<f32>,
    pub version: u64,
    pub k: usize,
    pub k_truncated: bool,
}

thread_local! {
    /// Per-thread query scratch, so concurrent queries neither share nor allocate it.
    static SCRATCH: std::cell::RefCell<adaspace_core::Scratch> = Default::default();
}

impl Shared {
    pub fn policy(&self) -> Policy {
        **self.policy.load()
    }

    pub fn current(&self) -> Arc<PointSet> {
        self.set.load_full()
    }

    /// Checks k against the session (the server's order: k = 0, then k above the size).
    pub fn check_k(&self, k: u64) -> Result<(), EmbedError> {
        if k == 0 {
            return Err(adaspace_core::SpaceError::ZeroK.into());
        }
        if k > self.spec.size as u64 {
            return Err(EmbedError::KAboveSize { k, size: self.spec.size });
        }
        Ok(())
    }

    /// Answers unit-cube rows from one version, as the server's `Answerer` does, and
    /// records them when `record` (and `can_record`: not a forked copy).
    pub fn answer(&self, unit: &[f64], k: usize, record: bool, can_record: bool) -> Answer {
        let set = self.set.load();
        let n = set.dims();
        let rows = unit.len() / n;
        let kk = k.min(set.len());
        let mut actions = Vec::with_capacity(rows * kk * n);
        let mut keys = Vec::with_capacity(rows * kk);
        let mut distances = Vec::with_capacity(rows * kk);
        let all_keys = set.keys();
        let stride = RecentDistances::stride(rows);
        SCRATCH.with_borrow_mut(|scratch| {
            for (r, row) in unit.chunks_exact(n).enumerate() {
                let first = distances.len();
                for nb in set.nearest(row, kk, scratch) {
                    let i = nb.index as usize;
                    actions.extend(set.box_point(i).iter().map(|&v| v as f32));
                    keys.push(all_keys[i]);
                    distances.push(nb.dist2.sqrt() as f32);
                }
                if r % stride == 0 {
                    if let (Some(&near), Some(&far)) = (distances.get(first), distances.last()) {
                        self.recent.record(near, far);
                    }
                }
            }
        });
        let version = set.version();
        drop(set);
        self.stats.queries.fetch_add(rows as u64, Ordering::Relaxed);
        if record && can_record {
            let hint = self.hint.fetch_add(1, Ordering::Relaxed).wrapping_add(1);
            self.record(unit, hint);
        }
        Answer { actions, keys, distances, version, k: kk, k_truncated: kk < k }
    }

    /// The server's `Session::record`: warm-up rows are counted, not kept; `off` keeps
    /// nothing; crossing `adapt_every` in `auto` wakes the worker once.
    fn record(&self, unit_rows: &[f64], hint: usize) -> u64 {
        let policy = self.policy.load();
        if policy.mode == PolicyMode::Off {
            return 0;
        }
        let n = self.spec.dims();
        let rows = (unit_rows.len() / n) as u64;
        let before = self.stats.recorded.fetch_add(rows, Ordering::Relaxed);
        let skip = policy.warmup.saturating_sub(before).min(rows);
        let kept = &unit_rows[skip as usize * n..];
        if kept.is_empty() {
            return 0;
        }
        if self.buffer.record(kept, hint).is_none() {
            return 0;
        }
        let kept = rows - skip;
        let since = self.since_adapt.fetch_add(kept, Ordering::Relaxed) + kept;
        if policy.mode == PolicyMode::Auto
            && since >= policy.adapt_every
            && !self.wake_pending.swap(true, Ordering::AcqRel)
        {
            // The server's stored `Notify` permit: one wake-up however many batches
            // arrive while the worker is busy.
            let _ = self.commands.send(CommandBox(Command::Wake));
        }
        kept
    }

    pub fn stats(&self) -> StatsView {
        let set = self.set.load();
        StatsView {
            counters: self.stats.counters(),
            buffer_fill: self.buffer.fill(),
            buffer_capacity: self.buffer.capacity() as u64,
            dropped_samples: self.buffer.dropped(),
            version: set.version(),
            points: set.len() as u64,
            distances: self.recent.medians(),
            persist_failures: self.stats.persist_failures.load(Ordering::Relaxed),
        }
    }
}

/// The session: the shared state, the command channel and the worker thread.
#[derive(Debug)]
pub struct Session {
    pub shared: Arc<Shared>,
    worker: std::sync::Mutex<Option<JoinHandle<()>>>,
    /// With a file: the shared hold on its directory's server lock, so no server starts
    /// there while this session may write; released once the worker's last write is done.
    dir: std::sync::Mutex<Option<DirHold>>,
}

/// `Command` behind a newtype so `Session` can derive `Debug`.
struct CommandBox(Command);

impl std::fmt::Debug for CommandBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self.0 {
            Command::Adapt { .. } => "Adapt",
            Command::Wake => "Wake",
            Command::Stop => "Stop",
        })
    }
}

/// The directory of `path` held against a server ([`adaspace_store::hold_dir`]), and
/// the temp files crashed writers of `path` left removed.
fn hold(path: &Path) -> Result<DirHold, EmbedError> {
    let dir = adaspace_store::hold_dir(path).map_err(|cause| match cause {
        FileError::Served { .. } => EmbedError::Unusable { cause },
        cause => EmbedError::Unreadable { cause },
    })?;
    adaspace_store::remove_stale_temps(path);
    Ok(dir)
}

impl Session {
    /// Builds the initial tree (adapted to `preset`, unit-cube rows, if any: the
    /// server's creation), writes it to `path` if there is one (before anything can see
    /// it, as the server's registry does), publishes it as version 1 and starts the
    /// worker.
    pub fn create(
        id: String,
        spec: SessionSpec,
        policy: Policy,
        preset: &[f64],
        buffer_samples: usize,
        path: Option<PathBuf>,
    ) -> Result<Self, EmbedError> {
        let mut tree = Tree::with_rules(spec.tree_config(), policy.rules, &spec::limits())?;
        if !preset.is_empty() {
            adapt_with(&mut tree, preset, &spec::options(&policy, None));
        }
        let rec = SessionRecord {
            id,
            created_at_ms: now_ms(),
            spec,
            policy,
            version: 1,
            tree: tree.snapshot(),
            counters: Counters::default(),
        };
        let dir = match &path {
            Some(path) => {
                let dir = hold(path)?;
                adaspace_store::save(path, &rec)
                    .map_err(|cause| EmbedError::Persist { id: rec.id.clone(), cause })?;
                Some(dir)
            }
            None => None,
        };
        Self::start(rec, tree, path, dir, buffer_samples)
    }

    /// The session stored at `path`, after the server's restore checks (a canonical
    /// UUID id, the spec and tree within the limits and matching, a real version), or
    /// `None` when there is no file. `expect`: the spec the caller describes, which the
    /// file's must equal.
    pub fn open(
        path: &Path,
        expect: Option<&SessionSpec>,
        buffer_samples: usize,
    ) -> Result<Option<Self>, EmbedError> {
        let corrupt = |reason: String| EmbedError::Corrupt { path: path.to_owned(), reason };
        let dir = hold(path)?;
        let rec = match adaspace_store::load::<SessionRecord>(path) {
            Ok(Some(rec)) => rec,
            Ok(None) => return Ok(None),
            Err(FileError::Decode { cause, .. }) => return Err(corrupt(cause.to_string())),
            Err(cause @ FileError::NotAFile { .. }) => return Err(EmbedError::Unusable { cause }),
            Err(cause) => return Err(EmbedError::Unreadable { cause }),
        };
        if !spec::is_canonical_uuid(&rec.id) {
            return Err(corrupt(format!(
                "its id {} is not a UUID in canonical (hyphenated lower-case) form",
                spec::echo(&rec.id)
            )));
        }
        let tree = rec.restore_tree(&spec::limits()).map_err(|e| corrupt(e.to_string()))?;
        if let Some(diff) = expect.and_then(|want| spec::spec_mismatch(&rec.spec, want)) {
            return Err(EmbedError::SpecMismatch { path: path.to_owned(), id: rec.id, diff });
        }
        Self::start(rec, tree, Some(path.to_owned()), Some(dir), buffer_samples).map(Some)
    }

    /// Publishes the record's set (its tree is `tree`) at its version, with its
    /// counters, and starts the worker.
    fn start(
        rec: SessionRecord,
        tree: Tree,
        path: Option<PathBuf>,
        dir: Option<DirHold>,
        buffer_samples: usize,
    ) -> Result<Self, EmbedError> {
        let (tx, rx) = mpsc::channel();
        let set = PointSet::from_tree(&tree, &rec.spec.bounds, rec.version);
        let shared = Arc::new(Shared {
            id: rec.id,
            created_at_ms: rec.created_at_ms,
            buffer: SampleBuffer::new(rec.spec.dims(), buffer_samples),
            spec: rec.spec,
            path,
            policy: ArcSwap::from_pointee(rec.policy),
            policy_dirty: AtomicBool::new(false),
            set: ArcSwap::from_pointee(set),
            stats: Stats::from_counters(&rec.counters),
            recent: RecentDistances::default(),
            since_adapt: AtomicU64::new(0),
            hint: AtomicUsize::new(0),
            wake_pending: AtomicBool::new(false),
            commands: tx,
        });
        let worker = Worker { shared: shared.clone(), tree, commands: rx };
        let handle = std::thread::Builder::new()
            .name("adaspace-adapt".into())
            .spawn(move || worker.run())
            .map_err(|_| EmbedError::WorkerGone { id: shared.id.clone() })?;
        Ok(Self {
            shared,
            worker: std::sync::Mutex::new(Some(handle)),
            dir: std::sync::Mutex::new(dir),
        })
    }

    fn send(&self, cmd: Command) -> Result<(), EmbedError> {
        self.shared
            .commands
            .send(CommandBox(cmd))
            .map_err(|_| EmbedError::WorkerGone { id: self.shared.id.clone() })
    }

    /// Replaces the policy; the worker re-checks the auto trigger and persists it.
    pub fn set_policy(&self, policy: Policy) {
        self.shared.policy.store(Arc::new(policy));
        self.shared.policy_dirty.store(true, Ordering::Release);
        let _ = self.send(Command::Wake);
    }

    /// Adapts now (after the job the worker is on) and waits up to `timeout` for the
    /// report; past it the adaptation goes on in the background.
    pub fn adapt(
        &self,
        max_iterations: Option<u32>,
        timeout: Option<Duration>,
    ) -> Result<AdaptReport, EmbedError> {
        let id = || self.shared.id.clone();
        if self.shared.policy().mode == PolicyMode::Off {
            return Err(EmbedError::AdaptationOff { id: id() });
        }
        let (reply, rx) = mpsc::channel();
        self.send(Command::Adapt { max_iterations, reply })?;
        match timeout {
            None => rx.recv().map_err(|_| EmbedError::WorkerGone { id: id() })?,
            Some(t) => rx.recv_timeout(t).map_err(|e| match e {
                mpsc::RecvTimeoutError::Timeout => EmbedError::Deadline { id: id() },
                mpsc::RecvTimeoutError::Disconnected => EmbedError::WorkerGone { id: id() },
            })?,
        }
    }

    /// Stops the worker after its current job (it writes the file a last time, as the
    /// server does at shutdown) and waits for it. Idempotent.
    pub fn stop(&self) {
        let _ = self.send(Command::Stop);
        let handle = self.worker.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(h) = handle {
            let _ = h.join();
        }
        self.dir.lock().unwrap_or_else(|p| p.into_inner()).take();
    }
}

impl Drop for Session {
    /// A session dropped without `close()` still ends its thread (without waiting).
    fn drop(&mut self) {
        let _ = self.send(Command::Stop);
    }
}

struct Worker {
    shared: Arc<Shared>,
    tree: Tree,
    commands: mpsc::Receiver<CommandBox>,
}

impl Worker {
    fn run(mut self) {
        while let Ok(CommandBox(cmd)) = self.commands.recv() {
            match cmd {
                Command::Adapt { max_iterations, reply } => {
                    let _ = reply.send(self.adapt(max_iterations));
                }
                Command::Wake => {
                    self.shared.wake_pending.store(false, Ordering::Release);
                    if self.shared.policy_dirty.swap(false, Ordering::AcqRel) {
                        // Nobody waits for this job: a failed write is counted in
                        // `persist_failures`, and the next write carries the policy.
                        let _ = match self.sync_rules() {
                            Ok(true) => Ok(()),
                            Ok(false) => self.persist(),
                            Err(e) => Err(e),
                        };
                    }
                    let p = self.shared.policy();
                    if p.mode == PolicyMode::Auto
                        && self.shared.since_adapt.load(Ordering::Relaxed) >= p.adapt_every
                    {
                        let _ = self.adapt(None);
                    }
                }
                Command::Stop => {
                    // The counters (queries, recorded samples) move on between swaps.
                    let _ = self.persist();
                    return;
                }
            }
        }
    }

    /// Writes the session with `tree` at `version` and `counters`, if it has a file.
    /// Every failed write is counted here, whichever job made it.
    fn save(&self, tree: &Tree, version: u64, counters: Counters) -> Result<(), EmbedError> {
        let s = &self.shared;
        let Some(path) = &s.path else { return Ok(()) };
        let rec = SessionRecord {
            id: s.id.clone(),
            created_at_ms: s.created_at_ms,
            spec: s.spec.clone(),
            policy: s.policy(),
            version,
            tree: tree.snapshot(),
            counters,
        };
        adaspace_store::save(path, &rec).map_err(|cause| {
            s.stats.persist_failures.fetch_add(1, Ordering::Relaxed);
            EmbedError::Persist { id: s.id.clone(), cause }
        })
    }

    /// Writes the serving session as it is now.
    fn persist(&self) -> Result<(), EmbedError> {
        let s = &self.shared;
        self.save(&self.tree, s.current().version(), s.stats.counters())
    }

    /// Brings the tree's update rules in line with the policy, as the server's worker
    /// does on a policy change: a raised floor grows the levels it keeps at once, which
    /// is a new set, persisted and then swapped in as the next version (not counted as
    /// an adaptation's swap). Returns whether the session was persisted.
    fn sync_rules(&mut self) -> Result<bool, EmbedError> {
        let rules = self.shared.policy().rules;
        if rules == self.tree.rules() {
            return Ok(false);
        }
        let mut tree = self.tree.clone();
        // `update_policy` validated the rules against this spec.
        tree.set_rules(rules)?;
        let s = self.shared.clone();
        let current = s.current();
        if tree.fingerprint() == self.tree.fingerprint() {
            self.tree = tree;
            self.persist()?;
            return Ok(true);
        }
        let next = PointSet::from_tree(&tree, &s.spec.bounds, next_version(&s, current.version())?);
        let swapped_at_ms = now_ms();
        let mut counters = s.stats.counters();
        counters.last_swap_at_ms = swapped_at_ms;
        // Durable before visible; on a failed write the old tree and set stay.
        self.save(&tree, next.version(), counters)?;
        self.tree = tree;
        s.set.store(Arc::new(next));
        s.stats.last_swap_ms.store(swapped_at_ms, Ordering::Relaxed);
        Ok(true)
    }

    /// The server worker's `adapt`, step for step (without metrics): see the module
    /// docs.
    fn adapt(&mut self, max_iterations: Option<u32>) -> Result<AdaptReport, EmbedError> {
        // A manual adapt may overtake the policy change's wake-up.
        self.sync_rules()?;
        let started = Instant::now();
        let s = self.shared.clone();
        let policy = s.policy();
        let current = s.current();
        let version_before = current.version();
        // Refused before the samples are taken: a session at the last version keeps them.
        let next_version = next_version(&s, version_before)?;
        s.since_adapt.store(0, Ordering::Relaxed);
        let samples = s.buffer.take();
        let mut tree = self.tree.clone();
        let run = adapt_with(&mut tree, &samples, &spec::options(&policy, max_iterations));
        let outcome = &run.outcome;
        let decision = decide_swap(&run);
        let stats = &s.stats;
        if outcome.samples > 0 {
            stats.adaptations.fetch_add(1, Ordering::Relaxed);
        }
        let mut report = AdaptReport {
            samples: outcome.samples as u64,
            mean_error_before: outcome.initial_mean_error,
            mean_error_after: outcome.initial_mean_error,
            size_before: current.len() as u64,
            size_after: current.len() as u64,
            pruned: 0,
            expanded: 0,
            swapped: false,
            stop_reason: outcome.stop.as_str(),
            version_before,
            version_after: version_before,
            seconds: 0.0,
            iterations: outcome.iterations.clone(),
            holdout_samples: run.holdout.samples as u64,
            holdout_error_before: run.holdout.error_before,
            holdout_error_after: run.holdout.error_before,
        };
        match decision {
            SwapDecision::Swap => {
                let next = PointSet::from_tree(&tree, &s.spec.bounds, next_version);
                let swapped_at_ms = now_ms();
                let me = outcome.final_mean_error;
                let mut counters = stats.counters();
                counters.swaps += 1;
                counters.last_mean_error = me;
                counters.best_mean_error = best(counters.best_mean_error, counters.adaptations, me);
                counters.last_swap_at_ms = swapped_at_ms;
                // Durable before visible: a version anyone has seen is in the file.
                self.save(&tree, next.version(), counters)?;
                self.tree = tree;
                let (pruned, expanded) = key_diff(&current, &next);
                let next = Arc::new(next);
                s.set.store(next.clone());
                stats.swaps.fetch_add(1, Ordering::Relaxed);
                stats.last_me.store(me.to_bits(), Ordering::Relaxed);
                stats.best_me.store(counters.best_mean_error.to_bits(), Ordering::Relaxed);
                stats.last_swap_ms.store(swapped_at_ms, Ordering::Relaxed);
                report.mean_error_after = me;
                report.size_after = next.len() as u64;
                report.pruned = pruned;
                report.expanded = expanded;
                report.swapped = true;
                report.version_after = next.version();
                report.holdout_error_after = run.holdout.error_after;
            }
            SwapDecision::Refused => {
                stats.refused.fetch_add(1, Ordering::Relaxed);
                report.stop_reason = "not_better";
                self.note_unswapped_error(outcome.initial_mean_error);
            }
            _ if outcome.samples > 0 => self.note_unswapped_error(outcome.initial_mean_error),
            _ => {}
        }
        report.seconds = started.elapsed().as_secs_f64();
        Ok(report)
    }

    fn note_unswapped_error(&self, me: f64) {
        let stats = &self.shared.stats;
        stats.last_me.store(me.to_bits(), Ordering::Relaxed);
        let c = stats.counters();
        stats
            .best_me
            .store(best(c.best_mean_error, c.adaptations, me).to_bits(), Ordering::Relaxed);
    }
}
