//! The per-session adaptation worker. It alone owns the session's tree and writes its
//! file, so adaptation needs no lock: it wakes on the auto trigger, a manual Adapt or a
//! policy change; takes the buffered samples; runs the adapt driver and builds the next
//! `PointSet` on a blocking thread; swaps only a set that beat the serving one on the
//! held-out samples by more than their noise (the driver's paired test, whose start is
//! the serving set); persists; swaps; notifies watchers.

use std::{
    collections::HashSet,
    sync::{atomic::Ordering, Arc},
    time::Instant,
};

use tokio::sync::{mpsc, oneshot};
use tracing::Instrument;

use super::SessionRecord;
use super::{now_ms, PolicyMode, Session, SessionError, SessionEvent, SwapEvent};
use crate::telemetry::metric;
use adaspace_core::{adapt_with, AdaptRun, IterationReport, PointSet, StopReason, Tree};

pub(crate) enum Command {
    Adapt {
        max_iterations: Option<u32>,
        reply: oneshot::Sender<Result<AdaptReport, SessionError>>,
    },
    Stop {
        persist: bool,
        reply: oneshot::Sender<()>,
    },
    /// The record the session's file would hold now (ExportSession).
    Export {
        reply: oneshot::Sender<SessionRecord>,
    },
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
}

/// Why an adaptation ended: the driver's own reason, or the worker's refusal.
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

/// Whether a driver run's result replaces the current set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapDecision {
    Swap,
    NoSamples,
    Unchanged,
    /// Updates changed the shape, but no shape was better than the serving set: on the
    /// held-out samples by more than their noise, or (without validation) on the
    /// samples.
    Refused,
}

/// The swap rule. The driver starts from the serving set's tree and returns to it unless
/// a shape passes its paired test, so a changed tree has passed; the worker checks the
/// test's verdict again, because serving a worse set is the one thing it must never do.
pub fn decide_swap(run: &AdaptRun) -> SwapDecision {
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

pub(crate) struct Worker {
    session: Arc<Session>,
    tree: Tree,
    commands: mpsc::Receiver<Command>,
}

impl Worker {
    pub(crate) fn new(
        session: Arc<Session>,
        tree: Tree,
        commands: mpsc::Receiver<Command>,
    ) -> Self {
        Self { session, tree, commands }
    }

    pub(crate) async fn run(mut self) {
        let span = tracing::info_span!("session", id = %self.session.id);
        async move {
            loop {
                tokio::select! {
                    cmd = self.commands.recv() => match cmd {
                        Some(Command::Adapt { max_iterations, reply }) => {
                            let r = self.adapt(max_iterations, "manual").await;
                            let _ = reply.send(r);
                        }
                        Some(Command::Export { reply }) => {
                            let version = self.session.current_arc().version();
                            let _ = reply.send(self.record(version, self.session.stats.counters()));
                        }
                        Some(Command::Stop { persist, reply }) => {
                            if persist {
                                if let Err(e) = self.persist(self.session.current_arc().version()).await {
                                    tracing::error!(error = %e, "final persist failed");
                                }
                            }
                            let _ = reply.send(());
                            return;
                        }
                        None => return,
                    },
                    () = self.session.trigger.notified() => self.on_trigger().await,
                }
            }
        }
        .instrument(span)
        .await
    }

    async fn on_trigger(&mut self) {
        let s = &self.session;
        if s.policy_dirty.swap(false, Ordering::AcqRel) {
            let persisted = match self.sync_rules().await {
                Ok(true) => Ok(()),
                Ok(false) => self.persist(self.session.current_arc().version()).await,
                Err(e) => Err(e),
            };
            if let Err(e) = persisted {
                tracing::error!(error = %e, "persisting the policy change failed");
            }
        }
        let p = self.session.policy();
        // A sealed session (an export in progress) does not adapt: the copy must stay
        // exact. Its samples wait; the next recorded row after the seal triggers again.
        if p.mode == PolicyMode::Auto
            && self.session.since_adapt.load(Ordering::Relaxed) >= p.adapt_every
            && self.session.sealed_secs() == 0
        {
            if let Err(e) = self.adapt(None, "auto").await {
                tracing::error!(error = %e, "automatic adaptation failed");
            }
        }
    }

    fn record(&self, version: u64, counters: super::Counters) -> SessionRecord {
        let s = &self.session;
        SessionRecord {
            id: s.id.clone(),
            created_at_ms: s.created_at_ms,
            spec: s.spec.clone(),
            policy: s.policy(),
            version,
            tree: self.tree.snapshot(),
            counters,
        }
    }

    async fn save(&self, rec: SessionRecord) -> Result<(), SessionError> {
        let session = self.session.clone();
        let id = rec.id.clone();
        let version = rec.version;
        let saved = tokio::task::spawn_blocking(move || session.save(&rec))
            .await
            .map_err(SessionError::Worker)?;
        // Every failed write of this session is counted and logged here, whichever job
        // (swap, policy change, final write) made it.
        saved.map_err(|source| {
            self.session.stats.persist_failures.fetch_add(1, Ordering::Relaxed);
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            tracing::error!(version, error = %source, "persisting the session failed; the \
                previous snapshot stays on disk");
            SessionError::Persist { id, source }
        })
    }

    async fn persist(&self, version: u64) -> Result<(), SessionError> {
        self.save(self.record(version, self.session.stats.counters())).await
    }

    /// Brings the tree's update rules in line with the policy. A raised floor grows the
    /// levels it keeps at once, which is a new set: persisted, then swapped in as the
    /// next version (watchers hear it). Returns whether the session was persisted.
    async fn sync_rules(&mut self) -> Result<bool, SessionError> {
        let rules = self.session.policy().rules;
        if rules == self.tree.rules() {
            return Ok(false);
        }
        let mut tree = self.tree.clone();
        // The handler validated the rules against this spec; a refusal here is a bug.
        tree.set_rules(rules)?;
        let s = self.session.clone();
        let current = s.current_arc();
        if tree.fingerprint() == self.tree.fingerprint() {
            self.tree = tree;
            self.persist(current.version()).await?;
            return Ok(true);
        }
        let next = Arc::new(PointSet::from_tree(&tree, &s.spec.bounds, current.version() + 1));
        let swapped_at_ms = now_ms();
        let mut counters = s.stats.counters();
        counters.last_swap_at_ms = swapped_at_ms;
        let old_tree = std::mem::replace(&mut self.tree, tree);
        if let Err(e) = self.save(self.record(next.version(), counters)).await {
            self.tree = old_tree;
            metrics::counter!(metric::PERSIST_FAILURES).increment(1);
            return Err(e);
        }
        s.set.store(next.clone());
        s.stats.last_swap_ms.store(swapped_at_ms, Ordering::Relaxed);
        tracing::info!(
            version = next.version(),
            points = next.len(),
            min_level = rules.min_level,
            "coverage floor completed"
        );
        let me = f64::from_bits(s.stats.last_me.load(Ordering::Relaxed));
        let _ = s.events.send(SessionEvent::Swapped(Arc::new(SwapEvent {
            set: next,
            mean_error_before: me,
            mean_error_after: me,
            swapped_at_ms,
        })));
        Ok(true)
    }

    async fn adapt(
        &mut self,
        max_iterations: Option<u32>,
        trigger: &'static str,
    ) -> Result<AdaptReport, SessionError> {
        // An Adapt sent just before an export sealed the session arrives after it.
        self.session.check_unsealed()?;
        // A manual Adapt may overtake the policy change's wake-up.
        self.sync_rules().await?;
        let started = Instant::now();
        let s = self.session.clone();
        let policy = s.policy();
        let options = policy.adapt_options(max_iterations.unwrap_or(policy.max_iterations));
        s.since_adapt.store(0, Ordering::Relaxed);
        let samples = s.buffer.take();
        metrics::gauge!(metric::BUFFER_FILL).decrement((samples.len() / s.spec.dims()) as f64);
        let current = s.current_arc();
        let version_before = current.version();
        let bounds = s.spec.bounds.clone();
        let mut tree = self.tree.clone();
        let (tree, run, next) = tokio::task::spawn_blocking(move || {
            let run = adapt_with(&mut tree, &samples, &options);
            let next = (decide_swap(&run) == SwapDecision::Swap)
                .then(|| PointSet::from_tree(&tree, &bounds, version_before + 1));
            (tree, run, next)
        })
        .await
        .map_err(SessionError::Worker)?;

        let decision = decide_swap(&run);
        let outcome = &run.outcome;
        let stats = &s.stats;
        if outcome.samples > 0 {
            stats.adaptations.fetch_add(1, Ordering::Relaxed);
            metrics::counter!(metric::ADAPTATIONS, "trigger" => trigger).increment(1);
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
            stop_reason: AdaptStop::Driver(outcome.stop),
            version_before,
            version_after: version_before,
            seconds: 0.0,
            iterations: outcome.iterations.clone(),
            holdout_samples: run.holdout.samples as u64,
            holdout_error_before: run.holdout.error_before,
            holdout_error_after: run.holdout.error_before,
        };
        match (decision, next) {
            (SwapDecision::Swap, Some(next)) => {
                let swapped_at_ms = now_ms();
                let me = outcome.final_mean_error;
                let mut counters = stats.counters();
                counters.swaps += 1;
                counters.last_mean_error = me;
                counters.best_mean_error = best(counters.best_mean_error, counters.adaptations, me);
                counters.last_swap_at_ms = swapped_at_ms;
                // Durable before visible: a version a client has seen always survives.
                let old_tree = std::mem::replace(&mut self.tree, tree);
                if let Err(e) = self.save(self.record(next.version(), counters)).await {
                    self.tree = old_tree;
                    return Err(e);
                }
                let (pruned, expanded) = key_diff(&current, &next);
                let next = Arc::new(next);
                s.set.store(next.clone());
                stats.swaps.fetch_add(1, Ordering::Relaxed);
                stats.last_me.store(me.to_bits(), Ordering::Relaxed);
                stats.best_me.store(counters.best_mean_error.to_bits(), Ordering::Relaxed);
                stats.last_swap_ms.store(swapped_at_ms, Ordering::Relaxed);
                metrics::counter!(metric::SWAPS).increment(1);
                metrics::gauge!(metric::LAST_SWAP).set(swapped_at_ms as f64 / 1000.0);
                report.mean_error_after = me;
                report.size_after = next.len() as u64;
                report.pruned = pruned;
                report.expanded = expanded;
                report.swapped = true;
                report.version_after = next.version();
                report.holdout_error_after = run.holdout.error_after;
                // No receivers is fine: nobody is watching.
                let _ = s.events.send(SessionEvent::Swapped(Arc::new(SwapEvent {
                    set: next,
                    mean_error_before: outcome.initial_mean_error,
                    mean_error_after: me,
                    swapped_at_ms,
                })));
            }
            (SwapDecision::Refused, _) => {
                stats.refused.fetch_add(1, Ordering::Relaxed);
                metrics::counter!(metric::REFUSED_SWAPS).increment(1);
                report.stop_reason = AdaptStop::NotBetter;
                self.note_unswapped_error(outcome.initial_mean_error);
            }
            _ if outcome.samples > 0 => self.note_unswapped_error(outcome.initial_mean_error),
            _ => {}
        }
        report.seconds = started.elapsed().as_secs_f64();
        metrics::histogram!(metric::ADAPTATION_SECONDS).record(report.seconds);
        tracing::info!(
            trigger,
            samples = report.samples,
            before = report.mean_error_before,
            after = report.mean_error_after,
            swapped = report.swapped,
            stop = report.stop_reason.as_str(),
            version = report.version_after,
            seconds = report.seconds,
            "adaptation"
        );
        Ok(report)
    }

    fn note_unswapped_error(&self, me: f64) {
        let stats = &self.session.stats;
        stats.last_me.store(me.to_bits(), Ordering::Relaxed);
        let c = stats.counters();
        stats
            .best_me
            .store(best(c.best_mean_error, c.adaptations, me).to_bits(), Ordering::Relaxed);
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

#[cfg(test)]
mod tests {
    use super::*;

    use adaspace_core::{compare_paired, AdaptOutcome, HoldoutReport};

    fn run(
        samples: usize,
        changed: bool,
        stop: StopReason,
        held: Option<(&[f64], &[f64])>,
    ) -> AdaptRun {
        let (before, after) = (0.2, if changed { 0.1 } else { 0.2 });
        AdaptRun {
            outcome: AdaptOutcome {
                samples,
                initial_size: 3,
                initial_mean_error: before,
                final_mean_error: after,
                final_size: 3,
                best_iteration: 1,
                iterations: Vec::new(),
                stop,
                changed,
            },
            holdout: HoldoutReport {
                fraction: if held.is_some() { 0.2 } else { 0.0 },
                samples: held.map_or(0, |(b, _)| b.len()),
                error_before: 0.0,
                error_after: 0.0,
                comparison: held.map(|(b, a)| compare_paired(b, a)),
            },
        }
    }

    #[test]
    fn swaps_only_a_changed_set_that_passed_the_paired_test() {
        use StopReason::*;
        let better: (&[f64], &[f64]) = (&[0.3, 0.2, 0.25, 0.3], &[0.1, 0.05, 0.1, 0.12]);
        let noise: (&[f64], &[f64]) = (&[0.3, 0.2, 0.25, 0.3], &[0.2, 0.3, 0.2, 0.31]);
        assert_eq!(decide_swap(&run(0, false, NoSamples, None)), SwapDecision::NoSamples);
        assert_eq!(decide_swap(&run(10, false, Unchanged, None)), SwapDecision::Unchanged);
        assert_eq!(decide_swap(&run(10, true, Unchanged, None)), SwapDecision::Swap);
        assert_eq!(decide_swap(&run(10, true, MaxIterations, Some(better))), SwapDecision::Swap);
        // The driver went back to the start: updates changed the shape, none was better.
        assert_eq!(decide_swap(&run(10, false, NotBetter, Some(noise))), SwapDecision::Refused);
        // A changed tree whose test failed is refused even if the driver kept it.
        assert_eq!(decide_swap(&run(10, true, MaxIterations, Some(noise))), SwapDecision::Refused);
        let mut worse = run(10, true, Unchanged, None);
        worse.outcome.final_mean_error = 0.3;
        assert_eq!(decide_swap(&worse), SwapDecision::Refused);
    }

    #[test]
    fn best_error_starts_at_the_first_measurement() {
        assert_eq!(best(0.0, 1, 0.4), 0.4);
        assert_eq!(best(0.4, 2, 0.5), 0.4);
        assert_eq!(best(0.4, 3, 0.1), 0.1);
    }
}
