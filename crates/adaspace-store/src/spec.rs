//! What a session record holds besides its tree: the session's spec, its adaptation
//! policy and its counters. The server's sessions and the embedded mode's are made of
//! these same types, so a record one of them writes is the other's session as it was.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use adaspace_core::{
    AdaptOptions, Bounds, ErrorFn, HalfLife, Holdout, SpaceError, Split, TreeConfig, UpdateRules,
};

/// When a session adapts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PolicyMode {
    /// Every `adapt_every` recorded samples.
    Auto,
    /// Only on an explicit Adapt call.
    Manual,
    /// Never: the initial uniform tree (or the preset-adapted one) for ever.
    Off,
    /// When the serving set's error on recent samples has risen beyond its noise since
    /// the last adaptation, or its reach collapsed, checked every `min_interval`
    /// recorded samples; at the latest after `max_interval` (`adaspace-session`'s
    /// schedule).
    Scheduled,
}

/// A session's adaptation policy, defaults already resolved.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    pub mode: PolicyMode,
    pub adapt_every: u64,
    /// Recorded samples ignored before the first adaptation (counted over the
    /// session's whole life, which survives restarts).
    pub warmup: u64,
    pub max_iterations: u32,
    /// The share of each adaptation's samples that judges it (the driver's and the
    /// swap's paired test).
    pub holdout: Holdout,
    /// The coverage floor and the expansion mode; validated against the spec.
    pub rules: UpdateRules,
    /// How the tree's nodes expand. Fixed when the tree is built (its snapshot says
    /// which it holds), so a policy change keeps it; validated against the spec with
    /// the rules.
    pub split: Split,
    /// The scheduled mode's bounds, in recorded samples: it checks its signal every
    /// `min_interval` and adapts after `max_interval` whatever the signal says.
    /// Validated ([`Policy::check_schedule`]); kept, unused, in the other modes.
    pub min_interval: u64,
    pub max_interval: u64,
    /// Decayed statistics: past batches weigh `0.5^(age / half-life)` in each update
    /// (`adaspace_core::DecayedHistory`). `None`: every update starts afresh.
    pub decay: Option<HalfLife>,
    /// Refinement steps after each adaptation's driver (`adaspace_core::refine`): the
    /// served set's points move off the lattice towards k-means, each keeping its
    /// node's key. 0: no refinement, the set is the tree's lattice points.
    pub refine_steps: u32,
}

impl Policy {
    /// The thesis's N: samples between adaptations.
    pub const DEFAULT_ADAPT_EVERY: u64 = 10_000;
    /// Tree updates per adaptation when a request leaves it unset: one, the thesis's
    /// schedule, because an agent acting through the set is what a session serves and
    /// up to 10 made trained agents fall (docs/results.md, "When does adapting pay").
    /// Offline fitting (`adaspace adapt --iterations`) keeps its own default of 10.
    pub const DEFAULT_MAX_ITERATIONS: u32 = 1;
    /// Each iteration is a full feed + update + exact error pass; this caps one call.
    pub const MAX_ITERATIONS: u32 = 1000;

    /// The scheduled mode's shortest interval: its noise test needs samples.
    pub const MIN_INTERVAL: u64 = 100;
    /// The longest interval either bound may be.
    pub const MAX_INTERVAL: u64 = 1_000_000_000_000;
    /// `max_interval` when a request leaves it 0: this many times `min_interval`.
    pub const DEFAULT_MAX_INTERVAL_FACTOR: u64 = 100;

    /// The schedule's bounds as a request gives them, 0 meaning the default
    /// (`min_interval`: [`Self::DEFAULT_ADAPT_EVERY`]; `max_interval`: 100 times the
    /// minimum, capped at [`Self::MAX_INTERVAL`]), checked: both in
    /// `[MIN_INTERVAL, MAX_INTERVAL]` and in order.
    pub fn check_schedule(min_interval: u64, max_interval: u64) -> Result<(u64, u64), SpaceError> {
        let min = if min_interval == 0 { Self::DEFAULT_ADAPT_EVERY } else { min_interval };
        let in_range = |field, got| {
            if (Self::MIN_INTERVAL..=Self::MAX_INTERVAL).contains(&got) {
                Ok(got)
            } else {
                Err(SpaceError::Interval {
                    field,
                    got,
                    min: Self::MIN_INTERVAL,
                    max: Self::MAX_INTERVAL,
                })
            }
        };
        let min = in_range("min_interval", min)?;
        let max = match max_interval {
            0 => min.saturating_mul(Self::DEFAULT_MAX_INTERVAL_FACTOR).min(Self::MAX_INTERVAL),
            m => in_range("max_interval", m)?,
        };
        if max < min {
            return Err(SpaceError::IntervalOrder { min_interval: min, max_interval: max });
        }
        Ok((min, max))
    }

    /// Refinement steps a new session takes when a request leaves them unset: measured
    /// in `docs/measurements/session-refinement.md` (the session's rhythm on the
    /// benchmark sets, one update and this many warm-started steps per adaptation): one
    /// step closed as much of the gap to k-means as two or four, at less cost.
    pub const DEFAULT_REFINE_STEPS: u32 = 1;
    /// Each step is one exact nearest-point pass over the adaptation's samples, about
    /// one tree update: this caps what one adaptation may spend on them.
    pub const MAX_REFINE_STEPS: u32 = adaspace_core::refine::RefineOptions::MAX_STEPS;

    /// The refinement's options for this policy's step count.
    pub fn refine_options(&self) -> adaspace_core::refine::RefineOptions {
        adaspace_core::refine::RefineOptions {
            max_steps: self.refine_steps,
            ..adaspace_core::refine::RefineOptions::default()
        }
    }

    pub fn adapt_options(&self, max_iterations: u32) -> AdaptOptions {
        AdaptOptions { max_iterations, holdout: self.holdout }
    }

    /// The default policy of a session of `dims` dims: the split follows the dims
    /// ([`Split::default_for`]).
    pub fn default_for(dims: usize) -> Self {
        Self { split: Split::default_for(dims), ..Self::default() }
    }
}

impl Default for Policy {
    /// The defaults of a session of up to [`Split::FULL_MAX_DIMS`] dims (the 2^n split);
    /// see [`Policy::default_for`].
    fn default() -> Self {
        Self {
            mode: PolicyMode::Auto,
            adapt_every: Self::DEFAULT_ADAPT_EVERY,
            warmup: 0,
            max_iterations: Self::DEFAULT_MAX_ITERATIONS,
            holdout: Holdout::DEFAULT,
            rules: UpdateRules::default(),
            split: Split::Full,
            min_interval: Self::DEFAULT_ADAPT_EVERY,
            max_interval: Self::DEFAULT_ADAPT_EVERY * Self::DEFAULT_MAX_INTERVAL_FACTOR,
            decay: None,
            refine_steps: Self::DEFAULT_REFINE_STEPS,
        }
    }
}

/// What a session is; fixed at creation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionSpec {
    pub bounds: Bounds,
    pub size: usize,
    pub error_fn: ErrorFn,
    pub max_depth: u32,
    /// Empty when the client chose none.
    pub name: String,
    /// Idle seconds after which the server deletes the session; 0 = never. Resolved at
    /// creation (the request's, else the server's default) and kept in the record.
    pub idle_ttl_secs: u64,
}

impl SessionSpec {
    pub fn dims(&self) -> usize {
        self.bounds.dims()
    }

    pub fn tree_config(&self) -> TreeConfig {
        TreeConfig {
            dims: self.dims(),
            size: self.size,
            error_fn: self.error_fn,
            max_depth: self.max_depth,
        }
    }
}

/// The counters of a session, as persisted and reported. Mean errors are 0 until the
/// first adaptation with samples.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Counters {
    pub queries: u64,
    pub recorded_samples: u64,
    pub adaptations: u64,
    pub swaps: u64,
    pub refused_swaps: u64,
    pub last_mean_error: f64,
    pub best_mean_error: f64,
    /// Unix milliseconds, 0 = never swapped.
    pub last_swap_at_ms: u64,
}

/// [`Counters`] as a live session updates them: one relaxed atomic each, so the hot path
/// counts without a lock (the server's sessions and the embedded mode both hold one).
#[derive(Debug, Default)]
pub struct LiveCounters {
    pub queries: AtomicU64,
    pub recorded: AtomicU64,
    pub adaptations: AtomicU64,
    pub swaps: AtomicU64,
    pub refused: AtomicU64,
    /// `f64` bits.
    pub last_me: AtomicU64,
    /// `f64` bits.
    pub best_me: AtomicU64,
    pub last_swap_ms: AtomicU64,
    /// Failed writes of the session's file since this process restored, opened or
    /// created it; not persisted (a count of what the disk refused cannot rely on it).
    pub persist_failures: AtomicU64,
}

impl LiveCounters {
    pub fn from_counters(c: &Counters) -> Self {
        Self {
            queries: c.queries.into(),
            recorded: c.recorded_samples.into(),
            adaptations: c.adaptations.into(),
            swaps: c.swaps.into(),
            refused: c.refused_swaps.into(),
            last_me: c.last_mean_error.to_bits().into(),
            best_me: c.best_mean_error.to_bits().into(),
            last_swap_ms: c.last_swap_at_ms.into(),
            persist_failures: 0.into(),
        }
    }

    /// What a snapshot persists (everything but `persist_failures`).
    pub fn counters(&self) -> Counters {
        let r = Ordering::Relaxed;
        Counters {
            queries: self.queries.load(r),
            recorded_samples: self.recorded.load(r),
            adaptations: self.adaptations.load(r),
            swaps: self.swaps.load(r),
            refused_swaps: self.refused.load(r),
            last_mean_error: f64::from_bits(self.last_me.load(r)),
            best_mean_error: f64::from_bits(self.best_me.load(r)),
            last_swap_at_ms: self.last_swap_ms.load(r),
        }
    }
}

#[cfg(test)]
mod live_counters_tests {
    use super::*;

    #[test]
    fn schedule_intervals_out_of_range_or_out_of_order_are_refused_naming_the_limit() {
        assert_eq!(Policy::check_schedule(0, 0), Ok((10_000, 1_000_000)));
        assert_eq!(Policy::check_schedule(500, 0), Ok((500, 50_000)));
        assert_eq!(Policy::check_schedule(100, 100), Ok((100, 100)));
        let cases = [
            (99, 0, "min_interval must be in 100..=1000000000000 samples, got 99"),
            (0, 99, "max_interval must be in 100..=1000000000000 samples, got 99"),
            (
                2_000_000_000_000,
                0,
                "min_interval must be in 100..=1000000000000 samples, got 2000000000000",
            ),
            (
                0,
                u64::MAX,
                "max_interval must be in 100..=1000000000000 samples, got 18446744073709551615",
            ),
            (5_000, 4_000, "max_interval = 4000 must not be below min_interval = 5000"),
            // The default minimum is above an explicit maximum below it.
            (0, 5_000, "max_interval = 5000 must not be below min_interval = 10000"),
        ];
        for (min, max, message) in cases {
            assert_eq!(Policy::check_schedule(min, max).unwrap_err().to_string(), message);
        }
        // A large minimum's default maximum is capped at the limit.
        assert_eq!(
            Policy::check_schedule(Policy::MAX_INTERVAL, 0),
            Ok((Policy::MAX_INTERVAL, Policy::MAX_INTERVAL))
        );
    }

    #[test]
    fn live_counters_round_trip_what_is_persisted() {
        let c = Counters {
            queries: 1,
            recorded_samples: 2,
            adaptations: 3,
            swaps: 4,
            refused_swaps: 5,
            last_mean_error: 0.25,
            best_mean_error: 0.125,
            last_swap_at_ms: 6,
        };
        let live = LiveCounters::from_counters(&c);
        live.persist_failures.fetch_add(1, Ordering::Relaxed);
        assert_eq!(live.counters(), c);
    }
}
