//! The multi-iteration adaptation driver: feeds the same samples and updates the tree
//! until nothing changes, a shape repeats (oscillation, seen on the thesis's 3-D and 4-D
//! examples) or the iteration budget runs out, and leaves the tree at the best shape it
//! saw by exact sample mean error. The starting shape is a candidate too, so the driver
//! never leaves the set worse than it found it (the thesis's flat-PDF weak spot).

use rustc_hash::FxHashSet;
use serde::Serialize;

use crate::{Bounds, Limits, PointSet, Tree};

/// Why the driver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// An update changed nothing: the tree is adapted to these samples.
    Unchanged,
    /// An update produced a shape seen before in this run.
    Oscillation,
    MaxIterations,
    NoSamples,
}

impl StopReason {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Unchanged => "unchanged",
            Self::Oscillation => "oscillation",
            Self::MaxIterations => "max_iterations",
            Self::NoSamples => "no_samples",
        }
    }
}

/// One update of the driver.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IterationReport {
    pub iteration: u32,
    pub size: usize,
    pub pruned: usize,
    pub expanded: usize,
    pub changed: bool,
    pub mean_node_error: f64,
    /// Mean `EF` to the nearest node along each sample's walk (the tree's estimate).
    pub walk_mean_error: f64,
    /// Mean `EF` to the exact nearest point after this update.
    pub sample_mean_error: f64,
}

/// What a whole driver run did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AdaptOutcome {
    pub samples: usize,
    pub initial_size: usize,
    pub initial_mean_error: f64,
    /// The error of the shape the tree was left at (the best seen).
    pub final_mean_error: f64,
    pub final_size: usize,
    /// 0 when the starting shape was the best.
    pub best_iteration: u32,
    pub iterations: Vec<IterationReport>,
    pub stop: StopReason,
    /// Whether the tree's point set differs from the one it started with.
    pub changed: bool,
}

/// Adapts `tree` to `samples` (unit-cube coordinates, packed rows) for up to
/// `max_iterations` updates, leaving it at the best shape seen.
pub fn adapt(tree: &mut Tree, samples: &[f64], max_iterations: u32) -> AdaptOutcome {
    let n = tree.dims();
    let count = samples.len() / n;
    let error_fn = tree.config().error_fn;
    // Exact error needs an index only over unit coordinates; the box is irrelevant here.
    let unit = Bounds::unit(n, &Limits::default()).expect("dims were validated by the tree");
    let exact = |t: &Tree| PointSet::from_tree(t, &unit, 0).mean_error(samples, error_fn);

    let start_fingerprint = tree.fingerprint();
    let initial_size = tree.len();
    let initial_mean_error = if count == 0 { 0.0 } else { exact(tree) };
    let mut outcome = AdaptOutcome {
        samples: count,
        initial_size,
        initial_mean_error,
        final_mean_error: initial_mean_error,
        final_size: initial_size,
        best_iteration: 0,
        iterations: Vec::new(),
        stop: StopReason::MaxIterations,
        changed: false,
    };
    if count == 0 {
        outcome.stop = StopReason::NoSamples;
        return outcome;
    }
    // The start is the first candidate: if no update beats it, the tree goes back to it.
    let mut best = tree.clone();
    let mut best_error = initial_mean_error;
    let mut seen = FxHashSet::default();
    seen.insert(start_fingerprint);
    tree.reset();
    for iteration in 1..=max_iterations {
        tree.feed(samples);
        let update = tree.update();
        let sample_mean_error = exact(tree);
        outcome.iterations.push(IterationReport {
            iteration,
            size: update.size,
            pruned: update.pruned,
            expanded: update.expanded,
            changed: update.changed,
            mean_node_error: update.mean_node_error,
            walk_mean_error: update.walk_mean_error,
            sample_mean_error,
        });
        if sample_mean_error < best_error {
            best_error = sample_mean_error;
            best = tree.clone();
            outcome.best_iteration = iteration;
        }
        if !update.changed {
            outcome.stop = StopReason::Unchanged;
            break;
        }
        if !seen.insert(tree.fingerprint()) {
            outcome.stop = StopReason::Oscillation;
            break;
        }
    }
    *tree = best;
    tree.reset();
    outcome.final_mean_error = best_error;
    outcome.final_size = tree.len();
    outcome.changed = tree.fingerprint() != start_fingerprint;
    outcome
}
