//! Persistence in a data directory: one file per record (a session), framed and
//! checksummed. The store knows how to write and read back any [`Record`] safely; what a
//! record holds, and how each format version of it decodes, is the record's business.
//!
//! File format (the `adaspace-store` crate's framing, which the embedded mode writes
//! too): the 8-byte magic `ADASPACE`, the format version (u32 LE), an FNV-1a 64
//! checksum of the body (u64 LE), then the body (postcard). A newer format gets a new
//! version number and a decoder in the record's [`Record::decode_body`]; an unknown
//! version is never guessed at.
//!
//! Writes are atomic (the store crate's `write_atomic_with`): a temp file in the same
//! directory (`<id>.session.<pid>.<n>.tmp`, a unique name, so no other writer's rename
//! takes it away), fsync, rename over the old file, fsync the directory. A reader therefore sees the old or the new file, never a
//! torn one, even across kill -9 or power loss. Files that fail to decode are moved
//! aside (`*.corrupt-<unix secs>`) with a log line naming the reason; the rest load.
//!
//! Faults: [`StoreFaults`] makes chosen file operations fail with a chosen OS error
//! (disk full, permission denied, an fsync error), for the tests that show a failing
//! disk never costs the snapshot already on it. Nothing enables it but
//! [`Store::with_faults`]; the CLI never does.
//!
//! One process at a time: [`Store::open`] takes an exclusive OS lock on
//! `adaspace.lock` in the directory (holding the holder's pid) for as long as any clone
//! of the store lives. Two servers on one directory would each write their own view of a
//! session over the other's, and a swap one of them made would silently roll back. The
//! embedded mode respects the same lock (`adaspace_store::hold_dir`): it holds it shared
//! while it has a file there, and refuses a file in a directory a server holds.

use std::{
    fs::{self, File, OpenOptions, TryLockError},
    io::{Read, Seek, Write},
    path::{Path, PathBuf},
    sync::Arc,
    time::{SystemTime, UNIX_EPOCH},
};

/// The lock file in the data directory; it holds the pid of the process holding it.
pub use adaspace_store::LOCK_FILE;
pub use adaspace_store::{decode, encode, DecodeError, EncodeError, Record};
/// The fault-injection seam of every write and removal ([`Store::with_faults`]).
pub use adaspace_store::{StoreFaults, StoreOp};

const EXT: &str = "session";

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{op} {path}: {cause}")]
    Io { op: &'static str, path: PathBuf, cause: std::io::Error },
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// The store crate's other file errors; its atomic write reports only `Io`.
    #[error(transparent)]
    File(adaspace_store::FileError),
    #[error("{dir} is in use by another adaspace process (pid {pid}, per {LOCK_FILE}); one data directory serves one server at a time (an embedded session with a file there holds it too)")]
    Locked { dir: PathBuf, pid: String },
}

impl From<adaspace_store::FileError> for StoreError {
    fn from(e: adaspace_store::FileError) -> Self {
        match e {
            adaspace_store::FileError::Io { op, path, cause } => Self::Io { op, path, cause },
            other => Self::File(other),
        }
    }
}

/// Why a stored file was moved aside instead of loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read: {0}")]
    Read(std::io::Error),
    #[error("it is {0}, not a regular file")]
    NotAFile(&'static str),
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error("holds session {holds} under another file name")]
    WrongFile { holds: String },
}

/// A data directory of session files.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
    faults: Option<Arc<StoreFaults>>,
    /// The directory's lock; released when the last clone is dropped (or the process
    /// dies: the OS drops the lock with the descriptor, so kill -9 leaves none behind).
    _lock: Arc<File>,
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    move |cause| StoreError::Io { op, path: path.to_owned(), cause }
}

impl Store {
    /// Opens (creating it if needed) a data directory and removes temp files a crash
    /// left behind: they were never renamed into place, so they hold nothing promised.
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, StoreError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(io("creating", &dir))?;
        let lock = Self::lock(&dir)?;
        for entry in fs::read_dir(&dir).map_err(io("listing", &dir))? {
            let path = entry.map_err(io("listing", &dir))?.path();
            if path.extension().is_some_and(|e| e == "tmp") {
                fs::remove_file(&path).map_err(io("removing", &path))?;
            }
        }
        Ok(Self { dir, faults: None, _lock: Arc::new(lock) })
    }

    /// This store, with `faults` injected into every later save and removal.
    pub fn with_faults(mut self, faults: Arc<StoreFaults>) -> Self {
        self.faults = Some(faults);
        self
    }

    fn fault(&self, op: StoreOp) -> std::io::Result<()> {
        self.faults.as_ref().map_or(Ok(()), |f| f.check(op))
    }

    /// Takes the directory's exclusive lock and writes our pid into the lock file.
    fn lock(dir: &Path) -> Result<File, StoreError> {
        let path = dir.join(LOCK_FILE);
        // Not truncated on open: until we hold the lock, the pid in it is the holder's.
        let mut f = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io("opening", &path))?;
        match f.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut pid = String::new();
                let _ = f.read_to_string(&mut pid);
                let pid = pid.trim();
                let pid = if pid.is_empty() { "unknown".to_owned() } else { pid.to_owned() };
                return Err(StoreError::Locked { dir: dir.to_owned(), pid });
            }
            Err(TryLockError::Error(e)) => {
                return Err(StoreError::Io { op: "locking", path, cause: e })
            }
        }
        f.set_len(0).map_err(io("writing", &path))?;
        f.rewind().map_err(io("writing", &path))?;
        writeln!(f, "{}", std::process::id()).map_err(io("writing", &path))?;
        Ok(f)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path_of(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.{EXT}"))
    }

    /// Writes a session's record atomically (temp file, fsync, rename, fsync dir: the
    /// store crate's one atomic write, with this store's faults). Callers serialise
    /// writes of one session; different sessions never share a path.
    ///
    /// On an error before the rename the session's file is untouched (the old snapshot
    /// stays what a restart loads) and the temp file is removed, so a full disk is not
    /// made fuller by each retry. An error after it (the directory's fsync) leaves the
    /// new file in place, possibly not yet durable: a restart loads the old or the new.
    pub fn save<R: Record>(&self, rec: &R) -> Result<(), StoreError> {
        let bytes = encode(rec)?;
        let path = self.path_of(rec.id());
        adaspace_store::write_atomic_with(&path, &bytes, self.faults.as_deref())
            .map_err(StoreError::from)
    }

    fn sync_dir(&self) -> Result<(), StoreError> {
        adaspace_store::sync_dir_with(&self.dir, self.faults.as_deref()).map_err(StoreError::from)
    }

    /// Deletes a session's file; a file already gone is fine.
    pub fn remove(&self, id: &str) -> Result<(), StoreError> {
        let path = self.path_of(id);
        match self.fault(StoreOp::Remove).and_then(|()| fs::remove_file(&path)) {
            Ok(()) => self.sync_dir(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(StoreError::Io { op: "removing", path, cause: e }),
        }
    }

    /// Every session file that decodes, with its path. Files that do not are moved aside
    /// (see [`Store::quarantine`]); only a directory that cannot be listed is an error.
    pub fn load_all<R: Record>(&self) -> Result<Vec<(PathBuf, R)>, StoreError> {
        let mut paths = Vec::new();
        for entry in fs::read_dir(&self.dir).map_err(io("listing", &self.dir))? {
            let path = entry.map_err(io("listing", &self.dir))?.path();
            if path.extension().is_some_and(|e| e == EXT) {
                paths.push(path);
            }
        }
        paths.sort();
        let mut out = Vec::with_capacity(paths.len());
        for path in paths {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or_default().to_owned();
            // Never opened unless regular: reading a FIFO would block the start for good.
            let decoded = fs::metadata(&path)
                .map_err(LoadError::Read)
                .and_then(|m| match m.is_file() {
                    true => Ok(()),
                    false => Err(LoadError::NotAFile(adaspace_store::file::kind_of(&m))),
                })
                .and_then(|()| fs::read(&path).map_err(LoadError::Read))
                .and_then(|b| Ok(decode::<R>(&b)?))
                .and_then(|rec| {
                    if rec.id() == stem {
                        Ok(rec)
                    } else {
                        Err(LoadError::WrongFile { holds: rec.id().to_owned() })
                    }
                });
            match decoded {
                Ok(rec) => out.push((path, rec)),
                Err(reason) => self.quarantine(&path, &reason),
            }
        }
        Ok(out)
    }

    /// Moves a file that cannot be restored out of the way, keeping it for inspection.
    pub fn quarantine(&self, path: &Path, reason: &dyn std::error::Error) {
        let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let mut aside = path.as_os_str().to_owned();
        aside.push(format!(".corrupt-{secs}"));
        let aside = PathBuf::from(aside);
        match fs::rename(path, &aside) {
            Ok(()) => tracing::error!(
                file = %path.display(), moved_to = %aside.display(), %reason,
                "session file cannot be restored; moved aside, the other sessions load"
            ),
            Err(e) => tracing::error!(
                file = %path.display(), %reason, error = %e,
                "session file cannot be restored and could not be moved aside; skipped"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    use super::*;

    /// A record of two formats: v1 held a name, v2 adds a count.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Note {
        id: String,
        name: String,
        count: u32,
    }

    #[derive(Deserialize)]
    struct NoteV1 {
        id: String,
        name: String,
    }

    impl Record for Note {
        const FORMAT_VERSION: u32 = 2;
        fn id(&self) -> &str {
            &self.id
        }
        fn decode_body(version: u32, body: &[u8]) -> Result<Self, DecodeError> {
            Ok(match version {
                1 => {
                    let v1: NoteV1 = postcard::from_bytes(body)?;
                    Note { id: v1.id, name: v1.name, count: 0 }
                }
                _ => postcard::from_bytes(body)?,
            })
        }
    }

    fn note(id: &str) -> Note {
        Note { id: id.into(), name: "arm".into(), count: 3 }
    }

    #[test]
    fn saves_atomically_restores_and_quarantines_the_bad() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        store.save(&note("good")).unwrap();
        let mut newer = note("good");
        newer.count = 10;
        store.save(&newer).unwrap();
        store.save(&note("other")).unwrap();
        fs::write(dir.path().join("bad.session"), b"garbage").unwrap();
        fs::write(dir.path().join("crashed.session.tmp"), b"half").unwrap();
        fs::copy(dir.path().join("other.session"), dir.path().join("renamed.session")).unwrap();

        // One holder at a time, and the refusal names the holder.
        let again = Store::open(dir.path()).unwrap_err().to_string();
        assert!(again.contains(&format!("pid {}", std::process::id())), "{again}");
        drop(store);
        let store = Store::open(dir.path()).unwrap();
        let loaded = store.load_all::<Note>().unwrap();
        let ids: Vec<_> = loaded.iter().map(|(_, r)| r.id.as_str()).collect();
        assert_eq!(ids, ["good", "other"]);
        assert_eq!(loaded[0].1.count, 10);
        let mut names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names.len(), 5, "{names:?}");
        assert_eq!(names[0], LOCK_FILE);
        assert!(names[1].starts_with("bad.session.corrupt-"), "{names:?}");
        assert_eq!(&names[2..4], ["good.session", "other.session"]);
        assert!(names[4].starts_with("renamed.session.corrupt-"), "{names:?}");

        store.remove("good").unwrap();
        store.remove("good").unwrap();
        assert_eq!(store.load_all::<Note>().unwrap().len(), 1);
    }

    /// Each failing operation of a save leaves the old snapshot loadable and no temp
    /// file; after the disk recovers the next save lands. The directory's fsync fails
    /// after the rename, so there the new file is already in place.
    #[test]
    fn a_failing_disk_never_costs_the_old_snapshot() {
        let dir = tempfile::tempdir().unwrap();
        let faults = Arc::new(StoreFaults::default());
        let store = Store::open(dir.path()).unwrap().with_faults(faults.clone());
        store.save(&note("s")).unwrap();
        let ops = [
            (StoreOp::Create, StoreFaults::PERMISSION_DENIED, "Permission denied"),
            (StoreOp::Write, StoreFaults::DISK_FULL, "No space left on device"),
            (StoreOp::Sync, StoreFaults::IO_ERROR, "Input/output error"),
            (StoreOp::Rename, StoreFaults::IO_ERROR, "Input/output error"),
            (StoreOp::SyncDir, StoreFaults::IO_ERROR, "Input/output error"),
        ];
        for (i, (op, errno, text)) in ops.into_iter().enumerate() {
            let mut next = note("s");
            next.count = 100 + i as u32;
            faults.arm(op, errno);
            let err = store.save(&next).unwrap_err().to_string();
            assert!(err.contains(text), "{op:?}: {err}");
            let on_disk = store.load_all::<Note>().unwrap();
            assert_eq!(on_disk.len(), 1, "{op:?}");
            let want = if op == StoreOp::SyncDir { next.count } else { 3 + i as u32 };
            assert_eq!(on_disk[0].1.count, want, "{op:?}: the file on disk");
            let names = fs::read_dir(dir.path()).unwrap().count();
            assert_eq!(names, 2, "{op:?}: a temp file was left behind");
            faults.clear();
            // The disk recovers: the same save lands.
            next.count = 4 + i as u32;
            store.save(&next).unwrap();
            assert_eq!(store.load_all::<Note>().unwrap()[0].1.count, next.count);
        }
        faults.arm(StoreOp::Remove, StoreFaults::PERMISSION_DENIED);
        assert!(store.remove("s").is_err());
        assert_eq!(store.load_all::<Note>().unwrap().len(), 1);
        faults.clear();
        store.remove("s").unwrap();
        assert_eq!(faults.injected(), 6);
    }
}
