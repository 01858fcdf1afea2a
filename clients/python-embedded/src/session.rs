//! The embedded session: the server's session (`src/session/`) without the transport.
//! Queries read the current `PointSet` through an `ArcSwap` guard and record into the
//! sharded sample buffer without waiting; one background thread per session owns the
//! tree, adapts it, and publishes each new set with one pointer store. So, exactly as
//! in the server, a query never waits on adaptation.
//!
//! The adaptation is the server worker's (`src/session/worker.rs`): take the buffer,
//! run the core's driver, apply the same swap rule, count the same counters. Given the
//! same spec, policy and samples in the same order, the points, keys and versions are
//! the server's.

use std::{
    collections::HashSet,
    sync::{
        atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering},
        mpsc, Arc,
    },
    thread::JoinHandle,
    time::{Duration, Instant, SystemTime, UNIX_EPOCH},
};

use adaspace_core::{
    adapt_with, AdaptRun, DistanceMedians, IterationReport, PointSet, RecentDistances,
    SampleBuffer, StopReason, Tree,
};
use arc_swap::ArcSwap;

use crate::{
    error::EmbedError,
    spec::{Mode, Policy, Spec},
};

pub fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// The counters of a session (the server's `Counters`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Counters {
    pub queries: u64,
    pub recorded_samples: u64,
    pub adaptations: u64,
    pub swaps: u64,
    pub refused_swaps: u64,
    pub last_mean_error: f64,
    pub best_mean_error: f64,
    pub last_swap_at_ms: u64,
}

#[derive(Debug, Default)]
struct Stats {
    queries: AtomicU64,
    recorded: AtomicU64,
    adaptations: AtomicU64,
    swaps: AtomicU64,
    refused: AtomicU64,
    last_me: AtomicU64,
    best_me: AtomicU64,
    last_swap_ms: AtomicU64,
}

impl Stats {
    fn counters(&self) -> Counters {
        let r = Ordering::Relaxed;
        Counters {
            queries: self.queries.load(r),
            recorded_samples: self.recorded.load(r),
            adaptations: self.adaptations.load(r),
            swaps: self.swaps.load(r),
            refused_swaps: self.refused.load(r),
            last_mean_error: f64::from_bits(self.last_me.load(r)),
            best_mean_error: f64::from_bits(self.best_me.load(r)),
            last_swap_at_ms: self.last_swap_ms.load(r),
        }
    }
}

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

/// Whether a driver run's result replaces the current set: the server's `decide_swap`
/// (`src/session/worker.rs`), copied because the root crate cannot be a dependency. It is
/// a small pure function of the core's `AdaptRun` and should move to the core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SwapDecision {
    Swap,
    NoSamples,
    Unchanged,
    /// Updates changed the shape, but none beat the serving set: on the held-out samples
    /// by more than their noise, or (without validation) on the samples.
    Refused,
}

fn decide_swap(run: &AdaptRun) -> SwapDecision {
    let outcome = &run.outcome;
    let passed = match run.holdout.comparison {
        Some(test) => test.better,
        None => outcome.final_mean_error <= outcome.initial_mean_error,
    };
    if outcome.samples == 0 {
        SwapDecision::NoSamples
    } else if outcome.stop == StopReason::NotBetter || (outcome.changed && !passed) {
        SwapDecision::Refused
    } else if !outcome.changed {
        SwapDecision::Unchanged
    } else {
        SwapDecision::Swap
    }
}

/// The running minimum, where the first measurement replaces the 0 placeholder.
fn best(previous: f64, measurements: u64, me: f64) -> f64 {
    if measurements <= 1 || me < previous {
        me
    } else {
        previous
    }
}

fn key_diff(old: &PointSet, new: &PointSet) -> (u64, u64) {
    let old_keys: HashSet<u64> = old.keys().iter().copied().collect();
    let new_keys: HashSet<u64> = new.keys().iter().copied().collect();
    (old_keys.difference(&new_keys).count() as u64, new_keys.difference(&old_keys).count() as u64)
}

enum Command {
    Adapt {
        max_iterations: Option<u32>,
        reply: mpsc::Sender<AdaptReport>,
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
    pub spec: Spec,
    policy: ArcSwap<Policy>,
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
        if policy.mode == Mode::Off {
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
        if policy.mode == Mode::Auto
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
        }
    }
}

/// The session: the shared state, the command channel and the worker thread.
#[derive(Debug)]
pub struct Session {
    pub shared: Arc<Shared>,
    worker: std::sync::Mutex<Option<JoinHandle<()>>>,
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

impl Session {
    /// Builds the initial tree (adapted to `preset`, unit-cube rows, if any: the
    /// server's creation), publishes it as version 1 and starts the worker.
    pub fn create(
        id: String,
        spec: Spec,
        policy: Policy,
        preset: &[f64],
        buffer_samples: usize,
    ) -> Result<Self, EmbedError> {
        let (tx, rx) = mpsc::channel();
        let mut tree = Tree::with_rules(spec.tree_config(), policy.rules, &crate::spec::limits())?;
        if !preset.is_empty() {
            adapt_with(&mut tree, preset, &policy.options(None));
        }
        let set = PointSet::from_tree(&tree, &spec.bounds, 1);
        let shared = Arc::new(Shared {
            id,
            created_at_ms: now_ms(),
            buffer: SampleBuffer::new(spec.dims(), buffer_samples),
            spec,
            policy: ArcSwap::from_pointee(policy),
            set: ArcSwap::from_pointee(set),
            stats: Stats::default(),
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
        Ok(Self { shared, worker: std::sync::Mutex::new(Some(handle)) })
    }

    fn send(&self, cmd: Command) -> Result<(), EmbedError> {
        self.shared
            .commands
            .send(CommandBox(cmd))
            .map_err(|_| EmbedError::WorkerGone { id: self.shared.id.clone() })
    }

    /// Replaces the policy; the worker re-checks the auto trigger.
    pub fn set_policy(&self, policy: Policy) {
        self.shared.policy.store(Arc::new(policy));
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
        if self.shared.policy().mode == Mode::Off {
            return Err(EmbedError::AdaptationOff { id: id() });
        }
        let (reply, rx) = mpsc::channel();
        self.send(Command::Adapt { max_iterations, reply })?;
        match timeout {
            None => rx.recv().map_err(|_| EmbedError::WorkerGone { id: id() }),
            Some(t) => rx.recv_timeout(t).map_err(|e| match e {
                mpsc::RecvTimeoutError::Timeout => EmbedError::Deadline { id: id() },
                mpsc::RecvTimeoutError::Disconnected => EmbedError::WorkerGone { id: id() },
            }),
        }
    }

    /// Stops the worker after its current job and waits for it. Idempotent.
    pub fn stop(&self) {
        let _ = self.send(Command::Stop);
        let handle = self.worker.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(h) = handle {
            let _ = h.join();
        }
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
                    self.sync_rules();
                    let p = self.shared.policy();
                    if p.mode == Mode::Auto
                        && self.shared.since_adapt.load(Ordering::Relaxed) >= p.adapt_every
                    {
                        self.adapt(None);
                    }
                }
                Command::Stop => return,
            }
        }
    }

    /// Brings the tree's update rules in line with the policy, as the server's worker
    /// does on a policy change: a raised floor grows the levels it keeps at once, which
    /// is a new set, swapped in as the next version (not counted as an adaptation's swap).
    fn sync_rules(&mut self) {
        let rules = self.shared.policy().rules;
        if rules == self.tree.rules() {
            return;
        }
        let mut tree = self.tree.clone();
        // `update_policy` validated the rules against this spec.
        if tree.set_rules(rules).is_err() {
            return;
        }
        let s = &self.shared;
        if tree.fingerprint() == self.tree.fingerprint() {
            self.tree = tree;
            return;
        }
        let current = s.current();
        let next = PointSet::from_tree(&tree, &s.spec.bounds, current.version() + 1);
        self.tree = tree;
        s.set.store(Arc::new(next));
        s.stats.last_swap_ms.store(now_ms(), Ordering::Relaxed);
    }

    /// The server worker's `adapt`, step for step (without metrics and, for now, the
    /// file): see the module docs.
    fn adapt(&mut self, max_iterations: Option<u32>) -> AdaptReport {
        // A manual adapt may overtake the policy change's wake-up.
        self.sync_rules();
        let started = Instant::now();
        let s = self.shared.clone();
        let policy = s.policy();
        s.since_adapt.store(0, Ordering::Relaxed);
        let samples = s.buffer.take();
        let current = s.current();
        let version_before = current.version();
        let mut tree = self.tree.clone();
        let run = adapt_with(&mut tree, &samples, &policy.options(max_iterations));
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
                let next = PointSet::from_tree(&tree, &s.spec.bounds, version_before + 1);
                let swapped_at_ms = now_ms();
                let me = outcome.final_mean_error;
                let c = stats.counters();
                let best_me = best(c.best_mean_error, c.adaptations, me);
                self.tree = tree;
                let (pruned, expanded) = key_diff(&current, &next);
                let next = Arc::new(next);
                s.set.store(next.clone());
                stats.swaps.fetch_add(1, Ordering::Relaxed);
                stats.last_me.store(me.to_bits(), Ordering::Relaxed);
                stats.best_me.store(best_me.to_bits(), Ordering::Relaxed);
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
        report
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
