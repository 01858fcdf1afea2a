//! The Wolpertinger agent (Dulac-Arnold et al., 2015) and its training loop.
//!
//! Acting: the actor's proto-action (plus exploration noise while training) goes to the
//! [`DiscreteActionSpace`], which returns the K nearest discrete actions; the critic
//! scores all K in one batch and the best is applied. The replay buffer stores the
//! discrete action actually applied, so the critic learns the values of real actions.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::action_space::{ActionSpaceError, DiscreteActionSpace};
use crate::ddpg::{Ddpg, DdpgConfig, DdpgError};
use crate::env::{Env, EnvError};
use crate::noise::OrnsteinUhlenbeck;
use crate::progress::Progress;
use crate::replay::{Batch, ReplayBuffer};

/// Errors from acting or training.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error(transparent)]
    Networks(#[from] DdpgError),
    #[error(transparent)]
    ActionSpace(#[from] ActionSpaceError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("the action space returned no actions")]
    NoActions,
    #[error("writing metrics: {0}")]
    Io(std::io::Error),
}

// By hand, not `#[from]`: the message holds the cause; a `source()` too would print it
// twice wherever the chain is printed.
impl From<std::io::Error> for AgentError {
    fn from(e: std::io::Error) -> Self {
        Self::Io(e)
    }
}

/// Maps between the environment's action box and the networks' `[-1, 1]` units.
#[derive(Debug, Clone)]
pub struct ActionScale {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionScale {
    pub fn new(low: &[f64], high: &[f64]) -> Self {
        Self {
            low: low.iter().map(|&v| v as f32).collect(),
            high: high.iter().map(|&v| v as f32).collect(),
        }
    }

    pub fn to_box(&self, unit: &[f32]) -> Vec<f32> {
        unit.iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(u, (l, h))| l + (u + 1.0) * 0.5 * (h - l))
            .collect()
    }

    /// Euclidean distance of two box points in the unit cube (the server's metric).
    pub fn unit_cube_distance(&self, a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .zip(self.low.iter().zip(&self.high))
            .map(|((a, b), (l, h))| ((a - b) / (h - l)).powi(2))
            .sum::<f32>()
            .sqrt()
    }

    pub fn to_unit(&self, boxed: &[f32]) -> Vec<f32> {
        boxed
            .iter()
            .zip(self.low.iter().zip(&self.high))
            .map(|(b, (l, h))| 2.0 * (b - l) / (h - l) - 1.0)
            .collect()
    }
}

/// What one decision produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// The proto-action sent to the action space (box units, after noise and clipping).
    pub proto: Vec<f32>,
    /// The discrete action chosen (box units).
    pub action: Vec<f32>,
}

/// Actor-critic plus the discrete action space it acts through.
#[derive(Debug)]
pub struct Wolpertinger<C> {
    pub ddpg: Ddpg,
    pub space: C,
    pub scale: ActionScale,
    /// Neighbours asked for per decision.
    pub k: usize,
    /// Optionally more candidates than the K nearest: see [`RadiusNeighbours`].
    pub radius: Option<RadiusNeighbours>,
    candidates: Vec<f32>,
}

/// Candidates by reach instead of count: the K nearest, plus every further point within
/// `radius` of the proto-action, at most `max` in all.
///
/// On a set that has concentrated its points where the agent acts, the K nearest span
/// a narrower range of actions than on the uniform set, and the critic loses the room to
/// correct the actor (the thesis's "saturation", 4.2.2). With the radius the K nearest on
/// the uniform set span, an adapted set offers the same reach, at a finer resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadiusNeighbours {
    /// Euclidean, in the unit cube (the server's metric).
    pub radius: f64,
    pub max: usize,
}

impl<C: DiscreteActionSpace> Wolpertinger<C> {
    pub fn new(ddpg: Ddpg, space: C, scale: ActionScale, k: usize) -> Self {
        Self { ddpg, space, scale, k: k.max(1), radius: None, candidates: Vec::new() }
    }

    /// The candidates for `proto_box`: the K nearest, or by [`RadiusNeighbours`].
    fn candidates_for(&mut self, proto_box: &[f32]) -> Result<Vec<Vec<f32>>, AgentError> {
        let Some(r) = self.radius else {
            return Ok(self.space.nearest(proto_box, self.k)?);
        };
        let mut near = self.space.nearest(proto_box, r.max.max(self.k))?;
        let limit = r.radius as f32;
        let keep = near
            .iter()
            .enumerate()
            .take_while(|(i, a)| {
                *i < self.k || self.scale.unit_cube_distance(a, proto_box) <= limit
            })
            .count();
        near.truncate(keep);
        Ok(near)
    }

    /// Choose a discrete action for `obs`; `noise` (normalised units) is added to the
    /// proto-action first.
    pub fn act(&mut self, obs: &[f32], noise: Option<&[f64]>) -> Result<Decision, AgentError> {
        let mut proto = self.ddpg.proto_action(obs)?;
        if let Some(n) = noise {
            for (p, n) in proto.iter_mut().zip(n) {
                *p += *n as f32;
            }
        }
        for p in &mut proto {
            *p = p.clamp(-1.0, 1.0);
        }
        let proto_box = self.scale.to_box(&proto);
        let near = self.candidates_for(&proto_box)?;
        let best = if near.len() == 1 {
            0
        } else {
            self.candidates.clear();
            for a in &near {
                self.candidates.extend(self.scale.to_unit(a));
            }
            let q = self.ddpg.q_values(obs, &self.candidates)?;
            q.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i)
        };
        let action = near.into_iter().nth(best).ok_or(AgentError::NoActions)?;
        Ok(Decision { proto: proto_box, action })
    }
}

/// Training settings.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    pub ddpg: DdpgConfig,
    pub batch_size: usize,
    pub replay_capacity: usize,
    /// Environment steps before the first update (random discrete actions meanwhile).
    pub warmup_steps: usize,
    /// Updates happen every this many environment steps (1 = every step).
    pub train_every: usize,
    pub max_steps: usize,
    /// Stop once the mean return of the last `solved_window` episodes reaches this.
    pub solved_return: Option<f64>,
    pub solved_window: usize,
    /// Greedy (noise-free) evaluation every this many environment steps, at the next
    /// episode boundary; 0 = never. Exploration noise hides how good the policy is, so
    /// training episodes alone are a poor stop signal.
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Stop once a periodic evaluation's mean return reaches this.
    pub eval_solved_return: Option<f64>,
    /// Where the best periodic evaluation's networks are saved. DDPG's returns are not
    /// monotone in training time, so the best evaluated policy is the one to keep.
    pub best_checkpoint: Option<PathBuf>,
    /// Exploration noise scale: linear from `noise_start` to `noise_end` over
    /// `noise_decay_steps` (multiplies the OU process's σ-scaled output).
    pub noise_start: f64,
    pub noise_end: f64,
    pub noise_decay_steps: usize,
    pub seed: u64,
    pub progress: bool,
}

/// The default exploration noise scale: OU with σ = 0.2 × 0.3 = 0.06, a stationary
/// std of ~0.11 of the half-range (±1.1 N on cart-pole) instead of ±3.7 N. Measured on
/// cart-pole with the default schedule (README): seed 3 balanced after 11 000 steps at
/// 0.3 and after 63 000 at full noise.
pub const DEFAULT_NOISE_SCALE: f64 = 0.3;

/// The default update schedule: one DDPG update (batch 64) every 4 environment steps.
/// Measured on cart-pole (README): seed 3 had not balanced after 28 000 steps with an
/// update every step, nor after 38 000 with one every 2; with one every 4 it balanced at
/// 11 000, and 10 of seeds 0-10 balanced in 5 000-55 000 steps. One update costs ~5 ms
/// of CPU, so this is also what reaches the ≥ 500 steps/s target.
pub const DEFAULT_TRAIN_EVERY: usize = 4;

/// Seeds of the periodic evaluations' episodes (distinct from the final evaluation's).
pub const PERIODIC_EVAL_SEED: u64 = 500_000;

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            ddpg: DdpgConfig::default(),
            batch_size: 64,
            replay_capacity: 100_000,
            warmup_steps: 1_000,
            train_every: DEFAULT_TRAIN_EVERY,
            max_steps: 100_000,
            solved_return: None,
            solved_window: 10,
            eval_every: 0,
            eval_episodes: 5,
            eval_solved_return: None,
            best_checkpoint: None,
            noise_start: DEFAULT_NOISE_SCALE,
            noise_end: DEFAULT_NOISE_SCALE,
            noise_decay_steps: 1,
            seed: 0,
            progress: true,
        }
    }
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    pub episode: usize,
    /// Environment steps taken before this episode ended, over the whole run.
    pub total_steps: usize,
    pub length: usize,
    pub total_return: f64,
    pub mean_tilt: f64,
    pub mean_critic_loss: f64,
    pub seconds: f64,
    pub action_set_version: u64,
}

impl EpisodeRecord {
    pub const CSV_HEADER: &'static str =
        "episode,total_steps,length,return,mean_abs_theta,mean_critic_loss,seconds,action_set_version";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{:.3},{}",
            self.episode,
            self.total_steps,
            self.length,
            self.total_return,
            self.mean_tilt,
            self.mean_critic_loss,
            self.seconds,
            self.action_set_version
        )
    }
}

/// One periodic greedy evaluation during training.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRecord {
    pub total_steps: usize,
    pub seconds: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub mean_tilt: f64,
}

impl EvalRecord {
    pub const CSV_HEADER: &'static str =
        "total_steps,seconds,mean_return,mean_length,mean_abs_theta";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{:.3},{},{},{}",
            self.total_steps, self.seconds, self.mean_return, self.mean_length, self.mean_tilt
        )
    }
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    pub episodes: Vec<EpisodeRecord>,
    pub evaluations: Vec<EvalRecord>,
    /// Index into `evaluations` of the best one (saved to `best_checkpoint`).
    pub best_eval: Option<usize>,
    pub total_steps: usize,
    pub updates: usize,
    pub seconds: f64,
    /// Wall time and step count when the solved criterion was first met.
    pub solved_at: Option<(f64, usize)>,
}

impl TrainSummary {
    pub fn steps_per_second(&self) -> f64 {
        self.total_steps as f64 / self.seconds.max(1e-9)
    }
}

/// The network input for state `state` of `env`: each component over its typical
/// magnitude ([`Env::observation_scale`]).
pub fn observe(env: &dyn Env, state: &[f64]) -> Vec<f32> {
    state.iter().zip(env.observation_scale()).map(|(&x, &s)| (x / s) as f32).collect()
}

/// Train `agent` on `env`, writing one CSV row per episode to `metrics` (if any).
pub fn train<C: DiscreteActionSpace>(
    agent: &mut Wolpertinger<C>,
    env: &mut dyn Env,
    cfg: &TrainConfig,
    mut metrics: Option<&mut dyn Write>,
) -> Result<TrainSummary, AgentError> {
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut replay = ReplayBuffer::new(cfg.replay_capacity, env.state_dim(), env.action_dim());
    let mut noise = OrnsteinUhlenbeck::new(env.action_dim());
    let mut batch = Batch::default();
    if let Some(m) = metrics.as_deref_mut() {
        writeln!(m, "{}", EpisodeRecord::CSV_HEADER)?;
    }
    let mut bar = Progress::new(cfg.max_steps as u64, "steps", cfg.progress);

    let start = Instant::now();
    let mut summary = TrainSummary {
        episodes: Vec::new(),
        evaluations: Vec::new(),
        best_eval: None,
        total_steps: 0,
        updates: 0,
        seconds: 0.0,
        solved_at: None,
    };
    let state = env.reset(Some(cfg.seed));
    let mut obs = observe(env, &state);
    noise.reset();
    let (mut ep_len, mut ep_return, mut ep_tilt, mut ep_loss, mut ep_updates) =
        (0usize, 0.0, 0.0, 0.0, 0usize);
    let low = env.action_low().to_vec();
    let high = env.action_high().to_vec();
    let mut next_eval = cfg.warmup_steps + cfg.eval_every;

    while summary.total_steps < cfg.max_steps {
        let action = if summary.total_steps < cfg.warmup_steps {
            // Uniform proto-actions snapped to the set: the warm-up explores the whole box.
            let proto: Vec<f32> =
                low.iter().zip(&high).map(|(&l, &h)| rng.random_range(l..=h) as f32).collect();
            agent.space.nearest(&proto, 1)?.into_iter().next().ok_or(AgentError::NoActions)?
        } else {
            let scale = noise_scale(cfg, summary.total_steps - cfg.warmup_steps);
            let n: Vec<f64> = noise.sample(&mut rng).iter().map(|x| x * scale).collect();
            agent.act(&obs, Some(&n))?.action
        };
        let step = env.step(&action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>())?;
        let next_obs = observe(env, &step.obs);
        replay.push(
            &obs,
            &agent.scale.to_unit(&action),
            step.reward as f32,
            &next_obs,
            step.terminated,
        );
        summary.total_steps += 1;
        ep_len += 1;
        ep_return += step.reward;
        ep_tilt += env.tilt();
        obs = next_obs;

        if summary.total_steps >= cfg.warmup_steps
            && replay.len() >= cfg.batch_size
            && summary.total_steps.is_multiple_of(cfg.train_every.max(1))
        {
            replay.sample_into(cfg.batch_size, &mut rng, &mut batch);
            let stats = agent.ddpg.update(&batch)?;
            ep_loss += f64::from(stats.critic_loss);
            ep_updates += 1;
            summary.updates += 1;
        }

        if step.terminated || step.truncated {
            let record = EpisodeRecord {
                episode: summary.episodes.len(),
                total_steps: summary.total_steps,
                length: ep_len,
                total_return: ep_return,
                mean_tilt: ep_tilt / ep_len as f64,
                mean_critic_loss: if ep_updates > 0 {
                    ep_loss / ep_updates as f64
                } else {
                    f64::NAN
                },
                seconds: start.elapsed().as_secs_f64(),
                action_set_version: agent.space.version(),
            };
            if let Some(m) = metrics.as_deref_mut() {
                writeln!(m, "{}", record.csv_row())?;
                // Once per episode is cheap, and lets a long run be watched as it goes.
                m.flush()?;
            }
            bar.set_message(format!(
                "episode {} return {:.1}",
                record.episode, record.total_return
            ));
            summary.episodes.push(record);
            if summary.solved_at.is_none() {
                if let Some(target) = cfg.solved_return {
                    let w = cfg.solved_window.max(1);
                    if summary.episodes.len() >= w {
                        let recent = &summary.episodes[summary.episodes.len() - w..];
                        let mean = recent.iter().map(|e| e.total_return).sum::<f64>() / w as f64;
                        if mean >= target {
                            summary.solved_at =
                                Some((start.elapsed().as_secs_f64(), summary.total_steps));
                            break;
                        }
                    }
                }
            }
            if cfg.eval_every > 0 && summary.total_steps >= next_eval {
                next_eval = summary.total_steps + cfg.eval_every;
                let eval = evaluate(agent, env, cfg.eval_episodes.max(1), PERIODIC_EVAL_SEED)?;
                let record = EvalRecord {
                    total_steps: summary.total_steps,
                    seconds: start.elapsed().as_secs_f64(),
                    mean_return: eval.mean_return(),
                    mean_length: eval.lengths.iter().sum::<usize>() as f64
                        / eval.lengths.len().max(1) as f64,
                    mean_tilt: eval.mean_tilt(),
                };
                let best = summary.best_eval.map(|i| &summary.evaluations[i]);
                // Ties go to the later, more trained policy.
                if best.is_none_or(|b| record.mean_return >= b.mean_return) {
                    summary.best_eval = Some(summary.evaluations.len());
                    if let Some(path) = &cfg.best_checkpoint {
                        agent.ddpg.save(path)?;
                    }
                }
                let line = format!(
                    "evaluation at {} steps ({:.1} s): mean return {:.1}, mean length {:.0}",
                    record.total_steps, record.seconds, record.mean_return, record.mean_length
                );
                bar.println(&line);
                let solved = cfg.eval_solved_return.is_some_and(|t| record.mean_return >= t);
                summary.evaluations.push(record);
                if solved && summary.solved_at.is_none() {
                    summary.solved_at = Some((start.elapsed().as_secs_f64(), summary.total_steps));
                    break;
                }
            }
            let state = env.reset(None);
            obs = observe(env, &state);
            noise.reset();
            (ep_len, ep_return, ep_tilt, ep_loss, ep_updates) = (0, 0.0, 0.0, 0.0, 0);
        }
        if summary.total_steps.is_multiple_of(100) {
            bar.set_position(summary.total_steps as u64);
        }
    }
    bar.finish();
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}

/// The exploration noise multiplier `steps` after the warm-up.
fn noise_scale(cfg: &TrainConfig, steps: usize) -> f64 {
    let f = (steps as f64 / cfg.noise_decay_steps.max(1) as f64).min(1.0);
    cfg.noise_start + (cfg.noise_end - cfg.noise_start) * f
}

/// Result of greedy evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalSummary {
    pub returns: Vec<f64>,
    pub mean_tilts: Vec<f64>,
    pub lengths: Vec<usize>,
}

impl EvalSummary {
    pub fn mean_return(&self) -> f64 {
        self.returns.iter().sum::<f64>() / self.returns.len().max(1) as f64
    }

    pub fn mean_tilt(&self) -> f64 {
        self.mean_tilts.iter().sum::<f64>() / self.mean_tilts.len().max(1) as f64
    }
}

/// Run `episodes` noise-free episodes; seeds `seed, seed + 1, …` make it repeatable.
pub fn evaluate<C: DiscreteActionSpace>(
    agent: &mut Wolpertinger<C>,
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
) -> Result<EvalSummary, AgentError> {
    let mut out = EvalSummary { returns: Vec::new(), mean_tilts: Vec::new(), lengths: Vec::new() };
    for e in 0..episodes {
        let state = env.reset(Some(seed + e as u64));
        let mut obs = observe(env, &state);
        let (mut ret, mut tilt, mut len) = (0.0, 0.0, 0usize);
        loop {
            let d = agent.act(&obs, None)?;
            let step = env.step(&d.action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>())?;
            ret += step.reward;
            tilt += env.tilt();
            len += 1;
            obs = observe(env, &step.obs);
            if step.terminated || step.truncated {
                break;
            }
        }
        out.returns.push(ret);
        out.mean_tilts.push(tilt / len as f64);
        out.lengths.push(len);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action_space::UniformGrid;
    use crate::env::{make_env, EnvKind, EnvOptions};

    fn small_agent(env: &dyn Env, points: usize, k: usize, seed: u64) -> Wolpertinger<UniformGrid> {
        let cfg = DdpgConfig { hidden1: 32, hidden2: 32, ..DdpgConfig::default() };
        let ddpg =
            Ddpg::new(env.state_dim(), env.action_dim(), cfg, &mut StdRng::seed_from_u64(seed))
                .unwrap();
        let low: Vec<f32> = env.action_low().iter().map(|&v| v as f32).collect();
        let high: Vec<f32> = env.action_high().iter().map(|&v| v as f32).collect();
        let grid = UniformGrid::with_size(&low, &high, points).unwrap();
        Wolpertinger::new(ddpg, grid, ActionScale::new(env.action_low(), env.action_high()), k)
    }

    #[test]
    fn noise_scale_decays_linearly_then_holds() {
        let cfg = TrainConfig {
            noise_start: 1.0,
            noise_end: 0.2,
            noise_decay_steps: 100,
            ..TrainConfig::default()
        };
        assert_eq!(noise_scale(&cfg, 0), 1.0);
        assert!((noise_scale(&cfg, 50) - 0.6).abs() < 1e-12);
        assert!((noise_scale(&cfg, 100) - 0.2).abs() < 1e-12);
        assert!((noise_scale(&cfg, 10_000) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn periodic_evaluation_keeps_the_best_checkpoint() {
        let mut env = make_env(EnvKind::CartPole, &EnvOptions::default());
        let mut agent = small_agent(env.as_ref(), 31, 5, 2);
        let dir = tempfile::tempdir().unwrap();
        let best = dir.path().join("best.safetensors");
        let cfg = TrainConfig {
            warmup_steps: 100,
            max_steps: 700,
            eval_every: 200,
            eval_episodes: 2,
            best_checkpoint: Some(best.clone()),
            progress: false,
            ..TrainConfig::default()
        };
        let summary = train(&mut agent, env.as_mut(), &cfg, None).unwrap();
        // Evaluations happen at the first episode end at least 200 steps after the last.
        assert!(summary.evaluations.len() >= 2, "{:?}", summary.evaluations);
        for w in summary.evaluations.windows(2) {
            assert!(w[1].total_steps >= w[0].total_steps + 200);
        }
        let i = summary.best_eval.unwrap();
        let top = summary.evaluations.iter().map(|e| e.mean_return).fold(f64::MIN, f64::max);
        assert_eq!(summary.evaluations[i].mean_return, top);
        assert!(best.exists());
    }

    #[test]
    fn action_scale_round_trips() {
        let s = ActionScale::new(&[-10.0, 0.0], &[10.0, 4.0]);
        assert_eq!(s.to_box(&[-1.0, 1.0]), vec![-10.0, 4.0]);
        assert_eq!(s.to_unit(&[5.0, 1.0]), vec![0.5, -0.5]);
        // Axes weigh by their range: 5 N of 20 and 1 of 4 are both a quarter.
        let d = s.unit_cube_distance(&[5.0, 1.0], &[0.0, 2.0]);
        assert!((d - (2.0f32 * 0.25 * 0.25).sqrt()).abs() < 1e-6, "{d}");
    }

    #[test]
    fn act_picks_the_critics_best_of_the_k_nearest() {
        let env = make_env(EnvKind::CartPole, &EnvOptions::default());
        let mut agent = small_agent(env.as_ref(), 255, 25, 3);
        let obs = [0.01f32, -0.02, 0.03, 0.0];
        let d = agent.act(&obs, None).unwrap();
        let near = agent.space.nearest(&d.proto, 25).unwrap();
        assert!(near.contains(&d.action));
        let units: Vec<f32> = near.iter().flat_map(|a| agent.scale.to_unit(a)).collect();
        let q = agent.ddpg.q_values(&obs, &units).unwrap();
        let best = near.iter().position(|a| *a == d.action).unwrap();
        assert!(q.iter().all(|&v| v <= q[best]), "{q:?}");
        // With K = 1 the nearest point to the proto-action is taken.
        agent.k = 1;
        let d1 = agent.act(&obs, None).unwrap();
        assert_eq!(vec![d1.action.clone()], agent.space.nearest(&d1.proto, 1).unwrap());
    }

    #[test]
    fn radius_neighbours_add_every_point_within_reach_after_the_k_nearest() {
        let env = make_env(EnvKind::CartPole, &EnvOptions::default());
        // 21 points over [-10, 10]: 1 N apart, 0.05 apart in the unit cube.
        let mut agent = small_agent(env.as_ref(), 21, 2, 4);
        let proto = [0.2f32];
        assert_eq!(agent.candidates_for(&proto).unwrap().len(), 2);
        // Within 0.1 of 0.51 (unit cube): 0.45, 0.5, 0.55, 0.6 → -1, 0, 1, 2 N.
        agent.radius = Some(RadiusNeighbours { radius: 0.1, max: 10 });
        let mut got: Vec<f32> =
            agent.candidates_for(&proto).unwrap().iter().map(|a| a[0]).collect();
        got.sort_by(f32::total_cmp);
        assert_eq!(got, vec![-1.0, 0.0, 1.0, 2.0]);
        // The cap holds, and the K nearest always stay.
        agent.radius = Some(RadiusNeighbours { radius: 0.1, max: 3 });
        assert_eq!(agent.candidates_for(&proto).unwrap().len(), 3);
        agent.radius = Some(RadiusNeighbours { radius: 0.0, max: 10 });
        assert_eq!(agent.candidates_for(&proto).unwrap().len(), 2);
    }

    #[test]
    fn short_training_run_writes_one_row_per_episode() {
        let mut env = make_env(EnvKind::CartPole, &EnvOptions::default());
        let mut agent = small_agent(env.as_ref(), 31, 5, 1);
        let cfg = TrainConfig {
            warmup_steps: 100,
            max_steps: 400,
            train_every: 1,
            progress: false,
            ..TrainConfig::default()
        };
        let mut csv = Vec::new();
        let summary = train(&mut agent, env.as_mut(), &cfg, Some(&mut csv)).unwrap();
        assert_eq!(summary.total_steps, 400);
        assert_eq!(summary.updates, 301);
        let text = String::from_utf8(csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], EpisodeRecord::CSV_HEADER);
        assert_eq!(lines.len(), summary.episodes.len() + 1);
        let steps: usize = summary.episodes.iter().map(|e| e.length).sum();
        assert!(steps <= 400 && steps > 0);
        let eval = evaluate(&mut agent, env.as_mut(), 2, 0).unwrap();
        assert_eq!(eval.returns.len(), 2);
    }
}
