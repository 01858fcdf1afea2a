//! The experiment's statistics on plain numbers: per-step series into adaptive/uniform
//! ratios, and over seeds the mean with a 95% confidence interval from Student's t (on
//! the ratios, or on their logs). It knows nothing of runs or cells (`summary.rs`
//! applies it to those), so the protocol that produces the runs can use it too.

use statrs::distribution::{ContinuousCDF, StudentsT};

pub fn mean(xs: &[f64]) -> f64 {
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

/// The geometric mean of the positive ratios in `xs` and its 95% CI, computed on the log
/// scale (Student's t on the logs, then back): a ratio's interval is asymmetric and
/// never reaches zero, where a t interval on the ratios themselves can go negative.
/// `None` below two usable values.
pub fn geometric_ci(xs: &[f64]) -> (f64, Option<(f64, f64)>) {
    let logs: Vec<f64> = xs.iter().filter(|x| x.is_finite() && **x > 0.0).map(|x| x.ln()).collect();
    let (m, ci) = mean_ci(&logs);
    (m.exp(), ci.map(|h| ((m - h).exp(), (m + h).exp())))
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
    fn the_geometric_interval_is_computed_on_the_logs() {
        // Ratios 0.5 and 2: logs ±ln 2, mean 0, so the centre is 1 and the interval
        // exp(±t(1)·ln 2) is symmetric in log space, not around the arithmetic 1.25.
        let (g, ci) = geometric_ci(&[0.5, 2.0]);
        assert!((g - 1.0).abs() < 1e-12);
        let (lo, hi) = ci.unwrap();
        let h = QT_975[0].1 * std::f64::consts::LN_2;
        assert!((lo - (-h).exp()).abs() < 1e-9 && (hi - h.exp()).abs() < 1e-9, "{lo} {hi}");
        assert!(lo > 0.0 && (lo * hi - 1.0).abs() < 1e-9);
        // A wide spread that takes the arithmetic interval below zero stays positive.
        let spread = [0.05, 0.9, 3.0];
        let (m, h) = mean_ci(&spread);
        assert!(m - h.unwrap() < 0.0);
        assert!(geometric_ci(&spread).1.unwrap().0 > 0.0);
        // Non-positive or NaN ratios have no logarithm and are left out.
        assert_eq!(geometric_ci(&[2.0, 0.0, f64::NAN]), (2.0, None));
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
