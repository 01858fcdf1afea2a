//! The session's adapter: the one owner of its tree, run synchronously by whoever hosts
//! the session (the server's tokio worker, on a blocking thread; the embedded mode's
//! plain thread). It wakes on the auto trigger, a manual adaptation or a policy change;
//! takes the buffered samples; runs the core's adapt driver; when the policy refines,
//! refines the driver's tree warm from the serving set ([`crate::refined`]); swaps only a
//! set that beat the serving one on the held-out samples by more than their noise (a
//! paired test against the serving set); persists through its [`Host`]; and only then
//! publishes, so a version anyone has seen is on disk.

use std::{
    sync::{atomic::Ordering, Arc},
    time::Instant,
};

use adaspace_core::{
    adapt_with, adapt_with_history, refine::RefineReport, DecayedHistory, IterationReport,
    PointSet, SpaceError, StopReason, Tree,
};
use adaspace_store::{Counters, Policy, PolicyMode, RefinedPoints, SessionRecord};

use crate::refined::{carried_over, off_lattice, refined_round, set_errors};
use crate::schedule::{self, Baseline, ScheduleDecision};
use crate::{best_mean_error as best, decide_swap, key_diff, now_ms, SessionState, SwapDecision};

/// What the adapter itself can refuse; each host's error type takes these in.
#[derive(Debug, thiserror::Error)]
pub enum AdaptError {
    /// Versions never wrap: at the last one a session serves on but cannot swap.
    #[error(
        "session {id} is at version {max}, the last one: it serves on but cannot adapt any more"
    )]
    LastVersion { id: String, max: u64 },
    /// The core refused the policy's rules for this tree (validated before, so a bug).
    #[error(transparent)]
    Space(#[from] SpaceError),
}

/// What the adapter needs from the process that runs it: durable writes of the
/// session's file, and to hear what happened (metrics, watchers, logs).
pub trait Host {
    type Error: From<AdaptError>;

    /// Writes `rec` durably, or fails and changes nothing (a host without a file
    /// succeeds). Called before anything it records is published.
    fn save(&mut self, rec: &SessionRecord) -> Result<(), Self::Error>;

    /// An adaptation with samples was counted.
    fn counted_adaptation(&mut self) {}

    /// The swap rule refused the driver's set.
    fn refused_swap(&mut self) {}

    /// A new set was persisted and published.
    fn published(&mut self, _published: &Published) {}

    /// Why an adaptation ran, or why a scheduled check skipped one.
    fn decided(&mut self, _decision: ScheduleDecision) {}
}

/// Why a set was published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapCause {
    /// An adaptation's set passed the swap rule.
    Adaptation,
    /// A raised coverage floor grew the levels the tree keeps: the same points at more
    /// depth, not counted as an adaptation's swap.
    CoverageFloor,
}

/// A set just published: what the watchers of the session hear.
#[derive(Debug, Clone)]
pub struct Published {
    pub set: Arc<PointSet>,
    /// The error of the set it replaced.
    pub mean_error_before: f64,
    /// What the file now records (swaps, errors, the swap time).
    pub counters: Counters,
    pub cause: SwapCause,
}

/// What one adaptation did.
#[derive(Debug, Clone)]
pub struct AdaptReport {
    pub samples: u64,
    pub mean_error_before: f64,
    /// The error of the set serving after the call (the old one when not swapped).
    pub mean_error_after: f64,
    pub size_before: u64,
    pub size_after: u64,
    /// Points of the old set missing from the new one, and the other way round.
    pub pruned: u64,
    pub expanded: u64,
    pub swapped: bool,
    pub stop_reason: AdaptStop,
    pub version_before: u64,
    pub version_after: u64,
    pub seconds: f64,
    pub iterations: Vec<IterationReport>,
    /// Held-out samples (0 without validation) and their mean error on the set serving
    /// before and after.
    pub holdout_samples: u64,
    pub holdout_error_before: f64,
    pub holdout_error_after: f64,
    /// What the refinement did, when the round refined (the policy's steps, or a
    /// refined serving set to carry over).
    pub refine: Option<RefineReport>,
}

/// Why an adaptation ended: the driver's own reason, or the swap rule's refusal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdaptStop {
    Driver(StopReason),
    /// The driver's set was not better than the serving one, so nothing was swapped.
    NotBetter,
}

impl AdaptStop {
    /// The wire's `AdaptReport.stop_reason`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Driver(r) => r.as_str(),
            Self::NotBetter => "not_better",
        }
    }
}

/// The owner of a session's tree. Only the adapter touches it, so adaptation needs no
/// lock; its methods take the state they publish into and the host they persist with.
#[derive(Debug)]
pub struct Adapter {
    tree: Tree,
    /// The batches past adaptations used, for decayed statistics (empty without).
    history: DecayedHistory,
    /// The scheduled mode's reference: the serving set at the last adaptation.
    baseline: Option<Baseline>,
    /// Whether the last adaptation swapped (the scheduled mode's `converging`).
    last_swapped: bool,
    /// Whether the serving set left the tree's lattice (a refined set); `None` until
    /// first needed (a restored session's set may be either).
    refined: Option<bool>,
}

impl Adapter {
    /// The adapter of the session whose published set was built from `tree`.
    pub fn new(tree: Tree) -> Self {
        Self {
            tree,
            history: DecayedHistory::default(),
            baseline: None,
            last_swapped: false,
            refined: None,
        }
    }

    /// Whether the serving set is off the tree's lattice.
    fn serves_refined(&mut self, s: &SessionState) -> bool {
        let tree = &self.tree;
        *self.refined.get_or_insert_with(|| off_lattice(tree, &s.current_arc()))
    }

    /// The serving set's errors on `rows`: the tree's own exact search for a lattice set,
    /// the set's K-NN for a refined one (the tree knows only its lattice points).
    fn serving_errors(&mut self, s: &SessionState, rows: &[f64], errors: &mut Vec<f64>) {
        if self.serves_refined(s) {
            set_errors(&s.current_arc(), rows, s.spec.error_fn, errors);
        } else {
            self.tree.exact_errors(rows, errors);
        }
    }

    /// What the auto trigger runs: in `auto` mode an adaptation once `adapt_every`
    /// samples were recorded; in the scheduled mode a check once `min_interval` were
    /// (since the last adaptation or check), which adapts only when the serving set went
    /// stale (`crate::schedule`). `None` when nothing was due or the check skipped.
    pub fn adapt_due<H: Host>(
        &mut self,
        s: &SessionState,
        host: &mut H,
    ) -> Result<Option<AdaptReport>, H::Error> {
        if !s.adaptation_due() {
            return Ok(None);
        }
        let policy = s.policy();
        let decision = match policy.mode {
            PolicyMode::Auto => ScheduleDecision::Interval,
            PolicyMode::Scheduled => self.check(s, &policy),
            PolicyMode::Manual | PolicyMode::Off => return Ok(None),
        };
        if !decision.adapts() {
            s.schedule.note(decision);
            host.decided(decision);
            return Ok(None);
        }
        self.run(s, None, host, decision).map(Some)
    }

    /// The scheduled mode's check: the serving set's error on the samples buffered since
    /// the last adaptation against its baseline, and the reach against its own.
    fn check(&mut self, s: &SessionState, policy: &Policy) -> ScheduleDecision {
        let since = s.since_adapt.load(Ordering::Relaxed);
        if since >= policy.max_interval {
            return ScheduleDecision::MaxInterval;
        }
        if self.baseline.is_none() {
            return ScheduleDecision::NoBaseline;
        }
        // The newest samples only: under drift the error grows with time since the
        // adaptation, and a mean over everything since would dilute the rise with the
        // samples right after it. CHECK_ROWS of them, so a check costs the same however
        // many samples wait.
        let rows = s.buffer.newest(schedule::CHECK_ROWS);
        let mut errors = Vec::new();
        self.serving_errors(s, &rows, &mut errors);
        let (mean, standard_error) = schedule::mean_and_standard_error(&errors);
        let Some(baseline) = self.baseline.as_mut() else {
            return ScheduleDecision::NoBaseline;
        };
        let rise = schedule::error_rise(baseline, mean, standard_error);
        s.schedule.note_rise(rise);
        let reach_now = s.recent_distances().medians().reach;
        let reach_then = baseline.reach;
        baseline.reach.get_or_insert(reach_now);
        let converging = self.last_swapped;
        let decision =
            schedule::decide(since, policy.max_interval, converging, rise, reach_now, reach_then);
        if decision == ScheduleDecision::Stable {
            s.schedule.checked_at.store(since, Ordering::Relaxed);
        }
        decision
    }

    /// Past batches kept for decayed statistics (0 without decay).
    pub fn decayed_batches(&self) -> usize {
        self.history.len()
    }

    /// The record of the session with `tree` at `version` with `counters`, serving
    /// `refined` points (`None`: the tree's lattice).
    fn record_of(
        tree: &Tree,
        s: &SessionState,
        version: u64,
        counters: Counters,
        refined: Option<RefinedPoints>,
    ) -> SessionRecord {
        SessionRecord {
            id: s.id.clone(),
            created_at_ms: s.created_at_ms,
            spec: s.spec.clone(),
            policy: s.policy(),
            version,
            tree: tree.snapshot(),
            counters,
            refined,
        }
    }

    /// The record the session's file would hold now: the serving version, the live
    /// counters.
    pub fn record_now(&self, s: &SessionState) -> SessionRecord {
        let current = s.current_arc();
        let refined = self.refined.unwrap_or_else(|| off_lattice(&self.tree, &current));
        let points = refined.then(|| RefinedPoints::of(&current));
        Self::record_of(&self.tree, s, current.version(), s.counters(), points)
    }

    /// Writes the serving session as it is now (a policy change, the last write at a
    /// stop: the counters move on between swaps).
    pub fn persist<H: Host>(&self, s: &SessionState, host: &mut H) -> Result<(), H::Error> {
        host.save(&self.record_now(s))
    }

    /// Handles a policy change: brings the rules in line ([`Self::sync_rules`]), or
    /// else persists the new policy.
    pub fn policy_changed<H: Host>(
        &mut self,
        s: &SessionState,
        host: &mut H,
    ) -> Result<(), H::Error> {
        match self.sync_rules(s, host)? {
            true => Ok(()),
            false => self.persist(s, host),
        }
    }

    /// Brings the tree's update rules in line with the policy. A raised floor grows the
    /// levels it keeps at once, which is a new set: persisted, then published as the
    /// next version ([`SwapCause::CoverageFloor`]). Returns whether the session was
    /// persisted.
    pub fn sync_rules<H: Host>(
        &mut self,
        s: &SessionState,
        host: &mut H,
    ) -> Result<bool, H::Error> {
        let rules = s.policy().rules;
        if rules == self.tree.rules() {
            return Ok(false);
        }
        let mut tree = self.tree.clone();
        // The policy was validated against this spec; a refusal here is a bug.
        tree.set_rules(rules).map_err(AdaptError::from)?;
        let current = s.current_arc();
        if tree.fingerprint() == self.tree.fingerprint() {
            self.tree = tree;
            self.persist(s, host)?;
            return Ok(true);
        }
        let version = s.next_version(current.version())?;
        // A refined set keeps its points; the nodes the floor adds start at their centres.
        let refined = self.serves_refined(s);
        let next = if refined {
            carried_over(&tree, &current).point_set(&s.spec.bounds, version)
        } else {
            PointSet::from_tree(&tree, &s.spec.bounds, version)
        };
        let mut counters = s.counters();
        counters.last_swap_at_ms = now_ms();
        // The same points at more depth: the error the session last measured stands.
        let me = counters.last_mean_error;
        self.publish(s, host, tree, next, !refined, counters, me, SwapCause::CoverageFloor)?;
        Ok(true)
    }

    /// Makes `tree` (whose set is `next`) the session's: persisted with `counters`, then
    /// published, then announced to the host. When the write fails nothing changes: the
    /// old tree and set stay, and the host's error says why.
    #[allow(clippy::too_many_arguments)]
    fn publish<H: Host>(
        &mut self,
        s: &SessionState,
        host: &mut H,
        tree: Tree,
        next: PointSet,
        from_tree: bool,
        counters: Counters,
        mean_error_before: f64,
        cause: SwapCause,
    ) -> Result<Arc<PointSet>, H::Error> {
        // A set built from the tree is its lattice; any other is checked.
        let refined = !from_tree && off_lattice(&tree, &next);
        let points = refined.then(|| RefinedPoints::of(&next));
        host.save(&Self::record_of(&tree, s, next.version(), counters, points))?;
        self.refined = Some(refined);
        self.tree = tree;
        let next = Arc::new(next);
        s.set.store(next.clone());
        // The adapter is the only writer of these: storing the recorded values is the
        // in-memory side of the write that just succeeded.
        let r = Ordering::Relaxed;
        s.stats.swaps.store(counters.swaps, r);
        s.stats.last_me.store(counters.last_mean_error.to_bits(), r);
        s.stats.best_me.store(counters.best_mean_error.to_bits(), r);
        s.stats.last_swap_ms.store(counters.last_swap_at_ms, r);
        host.published(&Published { set: next.clone(), mean_error_before, counters, cause });
        Ok(next)
    }

    /// One adaptation round over the buffered samples (`max_iterations`: the policy's
    /// when `None`), asked for explicitly ([`ScheduleDecision::Manual`]).
    pub fn adapt<H: Host>(
        &mut self,
        s: &SessionState,
        max_iterations: Option<u32>,
        host: &mut H,
    ) -> Result<AdaptReport, H::Error> {
        self.run(s, max_iterations, host, ScheduleDecision::Manual)
    }

    /// The adaptation round: the rules first (a manual adaptation may overtake a policy
    /// change's wake-up), then the driver (with the decayed past batches when the policy
    /// decays), the swap rule, the write and the swap, and the scheduled mode's new
    /// baseline.
    fn run<H: Host>(
        &mut self,
        s: &SessionState,
        max_iterations: Option<u32>,
        host: &mut H,
        decision: ScheduleDecision,
    ) -> Result<AdaptReport, H::Error> {
        self.sync_rules(s, host)?;
        let started = Instant::now();
        let policy = s.policy();
        let options = policy.adapt_options(max_iterations.unwrap_or(policy.max_iterations));
        let current = s.current_arc();
        let version_before = current.version();
        // Refused before the samples are taken: a session at the last version keeps them.
        let next_version = s.next_version(version_before)?;
        s.schedule.note(decision);
        host.decided(decision);
        let recorded = s.since_adapt.swap(0, Ordering::Relaxed);
        s.schedule.checked_at.store(0, Ordering::Relaxed);
        let samples = s.buffer.take();
        let recorded = recorded.max((samples.len() / s.spec.dims()) as u64);
        let mut tree = self.tree.clone();
        let run = match policy.decay {
            Some(half_life) => {
                let past = self.history.weighted(half_life, recorded);
                adapt_with_history(&mut tree, &samples, &past, &options)
            }
            None => {
                self.history.clear();
                adapt_with(&mut tree, &samples, &options)
            }
        };
        let outcome = &run.outcome;
        // What the swap rule judges: the driver's lattice set against the serving one
        // (the driver's own test, whose start is the serving set), or, when the session
        // refines or serves a refined set, the refinement of the driver's tree against
        // the serving set.
        let refining = outcome.samples > 0 && (policy.refine_steps > 0 || self.serves_refined(s));
        let round = refining.then(|| {
            refined_round(
                &tree,
                outcome.changed,
                &current,
                &samples,
                &policy,
                &s.spec.bounds,
                next_version,
            )
        });
        let decision = match round.as_ref().map(|r| r.decision) {
            None => decide_swap(&run),
            // Nothing moved, but the driver's shapes were tried and refused: the same
            // refusal (counted, and reported as not better) as without refinement.
            Some(SwapDecision::Unchanged) if decide_swap(&run) == SwapDecision::Refused => {
                SwapDecision::Refused
            }
            Some(d) => d,
        };
        let (me_before, me_after) =
            round.as_ref().map_or((outcome.initial_mean_error, outcome.final_mean_error), |r| {
                (r.mean_error_before, r.mean_error_after)
            });
        let (held_before, held_after, held_samples) = round.as_ref().map_or(
            (run.holdout.error_before, run.holdout.error_after, run.holdout.samples),
            |r| (r.holdout_error_before, r.holdout_error_after, r.holdout_samples),
        );
        let stats = &s.stats;
        // An adaptation is counted in memory only once its set (if any) is published:
        // whoever sees the count move sees the set it made. The record it persists
        // counts it already.
        let counted = outcome.samples > 0;
        let count = |host: &mut H| {
            if counted {
                stats.adaptations.fetch_add(1, Ordering::Relaxed);
                host.counted_adaptation();
            }
        };
        let mut report = AdaptReport {
            samples: outcome.samples as u64,
            mean_error_before: me_before,
            mean_error_after: me_before,
            size_before: current.len() as u64,
            size_after: current.len() as u64,
            pruned: 0,
            expanded: 0,
            swapped: false,
            stop_reason: AdaptStop::Driver(outcome.stop),
            version_before,
            version_after: version_before,
            seconds: 0.0,
            iterations: outcome.iterations.clone(),
            holdout_samples: held_samples as u64,
            holdout_error_before: held_before,
            holdout_error_after: held_before,
            refine: round.as_ref().map(|r| r.report),
        };
        match decision {
            SwapDecision::Swap => {
                let (next, from_tree) = match round {
                    Some(r) => (r.candidate, false),
                    None => (PointSet::from_tree(&tree, &s.spec.bounds, next_version), true),
                };
                let me = me_after;
                let mut counters = s.counters();
                counters.adaptations += u64::from(counted);
                counters.swaps += 1;
                counters.last_mean_error = me;
                counters.best_mean_error = best(counters.best_mean_error, counters.adaptations, me);
                counters.last_swap_at_ms = now_ms();
                let (pruned, expanded) = key_diff(&current, &next);
                let before = me_before;
                let cause = SwapCause::Adaptation;
                let published =
                    self.publish(s, host, tree, next, from_tree, counters, before, cause);
                count(host);
                let next = published?;
                report.mean_error_after = me;
                report.size_after = next.len() as u64;
                report.pruned = pruned;
                report.expanded = expanded;
                report.swapped = true;
                report.version_after = next.version();
                report.holdout_error_after = held_after;
            }
            SwapDecision::Refused => {
                count(host);
                stats.refused.fetch_add(1, Ordering::Relaxed);
                host.refused_swap();
                report.stop_reason = AdaptStop::NotBetter;
                note_unswapped_error(s, me_before);
            }
            _ if counted => {
                count(host);
                note_unswapped_error(s, me_before)
            }
            _ => {}
        }
        if outcome.samples > 0 {
            self.last_swapped = report.swapped
                && schedule::still_converging(
                    report.holdout_error_before,
                    report.holdout_error_after,
                );
        }
        if outcome.samples > 0 && policy.mode == PolicyMode::Scheduled {
            self.baseline = Some(self.baseline_on(s, &samples, &options));
        }
        if let Some(half_life) = policy.decay {
            self.history.push(samples, recorded, half_life);
        }
        report.seconds = started.elapsed().as_secs_f64();
        Ok(report)
    }

    /// The serving set's error on the batch's held-out samples (all of them without
    /// validation, which flatters the set it was fitted to), as the next checks'
    /// reference.
    fn baseline_on(
        &mut self,
        s: &SessionState,
        samples: &[f64],
        options: &adaspace_core::AdaptOptions,
    ) -> Baseline {
        let held = if options.holdout.fraction() > 0.0 {
            options.holdout.split(samples, self.tree.dims()).1
        } else {
            samples.to_vec()
        };
        let mut errors = Vec::new();
        self.serving_errors(s, &held, &mut errors);
        let (mean, standard_error) = schedule::mean_and_standard_error(&errors);
        Baseline { mean, standard_error, reach: None }
    }
}

/// An adaptation that swapped nothing still measured the serving set's error.
fn note_unswapped_error(s: &SessionState, me: f64) {
    let stats = &s.stats;
    stats.last_me.store(me.to_bits(), Ordering::Relaxed);
    let c = stats.counters();
    stats.best_me.store(best(c.best_mean_error, c.adaptations, me).to_bits(), Ordering::Relaxed);
}
