//! Issue 13's multi-dimensional cart-pole experiment: composites of 1-D agents acting
//! through one n-D discrete action set.
//!
//! [`Composite`] holds n trained 1-D cart-pole agents (pole `i` uses the `i mod m`-th of
//! m checkpoints). Acting on a [`MultiCartPole`]: the proto-action is the concatenation
//! of the n actors' outputs; the candidates come from one n-D action space (an adaspace
//! session over gRPC, or a local product grid): the K nearest, or with
//! [`Arm::reach`] also every point within the reach the K nearest have on the uniform
//! set; each candidate is scored by the sum of the n per-pole critics `Q_i(s_i, a_i)`
//! (the poles are independent, so the sum is the composite's Q); the best is applied.
//! Training stays 1-D, so what changes between arms is only the n-D action set: the cost
//! of dimension.
//!
//! A run evaluates every arm on every [`Unit`]: one composite with its own evaluation
//! seed. [`run_arm`] evaluates one arm for one unit on fixed episode seeds, so arms are
//! paired: the same networks and the same initial states. The statistics (per-unit
//! steady-state |θ|, log ratios) are in [`crate::experiment::composites`].

use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::SeedableRng;

use crate::action_space::{ActionSpaceError, DiscreteActionSpace, UniformGrid};
use crate::agent::ActionScale;
use crate::ddpg::{Ddpg, DdpgConfig, DdpgError};
use crate::env::multicart::{MultiCartConfig, MultiCartError, MultiCartPole};
use crate::env::{Env, EnvError, RewardKind};
use crate::experiment::composites::{summarise, table, EpisodeRow};
pub use crate::experiment::PolicyOptions;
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
    #[error("writing {path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error(
        "bad arm {0:?}: expected uniform:SIZE, adaptive:SIZE:ITERATIONS or grid:PER_AXIS, \
         optionally followed by :reach and/or :floorLEVEL (floor: adaptive arms only)"
    )]
    Arm(String),
    #[error("bad composite {0:?}: expected agent seeds joined by '+', e.g. 4+5+6")]
    Composite(String),
}

/// n 1-D cart-pole agents acting as one n-D agent.
#[derive(Debug)]
pub struct Composite {
    nets: Vec<Ddpg>,
    /// The 1-D force box `[-10, 10]` ↔ the networks' `[-1, 1]`.
    scale: ActionScale,
    column: Vec<f32>,
}

/// Candidates by reach: the K nearest plus every point within `radius` (unit cube,
/// Euclidean), at most `max` in all.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    pub radius: f64,
    pub max: usize,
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

    /// The per-pole networks, pole `i` first: n-D training ([`crate::multi_train`])
    /// updates them in place and saves them as 1-D checkpoints.
    pub fn nets(&self) -> &[Ddpg] {
        &self.nets
    }

    /// Mutable access to the per-pole networks (see [`Self::nets`]).
    pub fn nets_mut(&mut self) -> &mut [Ddpg] {
        &mut self.nets
    }

    /// Pole `i`'s network input: its 1-D state over the 1-D observation scale.
    pub(crate) fn observation(env: &MultiCartPole, i: usize) -> Vec<f32> {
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

    /// Unit-cube distance between two n-D forces (every axis is `[-10, 10]`).
    pub fn unit_distance(a: &[f32], b: &[f32]) -> f64 {
        a.iter().zip(b).map(|(a, b)| f64::from((a - b) / 20.0).powi(2)).sum::<f64>().sqrt()
    }

    /// The proto-action and the best-scored of its candidates: the `k` nearest, and with
    /// `reach` every further one within its radius (at most `reach.max`).
    pub fn act(
        &mut self,
        env: &MultiCartPole,
        space: &mut dyn DiscreteActionSpace,
        k: usize,
        reach: Option<Reach>,
    ) -> Result<(Vec<f32>, Vec<f32>), MultiError> {
        let proto = self.proto(env)?;
        let near = candidates(space, &proto, k, reach)?;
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

/// The candidates for `proto`: the `k` nearest, and with `reach` every further point
/// within its radius (at most `reach.max` in all; the `k` nearest always stay).
pub fn candidates(
    space: &mut dyn DiscreteActionSpace,
    proto: &[f32],
    k: usize,
    reach: Option<Reach>,
) -> Result<Vec<Vec<f32>>, MultiError> {
    let Some(r) = reach else {
        return Ok(space.nearest(proto, k)?);
    };
    let mut near = space.nearest(proto, r.max.max(k))?;
    let keep = near
        .iter()
        .enumerate()
        .take_while(|(i, a)| *i < k || Composite::unit_distance(a, proto) <= r.radius + 1e-6)
        .count();
    near.truncate(keep);
    Ok(near)
}

/// Which discrete action set an arm evaluates on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetKind {
    /// An adaspace session of this size, adaptation off (the initial full tree).
    Uniform(u64),
    /// An adaspace session of this size in manual mode, adapted every
    /// [`EvalConfig::adapt_every`] proto-actions with at most this many tree updates.
    Adaptive(u64, u32),
    /// A local product grid with this many points per axis, both ends included.
    Grid(usize),
}

/// An arm: a set, and the mitigations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Arm {
    pub set: SetKind,
    /// Candidates by reach: the K nearest plus every point within the distance the K-th
    /// nearest has from the box's centre on the arm's initial (uniform) set, at most 4K.
    pub reach: bool,
    /// The server's coverage floor (`AdaptationPolicy.min_level`) for an adaptive arm;
    /// `None` = the run's `--min-level` default.
    pub floor: Option<u32>,
}

impl Arm {
    /// `uniform:SIZE`, `adaptive:SIZE:ITERATIONS` or `grid:PER_AXIS`, then optionally
    /// `:reach` and (adaptive only) `:floorLEVEL`.
    pub fn parse(s: &str) -> Result<Self, MultiError> {
        let bad = || MultiError::Arm(s.to_owned());
        let parts: Vec<&str> = s.split(':').collect();
        let num = |i: usize| parts.get(i).and_then(|p| p.parse::<u64>().ok()).ok_or_else(bad);
        let (set, used) = match parts[0] {
            "uniform" => (SetKind::Uniform(num(1)?), 2),
            "adaptive" => {
                (SetKind::Adaptive(num(1)?, u32::try_from(num(2)?).map_err(|_| bad())?), 3)
            }
            "grid" => (SetKind::Grid(usize::try_from(num(1)?).map_err(|_| bad())?), 2),
            _ => return Err(bad()),
        };
        let mut arm = Self { set, reach: false, floor: None };
        for p in &parts[used.min(parts.len())..] {
            if *p == "reach" && !arm.reach {
                arm.reach = true;
            } else if let Some(level) = p.strip_prefix("floor") {
                let level = level.parse::<u32>().map_err(|_| bad())?;
                if arm.floor.is_some() || !matches!(set, SetKind::Adaptive(..)) {
                    return Err(bad());
                }
                arm.floor = Some(level);
            } else {
                return Err(bad());
            }
        }
        if parts.len() < used {
            return Err(bad());
        }
        Ok(arm)
    }

    pub fn label(&self) -> String {
        let mut s = match self.set {
            SetKind::Uniform(s) => format!("uniform:{s}"),
            SetKind::Adaptive(s, i) => format!("adaptive:{s}:{i}"),
            SetKind::Grid(p) => format!("grid:{p}"),
        };
        if self.reach {
            s.push_str(":reach");
        }
        if let Some(l) = self.floor {
            s.push_str(&format!(":floor{l}"));
        }
        s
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
    pub policy: PolicyOptions,
}

/// One unit of the experiment: a composite and its evaluation seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Unit {
    /// Names the composite's agents, e.g. `4+5+6`.
    pub label: String,
    pub checkpoints: Vec<PathBuf>,
    pub seed: u64,
}

/// Units from `4+5+6`-style composites of `dir/cartpole-sN/agent.safetensors`; unit `i`
/// gets evaluation seed `i`.
pub fn composites(dir: &Path, specs: &[String]) -> Result<Vec<Unit>, MultiError> {
    specs
        .iter()
        .enumerate()
        .map(|(i, spec)| {
            let ids: Vec<u64> = spec
                .split('+')
                .map(|p| p.parse::<u64>())
                .collect::<Result<_, _>>()
                .map_err(|_| MultiError::Composite(spec.clone()))?;
            let checkpoints =
                ids.iter().map(|s| dir.join(format!("cartpole-s{s}/agent.safetensors"))).collect();
            Ok(Unit { label: spec.clone(), checkpoints, seed: i as u64 })
        })
        .collect()
}

/// The seed of episode `e` of seed `seed` (the same in every arm: paired initial states).
pub fn episode_seed(seed: u64, e: usize) -> u64 {
    1_000_000 + seed * 1_000 + e as u64
}

fn session_for(arm: &Arm, low: &[f64], high: &[f64], cfg: &EvalConfig) -> SessionConfig {
    let size = match arm.set {
        SetKind::Uniform(s) | SetKind::Adaptive(s, _) => s,
        SetKind::Grid(_) => 0,
    };
    let mut session = SessionConfig::uniform(low, high, size);
    if let SetKind::Adaptive(_, iterations) = arm.set {
        let mut policy = policy_manual();
        policy.max_iterations = iterations;
        cfg.policy.apply(&mut policy);
        if let Some(level) = arm.floor {
            policy.min_level = level;
        }
        session.policy = policy;
    }
    session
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
    match arm.set {
        SetKind::Uniform(_) | SetKind::Adaptive(..) => {
            let session = session_for(&arm, &low, &high, cfg);
            grpc = Some(GrpcActionSpace::connect_or_embedded(cfg.server.as_deref(), &session)?);
        }
        SetKind::Grid(per) => {
            let lo: Vec<f32> = low.iter().map(|&v| v as f32).collect();
            let hi: Vec<f32> = high.iter().map(|&v| v as f32).collect();
            grid = Some(UniformGrid::new(&lo, &hi, &vec![per; cfg.poles])?);
        }
    }
    macro_rules! space {
        () => {
            match (grpc.as_mut(), grid.as_mut()) {
                (Some(g), _) => g as &mut dyn DiscreteActionSpace,
                (None, Some(g)) => g as &mut dyn DiscreteActionSpace,
                (None, None) => unreachable!("one of the two is built above"),
            }
        };
    }
    let points = space!().len();
    // The reach of the K nearest from the box's centre on the initial (uniform) set.
    let reach = if arm.reach {
        let centre = vec![0.0f32; cfg.poles];
        let near = space!().nearest(&centre, cfg.k)?;
        let radius = near.last().map_or(0.0, |a| Composite::unit_distance(a, &centre));
        Some(Reach { radius, max: 4 * cfg.k })
    } else {
        None
    };
    let iterations = match arm.set {
        SetKind::Adaptive(_, i) => Some(i),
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
            let (_, action) = agent.act(&env, space!(), cfg.k, reach)?;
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
            unit: String::new(),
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

/// A whole run: every arm for every unit.
#[derive(Debug, Clone)]
pub struct MultiRun {
    pub eval: EvalConfig,
    pub units: Vec<Unit>,
    pub arms: Vec<Arm>,
    pub out: PathBuf,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> MultiError {
    let path = path.display().to_string();
    move |source| MultiError::Io { path, cause: source }
}

fn write_outputs(run: &MultiRun, rows: &[EpisodeRow]) -> Result<String, MultiError> {
    let mut csv = String::from(EpisodeRow::CSV_HEADER);
    csv.push('\n');
    for r in rows {
        csv.push_str(&r.csv_row(run.eval.poles, run.eval.k));
        csv.push('\n');
    }
    let path = run.out.join("episodes.csv");
    std::fs::write(&path, csv).map_err(io_error(&path))?;
    let table = table(&summarise(rows));
    let path = run.out.join("table.md");
    std::fs::write(&path, &table).map_err(io_error(&path))?;
    Ok(table)
}

/// Run every (unit, arm), log each to stderr, rewrite `episodes.csv` and `table.md` in
/// `out` after every unit (a run stopped early keeps its finished units), and return the
/// table.
pub fn run_multi(run: &MultiRun) -> Result<String, MultiError> {
    std::fs::create_dir_all(&run.out).map_err(io_error(&run.out))?;
    let mut rows = Vec::new();
    let mut table = String::new();
    for unit in &run.units {
        let mut agent = Composite::load(&unit.checkpoints, run.eval.poles)?;
        for &arm in &run.arms {
            let start = std::time::Instant::now();
            let mut got = run_arm(&mut agent, arm, unit.seed, &run.eval)?;
            for r in &mut got {
                r.unit.clone_from(&unit.label);
            }
            let falls = got.iter().filter(|r| r.fell).count();
            let (sum, n) =
                got.iter().fold((0.0, 0), |(a, b), r| (a + r.steady_sum, b + r.steady_steps));
            eprintln!(
                "{} unit {} seed {}: {} points, steady |θ| {:.3} mrad, {falls} falls, {:.1} s",
                arm.label(),
                unit.label,
                unit.seed,
                got.first().map_or(0, |r| r.points),
                sum / n.max(1) as f64 * 1e3,
                start.elapsed().as_secs_f64()
            );
            rows.extend(got);
        }
        table = write_outputs(run, &rows)?;
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arms_parse_and_print_back() {
        for s in [
            "uniform:341",
            "adaptive:585:1",
            "grid:64",
            "adaptive:585:1:reach",
            "adaptive:341:10:floor3",
            "adaptive:341:1:reach:floor2",
            "uniform:341:reach",
        ] {
            assert_eq!(Arm::parse(s).unwrap().label(), s);
        }
        for s in [
            "uniform",
            "adaptive:3",
            "grid:x",
            "tree:4",
            "uniform:341:floor2",
            "adaptive:341:1:reach:reach",
            "adaptive:341:1:floor",
            "adaptive:341:1:wide",
        ] {
            assert!(Arm::parse(s).is_err(), "{s}");
        }
    }

    #[test]
    fn composites_name_their_agents_and_get_one_seed_each() {
        let units = composites(Path::new("a"), &["4+5+6".into(), "7+8+9".into()]).unwrap();
        assert_eq!(units[1].label, "7+8+9");
        assert_eq!(units[1].seed, 1);
        assert_eq!(units[0].checkpoints[2], Path::new("a/cartpole-s6/agent.safetensors"));
        assert!(composites(Path::new("a"), &["4+x".into()]).is_err());
    }

    #[test]
    fn the_floor_and_the_iterations_reach_the_session_policy() {
        let cfg = EvalConfig {
            poles: 2,
            k: 3,
            episodes: 1,
            max_steps: 10,
            adapt_every: 5,
            server: None,
            policy: PolicyOptions { min_level: 1, holdout_fraction: Some(0.0), expansion: None },
        };
        let b = ([-10.0; 2], [10.0; 2]);
        let s = session_for(&Arm::parse("adaptive:85:1:floor2").unwrap(), &b.0, &b.1, &cfg);
        assert_eq!((s.policy.max_iterations, s.policy.min_level), (1, 2));
        assert_eq!(s.policy.holdout_fraction, Some(0.0));
        let s = session_for(&Arm::parse("adaptive:85:10").unwrap(), &b.0, &b.1, &cfg);
        assert_eq!((s.policy.max_iterations, s.policy.min_level), (10, 1));
        let s = session_for(&Arm::parse("uniform:85").unwrap(), &b.0, &b.1, &cfg);
        assert_eq!((s.policy.min_level, s.policy.holdout_fraction), (0, None));
    }

    #[test]
    fn reach_keeps_the_k_nearest_and_whatever_else_is_close() {
        // Spacing 2 N = 0.1 of the unit cube: around the centre, 1 point at 0 and 4 at 0.1.
        let mut grid = UniformGrid::new(&[-10.0; 2], &[10.0; 2], &[11, 11]).unwrap();
        let centre = [0.0f32; 2];
        let n = |grid: &mut UniformGrid, k, radius, max| {
            candidates(grid, &centre, k, Some(Reach { radius, max })).unwrap().len()
        };
        assert_eq!(n(&mut grid, 1, 0.1, 10), 5);
        assert_eq!(n(&mut grid, 1, 0.0, 10), 1);
        assert_eq!(n(&mut grid, 1, 0.1, 3), 3);
        assert_eq!(n(&mut grid, 7, 0.1, 10), 7);
        assert_eq!(candidates(&mut grid, &centre, 2, None).unwrap().len(), 2);
        assert!((Composite::unit_distance(&[0.0, 0.0], &[2.0, 0.0]) - 0.1).abs() < 1e-6);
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
}
