//! The embedded session: the `adaspace-session` crate's state and adapter, the same the
//! server's sessions run, hosted on a plain thread instead of a tokio task. Queries read
//! the current `PointSet` through an `ArcSwap` guard and record into the sharded sample
//! buffer without waiting; one background thread per session runs the session's
//! `Adapter` (which owns the tree, adapts it, and publishes each new set with one
//! pointer store). So, exactly as in the server, a query never waits on adaptation, and
//! given the same spec, policy and samples in the same order, the points, keys and
//! versions are the server's.
//!
//! With a file (`path=`), the session is persisted as the server persists its own, in
//! the same format (`adaspace_store`): at creation, on every swap and policy change,
//! and when it stops; always durable before visible (write, then swap). Only the worker
//! writes after creation, so writes never race.

use std::{
    path::{Path, PathBuf},
    sync::{
        atomic::{AtomicBool, AtomicUsize, Ordering},
        mpsc, Arc,
    },
    thread::JoinHandle,
    time::Duration,
};

use adaspace_core::{adapt_with, PointSet, Tree};
use adaspace_session::{now_ms, AdaptReport, Adapter, Host, SessionState};
use adaspace_store::{
    Counters, DirHold, FileError, Policy, PolicyMode, SessionRecord, SessionSpec,
};

use crate::{error::EmbedError, spec};

enum Command {
    Adapt {
        max_iterations: Option<u32>,
        reply: mpsc::Sender<Result<AdaptReport, EmbedError>>,
    },
    /// The auto threshold was crossed, or the policy changed.
    Wake,
    Stop,
}

/// What the query side and the worker share: the session crate's state, and the
/// embedded mode's own parts.
#[derive(Debug)]
pub struct Shared {
    state: SessionState,
    /// The session's file, if it has one.
    pub path: Option<PathBuf>,
    /// The buffer shard hint, rotated per recorded call as the server's stream does.
    hint: AtomicUsize,
    /// A `Wake` is queued and not yet handled: the hot path queues at most one.
    wake_pending: AtomicBool,
    commands: mpsc::Sender<CommandBox>,
}

/// One answered batch (row-major (B, K, n) actions and (B, K) keys and distances) and
/// the K it was answered with: at most the set's size.
#[derive(Debug)]
pub struct Answer {
    pub found: adaspace_session::Answer,
    pub k: usize,
    pub k_truncated: bool,
}

thread_local! {
    /// Per-thread query scratch, so concurrent queries neither share nor allocate it.
    static SCRATCH: std::cell::RefCell<adaspace_core::Scratch> = Default::default();
}

impl std::ops::Deref for Shared {
    type Target = SessionState;

    fn deref(&self) -> &SessionState {
        &self.state
    }
}

impl Shared {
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

    /// Answers unit-cube rows from one version, as the server's stream does, and records
    /// them when `record` (and `can_record`: not a forked copy).
    pub fn answer(&self, unit: &[f64], k: usize, record: bool, can_record: bool) -> Answer {
        let set = self.current();
        let kk = k.min(set.len());
        let found = SCRATCH.with_borrow_mut(|scratch| self.state.answer(&set, unit, kk, scratch));
        drop(set);
        if record && can_record {
            let hint = self.hint.fetch_add(1, Ordering::Relaxed).wrapping_add(1);
            let recorded = self.state.record(unit, hint);
            // The server's stored `Notify` permit: one wake-up however many batches
            // arrive while the worker is busy.
            if recorded.wake && !self.wake_pending.swap(true, Ordering::AcqRel) {
                let _ = self.commands.send(CommandBox(Command::Wake));
            }
        }
        Answer { found, k: kk, k_truncated: kk < k }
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
        let mut tree =
            Tree::with_split(spec.tree_config(), policy.split, policy.rules, &spec::limits())?;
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
            refined: None,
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
        let set = PointSet::from_tree(&tree, &rec.spec.bounds, rec.version);
        Self::start(rec, tree, set, path, dir, buffer_samples)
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
        // The served set: checked here, like the tree, before anything starts.
        let set = rec.restore_set(&tree).map_err(|e| corrupt(e.to_string()))?;
        if let Some(diff) = expect.and_then(|want| spec::spec_mismatch(&rec.spec, want)) {
            return Err(EmbedError::SpecMismatch { path: path.to_owned(), id: rec.id, diff });
        }
        Self::start(rec, tree, set, Some(path.to_owned()), Some(dir), buffer_samples).map(Some)
    }

    /// Publishes the record's set `set` (its tree is `tree`) at its version, with its
    /// counters, and starts the worker.
    fn start(
        rec: SessionRecord,
        tree: Tree,
        set: PointSet,
        path: Option<PathBuf>,
        dir: Option<DirHold>,
        buffer_samples: usize,
    ) -> Result<Self, EmbedError> {
        let (tx, rx) = mpsc::channel();
        let state = SessionState::new(
            rec.id,
            rec.created_at_ms,
            rec.spec,
            rec.policy,
            set,
            &rec.counters,
            buffer_samples,
        );
        let shared = Arc::new(Shared {
            state,
            path,
            hint: AtomicUsize::new(0),
            wake_pending: AtomicBool::new(false),
            commands: tx,
        });
        let worker = Worker { shared: shared.clone(), adapter: Adapter::new(tree), commands: rx };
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
        self.shared.state.set_policy(policy);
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
    adapter: Adapter,
    commands: mpsc::Receiver<CommandBox>,
}

/// The embedded side of the adapter: writes the session's file, if it has one.
struct FileHost<'a> {
    shared: &'a Shared,
}

impl Host for FileHost<'_> {
    type Error = EmbedError;

    /// Every failed write is counted here, whichever job made it.
    fn save(&mut self, rec: &SessionRecord) -> Result<(), EmbedError> {
        let Some(path) = &self.shared.path else { return Ok(()) };
        adaspace_store::save(path, rec).map_err(|cause| {
            self.shared.count_persist_failure();
            EmbedError::Persist { id: rec.id.clone(), cause }
        })
    }
}

impl Worker {
    fn run(mut self) {
        let shared = self.shared.clone();
        let mut host = FileHost { shared: &shared };
        while let Ok(CommandBox(cmd)) = self.commands.recv() {
            match cmd {
                Command::Adapt { max_iterations, reply } => {
                    let _ = reply.send(self.adapter.adapt(&shared, max_iterations, &mut host));
                }
                Command::Wake => {
                    shared.wake_pending.store(false, Ordering::Release);
                    if shared.take_policy_change() {
                        // Nobody waits for this job: a failed write is counted in
                        // `persist_failures`, and the next write carries the policy.
                        let _ = self.adapter.policy_changed(&shared, &mut host);
                    }
                    // Auto adapts on its interval; the schedule checks and may skip.
                    let _ = self.adapter.adapt_due(&shared, &mut host);
                }
                Command::Stop => {
                    // The counters (queries, recorded samples) move on between swaps.
                    let _ = self.adapter.persist(&shared, &mut host);
                    return;
                }
            }
        }
    }
}
