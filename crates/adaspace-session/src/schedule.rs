//! The scheduled mode: adapt when the serving set has gone stale, and not otherwise.
//!
//! A fixed interval adapts every `adapt_every` samples whether or not the actor moved:
//! late in training nearly every adaptation is wasted. The schedule asks the serving
//! set's own figures instead. At every adaptation it notes the serving set's mean
//! error on the held-out samples and its standard error (the baseline). Every
//! `min_interval` recorded samples after that it measures the serving set on the
//! newest samples buffered (the last [`CHECK_ROWS`]: under drift the error grows with
//! the time since the adaptation, and a mean over every sample since would dilute the
//! rise with those right after it), and adapts when
//! - that error has risen beyond its noise: by more than [`ERROR_RISE_Z`] standard
//!   errors of the difference of the two means (`error_rose`), or
//! - the reach (median distance to the K-th action over recent queries) fell below
//!   [`REACH_COLLAPSE`] of what it was at the first check after the adaptation: the
//!   actor's proto-actions moved into a region the set covers too densely for its
//!   K nearest to span what a critic needs (`reach_collapsed`), or
//! - `max_interval` samples were recorded since the last adaptation (`max_interval`),
//! - or there is no baseline yet: the first check of a new or restored session adapts
//!   (`no_baseline`),
//! - or the last adaptation swapped in a set with at most half its predecessor's
//!   held-out error ([`CONVERGING_GAIN`]): a set that gained that much may not be done
//!   converging (from the uniform tree, each update moves a region by one level), so
//!   the schedule adapts again until an adaptation gains less (`converging`),
//!
//! and otherwise skips (`stable`), checking again `min_interval` samples later. The
//! decisions are counted, not persisted: a restarted session checks afresh, its first
//! check comparing against the baseline of its first adaptation.

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};

/// How many standard errors the serving set's error must rise by before the schedule
/// adapts. Stricter than the swap test's 2: a check runs every `min_interval` samples
/// on a stationary stream too, and each false alarm costs an adaptation; at 3 a check
/// fires by chance about once in 700 (one-sided normal).
pub const ERROR_RISE_Z: f64 = 3.0;

/// The newest buffered samples a check measures, so a check costs the same however
/// many samples wait.
pub const CHECK_ROWS: usize = 4096;

/// A swap that brought the held-out error below this fraction of the serving set's
/// leaves the set `converging`: the next check adapts again. From the uniform tree each
/// update moves a region by one level, and the first swaps cut the error several-fold;
/// a swap that follows a drifting actor gains 10-30% (the drift benchmark), and an
/// adaptation right after it, on the few samples of one `min_interval`, is mostly
/// refused: it spent a third to a half of the schedule's adaptations on drifting
/// streams and bought nothing the error-rise test would not.
pub const CONVERGING_GAIN: f64 = 0.5;

/// The reach below this fraction of its value after the last adaptation has collapsed.
pub const REACH_COLLAPSE: f64 = 0.5;

/// Why the last adaptation ran, or why the last check skipped one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ScheduleDecision {
    /// No adaptation or check yet in this process.
    None = 0,
    /// The `auto` mode's fixed interval came round.
    Interval = 1,
    /// An explicit adaptation (Adapt, `adapt()`).
    Manual = 2,
    /// Scheduled: the serving set's error rose beyond its noise.
    ErrorRose = 3,
    /// Scheduled: the reach collapsed.
    ReachCollapsed = 4,
    /// Scheduled: `max_interval` samples since the last adaptation.
    MaxInterval = 5,
    /// Scheduled: the check found the set as good as at the last adaptation: skipped.
    Stable = 6,
    /// Scheduled: no adaptation yet in this process to compare with (a new or
    /// restored session): the first check adapts.
    NoBaseline = 7,
    /// Scheduled: the last adaptation swapped in a set better than the one before it
    /// by more than its noise, so the set is still converging: the next check adapts.
    Converging = 8,
}

impl ScheduleDecision {
    /// Every decision a host can hear ([`crate::Host::decided`]): all but `None`.
    pub const ALL: [Self; 8] = [
        Self::Interval,
        Self::Manual,
        Self::ErrorRose,
        Self::ReachCollapsed,
        Self::MaxInterval,
        Self::Stable,
        Self::NoBaseline,
        Self::Converging,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Interval => "interval",
            Self::Manual => "manual",
            Self::ErrorRose => "error_rose",
            Self::ReachCollapsed => "reach_collapsed",
            Self::MaxInterval => "max_interval",
            Self::Stable => "stable",
            Self::NoBaseline => "no_baseline",
            Self::Converging => "converging",
        }
    }

    /// Whether this decision ran an adaptation.
    pub fn adapts(self) -> bool {
        !matches!(self, Self::None | Self::Stable)
    }

    fn from_u8(v: u8) -> Self {
        match v {
            1 => Self::Interval,
            2 => Self::Manual,
            3 => Self::ErrorRose,
            4 => Self::ReachCollapsed,
            5 => Self::MaxInterval,
            6 => Self::Stable,
            7 => Self::NoBaseline,
            8 => Self::Converging,
            _ => Self::None,
        }
    }
}

/// What the schedule reports: the last decision, the checks that skipped, and the last
/// check's error rise in standard errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduleView {
    pub last_decision: ScheduleDecision,
    pub skipped: u64,
    /// `(error now - baseline) / noise` at the last check; 0 before the first.
    pub error_rise: f64,
}

/// The schedule's live figures, shared by the adapter (the one writer) and stats readers.
#[derive(Debug, Default)]
pub(crate) struct ScheduleStats {
    decision: AtomicU8,
    skipped: AtomicU64,
    /// `f64` bits.
    error_rise: AtomicU64,
    /// The recorded-sample count since the last adaptation at the last skipped check:
    /// the next check is `min_interval` later.
    pub(crate) checked_at: AtomicU64,
}

impl ScheduleStats {
    pub(crate) fn view(&self) -> ScheduleView {
        let r = Ordering::Relaxed;
        ScheduleView {
            last_decision: ScheduleDecision::from_u8(self.decision.load(r)),
            skipped: self.skipped.load(r),
            error_rise: f64::from_bits(self.error_rise.load(r)),
        }
    }

    pub(crate) fn note(&self, decision: ScheduleDecision) {
        self.decision.store(decision as u8, Ordering::Relaxed);
        if decision == ScheduleDecision::Stable {
            self.skipped.fetch_add(1, Ordering::Relaxed);
        }
    }

    pub(crate) fn note_rise(&self, rise: f64) {
        self.error_rise.store(rise.to_bits(), Ordering::Relaxed);
    }
}

/// The serving set's figures at the last adaptation, which later checks compare with.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Baseline {
    /// Mean and standard error of the serving set's per-sample error.
    pub(crate) mean: f64,
    pub(crate) standard_error: f64,
    /// The reach at the first check after the adaptation (`None` until then: right
    /// after a swap the window still holds the old set's distances).
    pub(crate) reach: Option<f64>,
}

/// Mean and standard error of the mean of `errors` (an infinite error below 2).
pub(crate) fn mean_and_standard_error(errors: &[f64]) -> (f64, f64) {
    let n = errors.len();
    if n == 0 {
        return (0.0, f64::INFINITY);
    }
    let mean = errors.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::INFINITY);
    }
    let ss: f64 = errors.iter().map(|e| (e - mean) * (e - mean)).sum();
    (mean, (ss / (n - 1) as f64).sqrt() / (n as f64).sqrt())
}

/// The error rise of a check in standard errors of the difference: `(now - then) /
/// sqrt(se_then^2 + se_now^2)`; 0 when either side has no noise estimate.
pub(crate) fn error_rise(then: &Baseline, mean_now: f64, se_now: f64) -> f64 {
    let noise = (then.standard_error * then.standard_error + se_now * se_now).sqrt();
    if noise.is_finite() && noise > 0.0 {
        (mean_now - then.mean) / noise
    } else if noise == 0.0 && mean_now > then.mean {
        // Errors without spread (every sample at the same distance) that rose.
        f64::INFINITY
    } else {
        0.0
    }
}

/// Whether a swap from held-out error `before` to `after` leaves the set still
/// converging: it at least halved the error ([`CONVERGING_GAIN`]).
pub(crate) fn still_converging(before: f64, after: f64) -> bool {
    after < CONVERGING_GAIN * before
}

/// The scheduled decision at a check, given the samples since the last adaptation, the
/// check's error rise and the reach now and at the baseline.
pub(crate) fn decide(
    since: u64,
    max_interval: u64,
    converging: bool,
    rise: f64,
    reach_now: f64,
    reach_then: Option<f64>,
) -> ScheduleDecision {
    if since >= max_interval {
        ScheduleDecision::MaxInterval
    } else if converging {
        ScheduleDecision::Converging
    } else if rise > ERROR_RISE_Z {
        ScheduleDecision::ErrorRose
    } else if reach_then.is_some_and(|r| r > 0.0 && reach_now < REACH_COLLAPSE * r) {
        ScheduleDecision::ReachCollapsed
    } else {
        ScheduleDecision::Stable
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_adapts_on_a_risen_error_a_collapsed_reach_or_the_maximum_only() {
        use ScheduleDecision::*;
        assert_eq!(decide(5_000, 100_000, false, 1.0, 0.2, Some(0.2)), Stable);
        assert_eq!(decide(5_000, 100_000, false, 3.5, 0.2, Some(0.2)), ErrorRose);
        // Exactly at the threshold is still noise.
        assert_eq!(decide(5_000, 100_000, false, ERROR_RISE_Z, 0.2, Some(0.2)), Stable);
        assert_eq!(decide(5_000, 100_000, false, 0.0, 0.09, Some(0.2)), ReachCollapsed);
        assert_eq!(decide(5_000, 100_000, false, 0.0, 0.11, Some(0.2)), Stable);
        // No reach noted yet: reach cannot have collapsed.
        assert_eq!(decide(5_000, 100_000, false, 0.0, 0.01, Option::None), Stable);
        assert_eq!(decide(100_000, 100_000, false, 0.0, 0.2, Some(0.2)), MaxInterval);
        assert_eq!(decide(5_000, 100_000, true, 0.0, 0.2, Some(0.2)), Converging);
        assert_eq!(decide(100_000, 100_000, true, 0.0, 0.2, Some(0.2)), MaxInterval);
        assert!(ErrorRose.adapts() && MaxInterval.adapts() && Manual.adapts());
        assert!(!Stable.adapts() && !None.adapts());
        let all = [
            None,
            Interval,
            Manual,
            ErrorRose,
            ReachCollapsed,
            MaxInterval,
            Stable,
            NoBaseline,
            Converging,
        ];
        for d in all {
            assert_eq!(ScheduleDecision::from_u8(d as u8), d);
        }
    }

    #[test]
    fn only_a_swap_that_halved_the_error_leaves_the_set_converging() {
        assert!(still_converging(1.0, 0.4));
        assert!(!still_converging(1.0, 0.5));
        assert!(!still_converging(1.0, 0.8));
        // No error measured (no held-out samples): nothing to go on.
        assert!(!still_converging(0.0, 0.0));
    }

    #[test]
    fn the_error_rise_is_counted_in_standard_errors_of_the_difference() {
        let then = Baseline { mean: 1.0, standard_error: 0.03, reach: None };
        assert!((error_rise(&then, 1.2, 0.04) - 4.0).abs() < 1e-12);
        assert!((error_rise(&then, 0.9, 0.04) + 2.0).abs() < 1e-12);
        let exact = Baseline { mean: 1.0, standard_error: 0.0, reach: None };
        assert_eq!(error_rise(&exact, 1.5, 0.0), f64::INFINITY);
        assert_eq!(error_rise(&exact, 1.0, 0.0), 0.0);
        let unknown = Baseline { mean: 1.0, standard_error: f64::INFINITY, reach: None };
        assert_eq!(error_rise(&unknown, 9.0, 0.1), 0.0);
        let (m, se) = mean_and_standard_error(&[1.0, 3.0]);
        assert_eq!((m, se), (2.0, 2f64.sqrt() / 2f64.sqrt()));
        assert_eq!(mean_and_standard_error(&[2.0]).1, f64::INFINITY);
    }
}
