//! The swap rule and its bookkeeping, which the [`crate::Adapter`] applies: whether a
//! driver run replaces the serving set, the running best error, and how many points a
//! swap pruned and added. Pure functions of the driver's report and two point sets.

use std::collections::HashSet;

use adaspace_core::{AdaptRun, PointSet, StopReason};

/// Whether a driver run's result replaces the current set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SwapDecision {
    Swap,
    NoSamples,
    Unchanged,
    /// Updates changed the shape, but no shape was better than the serving set: on the
    /// held-out samples by more than their noise, or (without validation) on the
    /// samples.
    Refused,
}

/// The swap rule. The driver starts from the serving set's tree and returns to it unless
/// a shape passes its paired test, so a changed tree has passed; the caller checks the
/// test's verdict again, because serving a worse set is the one thing it must never do.
pub fn decide_swap(run: &AdaptRun) -> SwapDecision {
    let outcome = &run.outcome;
    let passed = match run.holdout.comparison {
        Some(test) => test.better,
        None => outcome.final_mean_error <= outcome.initial_mean_error,
    };
    if outcome.samples == 0 {
        SwapDecision::NoSamples
    } else if outcome.stop == StopReason::NotBetter || (outcome.changed && !passed) {
        SwapDecision::Refused
    } else if !outcome.changed {
        SwapDecision::Unchanged
    } else {
        SwapDecision::Swap
    }
}

/// The running minimum of a session's mean error, where the first measurement replaces
/// the 0 placeholder (`measurements` counts this one).
pub fn best_mean_error(previous: f64, measurements: u64, me: f64) -> f64 {
    if measurements <= 1 || me < previous {
        me
    } else {
        previous
    }
}

/// Points (by key) of `old` missing from `new`, and the other way round: a swap's
/// `pruned` and `expanded`.
pub fn key_diff(old: &PointSet, new: &PointSet) -> (u64, u64) {
    let old_keys: HashSet<u64> = old.keys().iter().copied().collect();
    let new_keys: HashSet<u64> = new.keys().iter().copied().collect();
    (old_keys.difference(&new_keys).count() as u64, new_keys.difference(&old_keys).count() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use adaspace_core::{
        compare_paired, AdaptOutcome, Bounds, ErrorFn, HoldoutReport, Limits, Tree, TreeConfig,
    };

    fn run(
        samples: usize,
        changed: bool,
        stop: StopReason,
        held: Option<(&[f64], &[f64])>,
    ) -> AdaptRun {
        let (before, after) = (0.2, if changed { 0.1 } else { 0.2 });
        AdaptRun {
            outcome: AdaptOutcome {
                samples,
                initial_size: 3,
                initial_mean_error: before,
                final_mean_error: after,
                final_size: 3,
                best_iteration: 1,
                iterations: Vec::new(),
                stop,
                changed,
            },
            holdout: HoldoutReport {
                fraction: if held.is_some() { 0.2 } else { 0.0 },
                samples: held.map_or(0, |(b, _)| b.len()),
                error_before: 0.0,
                error_after: 0.0,
                comparison: held.map(|(b, a)| compare_paired(b, a)),
            },
        }
    }

    #[test]
    fn swaps_only_a_changed_set_that_passed_the_paired_test() {
        use StopReason::*;
        let better: (&[f64], &[f64]) = (&[0.3, 0.2, 0.25, 0.3], &[0.1, 0.05, 0.1, 0.12]);
        let noise: (&[f64], &[f64]) = (&[0.3, 0.2, 0.25, 0.3], &[0.2, 0.3, 0.2, 0.31]);
        assert_eq!(decide_swap(&run(0, false, NoSamples, None)), SwapDecision::NoSamples);
        assert_eq!(decide_swap(&run(10, false, Unchanged, None)), SwapDecision::Unchanged);
        assert_eq!(decide_swap(&run(10, true, Unchanged, None)), SwapDecision::Swap);
        assert_eq!(decide_swap(&run(10, true, MaxIterations, Some(better))), SwapDecision::Swap);
        // The driver went back to the start: updates changed the shape, none was better.
        assert_eq!(decide_swap(&run(10, false, NotBetter, Some(noise))), SwapDecision::Refused);
        // A changed tree whose test failed is refused even if the driver kept it.
        assert_eq!(decide_swap(&run(10, true, MaxIterations, Some(noise))), SwapDecision::Refused);
        let mut worse = run(10, true, Unchanged, None);
        worse.outcome.final_mean_error = 0.3;
        assert_eq!(decide_swap(&worse), SwapDecision::Refused);
    }

    #[test]
    fn best_error_starts_at_the_first_measurement() {
        assert_eq!(best_mean_error(0.0, 1, 0.4), 0.4);
        assert_eq!(best_mean_error(0.4, 2, 0.5), 0.4);
        assert_eq!(best_mean_error(0.4, 3, 0.1), 0.1);
    }

    #[test]
    fn key_diff_counts_points_gone_and_points_new() {
        let l = Limits::default();
        let cfg = TreeConfig { dims: 1, size: 7, error_fn: ErrorFn::Square, max_depth: 10 };
        let mut tree = Tree::new(cfg, &l).unwrap();
        let bounds = Bounds::new(vec![0.0], vec![1.0], &l).unwrap();
        let before = PointSet::from_tree(&tree, &bounds, 1);
        assert_eq!(key_diff(&before, &before), (0, 0));
        // Samples piled at one end move points there.
        let samples: Vec<f64> = (0..400).map(|i| 0.9 + 0.1 * (i as f64 / 400.0)).collect();
        let options =
            adaspace_core::AdaptOptions { max_iterations: 3, holdout: adaspace_core::Holdout::OFF };
        adaspace_core::adapt_with(&mut tree, &samples, &options);
        let after = PointSet::from_tree(&tree, &bounds, 2);
        let (pruned, expanded) = key_diff(&before, &after);
        assert!(pruned > 0 && expanded > 0, "{pruned} {expanded}");
        assert_eq!(key_diff(&after, &before), (expanded, pruned));
    }
}
