//! The thesis's experiment (5.2.1): does adapting the action set during evaluation make
//! the *same* trained agent more precise than the uniform set of the same size?
//!
//! Per (size, K ratio, seed): take a Wolpertinger agent trained on a uniform adaspace
//! session (adaptation off) with the ordinary [`train`] loop (one per cell, one per seed
//! with [`ExperimentConfig::train_size`], or given as checkpoints), then evaluate those
//! networks twice for the same number of environment steps from the same episode seeds,
//! without exploration noise and with the precision reward:
//!
//! - (a) on the uniform set it was trained on;
//! - (b) on a fresh session of the same size in manual mode, calling
//!   [`GrpcActionSpace::adapt_now`] every `adapt_every` proto-actions. Adapting from the
//!   client (not the server's auto mode) makes the adaptation step indices exact.
//!
//! Until the first adaptation both runs see identical sets, so they are identical step
//! for step; the comparison is only meaningful after it, which is why the ratios are
//! defined on steps from the first adaptation on:
//!
//! - *average* ratio: adaptive mean / uniform mean over steps `a₁..T`;
//! - *best* ratio: the best of the per-window ratios over the windows between
//!   consecutive adaptations (`[aᵢ, aᵢ₊₁)`, last one to `T`), best meaning highest for
//!   reward and lowest for |θ| (the thesis reported both).
//!
//! Aggregates over seeds carry a 95% confidence interval from Student's t (none with
//! one seed: one run says nothing about its spread).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use rand::rngs::StdRng;
use rand::SeedableRng;
use serde_json::{json, Value};

use crate::action_space::{ActionSpaceClient, ActionSpaceError};
use crate::agent::{
    observe, train, ActionScale, AgentError, RadiusNeighbours, TrainConfig, Wolpertinger,
};
use crate::ddpg::{Ddpg, DdpgConfig, DdpgError};
use crate::env::{make_env, Env, EnvKind, EnvOptions, RewardKind};
use crate::grpc_space::{policy_manual, GrpcActionSpace, SessionConfig};

/// Why an experiment stopped. A failed run names its grid cell.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{0}")]
    Config(String),
    #[error("{path}: {source}")]
    Create { path: PathBuf, source: std::io::Error },
    #[error("writing results: {0}")]
    Write(#[from] std::io::Error),
    #[error("writing results.json: {0}")]
    Json(#[from] serde_json::Error),
    #[error("drawing {path}: {reason}")]
    Draw { path: PathBuf, reason: String },
    #[error(transparent)]
    Agent(#[from] AgentError),
    #[error(transparent)]
    Networks(#[from] DdpgError),
    #[error(transparent)]
    ActionSpace(#[from] ActionSpaceError),
    #[error("size {size}, K ratio {k_ratio}, seed {seed}: {source}")]
    Run { size: u64, k_ratio: f64, seed: u64, source: Box<ExperimentError> },
}

/// Everything one experiment run needs.
#[derive(Debug, Clone)]
pub struct ExperimentConfig {
    pub env: EnvKind,
    /// The reward is forced to precision: the experiment measures precision.
    pub env_options: EnvOptions,
    pub sizes: Vec<u64>,
    pub k_ratios: Vec<f64>,
    pub seeds: u64,
    pub ddpg: DdpgConfig,
    pub train_steps: usize,
    pub warmup_steps: usize,
    pub train_every: usize,
    pub batch_size: usize,
    /// Greedy evaluation of 3 episodes every this many training steps, keeping the best
    /// networks for the experiment (as `train` does); 0 = evaluate the last networks.
    /// DDPG's returns are not monotone in training time, so the best checkpoint is the
    /// better-trained agent for the same budget.
    pub train_eval_every: usize,
    /// Train each seed's agent once, on a uniform set of this size (K = ⌊0.1 × size⌋),
    /// and evaluate that one agent over the whole grid; `None` trains one agent per
    /// (size, K ratio, seed) on the set it is evaluated on. One agent per seed makes the
    /// cells of a seed differ only in the evaluation set, so sizes compare paired.
    pub train_size: Option<u64>,
    /// Trained agents (checkpoints from `train`) to evaluate instead of training: the
    /// i-th is seed i, and `seeds` must equal their number.
    pub checkpoints: Vec<PathBuf>,
    /// How the adaptive evaluation picks the critic's candidates: the K nearest (the
    /// thesis), or by the reach the K nearest have on the uniform set.
    pub adaptive_neighbours: NeighbourRule,
    /// Fraction of the adaptive session's samples drawn uniformly over the box
    /// ([`GrpcActionSpace::set_coverage`]); 0 = only the agent's proto-actions (thesis).
    pub coverage: f64,
    /// Environment steps of each evaluation (episodes restart within the budget).
    pub eval_steps: usize,
    /// Proto-actions between adaptations in the adaptive evaluation.
    pub adapt_every: usize,
    /// A running server; `None` starts one in-process.
    pub server: Option<String>,
    pub out: PathBuf,
    pub progress: bool,
}

/// Which candidates the critic scores in the adaptive evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NeighbourRule {
    /// The K nearest, as on the uniform set (the thesis).
    #[default]
    Nearest,
    /// The K nearest plus every point within the distance the K-th nearest has on the
    /// uniform set of the same size (from the box's centre), at most 4K in all
    /// ([`RadiusNeighbours`]).
    UniformReach,
}

/// K ratio of the shared training run ([`ExperimentConfig::train_size`]).
pub const SHARED_TRAIN_K_RATIO: f64 = 0.1;

/// Seeds of evaluation episodes: far from training's so no start state is shared.
const EVAL_SEED: u64 = 2_000_000;

/// One evaluation episode (possibly cut by the step budget).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStat {
    pub start_step: usize,
    pub length: usize,
    pub total_return: f64,
    pub mean_tilt: f64,
}

/// One `adapt_now` call during an evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Adaptation {
    /// Steps taken before it (the first step on the new set).
    pub step: usize,
    pub swapped: bool,
    pub points_after: u64,
    /// Proto-actions the adaptation ran on, and their mean error to the set before and
    /// after: tells an adaptation that fit the buffer from one that changed nothing.
    pub samples: u64,
    pub error_before: f64,
    pub error_after: f64,
}

/// Per-step record of one evaluation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalTrace {
    pub rewards: Vec<f64>,
    pub tilts: Vec<f64>,
    pub episodes: Vec<EpisodeStat>,
    pub adaptations: Vec<Adaptation>,
    /// Every proto-action sent (box units, packed row-major): the distribution the
    /// adaptive set follows.
    pub protos: Vec<f32>,
}

/// Run `steps` noise-free steps; adapt before step `t` whenever `t` is a positive
/// multiple of `adapt_every` (if given).
pub fn evaluate_trace(
    agent: &mut Wolpertinger<GrpcActionSpace>,
    env: &mut dyn Env,
    steps: usize,
    seed: u64,
    adapt_every: Option<usize>,
) -> Result<EvalTrace, AgentError> {
    let mut trace = EvalTrace::default();
    let mut episode = 0u64;
    let state = env.reset(Some(seed));
    let mut obs = observe(env, &state);
    let (mut start, mut ret, mut tilt) = (0usize, 0.0, 0.0);
    for t in 0..steps {
        if let Some(n) = adapt_every.filter(|&n| n > 0) {
            if t > 0 && t.is_multiple_of(n) {
                let report = agent.space.adapt_now()?;
                trace.adaptations.push(Adaptation {
                    step: t,
                    swapped: report.swapped,
                    points_after: report.size_after,
                    samples: report.samples,
                    error_before: report.mean_error_before,
                    error_after: report.mean_error_after,
                });
            }
        }
        let d = agent.act(&obs, None)?;
        trace.protos.extend_from_slice(&d.proto);
        let step = env.step(&d.action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>())?;
        trace.rewards.push(step.reward);
        trace.tilts.push(env.tilt());
        ret += step.reward;
        tilt += env.tilt();
        obs = observe(env, &step.obs);
        if step.terminated || step.truncated || t + 1 == steps {
            let length = t + 1 - start;
            trace.episodes.push(EpisodeStat {
                start_step: start,
                length,
                total_return: ret,
                mean_tilt: tilt / length as f64,
            });
            episode += 1;
            let state = env.reset(Some(seed + episode));
            obs = observe(env, &state);
            (start, ret, tilt) = (t + 1, 0.0, 0.0);
        }
    }
    Ok(trace)
}

fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// Adaptive/uniform ratios of one seed, for one per-step series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ratios {
    /// Over all steps from the first adaptation on.
    pub average: f64,
    /// Best over the windows between adaptations.
    pub best: f64,
}

/// Ratios of `adaptive` to `uniform` (equal-length per-step series) from the first of
/// `adapt_steps` on; `higher_is_better` picks what "best" means. NaN without adaptations.
pub fn ratios(
    uniform: &[f64],
    adaptive: &[f64],
    adapt_steps: &[usize],
    higher_is_better: bool,
) -> Ratios {
    let t = uniform.len().min(adaptive.len());
    let Some(&first) = adapt_steps.first().filter(|&&s| s < t) else {
        return Ratios { average: f64::NAN, best: f64::NAN };
    };
    let average = mean(&adaptive[first..t]) / mean(&uniform[first..t]);
    let mut bounds: Vec<usize> = adapt_steps.iter().copied().filter(|&s| s < t).collect();
    bounds.push(t);
    let mut best = f64::NAN;
    for w in bounds.windows(2) {
        let r = mean(&adaptive[w[0]..w[1]]) / mean(&uniform[w[0]..w[1]]);
        if !r.is_finite() {
            continue;
        }
        if best.is_nan() || (higher_is_better && r > best) || (!higher_is_better && r < best) {
            best = r;
        }
    }
    Ratios { average, best }
}

/// Two-sided 95% quantile of Student's t with `df` degrees of freedom.
pub fn t_quantile_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        // Beyond the table the quantile is within 2% of these.
        31..=60 => 2.021,
        61..=120 => 2.000,
        _ => 1.960,
    }
}

/// Mean and 95% CI half-width (`None` below two finite values) of `xs`, NaNs dropped.
pub fn mean_ci(xs: &[f64]) -> (f64, Option<f64>) {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let m = mean(&v);
    if v.len() < 2 {
        return (m, None);
    }
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
    (m, Some(t_quantile_975(v.len() - 1) * (var / v.len() as f64).sqrt()))
}

/// One (size, K ratio, seed) run.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub size: u64,
    pub points: usize,
    pub k_ratio: f64,
    pub k: usize,
    pub seed: u64,
    pub train_seconds: f64,
    pub uniform: EvalTrace,
    pub adaptive: EvalTrace,
    /// The adaptive set when its evaluation ended.
    pub final_set: Vec<Vec<f64>>,
    /// The environment's action box.
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    pub reward: Ratios,
    pub tilt: Ratios,
}

impl RunResult {
    fn adapt_steps(&self) -> Vec<usize> {
        self.adaptive.adaptations.iter().map(|a| a.step).collect()
    }
}

/// Opens a session on `server`, or on a fresh embedded one.
fn open_space(
    server: Option<&str>,
    cfg: &SessionConfig,
) -> Result<GrpcActionSpace, ExperimentError> {
    Ok(match server {
        Some(url) => GrpcActionSpace::connect(url, cfg)?,
        None => GrpcActionSpace::embedded(cfg)?,
    })
}

/// Networks after training, and how long training took.
struct Trained {
    ddpg: Ddpg,
    seconds: f64,
}

/// Train one agent with the ordinary loop on a uniform session of `size` points and
/// ⌊`k_ratio` × points⌋ neighbours (adaptation off); the best periodic evaluation's
/// networks if `train_eval_every` is set.
fn train_agent(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    size: u64,
    k_ratio: f64,
    seed: u64,
) -> Result<Trained, ExperimentError> {
    let mut env = make_env(cfg.env, opts);
    let uniform = SessionConfig::uniform(env.action_low(), env.action_high(), size);
    let space = open_space(cfg.server.as_deref(), &uniform)?;
    let k = neighbours(k_ratio, space.len());
    let ddpg = Ddpg::new(
        env.state_dim(),
        env.action_dim(),
        cfg.ddpg.clone(),
        &mut StdRng::seed_from_u64(seed),
    )?;
    let scale = ActionScale::new(env.action_low(), env.action_high());
    let mut agent = Wolpertinger::new(ddpg, space, scale, k);
    let checkpoint_dir = tempfile::tempdir()?;
    let tc = TrainConfig {
        batch_size: cfg.batch_size,
        warmup_steps: cfg.warmup_steps,
        train_every: cfg.train_every,
        max_steps: cfg.train_steps,
        seed,
        progress: false,
        eval_every: cfg.train_eval_every,
        eval_episodes: 3,
        best_checkpoint: (cfg.train_eval_every > 0)
            .then(|| checkpoint_dir.path().join("best.safetensors")),
        ..TrainConfig::default()
    };
    let summary = train(&mut agent, env.as_mut(), &tc, None)?;
    if let (Some(_), Some(path)) = (summary.best_eval, &tc.best_checkpoint) {
        agent.ddpg.load(path)?;
    }
    Ok(Trained { ddpg: agent.ddpg, seconds: summary.seconds })
}

/// K for a ratio of a set of `points`: at least 1, at most the set.
fn neighbours(k_ratio: f64, points: usize) -> usize {
    ((k_ratio * points as f64).floor() as usize).clamp(1, points.max(1))
}

/// Evaluate `trained` on the uniform set of `size` points and on a set of the same size
/// adapting every `adapt_every` proto-actions.
fn evaluate_pair(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    trained: &Trained,
    size: u64,
    k_ratio: f64,
    seed: u64,
) -> Result<RunResult, ExperimentError> {
    let mut env = make_env(cfg.env, opts);
    let uniform = SessionConfig::uniform(env.action_low(), env.action_high(), size);
    let mut space = open_space(cfg.server.as_deref(), &uniform)?;
    // Evaluation must not feed the uniform session's buffer (it never adapts anyway).
    space.record = false;
    let points = space.len();
    let k = neighbours(k_ratio, points);
    let mut ddpg = Ddpg::new(
        env.state_dim(),
        env.action_dim(),
        cfg.ddpg.clone(),
        &mut StdRng::seed_from_u64(seed),
    )?;
    ddpg.copy_from(&trained.ddpg)?;
    let scale = ActionScale::new(env.action_low(), env.action_high());
    let mut agent = Wolpertinger::new(ddpg, space, scale, k);
    let eval_seed = EVAL_SEED + 1_000 * seed;
    let uniform_trace = evaluate_trace(&mut agent, env.as_mut(), cfg.eval_steps, eval_seed, None)?;

    // Same server as the uniform session (an embedded one lives in the uniform space,
    // which therefore must outlive this client: swapped back and dropped last).
    let url = match (&cfg.server, agent.space.embedded_addr()) {
        (Some(url), _) => url.clone(),
        (None, Some(addr)) => format!("http://{addr}"),
        (None, None) => {
            return Err(ExperimentError::Config("no server to open the adaptive session on".into()))
        }
    };
    let adaptive_cfg = SessionConfig { policy: policy_manual(), ..uniform };
    let mut adaptive_space = GrpcActionSpace::connect(&url, &adaptive_cfg)?;
    adaptive_space.set_coverage(cfg.coverage, env.action_low(), env.action_high(), seed);
    if cfg.adaptive_neighbours == NeighbourRule::UniformReach {
        agent.radius = Some(RadiusNeighbours { radius: uniform_reach(&mut agent, k)?, max: 4 * k });
    }
    let uniform_space = std::mem::replace(&mut agent.space, adaptive_space);
    agent.space.record = true;
    let adaptive_trace =
        evaluate_trace(&mut agent, env.as_mut(), cfg.eval_steps, eval_seed, Some(cfg.adapt_every));
    let final_set = agent.space.action_set().map(|(points, _)| points);
    let adaptive_space = std::mem::replace(&mut agent.space, uniform_space);
    drop(adaptive_space);
    let adaptive_trace = adaptive_trace?;
    let final_set = final_set?;
    let steps: Vec<usize> = adaptive_trace.adaptations.iter().map(|a| a.step).collect();
    Ok(RunResult {
        size,
        points,
        k_ratio,
        k,
        seed,
        train_seconds: trained.seconds,
        reward: ratios(&uniform_trace.rewards, &adaptive_trace.rewards, &steps, true),
        tilt: ratios(&uniform_trace.tilts, &adaptive_trace.tilts, &steps, false),
        uniform: uniform_trace,
        adaptive: adaptive_trace,
        final_set,
        low: env.action_low().to_vec(),
        high: env.action_high().to_vec(),
    })
}

/// Unit-cube distance from the box's centre to its K-th nearest point of `agent`'s set.
fn uniform_reach(
    agent: &mut Wolpertinger<GrpcActionSpace>,
    k: usize,
) -> Result<f64, ExperimentError> {
    let centre = agent.scale.to_box(&vec![0.0; agent.ddpg.act_dim()]);
    let near = agent.space.nearest(&centre, k)?;
    Ok(near.last().map_or(0.0, |a| f64::from(agent.scale.unit_cube_distance(a, &centre))))
}

/// One row of the results table: a (size, K ratio) cell over seeds.
#[derive(Debug, Clone)]
pub struct CellSummary {
    pub size: u64,
    pub points: usize,
    pub k_ratio: f64,
    pub k: usize,
    pub seeds: usize,
    /// (name, mean, CI half-width) in [`CellSummary::METRICS`] order.
    pub values: Vec<(&'static str, f64, Option<f64>)>,
}

impl CellSummary {
    pub const METRICS: [&'static str; 8] = [
        "uniform_reward",
        "adaptive_reward",
        "uniform_abs_theta",
        "adaptive_abs_theta",
        "reward_ratio_avg",
        "reward_ratio_best",
        "abs_theta_ratio_avg",
        "abs_theta_ratio_best",
    ];

    fn from_runs(runs: &[&RunResult]) -> Self {
        let col = |f: &dyn Fn(&RunResult) -> f64| runs.iter().map(|r| f(r)).collect::<Vec<_>>();
        let series: [Vec<f64>; 8] = [
            col(&|r| mean(&r.uniform.rewards)),
            col(&|r| mean(&r.adaptive.rewards)),
            col(&|r| mean(&r.uniform.tilts)),
            col(&|r| mean(&r.adaptive.tilts)),
            col(&|r| r.reward.average),
            col(&|r| r.reward.best),
            col(&|r| r.tilt.average),
            col(&|r| r.tilt.best),
        ];
        let first = runs[0];
        Self {
            size: first.size,
            points: first.points,
            k_ratio: first.k_ratio,
            k: first.k,
            seeds: runs.len(),
            values: Self::METRICS
                .iter()
                .zip(series.iter())
                .map(|(name, xs)| {
                    let (m, ci) = mean_ci(xs);
                    (*name, m, ci)
                })
                .collect(),
        }
    }

    pub fn get(&self, name: &str) -> Option<(f64, Option<f64>)> {
        self.values.iter().find(|v| v.0 == name).map(|v| (v.1, v.2))
    }
}

/// The thesis's size claim, per K ratio: adaptive at `size` against uniform at the
/// smallest grid size with at least 8× the points.
#[derive(Debug, Clone)]
pub struct SizeComparison {
    pub k_ratio: f64,
    pub size: u64,
    pub points: usize,
    pub larger_size: u64,
    pub larger_points: usize,
    /// Per seed: adaptive mean |θ| at `size` over uniform mean |θ| at `larger_size`,
    /// both over the steps from the adaptive run's first adaptation on; mean and 95% CI.
    pub ratio: f64,
    pub ratio_ci95: Option<f64>,
    pub seeds: usize,
}

/// Every (K ratio, size) of `runs` that has an 8×-larger uniform cell with the same seeds.
pub fn size_comparisons(runs: &[RunResult]) -> Vec<SizeComparison> {
    let mut out = Vec::new();
    let mut keys: Vec<(f64, u64, usize)> =
        runs.iter().map(|r| (r.k_ratio, r.size, r.points)).collect();
    keys.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
    keys.dedup();
    for &(k_ratio, size, points) in &keys {
        let Some(&(_, larger_size, larger_points)) =
            keys.iter().find(|c| c.0 == k_ratio && c.2 >= 8 * points)
        else {
            continue;
        };
        let per_seed: Vec<f64> = runs
            .iter()
            .filter(|r| r.k_ratio == k_ratio && r.size == size)
            .filter_map(|small| {
                let big = runs.iter().find(|r| {
                    r.k_ratio == k_ratio && r.size == larger_size && r.seed == small.seed
                })?;
                let first = *small.adapt_steps().first()?;
                let t = small.adaptive.tilts.len().min(big.uniform.tilts.len());
                (first < t).then(|| {
                    mean(&small.adaptive.tilts[first..t]) / mean(&big.uniform.tilts[first..t])
                })
            })
            .collect();
        if per_seed.is_empty() {
            continue;
        }
        let (ratio, ratio_ci95) = mean_ci(&per_seed);
        out.push(SizeComparison {
            k_ratio,
            size,
            points,
            larger_size,
            larger_points,
            ratio,
            ratio_ci95,
            seeds: per_seed.len(),
        });
    }
    out
}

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

/// What an experiment produced.
#[derive(Debug)]
pub struct ExperimentOutput {
    pub runs: Vec<RunResult>,
    pub cells: Vec<CellSummary>,
}

/// Runs the whole grid and writes `results.csv`, `results.json`, `runs.csv`,
/// `episodes.csv` and the figures to `cfg.out`.
pub fn run_experiment(cfg: &ExperimentConfig) -> Result<ExperimentOutput, ExperimentError> {
    // Checked up front: an empty grid would only fail at the figures, after all the work.
    if cfg.sizes.is_empty() || cfg.k_ratios.is_empty() || cfg.seeds == 0 {
        return Err(ExperimentError::Config(
            "need at least one size, one K ratio and one seed".into(),
        ));
    }
    if !cfg.checkpoints.is_empty() && cfg.checkpoints.len() as u64 != cfg.seeds {
        return Err(ExperimentError::Config(format!(
            "{} checkpoints for {} seeds: each checkpoint is one seed",
            cfg.checkpoints.len(),
            cfg.seeds
        )));
    }
    if !(0.0..=0.9).contains(&cfg.coverage) {
        return Err(ExperimentError::Config(format!(
            "coverage must be in [0, 0.9], got {}",
            cfg.coverage
        )));
    }
    if !(cfg.k_ratios.iter().all(|&r| r > 0.0 && r <= 1.0)) {
        return Err(ExperimentError::Config(format!(
            "K ratios must be in (0, 1]: {:?}",
            cfg.k_ratios
        )));
    }
    if !(cfg.adapt_every > 0 && cfg.eval_steps > cfg.adapt_every) {
        return Err(ExperimentError::Config(format!(
            "the evaluation ({} steps) must be longer than --adapt-every ({}), or nothing adapts",
            cfg.eval_steps, cfg.adapt_every
        )));
    }
    let opts = EnvOptions { reward: RewardKind::Precision, ..cfg.env_options.clone() };
    std::fs::create_dir_all(cfg.out.join("figures"))
        .map_err(|source| ExperimentError::Create { path: cfg.out.clone(), source })?;
    let total = cfg.sizes.len() * cfg.k_ratios.len() * cfg.seeds as usize;
    let bar = if cfg.progress {
        let bar = ProgressBar::new(total as u64);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} runs {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar
    } else {
        ProgressBar::hidden()
    };
    let mut runs = Vec::with_capacity(total);
    let agents_dir = cfg.out.join("agents");
    for seed in 0..cfg.seeds {
        // With a shared training size, this seed's one agent (saved for later use).
        let shared =
            match (cfg.checkpoints.get(seed as usize), cfg.train_size) {
                (Some(path), _) => {
                    let env = make_env(cfg.env, &opts);
                    let mut ddpg = Ddpg::new(
                        env.state_dim(),
                        env.action_dim(),
                        cfg.ddpg.clone(),
                        &mut StdRng::seed_from_u64(seed),
                    )?;
                    ddpg.load(path)?;
                    Some(Trained { ddpg, seconds: 0.0 })
                }
                (None, Some(size)) => {
                    bar.set_message(format!("training seed {seed} on {size} points"));
                    let trained = train_agent(cfg, &opts, size, SHARED_TRAIN_K_RATIO, seed)
                        .map_err(|e| ExperimentError::Run {
                            size,
                            k_ratio: SHARED_TRAIN_K_RATIO,
                            seed,
                            source: Box::new(e),
                        })?;
                    std::fs::create_dir_all(&agents_dir).map_err(|source| {
                        ExperimentError::Create { path: agents_dir.clone(), source }
                    })?;
                    trained.ddpg.save(&agents_dir.join(format!("seed{seed}.safetensors")))?;
                    Some(trained)
                }
                (None, None) => None,
            };
        for &size in &cfg.sizes {
            for &k_ratio in &cfg.k_ratios {
                bar.set_message(format!("size {size} K ratio {k_ratio} seed {seed}"));
                let run = (|| {
                    let own;
                    let trained = match &shared {
                        Some(t) => t,
                        None => {
                            own = train_agent(cfg, &opts, size, k_ratio, seed)?;
                            &own
                        }
                    };
                    evaluate_pair(cfg, &opts, trained, size, k_ratio, seed)
                })()
                .map_err(|e| ExperimentError::Run {
                    size,
                    k_ratio,
                    seed,
                    source: Box::new(e),
                })?;
                // A hidden bar drops println; --quiet still reports each run.
                let line = format!(
                    "size {size} K ratio {k_ratio} seed {seed}: mean |theta| uniform {:.5} adaptive {:.5}, ratio after first adaptation {:.3}",
                    mean(&run.uniform.tilts),
                    mean(&run.adaptive.tilts),
                    run.tilt.average
                );
                if cfg.progress {
                    bar.println(line);
                } else {
                    eprintln!("{line}");
                }
                reward_figure(&cfg.out.join("figures"), &run)?;
                distribution_figure(&cfg.out.join("figures"), &run)?;
                runs.push(run);
                bar.inc(1);
            }
        }
    }
    bar.finish_and_clear();
    let mut cells = Vec::new();
    for &size in &cfg.sizes {
        for &k_ratio in &cfg.k_ratios {
            let cell: Vec<&RunResult> =
                runs.iter().filter(|r| r.size == size && r.k_ratio == k_ratio).collect();
            if !cell.is_empty() {
                cells.push(CellSummary::from_runs(&cell));
            }
        }
    }
    write_outputs(cfg, &opts, &runs, &cells)?;
    ratio_figure(&cfg.out.join("figures").join("ratio_vs_size.png"), &cells)?;
    ratio_figure(&cfg.out.join("figures").join("ratio_vs_size.svg"), &cells)?;
    Ok(ExperimentOutput { runs, cells })
}

fn create(path: &Path) -> Result<BufWriter<File>, ExperimentError> {
    let file = File::create(path)
        .map_err(|source| ExperimentError::Create { path: path.to_path_buf(), source })?;
    Ok(BufWriter::new(file))
}

fn write_outputs(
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

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

const UNIFORM_COLOR: RGBColor = RGBColor(31, 119, 180);
const ADAPTIVE_COLOR: RGBColor = RGBColor(214, 39, 40);

/// `figures/reward_s{size}_k{ratio}_seed{seed}.png`: episode returns (x = the step the
/// episode ended at, so both runs share an axis) and running mean |θ| per step, with the
/// adaptations as vertical lines.
fn reward_figure(dir: &Path, run: &RunResult) -> Result<(), ExperimentError> {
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

/// A chart on `area` with the experiment's figure style: a caption of `font` px and the
/// same margins and label areas in every panel.
/// Registers the bundled DejaVu Sans as plotters' "sans-serif", once per process, so
/// figures render without fontconfig or any font installed on the machine.
fn register_bundled_font() {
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
fn distribution_figure(dir: &Path, run: &RunResult) -> Result<(), ExperimentError> {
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
fn ratio_figure(path: &Path, cells: &[CellSummary]) -> Result<(), ExperimentError> {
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
    fn t_quantiles_match_the_table_values() {
        assert_eq!(t_quantile_975(1), 12.706);
        assert_eq!(t_quantile_975(2), 4.303);
        assert_eq!(t_quantile_975(10), 2.228);
        assert!(t_quantile_975(0).is_nan());
        assert_eq!(t_quantile_975(1000), 1.960);
    }

    #[test]
    fn mean_ci_uses_the_t_interval_and_none_for_one_value() {
        let (m, ci) = mean_ci(&[1.0, 3.0]);
        assert_eq!(m, 2.0);
        // s = √2, n = 2: 12.706 · √2/√2.
        assert!((ci.unwrap() - 12.706).abs() < 1e-9);
        assert_eq!(mean_ci(&[5.0]), (5.0, None));
        let (m, ci) = mean_ci(&[4.0, f64::NAN]);
        assert_eq!((m, ci), (4.0, None));
    }

    #[test]
    fn ratios_start_at_the_first_adaptation_and_pick_the_best_window() {
        let uniform = [1.0, 1.0, 2.0, 2.0, 2.0, 2.0];
        let adaptive = [9.0, 9.0, 1.0, 1.0, 3.0, 3.0];
        // Windows [2, 4) and [4, 6): ratios 0.5 and 1.5; overall 8/8.
        let up = ratios(&uniform, &adaptive, &[2, 4], true);
        assert_eq!(up, Ratios { average: 1.0, best: 1.5 });
        let down = ratios(&uniform, &adaptive, &[2, 4], false);
        assert_eq!(down.best, 0.5);
        assert!(ratios(&uniform, &adaptive, &[], true).average.is_nan());
    }

    #[test]
    fn running_mean_is_trailing() {
        assert_eq!(running_mean(&[2.0, 4.0, 6.0, 8.0], 2), vec![2.0, 3.0, 5.0, 7.0]);
    }
}
