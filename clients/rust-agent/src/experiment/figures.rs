//! The experiment's figures, drawn with plotters: per run, the episode returns and
//! running |θ| of both evaluations and where the adaptive set ended up; over the grid,
//! the average ratios against the set size. Text uses a bundled font, so a machine
//! without fontconfig or any installed font draws the same figures.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::protocol::{EvalTrace, RunResult};
use super::statistics::CellSummary;
use super::ExperimentError;

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

const UNIFORM_COLOR: RGBColor = RGBColor(31, 119, 180);
const ADAPTIVE_COLOR: RGBColor = RGBColor(214, 39, 40);

/// `figures/reward_s{size}_k{ratio}_seed{seed}.png`: episode returns (x = the step the
/// episode ended at, so both runs share an axis) and running mean |θ| per step, with the
/// adaptations as vertical lines.
pub(super) fn reward_figure(dir: &Path, run: &RunResult) -> Result<(), ExperimentError> {
    let path = dir.join(format!("reward_s{}_k{}_seed{}.png", run.size, run.k_ratio, run.seed));
    let root = BitMapBackend::new(&path, (1000, 700)).into_drawing_area();
    let e = |err: DrawingAreaErrorKind<_>| ExperimentError::Draw {
        path: path.clone(),
        reason: err.to_string(),
    };
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically(350);
    episode_panel(&top, run).map_err(e)?;
    tilt_panel(&bottom, run).map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

fn episode_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    run: &RunResult,
) -> DrawResult<DB> {
    let steps = run.uniform.rewards.len().max(1) as f64;
    let series = |t: &EvalTrace| -> Vec<(f64, f64)> {
        t.episodes.iter().map(|e| ((e.start_step + e.length) as f64, e.total_return)).collect()
    };
    let (u, a) = (series(&run.uniform), series(&run.adaptive));
    let top = u.iter().chain(&a).map(|p| p.1).fold(1.0, f64::max) * 1.1;
    let mut chart = chart_on(
        area,
        format!(
            "reward per episode: size {} (K = {}), seed {}; dashed: adaptations",
            run.points, run.k, run.seed
        ),
        20,
        0.0..steps,
        0.0..top,
    )?;
    chart
        .configure_mesh()
        .x_desc("evaluation step (episode end)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("episode return")
        .draw()?;
    adaptation_markers(&mut chart, run, top)?;
    for (data, color, name) in [(&u, UNIFORM_COLOR, "uniform"), (&a, ADAPTIVE_COLOR, "adaptive")] {
        chart
            .draw_series(LineSeries::new(data.iter().copied(), color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(data.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// Every panel's chart: f64 on both axes.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Registers the bundled DejaVu Sans as plotters' "sans-serif", once per process, so
/// figures render without fontconfig or any font installed on the machine.
pub(super) fn register_bundled_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // A broken bundled font would only drop the text, never fail a run.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// A chart on `area` with the experiment's figure style: a caption of `font` px and the
/// same margins and label areas in every panel.
fn chart_on<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: impl AsRef<str>,
    font: u32,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    register_bundled_font();
    ChartBuilder::on(area)
        .caption(caption, ("sans-serif", font))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(x, y)
}

/// A dashed vertical line at each adaptation of the run's adaptive evaluation.
fn adaptation_markers<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    run: &RunResult,
    top: f64,
) -> DrawResult<DB> {
    for a in &run.adaptive.adaptations {
        let x = a.step as f64;
        chart.draw_series(DashedLineSeries::new(
            [(x, 0.0), (x, top)],
            4,
            4,
            ShapeStyle::from(&BLACK.mix(0.4)).stroke_width(1),
        ))?;
    }
    Ok(())
}

/// Trailing mean of `xs` over `window` steps.
fn running_mean(xs: &[f64], window: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(xs.len());
    let mut sum = 0.0;
    for (i, &x) in xs.iter().enumerate() {
        sum += x;
        if i >= window {
            sum -= xs[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

fn tilt_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    run: &RunResult,
) -> DrawResult<DB> {
    let window = 50;
    let u = running_mean(&run.uniform.tilts, window);
    let a = running_mean(&run.adaptive.tilts, window);
    let steps = u.len().max(1) as f64;
    // Scaled to the full windows: the first few steps' means are the reset's tilt, which
    // would flatten everything after them.
    let full = |xs: &[f64]| xs.iter().skip(window).copied().fold(1e-6, f64::max);
    let top = full(&u).max(full(&a)) * 1.1;
    let mut chart =
        chart_on(area, format!("running mean |θ| over {window} steps"), 20, 0.0..steps, 0.0..top)?;
    chart
        .configure_mesh()
        .x_desc("evaluation step")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("|θ| (rad)")
        .draw()?;
    adaptation_markers(&mut chart, run, top)?;
    for (data, color, name) in [(&u, UNIFORM_COLOR, "uniform"), (&a, ADAPTIVE_COLOR, "adaptive")] {
        chart
            .draw_series(LineSeries::new(
                data.iter().enumerate().map(|(i, &v)| (i as f64, v)),
                color.stroke_width(2),
            ))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// Counts of `xs` in `bins` equal bins over `[lo, hi]` (the top edge in the last bin).
fn histogram(xs: impl Iterator<Item = f64>, lo: f64, hi: f64, bins: usize) -> Vec<f64> {
    let mut counts = vec![0.0; bins];
    for x in xs {
        let i = (((x - lo) / (hi - lo)) * bins as f64).floor();
        if i.is_finite() {
            counts[(i.max(0.0) as usize).min(bins - 1)] += 1.0;
        }
    }
    counts
}

/// `figures/distribution_s{size}_k{ratio}_seed{seed}.png`: where the adaptive set ended
/// up against where the agent acted. 1-D: histograms of the final discrete actions and
/// of the proto-actions over the same bins; 2-D: both as a scatter. Other dimensions
/// have no figure.
pub(super) fn distribution_figure(dir: &Path, run: &RunResult) -> Result<(), ExperimentError> {
    let dims = run.low.len();
    if !(1..=2).contains(&dims) || run.final_set.is_empty() {
        return Ok(());
    }
    let path =
        dir.join(format!("distribution_s{}_k{}_seed{}.png", run.size, run.k_ratio, run.seed));
    let root = BitMapBackend::new(&path, (1000, 700)).into_drawing_area();
    let e = |err: DrawingAreaErrorKind<_>| ExperimentError::Draw {
        path: path.clone(),
        reason: err.to_string(),
    };
    root.fill(&WHITE).map_err(e)?;
    if dims == 1 {
        let (top, bottom) = root.split_vertically(350);
        let (lo, hi) = (run.low[0], run.high[0]);
        let bins = 40;
        let set = histogram(run.final_set.iter().map(|p| p[0]), lo, hi, bins);
        let protos = histogram(run.adaptive.protos.iter().map(|&p| f64::from(p)), lo, hi, bins);
        let uniform_per_bin = run.points as f64 / bins as f64;
        let title = format!(
            "final adaptive set: {} discrete actions in {bins} bins (dashed: the uniform set)",
            run.final_set.len()
        );
        histogram_panel(
            &top,
            &set,
            lo,
            hi,
            &title,
            "discrete actions",
            ADAPTIVE_COLOR,
            Some(uniform_per_bin),
        )
        .map_err(e)?;
        let title = format!(
            "proto-actions of the adaptive evaluation ({} steps)",
            run.adaptive.protos.len()
        );
        histogram_panel(&bottom, &protos, lo, hi, &title, "proto-actions", UNIFORM_COLOR, None)
            .map_err(e)?;
    } else {
        scatter_panel(&root, run).map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn histogram_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    counts: &[f64],
    lo: f64,
    hi: f64,
    title: &str,
    y_desc: &str,
    color: RGBColor,
    reference: Option<f64>,
) -> DrawResult<DB> {
    let top = counts.iter().copied().chain(reference).fold(1.0, f64::max) * 1.1;
    let width = (hi - lo) / counts.len() as f64;
    let mut chart = chart_on(area, title, 20, lo..hi, 0.0..top)?;
    chart.configure_mesh().x_desc("action").y_desc(y_desc).draw()?;
    chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = lo + i as f64 * width;
        Rectangle::new([(x0, 0.0), (x0 + width * 0.9, c)], color.filled())
    }))?;
    if let Some(r) = reference {
        chart.draw_series(DashedLineSeries::new(
            [(lo, r), (hi, r)],
            6,
            4,
            ShapeStyle::from(&BLACK.mix(0.6)).stroke_width(1),
        ))?;
    }
    Ok(())
}

fn scatter_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    run: &RunResult,
) -> DrawResult<DB> {
    let mut chart = chart_on(
        area,
        format!(
            "final adaptive set ({} points, red) and proto-actions (grey)",
            run.final_set.len()
        ),
        20,
        run.low[0]..run.high[0],
        run.low[1]..run.high[1],
    )?;
    chart.configure_mesh().x_desc("action 1").y_desc("action 2").draw()?;
    // At most ~5 000 proto-actions drawn: more only turns the cloud solid.
    let stride = (run.adaptive.protos.len() / 2 / 5_000).max(1);
    chart.draw_series(
        run.adaptive
            .protos
            .chunks_exact(2)
            .step_by(stride)
            .map(|p| Circle::new((f64::from(p[0]), f64::from(p[1])), 1, BLACK.mix(0.25).filled())),
    )?;
    chart.draw_series(
        run.final_set.iter().map(|p| Circle::new((p[0], p[1]), 3, ADAPTIVE_COLOR.filled())),
    )?;
    Ok(())
}

/// `ratio_vs_size.{png,svg}`: mean |θ| and reward ratios (average after the first
/// adaptation) against the set size, one line per K ratio, 95% CI bars, 1 dashed.
pub(super) fn ratio_figure(path: &Path, cells: &[CellSummary]) -> Result<(), ExperimentError> {
    let size = (1200, 500);
    let svg = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    let res = if svg {
        draw_ratios(SVGBackend::new(path, size).into_drawing_area(), cells)
    } else {
        draw_ratios(BitMapBackend::new(path, size).into_drawing_area(), cells)
    };
    res.map_err(|reason| ExperimentError::Draw { path: path.to_path_buf(), reason })
}

fn draw_ratios<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    cells: &[CellSummary],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (left, right) = root.split_horizontally(600);
    ratio_panel(
        &left,
        cells,
        "abs_theta_ratio_avg",
        "mean |θ| adaptive / uniform (lower is better)",
    )
    .map_err(e)?;
    ratio_panel(
        &right,
        cells,
        "reward_ratio_avg",
        "mean reward adaptive / uniform (higher is better)",
    )
    .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

fn ratio_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    cells: &[CellSummary],
    metric: &str,
    title: &str,
) -> DrawResult<DB> {
    let mut k_ratios: Vec<f64> = cells.iter().map(|c| c.k_ratio).collect();
    k_ratios.sort_by(f64::total_cmp);
    k_ratios.dedup();
    // x is log2(points) on a linear axis: plotters' log axis labels only powers of ten,
    // which a 15..511 grid mostly lacks. K ratios are dodged so their CI bars stay apart.
    let nk = k_ratios.len().max(1) as f64;
    let dodge = |kr: f64| {
        let i = k_ratios.iter().position(|&k| k == kr).unwrap_or(0) as f64;
        (i - (nk - 1.0) / 2.0) * 0.06
    };
    let xs: Vec<f64> = cells.iter().map(|c| (c.points.max(1) as f64).log2()).collect();
    let lo_x = xs.iter().copied().fold(f64::INFINITY, f64::min) - 0.5;
    let hi_x = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max) + 0.5;
    let vals: Vec<(f64, f64, f64, f64)> = cells
        .iter()
        .filter_map(|c| {
            let (m, ci) = c.get(metric)?;
            let x = (c.points.max(1) as f64).log2() + dodge(c.k_ratio);
            m.is_finite().then(|| (c.k_ratio, x, m, ci.unwrap_or(0.0)))
        })
        .collect();
    let lo_y = vals.iter().map(|v| v.2 - v.3).fold(1.0, f64::min);
    let hi_y = vals.iter().map(|v| v.2 + v.3).fold(1.0, f64::max);
    let pad = ((hi_y - lo_y) * 0.1).max(0.02);
    let mut chart = chart_on(area, title, 18, lo_x..hi_x, (lo_y - pad)..(hi_y + pad))?;
    chart
        .configure_mesh()
        .x_desc("set size (points, log scale)")
        .y_desc("ratio")
        .x_label_formatter(&|x| format!("{:.0}", x.exp2()))
        .draw()?;
    chart.draw_series(DashedLineSeries::new(
        [(lo_x, 1.0), (hi_x, 1.0)],
        6,
        4,
        ShapeStyle::from(&BLACK.mix(0.6)).stroke_width(1),
    ))?;
    for (i, &kr) in k_ratios.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let mut pts: Vec<(f64, f64, f64)> =
            vals.iter().filter(|v| v.0 == kr).map(|v| (v.1, v.2, v.3)).collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))?
            .label(format!("K = {:.0}% of the set", kr * 100.0))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        // CI bars drawn as paths: plotters' ErrorBar needs a feature the workspace lacks.
        chart.draw_series(pts.iter().filter(|p| p.2 > 0.0).map(|p| {
            PathElement::new([(p.0, p.1 - p.2), (p.0, p.1 + p.2)], color.stroke_width(2))
        }))?;
        for cap in [-1.0, 1.0] {
            chart.draw_series(pts.iter().filter(|p| p.2 > 0.0).map(|p| {
                let y = p.1 + cap * p.2;
                PathElement::new([(p.0 - 0.04, y), (p.0 + 0.04, y)], color.stroke_width(2))
            }))?;
        }
        chart.draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 4, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_mean_is_trailing() {
        assert_eq!(running_mean(&[2.0, 4.0, 6.0, 8.0], 2), vec![2.0, 3.0, 5.0, 7.0]);
    }
}
