//! The per-session adaptation worker. It alone owns the session's tree and writes its
//! file, so adaptation needs no lock: it wakes on the auto trigger, a manual Adapt or a
//! policy change; takes the buffered samples; runs the adapt driver and builds the next
//! `PointSet` on a blocking thread; swaps only a set that beat the serving one on the
//! held-out samples by more than their noise (the driver's paired test, whose start is
//! the serving set); persists; swaps; notifies watchers.

use std::{
    sync::{atomic::Ordering, Arc},
    time::Instant,
};

use tokio::sync::{mpsc, oneshot};
use tracing::Instrument;

use super::SessionRecord;
use super::{now_ms, PolicyMode, Session, SessionError, SessionEvent, SwapEvent};
use crate::telemetry::metric;
use adaspace_core::{
    adapt_with, best_mean_error as best, decide_swap, key_diff, IterationReport, PointSet,
    StopReason, SwapDecision, Tree,
};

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
                                match self.persist(self.session.current_arc().version()).await {
                                    Ok(()) | Err(SessionError::Deleted { .. }) => {}
                                    Err(e) => tracing::error!(error = %e, "final persist failed"),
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
            match persisted {
                // A deleted session's policy has nowhere to go, and needs none.
                Ok(()) | Err(SessionError::Deleted { .. }) => {}
                Err(e) => tracing::error!(error = %e, "persisting the policy change failed"),
            }
        }
        let p = self.session.policy();
        // A sealed session (an export in progress) does not adapt: the copy must stay
        // exact. Its samples wait; the next recorded row after the seal triggers again.
        if p.mode == PolicyMode::Auto
            && self.session.since_adapt.load(Ordering::Relaxed) >= p.adapt_every
            && self.session.sealed_secs() == 0
        {
            match self.adapt(None, "auto").await {
                Ok(_) => {}
                Err(SessionError::Deleted { .. }) => {
                    tracing::info!("session deleted during an automatic adaptation; not swapped")
                }
                Err(e) => tracing::error!(error = %e, "automatic adaptation failed"),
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
        match saved {
            Ok(true) => Ok(()),
            // The file is gone and must stay gone; whatever this write was for (a swap
            // above all) never happened, and the caller must not say it did.
            Ok(false) => Err(SessionError::Deleted { id }),
            // Every failed write of this session is counted and logged here, whichever
            // job (swap, policy change, final write) made it.
            Err(source) => {
                self.session.stats.persist_failures.fetch_add(1, Ordering::Relaxed);
                metrics::counter!(metric::PERSIST_FAILURES).increment(1);
                tracing::error!(version, error = %source, "persisting the session failed; \
                    the previous snapshot stays on disk");
                Err(SessionError::Persist { id, cause: source })
            }
        }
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
        let next = PointSet::from_tree(&tree, &s.spec.bounds, s.next_version(current.version())?);
        let mut counters = s.stats.counters();
        counters.last_swap_at_ms = now_ms();
        // The same points at more depth: the error the session last measured stands.
        let me = counters.last_mean_error;
        let next = self.swap_in(tree, next, counters, me).await?;
        tracing::info!(
            version = next.version(),
            points = next.len(),
            min_level = rules.min_level,
            "coverage floor completed"
        );
        Ok(true)
    }

    /// Makes `tree` (whose set is `next`) the session's: persisted with `counters`, then
    /// swapped in, then announced to watchers. Durable before visible, so a version a
    /// client has seen always survives a crash; when the write fails (or the session
    /// was deleted meanwhile) nothing changes, the old tree and set stay, and the error
    /// says why. `counters` are what the file records and the stats then show (the
    /// caller's count of swaps, errors and the swap time); `mean_error_before` is what
    /// the watchers hear the set replaced.
    async fn swap_in(
        &mut self,
        tree: Tree,
        next: PointSet,
        counters: super::Counters,
        mean_error_before: f64,
    ) -> Result<Arc<PointSet>, SessionError> {
        let old_tree = std::mem::replace(&mut self.tree, tree);
        if let Err(e) = self.save(self.record(next.version(), counters)).await {
            self.tree = old_tree;
            return Err(e);
        }
        let s = &self.session;
        let next = Arc::new(next);
        s.set.store(next.clone());
        // The worker is the only writer of these: storing the recorded values is the
        // in-memory side of the write that just succeeded.
        let r = Ordering::Relaxed;
        s.stats.swaps.store(counters.swaps, r);
        s.stats.last_me.store(counters.last_mean_error.to_bits(), r);
        s.stats.best_me.store(counters.best_mean_error.to_bits(), r);
        s.stats.last_swap_ms.store(counters.last_swap_at_ms, r);
        metrics::gauge!(metric::LAST_SWAP).set(counters.last_swap_at_ms as f64 / 1000.0);
        // No receivers is fine: nobody is watching.
        let _ = s.events.send(SessionEvent::Swapped(Arc::new(SwapEvent {
            set: next.clone(),
            mean_error_before,
            mean_error_after: counters.last_mean_error,
            swapped_at_ms: counters.last_swap_at_ms,
        })));
        Ok(next)
    }

    async fn adapt(
        &mut self,
        max_iterations: Option<u32>,
        trigger: &'static str,
    ) -> Result<AdaptReport, SessionError> {
        // An Adapt sent just before an export sealed the session arrives after it.
        self.session.check_unsealed()?;
        // In progress until it ends, whoever waits for it (auto, or a manual call that
        // may have given up at its deadline): the idle TTL does not reap it meanwhile.
        let session = self.session.clone();
        let _busy = session.busy();
        // A manual Adapt may overtake the policy change's wake-up.
        self.sync_rules().await?;
        let started = Instant::now();
        let s = self.session.clone();
        let policy = s.policy();
        let options = policy.adapt_options(max_iterations.unwrap_or(policy.max_iterations));
        let current = s.current_arc();
        let version_before = current.version();
        // Refused before the samples are taken: a session at the last version keeps them.
        let next_version = s.next_version(version_before)?;
        s.since_adapt.store(0, Ordering::Relaxed);
        let samples = s.buffer.take();
        let bounds = s.spec.bounds.clone();
        let mut tree = self.tree.clone();
        let (tree, run, next) = tokio::task::spawn_blocking(move || {
            let run = adapt_with(&mut tree, &samples, &options);
            let next = (decide_swap(&run) == SwapDecision::Swap)
                .then(|| PointSet::from_tree(&tree, &bounds, next_version));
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
                let me = outcome.final_mean_error;
                let mut counters = stats.counters();
                counters.swaps += 1;
                counters.last_mean_error = me;
                counters.best_mean_error = best(counters.best_mean_error, counters.adaptations, me);
                counters.last_swap_at_ms = now_ms();
                let (pruned, expanded) = key_diff(&current, &next);
                let next = self.swap_in(tree, next, counters, outcome.initial_mean_error).await?;
                metrics::counter!(metric::SWAPS).increment(1);
                report.mean_error_after = me;
                report.size_after = next.len() as u64;
                report.pruned = pruned;
                report.expanded = expanded;
                report.swapped = true;
                report.version_after = next.version();
                report.holdout_error_after = run.holdout.error_after;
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
