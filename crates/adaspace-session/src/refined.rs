//! The refined sets a session serves when its policy refines (`Policy::refine_steps`):
//! the candidate an adaptation builds from the driver's tree by refining it warm from
//! the serving set, the swap rule applied to that candidate against the serving set
//! (both are point sets, so it measures both through their exact K-NN), and whether a
//! set left the lattice (its record must then carry its points).

use std::collections::HashMap;

use adaspace_core::{
    compare_paired,
    refine::{refine_from, RefineOptions, RefineReport, Refined},
    Bounds, ErrorFn, PointSet, Scratch, Tree,
};
use adaspace_store::Policy;

use crate::SwapDecision;

/// Whether any point of `set` is not its node's cell centre in `tree` (or names no node
/// of it): such a set cannot be rebuilt from the tree, so its record stores its points.
pub(crate) fn off_lattice(tree: &Tree, set: &PointSet) -> bool {
    let n = tree.dims();
    let mut centres = vec![0.0; tree.len() * n];
    let mut rows = centres.chunks_exact_mut(n);
    let mut row_of = HashMap::with_capacity(tree.len());
    tree.for_each_node(|node| {
        node.write_point(rows.next().expect("one row per node"));
        row_of.insert(node.id(), row_of.len());
    });
    set.len() != tree.len()
        || set.keys().iter().enumerate().any(|(i, key)| match row_of.get(key) {
            Some(&r) => *set.unit_point(i) != centres[r * n..(r + 1) * n],
            None => true,
        })
}

/// `EF` of each sample's distance to its exact nearest point of `set`.
pub(crate) fn set_errors(set: &PointSet, samples: &[f64], error_fn: ErrorFn, out: &mut Vec<f64>) {
    let mut scratch = Scratch::default();
    out.clear();
    out.extend(
        samples
            .chunks_exact(set.dims())
            .map(|x| error_fn.of_squared(set.nearest_dist2_with(x, &mut scratch))),
    );
}

/// `tree`'s nodes with the coordinates `serving` gives their keys (new nodes at their
/// centres), no step taken: what a raised coverage floor serves when the set it grows
/// was refined.
pub(crate) fn carried_over(tree: &Tree, serving: &PointSet) -> Refined {
    let none = RefineOptions { max_steps: 0, ..RefineOptions::default() };
    refine_from(tree, Some(serving), &[], &[], &none)
}

/// A refined candidate and the swap rule's verdict on it.
pub(crate) struct RefinedRound {
    /// The candidate as the next version would serve it.
    pub candidate: PointSet,
    pub report: RefineReport,
    pub decision: SwapDecision,
    /// Mean error over all the batch's samples, of the serving set and the candidate.
    pub mean_error_before: f64,
    pub mean_error_after: f64,
    /// The same over the held-out samples (over all of them without validation).
    pub holdout_error_before: f64,
    pub holdout_error_after: f64,
    pub holdout_samples: usize,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Refines `tree` (the driver's result; `tree_changed`: whether its points differ from
/// the serving set's nodes) warm from `serving` on the batch `samples`, split as the
/// driver split them, with `policy`'s held-out fraction and step count, and applies the swap rule: the candidate replaces the serving set
/// only if it changed and beats it on the held-out samples by more than their noise
/// (without validation: is no worse on all the samples).
pub(crate) fn refined_round(
    tree: &Tree,
    tree_changed: bool,
    serving: &PointSet,
    samples: &[f64],
    policy: &Policy,
    bounds: &Bounds,
    version: u64,
) -> RefinedRound {
    let holdout = policy.holdout;
    let n = tree.dims();
    let error_fn = tree.config().error_fn;
    let (train, held) = if holdout.fraction() > 0.0 {
        holdout.split(samples, n)
    } else {
        (samples.to_vec(), Vec::new())
    };
    let refined = refine_from(tree, Some(serving), &train, &held, &policy.refine_options());
    let candidate = refined.point_set(bounds, version);
    let (mut before_train, mut before_held, mut after_held) = (Vec::new(), Vec::new(), Vec::new());
    set_errors(serving, &train, error_fn, &mut before_train);
    set_errors(serving, &held, error_fn, &mut before_held);
    set_errors(&candidate, &held, error_fn, &mut after_held);
    let after_train = refined.report.train_error_after;
    let count = (samples.len() / n).max(1) as f64;
    let all = |train_mean: f64, held: &[f64]| {
        (train_mean * (train.len() / n) as f64 + held.iter().sum::<f64>()) / count
    };
    let mean_error_before = all(mean(&before_train), &before_held);
    let mean_error_after = all(after_train, &after_held);
    let changed = tree_changed || refined.report.moved > 0;
    let passed = if held.is_empty() {
        mean_error_after <= mean_error_before
    } else {
        compare_paired(&before_held, &after_held).better
    };
    let decision = match (changed, passed) {
        (false, _) => SwapDecision::Unchanged,
        (true, true) => SwapDecision::Swap,
        (true, false) => SwapDecision::Refused,
    };
    let (holdout_error_before, holdout_error_after) = if held.is_empty() {
        (mean_error_before, mean_error_after)
    } else {
        (mean(&before_held), mean(&after_held))
    };
    RefinedRound {
        candidate,
        report: refined.report,
        decision,
        mean_error_before,
        mean_error_after,
        holdout_error_before,
        holdout_error_after,
        holdout_samples: held.len() / n,
    }
}
