//! Where the sessions that moved away from this replica went: `adaspace drain` imports a
//! session on another node, then deletes it here with `moved_to`, and from then on every
//! call naming it gets FAILED_PRECONDITION naming the new owner instead of NOT_FOUND.
//!
//! Kept in the data directory (`moved-sessions.json`, written atomically like a session
//! file: temp file, fsync, rename, fsync of the directory), so a pod that is drained and
//! comes back on the same volume still points its old sessions' clients onward. A plain
//! JSON map, session id → `{"to": node, "version": v}` (the version it moved at, so an
//! export older than the move is never imported back; a file of an older build maps
//! ids to bare node ids and reads as version 0): it is small, and an operator may read
//! or clear it. The store itself is left alone: it knows only `*.session` files, and its
//! start-up cleanup of `*.tmp` files covers this file's temp file too.

use std::{
    collections::BTreeMap,
    fs::{self, File},
    io::Write,
    path::{Path, PathBuf},
    sync::Mutex,
};

/// The file's name in the data directory.
pub const FILE: &str = "moved-sessions.json";

/// Where one session went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Redirect {
    pub to: String,
    /// The version it moved at (0 when an older build wrote the redirect).
    pub version: u64,
}

/// A redirect as the file holds it: this build writes `Full`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
enum Stored {
    Full { to: String, version: u64 },
    Bare(String),
}

impl From<Stored> for Redirect {
    fn from(s: Stored) -> Self {
        match s {
            Stored::Full { to, version } => Self { to, version },
            Stored::Bare(to) => Self { to, version: 0 },
        }
    }
}

#[derive(Debug)]
pub struct Redirects {
    path: PathBuf,
    /// session id (canonical) → where it moved.
    map: Mutex<BTreeMap<String, Stored>>,
}

impl Redirects {
    /// Reads the redirects of `dir`. A file that cannot be read or parsed is logged and
    /// ignored (it only costs clients a NOT_FOUND for a moved session), never fatal.
    pub fn load(dir: &Path) -> Self {
        let path = dir.join(FILE);
        let map = match fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_else(|e| {
                tracing::error!(file = %path.display(), error = %e,
                    "moved-sessions file does not parse; ignored");
                BTreeMap::new()
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => BTreeMap::new(),
            Err(e) => {
                tracing::error!(file = %path.display(), error = %e,
                    "moved-sessions file cannot be read; ignored");
                BTreeMap::new()
            }
        };
        Self { path, map: Mutex::new(map) }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, Stored>> {
        self.map.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Where session `id` went, if it moved away.
    pub fn get(&self, id: &str) -> Option<Redirect> {
        self.lock().get(id).cloned().map(Redirect::from)
    }

    /// Records (`Some`) or forgets (`None`) where `id` went, on disk before it counts.
    /// Blocking: call off the runtime.
    pub fn set(&self, id: &str, to: Option<&Redirect>) -> std::io::Result<()> {
        let mut map = self.lock();
        let mut next = map.clone();
        match to {
            Some(r) => {
                next.insert(id.to_owned(), Stored::Full { to: r.to.clone(), version: r.version })
            }
            None => next.remove(id),
        };
        if next == *map {
            return Ok(());
        }
        self.write(&next)?;
        *map = next;
        Ok(())
    }

    fn write(&self, map: &BTreeMap<String, Stored>) -> std::io::Result<()> {
        let tmp = self.path.with_extension("json.tmp");
        let bytes = serde_json::to_vec_pretty(map).map_err(std::io::Error::other)?;
        let written = (|| {
            let mut f = File::create(&tmp)?;
            f.write_all(&bytes)?;
            f.sync_all()?;
            fs::rename(&tmp, &self.path)
        })();
        if written.is_err() {
            let _ = fs::remove_file(&tmp);
        }
        written?;
        let dir = self.path.parent().unwrap_or(Path::new("."));
        File::open(dir)?.sync_all()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn survive_a_reload() {
        let dir = tempfile::tempdir().unwrap();
        let r = Redirects::load(dir.path());
        assert_eq!(r.get("a"), None);
        let to = |to: &str, version| Redirect { to: to.into(), version };
        r.set("a", Some(&to("2", 5))).unwrap();
        r.set("b", Some(&to("3", 1))).unwrap();
        r.set("b", None).unwrap();
        let again = Redirects::load(dir.path());
        assert_eq!((again.get("a"), again.get("b")), (Some(to("2", 5)), None));
        // An older build's file: bare node ids, read as moved at version 0.
        fs::write(dir.path().join(FILE), br#"{"a": "2", "c": {"to": "4", "version": 9}}"#).unwrap();
        let old = Redirects::load(dir.path());
        assert_eq!((old.get("a"), old.get("c")), (Some(to("2", 0)), Some(to("4", 9))));
        fs::write(dir.path().join(FILE), b"not json").unwrap();
        assert_eq!(Redirects::load(dir.path()).get("a"), None);
    }
}
