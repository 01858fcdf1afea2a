//! The evaluation of composites trained by [`super::train_composite`]: each training
//! arm's composites on the same evaluation episodes with the `multi` protocol, plus the
//! frozen set each was selected on ([`PointSpace`]); `episodes.csv`, `table.md` and
//! `report.md` with the paired statistics of [`crate::experiment::composites`].

use crate::experiment::composites::{
    ci_text, geometric_mean, holm, log_ratio, read_episodes, summarise, table, EpisodeRow,
};
use crate::multi::{episode_seed, run_arm, Arm, EvalConfig};

// The training half's imports and items (the error type, the config, the set layout).
use super::*;

/// A fixed set of points with brute-force K-NN in the unit cube of `[-10, 10]^n`: the
/// set a composite was selected on (`trained-set.csv`), frozen for evaluation.
#[derive(Debug, Clone)]
pub struct PointSpace {
    points: Vec<Vec<f32>>,
    scratch: Vec<(f32, usize)>,
}

impl PointSpace {
    pub fn new(points: Vec<Vec<f32>>) -> Self {
        Self { scratch: Vec::with_capacity(points.len()), points }
    }

    /// Reads a `trained-set.csv` (one point per line, components comma-separated).
    pub fn read(path: &Path) -> Result<Self, LabError> {
        let text = std::fs::read_to_string(path).map_err(io_error(path))?;
        let mut points = Vec::new();
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let p = line
                .split(',')
                .map(|v| v.trim().parse::<f32>())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| LabError::SetFile {
                    path: path.to_path_buf(),
                    line: i + 1,
                    reason: e.to_string(),
                })?;
            points.push(p);
        }
        Ok(Self::new(points))
    }
}

impl DiscreteActionSpace for PointSpace {
    fn nearest(&mut self, proto: &[f32], k: usize) -> Result<Vec<Vec<f32>>, ActionSpaceError> {
        let dims = self.points.first().map_or(proto.len(), Vec::len);
        if proto.len() != dims {
            return Err(ActionSpaceError::Dim { expected: dims, got: proto.len() });
        }
        if k == 0 {
            return Err(ActionSpaceError::ZeroK);
        }
        self.scratch.clear();
        for (i, p) in self.points.iter().enumerate() {
            let d = Composite::unit_distance(p, proto) as f32;
            self.scratch.push((d, i));
        }
        let by = |a: &(f32, usize), b: &(f32, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        self.scratch.sort_unstable_by(by);
        Ok(self.scratch.iter().take(k).map(|&(_, i)| self.points[i].clone()).collect())
    }

    fn version(&self) -> u64 {
        0
    }

    fn len(&self) -> usize {
        self.points.len()
    }
}

/// [`run_arm`]'s protocol on a given, fixed space (no adaptation): `seed`'s evaluation
/// episodes, noise-free, steady |θ| from step [`SKIP`].
pub fn run_on_space(
    agent: &mut Composite,
    space: &mut dyn DiscreteActionSpace,
    arm: &str,
    seed: u64,
    cfg: &EvalConfig,
) -> Result<Vec<EpisodeRow>, LabError> {
    let mut env = MultiCartPole::new(MultiCartConfig {
        poles: cfg.poles,
        max_steps: Some(cfg.max_steps),
        reward: RewardKind::Precision,
        ..MultiCartConfig::default()
    })?;
    let points = space.len();
    let mut rows = Vec::with_capacity(cfg.episodes);
    for e in 0..cfg.episodes {
        env.reset(Some(episode_seed(seed, e)));
        let (mut length, mut sum, mut steady_sum, mut steady_steps) = (0, 0.0, 0.0, 0);
        let fell = loop {
            let (_, action) = agent.act(&env, space, cfg.k, None)?;
            let step = env.step(&action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>())?;
            let tilt = env.tilt();
            sum += tilt;
            if length >= SKIP {
                steady_sum += tilt;
                steady_steps += 1;
            }
            length += 1;
            if step.terminated || step.truncated {
                break step.terminated;
            }
        };
        rows.push(EpisodeRow {
            arm: arm.to_owned(),
            points,
            unit: String::new(),
            seed,
            episode: e,
            length,
            fell,
            steady_sum,
            steady_steps,
            mean_abs_theta: sum / length as f64,
            adaptations: 0,
        });
    }
    Ok(rows)
}

/// A training arm's runs: `dir/s{seed}/` per seed.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainedRuns {
    pub label: String,
    pub dir: PathBuf,
}

impl TrainedRuns {
    /// `LABEL=DIR`.
    pub fn parse(s: &str) -> Result<Self, LabError> {
        let (label, dir) = s.split_once('=').ok_or_else(|| LabError::TrainingRun(s.to_owned()))?;
        if label.is_empty() || dir.is_empty() || label.contains(['/', ',']) {
            return Err(LabError::TrainingRun(s.to_owned()));
        }
        Ok(Self { label: label.to_owned(), dir: PathBuf::from(dir) })
    }

    pub fn seed_dir(&self, seed: u64) -> PathBuf {
        self.dir.join(format!("s{seed}"))
    }
}

/// The evaluation of trained composites: every training arm's composite of every seed on
/// every set arm, paired (seed `S`'s composites all run `multi`'s evaluation episodes of
/// seed `S`). Arms are labelled `TRAINING/SET` (e.g. `auto/adaptive:341:1`);
/// `TRAINING/trained-set` is the frozen set the composite was selected on.
#[derive(Debug, Clone)]
pub struct TrainedEval {
    pub eval: EvalConfig,
    pub runs: Vec<TrainedRuns>,
    pub seeds: Vec<u64>,
    pub arms: Vec<Arm>,
    pub trained_set: bool,
    /// Comparisons (arm A, arm B) for `report.md`: A / B with Holm over the list.
    pub compare: Vec<(String, String)>,
    /// Keep the rows of an existing `out/episodes.csv` and evaluate only the seeds it
    /// does not have (runs are deterministic per seed, so seeds can be added as their
    /// training finishes).
    pub resume: bool,
    pub out: PathBuf,
}

/// `A=B` comparisons.
pub fn parse_comparison(s: &str) -> Result<(String, String), LabError> {
    let (a, b) = s.split_once('=').ok_or_else(|| LabError::Comparison(s.to_owned()))?;
    Ok((a.to_owned(), b.to_owned()))
}

/// The named comparisons: per-unit log ratios of steady |θ| (geometric means, Student-t
/// 95% CIs, p and Holm-adjusted p over the list), falls of each side, and the per-arm
/// geometric means.
pub fn comparison_report(rows: &[EpisodeRow], compare: &[(String, String)]) -> String {
    let sums = summarise(rows);
    let find = |arm: &str| sums.iter().find(|s| s.arm == arm);
    let mut out = String::new();
    let _ =
        writeln!(out, "| arm | units | steady \\|θ\\| geometric mean (mrad) | falls / episodes |");
    let _ = writeln!(out, "| --- | --- | --- | --- |");
    for s in &sums {
        let units = s.steady.iter().filter(|v| v.is_finite()).count();
        let falls: usize = s.falls.iter().sum();
        let _ = writeln!(
            out,
            "| {} | {units} | {:.3} | {falls} / {} |",
            s.arm,
            geometric_mean(&s.steady) * 1e3,
            s.episodes
        );
    }
    let ratios: Vec<Option<_>> = compare
        .iter()
        .map(|(a, b)| match (find(a), find(b)) {
            (Some(a), Some(b)) => Some(log_ratio(&a.steady, &b.steady)),
            _ => None,
        })
        .collect();
    let p: Vec<f64> = ratios.iter().map(|r| r.map_or(f64::NAN, |r| r.p)).collect();
    let adjusted = holm(&p);
    let _ = writeln!(
        out,
        "\n| ratio (steady \\|θ\\|, per-unit) | units | geometric mean | 95% CI | p | Holm p | falls A, B |"
    );
    let _ = writeln!(out, "| --- | --- | --- | --- | --- | --- | --- |");
    for (((a, b), r), h) in compare.iter().zip(&ratios).zip(&adjusted) {
        let falls = |arm: &str| find(arm).map_or(0, |s| s.falls.iter().sum::<usize>());
        match r {
            Some(r) => {
                let _ = writeln!(
                    out,
                    "| {a} / {b} | {} | {:.3} | {} | {:.2e} | {:.2e} | {}, {} |",
                    r.units,
                    r.ratio,
                    ci_text(r.ci),
                    r.p,
                    h,
                    falls(a),
                    falls(b)
                );
            }
            None => {
                let _ = writeln!(out, "| {a} / {b} | 0 | n/a | n/a | n/a | n/a | n/a |");
            }
        }
    }
    out
}

fn write_eval_outputs(run: &TrainedEval, rows: &[EpisodeRow]) -> Result<String, LabError> {
    std::fs::create_dir_all(&run.out).map_err(io_error(&run.out))?;
    let mut csv = String::from(EpisodeRow::CSV_HEADER);
    csv.push('\n');
    for r in rows {
        csv.push_str(&r.csv_row(run.eval.poles, run.eval.k));
        csv.push('\n');
    }
    let path = run.out.join("episodes.csv");
    std::fs::write(&path, csv).map_err(io_error(&path))?;
    let path = run.out.join("table.md");
    std::fs::write(&path, table(&summarise(rows))).map_err(io_error(&path))?;
    let report = comparison_report(rows, &run.compare);
    let path = run.out.join("report.md");
    std::fs::write(&path, &report).map_err(io_error(&path))?;
    Ok(report)
}

/// Evaluate every (seed, training arm, set arm), log each to stderr, and rewrite the
/// outputs after every seed (a run stopped early keeps its finished seeds). A seed whose
/// training has not finished in every training arm (no checkpoints or no `summary.txt`)
/// is skipped with a message, so a partial training cell can be evaluated.
pub fn evaluate_trained(run: &TrainedEval) -> Result<String, LabError> {
    let mut rows = Vec::new();
    let previous = run.out.join("episodes.csv");
    if run.resume && previous.exists() {
        let text = std::fs::read_to_string(&previous).map_err(io_error(&previous))?;
        rows = read_episodes(&text)
            .map_err(|source| LabError::Episodes { path: previous.to_path_buf(), cause: source })?;
    }
    let mut report = if rows.is_empty() { String::new() } else { write_eval_outputs(run, &rows)? };
    for &seed in &run.seeds {
        if rows.iter().any(|r| r.seed == seed) {
            eprintln!("seed {seed}: kept from {}", previous.display());
            continue;
        }
        let missing: Vec<PathBuf> = run
            .runs
            .iter()
            // A run still training already has a best-so-far checkpoint; only its
            // summary.txt, written last, says it finished.
            .flat_map(|r| {
                let dir = r.seed_dir(seed);
                (0..run.eval.poles)
                    .map(move |i| pole_checkpoint(&r.seed_dir(seed), i))
                    .chain([dir.join("summary.txt")])
            })
            .filter(|p| !p.exists())
            .collect();
        if !missing.is_empty() {
            eprintln!("seed {seed}: skipped, no {}", missing[0].display());
            continue;
        }
        let unit = format!("s{seed}");
        for r in &run.runs {
            let dir = r.seed_dir(seed);
            let ckpts: Vec<PathBuf> =
                (0..run.eval.poles).map(|i| pole_checkpoint(&dir, i)).collect();
            let mut agent = Composite::load(&ckpts, run.eval.poles)?;
            let mut got = Vec::new();
            for &arm in &run.arms {
                let start = Instant::now();
                let mut g = run_arm(&mut agent, arm, seed, &run.eval)?;
                for row in &mut g {
                    row.arm = format!("{}/{}", r.label, arm.label());
                }
                log_rows(&g, &unit, start);
                got.extend(g);
            }
            if run.trained_set {
                let start = Instant::now();
                let mut space = PointSpace::read(&dir.join("trained-set.csv"))?;
                let label = format!("{}/trained-set", r.label);
                let g = run_on_space(&mut agent, &mut space, &label, seed, &run.eval)?;
                log_rows(&g, &unit, start);
                got.extend(g);
            }
            for row in &mut got {
                row.unit.clone_from(&unit);
            }
            rows.extend(got);
        }
        report = write_eval_outputs(run, &rows)?;
    }
    Ok(report)
}

fn log_rows(rows: &[EpisodeRow], unit: &str, start: Instant) {
    let falls = rows.iter().filter(|r| r.fell).count();
    let (sum, n) = rows.iter().fold((0.0, 0), |(a, b), r| (a + r.steady_sum, b + r.steady_steps));
    eprintln!(
        "{} {unit}: {} points, steady |θ| {:.3} mrad, {falls} falls, {:.1} s",
        rows.first().map_or("", |r| r.arm.as_str()),
        rows.first().map_or(0, |r| r.points),
        sum / n.max(1) as f64 * 1e3,
        start.elapsed().as_secs_f64()
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trained_composites_are_evaluated_paired_and_labelled_by_training_arm() {
        let root = tempfile::tempdir().unwrap();
        for (label, adaptation) in [
            ("off", TrainAdaptation::Off),
            ("auto", TrainAdaptation::Auto { warmup: 100, every: 100, iterations: 1 }),
        ] {
            let out = root.path().join(label).join("s0");
            let mut cfg = small(adaptation, &out);
            cfg.steps = 300;
            cfg.seed = 0;
            cfg.eval_every = 100;
            cfg.eval_episodes = 1;
            cfg.max_steps = 50;
            // Checkpoints must be loadable by `Composite::load`: default hidden sizes.
            cfg.ddpg = DdpgConfig { tau: 0.005, actor_lr: 1e-3, ..DdpgConfig::default() };
            train_composite(&cfg).unwrap();
        }
        let run = TrainedEval {
            eval: EvalConfig {
                poles: 2,
                k: 5,
                episodes: 2,
                max_steps: 120,
                adapt_every: 50,
                server: None,
                policy: PolicyOptions::default(),
            },
            runs: ["off", "auto"]
                .iter()
                .map(|l| {
                    TrainedRuns::parse(&format!("{l}={}", root.path().join(l).display())).unwrap()
                })
                .collect(),
            seeds: vec![0, 1],
            arms: vec![Arm::parse("uniform:85").unwrap()],
            trained_set: true,
            compare: vec![("auto/uniform:85".into(), "off/uniform:85".into())],
            resume: false,
            out: root.path().join("eval"),
        };
        let report = evaluate_trained(&run).unwrap();
        // Resuming keeps every row and evaluates nothing new.
        let first = std::fs::read_to_string(root.path().join("eval/episodes.csv")).unwrap();
        evaluate_trained(&TrainedEval { resume: true, ..run.clone() }).unwrap();
        let again = std::fs::read_to_string(root.path().join("eval/episodes.csv")).unwrap();
        assert_eq!(first, again);
        let text = std::fs::read_to_string(root.path().join("eval/episodes.csv")).unwrap();
        let rows = crate::experiment::composites::read_episodes(&text).unwrap();
        // Seed 1 was never trained: skipped. Seed 0: 2 training arms × 2 set arms × 2 episodes.
        assert_eq!(rows.len(), 8);
        assert!(rows.iter().all(|r| r.unit == "s0" && r.seed == 0));
        for arm in ["off/uniform:85", "off/trained-set", "auto/uniform:85", "auto/trained-set"] {
            assert_eq!(rows.iter().filter(|r| r.arm == arm).count(), 2, "{arm}");
        }
        // The off arm's frozen set is the uniform tree: the same episodes exactly.
        let of = |arm: &str| {
            rows.iter()
                .filter(|r| r.arm == arm)
                .map(|r| (r.length, r.steady_sum))
                .collect::<Vec<_>>()
        };
        assert_eq!(of("off/uniform:85"), of("off/trained-set"));
        assert!(report.contains("auto/uniform:85 / off/uniform:85"), "{report}");
    }

    #[test]
    fn point_space_answers_the_nearest_in_the_unit_cube() {
        let mut s = PointSpace::new(vec![vec![0.0, 0.0], vec![10.0, 10.0], vec![-4.0, 0.0]]);
        assert_eq!(s.nearest(&[-1.0, 0.0], 2).unwrap(), vec![vec![0.0, 0.0], vec![-4.0, 0.0]]);
        assert_eq!(s.nearest(&[9.0, 9.0], 9).unwrap().len(), 3);
        assert!(s.nearest(&[0.0], 1).is_err());
        assert!(s.nearest(&[0.0, 0.0], 0).is_err());
        assert!(TrainedRuns::parse("off").is_err());
        assert!(parse_comparison("a=b").is_ok() && parse_comparison("ab").is_err());
    }
}
