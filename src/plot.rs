//! Figures for `adaspace adapt --plot`: what a person wants to see of an adaptation.
//! Left: the shape (1-D: the tree by level over the sample histogram and the point
//! density; 2-D and up: the points over the samples, first two axes). Right: the sample
//! mean error per iteration, and the held-out one when the run validated, against the
//! uniform grid. SVG or PNG by file extension.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use adaspace_core::{AdaptOutcome, PointSet};

/// Everything a figure shows; coordinates in the unit cube.
#[derive(Debug)]
pub struct AdaptFigure<'a> {
    pub dims: usize,
    pub samples: &'a [f64],
    pub set: &'a PointSet,
    pub outcome: &'a AdaptOutcome,
    /// The starting shape's held-out mean error, when the run held samples out.
    pub holdout_before: Option<f64>,
    pub uniform_grid_mean_error: f64,
}

/// Registers the bundled DejaVu Sans as plotters' "sans-serif", once per process, so text
/// renders without fontconfig or any font installed on the machine.
pub fn register_bundled_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped by the `dejavu` crate; a failure
        // here would mean a broken dependency, and text would then be skipped, not wrong.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

/// Draws `fig` to `path` (`.svg`, otherwise PNG).
pub fn adapt_figure(path: &Path, fig: &AdaptFigure<'_>) -> Result<(), String> {
    register_bundled_font();
    let size = (1400, 600);
    let svg = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("svg"));
    // An SVG keeps every sample dot as an element: thinned harder, it stays ~300 KB.
    if svg {
        draw(SVGBackend::new(path, size).into_drawing_area(), fig, 2_500)
    } else {
        draw(BitMapBackend::new(path, size).into_drawing_area(), fig, 20_000)
    }
}

/// Font sizes, px: captions, axis names, tick labels.
const CAPTION: u32 = 22;
const DESC: u32 = 18;
const TICKS: u32 = 15;

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    fig: &AdaptFigure<'_>,
    max_samples: usize,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    root.fill(&WHITE).map_err(e)?;
    if fig.dims == 1 {
        let (left, right) = root.split_horizontally(760);
        shape_1d(&left, fig).map_err(e)?;
        error_curve(&right, fig).map_err(e)?;
    } else {
        // The unit square drawn square: its plotting area is as wide as it is high.
        let (left, right) = root.split_horizontally(600);
        shape_2d(&left, fig, max_samples).map_err(e)?;
        error_curve(&right, fig).map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The mesh every panel uses: the major grid only, light, and readable tick labels.
macro_rules! mesh {
    ($chart:expr) => {
        $chart
            .configure_mesh()
            .light_line_style(TRANSPARENT)
            .bold_line_style(BLACK.mix(0.12))
            .label_style(("sans-serif", TICKS))
            .axis_desc_style(("sans-serif", DESC))
    };
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn shape_1d<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &AdaptFigure<'_>,
) -> DrawResult<DB> {
    let (top, bottom) = area.split_vertically(300);
    let bins = 100usize;
    let mut hist = vec![0usize; bins];
    for &x in fig.samples {
        hist[((x * bins as f64) as usize).min(bins - 1)] += 1;
    }
    let mut density = vec![0usize; bins];
    for &x in fig.set.unit_points() {
        density[((x * bins as f64) as usize).min(bins - 1)] += 1;
    }
    let total_s = fig.samples.len().max(1) as f64;
    let total_p = fig.set.len().max(1) as f64;
    let peak = hist
        .iter()
        .map(|&h| h as f64 / total_s)
        .chain(density.iter().map(|&d| d as f64 / total_p))
        .fold(0.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&top)
        .caption("where the samples fall and where the points are", ("sans-serif", CAPTION))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..1f64, 0f64..peak.max(1e-9))?;
    mesh!(chart).y_desc("fraction per bin").draw()?;
    let w = 1.0 / bins as f64;
    let grey = RGBColor(190, 190, 190);
    chart
        .draw_series(hist.iter().enumerate().map(|(i, &h)| {
            Rectangle::new(
                [(i as f64 * w, 0.0), ((i + 1) as f64 * w, h as f64 / total_s)],
                grey.filled(),
            )
        }))?
        .label(format!("samples ({})", fig.samples.len()))
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], grey.filled()));
    chart
        .draw_series(LineSeries::new(
            density.iter().enumerate().map(|(i, &d)| ((i as f64 + 0.5) * w, d as f64 / total_p)),
            BLUE.stroke_width(2),
        ))?
        .label(format!("points ({})", fig.set.len()))
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    legend(&mut chart, SeriesLabelPosition::UpperRight)?;

    let max_level = fig.set.levels().iter().copied().max().unwrap_or(0) as f64;
    let mut tree = ChartBuilder::on(&bottom)
        .caption(format!("the tree by level ({} points)", fig.set.len()), ("sans-serif", CAPTION))
        .margin(10)
        .x_label_area_size(50)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..1f64, (max_level + 0.5)..-0.5f64)?;
    // Levels are integers: one tick each (up to 13), printed without decimals.
    mesh!(tree)
        .y_labels((max_level as usize + 1).min(13))
        .y_label_formatter(&|v| format!("{}", v.round() as i64))
        .y_desc("level")
        .x_desc("unit-cube coordinate")
        .draw()?;
    tree.draw_series(
        fig.set
            .unit_points()
            .iter()
            .zip(fig.set.levels())
            .map(|(&x, &l)| Circle::new((x, l as f64), 2, BLUE.filled())),
    )?;
    Ok(())
}

fn shape_2d<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &AdaptFigure<'_>,
    max_samples: usize,
) -> DrawResult<DB> {
    let caption = if fig.dims == 2 {
        format!("{} points over the samples", fig.set.len())
    } else {
        format!("{} points over the samples (axes 0 and 1 of {})", fig.set.len(), fig.dims)
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", CAPTION))
        .margin(10)
        .margin_right(25)
        .x_label_area_size(50)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)?;
    mesh!(chart).x_desc("axis 0 (unit cube)").y_desc("axis 1 (unit cube)").draw()?;
    // At most `max_samples` samples are drawn, light: the density shows, the points on top.
    let n = fig.dims;
    let stride = (fig.samples.len() / n).div_ceil(max_samples).max(1);
    let grey = RGBAColor(120, 120, 120, 0.35);
    chart
        .draw_series(
            fig.samples
                .chunks_exact(n)
                .step_by(stride)
                .map(move |p| Circle::new((p[0], p[1]), 1, grey.filled())),
        )?
        .label(if stride == 1 {
            format!("samples (all {})", fig.samples.len() / n)
        } else {
            format!("samples (1 in {stride} drawn)")
        })
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    // Points that project onto the same spot draw the same opaque dot, so one of each is
    // drawn: in 3-D and up many tree points share their first two coordinates (4 681
    // points in 4-D made a 680 KB SVG). A 1/4096 grid is far below a pixel here.
    let mut seen = std::collections::HashSet::new();
    let distinct: Vec<(f64, f64)> = fig
        .set
        .unit_points()
        .chunks_exact(n)
        .map(|p| (p[0], p[1]))
        .filter(|p| seen.insert(((p.0 * 4096.0) as i64, (p.1 * 4096.0) as i64)))
        .collect();
    let label = if distinct.len() == fig.set.len() {
        "discrete actions (points)".to_owned()
    } else {
        format!("discrete actions ({} distinct in this projection)", distinct.len())
    };
    chart
        .draw_series(distinct.iter().map(|&p| Circle::new(p, 2, BLUE.filled())))?
        .label(label)
        .legend(|(x, y)| Circle::new((x + 10, y), 3, BLUE.filled()));
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    Ok(())
}

/// Every panel's legend: readable labels on a mostly opaque box.
fn legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", TICKS))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .position(position)
        .draw()
}

fn error_curve<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    fig: &AdaptFigure<'_>,
) -> DrawResult<DB> {
    let o = fig.outcome;
    let mut curve = vec![(0u32, o.initial_mean_error)];
    curve.extend(o.iterations.iter().map(|r| (r.iteration, r.sample_mean_error)));
    let held: Vec<(u32, f64)> = fig
        .holdout_before
        .map(|h| {
            std::iter::once((0, h))
                .chain(
                    o.iterations
                        .iter()
                        .filter_map(|r| r.holdout_mean_error.map(|e| (r.iteration, e))),
                )
                .collect()
        })
        .unwrap_or_default();
    let top =
        curve.iter().chain(&held).map(|c| c.1).fold(fig.uniform_grid_mean_error, f64::max) * 1.1;
    let last = curve.last().map_or(1, |c| c.0).max(1);
    let mut chart = ChartBuilder::on(area)
        .caption("sample mean error per iteration", ("sans-serif", CAPTION))
        .margin(10)
        .margin_right(30)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(0u32..last, 0f64..top.max(1e-12))?;
    mesh!(chart)
        .x_labels((last as usize + 1).min(12))
        .x_desc("iteration (0 = initial uniform tree)")
        .y_desc("sample mean error (unit-cube distance)")
        .draw()?;
    chart
        .draw_series(LineSeries::new(curve.iter().copied(), BLUE.stroke_width(2)))?
        .label("adaptive tree")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    chart.draw_series(curve.iter().map(|&(i, e)| Circle::new((i, e), 3, BLUE.filled())))?;
    if !held.is_empty() {
        let green = RGBColor(0, 140, 60);
        chart
            .draw_series(LineSeries::new(held.iter().copied(), green.stroke_width(2)))?
            .label("held-out samples (the driver chooses by these)")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], green.stroke_width(2)));
        let kept = o.best_iteration;
        chart.draw_series(
            held.iter()
                .filter(|c| c.0 == kept)
                .map(|&(i, e)| Circle::new((i, e), 5, green.filled())),
        )?;
    }
    chart
        .draw_series(LineSeries::new(
            [(0, fig.uniform_grid_mean_error), (last, fig.uniform_grid_mean_error)],
            RED.stroke_width(1),
        ))?
        .label("uniform grid, same size")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
    // Middle right: the curves start at the top left and fall, and the uniform grid's
    // line runs along the top, which an upper-right legend covered.
    legend(&mut chart, SeriesLabelPosition::MiddleRight)?;
    Ok(())
}
