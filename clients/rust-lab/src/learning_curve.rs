//! The learning curve of `adaspace-agent train` runs, from the files a run writes:
//! `metrics.csv` (one row per training episode) and `evaluations.csv` (one row per
//! periodic greedy evaluation). x is the environment step, y the return: each episode's
//! return faint, its running mean over [`SMOOTHING`] episodes, and the greedy
//! evaluations as points; several runs overlay in the palette's colours.
//!
//! It lives here rather than in the agent so that the agent links no plotting crate:
//! `train` writes the two CSV files as it goes (they are the curve's data, readable by
//! any tool) and names this command when it finishes.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::error::io_error;
use crate::experiment::figures::{
    fitted_range, integer_labels, paper_mesh, register_bundled_font, tick_decimals, CAPTION,
    PALETTE, TICKS,
};
use crate::LabError;

/// Episodes in the running mean of the training returns.
pub const SMOOTHING: usize = 10;

/// One training run's curve.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// The run directory's name.
    pub label: String,
    /// (total steps at the episode's end, episode return).
    pub episodes: Vec<(f64, f64)>,
    /// (total steps, mean greedy return).
    pub evaluations: Vec<(f64, f64)>,
}

impl Curve {
    /// The running mean of the episode returns over [`SMOOTHING`] episodes.
    pub fn smoothed(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(self.episodes.len());
        let mut sum = 0.0;
        for (i, &(x, y)) in self.episodes.iter().enumerate() {
            sum += y;
            if i >= SMOOTHING {
                sum -= self.episodes[i - SMOOTHING].1;
            }
            out.push((x, sum / (i + 1).min(SMOOTHING) as f64));
        }
        out
    }
}

/// Two columns of a CSV file by header name, as numbers (rows whose cells do not parse
/// are an error naming the line).
fn columns(path: &Path, x: &str, y: &str) -> Result<Vec<(f64, f64)>, LabError> {
    let bad = |reason: String| LabError::Results { path: path.to_path_buf(), reason };
    let mut reader = csv::Reader::from_path(path)
        .map_err(|source| LabError::Csv { path: path.to_path_buf(), cause: source })?;
    let header = reader
        .headers()
        .map_err(|source| LabError::Csv { path: path.to_path_buf(), cause: source })?
        .clone();
    let col = |name: &str| {
        header.iter().position(|h| h == name).ok_or_else(|| bad(format!("no column {name:?}")))
    };
    let (xi, yi) = (col(x)?, col(y)?);
    let mut out = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let record =
            record.map_err(|source| LabError::Csv { path: path.to_path_buf(), cause: source })?;
        let num = |c: usize| -> Result<f64, LabError> {
            let text = record.get(c).unwrap_or("");
            text.parse().map_err(|_| {
                bad(format!("line {}, column {}: not a number: {text:?}", i + 2, c + 1))
            })
        };
        out.push((num(xi)?, num(yi)?));
    }
    Ok(out)
}

/// Reads the curve of the `train` run in `dir`; a run without periodic evaluations
/// (`--eval-every 0`) has an empty `evaluations.csv` or none.
pub fn read_run(dir: &Path) -> Result<Curve, LabError> {
    let episodes = columns(&dir.join("metrics.csv"), "total_steps", "return")?;
    let evals = dir.join("evaluations.csv");
    let evaluations =
        if evals.exists() { columns(&evals, "total_steps", "mean_return")? } else { Vec::new() };
    let label = dir
        .file_name()
        .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
    Ok(Curve { label, episodes, evaluations })
}

/// The axes' ranges: x from 0 to the last step any run reached, y fitted to every
/// return drawn (with room for the legend above).
pub fn axes(curves: &[Curve]) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let points = || curves.iter().flat_map(|c| c.episodes.iter().chain(&c.evaluations));
    let x_max = points().map(|p| p.0).fold(1.0, f64::max);
    let y = fitted_range(points().map(|p| p.1), 0.08 * curves.len() as f64 + 0.12);
    (0.0..x_max, y)
}

/// Draws `curves` into `out/learning_curve.{png,svg}`; returns the files written.
pub fn draw(out: &Path, curves: &[Curve]) -> Result<Vec<PathBuf>, LabError> {
    std::fs::create_dir_all(out).map_err(io_error(out))?;
    let paths = [out.join("learning_curve.png"), out.join("learning_curve.svg")];
    for path in &paths {
        let size = (1000, 560);
        let res = if path.extension().is_some_and(|e| e == "svg") {
            draw_on(SVGBackend::new(path, size).into_drawing_area(), curves)
        } else {
            draw_on(BitMapBackend::new(path, size).into_drawing_area(), curves)
        };
        res.map_err(|reason| LabError::Draw { path: path.clone(), reason })?;
    }
    Ok(paths.to_vec())
}

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    curves: &[Curve],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |err: DrawingAreaErrorKind<DB::ErrorType>| err.to_string();
    register_bundled_font();
    root.fill(&WHITE).map_err(e)?;
    let (x, y) = axes(curves);
    let (x_span, y_span) = (x.end - x.start, y.end - y.start);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "learning curve: return per episode (mean of {SMOOTHING}) and greedy evaluations"
            ),
            ("sans-serif", CAPTION),
        )
        .margin(10)
        .margin_right(30)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x, y)
        .map_err(e)?;
    let y_decimals = tick_decimals(y_span, 10);
    paper_mesh!(chart)
        .x_desc("environment steps")
        .x_labels(integer_labels(x_span))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_desc("return")
        .y_label_formatter(&|v| format!("{v:.y_decimals$}"))
        .draw()
        .map_err(e)?;
    for (i, c) in curves.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(c.episodes.iter().copied(), color.mix(0.25)))
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(c.smoothed(), color.stroke_width(2)))
            .map_err(e)?
            .label(format!("{} (training)", c.label))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        if !c.evaluations.is_empty() {
            chart
                .draw_series(c.evaluations.iter().map(|&p| Circle::new(p, 5, color.filled())))
                .map_err(e)?
                .label(format!("{} (greedy evaluation)", c.label))
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, color.filled()));
        }
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", TICKS))
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_run(dir: &Path) {
        std::fs::create_dir_all(dir).unwrap();
        let mut metrics = String::from(adaspace_agent::agent::EpisodeRecord::CSV_HEADER);
        for (i, ret) in [20.0, 40.0, 60.0, 500.0].iter().enumerate() {
            let steps = [20, 60, 120, 620][i];
            metrics.push_str(&format!("\n{i},{steps},0,{ret},0.01,NaN,0.1,1"));
        }
        std::fs::write(dir.join("metrics.csv"), metrics + "\n").unwrap();
        let evals = format!(
            "{}\n100,1.0,55.0,55,0.02\n600,2.0,480.0,480,0.01\n",
            adaspace_agent::agent::EvalRecord::CSV_HEADER
        );
        std::fs::write(dir.join("evaluations.csv"), evals).unwrap();
    }

    #[test]
    fn a_train_runs_files_read_back_as_its_curve_and_draw() {
        let root = tempfile::tempdir().unwrap();
        let run = root.path().join("cartpole-s0");
        write_run(&run);
        let curve = read_run(&run).unwrap();
        assert_eq!(curve.label, "cartpole-s0");
        assert_eq!(curve.episodes[3], (620.0, 500.0));
        assert_eq!(curve.evaluations, vec![(100.0, 55.0), (600.0, 480.0)]);
        // The running mean of the first episodes is over those there are.
        assert_eq!(curve.smoothed()[1], (60.0, 30.0));
        let (x, y) = axes(std::slice::from_ref(&curve));
        assert_eq!(x, 0.0..620.0);
        assert!(y.start < 20.0 && y.end > 500.0, "{y:?}");
        let files = draw(&run, &[curve]).unwrap();
        for f in files {
            assert!(std::fs::metadata(&f).unwrap().len() > 1000, "{}", f.display());
        }
    }

    #[test]
    fn a_missing_column_names_the_file_and_the_column() {
        let root = tempfile::tempdir().unwrap();
        std::fs::write(root.path().join("metrics.csv"), "episode,steps\n0,1\n").unwrap();
        let err = read_run(root.path()).unwrap_err().to_string();
        assert!(err.contains("metrics.csv") && err.contains("\"total_steps\""), "{err}");
    }
}
