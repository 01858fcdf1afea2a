//! Injected disk failures, for the tests that show a failing disk never costs the
//! snapshot already on it: [`StoreFaults`] makes chosen file operations of an atomic
//! write ([`crate::file::write_atomic_with`]) or a removal fail with a chosen OS error
//! (disk full, permission denied, an fsync error), or wait until released (a disk that
//! stalls). Nothing arms it unless a caller passes one; the server's CLI never does.

use std::sync::{
    atomic::{AtomicU64, Ordering},
    Condvar, Mutex,
};

/// The file operations a save or a removal is made of, in the order a save runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoreOp {
    /// Creating the temp file (EACCES, EROFS, EMFILE happen here).
    Create,
    /// Writing the temp file (ENOSPC: the disk fills half-way through the write).
    Write,
    /// fsync of the temp file (EIO: the kernel lost the dirty pages).
    Sync,
    /// Renaming the temp file over the session's file.
    Rename,
    /// fsync of the directory, after the rename.
    SyncDir,
    /// Removing a deleted session's file.
    Remove,
}

/// Injected failures: while an operation is armed, every attempt at it fails with its OS
/// error number, as the kernel would report it; while it is held, every attempt waits
/// (a disk that stalls) until it is released. Shared (an `Arc`) between the test that
/// arms and clears it and the store under test.
#[derive(Debug, Default)]
pub struct StoreFaults {
    armed: Mutex<Vec<(StoreOp, i32)>>,
    injected: AtomicU64,
    held: Mutex<Vec<StoreOp>>,
    released: Condvar,
    waiting: AtomicU64,
}

impl StoreFaults {
    /// ENOSPC, "No space left on device".
    pub const DISK_FULL: i32 = 28;
    /// EACCES, "Permission denied".
    pub const PERMISSION_DENIED: i32 = 13;
    /// EIO, "Input/output error": what a failed fsync reports.
    pub const IO_ERROR: i32 = 5;

    /// Makes every `op` fail with `errno` until [`StoreFaults::clear`].
    pub fn arm(&self, op: StoreOp, errno: i32) {
        let mut armed = self.armed.lock().unwrap_or_else(|p| p.into_inner());
        armed.retain(|(o, _)| *o != op);
        armed.push((op, errno));
    }

    /// The disk recovers: nothing fails any more.
    pub fn clear(&self) {
        self.armed.lock().unwrap_or_else(|p| p.into_inner()).clear();
    }

    /// How many operations failed because of an armed fault.
    pub fn injected(&self) -> u64 {
        self.injected.load(Ordering::Relaxed)
    }

    /// Makes every later `op` wait (a stalled disk) until [`StoreFaults::release`].
    pub fn hold(&self, op: StoreOp) {
        self.held.lock().unwrap_or_else(|p| p.into_inner()).push(op);
    }

    /// The disk moves again: every held operation goes on.
    pub fn release(&self) {
        self.held.lock().unwrap_or_else(|p| p.into_inner()).clear();
        self.released.notify_all();
    }

    /// How many operations are waiting on a hold now.
    pub fn waiting(&self) -> u64 {
        self.waiting.load(Ordering::Acquire)
    }

    /// Waits while `op` is held, then fails if it is armed: called before each
    /// operation it names.
    pub fn check(&self, op: StoreOp) -> std::io::Result<()> {
        {
            let mut held = self.held.lock().unwrap_or_else(|p| p.into_inner());
            if held.contains(&op) {
                self.waiting.fetch_add(1, Ordering::AcqRel);
                while held.contains(&op) {
                    held = self.released.wait(held).unwrap_or_else(|p| p.into_inner());
                }
                self.waiting.fetch_sub(1, Ordering::AcqRel);
            }
        }
        let armed = self.armed.lock().unwrap_or_else(|p| p.into_inner());
        match armed.iter().find(|(o, _)| *o == op) {
            Some(&(_, errno)) => {
                self.injected.fetch_add(1, Ordering::Relaxed);
                Err(std::io::Error::from_raw_os_error(errno))
            }
            None => Ok(()),
        }
    }
}
