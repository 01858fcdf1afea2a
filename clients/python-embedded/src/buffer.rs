//! A copy of the server's `src/session/buffer.rs` (the root crate, which this crate must
//! not depend on: it pulls tonic and tokio). Same shards, same hint rotation, so the same
//! samples reach the adapt driver in the same order as on the server. It belongs in the
//! core; moving it there needs `rand` in the core's manifest, so it waits for the lead.
//!
//! The per-session sample buffer: proto-actions recorded on the hot path, waiting for
//! the next adaptation. Bounded, and a uniform reservoir sample (Algorithm R) once full,
//! so a long gap between adaptations still leaves a representative sample.
//!
//! Recording never waits: the buffer is split into shards, each behind its own mutex;
//! a writer `try_lock`s the shard its hint picks and then the others, and only if every
//! shard is busy at that instant are the rows dropped (counted in `dropped`). Writers
//! rotate the hint per request, so one stream spreads over all shards and every shard
//! sees about the same share; the union of the shards is then close to a uniform sample.

use std::sync::{
    atomic::{AtomicU64, Ordering},
    Mutex, TryLockError,
};

use rand::{rngs::SmallRng, Rng, SeedableRng};

const SHARDS: usize = 8;

#[derive(Debug)]
struct Reservoir {
    rows: Vec<f64>,
    /// Rows offered since the last take.
    seen: u64,
    capacity: usize,
    rng: SmallRng,
}

impl Reservoir {
    fn push(&mut self, row: &[f64]) {
        let n = row.len();
        self.seen += 1;
        if self.rows.len() < self.capacity * n {
            self.rows.extend_from_slice(row);
        } else if self.capacity > 0 {
            let j = self.rng.random_range(0..self.seen);
            if j < self.capacity as u64 {
                let j = j as usize;
                self.rows[j * n..(j + 1) * n].copy_from_slice(row);
            }
        }
    }
}

/// A bounded, sharded reservoir of unit-cube rows of `dims` values.
#[derive(Debug)]
pub struct SampleBuffer {
    dims: usize,
    capacity: usize,
    shards: Vec<Mutex<Reservoir>>,
    fill: AtomicU64,
    dropped: AtomicU64,
}

impl SampleBuffer {
    /// A buffer holding at most `capacity` rows (rounded up to a multiple of the shard
    /// count).
    pub fn new(dims: usize, capacity: usize) -> Self {
        let per_shard = capacity.div_ceil(SHARDS);
        let shards = (0..SHARDS)
            .map(|_| {
                Mutex::new(Reservoir {
                    rows: Vec::new(),
                    seen: 0,
                    capacity: per_shard,
                    rng: SmallRng::from_rng(&mut rand::rng()),
                })
            })
            .collect();
        Self {
            dims,
            capacity: per_shard * SHARDS,
            shards,
            fill: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Rows held now.
    pub fn fill(&self) -> u64 {
        self.fill.load(Ordering::Relaxed)
    }

    /// Rows dropped because every shard was busy.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Records packed rows without waiting. Returns by how many rows the buffer grew
    /// (fewer than offered once full), or `None` if they were dropped.
    pub fn record(&self, rows: &[f64], hint: usize) -> Option<u64> {
        for i in 0..SHARDS {
            let shard = &self.shards[(hint + i) % SHARDS];
            let mut r = match shard.try_lock() {
                Ok(r) => r,
                Err(TryLockError::WouldBlock) => continue,
                // A panic while holding a shard cannot leave a reservoir half-written in a
                // way that matters: at worst one row is stale.
                Err(TryLockError::Poisoned(p)) => p.into_inner(),
            };
            let before = r.rows.len();
            for row in rows.chunks_exact(self.dims) {
                r.push(row);
            }
            let grown = (r.rows.len() - before) / self.dims;
            drop(r);
            self.fill.fetch_add(grown as u64, Ordering::Relaxed);
            return Some(grown as u64);
        }
        self.dropped.fetch_add((rows.len() / self.dims) as u64, Ordering::Relaxed);
        None
    }

    /// Takes every buffered row, leaving the buffer empty.
    pub fn take(&self) -> Vec<f64> {
        let mut out = Vec::new();
        for shard in &self.shards {
            let mut r = shard.lock().unwrap_or_else(|p| p.into_inner());
            let rows = std::mem::take(&mut r.rows);
            let count = rows.len() / self.dims;
            r.seen = 0;
            drop(r);
            self.fill.fetch_sub(count as u64, Ordering::Relaxed);
            if out.is_empty() {
                out = rows;
            } else {
                out.extend_from_slice(&rows);
            }
        }
        out
    }
}
