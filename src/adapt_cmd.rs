//! `adaspace adapt`: adapt a discrete set to a CSV file of samples, offline. Other tools
//! script this command, so its flags and output lines are an interface: one line per
//! iteration (`iteration`, `size`, `pruned`, `expanded`, `sample ME`, and `held-out ME`
//! with validation), or one JSON object per line with `--json`.
//!
//! Every exact error here comes from the tree's own nearest-point search and the grid's
//! closed form; a k-d tree is built only for `--out` or `--plot`, so a run costs little
//! more than parsing its files.

use std::{fs, path::PathBuf, time::Instant};

use clap::Args;
use serde::Serialize;

#[cfg(feature = "plot")]
use crate::plot;
use adaspace_core::baseline::UniformGrid;
use adaspace_core::refine::{refine, RefineOptions, RefineReport};
use adaspace_core::samples::{self, SamplesError};
use adaspace_core::{
    self as space, AdaptOptions, Bounds, ErrorFn, Expansion, Holdout, Limits, PointSet, SpaceError,
    Split, Tree, TreeConfig, UpdateRules,
};

/// The most refinement steps a run may ask for (a session's limit too).
const MAX_REFINE_STEPS: u32 = RefineOptions::MAX_STEPS;

fn parse_holdout(s: &str) -> Result<Holdout, SpaceError> {
    // A text that is no number at all gets the same message as an out-of-range one.
    Holdout::new(s.trim().parse::<f64>().unwrap_or(f64::NAN))
}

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
    /// Adaptation iterations over the same samples. Offline fitting converges over
    /// several; a server session's default is one per adaptation, the safe schedule
    /// for an agent acting through the set.
    #[arg(long, default_value_t = 10)]
    pub iterations: u32,
    /// Fraction of the samples held out (every 1/F-th) to choose the shape on, in
    /// [0, 0.9]; 0 adapts on all samples and chooses by their error.
    #[arg(long, default_value = "0.2", value_parser = parse_holdout)]
    pub holdout: Holdout,
    /// Coverage floor: no node at a level <= L is pruned, so every point stays within half a level-L cell of a point (0 = none).
    #[arg(long, default_value_t = 0)]
    pub min_level: u32,
    /// demand (grow where samples fell, the size stays k) or thesis (the thesis's update
    /// exactly, as its reference implementation runs it).
    #[arg(long, default_value = "demand")]
    pub expansion: Expansion,
    /// How a node expands: full (along every axis, 2^n children; up to 16 dims) or
    /// widest (along one axis: a binary tree whose size moves one point at a time, any
    /// dims, demand only). Unset: full up to 16 dims, widest above.
    #[arg(long)]
    pub split: Option<Split>,
    /// Refinement steps after the driver: Lloyd-style steps that move the points off
    /// the tree's lattice towards k-means (each kept only if it lowers its samples'
    /// error; the held-out samples pick the step kept). 0: the lattice points, as the
    /// tree holds them. --out, --plot and --test use the refined points.
    #[arg(long, default_value_t = RefineOptions::default().max_steps,
        value_parser = clap::value_parser!(u32).range(0..=i64::from(MAX_REFINE_STEPS)))]
    pub refine_steps: u32,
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
    /// Draw a figure (.svg or .png). Without a file name: runs/adapt/<samples' stem>.png
    /// (runs/ is where the project's commands write what they make; git ignores it).
    #[arg(long, value_name = "FIGURE", num_args = 0..=1)]
    pub plot: Option<Option<PathBuf>>,
    /// Also report the mean error on these samples (e.g. a held-out test set).
    #[arg(long)]
    pub test: Option<PathBuf>,
    /// One JSON object per line instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Where `--plot` with no file name draws, relative to the working directory.
pub const DEFAULT_PLOT_DIR: &str = "runs/adapt";

/// The figure `args` asks for, if any: the named file, or the default one under
/// [`DEFAULT_PLOT_DIR`] named after the samples file.
fn plot_target(args: &AdaptArgs) -> Option<PathBuf> {
    let named = args.plot.clone()?;
    Some(named.unwrap_or_else(|| {
        let stem = args.samples.file_stem().map_or("adapt".into(), |s| s.to_string_lossy());
        PathBuf::from(DEFAULT_PLOT_DIR).join(format!("{stem}.png"))
    }))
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
    #[error("{path}: {cause}")]
    Read { path: PathBuf, cause: std::io::Error },
    #[error("{path}: {cause}")]
    Samples { path: PathBuf, cause: SamplesError },
    #[error(transparent)]
    Space(#[from] SpaceError),
    #[error("writing {path}: {cause}")]
    Write { path: PathBuf, cause: std::io::Error },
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
    expansion: Expansion,
    split: Split,
    min_level: u32,
    size: usize,
    initial_size: usize,
    initial_mean_error: f64,
    final_size: usize,
    final_mean_error: f64,
    /// `size - final_size`: points the depth limit (or the thesis mode) left unplaced.
    unplaced: usize,
    holdout_fraction: f64,
    holdout_samples: usize,
    holdout_error_before: f64,
    holdout_error_after: f64,
    holdout_comparison: Option<space::PairedComparison>,
    uniform_grid_size: usize,
    uniform_grid_mean_error: f64,
    /// The refinement after the driver (`None` with `--refine-steps 0`).
    refine: Option<RefineReport>,
    /// The test samples' mean error on the points written (the refined ones, if any),
    /// on the tree's lattice points, and on the uniform tree.
    test_mean_error: Option<f64>,
    test_lattice_mean_error: Option<f64>,
    test_uniform_tree_mean_error: Option<f64>,
    seconds: f64,
}

fn load(path: &PathBuf, dims: usize, bounds: &Bounds) -> Result<Vec<f64>, AdaptCmdError> {
    let text = fs::read_to_string(path)
        .map_err(|source| AdaptCmdError::Read { path: path.clone(), cause: source })?;
    let rows = samples::parse_csv(&text, dims)
        .map_err(|source| AdaptCmdError::Samples { path: path.clone(), cause: source })?;
    let mut unit = Vec::new();
    bounds.import_batch("samples", &rows, &mut unit)?;
    Ok(unit)
}

/// Runs the command, printing to stdout.
pub fn run(args: &AdaptArgs) -> Result<(), AdaptCmdError> {
    let started = Instant::now();
    let plot_path = plot_target(args);
    if let Some(path) = &plot_path {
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
    let cfg = TreeConfig {
        dims: args.dims,
        size: args.size,
        error_fn: args.error_fn,
        max_depth: args.max_depth,
    };
    let rules = UpdateRules { expansion: args.expansion, min_level: args.min_level };
    let split = Split::resolve(args.split, args.dims, None)?;
    // Refuse a bad tree before reading any file.
    let mut tree = Tree::with_split(cfg, split, rules, &limits)?;
    let grid = UniformGrid::new(args.dims, args.size, &limits)?;
    let train = load(&args.samples, args.dims, &bounds)?;
    let test = args.test.as_ref().map(|p| load(p, args.dims, &bounds)).transpose()?;
    let test_uniform_tree_mean_error = test.as_ref().map(|t| tree.mean_error(t));
    let options = AdaptOptions { max_iterations: args.iterations, holdout: args.holdout };
    let run = space::adapt_with(&mut tree, &train, &options);
    let outcome = &run.outcome;
    // The refinement runs on the driver's split of the samples, so the held-out ones
    // judge it as they judged the shape.
    let refined = (args.refine_steps > 0).then(|| {
        let (fit, held) = if args.holdout.fraction() > 0.0 {
            args.holdout.split(&train, args.dims)
        } else {
            (train.clone(), Vec::new())
        };
        let options = RefineOptions { max_steps: args.refine_steps, ..RefineOptions::default() };
        refine(&tree, &fit, &held, &options)
    });
    let unit_set = |tree: &Tree| -> Result<PointSet, SpaceError> {
        let unit = Bounds::unit(args.dims, &limits)?;
        Ok(match &refined {
            Some(r) => r.point_set(&unit, 1),
            None => PointSet::from_tree(tree, &unit, 1),
        })
    };
    let served = unit_set(&tree)?;

    for r in &outcome.iterations {
        if args.json {
            let mut r = *r;
            if run.holdout.samples == 0 {
                r.holdout_mean_error = None;
            }
            let line = serde_json::to_string(&Line { event: "iteration", report: &r })
                .expect("reports serialize");
            println!("{line}");
        } else {
            // A fraction too small for the sample count holds none out: its "error" is
            // the mean of nothing, which is no number to print.
            let held = r.holdout_mean_error.map(|h| match run.holdout.samples {
                0 => "  no held-out samples".to_owned(),
                _ => format!("  held-out ME {h:.7}"),
            });
            println!(
                "iteration {:>3}  size {:>7}  pruned {:>7}  expanded {:>7}  sample ME {:.7}{}",
                r.iteration,
                r.size,
                r.pruned,
                r.expanded,
                r.sample_mean_error,
                held.unwrap_or_default()
            );
        }
    }
    let summary = Summary {
        event: "summary",
        samples: outcome.samples,
        iterations: outcome.iterations.len(),
        stop: outcome.stop,
        best_iteration: outcome.best_iteration,
        expansion: args.expansion,
        split,
        min_level: args.min_level,
        size: args.size,
        initial_size: outcome.initial_size,
        initial_mean_error: outcome.initial_mean_error,
        final_size: outcome.final_size,
        final_mean_error: outcome.final_mean_error,
        unplaced: args.size - outcome.final_size,
        holdout_fraction: run.holdout.fraction,
        holdout_samples: run.holdout.samples,
        holdout_error_before: run.holdout.error_before,
        holdout_error_after: run.holdout.error_after,
        holdout_comparison: run.holdout.comparison,
        uniform_grid_size: grid.len(),
        uniform_grid_mean_error: grid.mean_error(&train, args.error_fn),
        refine: refined.as_ref().map(|r| r.report),
        test_mean_error: test.as_ref().map(|t| served.mean_error(t, args.error_fn)),
        test_lattice_mean_error: test.as_ref().map(|t| tree.mean_error(t)),
        test_uniform_tree_mean_error,
        seconds: started.elapsed().as_secs_f64(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary).expect("summary serializes"));
    } else {
        print_summary(&summary, args);
    }
    if let Some(path) = &args.out {
        let set = match &refined {
            Some(r) => r.point_set(&bounds, 1),
            None => PointSet::from_tree(&tree, &bounds, 1),
        };
        fs::write(path, samples::to_csv(set.box_points(), args.dims))
            .map_err(|source| AdaptCmdError::Write { path: path.clone(), cause: source })?;
    }
    #[cfg(feature = "plot")]
    if let Some(path) = &plot_path {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir)
                .map_err(|source| AdaptCmdError::Write { path: dir.to_owned(), cause: source })?;
        }
        plot::adapt_figure(
            path,
            &plot::AdaptFigure {
                dims: args.dims,
                samples: &train,
                set: &served,
                outcome,
                holdout_before: (run.holdout.samples > 0).then_some(run.holdout.error_before),
                uniform_grid_mean_error: summary.uniform_grid_mean_error,
            },
        )
        .map_err(|reason| AdaptCmdError::Plot { path: path.clone(), reason })?;
    }
    Ok(())
}

fn print_summary(s: &Summary, args: &AdaptArgs) {
    println!(
        "stopped: {} after {} iterations; best iteration {}; size {} -> {}; sample ME {:.7} -> {:.7} (uniform grid of {}: {:.7})",
        s.stop.as_str(),
        s.iterations,
        s.best_iteration,
        s.initial_size,
        s.final_size,
        s.initial_mean_error,
        s.final_mean_error,
        s.uniform_grid_size,
        s.uniform_grid_mean_error,
    );
    if s.holdout_samples > 0 {
        let test = s.holdout_comparison.map(|c| {
            format!(
                "; best shape's improvement {:.3e} ± {:.3e} (SE): {}",
                c.mean_improvement,
                c.standard_error,
                if c.better { "taken" } else { "not better than noise, kept the start" }
            )
        });
        println!(
            "held-out: {} samples ({}), ME {:.7} -> {:.7}{}",
            s.holdout_samples,
            s.holdout_fraction,
            s.holdout_error_before,
            s.holdout_error_after,
            test.unwrap_or_default()
        );
    } else if s.holdout_fraction > 0.0 {
        println!(
            "held-out: no held-out samples (--holdout {} of {} samples holds none out)",
            s.holdout_fraction, s.samples
        );
    } else {
        println!("held-out: none (--holdout {})", s.holdout_fraction);
    }
    if s.unplaced > 0 {
        let why = if s.best_iteration == 0 {
            format!("the starting tree of {} points was kept", s.initial_size)
        } else if s.expansion == Expansion::Thesis {
            "the thesis mode leaves the tree short when its suggestions run out".to_owned()
        } else {
            format!("every cell that could take them is at --max-depth {}", args.max_depth)
        };
        println!("{} of k = {} points could not be placed: {why}", s.unplaced, s.size);
    }
    if let Some(r) = &s.refine {
        let held = match s.holdout_samples {
            0 => String::new(),
            _ => format!(", held-out ME {:.7} -> {:.7}", r.held_error_before, r.held_error_after),
        };
        println!(
            "refined: {} steps, kept step {} ({} points moved); sample ME {:.7} -> {:.7}{held}",
            r.steps, r.best_step, r.moved, r.train_error_before, r.train_error_after,
        );
    }
    if let (Some(t), Some(u)) = (s.test_mean_error, s.test_uniform_tree_mean_error) {
        match (s.refine.is_some(), s.test_lattice_mean_error) {
            (true, Some(l)) => println!("test ME {t:.7} (lattice {l:.7}, uniform tree {u:.7})"),
            _ => println!("test ME {t:.7} (uniform tree {u:.7})"),
        }
    }
}
