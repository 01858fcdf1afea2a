//! The per-session sample buffer: proto-actions recorded on the hot path, waiting for
//! the next adaptation. Bounded, and a uniform reservoir sample (Algorithm R) once full,
//! so a long gap between adaptations still leaves a representative sample.
//!
//! Recording never waits: the buffer is split into shards, each behind its own mutex;
//! a writer `try_lock`s the shard its hint picks and then the others, and only if every
//! shard is busy at that instant are the rows dropped (counted in `dropped`). Writers
//! rotate the hint per request, so one stream spreads over all shards and every shard
//! sees about the same share; the union of the shards is then close to a uniform sample.
//!
//! Beside its reservoir each shard keeps its newest rows in a small ring, numbered in
//! the order they were offered, so the scheduled mode's check can measure the stream's
//! latest rows ([`SampleBuffer::newest`]) even once the reservoir has mixed them with
//! old ones.

use std::sync::{
    atomic::{AtomicU64, Ordering},
    Mutex, TryLockError,
};

use rand::{rngs::SmallRng, Rng, SeedableRng};

const SHARDS: usize = 8;
/// The newest rows each shard keeps beside its reservoir, in a ring: a reservoir that
/// started sampling has lost the order of its rows, and the scheduled mode's check
/// measures the newest ones ([`SampleBuffer::newest`]).
pub const NEWEST_PER_SHARD: usize = 1024;

#[derive(Debug)]
struct Reservoir {
    rows: Vec<f64>,
    /// Rows offered since the last take.
    seen: u64,
    capacity: usize,
    rng: SmallRng,
    /// The newest rows offered since the last take (a ring of [`NEWEST_PER_SHARD`]),
    /// and the buffer-wide order of each.
    newest: Vec<f64>,
    newest_order: Vec<u64>,
}

impl Reservoir {
    fn push(&mut self, row: &[f64], order: u64) {
        let n = row.len();
        let slot = (self.seen % NEWEST_PER_SHARD as u64) as usize;
        if self.newest_order.len() < NEWEST_PER_SHARD {
            self.newest.extend_from_slice(row);
            self.newest_order.push(order);
        } else {
            self.newest[slot * n..(slot + 1) * n].copy_from_slice(row);
            self.newest_order[slot] = order;
        }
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
    /// Rows offered so far: each row's order, for [`Self::newest`].
    offered: AtomicU64,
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
                    newest: Vec::new(),
                    newest_order: Vec::new(),
                })
            })
            .collect();
        Self {
            dims,
            capacity: per_shard * SHARDS,
            shards,
            fill: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            offered: AtomicU64::new(0),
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
            let count = (rows.len() / self.dims) as u64;
            let first = self.offered.fetch_add(count, Ordering::Relaxed);
            for (i, row) in rows.chunks_exact(self.dims).enumerate() {
                r.push(row, first + i as u64);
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

    /// A copy of the newest `count` rows offered since the last take (fewer if fewer
    /// were; at most [`NEWEST_PER_SHARD`] per shard), in no particular order. Unlike the
    /// reservoir, which samples uniformly over everything since the take once full,
    /// these are the stream's latest rows.
    pub fn newest(&self, count: usize) -> Vec<f64> {
        let (mut rows, mut orders) = (Vec::new(), Vec::new());
        for shard in &self.shards {
            let r = shard.lock().unwrap_or_else(|p| p.into_inner());
            rows.extend_from_slice(&r.newest);
            orders.extend_from_slice(&r.newest_order);
        }
        if orders.len() <= count {
            return rows;
        }
        if count == 0 {
            return Vec::new();
        }
        // Orders are unique: the count-th largest is the oldest row kept.
        let mut sorted = orders.clone();
        let at = sorted.len() - count;
        let oldest_kept = *sorted.select_nth_unstable(at).1;
        rows.chunks_exact(self.dims)
            .zip(&orders)
            .filter(|(_, &order)| order >= oldest_kept)
            .flat_map(|(row, _)| row.iter().copied())
            .collect()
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
            let first = self.offered.fetch_add((end - start) as u64, Ordering::Relaxed);
            let part = &rows[start * self.dims..end * self.dims];
            for (i, row) in part.chunks_exact(self.dims).enumerate() {
                r.push(row, first + i as u64);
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
            r.newest.clear();
            r.newest_order.clear();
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
    fn the_newest_rows_are_the_latest_even_once_the_reservoir_samples() {
        let b = SampleBuffer::new(1, 800);
        // 80 000 rows, the value their index: the reservoir holds a uniform sample of
        // them, the newest are the last ones, whichever shards the writers picked.
        for i in 0..80_000usize {
            b.record(&[i as f64], i % 3);
        }
        let mut newest = b.newest(1000);
        newest.sort_by(f64::total_cmp);
        let expected: Vec<f64> = (79_000..80_000).map(|i| i as f64).collect();
        assert_eq!(newest, expected);
        // The three shards written hold 300 rows, about half of them from the first
        // half of the stream.
        let reservoir = b.snapshot();
        assert_eq!(reservoir.len(), 300);
        assert!(reservoir.iter().filter(|&&v| v < 40_000.0).count() > 100);
        // A take starts afresh; fewer rows than asked give what there is.
        b.take();
        assert!(b.newest(1000).is_empty());
        b.record(&[1.0, 2.0], 0);
        let mut two = b.newest(1000);
        two.sort_by(f64::total_cmp);
        assert_eq!(two, vec![1.0, 2.0]);
    }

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
