//! The experiment's files: `results.csv` and `results.json` (one row per (size, K
//! ratio) cell), `runs.csv` (one row per seed), `episodes.csv` (every evaluation
//! episode) and `size_comparison.csv`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde_json::{json, Value};

use super::protocol::RunResult;
use super::statistics::{mean, size_comparisons, CellSummary};
use super::{ExperimentConfig, ExperimentError, NeighbourRule};
use crate::env::{make_env, EnvOptions};

/// Header of `results.csv`.
pub fn results_csv_header() -> String {
    let mut h = String::from("env,size,points,k_ratio,k,seeds");
    for m in CellSummary::METRICS {
        h.push_str(&format!(",{m},{m}_ci95"));
    }
    h
}

fn num(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

fn create(path: &Path) -> Result<BufWriter<File>, ExperimentError> {
    let file = File::create(path)
        .map_err(|source| ExperimentError::Create { path: path.to_path_buf(), source })?;
    Ok(BufWriter::new(file))
}

pub(super) fn write_outputs(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    runs: &[RunResult],
    cells: &[CellSummary],
) -> Result<(), ExperimentError> {
    let env_name = make_env(cfg.env, opts).name();
    let mut csv = create(&cfg.out.join("results.csv"))?;
    writeln!(csv, "{}", results_csv_header())?;
    for c in cells {
        write!(csv, "{env_name},{},{},{},{},{}", c.size, c.points, c.k_ratio, c.k, c.seeds)?;
        for (_, m, ci) in &c.values {
            let ci = ci.map_or("n/a".to_owned(), |v| v.to_string());
            write!(csv, ",{m},{ci}")?;
        }
        writeln!(csv)?;
    }
    csv.flush()?;

    let mut rcsv = create(&cfg.out.join("runs.csv"))?;
    writeln!(
        rcsv,
        "size,points,k_ratio,k,seed,train_seconds,uniform_reward,adaptive_reward,uniform_abs_theta,adaptive_abs_theta,reward_ratio_avg,reward_ratio_best,abs_theta_ratio_avg,abs_theta_ratio_best,adaptation_steps"
    )?;
    let mut ecsv = create(&cfg.out.join("episodes.csv"))?;
    writeln!(ecsv, "size,k_ratio,seed,set,episode,start_step,length,return,mean_abs_theta")?;
    for r in runs {
        let steps: Vec<String> = r.adapt_steps().iter().map(usize::to_string).collect();
        writeln!(
            rcsv,
            "{},{},{},{},{},{:.3},{},{},{},{},{},{},{},{},{}",
            r.size,
            r.points,
            r.k_ratio,
            r.k,
            r.seed,
            r.train_seconds,
            mean(&r.uniform.rewards),
            mean(&r.adaptive.rewards),
            mean(&r.uniform.tilts),
            mean(&r.adaptive.tilts),
            r.reward.average,
            r.reward.best,
            r.tilt.average,
            r.tilt.best,
            steps.join(";")
        )?;
        for (set, trace) in [("uniform", &r.uniform), ("adaptive", &r.adaptive)] {
            for (i, e) in trace.episodes.iter().enumerate() {
                writeln!(
                    ecsv,
                    "{},{},{},{set},{i},{},{},{},{}",
                    r.size, r.k_ratio, r.seed, e.start_step, e.length, e.total_return, e.mean_tilt
                )?;
            }
        }
    }
    rcsv.flush()?;
    ecsv.flush()?;

    let rows: Vec<Value> = cells
        .iter()
        .map(|c| {
            let mut row = serde_json::Map::new();
            row.insert("size".into(), json!(c.size));
            row.insert("points".into(), json!(c.points));
            row.insert("k_ratio".into(), num(c.k_ratio));
            row.insert("k".into(), json!(c.k));
            row.insert("seeds".into(), json!(c.seeds));
            for (name, m, ci) in &c.values {
                // `null` CI: fewer than two seeds (n/a).
                row.insert((*name).into(), json!({ "mean": num(*m), "ci95": ci.map(num) }));
            }
            Value::Object(row)
        })
        .collect();
    let run_rows: Vec<Value> = runs
        .iter()
        .map(|r| {
            json!({
                "size": r.size, "points": r.points, "k_ratio": num(r.k_ratio), "k": r.k,
                "seed": r.seed, "train_seconds": num(r.train_seconds),
                "uniform": { "mean_reward": num(mean(&r.uniform.rewards)),
                             "mean_abs_theta": num(mean(&r.uniform.tilts)),
                             "episodes": r.uniform.episodes.len() },
                "adaptive": { "mean_reward": num(mean(&r.adaptive.rewards)),
                              "mean_abs_theta": num(mean(&r.adaptive.tilts)),
                              "episodes": r.adaptive.episodes.len(),
                              "adaptation_steps": r.adapt_steps(),
                              "adaptations": r.adaptive.adaptations.iter().map(|a| json!({
                                  "step": a.step, "swapped": a.swapped, "points_after": a.points_after,
                                  "samples": a.samples, "error_before": num(a.error_before),
                                  "error_after": num(a.error_after),
                              })).collect::<Vec<_>>() },
                "reward_ratio": { "avg": num(r.reward.average), "best": num(r.reward.best) },
                "abs_theta_ratio": { "avg": num(r.tilt.average), "best": num(r.tilt.best) },
            })
        })
        .collect();
    let comparisons = size_comparisons(runs);
    let mut ccsv = create(&cfg.out.join("size_comparison.csv"))?;
    writeln!(
        ccsv,
        "k_ratio,size,points,larger_size,larger_points,seeds,abs_theta_ratio,abs_theta_ratio_ci95"
    )?;
    for c in &comparisons {
        let ci = c.ratio_ci95.map_or("n/a".to_owned(), |v| v.to_string());
        writeln!(
            ccsv,
            "{},{},{},{},{},{},{},{ci}",
            c.k_ratio, c.size, c.points, c.larger_size, c.larger_points, c.seeds, c.ratio
        )?;
    }
    ccsv.flush()?;
    let comparison_rows: Vec<Value> = comparisons
        .iter()
        .map(|c| {
            json!({
                "k_ratio": num(c.k_ratio), "size": c.size, "points": c.points,
                "larger_size": c.larger_size, "larger_points": c.larger_points, "seeds": c.seeds,
                "abs_theta_ratio": { "mean": num(c.ratio), "ci95": c.ratio_ci95.map(num) },
            })
        })
        .collect();
    let doc = json!({
        "env": env_name,
        "reward": "precision",
        "config": {
            "sizes": cfg.sizes, "k_ratios": cfg.k_ratios, "seeds": cfg.seeds,
            "train_steps": cfg.train_steps, "warmup_steps": cfg.warmup_steps,
            "train_every": cfg.train_every, "train_eval_every": cfg.train_eval_every, "eval_steps": cfg.eval_steps,
            "adapt_every": cfg.adapt_every, "train_size": cfg.train_size,
            "coverage": num(cfg.coverage),
            "adaptive_neighbours": match cfg.adaptive_neighbours {
                NeighbourRule::Nearest => "nearest",
                NeighbourRule::UniformReach => "uniform-reach",
            },
        },
        "rows": rows,
        // Adaptive at `size` vs uniform at ≥ 8× the points (the thesis's "83% smaller").
        "size_comparison": comparison_rows,
        "runs": run_rows,
    });
    let mut js = create(&cfg.out.join("results.json"))?;
    serde_json::to_writer_pretty(&mut js, &doc)?;
    writeln!(js)?;
    js.flush()?;
    Ok(())
}
