//! The experiment's figures, drawn with plotters: per run, the episode returns and
//! running |θ| of both evaluations and where the adaptive set ended up; over the grid,
//! the average ratios against the set size. Text uses a bundled font, so a machine
//! without fontconfig or any installed font draws the same figures.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::protocol::{EvalTrace, RunResult};
use super::summary::LogRatioCell;
use crate::LabError;

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

const UNIFORM_COLOR: RGBColor = RGBColor(31, 119, 180);
const ADAPTIVE_COLOR: RGBColor = RGBColor(214, 39, 40);

/// Font sizes (px) of every figure: captions, axis names, tick and legend labels. At
/// 15 px a 1000-px figure printed a column wide still has legible ticks; plotters'
/// default (~10 px) does not.
pub(crate) const CAPTION: u32 = 22;
pub(crate) const DESC: u32 = 18;
pub(crate) const TICKS: u32 = 15;

/// Categorical colours, one per line of a figure: Okabe and Ito's colour-blind-safe set
/// (black left out, it is the reference lines' colour). Palette99's third colour is a
/// yellow that hardly shows on white.
pub(crate) const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 120),
];

/// The mesh of every panel: the major grid only and light (plotters' dense minor grid
/// hides thin data lines), readable tick labels and axis names.
macro_rules! paper_mesh {
    ($chart:expr) => {
        $chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(BLACK.mix(0.12))
            .label_style(("sans-serif", $crate::experiment::figures::TICKS))
            .axis_desc_style(("sans-serif", $crate::experiment::figures::DESC))
    };
}
pub(crate) use paper_mesh;

/// How many labels an axis spanning `span` may ask plotters for so that its ticks fall
/// on integers: plotters' step is the finest 1, 2 or 5 × 10^k that keeps the labels
/// within the count, so at most ⌊span⌋ + 1 labels force a step of at least 1.
pub(crate) fn integer_labels(span: f64) -> usize {
    (span.max(0.0).floor() as usize + 1).clamp(2, 10)
}

/// A y range fitted to `values`: their span plus 5% each side (a flat series gets ±5% of
/// its level, or ±1 at zero), then `headroom` of that height again above for the legend.
/// Starting every axis at 0 squeezed returns of 490-500 into a line along the top.
pub(crate) fn fitted_range(
    values: impl Iterator<Item = f64>,
    headroom: f64,
) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return 0.0..1.0;
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else if lo != 0.0 {
        0.05 * lo.abs()
    } else {
        1.0
    };
    let (lo, hi) = (lo - pad, hi + pad);
    lo..hi + (hi - lo) * headroom
}

/// Decimals a tick label needs on an axis spanning `span` with at most `labels` labels:
/// those of the finest step plotters might choose (1, 2 or 5 × 10^k with at most about
/// `labels` ticks), so "500" and "0.005" rather than "500.0" and "0.0050". Plotters'
/// own formatter prints every whole number with ".0".
pub(crate) fn tick_decimals(span: f64, labels: usize) -> usize {
    if !(span.is_finite() && span > 0.0) {
        return 0;
    }
    let mut exp = span.log10().floor() as i32 + 1;
    // Kept across decades: the step that ends the search may be a decade's first.
    let mut finest: Option<f64> = None;
    loop {
        let decade = 10f64.powi(exp);
        // Steps from coarse to fine (1, 0.5, 0.2 × 10^exp, then the next decade down);
        // the first whose tick count exceeds the budget ends the search, and the one
        // before it is the finest plotters can pick. The count is the smallest plotters
        // could see: the ticks aligned inside the range, one fewer than span/step.
        for m in [1.0, 0.5, 0.2] {
            let step = decade * m;
            if (span / step).floor() - 1.0 > labels as f64 {
                return finest.map_or(0, |s| (-s.log10().floor()).max(0.0) as usize);
            }
            finest = Some(step);
        }
        exp -= 1;
        if exp < -12 {
            return 12;
        }
    }
}

/// A tick formatter with `tick_decimals` decimals.
fn fixed(decimals: usize) -> impl Fn(&f64) -> String {
    move |v| format!("{v:.decimals$}")
}

/// `figures/reward_s{size}_k{ratio}_seed{seed}.png`: episode returns (x = the step the
/// episode ended at, so both runs share an axis) and running mean |θ| per step, with the
/// adaptations as vertical lines.
pub(crate) fn reward_figure(dir: &Path, run: &RunResult) -> Result<(), LabError> {
    let path = dir.join(format!("reward_s{}_k{}_seed{}.png", run.size, run.k_ratio, run.seed));
    let root = BitMapBackend::new(&path, (1000, 700)).into_drawing_area();
    let e = |err: DrawingAreaErrorKind<_>| LabError::Draw {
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
    let y = fitted_range(u.iter().chain(&a).map(|p| p.1), LEGEND_HEADROOM - 1.0);
    let (bottom, top) = (y.start, y.end);
    let mut chart = chart_on(
        area,
        format!(
            "return per episode: size {} (K = {}), seed {}; dashed: adaptations",
            run.points, run.k, run.seed
        ),
        0.0..steps,
        y,
    )?;
    let y_fmt = fixed(tick_decimals(top - bottom, 10));
    paper_mesh!(chart)
        .x_desc("evaluation step at the episode's end")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_labels(integer_labels(steps))
        .y_desc("episode return (precision reward)")
        .y_label_formatter(&y_fmt)
        .draw()?;
    adaptation_markers(&mut chart, run, bottom..top)?;
    for (data, color, name) in [(&u, UNIFORM_COLOR, "uniform"), (&a, ADAPTIVE_COLOR, "adaptive")] {
        chart
            .draw_series(LineSeries::new(data.iter().copied(), color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(data.iter().map(|&p| Circle::new(p, 4, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", TICKS))
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// The y range of the per-run panels past their data's maximum: the top quarter is left
/// for the two-line legend (about 50 of the panel's 250 px), which otherwise sat on the
/// data wherever it was put.
const LEGEND_HEADROOM: f64 = 1.35;

/// Every panel's chart: f64 on both axes.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Registers the bundled DejaVu Sans as plotters' "sans-serif", once per process, so
/// figures render without fontconfig or any font installed on the machine.
pub(crate) fn register_bundled_font() {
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

/// A chart on `area` with the experiment's figure style: the same caption font, margins
/// and label areas in every panel. The right margin leaves room for the half of the last
/// x tick label that lies past the axis (it was cut off at 10 px).
fn chart_on<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: impl AsRef<str>,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
) -> Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    register_bundled_font();
    ChartBuilder::on(area)
        .caption(caption, ("sans-serif", CAPTION))
        .margin(10)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x, y)
}

/// Label areas (px) of `chart_on`: room for a 15 px tick label plus an 18 px axis name.
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 80;
const MARGIN_RIGHT: u32 = 30;

/// A dashed vertical line at each adaptation of the run's adaptive evaluation.
fn adaptation_markers<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    run: &RunResult,
    y: std::ops::Range<f64>,
) -> DrawResult<DB> {
    for a in &run.adaptive.adaptations {
        let x = a.step as f64;
        chart.draw_series(DashedLineSeries::new(
            [(x, y.start), (x, y.end)],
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
    let top = full(&u).max(full(&a)) * LEGEND_HEADROOM;
    let mut chart =
        chart_on(area, format!("running mean |θ| over {window} steps"), 0.0..steps, 0.0..top)?;
    let y_fmt = fixed(tick_decimals(top, 10));
    paper_mesh!(chart)
        .x_desc("evaluation step")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_labels(integer_labels(steps))
        .y_desc("|θ| (rad)")
        .y_label_formatter(&y_fmt)
        .draw()?;
    adaptation_markers(&mut chart, run, 0.0..top)?;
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
        .label_font(("sans-serif", TICKS))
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

/// The name and unit of `env`'s action axis, for the figures' axis names.
pub(crate) fn action_axis(env: adaspace_agent::env::EnvKind) -> &'static str {
    use adaspace_agent::env::EnvKind;
    match env {
        EnvKind::CartPole | EnvKind::CartPole2d => "force (N)",
        // MuJoCo's control: the motor's force is 100 × u newtons (gear 100).
        EnvKind::InvertedPendulum => "control u (force 100·u N)",
    }
}

/// `figures/distribution_s{size}_k{ratio}_seed{seed}.png`: where the adaptive set ended
/// up against where the agent acted. 1-D: histograms of the final discrete actions and
/// of the proto-actions over the same bins; 2-D: both as a scatter, drawn with equal
/// aspect (both axes are the same kind of action, in the same unit). Other dimensions
/// have no figure. `action` names an action axis with its unit.
pub(crate) fn distribution_figure(
    dir: &Path,
    run: &RunResult,
    action: &str,
) -> Result<(), LabError> {
    let dims = run.low.len();
    if !(1..=2).contains(&dims) || run.final_set.is_empty() {
        return Ok(());
    }
    let path =
        dir.join(format!("distribution_s{}_k{}_seed{}.png", run.size, run.k_ratio, run.seed));
    let root = BitMapBackend::new(&path, (1000, 700)).into_drawing_area();
    let e = |err: DrawingAreaErrorKind<_>| LabError::Draw {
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
        let axes = Axes { lo, hi, x_desc: action, y_desc: "discrete actions per bin" };
        histogram_panel(&top, &set, &axes, &title, ADAPTIVE_COLOR, Some(uniform_per_bin))
            .map_err(e)?;
        let title = format!(
            "proto-actions of the adaptive evaluation ({} steps)",
            run.adaptive.protos.len()
        );
        let axes = Axes { lo, hi, x_desc: action, y_desc: "proto-actions per bin" };
        histogram_panel(&bottom, &protos, &axes, &title, UNIFORM_COLOR, None).map_err(e)?;
    } else {
        scatter_panel(&root, run, action).map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// A histogram panel's x range and axis names.
struct Axes<'a> {
    lo: f64,
    hi: f64,
    x_desc: &'a str,
    y_desc: &'a str,
}

fn histogram_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    counts: &[f64],
    axes: &Axes<'_>,
    title: &str,
    color: RGBColor,
    reference: Option<f64>,
) -> DrawResult<DB> {
    let (lo, hi) = (axes.lo, axes.hi);
    let top = counts.iter().copied().chain(reference).fold(1.0, f64::max) * 1.1;
    let width = (hi - lo) / counts.len() as f64;
    let mut chart = chart_on(area, title, lo..hi, 0.0..top)?;
    let x_fmt = fixed(tick_decimals(hi - lo, 10));
    // Counts: integer ticks, printed without decimals.
    paper_mesh!(chart)
        .x_desc(axes.x_desc)
        .x_label_formatter(&x_fmt)
        .y_desc(axes.y_desc)
        .y_labels(integer_labels(top))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()?;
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
    action: &str,
) -> DrawResult<DB> {
    register_bundled_font();
    let (x, y) = (run.low[0]..run.high[0], run.low[1]..run.high[1]);
    let area = area.titled(
        &format!("final adaptive set ({} points) over the proto-actions", run.final_set.len()),
        ("sans-serif", CAPTION),
    )?;
    // Equal aspect: the plotting area (the area less margins and label areas, no caption
    // since the title is drawn above) gets the box's width-to-height ratio, centred.
    let (w, h) = area.dim_in_pixel();
    let (fixed_w, fixed_h) = (20 + MARGIN_RIGHT + Y_LABEL_AREA, 20 + X_LABEL_AREA);
    let (pw, ph) = (w.saturating_sub(fixed_w) as f64, h.saturating_sub(fixed_h) as f64);
    let aspect = (x.end - x.start) / (y.end - y.start);
    let (pw2, ph2) = if pw / ph > aspect { (ph * aspect, ph) } else { (pw, pw / aspect) };
    let (dx, dy) = (((pw - pw2) / 2.0) as u32, ((ph - ph2) / 2.0) as u32);
    let area = area.margin(dy, dy, dx, dx);
    let mut chart = ChartBuilder::on(&area)
        .margin(10)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x.clone(), y.clone())?;
    let (x_fmt, y_fmt) =
        (fixed(tick_decimals(x.end - x.start, 10)), fixed(tick_decimals(y.end - y.start, 10)));
    paper_mesh!(chart)
        .x_desc(format!("{action}, axis 1"))
        .y_desc(format!("{action}, axis 2"))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .draw()?;
    // At most ~5 000 proto-actions drawn, light: more only turns the cloud solid.
    let stride = (run.adaptive.protos.len() / 2).div_ceil(5_000).max(1);
    let grey = BLACK.mix(0.25);
    chart
        .draw_series(
            run.adaptive
                .protos
                .chunks_exact(2)
                .step_by(stride)
                .map(|p| Circle::new((f64::from(p[0]), f64::from(p[1])), 1, grey.filled())),
        )?
        .label(if stride == 1 {
            format!("proto-actions (all {})", run.adaptive.protos.len() / 2)
        } else {
            format!("proto-actions (1 in {stride} drawn)")
        })
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    chart
        .draw_series(
            run.final_set.iter().map(|p| Circle::new((p[0], p[1]), 3, ADAPTIVE_COLOR.filled())),
        )?
        .label("discrete actions of the adaptive set")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, ADAPTIVE_COLOR.filled()));
    chart
        .configure_series_labels()
        .label_font(("sans-serif", TICKS))
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()?;
    Ok(())
}

/// `ratio_vs_size.{png,svg}`: mean |θ| and reward ratios (average after the first
/// adaptation) against the set size, one line per K ratio: each cell's geometric mean
/// over seeds with its 95% CI on the log scale (as the README's tables), 1 dashed.
pub(crate) fn ratio_figure(path: &Path, cells: &[LogRatioCell]) -> Result<(), LabError> {
    let size = (1300, 560);
    let svg = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    let res = if svg {
        draw_ratios(SVGBackend::new(path, size).into_drawing_area(), cells)
    } else {
        draw_ratios(BitMapBackend::new(path, size).into_drawing_area(), cells)
    };
    res.map_err(|reason| LabError::Draw { path: path.to_path_buf(), reason })
}

fn draw_ratios<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    cells: &[LogRatioCell],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (left, right) = root.split_horizontally(650);
    ratio_panel(&left, cells, |c| c.abs_theta, "mean |θ| adaptive / uniform (lower is better)")
        .map_err(e)?;
    ratio_panel(&right, cells, |c| c.reward, "mean reward adaptive / uniform (higher is better)")
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

/// The x positions of `ratio_vs_size`'s ticks: log2 of every set size in the grid, so
/// a 31-point cell is labelled 31 where it is drawn (whole log2 values labelled 32).
pub(crate) fn size_ticks(cells: &[LogRatioCell]) -> Vec<f64> {
    let mut points: Vec<usize> = cells.iter().map(|c| c.points.max(1)).collect();
    points.sort_unstable();
    points.dedup();
    points.into_iter().map(|p| (p as f64).log2()).collect()
}

/// A size tick's label: the size whose log2 the tick is.
pub(crate) fn size_label(x: f64) -> String {
    format!("{:.0}", x.exp2())
}

/// The x axis of `ratio_vs_size`: log2(points), with its ticks at [`size_ticks`] and
/// labelled with the sizes (plotters' own axis picks round positions, 32 for 31).
struct SizeAxis {
    range: RangedCoordf64,
    ticks: Vec<f64>,
}

impl Ranged for SizeAxis {
    type FormatOption = plotters::coord::ranged1d::NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.range.map(value, limit)
    }

    fn key_points<Hint: plotters::coord::ranged1d::KeyPointHint>(&self, _hint: Hint) -> Vec<f64> {
        self.ticks.clone()
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.range.range()
    }
}

impl plotters::coord::ranged1d::ValueFormatter<f64> for SizeAxis {
    fn format(value: &f64) -> String {
        size_label(*value)
    }
}

/// (K ratio, x, centre, CI low, CI high) of each drawable cell of one metric.
type RatioMarker = (f64, f64, f64, f64, f64);

/// One metric of a cell: its centre and, with more than one seed, its CI.
type RatioMetric = fn(&LogRatioCell) -> (f64, Option<(f64, f64)>);

fn ratio_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    cells: &[LogRatioCell],
    metric: RatioMetric,
    title: &str,
) -> DrawResult<DB> {
    let mut k_ratios: Vec<f64> = cells.iter().map(|c| c.k_ratio).collect();
    k_ratios.sort_by(f64::total_cmp);
    k_ratios.dedup();
    // x is log2(points) on a linear axis, ticked at the grid's sizes: plotters' log axis
    // labels only powers of ten, which a 15..511 grid mostly lacks. K ratios are dodged
    // so their CI bars stay apart.
    let nk = k_ratios.len().max(1) as f64;
    let dodge = |kr: f64| {
        let i = k_ratios.iter().position(|&k| k == kr).unwrap_or(0) as f64;
        (i - (nk - 1.0) / 2.0) * 0.06
    };
    let ticks = size_ticks(cells);
    let lo_x = ticks.first().copied().unwrap_or(0.0) - 0.5;
    let hi_x = ticks.last().copied().unwrap_or(0.0) + 0.5;
    let vals: Vec<RatioMarker> = cells
        .iter()
        .filter_map(|c| {
            let (m, ci) = metric(c);
            let x = (c.points.max(1) as f64).log2() + dodge(c.k_ratio);
            let (lo, hi) = ci.unwrap_or((m, m));
            m.is_finite().then_some((c.k_ratio, x, m, lo, hi))
        })
        .collect();
    let lo_y = vals.iter().map(|v| v.3).fold(1.0, f64::min);
    let hi_y = vals.iter().map(|v| v.4).fold(1.0, f64::max);
    let pad = ((hi_y - lo_y) * 0.1).max(0.02);
    // Headroom above the data for the legend (a line per K ratio), which otherwise
    // covers the tops of the largest sizes' CI bars.
    let legend_room = (hi_y - lo_y + 2.0 * pad) * (0.08 * nk + 0.04);
    let (lo_y, hi_y) = (lo_y - pad, hi_y + pad + legend_room);
    register_bundled_font();
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", CAPTION))
        .margin(10)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(SizeAxis { range: (lo_x..hi_x).into(), ticks }, lo_y..hi_y)?;
    let y_fmt = fixed(tick_decimals(hi_y - lo_y, 10));
    paper_mesh!(chart)
        .x_desc("set size (points, log scale)")
        .y_desc("ratio, geometric mean over seeds, 95% CI")
        .y_label_formatter(&y_fmt)
        .draw()?;
    chart.draw_series(DashedLineSeries::new(
        [(lo_x, 1.0), (hi_x, 1.0)],
        6,
        4,
        ShapeStyle::from(&BLACK.mix(0.6)).stroke_width(1),
    ))?;
    for (i, &kr) in k_ratios.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let mut pts: Vec<RatioMarker> = vals.iter().filter(|v| v.0 == kr).copied().collect();
        pts.sort_by(|a, b| a.1.total_cmp(&b.1));
        chart
            .draw_series(LineSeries::new(pts.iter().map(|p| (p.1, p.2)), color.stroke_width(2)))?
            .label(format!("K = {:.0}% of the set", kr * 100.0))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        // CI bars drawn as paths: plotters' ErrorBar needs a feature the workspace lacks.
        let with_ci = || pts.iter().filter(|p| p.4 > p.3);
        chart.draw_series(
            with_ci().map(|p| PathElement::new([(p.1, p.3), (p.1, p.4)], color.stroke_width(2))),
        )?;
        for end in [3, 4] {
            chart.draw_series(with_ci().map(|p| {
                let y = if end == 3 { p.3 } else { p.4 };
                PathElement::new([(p.1 - 0.04, y), (p.1 + 0.04, y)], color.stroke_width(2))
            }))?;
        }
        chart.draw_series(pts.iter().map(|p| Circle::new((p.1, p.2), 4, color.filled())))?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", TICKS))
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
    fn tick_labels_carry_the_decimals_their_step_needs() {
        // The defects seen: returns printed "500.0", counts "16.0".
        assert_eq!(tick_decimals(550.0, 10), 0);
        assert_eq!(tick_decimals(17.6, 10), 0);
        assert_eq!(tick_decimals(10_000.0, 10), 0);
        assert_eq!(tick_decimals(5.0, 10), 1);
        assert_eq!(tick_decimals(0.0066, 10), 3);
        assert_eq!(tick_decimals(0.1, 10), 2);
        // The search ends on a decade's first step (0.01 here): 0.02 → 2 decimals.
        assert_eq!(tick_decimals(0.15, 10), 2);
        assert_eq!(tick_decimals(1.5, 10), 1);
        assert_eq!(integer_labels(3.3), 4);
        assert_eq!(integer_labels(550.0), 10);
    }

    #[test]
    fn the_size_axis_is_ticked_at_the_grid_sizes() {
        let cell = |points| LogRatioCell {
            points,
            k_ratio: 0.1,
            seeds: 2,
            abs_theta: (1.0, None),
            reward: (1.0, None),
        };
        let ticks = size_ticks(&[cell(63), cell(31), cell(31)]);
        let labels: Vec<String> = ticks.iter().map(|&x| size_label(x)).collect();
        assert_eq!(labels, ["31", "63"]);
        assert!((ticks[0] - 31f64.log2()).abs() < 1e-12);
    }

    #[test]
    fn the_return_axis_fits_the_returns_not_zero() {
        // Four episodes of about 490-500 (a 2 000-step evaluation of 500-step episodes).
        let r = fitted_range([492.0, 499.5, 495.0, 497.0].into_iter(), 0.35);
        assert!(r.start > 480.0 && r.start < 492.0, "{r:?}");
        assert!(r.end > 499.5 && r.end < 515.0, "{r:?}");
        // A flat series still gets a height; nothing drawable gives a unit range.
        let flat = fitted_range([1.0, 1.0].into_iter(), 0.0);
        assert!(flat.start < 1.0 && flat.end > 1.0);
        assert_eq!(fitted_range([f64::NAN].into_iter(), 0.0), 0.0..1.0);
    }

    #[test]
    fn running_mean_is_trailing() {
        assert_eq!(running_mean(&[2.0, 4.0, 6.0, 8.0], 2), vec![2.0, 3.0, 5.0, 7.0]);
    }
}
