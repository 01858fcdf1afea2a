//! The evaluation protocol: train (or load) one agent, then run the same networks on the
//! uniform set and on a set adapting every `adapt_every` proto-actions, recording every
//! step, so [`super::statistics`] can compare the two runs step for step.

use rand::rngs::StdRng;
use rand::SeedableRng;

use super::config::{ExperimentConfig, NeighbourRule};
use super::statistics::{ratios, Ratios};
use crate::LabError;
use adaspace_agent::action_space::DiscreteActionSpace;
use adaspace_agent::agent::{
    observe, train, ActionScale, AgentError, RadiusNeighbours, TrainConfig, Wolpertinger,
};
use adaspace_agent::ddpg::Ddpg;
use adaspace_agent::env::{make_env, Env, EnvOptions};
use adaspace_agent::grpc_space::{policy_manual, policy_scheduled, GrpcActionSpace, SessionConfig};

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

/// One `adapt_now` call during an evaluation (as `results.json` lists it).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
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

/// Who adapts the set during an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// Nobody (the uniform evaluation).
    Never,
    /// The evaluation, before every step that is a positive multiple of this (exact
    /// steps: the fixed interval).
    Every(usize),
    /// The session's own trigger (the scheduled mode): each step after which the set's
    /// version moved is noted as an adaptation's step.
    Session,
}

/// Run `steps` noise-free steps, adapting as `trigger` says.
pub fn evaluate_trace(
    agent: &mut Wolpertinger<GrpcActionSpace>,
    env: &mut dyn Env,
    steps: usize,
    seed: u64,
    trigger: Trigger,
) -> Result<EvalTrace, AgentError> {
    let adapt_every = match trigger {
        Trigger::Every(n) => Some(n),
        Trigger::Never | Trigger::Session => None,
    };
    let mut version = match trigger {
        Trigger::Session => agent.space.stats()?.version,
        _ => 0,
    };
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
        if trigger == Trigger::Session {
            // The session adapts on its own worker; the first step answered from a new
            // set is the one after its version moved.
            let stats = agent.space.stats()?;
            if stats.version != version {
                version = stats.version;
                trace.adaptations.push(Adaptation {
                    step: t,
                    swapped: true,
                    points_after: stats.points,
                    samples: 0,
                    error_before: f64::NAN,
                    error_after: f64::NAN,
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
    pub(super) fn adapt_steps(&self) -> Vec<usize> {
        self.adaptive.adaptations.iter().map(|a| a.step).collect()
    }
}

/// Networks after training, and how long training took.
pub(super) struct Trained {
    pub(super) ddpg: Ddpg,
    pub(super) seconds: f64,
}

/// Networks of a `train` checkpoint, for `cfg`'s environment and network shape.
pub(super) fn load_agent(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    path: &std::path::Path,
    seed: u64,
) -> Result<Trained, LabError> {
    let env = make_env(cfg.env, opts);
    let mut ddpg = Ddpg::new(
        env.state_dim(),
        env.action_dim(),
        cfg.ddpg.clone(),
        &mut StdRng::seed_from_u64(seed),
    )?;
    ddpg.load(path)?;
    Ok(Trained { ddpg, seconds: 0.0 })
}

/// Train one agent with the ordinary loop on a uniform session of `size` points and
/// ⌊`k_ratio` × points⌋ neighbours (adaptation off); the best periodic evaluation's
/// networks if `train_eval_every` is set.
pub(super) fn train_agent(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    size: u64,
    k_ratio: f64,
    seed: u64,
) -> Result<Trained, LabError> {
    let mut env = make_env(cfg.env, opts);
    let uniform = SessionConfig::uniform(env.action_low(), env.action_high(), size);
    let space = GrpcActionSpace::connect_or_embedded(cfg.server.as_deref(), &uniform)?;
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
pub(super) fn evaluate_pair(
    cfg: &ExperimentConfig,
    opts: &EnvOptions,
    trained: &Trained,
    size: u64,
    k_ratio: f64,
    seed: u64,
) -> Result<RunResult, LabError> {
    let mut env = make_env(cfg.env, opts);
    let uniform = SessionConfig::uniform(env.action_low(), env.action_high(), size);
    let mut space = GrpcActionSpace::connect_or_embedded(cfg.server.as_deref(), &uniform)?;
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
    let uniform_trace =
        evaluate_trace(&mut agent, env.as_mut(), cfg.eval_steps, eval_seed, Trigger::Never)?;

    // Same server as the uniform session (an embedded one lives in the uniform space,
    // which therefore must outlive this client: swapped back and dropped last).
    let url = agent.space.url().to_owned();
    let (mut policy, trigger) = if cfg.scheduled {
        (policy_scheduled(cfg.adapt_every as u64), Trigger::Session)
    } else {
        (policy_manual(), Trigger::Every(cfg.adapt_every))
    };
    cfg.policy.apply(&mut policy);
    let adaptive_cfg = SessionConfig { policy, ..uniform };
    let mut adaptive_space = GrpcActionSpace::connect(&url, &adaptive_cfg)?;
    adaptive_space.set_coverage(cfg.coverage, env.action_low(), env.action_high(), seed);
    if cfg.adaptive_neighbours == NeighbourRule::UniformReach {
        agent.radius = Some(RadiusNeighbours { radius: uniform_reach(&mut agent, k)?, max: 4 * k });
    }
    let uniform_space = std::mem::replace(&mut agent.space, adaptive_space);
    agent.space.record = true;
    let adaptive_trace =
        evaluate_trace(&mut agent, env.as_mut(), cfg.eval_steps, eval_seed, trigger);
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
fn uniform_reach(agent: &mut Wolpertinger<GrpcActionSpace>, k: usize) -> Result<f64, LabError> {
    let centre = agent.scale.to_box(&vec![0.0; agent.ddpg.act_dim()]);
    let near = agent.space.nearest(&centre, k)?;
    Ok(near.last().map_or(0.0, |a| f64::from(agent.scale.unit_cube_distance(a, &centre))))
}
