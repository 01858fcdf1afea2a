//! `adaspace adapt`: adapt a discrete set to a CSV file of samples, offline. Other tools
//! script this command, so its flags and output lines are an interface: one line per
//! iteration (`iteration`, `size`, `pruned`, `expanded`, `sample ME`), or one JSON object
//! per line with `--json`.

use std::{fs, path::PathBuf, time::Instant};

use clap::Args;
use serde::Serialize;

#[cfg(feature = "plot")]
use crate::plot;
use adaspace_core::samples::{self, SamplesError};
use adaspace_core::{
    self as space, Bounds, ErrorFn, Limits, PointSet, SpaceError, Tree, TreeConfig,
};

/// Flags of `adaspace adapt`.
#[derive(Debug, Clone, Args)]
pub struct AdaptArgs {
    /// Dimensions of the samples.
    #[arg(long)]
    pub dims: usize,
    /// k: the number of discrete points.
    #[arg(long)]
    pub size: usize,
    /// Samples: CSV, one point per line, no header (unit cube unless --low/--high).
    #[arg(long)]
    pub samples: PathBuf,
    /// direct, square, sqrt or power:P.
    #[arg(long, default_value = "direct")]
    pub error_fn: ErrorFn,
    /// Adaptation iterations over the same samples.
    #[arg(long, default_value_t = 10)]
    pub iterations: u32,
    /// Lower corner of the box the samples are in (comma-separated).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, requires = "high")]
    pub low: Option<Vec<f64>>,
    /// Upper corner of the box the samples are in (comma-separated).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, requires = "low")]
    pub high: Option<Vec<f64>>,
    /// Deepest tree level.
    #[arg(long, default_value_t = Limits::DEFAULT_MAX_DEPTH)]
    pub max_depth: u32,
    /// Write the final points here (same coordinates as the input).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Draw a figure (.svg or .png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Also report the mean error on these samples (e.g. a held-out test set).
    #[arg(long)]
    pub test: Option<PathBuf>,
    /// One JSON object per line instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Refuses a figure this build cannot draw before any work is done, so a long run never
/// ends in a backend error.
fn check_plot_target(path: &std::path::Path) -> Result<(), AdaptCmdError> {
    if !cfg!(feature = "plot") {
        return Err(AdaptCmdError::NoPlotting { path: path.to_owned() });
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("svg" | "png") => Ok(()),
        _ => Err(AdaptCmdError::PlotFormat { path: path.to_owned() }),
    }
}

/// Why `adaspace adapt` failed.
#[derive(Debug, thiserror::Error)]
pub enum AdaptCmdError {
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Samples { path: PathBuf, source: SamplesError },
    #[error(transparent)]
    Space(#[from] SpaceError),
    #[error("writing {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("plot {path}: {reason}")]
    Plot { path: PathBuf, reason: String },
    #[error("--plot {path}: this adaspace was built without the `plot` feature, so it draws no figures (build with default features)")]
    NoPlotting { path: PathBuf },
    #[error("--plot {path}: unsupported figure format; use a .svg or .png file name")]
    PlotFormat { path: PathBuf },
}

#[derive(Serialize)]
struct Line<'a> {
    event: &'a str,
    #[serde(flatten)]
    report: &'a space::IterationReport,
}

#[derive(Serialize)]
struct Summary {
    event: &'static str,
    samples: usize,
    iterations: usize,
    stop: space::StopReason,
    best_iteration: u32,
    initial_size: usize,
    initial_mean_error: f64,
    final_size: usize,
    final_mean_error: f64,
    uniform_grid_size: usize,
    uniform_grid_mean_error: f64,
    test_mean_error: Option<f64>,
    test_uniform_tree_mean_error: Option<f64>,
    seconds: f64,
}

fn load(path: &PathBuf, dims: usize, bounds: &Bounds) -> Result<Vec<f64>, AdaptCmdError> {
    let text = fs::read_to_string(path)
        .map_err(|source| AdaptCmdError::Read { path: path.clone(), source })?;
    let rows = samples::parse_csv(&text, dims)
        .map_err(|source| AdaptCmdError::Samples { path: path.clone(), source })?;
    let mut unit = Vec::new();
    bounds.import_batch("samples", &rows, &mut unit)?;
    Ok(unit)
}

/// Runs the command, printing to stdout.
pub fn run(args: &AdaptArgs) -> Result<(), AdaptCmdError> {
    let started = Instant::now();
    if let Some(path) = &args.plot {
        check_plot_target(path)?;
    }
    let limits = Limits::default();
    let bounds = match (&args.low, &args.high) {
        (Some(l), Some(h)) => Bounds::new(l.clone(), h.clone(), &limits)?,
        _ => Bounds::unit(args.dims, &limits)?,
    };
    if bounds.dims() != args.dims {
        return Err(SpaceError::Dims { got: bounds.dims(), max: args.dims }.into());
    }
    let train = load(&args.samples, args.dims, &bounds)?;
    let cfg = TreeConfig {
        dims: args.dims,
        size: args.size,
        error_fn: args.error_fn,
        max_depth: args.max_depth,
    };
    let mut tree = Tree::new(cfg, &limits)?;
    let initial = PointSet::from_tree(&tree, &bounds, 0);
    let outcome = space::adapt(&mut tree, &train, args.iterations);
    let set = PointSet::from_tree(&tree, &bounds, 1);

    for r in &outcome.iterations {
        if args.json {
            let line = serde_json::to_string(&Line { event: "iteration", report: r })
                .expect("reports serialize");
            println!("{line}");
        } else {
            println!(
                "iteration {:>3}  size {:>7}  pruned {:>7}  expanded {:>7}  sample ME {:.7}",
                r.iteration, r.size, r.pruned, r.expanded, r.sample_mean_error
            );
        }
    }
    let grid = space::baseline::uniform_grid(args.dims, args.size, &limits)?;
    let test = args.test.as_ref().map(|p| load(p, args.dims, &bounds)).transpose()?;
    let summary = Summary {
        event: "summary",
        samples: outcome.samples,
        iterations: outcome.iterations.len(),
        stop: outcome.stop,
        best_iteration: outcome.best_iteration,
        initial_size: outcome.initial_size,
        initial_mean_error: outcome.initial_mean_error,
        final_size: outcome.final_size,
        final_mean_error: outcome.final_mean_error,
        uniform_grid_size: grid.len(),
        uniform_grid_mean_error: grid.mean_error(&train, args.error_fn),
        test_mean_error: test.as_ref().map(|t| set.mean_error(t, args.error_fn)),
        test_uniform_tree_mean_error: test.as_ref().map(|t| initial.mean_error(t, args.error_fn)),
        seconds: started.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary).expect("summary serializes"));
    } else {
        println!(
            "stopped: {} after {} iterations; best iteration {}; size {} -> {}; sample ME {:.7} -> {:.7} (uniform grid of {}: {:.7})",
            outcome.stop.as_str(),
            summary.iterations,
            summary.best_iteration,
            summary.initial_size,
            summary.final_size,
            summary.initial_mean_error,
            summary.final_mean_error,
            summary.uniform_grid_size,
            summary.uniform_grid_mean_error,
        );
        if let (Some(t), Some(u)) = (summary.test_mean_error, summary.test_uniform_tree_mean_error)
        {
            println!("test ME {t:.7} (uniform tree {u:.7})");
        }
    }
    if let Some(path) = &args.out {
        let exported: Vec<f64> = set.box_points().to_vec();
        fs::write(path, samples::to_csv(&exported, args.dims))
            .map_err(|source| AdaptCmdError::Write { path: path.clone(), source })?;
    }
    #[cfg(feature = "plot")]
    if let Some(path) = &args.plot {
        plot::adapt_figure(
            path,
            &plot::AdaptFigure {
                dims: args.dims,
                samples: &train,
                set: &PointSet::from_tree(&tree, &Bounds::unit(args.dims, &limits)?, 1),
                outcome: &outcome,
                uniform_grid_mean_error: summary.uniform_grid_mean_error,
            },
        )
        .map_err(|reason| AdaptCmdError::Plot { path: path.clone(), reason })?;
    }
    Ok(())
}
