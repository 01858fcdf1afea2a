//! The runs of an experiment summarised: per (size, K ratio) cell the mean over seeds
//! of every metric with its 95% CI (the rows of results.csv), and the thesis's size claim
//! (adaptive at s against uniform at ≥ 8·s). Built on `statistics.rs` and the runs
//! `protocol.rs` produces; neither of those imports this.

use super::protocol::RunResult;
use super::statistics::{geometric_ci, mean, mean_ci};

/// One row of the results table: a (size, K ratio) cell over seeds.
#[derive(Debug, Clone)]
pub struct CellSummary {
    pub size: u64,
    pub points: usize,
    pub k_ratio: f64,
    pub k: usize,
    pub seeds: usize,
    /// (name, mean, CI half-width) in [`CellSummary::METRICS`] order.
    pub values: Vec<(&'static str, f64, Option<f64>)>,
}

impl CellSummary {
    pub const METRICS: [&'static str; 8] = [
        "uniform_reward",
        "adaptive_reward",
        "uniform_abs_theta",
        "adaptive_abs_theta",
        "reward_ratio_avg",
        "reward_ratio_best",
        "abs_theta_ratio_avg",
        "abs_theta_ratio_best",
    ];

    fn from_runs(runs: &[&RunResult]) -> Self {
        let col = |f: &dyn Fn(&RunResult) -> f64| runs.iter().map(|r| f(r)).collect::<Vec<_>>();
        let series: [Vec<f64>; 8] = [
            col(&|r| mean(&r.uniform.rewards)),
            col(&|r| mean(&r.adaptive.rewards)),
            col(&|r| mean(&r.uniform.tilts)),
            col(&|r| mean(&r.adaptive.tilts)),
            col(&|r| r.reward.average),
            col(&|r| r.reward.best),
            col(&|r| r.tilt.average),
            col(&|r| r.tilt.best),
        ];
        let first = runs[0];
        Self {
            size: first.size,
            points: first.points,
            k_ratio: first.k_ratio,
            k: first.k,
            seeds: runs.len(),
            values: Self::METRICS
                .iter()
                .zip(series.iter())
                .map(|(name, xs)| {
                    let (m, ci) = mean_ci(xs);
                    (*name, m, ci)
                })
                .collect(),
        }
    }

    /// One summary per (size, K ratio) of the grid that has runs, in grid order.
    pub(super) fn grid(sizes: &[u64], k_ratios: &[f64], runs: &[RunResult]) -> Vec<Self> {
        let mut cells = Vec::new();
        for &size in sizes {
            for &k_ratio in k_ratios {
                let cell: Vec<&RunResult> =
                    runs.iter().filter(|r| r.size == size && r.k_ratio == k_ratio).collect();
                if !cell.is_empty() {
                    cells.push(Self::from_runs(&cell));
                }
            }
        }
        cells
    }

    pub fn get(&self, name: &str) -> Option<(f64, Option<f64>)> {
        self.values.iter().find(|v| v.0 == name).map(|v| (v.1, v.2))
    }
}

/// The thesis's size claim, per K ratio: adaptive at `size` against uniform at the
/// smallest grid size with at least 8× the points.
#[derive(Debug, Clone)]
pub struct SizeComparison {
    pub k_ratio: f64,
    pub size: u64,
    pub points: usize,
    pub larger_size: u64,
    pub larger_points: usize,
    /// Per seed: adaptive mean |θ| at `size` over uniform mean |θ| at `larger_size`,
    /// both over the steps from the adaptive run's first adaptation on; mean and 95% CI.
    pub ratio: f64,
    pub ratio_ci95: Option<f64>,
    pub seeds: usize,
}

/// Every (K ratio, size) of `runs` that has an 8×-larger uniform cell with the same seeds.
pub fn size_comparisons(runs: &[RunResult]) -> Vec<SizeComparison> {
    let mut out = Vec::new();
    let mut keys: Vec<(f64, u64, usize)> =
        runs.iter().map(|r| (r.k_ratio, r.size, r.points)).collect();
    keys.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
    keys.dedup();
    for &(k_ratio, size, points) in &keys {
        let Some(&(_, larger_size, larger_points)) =
            keys.iter().find(|c| c.0 == k_ratio && c.2 >= 8 * points)
        else {
            continue;
        };
        let per_seed: Vec<f64> = runs
            .iter()
            .filter(|r| r.k_ratio == k_ratio && r.size == size)
            .filter_map(|small| {
                let big = runs.iter().find(|r| {
                    r.k_ratio == k_ratio && r.size == larger_size && r.seed == small.seed
                })?;
                let first = *small.adapt_steps().first()?;
                let t = small.adaptive.tilts.len().min(big.uniform.tilts.len());
                (first < t).then(|| {
                    mean(&small.adaptive.tilts[first..t]) / mean(&big.uniform.tilts[first..t])
                })
            })
            .collect();
        if per_seed.is_empty() {
            continue;
        }
        let (ratio, ratio_ci95) = mean_ci(&per_seed);
        out.push(SizeComparison {
            k_ratio,
            size,
            points,
            larger_size,
            larger_points,
            ratio,
            ratio_ci95,
            seeds: per_seed.len(),
        });
    }
    out
}

/// One run's average ratios (after the first adaptation): what `ratio_vs_size` is drawn
/// from, out of a fresh run or back from its `runs.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRatios {
    pub points: usize,
    pub k_ratio: f64,
    pub abs_theta_ratio_avg: f64,
    pub reward_ratio_avg: f64,
}

impl From<&RunResult> for RunRatios {
    fn from(r: &RunResult) -> Self {
        Self {
            points: r.points,
            k_ratio: r.k_ratio,
            abs_theta_ratio_avg: r.tilt.average,
            reward_ratio_avg: r.reward.average,
        }
    }
}

/// A (points, K ratio) cell's ratios over seeds on the log scale: the geometric mean and
/// its 95% CI ([`geometric_ci`]), as the README's tables report them.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRatioCell {
    pub points: usize,
    pub k_ratio: f64,
    pub seeds: usize,
    pub abs_theta: (f64, Option<(f64, f64)>),
    pub reward: (f64, Option<(f64, f64)>),
}

/// The cells of `runs`, ordered by points then K ratio.
pub fn log_ratio_cells(runs: &[RunRatios]) -> Vec<LogRatioCell> {
    let mut keys: Vec<(usize, f64)> = runs.iter().map(|r| (r.points, r.k_ratio)).collect();
    keys.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    keys.dedup();
    keys.into_iter()
        .map(|(points, k_ratio)| {
            let cell: Vec<&RunRatios> =
                runs.iter().filter(|r| r.points == points && r.k_ratio == k_ratio).collect();
            let col = |f: fn(&RunRatios) -> f64| cell.iter().map(|r| f(r)).collect::<Vec<_>>();
            LogRatioCell {
                points,
                k_ratio,
                seeds: cell.len(),
                abs_theta: geometric_ci(&col(|r| r.abs_theta_ratio_avg)),
                reward: geometric_ci(&col(|r| r.reward_ratio_avg)),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_cells_group_the_seeds_and_stay_positive() {
        let run = |points, tilt| RunRatios {
            points,
            k_ratio: 0.1,
            abs_theta_ratio_avg: tilt,
            reward_ratio_avg: 1.0,
        };
        // A spread like the one that drew an interval from -42 to 51 on the plain scale.
        let runs = [run(63, 0.2), run(31, 0.05), run(31, 9.0), run(31, 0.6)];
        let cells = log_ratio_cells(&runs);
        assert_eq!(
            cells.iter().map(|c| (c.points, c.seeds)).collect::<Vec<_>>(),
            [(31, 3), (63, 1)]
        );
        let (g, ci) = cells[0].abs_theta;
        assert!((g - (0.05f64 * 9.0 * 0.6).cbrt()).abs() < 1e-12, "{g}");
        let (lo, hi) = ci.unwrap();
        assert!(lo > 0.0 && lo < g && g < hi, "{lo} {g} {hi}");
        assert!((cells[1].abs_theta.0 - 0.2).abs() < 1e-12 && cells[1].abs_theta.1.is_none());
    }
}
