//! One record in one file at a path the caller chose (the embedded mode's `path=`),
//! written atomically and read back. The server's data directory does the same for each
//! of its files with its own fault-injection seam (the root crate's `store`); the bytes
//! are the same either way, so a file moves between the two by copying it.
//!
//! A write goes to a temp file beside the target (`<name>.tmp`, so it is on the same
//! file system and the rename is atomic), is fsynced, renamed over the target, and the
//! directory is fsynced. A reader therefore sees the old file or the new one, never a
//! torn one, even across kill -9 or power loss; a failed write leaves the old file and
//! no temp file.

use std::{
    fs::{self, File},
    io::{self, Write},
    path::{Path, PathBuf},
};

use crate::frame::{decode, encode, DecodeError, EncodeError, Record};

/// Why a file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{op} {path}: {source}")]
    Io { op: &'static str, path: PathBuf, source: io::Error },
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error("{path} cannot be read back: {source}")]
    Decode { path: PathBuf, source: DecodeError },
}

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> FileError + 'a {
    move |source| FileError::Io { op, path: path.to_owned(), source }
}

/// The directory `path` is in (`.` for a bare file name).
fn dir_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// The temp file a write of `path` goes through.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    PathBuf::from(tmp)
}

/// Replaces the file at `path` by `bytes` atomically (see the module docs). On an error
/// before the rename the old file is untouched and the temp file removed; an error of
/// the directory's fsync leaves the new file in place, possibly not yet durable.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let tmp = temp_path(path);
    let written = (|| {
        let mut f = File::create(&tmp).map_err(io_err("creating", &tmp))?;
        f.write_all(bytes).map_err(io_err("writing", &tmp))?;
        f.sync_all().map_err(io_err("syncing", &tmp))?;
        drop(f);
        fs::rename(&tmp, path).map_err(io_err("renaming", &tmp))
    })();
    if written.is_err() {
        // Best effort: the error being reported is the write's, not this one's.
        let _ = fs::remove_file(&tmp);
    }
    written?;
    let dir = dir_of(path);
    File::open(dir).and_then(|d| d.sync_all()).map_err(io_err("syncing", dir))
}

/// Writes `rec` to `path` in the current format, atomically.
pub fn save<R: Record>(path: &Path, rec: &R) -> Result<(), FileError> {
    write_atomic(path, &encode(rec)?)
}

/// The record in the file at `path`, or `None` when there is no file.
pub fn load<R: Record>(path: &Path) -> Result<Option<R>, FileError> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(FileError::Io { op: "reading", path: path.to_owned(), source }),
    };
    decode(&bytes).map(Some).map_err(|source| FileError::Decode { path: path.to_owned(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        frame::tests::{note, Note},
        record::tests::record,
        SessionRecord,
    };

    fn names(dir: &Path) -> Vec<String> {
        let mut names: Vec<_> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn saves_replace_the_file_whole_and_leave_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.adaspace");
        assert!(load::<Note>(&path).unwrap().is_none());
        save(&path, &note("a")).unwrap();
        let mut next = note("a");
        next.count = 10;
        save(&path, &next).unwrap();
        assert_eq!(load::<Note>(&path).unwrap(), Some(next));
        assert_eq!(names(dir.path()), ["s.adaspace"]);
        // The bytes are the framing's: what the server's store writes for the record.
        let rec = record("a");
        save(&path, &rec).unwrap();
        assert_eq!(fs::read(&path).unwrap(), crate::encode(&rec).unwrap());
        assert_eq!(load::<SessionRecord>(&path).unwrap(), Some(rec));
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_removes_the_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.adaspace");
        save(&path, &note("a")).unwrap();
        // A directory where the temp file must go: the create fails.
        fs::create_dir(temp_path(&path)).unwrap();
        fs::write(temp_path(&path).join("x"), b"keeps the directory non-empty").unwrap();
        let err = save(&path, &note("b")).unwrap_err();
        assert!(matches!(err, FileError::Io { op: "creating", .. }), "{err}");
        assert_eq!(load::<Note>(&path).unwrap(), Some(note("a")));
        fs::remove_dir_all(temp_path(&path)).unwrap();
        // The rename fails (the target is a non-empty directory): the temp goes away.
        let blocked = dir.path().join("blocked");
        fs::create_dir(&blocked).unwrap();
        fs::write(blocked.join("x"), b"x").unwrap();
        let err = save(&blocked, &note("c")).unwrap_err();
        assert!(matches!(err, FileError::Io { op: "renaming", .. }), "{err}");
        assert_eq!(names(dir.path()), ["blocked", "s.adaspace"]);
    }

    #[test]
    fn damage_and_missing_directories_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.adaspace");
        fs::write(&path, b"garbage").unwrap();
        let err = load::<Note>(&path).unwrap_err();
        assert!(
            matches!(err, FileError::Decode { source: DecodeError::Short { len: 7 }, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("s.adaspace"), "{err}");
        let nowhere = dir.path().join("no/such/dir/s.adaspace");
        assert!(matches!(save(&nowhere, &note("a")), Err(FileError::Io { op: "creating", .. })));
        // A bare file name is relative to the working directory, whose fsync works too.
        assert_eq!(dir_of(Path::new("s.adaspace")), Path::new("."));
    }
}
