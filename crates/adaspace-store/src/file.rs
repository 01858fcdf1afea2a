//! One record in one file at a path the caller chose (the embedded mode's `path=`),
//! written atomically and read back. The server's data directory writes each of its
//! files with the same [`write_atomic_with`] (passing its fault-injection seam,
//! [`crate::StoreFaults`]), so the bytes are the same either way and a file moves between
//! the two by copying it.
//!
//! A write goes to a temp file beside the target (`<name>.<pid>.<n>.tmp`: on the same
//! file system, so the rename is atomic, and never another writer's), is fsynced,
//! renamed over the target, and the directory is fsynced. A reader therefore sees the
//! old file or the new one, never a torn one, even across kill -9 or power loss; a
//! failed write leaves the old file and no temp file. Two writers of one path each
//! rename their own temp file (the last rename wins); a shared temp name made both
//! writers' renames fail. [`remove_stale_temps`] clears what crashed writers left.
//!
//! Only regular files are read: [`load`] refuses anything else (a FIFO would block the
//! reader forever, a device would be read without end) before it opens it.
//!
//! A server's data directory is the server's: [`hold_dir`] refuses a path in a directory
//! whose [`LOCK_FILE`] a running server holds (naming its pid), and holds the lock
//! shared for as long as the caller keeps the guard, so no server starts there either.

use std::{
    fs::{self, File, TryLockError},
    io::{self, Read, Write},
    path::{Path, PathBuf},
    sync::atomic::{AtomicU64, Ordering},
};

use crate::{
    faults::{StoreFaults, StoreOp},
    frame::{decode, encode, DecodeError, EncodeError, Record},
};

/// Why a file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{op} {path}: {cause}")]
    Io { op: &'static str, path: PathBuf, cause: io::Error },
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error("{path} cannot be read back: {cause}")]
    Decode { path: PathBuf, cause: DecodeError },
    #[error("{path} is not a regular file (it is {kind}); a session file must be one")]
    NotAFile { path: PathBuf, kind: &'static str },
    #[error("{path} is in the data directory of a running adaspace server (pid {pid}, per {lock}): two writers of one file would overwrite each other's swaps; use that server through its API, or stop it first")]
    Served { path: PathBuf, lock: PathBuf, pid: String },
}

fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> FileError + 'a {
    move |cause| FileError::Io { op, path: path.to_owned(), cause }
}

/// The lock file a server holds, exclusively, in its data directory for as long as it
/// runs; it holds the server's pid.
pub const LOCK_FILE: &str = "adaspace.lock";

/// A shared hold on the [`LOCK_FILE`] beside a file (none when there is no lock file):
/// while it lives no server can take that directory. Released when dropped.
#[derive(Debug)]
pub struct DirHold {
    _lock: Option<File>,
}

/// Refuses `path` when it is in a directory a running server holds ([`FileError::Served`],
/// with the pid the lock file records), else holds that directory's lock shared.
pub fn hold_dir(path: &Path) -> Result<DirHold, FileError> {
    let lock = dir_of(path).join(LOCK_FILE);
    let file = match File::open(&lock) {
        Ok(f) => f,
        // Not a server's directory (or one never served): nothing to respect.
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(DirHold { _lock: None }),
        Err(e) => return Err(io_err("opening", &lock)(e)),
    };
    match file.try_lock_shared() {
        Ok(()) => Ok(DirHold { _lock: Some(file) }),
        Err(TryLockError::WouldBlock) => {
            let mut pid = String::new();
            let _ = (&file).take(64).read_to_string(&mut pid);
            let pid = match pid.trim() {
                "" => "unknown".to_owned(),
                p => p.to_owned(),
            };
            Err(FileError::Served { path: path.to_owned(), lock, pid })
        }
        Err(TryLockError::Error(e)) => Err(io_err("locking", &lock)(e)),
    }
}

/// The directory `path` is in (`.` for a bare file name).
fn dir_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A fresh temp file name for one write of `path`: `<path>.<pid>.<n>.tmp`, unique to
/// this process (the pid) and to this write (`n`).
pub fn temp_path(path: &Path) -> PathBuf {
    static WRITES: AtomicU64 = AtomicU64::new(0);
    let n = WRITES.fetch_add(1, Ordering::Relaxed);
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}.{n}.tmp", std::process::id()));
    PathBuf::from(tmp)
}

/// Removes the temp files crashed writers of `path` left beside it: those of a process
/// that no longer runs (judged by `/proc/<pid>`; without `/proc` none is judged stale),
/// and the `<path>.tmp` of builds before temp names were unique. A live writer's temp
/// file is kept. Best effort: what cannot be removed stays.
pub fn remove_stale_temps(path: &Path) {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else { return };
    let Ok(entries) = fs::read_dir(dir_of(path)) else { return };
    let proc = Path::new("/proc/self").exists();
    for entry in entries.flatten() {
        let file = entry.file_name();
        let Some(rest) = file.to_str().and_then(|f| f.strip_prefix(name)) else { continue };
        let stale = match rest.strip_prefix('.').and_then(|r| r.strip_suffix(".tmp")) {
            // Before unique names: `<name>.tmp`.
            None => rest == ".tmp",
            Some(middle) => match middle.split_once('.') {
                Some((pid, n)) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
                    pid.parse::<u32>().is_ok_and(|pid| {
                        proc && pid != std::process::id()
                            && !Path::new("/proc").join(pid.to_string()).exists()
                    })
                }
                _ => false,
            },
        };
        if stale {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// Replaces the file at `path` by `bytes` atomically (see the module docs). On an error
/// before the rename the old file is untouched and the temp file removed; an error of
/// the directory's fsync leaves the new file in place, possibly not yet durable.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    write_atomic_with(path, bytes, None)
}

/// [`write_atomic`], with `faults` (if any) checked before each of its operations: the
/// one atomic write of the server's data directory and of the embedded mode's file.
pub fn write_atomic_with(
    path: &Path,
    bytes: &[u8],
    faults: Option<&StoreFaults>,
) -> Result<(), FileError> {
    let fault = |op| faults.map_or(Ok(()), |f| f.check(op));
    let tmp = temp_path(path);
    let written = (|| {
        fault(StoreOp::Create).map_err(io_err("creating", &tmp))?;
        let mut f = File::create(&tmp).map_err(io_err("creating", &tmp))?;
        if let Err(e) = fault(StoreOp::Write) {
            // A disk that fills up does so part-way: leave a torn temp file behind, as
            // the kernel would, for the cleanup below to deal with.
            let _ = f.write_all(&bytes[..bytes.len() / 2]);
            return Err(io_err("writing", &tmp)(e));
        }
        f.write_all(bytes).map_err(io_err("writing", &tmp))?;
        fault(StoreOp::Sync).map_err(io_err("syncing", &tmp))?;
        f.sync_all().map_err(io_err("syncing", &tmp))?;
        drop(f);
        fault(StoreOp::Rename).map_err(io_err("renaming", &tmp))?;
        fs::rename(&tmp, path).map_err(io_err("renaming", &tmp))
    })();
    if written.is_err() {
        // Best effort: the error being reported is the write's, not this one's.
        let _ = fs::remove_file(&tmp);
    }
    written?;
    sync_dir_with(dir_of(path), faults)
}

/// fsyncs the directory `dir` (after a rename or a removal in it), with `faults`.
pub fn sync_dir_with(dir: &Path, faults: Option<&StoreFaults>) -> Result<(), FileError> {
    faults.map_or(Ok(()), |f| f.check(StoreOp::SyncDir)).map_err(io_err("syncing", dir))?;
    File::open(dir).and_then(|d| d.sync_all()).map_err(io_err("syncing", dir))
}

/// Writes `rec` to `path` in the current format, atomically.
pub fn save<R: Record>(path: &Path, rec: &R) -> Result<(), FileError> {
    write_atomic(path, &encode(rec)?)
}

/// What a file that is not a regular one is, for [`FileError::NotAFile`].
pub fn kind_of(meta: &fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else {
        "not a regular file"
    }
}

/// The record in the file at `path`, or `None` when there is no file. Anything but a
/// regular file (a symbolic link to one is followed) is refused before it is opened.
pub fn load<R: Record>(path: &Path) -> Result<Option<R>, FileError> {
    match fs::metadata(path) {
        Ok(m) if m.is_file() => {}
        Ok(m) => return Err(FileError::NotAFile { path: path.to_owned(), kind: kind_of(&m) }),
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err("reading", path)(e)),
    }
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(cause) => return Err(FileError::Io { op: "reading", path: path.to_owned(), cause }),
    };
    decode(&bytes).map(Some).map_err(|cause| FileError::Decode { path: path.to_owned(), cause })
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
        // A name the file system takes but its temp file's name is too long for
        // (NAME_MAX is 255 bytes): the create fails, and the old file stays.
        let long = dir.path().join("n".repeat(250));
        fs::write(&long, crate::encode(&note("a")).unwrap()).unwrap();
        let err = save(&long, &note("b")).unwrap_err();
        assert!(matches!(err, FileError::Io { op: "creating", .. }), "{err}");
        assert_eq!(load::<Note>(&long).unwrap(), Some(note("a")));
        fs::remove_file(&long).unwrap();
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
            matches!(err, FileError::Decode { cause: DecodeError::Short { len: 7 }, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("s.adaspace"), "{err}");
        let nowhere = dir.path().join("no/such/dir/s.adaspace");
        assert!(matches!(save(&nowhere, &note("a")), Err(FileError::Io { op: "creating", .. })));
        // A bare file name is relative to the working directory, whose fsync works too.
        assert_eq!(dir_of(Path::new("s.adaspace")), Path::new("."));
    }

    #[test]
    fn every_write_has_its_own_temp_file_so_two_writers_both_land() {
        let a = temp_path(Path::new("/d/s.session"));
        let b = temp_path(Path::new("/d/s.session"));
        assert_ne!(a, b);
        let pid = std::process::id();
        for t in [&a, &b] {
            let name = t.file_name().unwrap().to_str().unwrap();
            assert!(name.starts_with(&format!("s.session.{pid}.")) && name.ends_with(".tmp"));
        }
        // Two writers of one file at once (the embedded mode and a server, or two
        // processes): with one shared temp name, one's rename found the other's gone.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.adaspace");
        std::thread::scope(|scope| {
            for w in 0..2u32 {
                let path = &path;
                scope.spawn(move || {
                    for i in 0..200 {
                        let mut n = note("a");
                        n.count = w * 1000 + i;
                        save(path, &n).unwrap_or_else(|e| panic!("writer {w}, save {i}: {e}"));
                    }
                });
            }
        });
        let last = load::<Note>(&path).unwrap().unwrap().count;
        assert!(last == 199 || last == 1199, "{last}");
        assert_eq!(names(dir.path()), ["s.adaspace"]);
    }

    #[test]
    fn stale_temps_of_dead_writers_go_and_live_ones_stay() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.adaspace");
        // Above the kernel's largest pid_max (2^22): a process that cannot exist.
        let dead = 4_194_305u32;
        let mine = std::process::id();
        for name in [
            "s.adaspace".to_owned(),
            "s.adaspace.tmp".to_owned(),
            format!("s.adaspace.{dead}.3.tmp"),
            format!("s.adaspace.{mine}.7.tmp"),
            "s.adaspace.corrupt-1".to_owned(),
            format!("other.{dead}.1.tmp"),
        ] {
            fs::write(dir.path().join(name), b"x").unwrap();
        }
        remove_stale_temps(&path);
        let mut want = vec![
            format!("other.{dead}.1.tmp"),
            "s.adaspace".to_owned(),
            "s.adaspace.corrupt-1".to_owned(),
            format!("s.adaspace.{mine}.7.tmp"),
        ];
        want.sort();
        assert_eq!(names(dir.path()), want);
    }

    #[test]
    fn only_regular_files_are_read_and_nothing_blocks() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo.adaspace");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
        assert!(made.success());
        // Opening a FIFO to read waits for a writer: this returned only after the check.
        let err = load::<Note>(&fifo).unwrap_err().to_string();
        assert!(err.ends_with("is not a regular file (it is a FIFO); a session file must be one"));
        let sock = dir.path().join("sock.adaspace");
        let _listener = std::os::unix::net::UnixListener::bind(&sock).unwrap();
        let err = load::<Note>(&sock).unwrap_err().to_string();
        assert!(err.contains("(it is a socket)"), "{err}");
        let err = load::<Note>(dir.path()).unwrap_err().to_string();
        assert!(err.contains("(it is a directory)"), "{err}");
        // A symbolic link to a regular file is that file.
        let real = dir.path().join("real.adaspace");
        save(&real, &note("a")).unwrap();
        let link = dir.path().join("link.adaspace");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        assert_eq!(load::<Note>(&link).unwrap(), Some(note("a")));
    }

    #[test]
    fn a_directory_a_server_holds_is_refused_with_its_pid() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.session");
        // No lock file: any directory.
        hold_dir(&path).unwrap();
        // A server holds it: the lock taken exclusively, its pid in the file.
        let lock = dir.path().join(LOCK_FILE);
        fs::write(&lock, "4242\n").unwrap();
        let server = File::options().read(true).write(true).open(&lock).unwrap();
        server.try_lock().unwrap();
        let err = hold_dir(&path).unwrap_err();
        assert!(matches!(&err, FileError::Served { pid, .. } if pid == "4242"), "{err:?}");
        let text = err.to_string();
        assert!(text.contains("running adaspace server (pid 4242, per "), "{text}");
        assert!(text.contains(LOCK_FILE), "{text}");
        // Released: the directory may be used, and while it is no server can take it.
        server.unlock().unwrap();
        let hold = hold_dir(&path).unwrap();
        assert!(matches!(server.try_lock(), Err(TryLockError::WouldBlock)));
        drop(hold);
        server.try_lock().unwrap();
    }
}
