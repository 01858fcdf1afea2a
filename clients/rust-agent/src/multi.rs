//! Issue 13's multi-dimensional cart-pole experiment: a composite of 1-D agents acting
//! through one n-D discrete action set.
//!
//! [`Composite`] holds n copies of trained 1-D cart-pole agents (pole `i` uses the
//! `i mod m`-th of m checkpoints). Acting on a [`MultiCartPole`]: the proto-action is the
//! concatenation of the n actors' outputs; the K nearest n-D discrete actions come from
//! one n-D action space (an adaspace session over gRPC, or a local product grid); each
//! candidate is scored by the sum of the n per-pole critics `Q_i(s_i, a_i)` (the poles are
//! independent, so the sum is the composite's Q); the best is applied. Training stays
//! 1-D, so what changes between arms is only the n-D action set: the cost of dimension.
//!
//! [`run_arm`] evaluates one arm (a set kind and size) for one seed on fixed episode
//! seeds, so arms are paired: the same networks and the same initial states.
//! [`summarise`] reduces per-episode records to per-seed steady-state |θ| (steps from
//! index `SKIP` on, each step's mean over the poles of `|θ_i|`) and falls, and compares
//! arms by per-seed log ratios with Student-t 95% CIs, reported as geometric means.

use std::fmt::Write as _;
use std::path::PathBuf;

use rand::rngs::StdRng;
use rand::SeedableRng;

use crate::action_space::{ActionSpaceError, DiscreteActionSpace, UniformGrid};
use crate::agent::ActionScale;
use crate::ddpg::{Ddpg, DdpgConfig, DdpgError};
use crate::env::multicart::{MultiCartConfig, MultiCartError, MultiCartPole};
use crate::env::{Env, EnvError, RewardKind};
use crate::experiment::mean_ci;
use crate::grpc_space::{policy_manual, GrpcActionSpace, SessionConfig};

/// Steps skipped at the start of every episode for the steady-state |θ|.
pub const SKIP: usize = 100;

/// Errors from the multi-cart-pole experiment.
#[derive(Debug, thiserror::Error)]
pub enum MultiError {
    #[error(transparent)]
    Networks(#[from] DdpgError),
    #[error(transparent)]
    ActionSpace(#[from] ActionSpaceError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Poles(#[from] MultiCartError),
    #[error("no checkpoints given")]
    NoCheckpoints,
    #[error("the action space returned no actions")]
    NoActions,
    #[error("writing {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("bad arm {0:?}: expected uniform:SIZE, adaptive:SIZE:ITERATIONS or grid:PER_AXIS")]
    Arm(String),
}

/// n 1-D cart-pole agents acting as one n-D agent.
#[derive(Debug)]
pub struct Composite {
    nets: Vec<Ddpg>,
    /// The 1-D force box `[-10, 10]` ↔ the networks' `[-1, 1]`.
    scale: ActionScale,
    column: Vec<f32>,
}

impl Composite {
    /// Pole `i` uses `checkpoints[i % len]` (actor and critic of a 1-D `cartpole` agent).
    pub fn load(checkpoints: &[PathBuf], poles: usize) -> Result<Self, MultiError> {
        if checkpoints.is_empty() {
            return Err(MultiError::NoCheckpoints);
        }
        let mut nets = Vec::with_capacity(poles);
        for i in 0..poles {
            let mut d = Ddpg::new(4, 1, DdpgConfig::default(), &mut StdRng::seed_from_u64(0))?;
            d.load(&checkpoints[i % checkpoints.len()])?;
            nets.push(d);
        }
        Ok(Self::from_nets(nets))
    }

    /// A composite of given 1-D networks (obs 4, action 1), pole `i` driven by `nets[i]`.
    pub fn from_nets(nets: Vec<Ddpg>) -> Self {
        Self { nets, scale: ActionScale::new(&[-10.0], &[10.0]), column: Vec::new() }
    }

    fn observation(env: &MultiCartPole, i: usize) -> Vec<f32> {
        let scale = MultiCartPole::pole_observation_scale();
        env.pole_state(i).iter().zip(scale).map(|(x, s)| (x / s) as f32).collect()
    }

    /// The proto-action in box units: actor `i`'s output (clipped to `[-1, 1]`) as force `i`.
    pub fn proto(&self, env: &MultiCartPole) -> Result<Vec<f32>, MultiError> {
        let mut proto = Vec::with_capacity(self.nets.len());
        for (i, d) in self.nets.iter().enumerate() {
            let p = d.proto_action(&Self::observation(env, i))?[0].clamp(-1.0, 1.0);
            proto.push(self.scale.to_box(&[p])[0]);
        }
        Ok(proto)
    }

    /// Σ_i Q_i(s_i, a_i) of each candidate (box units).
    pub fn scores(
        &mut self,
        env: &MultiCartPole,
        candidates: &[Vec<f32>],
    ) -> Result<Vec<f32>, MultiError> {
        let mut total = vec![0.0f32; candidates.len()];
        for (i, d) in self.nets.iter().enumerate() {
            self.column.clear();
            self.column.extend(candidates.iter().map(|a| self.scale.to_unit(&[a[i]])[0]));
            let q = d.q_values(&Self::observation(env, i), &self.column)?;
            for (t, q) in total.iter_mut().zip(q) {
                *t += q;
            }
        }
        Ok(total)
    }

    /// The proto-action and the best-scored of its `k` nearest discrete actions.
    pub fn act(
        &mut self,
        env: &MultiCartPole,
        space: &mut dyn DiscreteActionSpace,
        k: usize,
    ) -> Result<(Vec<f32>, Vec<f32>), MultiError> {
        let proto = self.proto(env)?;
        let near = space.nearest(&proto, k)?;
        let best = if near.len() == 1 {
            0
        } else {
            let q = self.scores(env, &near)?;
            q.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i)
        };
        let action = near.into_iter().nth(best).ok_or(MultiError::NoActions)?;
        Ok((proto, action))
    }
}

/// Which discrete action set an arm evaluates on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arm {
    /// An adaspace session of this size, adaptation off (the initial full tree).
    Uniform(u64),
    /// An adaspace session of this size in manual mode, adapted every
    /// [`EvalConfig::adapt_every`] proto-actions with at most this many tree updates.
    Adaptive(u64, u32),
    /// A local product grid with this many points per axis, both ends included.
    Grid(usize),
}

impl Arm {
    /// `uniform:SIZE`, `adaptive:SIZE:ITERATIONS` or `grid:PER_AXIS`.
    pub fn parse(s: &str) -> Result<Self, MultiError> {
        let bad = || MultiError::Arm(s.to_owned());
        let parts: Vec<&str> = s.split(':').collect();
        let num = |i: usize| parts.get(i).and_then(|p| p.parse::<u64>().ok()).ok_or_else(bad);
        match (parts[0], parts.len()) {
            ("uniform", 2) => Ok(Self::Uniform(num(1)?)),
            ("adaptive", 3) => {
                Ok(Self::Adaptive(num(1)?, u32::try_from(num(2)?).map_err(|_| bad())?))
            }
            ("grid", 2) => Ok(Self::Grid(usize::try_from(num(1)?).map_err(|_| bad())?)),
            _ => Err(bad()),
        }
    }

    pub fn label(&self) -> String {
        match self {
            Self::Uniform(s) => format!("uniform:{s}"),
            Self::Adaptive(s, i) => format!("adaptive:{s}:{i}"),
            Self::Grid(p) => format!("grid:{p}"),
        }
    }
}

/// How an arm is evaluated.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub poles: usize,
    pub k: usize,
    pub episodes: usize,
    pub max_steps: u32,
    pub adapt_every: usize,
    /// A running adaspace server, or `None` for an embedded one.
    pub server: Option<String>,
}

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    pub arm: String,
    pub points: usize,
    pub seed: u64,
    pub episode: usize,
    pub length: usize,
    pub fell: bool,
    /// Sum and count of the per-step mean |θ| over steps `SKIP..length`.
    pub steady_sum: f64,
    pub steady_steps: usize,
    pub mean_abs_theta: f64,
    /// Adaptations run before this episode ended (whole run).
    pub adaptations: usize,
}

impl EpisodeRow {
    pub const CSV_HEADER: &'static str = "poles,arm,points,k,seed,episode,length,fell,steady_abs_theta,steady_steps,mean_abs_theta,adaptations";

    pub fn csv_row(&self, poles: usize, k: usize) -> String {
        format!(
            "{poles},{},{},{k},{},{},{},{},{},{},{},{}",
            self.arm,
            self.points,
            self.seed,
            self.episode,
            self.length,
            u8::from(self.fell),
            self.steady_sum / self.steady_steps.max(1) as f64,
            self.steady_steps,
            self.mean_abs_theta,
            self.adaptations
        )
    }
}

/// The seed of episode `e` of seed `seed` (the same in every arm: paired initial states).
pub fn episode_seed(seed: u64, e: usize) -> u64 {
    1_000_000 + seed * 1_000 + e as u64
}

/// Evaluate `agent` on `arm` for `seed`'s episodes, noise-free.
pub fn run_arm(
    agent: &mut Composite,
    arm: Arm,
    seed: u64,
    cfg: &EvalConfig,
) -> Result<Vec<EpisodeRow>, MultiError> {
    let mut env = MultiCartPole::new(MultiCartConfig {
        poles: cfg.poles,
        max_steps: Some(cfg.max_steps),
        reward: RewardKind::Precision,
        ..MultiCartConfig::default()
    })?;
    let low: Vec<f64> = env.action_low().to_vec();
    let high: Vec<f64> = env.action_high().to_vec();
    let (mut grpc, mut grid) = (None, None);
    match arm {
        Arm::Uniform(size) | Arm::Adaptive(size, _) => {
            let mut session = SessionConfig::uniform(&low, &high, size);
            if matches!(arm, Arm::Adaptive(..)) {
                session.policy = policy_manual();
            }
            grpc = Some(GrpcActionSpace::connect_or_embedded(cfg.server.as_deref(), &session)?);
        }
        Arm::Grid(per) => {
            let lo: Vec<f32> = low.iter().map(|&v| v as f32).collect();
            let hi: Vec<f32> = high.iter().map(|&v| v as f32).collect();
            grid = Some(UniformGrid::new(&lo, &hi, &vec![per; cfg.poles])?);
        }
    }
    let space: &mut dyn DiscreteActionSpace = match (grpc.as_mut(), grid.as_mut()) {
        (Some(g), _) => g,
        (None, Some(g)) => g,
        (None, None) => unreachable!("one of the two is built above"),
    };
    let points = space.len();
    let iterations = match arm {
        Arm::Adaptive(_, i) => Some(i),
        _ => None,
    };
    let (mut protos, mut adaptations) = (0usize, 0usize);
    let mut rows = Vec::with_capacity(cfg.episodes);
    for e in 0..cfg.episodes {
        env.reset(Some(episode_seed(seed, e)));
        let (mut length, mut sum, mut steady_sum, mut steady_steps) = (0, 0.0, 0.0, 0);
        let fell = loop {
            if let (Some(it), Some(g)) = (iterations, grpc.as_mut()) {
                if protos > 0 && protos.is_multiple_of(cfg.adapt_every.max(1)) {
                    g.adapt_iterations(it)?;
                    adaptations += 1;
                }
            }
            let space: &mut dyn DiscreteActionSpace = match (grpc.as_mut(), grid.as_mut()) {
                (Some(g), _) => g,
                (None, Some(g)) => g,
                (None, None) => unreachable!("one of the two is built above"),
            };
            let (_, action) = agent.act(&env, space, cfg.k)?;
            protos += 1;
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
            arm: arm.label(),
            points,
            seed,
            episode: e,
            length,
            fell,
            steady_sum,
            steady_steps,
            mean_abs_theta: sum / length as f64,
            adaptations,
        });
    }
    Ok(rows)
}

/// One arm over seeds.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSummary {
    pub arm: String,
    pub points: usize,
    /// Per seed (in `seeds` order): the step-weighted steady-state mean |θ| and falls.
    pub steady: Vec<f64>,
    pub falls: Vec<usize>,
}

/// Per-arm, per-seed steady-state |θ| and falls, arms in first-seen order.
pub fn summarise(rows: &[EpisodeRow], seeds: &[u64]) -> Vec<ArmSummary> {
    let mut arms: Vec<(String, usize)> = Vec::new();
    for r in rows {
        if !arms.iter().any(|(a, _)| *a == r.arm) {
            arms.push((r.arm.clone(), r.points));
        }
    }
    arms.into_iter()
        .map(|(arm, points)| {
            let (mut steady, mut falls) = (Vec::new(), Vec::new());
            for &s in seeds {
                let of = || rows.iter().filter(|r| r.arm == arm && r.seed == s);
                let (sum, n) =
                    of().fold((0.0, 0), |(a, b), r| (a + r.steady_sum, b + r.steady_steps));
                steady.push(if n == 0 { f64::NAN } else { sum / n as f64 });
                falls.push(of().filter(|r| r.fell).count());
            }
            ArmSummary { arm, points, steady, falls }
        })
        .collect()
}

/// Geometric mean over seeds of `a / b` with its 95% CI `(ratio, low, high)`, from the
/// per-seed log ratios (Student's t); the CI is `None` below two seeds.
pub fn log_ratio(a: &[f64], b: &[f64]) -> (f64, Option<(f64, f64)>) {
    let logs: Vec<f64> = a.iter().zip(b).map(|(x, y)| (x / y).ln()).collect();
    let (m, h) = mean_ci(&logs);
    (m.exp(), h.map(|h| ((m - h).exp(), (m + h).exp())))
}

/// The markdown tables: per arm (geometric mean of the per-seed steady |θ|, falls), and
/// every arm against every earlier one.
pub fn table(summaries: &[ArmSummary], seeds: &[u64]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "| arm | points | steady \\|θ\\| per seed (mrad) | geometric mean (mrad) | falls |"
    );
    let _ = writeln!(out, "| --- | --- | --- | --- | --- |");
    for s in summaries {
        let per: Vec<String> = s.steady.iter().map(|v| format!("{:.3}", v * 1e3)).collect();
        let gm = (s.steady.iter().map(|v| v.ln()).sum::<f64>() / s.steady.len() as f64).exp();
        let falls: usize = s.falls.iter().sum();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.3} | {falls} |",
            s.arm,
            s.points,
            per.join(", "),
            gm * 1e3
        );
    }
    let _ = writeln!(out, "\n{} seeds ({seeds:?}).\n", seeds.len());
    let _ = writeln!(out, "| ratio (steady \\|θ\\|) | geometric mean | 95% CI |");
    let _ = writeln!(out, "| --- | --- | --- |");
    for (j, a) in summaries.iter().enumerate() {
        for b in &summaries[..j] {
            let (r, ci) = log_ratio(&a.steady, &b.steady);
            let ci = ci.map_or("n/a".to_owned(), |(l, h)| format!("[{l:.3}, {h:.3}]"));
            let _ = writeln!(out, "| {} / {} | {r:.3} | {ci} |", a.arm, b.arm);
        }
    }
    out
}

/// A whole run: every arm for every seed, in that order (arm-major).
#[derive(Debug, Clone)]
pub struct MultiRun {
    pub eval: EvalConfig,
    pub checkpoints: Vec<PathBuf>,
    pub arms: Vec<Arm>,
    pub seeds: Vec<u64>,
    pub out: PathBuf,
}

/// Run every (arm, seed), log each to stderr, write `episodes.csv` and `table.md` to
/// `out`, and return the table.
pub fn run_multi(run: &MultiRun) -> Result<String, MultiError> {
    let io = |path: &std::path::Path| {
        let path = path.display().to_string();
        move |source| MultiError::Io { path, source }
    };
    std::fs::create_dir_all(&run.out).map_err(io(&run.out))?;
    let mut agent = Composite::load(&run.checkpoints, run.eval.poles)?;
    let mut rows = Vec::new();
    for &arm in &run.arms {
        for &seed in &run.seeds {
            let start = std::time::Instant::now();
            let got = run_arm(&mut agent, arm, seed, &run.eval)?;
            let falls = got.iter().filter(|r| r.fell).count();
            let (sum, n) =
                got.iter().fold((0.0, 0), |(a, b), r| (a + r.steady_sum, b + r.steady_steps));
            eprintln!(
                "{} seed {seed}: {} points, steady |θ| {:.3} mrad, {falls} falls, {:.1} s",
                arm.label(),
                got.first().map_or(0, |r| r.points),
                sum / n.max(1) as f64 * 1e3,
                start.elapsed().as_secs_f64()
            );
            rows.extend(got);
        }
    }
    let mut csv = String::from(EpisodeRow::CSV_HEADER);
    csv.push('\n');
    for r in &rows {
        csv.push_str(&r.csv_row(run.eval.poles, run.eval.k));
        csv.push('\n');
    }
    let path = run.out.join("episodes.csv");
    std::fs::write(&path, csv).map_err(io(&path))?;
    let table = table(&summarise(&rows, &run.seeds), &run.seeds);
    let path = run.out.join("table.md");
    std::fs::write(&path, &table).map_err(io(&path))?;
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arms_parse_and_print_back() {
        for s in ["uniform:341", "adaptive:585:1", "grid:64"] {
            assert_eq!(Arm::parse(s).unwrap().label(), s);
        }
        for s in ["uniform", "adaptive:3", "grid:x", "tree:4"] {
            assert!(Arm::parse(s).is_err(), "{s}");
        }
    }

    #[test]
    fn composite_scores_are_the_sum_of_per_pole_critics() {
        let mut rng = StdRng::seed_from_u64(1);
        let nets: Vec<Ddpg> =
            (0..2).map(|_| Ddpg::new(4, 1, DdpgConfig::default(), &mut rng).unwrap()).collect();
        let mut env = MultiCartPole::new(MultiCartConfig::default()).unwrap();
        env.reset(Some(3));
        let o0 = Composite::observation(&env, 0);
        let o1 = Composite::observation(&env, 1);
        let want: Vec<f32> = [[2.0f32, -5.0], [-10.0, 10.0]]
            .iter()
            .map(|a| {
                nets[0].q_values(&o0, &[a[0] / 10.0]).unwrap()[0]
                    + nets[1].q_values(&o1, &[a[1] / 10.0]).unwrap()[0]
            })
            .collect();
        let p0 = nets[0].proto_action(&o0).unwrap()[0].clamp(-1.0, 1.0) * 10.0;
        let mut c = Composite::from_nets(nets);
        let got = c.scores(&env, &[vec![2.0, -5.0], vec![-10.0, 10.0]]).unwrap();
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-5, "{got:?} {want:?}");
        }
        assert!((c.proto(&env).unwrap()[0] - p0).abs() < 1e-5);
    }

    #[test]
    fn log_ratio_is_a_geometric_mean() {
        let (r, ci) = log_ratio(&[2.0, 8.0], &[1.0, 2.0]);
        // Ratios 2 and 4: geometric mean √8.
        assert!((r - 8f64.sqrt()).abs() < 1e-12);
        let (l, h) = ci.unwrap();
        assert!(l < r && r < h);
        assert!(log_ratio(&[1.0], &[2.0]).1.is_none());
    }

    #[test]
    fn summarise_weights_steps_and_counts_falls() {
        let row = |seed, steady_sum, steady_steps, fell| EpisodeRow {
            arm: "grid:3".into(),
            points: 9,
            seed,
            episode: 0,
            length: 200,
            fell,
            steady_sum,
            steady_steps,
            mean_abs_theta: 0.0,
            adaptations: 0,
        };
        let rows = [row(0, 1.0, 100, false), row(0, 3.0, 100, true), row(1, 0.0, 0, true)];
        let s = summarise(&rows, &[0, 1]);
        assert_eq!(s.len(), 1);
        assert!((s[0].steady[0] - 0.02).abs() < 1e-15);
        assert!(s[0].steady[1].is_nan());
        assert_eq!(s[0].falls, vec![1, 1]);
    }
}
