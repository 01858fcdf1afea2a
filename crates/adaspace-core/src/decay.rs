//! Decayed statistics: what an update knows of the samples before its own batch.
//!
//! Without decay every update starts its error statistics afresh (thesis 4.1.4, step
//! 4), so a drifting distribution is followed only on the samples of the last batch,
//! with the noise of that batch alone. With a half-life `h` (in samples), the update's
//! statistics are instead an exponentially weighted sum over the recent batches: a
//! past batch counts `0.5^(a / h)` per sample, `a` being the samples recorded after it
//! (the current batch included).
//!
//! The weighted sum is evaluated on the tree as it is when the update runs: the past
//! batches are fed again with their weight ([`crate::Tree::feed_weighted`]) rather than
//! node errors being kept across updates. The two are the same sum for a tree that did
//! not change; for one that did, kept node errors would belong to the shape before (a
//! node whose children the last update grew would still carry the error its children
//! now take, and a new leaf would carry none of its past), and kept demand would name
//! cells that exist now. Re-feeding costs one walk per kept sample, O(depth) each,
//! without the exact searches the driver's measurements make.
//!
//! What is kept is bounded: batches down to a weight of [`DecayedHistory::MIN_WEIGHT`]
//! and at most [`DecayedHistory::MAX_BATCHES`] of them, each as large as the session's
//! sample buffer at most. Held-out validation is unchanged: it judges on the current
//! batch only, so the swap test still asks whether a set serves the recent samples.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::SpaceError;

/// A decay half-life in samples: validated, in `[MIN, MAX]`, also when deserialized.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(into = "f64", try_from = "f64")]
pub struct HalfLife(f64);

impl HalfLife {
    /// One sample: the shortest half-life that still means something.
    pub const MIN: f64 = 1.0;
    /// 10^12 samples: far beyond any batch kept, i.e. no decay within the kept batches.
    pub const MAX: f64 = 1e12;

    /// `samples` in `[1, 10^12]`; 0, NaN and infinities are refused.
    pub fn new(samples: f64) -> Result<Self, SpaceError> {
        if (Self::MIN..=Self::MAX).contains(&samples) {
            Ok(Self(samples))
        } else {
            Err(SpaceError::HalfLife { got: samples, min: Self::MIN, max: Self::MAX })
        }
    }

    pub fn samples(self) -> f64 {
        self.0
    }

    /// What a sample `age` samples old counts for.
    pub fn weight(self, age: u64) -> f64 {
        0.5f64.powf(age as f64 / self.0)
    }
}

impl TryFrom<f64> for HalfLife {
    type Error = SpaceError;

    fn try_from(samples: f64) -> Result<Self, SpaceError> {
        Self::new(samples)
    }
}

impl From<HalfLife> for f64 {
    fn from(h: HalfLife) -> f64 {
        h.0
    }
}

/// One past batch: its samples (unit-cube rows) and how many samples were recorded
/// while it was gathered (more than its rows when the buffer sampled a reservoir).
#[derive(Debug, Clone)]
struct PastBatch {
    rows: Vec<f64>,
    recorded: u64,
}

/// The batches a decayed update feeds again, newest first.
#[derive(Debug, Clone, Default)]
pub struct DecayedHistory {
    batches: VecDeque<PastBatch>,
}

impl DecayedHistory {
    /// Batches whose weight fell below this are dropped: 1/16, four half-lives, where
    /// the sum of all older weights is a sixteenth of the total at most.
    pub const MIN_WEIGHT: f64 = 1.0 / 16.0;
    /// At most this many past batches are kept, whatever the half-life, so a long
    /// half-life costs at most this many re-fed batches per update.
    pub const MAX_BATCHES: usize = 8;

    /// The past batches and their weights for an update whose own batch covers
    /// `recorded` samples, newest first; those below [`Self::MIN_WEIGHT`] left out.
    pub fn weighted(&self, half_life: HalfLife, recorded: u64) -> Vec<(&[f64], f64)> {
        let mut age = recorded;
        let mut out = Vec::with_capacity(self.batches.len());
        for b in &self.batches {
            let w = half_life.weight(age);
            if w < Self::MIN_WEIGHT {
                break;
            }
            out.push((b.rows.as_slice(), w));
            age = age.saturating_add(b.recorded);
        }
        out
    }

    /// Adds the batch an update just used (as the newest), and drops what no later
    /// update will weigh above [`Self::MIN_WEIGHT`] under `half_life`.
    pub fn push(&mut self, rows: Vec<f64>, recorded: u64, half_life: HalfLife) {
        if rows.is_empty() {
            return;
        }
        self.batches.push_front(PastBatch { rows, recorded });
        self.batches.truncate(Self::MAX_BATCHES);
        // The next update's batch adds at least one sample of age.
        let mut age = 1u64;
        let keep = self
            .batches
            .iter()
            .take_while(|b| {
                let ok = half_life.weight(age) >= Self::MIN_WEIGHT;
                age = age.saturating_add(b.recorded);
                ok
            })
            .count();
        self.batches.truncate(keep);
    }

    /// Forgets every past batch (decay turned off, or the tree was replaced).
    pub fn clear(&mut self) {
        self.batches.clear();
    }

    /// Past batches kept.
    pub fn len(&self) -> usize {
        self.batches.len()
    }

    pub fn is_empty(&self) -> bool {
        self.batches.is_empty()
    }

    /// Sample values held (rows times dims).
    pub fn values(&self) -> usize {
        self.batches.iter().map(|b| b.rows.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_half_life_of_zero_nan_or_beyond_the_limit_is_refused_naming_the_field() {
        for bad in [0.0, -1.0, 0.5, f64::NAN, f64::INFINITY, 2e12] {
            let e = HalfLife::new(bad).unwrap_err();
            assert!(
                e.to_string().starts_with("decay_half_life must be in [1, 1000000000000] samples"),
                "{e}"
            );
        }
        assert_eq!(HalfLife::new(1.0).unwrap().samples(), 1.0);
        // A stored half-life goes through the same check.
        assert!(HalfLife::try_from(0.0).is_err() && HalfLife::try_from(10.0).is_ok());
    }

    #[test]
    fn past_batches_weigh_half_per_half_life_and_old_ones_are_dropped() {
        let h = HalfLife::new(100.0).unwrap();
        assert_eq!(h.weight(0), 1.0);
        assert_eq!(h.weight(100), 0.5);
        assert_eq!(h.weight(200), 0.25);
        let mut hist = DecayedHistory::default();
        hist.push(vec![0.1; 4], 100, h);
        hist.push(vec![0.2; 4], 100, h);
        // The update after these covers 100 samples: the newest past batch is 100 old,
        // the one before 200.
        let w = hist.weighted(h, 100);
        assert_eq!(w.len(), 2);
        assert_eq!((w[0].0[0], w[0].1), (0.2, 0.5));
        assert_eq!((w[1].0[0], w[1].1), (0.1, 0.25));
        // Four half-lives down the weight is 1/16: kept; one sample more and it is not.
        for _ in 0..3 {
            hist.push(vec![0.3; 4], 100, h);
        }
        assert!(hist.len() <= 5, "{}", hist.len());
        assert!(hist.weighted(h, 100).iter().all(|&(_, w)| w >= DecayedHistory::MIN_WEIGHT));
        assert_eq!(hist.weighted(h, 100).len(), 4);
        // A half-life far longer than the batches keeps MAX_BATCHES of them.
        let long = HalfLife::new(1e9).unwrap();
        let mut hist = DecayedHistory::default();
        for _ in 0..20 {
            hist.push(vec![0.5; 2], 10, long);
        }
        assert_eq!(hist.len(), DecayedHistory::MAX_BATCHES);
        assert_eq!(hist.values(), 2 * DecayedHistory::MAX_BATCHES);
        // An empty batch adds nothing; clear forgets all.
        hist.push(Vec::new(), 10, long);
        assert_eq!(hist.len(), DecayedHistory::MAX_BATCHES);
        hist.clear();
        assert!(hist.is_empty());
    }

    fn tree_1d(size: usize) -> crate::Tree {
        let cfg =
            crate::TreeConfig { dims: 1, size, error_fn: crate::ErrorFn::Square, max_depth: 12 };
        crate::Tree::new(cfg, &crate::Limits::default()).unwrap()
    }

    fn errors(t: &crate::Tree) -> Vec<(u64, f64, f64)> {
        let mut v = Vec::new();
        t.for_each_node(|n| v.push((n.id(), n.error(), n.prune_error())));
        v.sort_by_key(|e| e.0);
        v
    }

    #[test]
    fn a_weighted_feed_counts_its_weight_in_every_statistic() {
        let samples: Vec<f64> = (0..500).map(|i| (i as f64 * 0.618_034) % 1.0).collect();
        let mut whole = tree_1d(31);
        whole.feed(&samples);
        let mut quarters = tree_1d(31);
        for _ in 0..4 {
            quarters.feed_weighted(&samples, 0.25);
        }
        for (a, b) in errors(&whole).iter().zip(errors(&quarters)) {
            assert_eq!(a.0, b.0);
            assert!((a.1 - b.1).abs() <= 1e-12 * a.1.max(1.0), "{a:?} {b:?}");
            assert!((a.2 - b.2).abs() <= 1e-12 * a.2.max(1.0), "{a:?} {b:?}");
        }
        // The same statistics make the same update; half of them would not be the same
        // weight against an unweighted batch.
        whole.update();
        quarters.update();
        assert_eq!(whole.fingerprint(), quarters.fingerprint());
    }

    #[test]
    fn the_driver_feeds_the_past_batches_into_every_update_with_their_weight() {
        let now: Vec<f64> = (0..200).map(|i| (i as f64 + 0.5) / 200.0).collect();
        let past: Vec<f64> = (0..2000).map(|i| 0.9 + 0.1 * (i as f64 + 0.5) / 2000.0).collect();
        let options = crate::AdaptOptions { max_iterations: 1, holdout: crate::Holdout::OFF };
        let mut fresh = tree_1d(31);
        let plain = crate::adapt_with(&mut fresh, &now, &options);
        let mut decayed = tree_1d(31);
        let run = crate::adapt_with_history(&mut decayed, &now, &[(&past, 0.5)], &options);
        // Measured on the current batch only.
        assert_eq!(run.outcome.samples, 200);
        assert_eq!(run.outcome.initial_mean_error, plain.outcome.initial_mean_error);
        // The update's mean node error holds half of the past batch's error.
        let mut alone = tree_1d(31);
        alone.feed(&past);
        let past_error: f64 = errors(&alone).iter().map(|e| e.1).sum();
        let (m, m0) = (
            run.outcome.iterations[0].mean_node_error,
            plain.outcome.iterations[0].mean_node_error,
        );
        let expected = m0 + 0.5 * past_error / 31.0;
        assert!((m - expected).abs() <= 1e-12 * expected, "{m} vs {expected}");
    }
}
