//! The n-D composites' equal-budget grid, recomputed from committed `episodes.csv` files: per cell
//! (a nominal set size), every arm against uniform(s) and against uniform(8s) as per-unit
//! log ratios with 95% CIs and Holm-adjusted p-values, every arm against the precision
//! floor, the efficiency table (the smallest measured size at which each arm comes within
//! 10% of the floor, thesis 5.1.2) and its figure (|θ| against size, log x, one line per
//! arm family, CI bands).
//!
//! Runs are deterministic, so an arm measured in two files on the same unit gives the same
//! rows; the first file's rows are kept. Comparisons use the units both arms have.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::composites::{ci_text, geometric_mean, holm, log_ratio, read_episodes, EpisodeRow};
use super::figures::{integer_labels, paper_mesh, tick_decimals, CAPTION, PALETTE, TICKS};
use super::statistics::mean_ci;
use crate::LabError;

/// What to report.
#[derive(Debug, Clone)]
pub struct ReportConfig {
    pub inputs: Vec<PathBuf>,
    /// The precision floor's arm label (e.g. `grid:64`).
    pub floor: String,
    /// Per nominal size, the uniform(8s) arm's label.
    pub ceilings: Vec<(u64, String)>,
    /// (size, arm) comparisons named before the run: left out of the Holm family.
    pub primary: Vec<(u64, String)>,
    pub title: String,
    pub out: PathBuf,
}

/// Per-unit values of one arm.
#[derive(Debug, Clone, Default)]
struct ArmData {
    points: usize,
    steady: BTreeMap<(String, u64), f64>,
    falls: usize,
    episodes: usize,
}

/// Per arm: points, per-unit (steady sum, steady steps), falls, episodes.
type Sums = BTreeMap<String, (usize, BTreeMap<(String, u64), (f64, usize)>, usize, usize)>;

fn collect(rows: &[EpisodeRow]) -> BTreeMap<String, ArmData> {
    let mut sums = Sums::new();
    for r in rows {
        let e = sums.entry(r.arm.clone()).or_default();
        e.0 = r.points;
        let u = e.1.entry(r.key()).or_default();
        u.0 += r.steady_sum;
        u.1 += r.steady_steps;
        e.2 += usize::from(r.fell);
        e.3 += 1;
    }
    sums.into_iter()
        .map(|(arm, (points, units, falls, episodes))| {
            let steady = units
                .into_iter()
                .map(|(k, (s, n))| (k, if n == 0 { f64::NAN } else { s / n as f64 }))
                .collect();
            (arm, ArmData { points, steady, falls, episodes })
        })
        .collect()
}

/// The two arms' values on their common units, in unit order.
fn paired(a: &ArmData, b: &ArmData) -> (Vec<f64>, Vec<f64>) {
    a.steady.iter().filter_map(|(k, &x)| b.steady.get(k).map(|&y| (x, y))).unzip()
}

/// The nominal size of an arm label (`uniform:S…`, `adaptive:S:…`), `None` for grids.
pub fn nominal_size(arm: &str) -> Option<u64> {
    let mut parts = arm.split(':');
    match parts.next()? {
        "uniform" | "adaptive" => parts.next()?.parse().ok(),
        _ => None,
    }
}

/// The arm's family: its label with the size taken out (`adaptive:1:reach`, `uniform`).
pub fn family(arm: &str) -> String {
    let parts: Vec<&str> = arm.split(':').collect();
    match parts[0] {
        "uniform" | "adaptive" => {
            let mut f = vec![parts[0]];
            f.extend(parts.iter().skip(2));
            f.join(":")
        }
        other => other.to_owned(),
    }
}

fn read_all(inputs: &[PathBuf]) -> Result<Vec<EpisodeRow>, LabError> {
    let mut seen = std::collections::HashSet::new();
    let mut rows = Vec::new();
    for dir in inputs {
        let path = dir.join("episodes.csv");
        let text = std::fs::read_to_string(&path)
            .map_err(|source| LabError::Io { path: path.clone(), cause: source })?;
        for r in
            read_episodes(&text).map_err(|source| LabError::Episodes { path, cause: source })?
        {
            if seen.insert((r.arm.clone(), r.unit.clone(), r.seed, r.episode)) {
                rows.push(r);
            }
        }
    }
    Ok(rows)
}

/// One line of the efficiency figure: per measured size, the geometric mean and 95% CI.
type Curve = Vec<(usize, f64, f64, f64)>;

/// Write `report.md` and `efficiency.png` to `cfg.out`; returns the report.
pub fn report(cfg: &ReportConfig) -> Result<String, LabError> {
    let rows = read_all(&cfg.inputs)?;
    let arms = collect(&rows);
    let floor = arms.get(&cfg.floor).ok_or_else(|| LabError::NoFloor(cfg.floor.clone()))?;
    let mut out = String::new();
    let _ = writeln!(out, "# {}\n", cfg.title);
    let inputs: Vec<String> = cfg.inputs.iter().map(|p| p.display().to_string()).collect();
    let _ = writeln!(out, "From {}.\n", inputs.join(", "));
    let floor_gm = geometric_mean(&floor.steady.values().copied().collect::<Vec<_>>());
    let _ = writeln!(
        out,
        "Floor `{}` ({} points): {:.3} mrad over {} units, {} falls / {} episodes.\n",
        cfg.floor,
        floor.points,
        floor_gm * 1e3,
        floor.steady.len(),
        floor.falls,
        floor.episodes
    );
    // Comparisons: (size, arm, against, ratio), Holm over the non-primary ones.
    let mut comparisons = Vec::new();
    let mut sizes: Vec<u64> = arms.keys().filter_map(|a| nominal_size(a)).collect();
    sizes.sort_unstable();
    sizes.dedup();
    for &s in &sizes {
        let uniform = format!("uniform:{s}");
        let ceiling = cfg.ceilings.iter().find(|c| c.0 == s).map(|c| c.1.clone());
        for (arm, _) in arms.iter().filter(|(a, _)| nominal_size(a) == Some(s)) {
            for against in [Some(uniform.clone()), ceiling.clone()].into_iter().flatten() {
                let (Some(a), Some(b)) = (arms.get(arm), arms.get(&against)) else { continue };
                if *arm == against || !arm.starts_with("adaptive") {
                    continue;
                }
                let (x, y) = paired(a, b);
                comparisons.push((s, arm.clone(), against, log_ratio(&x, &y)));
            }
        }
    }
    let is_primary = |s: u64, arm: &str| cfg.primary.iter().any(|p| p.0 == s && p.1 == arm);
    let family_p: Vec<f64> = comparisons
        .iter()
        .map(|(s, a, _, r)| if is_primary(*s, a) { f64::NAN } else { r.p })
        .collect();
    let adjusted = holm(&family_p);
    let _ = writeln!(out, "## Arms per cell\n");
    let _ = writeln!(
        out,
        "| size | arm | points | units | steady \\|θ\\| geo. mean (mrad) | falls / episodes | / floor (95% CI) |"
    );
    let _ = writeln!(out, "| --- | --- | --- | --- | --- | --- | --- |");
    let mut curves: BTreeMap<String, Curve> = BTreeMap::new();
    let mut cell_arms: Vec<(u64, String)> = Vec::new();
    for &s in &sizes {
        for arm in arms.keys().filter(|a| nominal_size(a) == Some(s)) {
            cell_arms.push((s, arm.clone()));
        }
        for (cs, c) in &cfg.ceilings {
            if *cs == s && arms.contains_key(c) && nominal_size(c).is_none() {
                cell_arms.push((s, c.clone()));
            }
        }
    }
    for (s, arm) in &cell_arms {
        let a = &arms[arm];
        let values: Vec<f64> = a.steady.values().copied().collect();
        let (x, y) = paired(a, floor);
        let r = log_ratio(&x, &y);
        let _ = writeln!(
            out,
            "| {s} | `{arm}` | {} | {} | {:.3} | {} / {} | {:.3} {} |",
            a.points,
            a.steady.len(),
            geometric_mean(&values) * 1e3,
            a.falls,
            a.episodes,
            r.ratio,
            ci_text(r.ci)
        );
        let logs: Vec<f64> = values.iter().map(|v| v.ln()).collect();
        let (m, h) = mean_ci(&logs);
        let h = h.unwrap_or(0.0);
        let curve = curves.entry(family(arm)).or_default();
        if !curve.iter().any(|c| c.0 == a.points) {
            curve.push((a.points, m.exp(), (m - h).exp(), (m + h).exp()));
        }
    }
    let _ = writeln!(out, "\n## Adaptive arms against uniform(s) and uniform(8s)\n");
    let _ = writeln!(
        out,
        "Per-unit log ratios of steady |θ| (lower is better), geometric means with 95% CIs; \
         p from Student's t on the log ratios, Holm-adjusted over the {} exploratory \
         comparisons in this table (primary ones are marked and not in the family).\n",
        family_p.iter().filter(|p| p.is_finite()).count()
    );
    let _ = writeln!(out, "| size | arm | against | units | ratio | 95% CI | p | Holm p |");
    let _ = writeln!(out, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for ((s, arm, against, r), adj) in comparisons.iter().zip(&adjusted) {
        let holm_text =
            if is_primary(*s, arm) { "primary".to_owned() } else { format!("{adj:.2e}") };
        let _ = writeln!(
            out,
            "| {s} | `{arm}` | `{against}` | {} | {:.3} | {} | {:.2e} | {holm_text} |",
            r.units,
            r.ratio,
            ci_text(r.ci),
            r.p
        );
    }
    let _ =
        writeln!(out, "\n## Efficiency (thesis 5.1.2): points to come within 10% of the floor\n");
    let _ = writeln!(
        out,
        "Per arm family, the smallest measured set within 10% of the floor's geometric \
         mean (geometric mean ≤ 1.1 × floor); 'not reached' = at none of the measured sizes.\n"
    );
    let _ = writeln!(
        out,
        "| arm family | sizes measured (points: mrad) | within 10% of the floor at |"
    );
    let _ = writeln!(out, "| --- | --- | --- |");
    for (fam, curve) in &mut curves {
        curve.sort_by_key(|c| c.0);
        let measured: Vec<String> =
            curve.iter().map(|c| format!("{}: {:.3}", c.0, c.1 * 1e3)).collect();
        let reached = curve
            .iter()
            .find(|c| c.1 <= 1.1 * floor_gm)
            .map_or("not reached".to_owned(), |c| format!("{} points", c.0));
        let _ = writeln!(out, "| `{fam}` | {} | {reached} |", measured.join("; "));
    }
    std::fs::create_dir_all(&cfg.out)
        .map_err(|source| LabError::Io { path: cfg.out.clone(), cause: source })?;
    let png = cfg.out.join("efficiency.png");
    draw_efficiency(&png, &cfg.title, &curves, floor_gm)?;
    let path = cfg.out.join("report.md");
    std::fs::write(&path, &out).map_err(|source| LabError::Io { path, cause: source })?;
    Ok(out)
}

fn draw_efficiency(
    path: &Path,
    title: &str,
    curves: &BTreeMap<String, Curve>,
    floor: f64,
) -> Result<(), LabError> {
    let e = |reason: String| LabError::Draw { path: path.to_path_buf(), reason };
    super::figures::register_bundled_font();
    let root = BitMapBackend::new(path, (1100, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let all = curves.values().flatten();
    let lo_x = all.clone().map(|c| c.0 as f64).fold(f64::INFINITY, f64::min).log2() - 0.3;
    let hi_x = all.clone().map(|c| c.0 as f64).fold(0.0, f64::max).log2() + 0.3;
    let lo_y = all.clone().map(|c| c.2).fold(floor, f64::min) * 1e3 * 0.9;
    let hi_y = all.map(|c| c.3).fold(floor, f64::max) * 1e3 * 1.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", CAPTION))
        .margin(10)
        .margin_right(30)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(lo_x..hi_x, lo_y..hi_y)
        .map_err(|x| e(x.to_string()))?;
    let decimals = tick_decimals(hi_y - lo_y, 10);
    let y_fmt = |v: &f64| format!("{v:.decimals$}");
    // Ticks at whole log2 values only, so every label is a power of two.
    paper_mesh!(chart)
        .x_desc("set size (points, log scale)")
        .y_desc("steady |θ| (mrad): geometric mean over units, 95% CI")
        .x_labels(integer_labels(hi_x - lo_x))
        .x_label_formatter(&|x| format!("{:.0}", x.exp2()))
        .y_label_formatter(&y_fmt)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    for (y, label) in [(floor, "floor"), (1.1 * floor, "floor + 10%")] {
        chart
            .draw_series(DashedLineSeries::new(
                [(lo_x, y * 1e3), (hi_x, y * 1e3)],
                6,
                4,
                ShapeStyle::from(&BLACK.mix(0.6)).stroke_width(1),
            ))
            .map_err(|x| e(x.to_string()))?
            .label(label)
            // Dashed in the legend too, as on the plot: two short strokes.
            .legend(|(x, y)| {
                let grey = BLACK.mix(0.6);
                EmptyElement::at((x, y))
                    + PathElement::new([(0, 0), (8, 0)], grey)
                    + PathElement::new([(12, 0), (20, 0)], grey)
            });
    }
    for (i, (fam, curve)) in curves.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let pts: Vec<(f64, f64, f64, f64)> =
            curve.iter().map(|c| ((c.0 as f64).log2(), c.1 * 1e3, c.2 * 1e3, c.3 * 1e3)).collect();
        if pts.len() > 1 {
            let band: Vec<(f64, f64)> = pts
                .iter()
                .map(|p| (p.0, p.3))
                .chain(pts.iter().rev().map(|p| (p.0, p.2)))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(band, color.mix(0.15).filled())))
                .map_err(|x| e(x.to_string()))?;
        }
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))
            .map_err(|x| e(x.to_string()))?
            .label(fam.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart
            .draw_series(
                pts.iter()
                    .map(|p| PathElement::new([(p.0, p.2), (p.0, p.3)], color.stroke_width(1))),
            )
            .map_err(|x| e(x.to_string()))?;
        chart
            .draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 4, color.filled())))
            .map_err(|x| e(x.to_string()))?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", TICKS))
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_and_families_come_from_the_labels() {
        assert_eq!(nominal_size("adaptive:341:1:reach"), Some(341));
        assert_eq!(nominal_size("uniform:4681"), Some(4681));
        assert_eq!(nominal_size("grid:52"), None);
        assert_eq!(family("adaptive:341:1:reach:floor3"), "adaptive:1:reach:floor3");
        assert_eq!(family("uniform:85"), "uniform");
        assert_eq!(family("grid:52"), "grid");
    }

    #[test]
    fn a_report_compares_paired_units_and_finds_the_floor() {
        let dir = tempfile::tempdir().unwrap();
        let row = |arm: &str, points, unit: &str, steady: f64| EpisodeRow {
            arm: arm.into(),
            points,
            unit: unit.into(),
            seed: 0,
            episode: 0,
            length: 1000,
            fell: false,
            steady_sum: steady * 900.0,
            steady_steps: 900,
            mean_abs_theta: steady,
            adaptations: 0,
        };
        let mut text = String::from(EpisodeRow::CSV_HEADER);
        for (u, f) in [("1+2", 1.0), ("3+4", 1.2), ("5+6", 0.9)] {
            for r in [
                row("uniform:85", 85, u, 0.002 * f),
                row("adaptive:85:1", 85, u, 0.001 * f),
                row("grid:64", 4096, u, 0.00095 * f),
            ] {
                text.push('\n');
                text.push_str(&r.csv_row(2, 8));
            }
        }
        std::fs::write(dir.path().join("episodes.csv"), text).unwrap();
        let cfg = ReportConfig {
            inputs: vec![dir.path().to_path_buf()],
            floor: "grid:64".into(),
            ceilings: vec![],
            primary: vec![],
            title: "test".into(),
            out: dir.path().join("out"),
        };
        let md = report(&cfg).unwrap();
        assert!(md.contains("| 85 | `adaptive:85:1` | `uniform:85` | 3 | 0.500 |"), "{md}");
        let line = |fam: &str| md.lines().find(|l| l.starts_with(fam)).unwrap().to_owned();
        assert!(line("| `adaptive:1` |").ends_with("| 85 points |"), "{md}");
        assert!(line("| `uniform` |").ends_with("| not reached |"), "{md}");
        assert!(dir.path().join("out/efficiency.png").exists());
    }
}
