//! A session's shared state: what the hot path reads and writes without waiting, and
//! what the session's [`crate::Adapter`] publishes into.

use std::sync::{
    atomic::{AtomicBool, AtomicU64, Ordering},
    Arc,
};

use adaspace_core::{PointSet, Scratch};
use adaspace_store::{Counters, LiveCounters, Policy, PolicyMode, SessionRecord, SessionSpec};
use arc_swap::ArcSwap;

use crate::schedule::{ScheduleStats, ScheduleView};
use crate::{nearest, AdaptError, Answer, DistanceMedians, RecentDistances, SampleBuffer};

/// One session's state, shared by its readers and its adapter. The spec and the id never
/// change; the set changes only by a swap (one pointer store), the policy only by
/// [`SessionState::set_policy`].
#[derive(Debug)]
pub struct SessionState {
    pub id: String,
    pub created_at_ms: u64,
    pub spec: SessionSpec,
    policy: ArcSwap<Policy>,
    /// The policy changed since the adapter last handled it.
    policy_dirty: AtomicBool,
    pub(crate) set: ArcSwap<PointSet>,
    pub(crate) buffer: SampleBuffer,
    pub(crate) stats: LiveCounters,
    /// Recent (nearest, K-th) distances, for resolution and reach.
    recent: RecentDistances,
    /// Samples buffered since the last adaptation started (the auto trigger's count).
    pub(crate) since_adapt: AtomicU64,
    /// The scheduled mode's decisions and its next check.
    pub(crate) schedule: ScheduleStats,
}

/// What a session's stats report.
#[derive(Debug, Clone, Copy)]
pub struct StatsView {
    pub counters: Counters,
    pub buffer_fill: u64,
    pub buffer_capacity: u64,
    /// Rows the buffer dropped because every shard was busy.
    pub dropped_samples: u64,
    pub version: u64,
    pub points: u64,
    /// Failed writes of the session's file since this process started serving it.
    pub persist_failures: u64,
    /// Over recent queries: median distance to the nearest action and to the K-th.
    pub distances: DistanceMedians,
    /// Why the last adaptation ran or the last check skipped one (not persisted).
    pub schedule: ScheduleView,
}

/// What [`SessionState::record`] did with a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recorded {
    /// Rows kept for the next adaptation.
    pub kept: u64,
    /// The `auto` threshold is crossed: the caller wakes the adapter (once, however many
    /// batches cross it while the adapter is busy).
    pub wake: bool,
}

impl SessionState {
    /// The state a session starts from: `set` published (at its version), the counters
    /// carried over, an empty buffer of `buffer_samples` rows.
    pub fn new(
        id: String,
        created_at_ms: u64,
        spec: SessionSpec,
        policy: Policy,
        set: PointSet,
        counters: &Counters,
        buffer_samples: usize,
    ) -> Self {
        Self {
            id,
            created_at_ms,
            buffer: SampleBuffer::new(spec.dims(), buffer_samples),
            spec,
            policy: ArcSwap::from_pointee(policy),
            policy_dirty: AtomicBool::new(false),
            set: ArcSwap::from_pointee(set),
            stats: LiveCounters::from_counters(counters),
            recent: RecentDistances::default(),
            since_adapt: AtomicU64::new(0),
            schedule: ScheduleStats::default(),
        }
    }

    pub fn policy(&self) -> Policy {
        **self.policy.load()
    }

    /// Replaces the policy; the adapter applies it ([`crate::Adapter::policy_changed`])
    /// once the caller wakes it.
    pub fn set_policy(&self, policy: Policy) {
        self.policy.store(Arc::new(policy));
        self.policy_dirty.store(true, Ordering::Release);
    }

    /// Whether the policy changed since the last call (and clears the mark).
    pub fn take_policy_change(&self) -> bool {
        self.policy_dirty.swap(false, Ordering::AcqRel)
    }

    /// Whether the `auto` policy asks for an adaptation now, or the scheduled one for a
    /// check ([`crate::Adapter::adapt_due`] decides whether it adapts).
    pub fn adaptation_due(&self) -> bool {
        self.due(&self.policy(), self.since_adapt.load(Ordering::Relaxed))
    }

    fn due(&self, p: &Policy, since: u64) -> bool {
        match p.mode {
            PolicyMode::Auto => since >= p.adapt_every,
            PolicyMode::Scheduled => {
                let checked = self.schedule.checked_at.load(Ordering::Relaxed);
                since >= checked.saturating_add(p.min_interval).min(p.max_interval)
            }
            PolicyMode::Manual | PolicyMode::Off => false,
        }
    }

    /// The current action set. The guard is a lock-free, clone-free borrow: hold it for
    /// one request, never across an `.await`.
    #[inline]
    pub fn current(&self) -> arc_swap::Guard<Arc<PointSet>> {
        self.set.load()
    }

    /// The current set as an owned `Arc`, for callers off the hot path.
    pub fn current_arc(&self) -> Arc<PointSet> {
        self.set.load_full()
    }

    /// Where the hot path records each answered row's nearest and K-th distance.
    #[inline]
    pub fn recent_distances(&self) -> &RecentDistances {
        &self.recent
    }

    /// Counts answered proto-actions.
    #[inline]
    pub fn count_queries(&self, n: u64) {
        self.stats.queries.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts a failed write of the session's file (whichever job made it).
    pub fn count_persist_failure(&self) {
        self.stats.persist_failures.fetch_add(1, Ordering::Relaxed);
    }

    /// The counters as the session's file records them.
    pub fn counters(&self) -> Counters {
        self.stats.counters()
    }

    /// Answers the unit-cube rows `unit` from `set` (the caller's one load of
    /// [`Self::current`]) with `k` neighbours each (at most the set's size), and counts
    /// the rows as queries.
    #[inline]
    pub fn answer(&self, set: &PointSet, unit: &[f64], k: usize, scratch: &mut Scratch) -> Answer {
        let answer = nearest(set, unit, k, scratch, &self.recent);
        self.count_queries((unit.len() / set.dims()) as u64);
        answer
    }

    /// Records proto-actions (unit-cube rows) for the next adaptation, on the hot path:
    /// never waits. Warm-up rows are counted but not kept; in `off` mode nothing is kept.
    /// `hint` picks the buffer shard tried first (callers rotate it per batch).
    #[inline]
    pub fn record(&self, unit_rows: &[f64], hint: usize) -> Recorded {
        let nothing = Recorded { kept: 0, wake: false };
        let policy = self.policy.load();
        if policy.mode == PolicyMode::Off {
            return nothing;
        }
        let n = self.spec.dims();
        let rows = (unit_rows.len() / n) as u64;
        let before = self.stats.recorded.fetch_add(rows, Ordering::Relaxed);
        let skip = policy.warmup.saturating_sub(before).min(rows);
        let kept = &unit_rows[skip as usize * n..];
        if kept.is_empty() {
            return nothing;
        }
        // Buffer fill is read from the buffer when asked for, so the hot path keeps no
        // gauge in step.
        if self.buffer.record(kept, hint).is_none() {
            return nothing;
        }
        let kept = rows - skip;
        let since = self.since_adapt.fetch_add(kept, Ordering::Relaxed) + kept;
        Recorded { kept, wake: self.due(&policy, since) }
    }

    /// Puts imported samples into the buffer, spread over its shards (they are not
    /// recorded queries: no counter moves).
    pub fn restore_samples(&self, rows: &[f64]) -> u64 {
        self.buffer.record_spread(rows)
    }

    /// A copy of the buffered samples, which stay buffered.
    pub fn buffered_samples(&self) -> Vec<f64> {
        self.buffer.snapshot()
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
            persist_failures: self.stats.persist_failures.load(Ordering::Relaxed),
            distances: self.recent.medians(),
            schedule: self.schedule.view(),
        }
    }

    /// The version a swap after `version` gets; refused at the last one, which the
    /// session then keeps serving (a version never wraps).
    pub fn next_version(&self, version: u64) -> Result<u64, AdaptError> {
        SessionRecord::next_version(version).ok_or_else(|| AdaptError::LastVersion {
            id: self.id.clone(),
            max: SessionRecord::MAX_VERSION,
        })
    }
}
