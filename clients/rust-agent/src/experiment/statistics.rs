//! What the two runs of a cell say: per-seed adaptive/uniform ratios, and over seeds the
//! mean with a 95% confidence interval from Student's t, per (size, K ratio) cell and
//! for the thesis's size claim (adaptive at s against uniform at ≥ 8·s).

use statrs::distribution::{ContinuousCDF, StudentsT};

use super::protocol::RunResult;

pub(super) fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// Adaptive/uniform ratios of one seed, for one per-step series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ratios {
    /// Over all steps from the first adaptation on.
    pub average: f64,
    /// Best over the windows between adaptations.
    pub best: f64,
}

/// Ratios of `adaptive` to `uniform` (equal-length per-step series) from the first of
/// `adapt_steps` on; `higher_is_better` picks what "best" means. NaN without adaptations.
pub fn ratios(
    uniform: &[f64],
    adaptive: &[f64],
    adapt_steps: &[usize],
    higher_is_better: bool,
) -> Ratios {
    let t = uniform.len().min(adaptive.len());
    let Some(&first) = adapt_steps.first().filter(|&&s| s < t) else {
        return Ratios { average: f64::NAN, best: f64::NAN };
    };
    let average = mean(&adaptive[first..t]) / mean(&uniform[first..t]);
    let mut bounds: Vec<usize> = adapt_steps.iter().copied().filter(|&s| s < t).collect();
    bounds.push(t);
    let mut best = f64::NAN;
    for w in bounds.windows(2) {
        let r = mean(&adaptive[w[0]..w[1]]) / mean(&uniform[w[0]..w[1]]);
        if !r.is_finite() {
            continue;
        }
        if best.is_nan() || (higher_is_better && r > best) || (!higher_is_better && r < best) {
            best = r;
        }
    }
    Ratios { average, best }
}

/// Two-sided 95% quantile of Student's t with `df` degrees of freedom (NaN for none).
pub fn t_quantile_975(df: usize) -> f64 {
    if df == 0 {
        return f64::NAN;
    }
    StudentsT::new(0.0, 1.0, df as f64).map_or(f64::NAN, |t| t.inverse_cdf(0.975))
}

/// Mean and 95% CI half-width (`None` below two finite values) of `xs`, NaNs dropped.
pub fn mean_ci(xs: &[f64]) -> (f64, Option<f64>) {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let m = mean(&v);
    if v.len() < 2 {
        return (m, None);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
    (m, Some(t_quantile_975(v.len() - 1) * (var / v.len() as f64).sqrt()))
}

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

#[cfg(test)]
mod tests {
    use super::*;

    /// R's `qt(0.975, df)` to its printed 15 digits.
    const QT_975: [(usize, f64); 5] = [
        (1, 12.7062047361747),
        (2, 4.30265272974946),
        (4, 2.77644510519779),
        (10, 2.22813885198627),
        (1000, 1.96233908082641),
    ];

    #[test]
    fn t_quantiles_match_the_table_values() {
        // The printed tables (3 decimals) this replaced, and their source to 1e-12.
        for (df, table) in [(1, 12.706), (2, 4.303), (4, 2.776), (10, 2.228), (1000, 1.962)] {
            assert!((t_quantile_975(df) - table).abs() < 5e-4, "df {df}: {}", t_quantile_975(df));
        }
        for (df, want) in QT_975 {
            let got = t_quantile_975(df);
            assert!((got - want).abs() < 1e-12 * want, "df {df}: {got} vs {want}");
        }
        assert!(t_quantile_975(0).is_nan());
    }

    #[test]
    fn mean_ci_uses_the_t_interval_and_none_for_one_value() {
        let (m, ci) = mean_ci(&[1.0, 3.0]);
        assert_eq!(m, 2.0);
        // s = √2, n = 2: t(1) · √2/√2.
        assert!((ci.unwrap() - QT_975[0].1).abs() < 1e-9);
        assert_eq!(mean_ci(&[5.0]), (5.0, None));
        let (m, ci) = mean_ci(&[4.0, f64::NAN]);
        assert_eq!((m, ci), (4.0, None));
    }

    #[test]
    fn ratios_start_at_the_first_adaptation_and_pick_the_best_window() {
        let uniform = [1.0, 1.0, 2.0, 2.0, 2.0, 2.0];
        let adaptive = [9.0, 9.0, 1.0, 1.0, 3.0, 3.0];
        // Windows [2, 4) and [4, 6): ratios 0.5 and 1.5; overall 8/8.
        let up = ratios(&uniform, &adaptive, &[2, 4], true);
        assert_eq!(up, Ratios { average: 1.0, best: 1.5 });
        let down = ratios(&uniform, &adaptive, &[2, 4], false);
        assert_eq!(down.best, 0.5);
        assert!(ratios(&uniform, &adaptive, &[], true).average.is_nan());
    }
}
