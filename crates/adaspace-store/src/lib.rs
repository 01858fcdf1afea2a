//! The adaspace session file, shared by the server (`adaspace serve`, whose data
//! directory holds one such file per session) and the embedded Python mode (whose
//! `path=` is one such file), so a session moves between the two by copying a file.
//!
//! - [`frame`]: the framing of any [`Record`]: magic, format version, checksum, postcard
//!   body; [`encode`] and [`decode`].
//! - [`record`]: [`SessionRecord`], what survives a restart of one session, with its
//!   format-1 decoder.
//! - [`spec`]: what the record holds: [`SessionSpec`], [`Policy`] ([`PolicyMode`]) and
//!   [`Counters`].
//! - [`file`]: one record in one file, written atomically (temp file, fsync, rename,
//!   fsync of the directory) and read back; regular files only, never one in a running
//!   server's data directory; with [`faults`], the injected disk failures the server's
//!   tests arm.
//!
//! It depends on the core, serde, postcard and thiserror only: no runtime, no transport
//! (`tests/architecture.rs` checks), so the embedded mode can link it. The server's data
//! directory (its lock, listing, quarantine) stays in the server's `store` module, which
//! frames and writes its files with this crate.

pub mod faults;
pub mod file;
pub mod frame;
pub mod record;
pub mod spec;

pub use faults::{StoreFaults, StoreOp};
pub use file::{
    hold_dir, load, remove_stale_temps, save, sync_dir_with, write_atomic, write_atomic_with,
    DirHold, FileError, LOCK_FILE,
};
pub use frame::{decode, encode, frame, DecodeError, EncodeError, Record, HEADER_LEN, MAGIC};
pub use record::{RecordError, RefinedPoints, SessionRecord};
pub use spec::{Counters, LiveCounters, Policy, PolicyMode, SessionSpec};
