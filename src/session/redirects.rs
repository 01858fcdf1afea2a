//! Where the sessions that moved away from this replica went: `adaspace drain` imports a
//! session on another node, then deletes it here with `moved_to`, and from then on every
//! call naming it gets FAILED_PRECONDITION naming the new owner instead of NOT_FOUND.
//!
//! Kept in the data directory (`moved-sessions.json`, written atomically like a session
//! file: temp file, fsync, rename, fsync of the directory), so a pod that is drained and
//! comes back on the same volume still points its old sessions' clients onward. A plain
//! JSON map: it is small (one line per moved session), and an operator may read or
//! clear it. The store itself is left alone: it knows only `*.session` files, and its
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

#[derive(Debug)]
pub struct Redirects {
    path: PathBuf,
    /// session id (canonical) → the node it moved to.
    map: Mutex<BTreeMap<String, String>>,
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

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, String>> {
        self.map.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Where session `id` went, if it moved away.
    pub fn get(&self, id: &str) -> Option<String> {
        self.lock().get(id).cloned()
    }

    /// Records (`Some`) or forgets (`None`) where `id` went, on disk before it counts.
    /// Blocking: call off the runtime.
    pub fn set(&self, id: &str, to: Option<&str>) -> std::io::Result<()> {
        let mut map = self.lock();
        let mut next = map.clone();
        match to {
            Some(node) => next.insert(id.to_owned(), node.to_owned()),
            None => next.remove(id),
        };
        if next == *map {
            return Ok(());
        }
        self.write(&next)?;
        *map = next;
        Ok(())
    }

    fn write(&self, map: &BTreeMap<String, String>) -> std::io::Result<()> {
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
        r.set("a", Some("2")).unwrap();
        r.set("b", Some("3")).unwrap();
        r.set("b", None).unwrap();
        let again = Redirects::load(dir.path());
        assert_eq!((again.get("a").as_deref(), again.get("b")), (Some("2"), None));
        fs::write(dir.path().join(FILE), b"not json").unwrap();
        assert_eq!(Redirects::load(dir.path()).get("a"), None);
    }
}
