//! Statistics of the multi-cart-pole runs ([`crate::multi`]): per-episode rows,
//! their reduction to one steady-state |θ| and fall count per unit (a composite with its
//! evaluation seed), per-unit log ratios between arms with Student-t 95% CIs (reported
//! as geometric means) and two-sided p-values, Holm's step-down correction, and reading
//! `episodes.csv` back so every table can be recomputed from the committed files.

use std::fmt::Write as _;

use statrs::distribution::{ContinuousCDF, StudentsT};

use super::statistics::mean_ci;

/// One evaluation episode of one arm on one unit.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    pub arm: String,
    pub points: usize,
    /// The composite's agents (e.g. `4+5+6`), empty in files from before composites.
    pub unit: String,
    pub seed: u64,
    pub episode: usize,
    pub length: usize,
    pub fell: bool,
    /// Sum and count of the per-step mean |θ| over steps `SKIP..length`.
    pub steady_sum: f64,
    pub steady_steps: usize,
    pub mean_abs_theta: f64,
    /// Adaptations run before this episode ended (whole run of the arm on the unit).
    pub adaptations: usize,
}

/// Why an `episodes.csv` could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("line {line}: {reason}")]
    Parse { line: usize, reason: String },
}

impl EpisodeRow {
    pub const CSV_HEADER: &'static str = "poles,arm,points,k,unit,seed,episode,length,fell,steady_abs_theta,steady_steps,mean_abs_theta,adaptations";

    pub fn csv_row(&self, poles: usize, k: usize) -> String {
        format!(
            "{poles},{},{},{k},{},{},{},{},{},{},{},{},{}",
            self.arm,
            self.points,
            self.unit,
            self.seed,
            self.episode,
            self.length,
            u8::from(self.fell),
            self.steady_sum / self.steady_steps.max(1) as f64,
            self.steady_steps,
            self.mean_abs_theta,
            self.adaptations
        )
    }

    /// The unit's key: the composite and its seed.
    pub fn key(&self) -> (String, u64) {
        (self.unit.clone(), self.seed)
    }
}

/// Rows of an `episodes.csv` (this version's header, or the earlier one without `unit`).
/// The steady sum is rebuilt from the mean and the step count.
pub fn read_episodes(text: &str) -> Result<Vec<EpisodeRow>, ReadError> {
    let mut lines = text.lines().enumerate();
    let Some((_, header)) = lines.next() else {
        return Ok(Vec::new());
    };
    let cols: Vec<&str> = header.split(',').collect();
    let at = |name: &str| cols.iter().position(|c| *c == name);
    let need = |name: &str| {
        at(name).ok_or_else(|| ReadError::Parse { line: 1, reason: format!("no column {name}") })
    };
    let idx = [
        need("arm")?,
        need("points")?,
        need("seed")?,
        need("episode")?,
        need("length")?,
        need("fell")?,
        need("steady_abs_theta")?,
        need("steady_steps")?,
        need("mean_abs_theta")?,
        need("adaptations")?,
    ];
    let unit = at("unit");
    let mut rows = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let bad = |what: &str| ReadError::Parse { line: i + 1, reason: format!("bad {what}") };
        let get = |j: usize| f.get(j).copied().ok_or_else(|| bad("row length"));
        let steady: f64 = get(idx[6])?.parse().map_err(|_| bad("steady_abs_theta"))?;
        let steps: usize = get(idx[7])?.parse().map_err(|_| bad("steady_steps"))?;
        rows.push(EpisodeRow {
            arm: get(idx[0])?.to_owned(),
            points: get(idx[1])?.parse().map_err(|_| bad("points"))?,
            unit: unit.map(get).transpose()?.unwrap_or_default().to_owned(),
            seed: get(idx[2])?.parse().map_err(|_| bad("seed"))?,
            episode: get(idx[3])?.parse().map_err(|_| bad("episode"))?,
            length: get(idx[4])?.parse().map_err(|_| bad("length"))?,
            fell: get(idx[5])? == "1",
            steady_sum: steady * steps as f64,
            steady_steps: steps,
            mean_abs_theta: get(idx[8])?.parse().map_err(|_| bad("mean_abs_theta"))?,
            adaptations: get(idx[9])?.parse().map_err(|_| bad("adaptations"))?,
        });
    }
    Ok(rows)
}

/// One arm over units.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSummary {
    pub arm: String,
    pub points: usize,
    /// The units, in first-seen order (the same in every summary of one run).
    pub units: Vec<(String, u64)>,
    /// Per unit: the step-weighted steady-state mean |θ| (NaN if no steady step) and falls.
    pub steady: Vec<f64>,
    pub falls: Vec<usize>,
    pub episodes: usize,
}

/// Per-arm, per-unit steady-state |θ| and falls, arms and units in first-seen order.
pub fn summarise(rows: &[EpisodeRow]) -> Vec<ArmSummary> {
    let mut arms: Vec<(String, usize)> = Vec::new();
    let mut units: Vec<(String, u64)> = Vec::new();
    for r in rows {
        if !arms.iter().any(|(a, _)| *a == r.arm) {
            arms.push((r.arm.clone(), r.points));
        }
        if !units.contains(&r.key()) {
            units.push(r.key());
        }
    }
    arms.into_iter()
        .map(|(arm, points)| {
            let (mut steady, mut falls, mut episodes) = (Vec::new(), Vec::new(), 0);
            for u in &units {
                let of = || rows.iter().filter(|r| r.arm == arm && r.key() == *u);
                let (sum, n) =
                    of().fold((0.0, 0), |(a, b), r| (a + r.steady_sum, b + r.steady_steps));
                steady.push(if n == 0 { f64::NAN } else { sum / n as f64 });
                falls.push(of().filter(|r| r.fell).count());
                episodes += of().count();
            }
            ArmSummary { arm, points, units: units.clone(), steady, falls, episodes }
        })
        .collect()
}

/// A comparison of two arms over the units both have.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogRatio {
    /// Geometric mean of `a / b`.
    pub ratio: f64,
    /// 95% CI of the geometric mean; `None` below two units.
    pub ci: Option<(f64, f64)>,
    /// Two-sided p-value of "mean log ratio = 0" (Student's t); NaN below two units.
    pub p: f64,
    pub units: usize,
}

/// Geometric mean over units of `a / b`, from the per-unit log ratios (Student's t);
/// units where either is NaN (no steady step) are dropped.
pub fn log_ratio(a: &[f64], b: &[f64]) -> LogRatio {
    let logs: Vec<f64> =
        a.iter().zip(b).map(|(x, y)| (x / y).ln()).filter(|v| v.is_finite()).collect();
    let (m, h) = mean_ci(&logs);
    let p = if logs.len() < 2 {
        f64::NAN
    } else {
        let n = logs.len() as f64;
        let sd = (logs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        if sd == 0.0 {
            // Identical ratios on every unit (e.g. two arms that never differ).
            if m == 0.0 {
                1.0
            } else {
                0.0
            }
        } else {
            let t = m / (sd / n.sqrt());
            StudentsT::new(0.0, 1.0, n - 1.0).map_or(f64::NAN, |d| 2.0 * (1.0 - d.cdf(t.abs())))
        }
    };
    LogRatio { ratio: m.exp(), ci: h.map(|h| ((m - h).exp(), (m + h).exp())), p, units: logs.len() }
}

/// Holm's step-down adjusted p-values (same order as `p`; NaNs stay NaN and do not count).
pub fn holm(p: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..p.len()).filter(|&i| p[i].is_finite()).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let m = order.len();
    let mut out = vec![f64::NAN; p.len()];
    let mut running = 0.0f64;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

/// The geometric mean of the finite values.
pub fn geometric_mean(xs: &[f64]) -> f64 {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite() && *x > 0.0).collect();
    (v.iter().map(|x| x.ln()).sum::<f64>() / v.len() as f64).exp()
}

/// Formats a CI.
pub fn ci_text(ci: Option<(f64, f64)>) -> String {
    ci.map_or("n/a".to_owned(), |(l, h)| format!("[{l:.3}, {h:.3}]"))
}

/// The markdown tables: per arm (geometric mean of the per-unit steady |θ|, falls), and
/// every arm against every earlier one.
pub fn table(summaries: &[ArmSummary]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "| arm | points | steady \\|θ\\| per unit (mrad) | geometric mean (mrad) | falls / episodes |"
    );
    let _ = writeln!(out, "| --- | --- | --- | --- | --- |");
    for s in summaries {
        let per: Vec<String> = s.steady.iter().map(|v| format!("{:.3}", v * 1e3)).collect();
        let falls: usize = s.falls.iter().sum();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.3} | {falls} / {} |",
            s.arm,
            s.points,
            per.join(", "),
            geometric_mean(&s.steady) * 1e3,
            s.episodes
        );
    }
    if let Some(first) = summaries.first() {
        let names: Vec<String> = first.units.iter().map(|(u, s)| format!("{u}@{s}")).collect();
        let _ = writeln!(out, "\n{} units (composite@seed): {}.\n", names.len(), names.join(", "));
    }
    let _ =
        writeln!(out, "| ratio (steady \\|θ\\|) | geometric mean | 95% CI | p (t, unadjusted) |");
    let _ = writeln!(out, "| --- | --- | --- | --- |");
    for (j, a) in summaries.iter().enumerate() {
        for b in &summaries[..j] {
            let r = log_ratio(&a.steady, &b.steady);
            let _ = writeln!(
                out,
                "| {} / {} | {:.3} | {} | {:.2e} |",
                a.arm,
                b.arm,
                r.ratio,
                ci_text(r.ci),
                r.p
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(unit: &str, seed: u64, steady_sum: f64, steady_steps: usize, fell: bool) -> EpisodeRow {
        EpisodeRow {
            arm: "grid:3".into(),
            points: 9,
            unit: unit.into(),
            seed,
            episode: 0,
            length: 200,
            fell,
            steady_sum,
            steady_steps,
            mean_abs_theta: 0.0,
            adaptations: 0,
        }
    }

    #[test]
    fn log_ratio_is_a_geometric_mean() {
        let r = log_ratio(&[2.0, 8.0], &[1.0, 2.0]);
        // Ratios 2 and 4: geometric mean √8.
        assert!((r.ratio - 8f64.sqrt()).abs() < 1e-12);
        let (l, h) = r.ci.unwrap();
        assert!(l < r.ratio && r.ratio < h);
        assert!(r.p > 0.05 && r.p < 1.0);
        assert!(log_ratio(&[1.0], &[2.0]).ci.is_none());
        // Units without a steady step drop out.
        assert_eq!(log_ratio(&[1.0, f64::NAN, 3.0], &[1.0, 1.0, 1.0]).units, 2);
        // Arms that never differ: p = 1, no panic.
        assert_eq!(log_ratio(&[1.0, 2.0], &[1.0, 2.0]).p, 1.0);
        assert_eq!(log_ratio(&[2.0, 4.0], &[1.0, 2.0]).p, 0.0);
    }

    #[test]
    fn holm_multiplies_by_the_remaining_count_and_stays_monotone() {
        let adj = holm(&[0.01, 0.04, 0.03, f64::NAN]);
        assert!((adj[0] - 0.03).abs() < 1e-12);
        assert!((adj[2] - 0.06).abs() < 1e-12);
        assert!((adj[1] - 0.06).abs() < 1e-12);
        assert!(adj[3].is_nan());
    }

    #[test]
    fn summarise_weights_steps_and_counts_falls_per_unit() {
        let rows = [
            row("1+2", 0, 1.0, 100, false),
            row("1+2", 0, 3.0, 100, true),
            row("3+4", 1, 0.0, 0, true),
        ];
        let s = summarise(&rows);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].units, vec![("1+2".to_owned(), 0), ("3+4".to_owned(), 1)]);
        assert!((s[0].steady[0] - 0.02).abs() < 1e-15);
        assert!(s[0].steady[1].is_nan());
        assert_eq!(s[0].falls, vec![1, 1]);
        assert_eq!(s[0].episodes, 3);
    }

    #[test]
    fn episodes_csv_reads_back_in_both_versions() {
        let rows = [row("1+2", 0, 1.0, 100, false), row("3+4", 1, 3.0, 100, true)];
        let mut text = String::from(EpisodeRow::CSV_HEADER);
        for r in &rows {
            text.push('\n');
            text.push_str(&r.csv_row(2, 5));
        }
        let back = read_episodes(&text).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1].unit, "3+4");
        assert!(back[1].fell);
        assert!((back[1].steady_sum - 3.0).abs() < 1e-12);
        let old = "poles,arm,points,k,seed,episode,length,fell,steady_abs_theta,steady_steps,mean_abs_theta,adaptations\n2,uniform:341,341,34,3,0,1000,0,0.0015,900,0.002,0";
        let back = read_episodes(old).unwrap();
        assert_eq!((back[0].unit.as_str(), back[0].seed, back[0].points), ("", 3, 341));
        assert!(read_episodes("arm,points\nx,1").is_err());
    }
}
