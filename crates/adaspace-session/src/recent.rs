//! The recent-distance window behind `SessionStats.resolution_p50` and `reach_p50`: for
//! the last [`RecentDistances::CAPACITY`] answered proto-actions, the unit-cube distance
//! to the nearest discrete action and to the K-th. The hot path already has both
//! distances, so recording is two atomic operations per row, never a lock; the medians
//! are computed only when stats are asked for.

use std::sync::atomic::{AtomicU64, Ordering};

/// A lock-free ring of (nearest, K-th) distance pairs, each pair packed as two `f32`s in
/// one `u64` so a reader never sees half of a pair.
#[derive(Debug)]
pub struct RecentDistances {
    slots: Box<[AtomicU64]>,
    written: AtomicU64,
}

/// The medians of the window.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DistanceMedians {
    /// Median distance to the nearest discrete action.
    pub resolution: f64,
    /// Median distance to the K-th nearest (K as each request asked).
    pub reach: f64,
}

impl Default for RecentDistances {
    fn default() -> Self {
        Self {
            slots: (0..Self::CAPACITY).map(|_| AtomicU64::new(0)).collect(),
            written: AtomicU64::new(0),
        }
    }
}

impl RecentDistances {
    /// Rows the medians are taken over.
    pub const CAPACITY: usize = 4096;
    /// Rows of one request recorded at most (evenly strided), so a batch of 4096 costs
    /// the same as a batch of 64 and one batch cannot flush the whole window.
    pub const PER_REQUEST: usize = 64;

    /// Records one answered row: the distance to its nearest and to its K-th action.
    #[inline]
    pub fn record(&self, nearest: f32, kth: f32) {
        let at = self.written.fetch_add(1, Ordering::Relaxed) as usize % Self::CAPACITY;
        let packed = (u64::from(kth.to_bits()) << 32) | u64::from(nearest.to_bits());
        self.slots[at].store(packed, Ordering::Relaxed);
    }

    /// The stride that keeps a request of `rows` rows to at most [`Self::PER_REQUEST`].
    #[inline]
    pub fn stride(rows: usize) -> usize {
        rows.div_ceil(Self::PER_REQUEST).max(1)
    }

    /// The medians over what the window holds; zeros before the first query.
    pub fn medians(&self) -> DistanceMedians {
        let filled = (self.written.load(Ordering::Relaxed) as usize).min(Self::CAPACITY);
        if filled == 0 {
            return DistanceMedians::default();
        }
        let (mut near, mut far): (Vec<f32>, Vec<f32>) = self.slots[..filled]
            .iter()
            .map(|s| {
                let p = s.load(Ordering::Relaxed);
                (f32::from_bits(p as u32), f32::from_bits((p >> 32) as u32))
            })
            .unzip();
        DistanceMedians { resolution: median(&mut near), reach: median(&mut far) }
    }
}

fn median(v: &mut [f32]) -> f64 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    f64::from(*m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_follow_the_most_recent_rows() {
        let w = RecentDistances::default();
        assert_eq!(w.medians(), DistanceMedians::default());
        for i in 0..101 {
            w.record(i as f32, 2.0 * i as f32);
        }
        assert_eq!(w.medians(), DistanceMedians { resolution: 50.0, reach: 100.0 });
        // A full window of new rows replaces the old ones entirely.
        for _ in 0..RecentDistances::CAPACITY {
            w.record(0.25, 0.5);
        }
        assert_eq!(w.medians(), DistanceMedians { resolution: 0.25, reach: 0.5 });
    }

    #[test]
    fn a_large_batch_records_at_most_per_request_rows() {
        assert_eq!(RecentDistances::stride(1), 1);
        assert_eq!(RecentDistances::stride(64), 1);
        assert_eq!(RecentDistances::stride(65), 2);
        assert_eq!(4096usize.div_ceil(RecentDistances::stride(4096)), 64);
    }
}
