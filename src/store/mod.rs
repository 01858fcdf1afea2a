//! Persistence of sessions in a data directory: one file per session holding its spec,
//! policy, tree, action-set version and counters.
//!
//! File format (version [`FORMAT_VERSION`]): the 8-byte magic `ADASPACE`, the format
//! version (u32 LE), an FNV-1a 64 checksum of the body (u64 LE), then the body: a
//! postcard-encoded [`SessionRecord`]. A newer format gets a new version number and a
//! decoder here; an unknown version is never guessed at.
//!
//! Writes are atomic: a temp file in the same directory, fsync, rename over the old
//! file, fsync the directory. A reader therefore sees the old or the new file, never a
//! torn one, even across kill -9 or power loss. Files that fail to decode are moved
//! aside (`*.corrupt-<unix secs>`) with a log line naming the reason; the rest load.

use std::{
    fs::{self, File},
    io::Write,
    path::{Path, PathBuf},
    time::{SystemTime, UNIX_EPOCH},
};

use serde::{Deserialize, Serialize};

use crate::session::{Counters, Policy, SessionSpec};
use adaspace_core::TreeSnapshot;

const MAGIC: &[u8; 8] = b"ADASPACE";
pub const FORMAT_VERSION: u32 = 1;
const HEADER: usize = 8 + 4 + 8;
const EXT: &str = "session";

/// Everything that survives a restart of one session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionRecord {
    pub id: String,
    pub created_at_ms: u64,
    pub spec: SessionSpec,
    pub policy: Policy,
    pub version: u64,
    pub tree: TreeSnapshot,
    pub counters: Counters,
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{op} {path}: {source}")]
    Io { op: &'static str, path: PathBuf, source: std::io::Error },
    #[error("encoding session {id}: {source}")]
    Encode { id: String, source: postcard::Error },
}

/// Why a file could not be read back.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error("file is {len} bytes, shorter than the {HEADER}-byte header")]
    Short { len: usize },
    #[error("not an adaspace session file (bad magic)")]
    Magic,
    #[error("unsupported format version {got} (this build reads {FORMAT_VERSION})")]
    Version { got: u32 },
    #[error("checksum mismatch (stored {stored:016x}, computed {computed:016x})")]
    Checksum { stored: u64, computed: u64 },
    #[error("body does not decode: {0}")]
    Body(String),
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The bytes of a session file.
pub fn encode(rec: &SessionRecord) -> Result<Vec<u8>, StoreError> {
    let body = postcard::to_stdvec(rec)
        .map_err(|source| StoreError::Encode { id: rec.id.clone(), source })?;
    let mut out = Vec::with_capacity(HEADER + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&fnv1a(&body).to_le_bytes());
    out.extend_from_slice(&body);
    Ok(out)
}

/// Reads a session file's bytes back.
pub fn decode(bytes: &[u8]) -> Result<SessionRecord, DecodeError> {
    if bytes.len() < HEADER {
        return Err(DecodeError::Short { len: bytes.len() });
    }
    if &bytes[..8] != MAGIC {
        return Err(DecodeError::Magic);
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != FORMAT_VERSION {
        return Err(DecodeError::Version { got: version });
    }
    let stored = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let body = &bytes[HEADER..];
    let computed = fnv1a(body);
    if stored != computed {
        return Err(DecodeError::Checksum { stored, computed });
    }
    postcard::from_bytes(body).map_err(|e| DecodeError::Body(e.to_string()))
}

/// A data directory of session files.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    move |source| StoreError::Io { op, path: path.to_owned(), source }
}

impl Store {
    /// Opens (creating it if needed) a data directory and removes temp files a crash
    /// left behind: they were never renamed into place, so they hold nothing promised.
    pub fn open(dir: impl Into<PathBuf>) -> Result<Self, StoreError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(io("creating", &dir))?;
        for entry in fs::read_dir(&dir).map_err(io("listing", &dir))? {
            let path = entry.map_err(io("listing", &dir))?.path();
            if path.extension().is_some_and(|e| e == "tmp") {
                fs::remove_file(&path).map_err(io("removing", &path))?;
            }
        }
        Ok(Self { dir })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path_of(&self, id: &str) -> PathBuf {
        self.dir.join(format!("{id}.{EXT}"))
    }

    /// Writes a session's record atomically (temp file, fsync, rename, fsync dir).
    /// Callers serialise writes of one session; different sessions never share a path.
    pub fn save(&self, rec: &SessionRecord) -> Result<(), StoreError> {
        let bytes = encode(rec)?;
        let path = self.path_of(&rec.id);
        let tmp = self.dir.join(format!("{}.{EXT}.tmp", rec.id));
        let mut f = File::create(&tmp).map_err(io("creating", &tmp))?;
        f.write_all(&bytes).map_err(io("writing", &tmp))?;
        f.sync_all().map_err(io("syncing", &tmp))?;
        drop(f);
        fs::rename(&tmp, &path).map_err(io("renaming", &tmp))?;
        self.sync_dir()
    }

    fn sync_dir(&self) -> Result<(), StoreError> {
        File::open(&self.dir).and_then(|d| d.sync_all()).map_err(io("syncing", &self.dir))
    }

    /// Deletes a session's file; a file already gone is fine.
    pub fn remove(&self, id: &str) -> Result<(), StoreError> {
        let path = self.path_of(id);
        match fs::remove_file(&path) {
            Ok(()) => self.sync_dir(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(StoreError::Io { op: "removing", path, source: e }),
        }
    }

    /// Every session file that decodes, with its path. Files that do not are moved aside
    /// (see [`Store::quarantine`]); only a directory that cannot be listed is an error.
    pub fn load_all(&self) -> Result<Vec<(PathBuf, SessionRecord)>, StoreError> {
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
            let decoded = fs::read(&path)
                .map_err(|e| format!("cannot read: {e}"))
                .and_then(|b| decode(&b).map_err(|e| e.to_string()))
                .and_then(|rec| {
                    if rec.id == stem {
                        Ok(rec)
                    } else {
                        Err(format!("holds session {} under another file name", rec.id))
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
    pub fn quarantine(&self, path: &Path, reason: &str) {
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
    use super::*;
    use crate::session::{Policy, PolicyMode};
    use adaspace_core::{Bounds, ErrorFn, Limits, Tree, TreeConfig};

    fn record(id: &str) -> SessionRecord {
        let l = Limits::default();
        let cfg = TreeConfig { dims: 2, size: 21, error_fn: ErrorFn::Power(1.5), max_depth: 10 };
        SessionRecord {
            id: id.into(),
            created_at_ms: 1_700_000_000_000,
            spec: SessionSpec {
                bounds: Bounds::new(vec![-1.0, 0.0], vec![1.0, 5.0], &l).unwrap(),
                size: 21,
                error_fn: ErrorFn::Power(1.5),
                max_depth: 10,
                name: "arm".into(),
            },
            policy: Policy {
                mode: PolicyMode::Manual,
                adapt_every: 7,
                warmup: 3,
                max_iterations: 4,
            },
            version: 9,
            tree: Tree::new(cfg, &l).unwrap().snapshot(),
            counters: Counters { queries: 5, best_mean_error: 0.25, ..Counters::default() },
        }
    }

    #[test]
    fn round_trips_and_detects_damage() {
        let rec = record("a");
        let bytes = encode(&rec).unwrap();
        assert_eq!(decode(&bytes).unwrap(), rec);
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 1;
        assert!(matches!(decode(&flipped), Err(DecodeError::Checksum { .. })));
        assert_eq!(decode(&bytes[..5]), Err(DecodeError::Short { len: 5 }));
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert_eq!(decode(&v2), Err(DecodeError::Version { got: 2 }));
        assert_eq!(decode(b"NOTADASPACE-AT-ALL-xxxx"), Err(DecodeError::Magic));
    }

    #[test]
    fn saves_atomically_restores_and_quarantines_the_bad() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        store.save(&record("good")).unwrap();
        let mut newer = record("good");
        newer.version = 10;
        store.save(&newer).unwrap();
        store.save(&record("other")).unwrap();
        fs::write(dir.path().join("bad.session"), b"garbage").unwrap();
        fs::write(dir.path().join("crashed.session.tmp"), b"half").unwrap();
        fs::copy(dir.path().join("other.session"), dir.path().join("renamed.session")).unwrap();

        let store = Store::open(dir.path()).unwrap();
        let loaded = store.load_all().unwrap();
        let ids: Vec<_> = loaded.iter().map(|(_, r)| r.id.as_str()).collect();
        assert_eq!(ids, ["good", "other"]);
        assert_eq!(loaded[0].1.version, 10);
        let mut names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names.len(), 4, "{names:?}");
        assert!(names[0].starts_with("bad.session.corrupt-"), "{names:?}");
        assert_eq!(&names[1..3], ["good.session", "other.session"]);
        assert!(names[3].starts_with("renamed.session.corrupt-"), "{names:?}");

        store.remove("good").unwrap();
        store.remove("good").unwrap();
        assert_eq!(store.load_all().unwrap().len(), 1);
    }
}
