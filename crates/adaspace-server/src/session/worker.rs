//! The per-session adaptation worker: a tokio task around the session's `Adapter` (the
//! `adaspace-session` crate's, which the embedded mode runs on a plain thread). It
//! alone owns the adapter, so adaptation needs no lock: it wakes on the auto trigger, a
//! manual Adapt or a policy change, and runs the adapter's synchronous round (driver,
//! swap rule, persist, publish) on a blocking thread. Its [`Host`] is where the server
//! adds what the session crate leaves out: the file lock against deletion, metrics, log
//! lines and the watchers.

use std::sync::{Arc, Mutex};

use adaspace_session::{Adapter, Host, Published, ScheduleDecision, SwapCause};
use tokio::sync::{mpsc, oneshot};
use tracing::Instrument;

use super::{AdaptReport, SessionRecord};
use super::{Session, SessionError, SessionEvent, SwapEvent};
use crate::metric;
use adaspace_core::Tree;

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

pub(crate) struct Worker {
    session: Arc<Session>,
    /// Behind a mutex only to cross into the blocking thread: the worker is its one user.
    adapter: Arc<Mutex<Adapter>>,
    commands: mpsc::Receiver<Command>,
}

/// The server side of a session's adapter: writes under the session's file lock, and
/// counts, logs and announces what the adapter did.
struct ServerHost {
    session: Arc<Session>,
    /// The `trigger` label of the adaptation counter ("auto", "manual").
    trigger: &'static str,
}

impl Host for ServerHost {
    type Error = SessionError;

    fn save(&mut self, rec: &SessionRecord) -> Result<(), SessionError> {
        match self.session.save(rec) {
            Ok(true) => Ok(()),
            // The file is gone and must stay gone; whatever this write was for (a swap
            // above all) never happened, and the caller must not say it did.
            Ok(false) => Err(SessionError::Deleted { id: rec.id.clone() }),
            // Every failed write of this session is counted and logged here, whichever
            // job (swap, policy change, final write) made it.
            Err(source) => {
                self.session.count_persist_failure();
                metrics::counter!(metric::PERSIST_FAILURES).increment(1);
                tracing::error!(version = rec.version, error = %source, "persisting the \
                    session failed; the previous snapshot stays on disk");
                Err(SessionError::Persist { id: rec.id.clone(), cause: source })
            }
        }
    }

    fn counted_adaptation(&mut self) {
        metrics::counter!(metric::ADAPTATIONS, "trigger" => self.trigger).increment(1);
    }

    fn refused_swap(&mut self) {
        metrics::counter!(metric::REFUSED_SWAPS).increment(1);
    }

    fn decided(&mut self, decision: ScheduleDecision) {
        metrics::counter!(metric::SCHEDULE_DECISIONS, "decision" => decision.as_str()).increment(1);
    }

    fn published(&mut self, p: &Published) {
        let c = &p.counters;
        metrics::gauge!(metric::LAST_SWAP).set(c.last_swap_at_ms as f64 / 1000.0);
        match p.cause {
            SwapCause::Adaptation => metrics::counter!(metric::SWAPS).increment(1),
            SwapCause::CoverageFloor => tracing::info!(
                version = p.set.version(),
                points = p.set.len(),
                min_level = self.session.policy().rules.min_level,
                "coverage floor completed"
            ),
        }
        // No receivers is fine: nobody is watching.
        let _ = self.session.events.send(SessionEvent::Swapped(Arc::new(SwapEvent {
            set: p.set.clone(),
            mean_error_before: p.mean_error_before,
            mean_error_after: c.last_mean_error,
            swapped_at_ms: c.last_swap_at_ms,
        })));
    }
}

impl Worker {
    pub(crate) fn new(
        session: Arc<Session>,
        tree: Tree,
        commands: mpsc::Receiver<Command>,
    ) -> Self {
        Self { session, adapter: Arc::new(Mutex::new(Adapter::new(tree))), commands }
    }

    pub(crate) async fn run(mut self) {
        let span = tracing::info_span!("session", id = %self.session.id);
        async move {
            loop {
                tokio::select! {
                    cmd = self.commands.recv() => match cmd {
                        Some(Command::Adapt { max_iterations, reply }) => {
                            let r = self.adapt(Some(max_iterations), "manual").await.map(
                                |report| report.expect("an explicit adaptation always runs"),
                            );
                            let _ = reply.send(r);
                        }
                        Some(Command::Export { reply }) => {
                            let rec = lock(&self.adapter).record_now(&self.session);
                            let _ = reply.send(rec);
                        }
                        Some(Command::Stop { persist, reply }) => {
                            if persist {
                                let persisted =
                                    self.blocking("stop", |a, s, h| a.persist(s, h)).await;
                                match persisted {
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

    /// Runs `job` on the adapter off the async runtime, in the worker's span.
    async fn blocking<T: Send + 'static>(
        &self,
        trigger: &'static str,
        job: impl FnOnce(&mut Adapter, &Session, &mut ServerHost) -> Result<T, SessionError>
            + Send
            + 'static,
    ) -> Result<T, SessionError> {
        let adapter = self.adapter.clone();
        let session = self.session.clone();
        let span = tracing::Span::current();
        tokio::task::spawn_blocking(move || {
            let _entered = span.enter();
            let mut host = ServerHost { session: session.clone(), trigger };
            job(&mut lock(&adapter), &session, &mut host)
        })
        .await
        .map_err(SessionError::Worker)?
    }

    async fn on_trigger(&mut self) {
        if self.session.take_policy_change() {
            match self.blocking("policy", |a, s, h| a.policy_changed(s, h)).await {
                // A deleted session's policy has nowhere to go, and needs none.
                Ok(()) | Err(SessionError::Deleted { .. }) => {}
                Err(e) => tracing::error!(error = %e, "persisting the policy change failed"),
            }
        }
        // A sealed session (an export in progress) does not adapt: the copy must stay
        // exact. Its samples wait; the next recorded row after the seal triggers again.
        if self.session.adaptation_due() && self.session.sealed_secs() == 0 {
            match self.adapt(None, "auto").await {
                // The scheduled mode's check skipped: counted through the host.
                Ok(_) => {}
                Err(SessionError::Deleted { .. }) => {
                    tracing::info!("session deleted during an automatic adaptation; not swapped")
                }
                Err(e) => tracing::error!(error = %e, "automatic adaptation failed"),
            }
        }
    }

    /// An explicit adaptation (`manual`: `Some(max_iterations)`), or what the auto
    /// trigger is due for (`None`: the adapter's `adapt_due`, which in the scheduled
    /// mode may skip, answering `None`).
    async fn adapt(
        &mut self,
        manual: Option<Option<u32>>,
        trigger: &'static str,
    ) -> Result<Option<AdaptReport>, SessionError> {
        // An Adapt sent just before an export sealed the session arrives after it.
        self.session.check_unsealed()?;
        // In progress until it ends, whoever waits for it (auto, or a manual call that
        // may have given up at its deadline): the idle TTL does not reap it meanwhile.
        let session = self.session.clone();
        let _busy = session.busy();
        let report = self
            .blocking(trigger, move |a, s, h| match manual {
                Some(max_iterations) => a.adapt(s, max_iterations, h).map(Some),
                None => a.adapt_due(s, h),
            })
            .await?;
        let Some(report) = report else { return Ok(None) };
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
        Ok(Some(report))
    }
}

/// The adapter, whole even if a job panicked: it replaces its tree only after a write
/// succeeded, so a panic part-way leaves the tree it had.
fn lock(adapter: &Mutex<Adapter>) -> std::sync::MutexGuard<'_, Adapter> {
    adapter.lock().unwrap_or_else(|p| p.into_inner())
}
