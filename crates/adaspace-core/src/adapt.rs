//! The multi-iteration adaptation driver, with held-out validation.
//!
//! A fraction of the samples is held out, deterministically: sample `i` (0-based) is
//! held out when `floor((i + 1) f) > floor(i f)`, which for `f = 1/m` is every m-th
//! sample (the default 0.2: samples 4, 9, 14, ...), and `floor(N f)` samples in all,
//! spread evenly over the batch. The driver feeds the rest and updates the tree until
//! an update changes nothing, a shape repeats (oscillation, seen on the thesis's 3-D
//! and 4-D examples) or the iteration budget runs out. Among the shapes it saw, the
//! starting one included, it keeps the one with the lowest held-out mean error, and
//! only if that shape beats the start on the held-out samples by more than their noise
//! ([`compare_paired`]); otherwise the tree goes back to where it started.
//!
//! Why: a tree fitted to its samples looks better on them than it is. With a few
//! samples per point (the thesis adapts every 10 000 samples; at k = 4681 that is 2 per
//! point) an update follows the noise, and choosing by the same samples' error keeps
//! the shape that fits the noise best. On uniform samples that made the adapted set
//! worse than the uniform tree on fresh samples (3-D: 3.8%). Held-out samples are fresh
//! to every shape, so their error is an honest estimate, and the paired test refuses a
//! difference the held-out samples cannot tell from chance.
//!
//! With the fraction 0 there is no validation: the driver adapts on all samples and
//! keeps the best shape by their exact mean error, the start included, as before.
//!
//! All errors are exact (`EF` of the distance to the exact nearest point), measured by
//! the tree's own search ([`Tree::feed_exact`], [`Tree::exact_errors`]): no index is
//! built per shape. Where the tree has no such search (the binary split, the 2^n tree
//! above 4 dims) the errors follow each update's changes to the point set, searching
//! only the added points for most samples (`shape_errors`).

use std::borrow::Cow;

use rustc_hash::FxHashSet;
use serde::{Deserialize, Serialize};

use crate::{shape_errors::ShapeErrors, SpaceError, Tree};

/// Why the driver stopped, or why it kept the start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// An update changed nothing: the tree is adapted to these samples.
    Unchanged,
    /// An update produced a shape seen before in this run.
    Oscillation,
    MaxIterations,
    NoSamples,
    /// Updates changed the shape, but none was better than the start: on the held-out
    /// samples by more than their noise, or (without validation) on the samples. The
    /// tree was left as it started.
    NotBetter,
}

impl StopReason {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Unchanged => "unchanged",
            Self::Oscillation => "oscillation",
            Self::MaxIterations => "max_iterations",
            Self::NoSamples => "no_samples",
            Self::NotBetter => "not_better",
        }
    }
}

/// The held-out fraction of a driver run: validated, in `[0, MAX]`, also when
/// deserialized (a stored policy goes through [`Holdout::new`] again).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(into = "f64", try_from = "f64")]
pub struct Holdout(f64);

impl TryFrom<f64> for Holdout {
    type Error = SpaceError;

    fn try_from(fraction: f64) -> Result<Self, SpaceError> {
        Self::new(fraction)
    }
}

impl From<Holdout> for f64 {
    fn from(h: Holdout) -> f64 {
        h.0
    }
}

impl Holdout {
    /// No validation: today's driver.
    pub const OFF: Self = Self(0.0);
    /// A fifth of the samples.
    pub const DEFAULT: Self = Self(0.2);
    /// At least a tenth of the samples is left to adapt on.
    pub const MAX: f64 = 0.9;

    /// `fraction` in `[0, 0.9]`; NaN is refused.
    pub fn new(fraction: f64) -> Result<Self, SpaceError> {
        if (0.0..=Self::MAX).contains(&fraction) {
            Ok(Self(fraction))
        } else {
            Err(SpaceError::HoldoutFraction { got: fraction, max: Self::MAX })
        }
    }

    pub fn fraction(self) -> f64 {
        self.0
    }

    /// Whether sample `i` of a batch is held out (see the module docs).
    #[inline]
    pub fn holds_out(self, i: usize) -> bool {
        ((i + 1) as f64 * self.0).floor() > (i as f64 * self.0).floor()
    }

    /// Splits packed rows into the samples to adapt on and the held-out ones, both in
    /// batch order.
    pub fn split(self, samples: &[f64], dims: usize) -> (Vec<f64>, Vec<f64>) {
        let (mut train, mut held) = (Vec::new(), Vec::new());
        for (i, x) in samples.chunks_exact(dims).enumerate() {
            if self.holds_out(i) { &mut held } else { &mut train }.extend_from_slice(x);
        }
        (train, held)
    }
}

impl Default for Holdout {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// How a driver run goes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AdaptOptions {
    pub max_iterations: u32,
    pub holdout: Holdout,
}

impl Default for AdaptOptions {
    fn default() -> Self {
        Self { max_iterations: 10, holdout: Holdout::DEFAULT }
    }
}

/// The one-sided critical value of the swap test: a candidate must beat the current
/// set by more than `SWAP_Z` standard errors of the mean paired difference. 2.0 is a
/// one-sided level of about 2.3% for one comparison; the driver compares the best of up
/// to `max_iterations` correlated shapes, which makes its real level looser, so the
/// value sits at the strict end of the usual 1.64-2.
pub const SWAP_Z: f64 = 2.0;

/// A paired comparison of two sets' errors on the same samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PairedComparison {
    pub samples: usize,
    pub mean_before: f64,
    pub mean_after: f64,
    /// Mean of `before[i] - after[i]`: positive when the candidate is better.
    pub mean_improvement: f64,
    /// Standard error of that mean: the sample standard deviation of the differences
    /// over `sqrt(samples)`.
    pub standard_error: f64,
    /// Whether `mean_improvement > z * standard_error` (and there are at least 2
    /// samples): the candidate is better by more than its noise.
    pub better: bool,
}

/// The swap rule: given per-sample errors of the current set (`before`) and of a
/// candidate (`after`) on the same held-out samples, the candidate is better only if
/// its mean improvement exceeds [`SWAP_Z`] standard errors. Pairing removes the
/// samples' own spread (some samples are far from every point, whichever set), so the
/// test sees only how the two sets differ. With fewer than about 30 samples the normal
/// approximation is optimistic; with fewer than 2 nothing is better.
///
/// # Panics
/// If the two slices differ in length.
pub fn compare_paired(before: &[f64], after: &[f64]) -> PairedComparison {
    compare_paired_at(before, after, SWAP_Z)
}

/// [`compare_paired`] with another critical value.
pub fn compare_paired_at(before: &[f64], after: &[f64], z: f64) -> PairedComparison {
    assert_eq!(before.len(), after.len(), "paired errors must be on the same samples");
    let n = before.len();
    let mean = |v: &[f64]| if v.is_empty() { 0.0 } else { v.iter().sum::<f64>() / v.len() as f64 };
    let (mean_before, mean_after) = (mean(before), mean(after));
    let mean_improvement = mean_before - mean_after;
    let standard_error = if n < 2 {
        f64::INFINITY
    } else {
        let ss: f64 = before
            .iter()
            .zip(after)
            .map(|(b, a)| (b - a - mean_improvement) * (b - a - mean_improvement))
            .sum();
        (ss / (n - 1) as f64).sqrt() / (n as f64).sqrt()
    };
    PairedComparison {
        samples: n,
        mean_before,
        mean_after,
        mean_improvement,
        standard_error,
        better: n >= 2 && mean_improvement > z * standard_error,
    }
}

/// One update of the driver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IterationReport {
    pub iteration: u32,
    pub size: usize,
    pub pruned: usize,
    pub expanded: usize,
    /// Points of k the update could not place (see [`crate::UpdateReport::unplaced`]).
    pub unplaced: usize,
    pub changed: bool,
    pub mean_node_error: f64,
    /// Mean `EF` to the nearest node along each sample's walk (the tree's estimate).
    pub walk_mean_error: f64,
    /// Mean `EF` to the exact nearest point after this update, over all the samples
    /// (held-out ones included).
    pub sample_mean_error: f64,
    /// The same over the held-out samples only; `None` without validation.
    pub holdout_mean_error: Option<f64>,
}

/// What a whole driver run did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AdaptOutcome {
    pub samples: usize,
    pub initial_size: usize,
    /// Exact mean error of the starting shape over all the samples.
    pub initial_mean_error: f64,
    /// The same for the shape the tree was left at.
    pub final_mean_error: f64,
    pub final_size: usize,
    /// 0 when the tree was left at the starting shape.
    pub best_iteration: u32,
    pub iterations: Vec<IterationReport>,
    pub stop: StopReason,
    /// Whether the tree's point set differs from the one it started with.
    pub changed: bool,
}

/// The held-out figures of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldoutReport {
    pub fraction: f64,
    /// Held-out samples (0 without validation).
    pub samples: usize,
    /// Held-out mean error of the starting shape and of the shape the tree was left at.
    pub error_before: f64,
    pub error_after: f64,
    /// The swap test of the best shape against the start, when a shape other than the
    /// start had the lowest held-out error.
    pub comparison: Option<PairedComparison>,
}

/// A driver run: the outcome and its held-out figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AdaptRun {
    #[serde(flatten)]
    pub outcome: AdaptOutcome,
    pub holdout: HoldoutReport,
}

/// [`adapt_with`] with the default held-out fraction, returning the outcome only.
pub fn adapt(tree: &mut Tree, samples: &[f64], max_iterations: u32) -> AdaptOutcome {
    adapt_with(tree, samples, &AdaptOptions { max_iterations, ..AdaptOptions::default() }).outcome
}

/// The errors of one shape: summed over the adaptation samples, and per held-out sample.
struct Measured {
    train_sum: f64,
    held: Vec<f64>,
}

impl Measured {
    fn sample_mean(&self, count: usize) -> f64 {
        (self.train_sum + self.held.iter().sum::<f64>()) / count as f64
    }

    fn held_mean(&self) -> f64 {
        self.held.iter().sum::<f64>() / self.held.len().max(1) as f64
    }
}

/// Adapts `tree` to `samples` (unit-cube coordinates, packed rows) as the module docs
/// describe, leaving it at the shape it chose.
pub fn adapt_with(tree: &mut Tree, samples: &[f64], options: &AdaptOptions) -> AdaptRun {
    adapt_with_history(tree, samples, &[], options)
}

/// [`adapt_with`] with decayed statistics: every update's feed also feeds the past
/// batches of `history` (packed rows, each with its weight in `(0, 1]`; see
/// [`crate::DecayedHistory`]), so the update weighs them with its own batch. Only
/// `samples` are measured: the held-out samples, the reported errors and the choice of
/// shape are the current batch's, as without history.
pub fn adapt_with_history(
    tree: &mut Tree,
    samples: &[f64],
    history: &[(&[f64], f64)],
    options: &AdaptOptions,
) -> AdaptRun {
    let n = tree.dims();
    let count = samples.len() / n;
    let validate = options.holdout.fraction() > 0.0;
    let (train, held): (Cow<[f64]>, Vec<f64>) = if validate {
        let (t, h) = options.holdout.split(samples, n);
        (Cow::Owned(t), h)
    } else {
        (Cow::Borrowed(samples), Vec::new())
    };
    let mut run = AdaptRun {
        outcome: AdaptOutcome {
            samples: count,
            initial_size: tree.len(),
            initial_mean_error: 0.0,
            final_mean_error: 0.0,
            final_size: tree.len(),
            best_iteration: 0,
            iterations: Vec::new(),
            stop: StopReason::MaxIterations,
            changed: false,
        },
        holdout: HoldoutReport {
            fraction: options.holdout.fraction(),
            samples: held.len() / n,
            error_before: 0.0,
            error_after: 0.0,
            comparison: None,
        },
    };
    if count == 0 {
        run.outcome.stop = StopReason::NoSamples;
        return run;
    }

    let mut scratch = Vec::new();
    // Where the exact errors search a point set, they follow each update's changes
    // instead of searching every new shape whole (see `shape_errors`).
    let mut shapes = tree.searches_by_point_set().then(|| ShapeErrors::new(n, 2));
    let mut measure = |tree: &mut Tree, feed: bool| {
        let mut held_errors = Vec::new();
        match shapes.as_mut() {
            Some(shapes) => {
                shapes.measure(tree, &[&train, &held], &mut [&mut scratch, &mut held_errors]);
                if feed {
                    tree.feed(&train);
                }
            }
            None if feed => {
                tree.feed_exact(&train, &mut scratch);
            }
            None => tree.exact_errors(&train, &mut scratch),
        }
        if feed {
            for &(rows, weight) in history {
                tree.feed_weighted(rows, weight);
            }
        }
        if shapes.is_none() {
            tree.exact_errors(&held, &mut held_errors);
        }
        Measured { train_sum: scratch.iter().sum(), held: held_errors }
    };
    // The start is a candidate too: if nothing beats it, the tree goes back to it. Its
    // measuring feed is the first update's feed.
    let start_fingerprint = tree.fingerprint();
    tree.reset();
    let start_tree = tree.clone();
    let start = measure(tree, true);
    let score = |m: &Measured| if validate { m.held_mean() } else { m.sample_mean(count) };
    run.outcome.initial_mean_error = start.sample_mean(count);
    run.holdout.error_before = start.held_mean();
    let mut best: Option<(Tree, Measured)> = None;
    let mut best_score = score(&start);
    let mut seen = FxHashSet::default();
    seen.insert(start_fingerprint);
    let mut last_changed = false;
    for iteration in 1..=options.max_iterations {
        let update = tree.update();
        let repeated = update.changed && !seen.insert(tree.fingerprint());
        let go_on = update.changed && !repeated && iteration < options.max_iterations;
        let shape = measure(tree, go_on);
        run.outcome.iterations.push(IterationReport {
            iteration,
            size: update.size,
            pruned: update.pruned,
            expanded: update.expanded,
            unplaced: update.unplaced,
            changed: update.changed,
            mean_node_error: update.mean_node_error,
            walk_mean_error: update.walk_mean_error,
            sample_mean_error: shape.sample_mean(count),
            holdout_mean_error: validate.then(|| shape.held_mean()),
        });
        last_changed |= update.changed;
        if update.changed && score(&shape) < best_score {
            best_score = score(&shape);
            let mut kept = tree.clone();
            kept.reset();
            best = Some((kept, shape));
            run.outcome.best_iteration = iteration;
        }
        if !update.changed {
            run.outcome.stop = StopReason::Unchanged;
            break;
        }
        if repeated {
            run.outcome.stop = StopReason::Oscillation;
            break;
        }
    }

    let accepted = match best {
        Some((kept, shape)) if validate => {
            let test = compare_paired(&start.held, &shape.held);
            run.holdout.comparison = Some(test);
            test.better.then_some((kept, shape))
        }
        other => other,
    };
    match accepted {
        Some((kept, shape)) => {
            *tree = kept;
            run.outcome.final_mean_error = shape.sample_mean(count);
            run.holdout.error_after = shape.held_mean();
        }
        None => {
            *tree = start_tree;
            run.outcome.best_iteration = 0;
            run.outcome.final_mean_error = run.outcome.initial_mean_error;
            run.holdout.error_after = run.holdout.error_before;
            if last_changed {
                run.outcome.stop = StopReason::NotBetter;
            }
        }
    }
    tree.reset();
    run.outcome.final_size = tree.len();
    run.outcome.changed = tree.fingerprint() != start_fingerprint;
    run
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holdout_fraction_is_validated_naming_the_field_and_the_limit() {
        for bad in [f64::NAN, -0.1, 0.95, f64::INFINITY] {
            let err = Holdout::new(bad).unwrap_err();
            assert!(matches!(err, SpaceError::HoldoutFraction { max, .. } if max == 0.9));
            assert!(err.to_string().starts_with("holdout_fraction must be in [0, 0.9]"), "{err}");
        }
        assert_eq!(Holdout::new(0.0).unwrap(), Holdout::OFF);
        assert_eq!(Holdout::new(0.9).unwrap().fraction(), 0.9);
    }

    #[test]
    fn every_fifth_sample_is_held_out_by_default() {
        let h = Holdout::DEFAULT;
        let held: Vec<usize> = (0..20).filter(|&i| h.holds_out(i)).collect();
        assert_eq!(held, vec![4, 9, 14, 19]);
        let samples: Vec<f64> = (0..20).map(f64::from).collect();
        let (train, out) = h.split(&samples, 2);
        assert_eq!(out, vec![8.0, 9.0, 18.0, 19.0]);
        assert_eq!(train.len(), 16);
        // Any fraction holds out floor(N f) samples, spread evenly.
        let h = Holdout::new(0.3).unwrap();
        assert_eq!((0..1000).filter(|&i| h.holds_out(i)).count(), 300);
        assert!((0..1000).all(|i| !Holdout::OFF.holds_out(i)));
    }

    #[test]
    fn the_swap_test_needs_more_than_noise() {
        // A consistent improvement passes, even a tiny one.
        let before = vec![1.0; 50];
        let after = vec![0.999; 50];
        assert!(compare_paired(&before, &after).better);
        // A lower mean whose differences scatter around it does not.
        let before: Vec<f64> =
            (0..100).map(|i| 1.0 + if i % 2 == 0 { 0.5 } else { -0.5 }).collect();
        let after: Vec<f64> = (0..100).map(|i| 1.0 + if i % 3 == 0 { 0.5 } else { -0.3 }).collect();
        let c = compare_paired(&before, &after);
        assert!(c.mean_improvement > 0.0 && !c.better, "{c:?}");
        // Equal sets, a worse set, too few samples: never better.
        assert!(!compare_paired(&[0.3; 10], &[0.3; 10]).better);
        assert!(!compare_paired(&[0.3; 10], &[0.4; 10]).better);
        assert!(!compare_paired(&[1.0], &[0.0]).better);
        assert!(!compare_paired(&[], &[]).better);
        // The margin is z standard errors: differences 0.1 +- 0.1 over 16 samples have
        // SE 0.1/4 * sqrt(16/15), so z = 2 passes and z = 4 does not.
        let before = vec![1.0; 16];
        let after: Vec<f64> = (0..16).map(|i| if i % 2 == 0 { 0.8 } else { 1.0 }).collect();
        assert!(compare_paired_at(&before, &after, 2.0).better);
        assert!(!compare_paired_at(&before, &after, 4.0).better);
    }
}
