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

    /// A copy of every buffered row; the buffer keeps them (an export carries the
    /// samples without moving them). Waits for each shard in turn: off the hot path,
    /// and a writer that finds a shard held meanwhile moves on to the next one.
    pub fn snapshot(&self) -> Vec<f64> {
        let mut out = Vec::new();
        for shard in &self.shards {
            let r = shard.lock().unwrap_or_else(|p| p.into_inner());
            out.extend_from_slice(&r.rows);
        }
        out
    }

    /// Records packed rows split evenly over every shard (an import's samples, which
    /// would otherwise all land in the one shard a single `record` fills, and keep only
    /// that shard's capacity). Waits for each shard instead of dropping: off the hot
    /// path. Returns by how many rows the buffer grew: all of them up to the capacity.
    pub fn record_spread(&self, rows: &[f64]) -> u64 {
        let count = rows.len() / self.dims;
        let mut grown = 0;
        let mut start = 0;
        for (i, shard) in self.shards.iter().enumerate() {
            // Shard i takes rows [count*i/SHARDS, count*(i+1)/SHARDS): sizes differ by 1.
            let end = count * (i + 1) / SHARDS;
            let mut r = shard.lock().unwrap_or_else(|p| p.into_inner());
            let before = r.rows.len();
            for row in rows[start * self.dims..end * self.dims].chunks_exact(self.dims) {
                r.push(row);
            }
            grown += (r.rows.len() - before) / self.dims;
            drop(r);
            start = end;
        }
        self.fill.fetch_add(grown as u64, Ordering::Relaxed);
        grown as u64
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_everything_below_capacity_and_empties_on_take() {
        let b = SampleBuffer::new(2, 64);
        for i in 0..10 {
            assert_eq!(b.record(&[i as f64, 0.5, i as f64, 0.25], i), Some(2));
        }
        assert_eq!(b.fill(), 20);
        let mut got = b.take();
        assert_eq!(got.len(), 40);
        assert_eq!(b.fill(), 0);
        assert!(b.take().is_empty());
        got.sort_by(f64::total_cmp);
        assert_eq!(got.iter().filter(|&&v| v == 0.5).count(), 10);
    }

    #[test]
    fn stays_bounded_and_representative_when_full() {
        let b = SampleBuffer::new(1, 800);
        // 80 000 rows: the first half at 0.1, the second at 0.9. A reservoir keeps about
        // half of each; a buffer that kept the first (or last) 800 would keep one value.
        for i in 0..80_000usize {
            let v = if i < 40_000 { 0.1 } else { 0.9 };
            b.record(&[v], i);
        }
        assert_eq!(b.fill(), 800);
        let rows = b.take();
        assert_eq!(rows.len(), 800);
        let low = rows.iter().filter(|&&v| v == 0.1).count();
        // Binomial(800, 1/2) has sd ~14; 300..500 is a > 7-sigma band.
        assert!((300..=500).contains(&low), "{low} of 800 from the first half");
    }

    #[test]
    fn a_snapshot_copies_and_a_spread_record_fills_every_shard() {
        let b = SampleBuffer::new(1, 800);
        // One `record` fills one shard only (its capacity, 100); a spread one all eight.
        let rows: Vec<f64> = (0..600).map(|i| i as f64 / 600.0).collect();
        assert_eq!(b.record_spread(&rows), 600);
        assert_eq!(b.fill(), 600);
        assert!(b.shards.iter().all(|s| s.lock().unwrap().rows.len() == 75));
        let mut copy = b.snapshot();
        assert_eq!(b.fill(), 600, "a snapshot leaves the rows buffered");
        copy.sort_by(f64::total_cmp);
        assert_eq!(copy, rows);
        // Past the capacity: full, and every shard a reservoir of its share.
        let more: Vec<f64> = (0..2000).map(|i| i as f64 / 2000.0).collect();
        assert_eq!(b.record_spread(&more), 200);
        assert_eq!((b.fill(), b.snapshot().len()), (800, 800));
        // Fewer rows than shards, and rows of several values.
        let b = SampleBuffer::new(2, 64);
        assert_eq!(b.record_spread(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]), 3);
        let mut got = b.take();
        got.sort_by(f64::total_cmp);
        assert_eq!(got, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
    }

    #[test]
    fn a_busy_shard_is_skipped_not_waited_for() {
        let b = SampleBuffer::new(1, 16);
        let held = b.shards[0].lock().unwrap();
        assert_eq!(b.record(&[0.5], 0), Some(1));
        drop(held);
        let guards: Vec<_> = b.shards.iter().map(|s| s.lock().unwrap()).collect();
        assert_eq!(b.record(&[0.5, 0.6], 0), None);
        drop(guards);
        assert_eq!(b.dropped(), 2);
        assert_eq!(b.fill(), 1);
    }
}
