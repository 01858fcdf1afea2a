//! The experiment's files: `results.csv` and `results.json` (one row per (size, K
//! ratio) cell), `runs.csv` (one row per seed), `episodes.csv` (every evaluation
//! episode) and `size_comparison.csv`. Rows are serde structs written by the `csv` crate
//! and `serde_json`; a missing confidence interval (one seed) is `n/a` in a CSV and
//! `null` in the JSON, and so is a NaN in the JSON.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Serialize, Serializer};

use super::config::{ExperimentConfig, NeighbourRule};
use super::protocol::{Adaptation, EvalTrace, RunResult};
use super::statistics::{mean, Ratios};
use super::summary::{size_comparisons, CellSummary, RunRatios, SizeComparison};
use crate::LabError;
use adaspace_agent::env::{make_env, EnvOptions};

/// Columns of `results.csv`: the cell, then each metric's mean and CI half-width.
fn results_columns() -> Vec<String> {
    let cell = ["env", "size", "points", "k_ratio", "k", "seeds"].map(String::from);
    let metrics = CellSummary::METRICS.iter().flat_map(|m| [m.to_string(), format!("{m}_ci95")]);
    cell.into_iter().chain(metrics).collect()
}

/// Header of `results.csv`.
pub fn results_csv_header() -> String {
    results_columns().join(",")
}

/// The runs of a `runs.csv` this module wrote, back as the ratios the grid's figures
/// need, so they can be redrawn without re-running the experiment. Columns are found by
/// name; anything missing or not a number is refused with the line and the column.
pub(super) fn read_runs_csv(path: &Path) -> Result<Vec<RunRatios>, LabError> {
    let bad = |reason: String| LabError::Results { path: path.to_path_buf(), reason };
    let csv_error = |source| LabError::Csv { path: path.to_path_buf(), cause: source };
    let mut reader = csv::Reader::from_path(path).map_err(csv_error)?;
    let header = reader.headers().map_err(csv_error)?.clone();
    let col = |name: &str| {
        header.iter().position(|h| h == name).ok_or_else(|| bad(format!("no column {name:?}")))
    };
    let cols =
        [col("points")?, col("k_ratio")?, col("abs_theta_ratio_avg")?, col("reward_ratio_avg")?];
    let mut runs = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(csv_error)?;
        let number = |c: usize| -> Result<f64, LabError> {
            let text = record.get(c).unwrap_or("");
            text.parse::<f64>().map_err(|_| {
                bad(format!("line {}, column {}: not a number: {text:?}", i + 2, &header[c]))
            })
        };
        runs.push(RunRatios {
            points: number(cols[0])? as usize,
            k_ratio: number(cols[1])?,
            abs_theta_ratio_avg: number(cols[2])?,
            reward_ratio_avg: number(cols[3])?,
        });
    }
    Ok(runs)
}

/// A CI half-width in a CSV cell.
struct CsvCi(Option<f64>);

impl Serialize for CsvCi {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.0 {
            Some(v) => s.serialize_f64(v),
            None => s.serialize_str("n/a"),
        }
    }
}

/// A CSV file being written: rows are serialized structs (or tuples of them).
struct Table {
    path: PathBuf,
    csv: csv::Writer<File>,
}

impl Table {
    /// A table whose header comes from the first row's field names.
    fn create(path: PathBuf) -> Result<Self, LabError> {
        let file = File::create(&path)
            .map_err(|source| LabError::Io { path: path.clone(), cause: source })?;
        Ok(Self { path, csv: csv::Writer::from_writer(file) })
    }

    /// A table with an explicit header, for rows whose columns are not all field names.
    fn with_header(path: PathBuf, header: &[String]) -> Result<Self, LabError> {
        let file = File::create(&path)
            .map_err(|source| LabError::Io { path: path.clone(), cause: source })?;
        let mut table =
            Self { path, csv: csv::WriterBuilder::new().has_headers(false).from_writer(file) };
        table.csv.write_record(header).map_err(|e| table.error(e))?;
        Ok(table)
    }

    fn row(&mut self, row: impl Serialize) -> Result<(), LabError> {
        self.csv.serialize(row).map_err(|e| self.error(e))
    }

    fn finish(mut self) -> Result<(), LabError> {
        self.csv.flush().map_err(|e| self.error(e.into()))
    }

    fn error(&self, source: csv::Error) -> LabError {
        LabError::Csv { path: self.path.clone(), cause: source }
    }
}

/// The leading columns of a `results.csv` row.
#[derive(Serialize)]
struct CellRow<'a> {
    env: &'a str,
    size: u64,
    points: usize,
    k_ratio: f64,
    k: usize,
    seeds: usize,
}

#[derive(Serialize)]
struct RunRow {
    size: u64,
    points: usize,
    k_ratio: f64,
    k: usize,
    seed: u64,
    /// Milliseconds are all a wall time of seconds to minutes says.
    train_seconds: f64,
    uniform_reward: f64,
    adaptive_reward: f64,
    uniform_abs_theta: f64,
    adaptive_abs_theta: f64,
    reward_ratio_avg: f64,
    reward_ratio_best: f64,
    abs_theta_ratio_avg: f64,
    abs_theta_ratio_best: f64,
    /// Step indices joined by `;`, so the row keeps one column per field.
    adaptation_steps: String,
}

#[derive(Serialize)]
struct EpisodeRow<'a> {
    size: u64,
    k_ratio: f64,
    seed: u64,
    set: &'a str,
    episode: usize,
    start_step: usize,
    length: usize,
    #[serde(rename = "return")]
    total_return: f64,
    mean_abs_theta: f64,
}

#[derive(Serialize)]
struct ComparisonRow {
    k_ratio: f64,
    size: u64,
    points: usize,
    larger_size: u64,
    larger_points: usize,
    seeds: usize,
    abs_theta_ratio: f64,
    abs_theta_ratio_ci95: CsvCi,
}

#[derive(Serialize)]
struct MeanCi {
    mean: f64,
    ci95: Option<f64>,
}

#[derive(Serialize)]
struct ResultsDoc<'a> {
    env: &'a str,
    reward: &'static str,
    config: ConfigDoc<'a>,
    rows: Vec<CellDoc>,
    /// Adaptive at `size` vs uniform at ≥ 8× the points (the thesis's "83% smaller").
    size_comparison: Vec<ComparisonDoc>,
    runs: Vec<RunDoc<'a>>,
}

#[derive(Serialize)]
struct ConfigDoc<'a> {
    sizes: &'a [u64],
    k_ratios: &'a [f64],
    seeds: u64,
    train_steps: usize,
    warmup_steps: usize,
    train_every: usize,
    train_eval_every: usize,
    eval_steps: usize,
    adapt_every: usize,
    scheduled: bool,
    train_size: Option<u64>,
    coverage: f64,
    adaptive_neighbours: &'static str,
}

#[derive(Serialize)]
struct CellDoc {
    size: u64,
    points: usize,
    k_ratio: f64,
    k: usize,
    seeds: usize,
    #[serde(flatten)]
    metrics: BTreeMap<&'static str, MeanCi>,
}

#[derive(Serialize)]
struct ComparisonDoc {
    k_ratio: f64,
    size: u64,
    points: usize,
    larger_size: u64,
    larger_points: usize,
    seeds: usize,
    abs_theta_ratio: MeanCi,
}

#[derive(Serialize)]
struct RunDoc<'a> {
    size: u64,
    points: usize,
    k_ratio: f64,
    k: usize,
    seed: u64,
    train_seconds: f64,
    uniform: EvalDoc<'a>,
    adaptive: EvalDoc<'a>,
    reward_ratio: RatioDoc,
    abs_theta_ratio: RatioDoc,
}

#[derive(Serialize)]
struct EvalDoc<'a> {
    mean_reward: f64,
    mean_abs_theta: f64,
    episodes: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    adaptation_steps: Option<Vec<usize>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    adaptations: Option<&'a [Adaptation]>,
}

impl<'a> EvalDoc<'a> {
    fn of(trace: &'a EvalTrace, adaptive: bool) -> Self {
        Self {
            mean_reward: mean(&trace.rewards),
            mean_abs_theta: mean(&trace.tilts),
            episodes: trace.episodes.len(),
            adaptation_steps: adaptive.then(|| trace.adaptations.iter().map(|a| a.step).collect()),
            adaptations: adaptive.then_some(trace.adaptations.as_slice()),
        }
    }
}

#[derive(Serialize)]
struct RatioDoc {
    avg: f64,
    best: f64,
}

impl From<Ratios> for RatioDoc {
    fn from(r: Ratios) -> Self {
        Self { avg: r.average, best: r.best }
    }
}

pub(super) fn write_outputs(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    runs: &[RunResult],
    cells: &[CellSummary],
) -> Result<(), LabError> {
    let env = make_env(cfg.env, opts).name();
    let comparisons = size_comparisons(runs);
    write_results_csv(&cfg.out.join("results.csv"), env, cells)?;
    write_runs_csv(&cfg.out.join("runs.csv"), runs)?;
    write_episodes_csv(&cfg.out.join("episodes.csv"), runs)?;
    write_comparisons_csv(&cfg.out.join("size_comparison.csv"), &comparisons)?;
    write_json(&cfg.out.join("results.json"), cfg, env, runs, cells, &comparisons)
}

fn write_results_csv(path: &Path, env: &str, cells: &[CellSummary]) -> Result<(), LabError> {
    let mut table = Table::with_header(path.to_path_buf(), &results_columns())?;
    for c in cells {
        let cell = CellRow {
            env,
            size: c.size,
            points: c.points,
            k_ratio: c.k_ratio,
            k: c.k,
            seeds: c.seeds,
        };
        let metrics: Vec<(f64, CsvCi)> =
            c.values.iter().map(|&(_, m, ci)| (m, CsvCi(ci))).collect();
        table.row((cell, metrics))?;
    }
    table.finish()
}

fn write_runs_csv(path: &Path, runs: &[RunResult]) -> Result<(), LabError> {
    let mut table = Table::create(path.to_path_buf())?;
    for r in runs {
        let steps: Vec<String> = r.adapt_steps().iter().map(usize::to_string).collect();
        table.row(RunRow {
            size: r.size,
            points: r.points,
            k_ratio: r.k_ratio,
            k: r.k,
            seed: r.seed,
            train_seconds: (r.train_seconds * 1e3).round() / 1e3,
            uniform_reward: mean(&r.uniform.rewards),
            adaptive_reward: mean(&r.adaptive.rewards),
            uniform_abs_theta: mean(&r.uniform.tilts),
            adaptive_abs_theta: mean(&r.adaptive.tilts),
            reward_ratio_avg: r.reward.average,
            reward_ratio_best: r.reward.best,
            abs_theta_ratio_avg: r.tilt.average,
            abs_theta_ratio_best: r.tilt.best,
            adaptation_steps: steps.join(";"),
        })?;
    }
    table.finish()
}

fn write_episodes_csv(path: &Path, runs: &[RunResult]) -> Result<(), LabError> {
    let mut table = Table::create(path.to_path_buf())?;
    for r in runs {
        for (set, trace) in [("uniform", &r.uniform), ("adaptive", &r.adaptive)] {
            for (episode, e) in trace.episodes.iter().enumerate() {
                table.row(EpisodeRow {
                    size: r.size,
                    k_ratio: r.k_ratio,
                    seed: r.seed,
                    set,
                    episode,
                    start_step: e.start_step,
                    length: e.length,
                    total_return: e.total_return,
                    mean_abs_theta: e.mean_tilt,
                })?;
            }
        }
    }
    table.finish()
}

fn write_comparisons_csv(path: &Path, comparisons: &[SizeComparison]) -> Result<(), LabError> {
    // An explicit header: the default grid has no 8× pair, and an empty table still says
    // what it would hold.
    let header = ComparisonRow::COLUMNS.map(String::from);
    let mut table = Table::with_header(path.to_path_buf(), &header)?;
    for c in comparisons {
        table.row(ComparisonRow {
            k_ratio: c.k_ratio,
            size: c.size,
            points: c.points,
            larger_size: c.larger_size,
            larger_points: c.larger_points,
            seeds: c.seeds,
            abs_theta_ratio: c.ratio,
            abs_theta_ratio_ci95: CsvCi(c.ratio_ci95),
        })?;
    }
    table.finish()
}

impl ComparisonRow {
    /// Its fields' names, in order.
    const COLUMNS: [&'static str; 8] = [
        "k_ratio",
        "size",
        "points",
        "larger_size",
        "larger_points",
        "seeds",
        "abs_theta_ratio",
        "abs_theta_ratio_ci95",
    ];
}

fn write_json(
    path: &Path,
    cfg: &ExperimentConfig,
    env: &str,
    runs: &[RunResult],
    cells: &[CellSummary],
    comparisons: &[SizeComparison],
) -> Result<(), LabError> {
    let doc = ResultsDoc {
        env,
        reward: "precision",
        config: ConfigDoc {
            sizes: &cfg.sizes,
            k_ratios: &cfg.k_ratios,
            seeds: cfg.seeds,
            train_steps: cfg.train_steps,
            warmup_steps: cfg.warmup_steps,
            train_every: cfg.train_every,
            train_eval_every: cfg.train_eval_every,
            eval_steps: cfg.eval_steps,
            adapt_every: cfg.adapt_every,
            scheduled: cfg.scheduled,
            train_size: cfg.train_size,
            coverage: cfg.coverage,
            adaptive_neighbours: match cfg.adaptive_neighbours {
                NeighbourRule::Nearest => "nearest",
                NeighbourRule::UniformReach => "uniform-reach",
            },
        },
        rows: cells
            .iter()
            .map(|c| CellDoc {
                size: c.size,
                points: c.points,
                k_ratio: c.k_ratio,
                k: c.k,
                seeds: c.seeds,
                metrics: c
                    .values
                    .iter()
                    .map(|&(name, mean, ci95)| (name, MeanCi { mean, ci95 }))
                    .collect(),
            })
            .collect(),
        size_comparison: comparisons
            .iter()
            .map(|c| ComparisonDoc {
                k_ratio: c.k_ratio,
                size: c.size,
                points: c.points,
                larger_size: c.larger_size,
                larger_points: c.larger_points,
                seeds: c.seeds,
                abs_theta_ratio: MeanCi { mean: c.ratio, ci95: c.ratio_ci95 },
            })
            .collect(),
        runs: runs
            .iter()
            .map(|r| RunDoc {
                size: r.size,
                points: r.points,
                k_ratio: r.k_ratio,
                k: r.k,
                seed: r.seed,
                train_seconds: r.train_seconds,
                uniform: EvalDoc::of(&r.uniform, false),
                adaptive: EvalDoc::of(&r.adaptive, true),
                reward_ratio: r.reward.into(),
                abs_theta_ratio: r.tilt.into(),
            })
            .collect(),
    };
    // Through a Value: its maps sort their keys, the order results.json has always had.
    let doc = serde_json::to_value(doc)?;
    let file = File::create(path)
        .map_err(|source| LabError::Io { path: path.to_path_buf(), cause: source })?;
    let mut out = BufWriter::new(file);
    serde_json::to_writer_pretty(&mut out, &doc)?;
    writeln!(out)?;
    out.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_csv_reads_back_and_refuses_what_it_did_not_write() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("runs.csv");
        std::fs::write(
            &path,
            "points,k_ratio,abs_theta_ratio_avg,reward_ratio_avg,extra\n31,0.1,0.5,1.01,x\n",
        )
        .unwrap();
        let runs = read_runs_csv(&path).unwrap();
        assert_eq!(
            runs,
            [RunRatios {
                points: 31,
                k_ratio: 0.1,
                abs_theta_ratio_avg: 0.5,
                reward_ratio_avg: 1.01
            }]
        );
        std::fs::write(&path, "size,points\n15,15\n").unwrap();
        let err = read_runs_csv(&path).unwrap_err().to_string();
        assert!(err.contains("runs.csv") && err.contains("k_ratio"), "{err}");
    }

    /// Every committed 1-D result re-aggregates from its runs.csv into the log-scale
    /// cells the figure draws, and they are the committed tables' numbers.
    #[test]
    fn the_committed_runs_give_the_committed_log_scale_tables() {
        let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("results");
        let tables = std::fs::read_to_string(results.join("log-ratios-1d/tables.md")).unwrap();
        let mut checked = 0;
        let mut current: Option<Vec<super::super::LogRatioCell>> = None;
        for line in tables.lines() {
            if let Some((file, _)) = line.split_once(": ") {
                if let Some(dir) =
                    file.strip_prefix("results/").and_then(|f| f.strip_suffix("/runs.csv"))
                {
                    let runs = read_runs_csv(&results.join(dir).join("runs.csv")).unwrap();
                    current = Some(super::super::log_ratio_cells(&runs));
                    continue;
                }
            }
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            let (Some(table), Some(Ok(points))) =
                (&current, cells.get(1).map(|c| c.parse::<usize>()))
            else {
                continue;
            };
            let k: usize = cells[2].parse().unwrap();
            let (geo, ci) = (cells[4], cells[5]);
            // The table names cells by K, the runs by K ratio (K = ⌊ratio × points⌋).
            let cell = table
                .iter()
                .find(|c| c.points == points && (c.k_ratio * points as f64).floor() as usize == k)
                .unwrap_or_else(|| panic!("no cell with {points} points and K = {k}"));
            assert_eq!(cell.seeds.to_string(), cells[3], "{line}");
            assert_eq!(format!("{:.3}", cell.abs_theta.0), geo, "{line}");
            // The tables' script uses t quantiles to 3 decimals, this the exact ones: the
            // bounds agree to the third decimal's rounding.
            if let Some((lo, hi)) = cell.abs_theta.1 {
                let bounds: Vec<f64> =
                    ci.trim_matches(['[', ']']).split(", ").map(|v| v.parse().unwrap()).collect();
                let close = |a: f64, b: f64| (a - b).abs() <= 0.0015 * b.abs().max(1.0);
                assert!(close(lo, bounds[0]) && close(hi, bounds[1]), "{line}: {lo} {hi}");
            }
            checked += 1;
        }
        assert!(checked >= 50, "only {checked} table rows checked");
    }

    #[test]
    fn comparison_columns_are_the_row_fields() {
        let mut csv = csv::Writer::from_writer(Vec::new());
        let row = ComparisonRow {
            k_ratio: 0.1,
            size: 15,
            points: 15,
            larger_size: 127,
            larger_points: 127,
            seeds: 1,
            abs_theta_ratio: 0.5,
            abs_theta_ratio_ci95: CsvCi(None),
        };
        csv.serialize(row).unwrap();
        let text = String::from_utf8(csv.into_inner().unwrap()).unwrap();
        assert_eq!(
            text,
            format!("{}\n0.1,15,15,127,127,1,0.5,n/a\n", ComparisonRow::COLUMNS.join(","))
        );
    }
}
