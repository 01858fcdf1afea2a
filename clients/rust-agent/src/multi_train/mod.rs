//! Issue 13's missing arm: a composite trained *in* the n-D task, adapting during
//! training, and its evaluation.
//!
//! [`train_composite`] trains n 1-D DDPG agents (one per pole, the [`Composite`] of
//! [`crate::multi`]) inside the [`MultiCartPole`], acting through ONE n-D action set: an
//! adaspace session over gRPC (an embedded server by default, as `train` uses). Each
//! step: the joint proto-action (the n actors' outputs, plus per-pole OU exploration
//! noise) → the K nearest points of the n-D set → the composite critic Σ_i Q_i(s_i, a_i)
//! picks → the executed n-D action. Agent `i` learns only from its own pole's transition
//! (its state, its component of the executed action, its own precision reward, its next
//! state, its own termination): the poles are independent MDPs, so when another pole
//! falls and ends the episode, pole `i`'s transition is a truncation and bootstraps.
//!
//! The two training arms differ only in the session's policy ([`TrainAdaptation`]): off
//! (the uniform tree throughout), or auto with a warm-up (the server ignores the first
//! `warmup` recorded samples, then adapts every `every` recorded samples with at most
//! `iterations` tree updates). The session records only the *noise-free* proto-actions:
//! the lookup for the noisy one is sent with `record = false`, and the noise-free one is
//! sent as its own recorded lookup (its answer dropped), once per step. Adapting to the
//! noisy proto-actions would spread the set over the exploration noise instead of over
//! where the policy acts.
//!
//! Checkpoints: every periodic greedy evaluation (noise-free, `record = false`, on the
//! live session) that is the best so far saves pole `i`'s networks as
//! `OUT/cartpole-s{i}/agent.safetensors` (the layout `multi --composites 0+1 --agents-dir
//! OUT` loads) and the set it was evaluated on as `OUT/trained-set.csv`.
//!
//! [`evaluate_trained`] then evaluates the trained composites of several training arms on
//! the same evaluation episodes with [`crate::multi::run_arm`] (the `multi` protocol),
//! plus the frozen set each composite was selected on ([`PointSpace`]), and writes
//! `episodes.csv`, `table.md` and `report.md` with the statistics of
//! [`crate::experiment::composites`].

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::action_space::{ActionSpaceError, DiscreteActionSpace};
use crate::agent::ActionScale;
use crate::ddpg::{Ddpg, DdpgConfig, DdpgError};
use crate::env::multicart::{MultiCartConfig, MultiCartError, MultiCartPole};
use crate::env::{precision_reward, Env, EnvError, RewardKind};
use crate::experiment::PolicyOptions;
use crate::grpc_space::{policy_auto, GrpcActionSpace, SessionConfig};
use crate::multi::{candidates, Composite, MultiError};
use crate::noise::OrnsteinUhlenbeck;
use crate::replay::{Batch, ReplayBuffer};

/// Steps skipped at the start of every episode for the steady-state |θ| (as `multi`).
pub use crate::multi::SKIP;

/// Errors from n-D training and its evaluation.
#[derive(Debug, thiserror::Error)]
pub enum MultiTrainError {
    #[error(transparent)]
    Networks(#[from] DdpgError),
    #[error(transparent)]
    ActionSpace(#[from] ActionSpaceError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Poles(#[from] MultiCartError),
    #[error(transparent)]
    Multi(#[from] MultiError),
    #[error("the action space returned no actions")]
    NoActions,
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    #[error("{path}, line {line}: {reason}")]
    SetFile { path: String, line: usize, reason: String },
    #[error("{path}: {cause}")]
    Episodes { path: String, cause: crate::experiment::composites::ReadError },
    #[error("bad training run {0:?}: expected LABEL=DIR")]
    Run(String),
    #[error("bad comparison {0:?}: expected ARM_A=ARM_B")]
    Comparison(String),
    #[error("GetStats: {0}")]
    Stats(String),
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> MultiTrainError {
    let path = path.display().to_string();
    move |source| MultiTrainError::Io { path, cause: source }
}

/// How the training session's set changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrainAdaptation {
    /// The initial uniform tree for the whole run (`policy_off`).
    Off,
    /// The server's automatic mode: the first `warmup` recorded samples (one per step)
    /// are ignored, then it adapts every `every` recorded samples with at most
    /// `iterations` tree updates each.
    Auto { warmup: u64, every: u64, iterations: u32 },
}

impl TrainAdaptation {
    pub fn label(&self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Auto { .. } => "auto",
        }
    }
}

/// One training run's settings.
#[derive(Debug, Clone)]
pub struct MultiTrainConfig {
    pub poles: usize,
    /// The session's size (341 in 2-D and 585 in 3-D are full trees).
    pub size: u64,
    /// Neighbours the composite critic scores per step.
    pub k: usize,
    pub adaptation: TrainAdaptation,
    /// Floor, held-out validation and expansion of an auto session (unset = server's).
    pub policy: PolicyOptions,
    /// Environment steps in all.
    pub steps: usize,
    /// Steps of uniformly random actions (snapped to the set) before learning starts.
    pub random_steps: usize,
    /// One update of every pole's networks every this many steps.
    pub train_every: usize,
    pub batch_size: usize,
    /// Replay capacity of each pole's buffer.
    pub replay_capacity: usize,
    pub ddpg: DdpgConfig,
    /// OU noise scale (normalised units), as `train`'s `--noise-start/--noise-end`.
    pub noise_scale: f64,
    /// Episode step limit.
    pub max_steps: u32,
    /// Greedy evaluation every this many steps, at the next episode end; 0 = never (the
    /// networks at the end are then the checkpoint).
    pub eval_every: usize,
    pub eval_episodes: usize,
    pub seed: u64,
    /// A running adaspace server, or `None` for an embedded one.
    pub server: Option<String>,
    pub out: PathBuf,
}

impl MultiTrainConfig {
    /// The 1-D agents' training settings (`tools/train-agents.sh`: `train`'s defaults,
    /// precision reward, unbounded track, 12 000 steps, greedy evaluation of 5 episodes
    /// every 2 000 steps) for `poles` poles on a session of `size`, K = 10% of the size.
    pub fn new(poles: usize, size: u64, adaptation: TrainAdaptation, seed: u64) -> Self {
        Self {
            poles,
            size,
            k: (size / 10).max(1) as usize,
            adaptation,
            policy: PolicyOptions::default(),
            steps: 12_000,
            random_steps: 1_000,
            train_every: crate::agent::DEFAULT_TRAIN_EVERY,
            batch_size: 64,
            replay_capacity: 100_000,
            ddpg: DdpgConfig { tau: 0.005, actor_lr: 1e-3, ..DdpgConfig::default() },
            noise_scale: crate::agent::DEFAULT_NOISE_SCALE,
            max_steps: 500,
            eval_every: 2_000,
            eval_episodes: 5,
            seed,
            server: None,
            out: PathBuf::from("runs/multi-train"),
        }
    }

    /// The training session: adaptation off, or the auto policy.
    pub fn session(&self, low: &[f64], high: &[f64]) -> SessionConfig {
        let mut session = SessionConfig::uniform(low, high, self.size);
        if let TrainAdaptation::Auto { warmup, every, iterations } = self.adaptation {
            let mut policy = policy_auto(every, warmup);
            policy.max_iterations = iterations;
            self.policy.apply(&mut policy);
            session.policy = policy;
        }
        session
    }
}

/// Seeds of the training episodes (`e` counts the run's episodes), apart from `multi`'s
/// evaluation episodes ([`episode_seed`]) and the periodic evaluations'.
pub fn train_episode_seed(seed: u64, e: usize) -> u64 {
    3_000_000 + seed * 100_000 + e as u64
}

/// Seeds of every periodic greedy evaluation's episodes (the same at every evaluation,
/// so the evaluations are comparable within and across runs).
pub const PERIODIC_EVAL_SEED: u64 = 500_000;

/// Where pole `i`'s checkpoint goes in a run's directory.
pub fn pole_checkpoint(dir: &Path, i: usize) -> PathBuf {
    dir.join(format!("cartpole-s{i}")).join("agent.safetensors")
}

/// What pole `i` saw in one step of the composite.
#[derive(Debug, Clone, PartialEq)]
pub struct PoleStep {
    /// Its next observation (network units).
    pub obs: Vec<f32>,
    /// Its own precision reward, `1 − |θ_i|/θ_max`.
    pub reward: f32,
    /// Whether *this* pole fell (another pole falling ends the episode, but not this
    /// pole's MDP).
    pub terminated: bool,
}

/// Every pole's view of the step `env` just took: its next observation, reward and
/// termination, by the 1-D cart-pole's rules (the mean of the rewards is the env's
/// reward and any termination is the env's termination; tested).
pub fn pole_steps(env: &MultiCartPole, theta_threshold: f64) -> Vec<PoleStep> {
    (0..env.poles())
        .map(|i| {
            let s = env.pole_state(i);
            PoleStep {
                obs: Composite::observation(env, i),
                reward: precision_reward(s[2], theta_threshold) as f32,
                terminated: !s.iter().all(|v| v.is_finite()) || s[2].abs() > theta_threshold,
            }
        })
        .collect()
}

/// The composite under training and one replay buffer per pole.
#[derive(Debug)]
pub struct MultiTrainer {
    pub composite: Composite,
    pub replays: Vec<ReplayBuffer>,
    scale: ActionScale,
}

impl MultiTrainer {
    pub fn new(nets: Vec<Ddpg>, replay_capacity: usize) -> Self {
        let replays = nets.iter().map(|_| ReplayBuffer::new(replay_capacity, 4, 1)).collect();
        Self {
            composite: Composite::from_nets(nets),
            replays,
            scale: ActionScale::new(&[-10.0], &[10.0]),
        }
    }

    /// Stores pole `i`'s transition in buffer `i`: its observation before, its
    /// component of the executed action (network units), and what it saw after.
    pub fn push(&mut self, obs: &[Vec<f32>], action: &[f32], after: &[PoleStep]) {
        for (i, replay) in self.replays.iter_mut().enumerate() {
            let a = self.scale.to_unit(&[action[i]]);
            replay.push(&obs[i], &a, after[i].reward, &after[i].obs, after[i].terminated);
        }
    }

    /// One DDPG update of every pole's networks, each on a batch of its own buffer.
    pub fn update(
        &mut self,
        batch_size: usize,
        rng: &mut StdRng,
        batch: &mut Batch,
    ) -> Result<f64, MultiTrainError> {
        let mut loss = 0.0;
        for (d, replay) in self.composite.nets_mut().iter_mut().zip(&self.replays) {
            replay.sample_into(batch_size, rng, batch);
            loss += f64::from(d.update(batch)?.critic_loss);
        }
        Ok(loss / self.replays.len().max(1) as f64)
    }
}

/// One training episode.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainEpisode {
    pub episode: usize,
    pub total_steps: usize,
    pub length: usize,
    pub total_return: f64,
    pub mean_tilt: f64,
    /// Poles that fell at the episode's last step (0 = truncated).
    pub fell: usize,
    pub seconds: f64,
    pub version: u64,
    pub points: usize,
}

impl TrainEpisode {
    pub const CSV_HEADER: &'static str =
        "episode,total_steps,length,return,mean_abs_theta,poles_fell,seconds,action_set_version,points";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{},{},{},{},{},{:.3},{},{}",
            self.episode,
            self.total_steps,
            self.length,
            self.total_return,
            self.mean_tilt,
            self.fell,
            self.seconds,
            self.version,
            self.points
        )
    }
}

/// One periodic greedy evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainEval {
    pub total_steps: usize,
    pub seconds: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub mean_tilt: f64,
    pub falls: usize,
    pub version: u64,
}

impl TrainEval {
    pub const CSV_HEADER: &'static str =
        "total_steps,seconds,mean_return,mean_length,mean_abs_theta,falls,action_set_version";

    pub fn csv_row(&self) -> String {
        format!(
            "{},{:.3},{},{},{},{},{}",
            self.total_steps,
            self.seconds,
            self.mean_return,
            self.mean_length,
            self.mean_tilt,
            self.falls,
            self.version
        )
    }
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiTrainSummary {
    pub episodes: Vec<TrainEpisode>,
    pub evaluations: Vec<TrainEval>,
    /// Index into `evaluations` of the saved one.
    pub best_eval: Option<usize>,
    pub total_steps: usize,
    pub updates: usize,
    pub seconds: f64,
    /// The session's counters at the end (`GetStats`): recorded samples, adaptations,
    /// swaps, refused swaps, the final version.
    pub stats: pb::SessionStats,
}

/// The session's statistics over a separate unary connection (the action space's own
/// runtime is private to it, and one call at the end of a run needs no more).
pub fn session_stats(space: &GrpcActionSpace) -> Result<pb::SessionStats, MultiTrainError> {
    let stats = |e: &dyn std::fmt::Display| MultiTrainError::Stats(e.to_string());
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| stats(&e))?;
    let url = space.url().to_owned();
    let id = space.session_id().to_owned();
    rt.block_on(async move {
        let mut client = ActionSpaceClient::connect(url).await.map_err(|e| stats(&e))?;
        let req = pb::GetStatsRequest { session_id: id };
        Ok(client.get_stats(req).await.map_err(|e| stats(&e))?.into_inner())
    })
}

/// Greedy episodes of `agent` on `space` (lookups not recorded): mean return, mean
/// length, mean |θ| and falls.
fn greedy_eval(
    agent: &mut Composite,
    space: &mut GrpcActionSpace,
    env: &mut MultiCartPole,
    k: usize,
    episodes: usize,
) -> Result<(f64, f64, f64, usize), MultiTrainError> {
    space.record = false;
    let (mut ret, mut len, mut tilt, mut falls) = (0.0, 0usize, 0.0, 0);
    for e in 0..episodes {
        env.reset(Some(PERIODIC_EVAL_SEED + e as u64));
        loop {
            let (_, action) = agent.act(env, space, k, None)?;
            let step = env.step(&action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>())?;
            ret += step.reward;
            tilt += env.tilt();
            len += 1;
            if step.terminated || step.truncated {
                falls += usize::from(step.terminated);
                break;
            }
        }
    }
    let n = episodes.max(1) as f64;
    Ok((ret / n, len as f64 / n, tilt / len.max(1) as f64, falls))
}

fn save_set(space: &mut GrpcActionSpace, path: &Path) -> Result<(), MultiTrainError> {
    let (points, _) = space.action_set()?;
    let mut text = String::new();
    for p in points {
        let row: Vec<String> = p.iter().map(f64::to_string).collect();
        text.push_str(&row.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(io_error(path))
}

fn save_nets(agent: &Composite, dir: &Path) -> Result<(), MultiTrainError> {
    for (i, d) in agent.nets().iter().enumerate() {
        let path = pole_checkpoint(dir, i);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(io_error(parent))?;
        }
        d.save(&path)?;
    }
    Ok(())
}

/// Train a composite in the n-D task (module docs); writes `metrics.csv` (one row per
/// episode, as it goes), `evaluations.csv`, the best checkpoint (`cartpole-s{i}/`,
/// `trained-set.csv`) and the last networks (`last/cartpole-s{i}/`) to `cfg.out`.
pub fn train_composite(cfg: &MultiTrainConfig) -> Result<MultiTrainSummary, MultiTrainError> {
    std::fs::create_dir_all(&cfg.out).map_err(io_error(&cfg.out))?;
    let env_cfg = MultiCartConfig {
        poles: cfg.poles,
        max_steps: Some(cfg.max_steps),
        reward: RewardKind::Precision,
        ..MultiCartConfig::default()
    };
    let threshold = env_cfg.theta_threshold;
    let mut env = MultiCartPole::new(env_cfg.clone())?;
    let mut eval_env = MultiCartPole::new(env_cfg)?;
    let (low, high) = (env.action_low().to_vec(), env.action_high().to_vec());
    let mut space =
        GrpcActionSpace::connect_or_embedded(cfg.server.as_deref(), &cfg.session(&low, &high))?;
    let nets = (0..cfg.poles)
        .map(|i| {
            // Each pole's networks from their own stream, so pole i of seed S starts the
            // same in both training arms.
            let mut init =
                StdRng::seed_from_u64(cfg.seed.wrapping_mul(1_000).wrapping_add(i as u64));
            Ddpg::new(4, 1, cfg.ddpg.clone(), &mut init)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut trainer = MultiTrainer::new(nets, cfg.replay_capacity);
    let scale = ActionScale::new(&[-10.0], &[10.0]);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut noise = OrnsteinUhlenbeck::new(cfg.poles);
    let mut batch = Batch::default();

    let metrics_path = cfg.out.join("metrics.csv");
    let mut metrics = std::io::BufWriter::new(
        std::fs::File::create(&metrics_path).map_err(io_error(&metrics_path))?,
    );
    writeln!(metrics, "{}", TrainEpisode::CSV_HEADER).map_err(io_error(&metrics_path))?;

    let start = Instant::now();
    let mut episodes = Vec::new();
    let mut evaluations: Vec<TrainEval> = Vec::new();
    let mut best_eval = None;
    let (mut total, mut updates) = (0usize, 0usize);
    let mut next_eval = cfg.random_steps + cfg.eval_every;
    env.reset(Some(train_episode_seed(cfg.seed, 0)));
    noise.reset();
    let (mut ep_len, mut ep_return, mut ep_tilt) = (0usize, 0.0, 0.0);
    while total < cfg.steps {
        let obs: Vec<Vec<f32>> = (0..cfg.poles).map(|i| Composite::observation(&env, i)).collect();
        let clean = trainer.composite.proto(&env)?;
        space.record = false;
        let action = if total < cfg.random_steps {
            // Uniform proto-actions snapped to the set: the warm-up explores the box.
            let p: Vec<f32> =
                low.iter().zip(&high).map(|(&l, &h)| rng.random_range(l..=h) as f32).collect();
            space.nearest(&p, 1)?.into_iter().next().ok_or(MultiTrainError::NoActions)?
        } else {
            let n = noise.sample(&mut rng);
            let noisy: Vec<f32> = clean
                .iter()
                .zip(n)
                .map(|(&c, &z)| {
                    let u =
                        (scale.to_unit(&[c])[0] + (z * cfg.noise_scale) as f32).clamp(-1.0, 1.0);
                    scale.to_box(&[u])[0]
                })
                .collect();
            let near = candidates(&mut space, &noisy, cfg.k, None)?;
            let q = trainer.composite.scores(&env, &near)?;
            let best = q.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i);
            near.into_iter().nth(best).ok_or(MultiTrainError::NoActions)?
        };
        // The noise-free proto-action is what the set adapts to (in the off arm the
        // server keeps nothing; the call is made anyway so both arms do the same work).
        space.record = true;
        space.nearest(&clean, 1)?;
        space.record = false;

        let step = env.step(&action.iter().map(|&a| f64::from(a)).collect::<Vec<_>>())?;
        let after = pole_steps(&env, threshold);
        trainer.push(&obs, &action, &after);
        total += 1;
        ep_len += 1;
        ep_return += step.reward;
        ep_tilt += env.tilt();

        if total >= cfg.random_steps
            && trainer.replays[0].len() >= cfg.batch_size
            && total.is_multiple_of(cfg.train_every.max(1))
        {
            trainer.update(cfg.batch_size, &mut rng, &mut batch)?;
            updates += 1;
        }

        if step.terminated || step.truncated {
            let record = TrainEpisode {
                episode: episodes.len(),
                total_steps: total,
                length: ep_len,
                total_return: ep_return,
                mean_tilt: ep_tilt / ep_len as f64,
                fell: after.iter().filter(|p| p.terminated).count(),
                seconds: start.elapsed().as_secs_f64(),
                version: space.version(),
                points: space.len(),
            };
            writeln!(metrics, "{}", record.csv_row()).map_err(io_error(&metrics_path))?;
            metrics.flush().map_err(io_error(&metrics_path))?;
            episodes.push(record);
            if cfg.eval_every > 0 && total >= next_eval {
                next_eval = total + cfg.eval_every;
                let (mean_return, mean_length, mean_tilt, falls) = greedy_eval(
                    &mut trainer.composite,
                    &mut space,
                    &mut eval_env,
                    cfg.k,
                    cfg.eval_episodes.max(1),
                )?;
                let e = TrainEval {
                    total_steps: total,
                    seconds: start.elapsed().as_secs_f64(),
                    mean_return,
                    mean_length,
                    mean_tilt,
                    falls,
                    version: space.version(),
                };
                eprintln!(
                    "seed {} ({}): evaluation at {} steps ({:.1} s): mean return {:.1}, length \
                     {:.0}, |θ| {:.2} mrad, {} falls, set version {}",
                    cfg.seed,
                    cfg.adaptation.label(),
                    e.total_steps,
                    e.seconds,
                    e.mean_return,
                    e.mean_length,
                    e.mean_tilt * 1e3,
                    e.falls,
                    e.version
                );
                // Ties go to the later, more trained policy (as `train`).
                let best = best_eval.map(|i: usize| &evaluations[i]);
                if best.is_none_or(|b| e.mean_return >= b.mean_return) {
                    best_eval = Some(evaluations.len());
                    save_nets(&trainer.composite, &cfg.out)?;
                    save_set(&mut space, &cfg.out.join("trained-set.csv"))?;
                }
                evaluations.push(e);
            }
            env.reset(Some(train_episode_seed(cfg.seed, episodes.len())));
            noise.reset();
            (ep_len, ep_return, ep_tilt) = (0, 0.0, 0.0);
        }
    }
    metrics.flush().map_err(io_error(&metrics_path))?;
    save_nets(&trainer.composite, &cfg.out.join("last"))?;
    if best_eval.is_none() {
        save_nets(&trainer.composite, &cfg.out)?;
        save_set(&mut space, &cfg.out.join("trained-set.csv"))?;
    }
    let path = cfg.out.join("evaluations.csv");
    let mut text = format!("{}\n", TrainEval::CSV_HEADER);
    for e in &evaluations {
        text.push_str(&e.csv_row());
        text.push('\n');
    }
    std::fs::write(&path, text).map_err(io_error(&path))?;
    let stats = session_stats(&space)?;
    let summary = MultiTrainSummary {
        episodes,
        evaluations,
        best_eval,
        total_steps: total,
        updates,
        seconds: start.elapsed().as_secs_f64(),
        stats,
    };
    let path = cfg.out.join("summary.txt");
    std::fs::write(&path, summary_text(cfg, &summary)).map_err(io_error(&path))?;
    Ok(summary)
}

/// The run in a few `key value` lines (`summary.txt`).
pub fn summary_text(cfg: &MultiTrainConfig, s: &MultiTrainSummary) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "poles {} size {} k {} seed {}", cfg.poles, cfg.size, cfg.k, cfg.seed);
    let _ = writeln!(out, "adaptation {:?}", cfg.adaptation);
    let _ = writeln!(
        out,
        "steps {} updates {} episodes {}",
        s.total_steps,
        s.updates,
        s.episodes.len()
    );
    let _ = writeln!(out, "seconds {:.1}", s.seconds);
    match s.best_eval.map(|i| &s.evaluations[i]) {
        Some(b) => {
            let _ = writeln!(
                out,
                "best_eval steps {} mean_return {:.2} mean_length {:.1} mean_abs_theta {:.6} falls {} version {}",
                b.total_steps, b.mean_return, b.mean_length, b.mean_tilt, b.falls, b.version
            );
        }
        None => {
            let _ = writeln!(out, "best_eval none (the last networks are the checkpoint)");
        }
    }
    let st = &s.stats;
    let _ = writeln!(
        out,
        "session recorded {} queries {} adaptations {} swaps {} refused {} version {} points {}",
        st.recorded_samples,
        st.queries,
        st.adaptations,
        st.swaps,
        st.refused_swaps,
        st.version,
        st.points
    );
    out
}

mod eval;
pub use eval::*;

/// A tiny, fast training run (the tests of both files).
#[cfg(test)]
fn small(adaptation: TrainAdaptation, dir: &Path) -> MultiTrainConfig {
    MultiTrainConfig {
        k: 5,
        steps: 600,
        random_steps: 100,
        eval_every: 0,
        ddpg: DdpgConfig {
            hidden1: 16,
            hidden2: 16,
            tau: 0.005,
            actor_lr: 1e-3,
            ..DdpgConfig::default()
        },
        // Held-out validation off: the test is about the schedule, not the swap test.
        policy: PolicyOptions { holdout_fraction: Some(0.0), ..PolicyOptions::default() },
        out: dir.to_path_buf(),
        ..MultiTrainConfig::new(2, 85, adaptation, 7)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pole_steps_split_the_composite_step_by_the_1d_rules() {
        let mut env = MultiCartPole::new(MultiCartConfig {
            reward: RewardKind::Precision,
            ..MultiCartConfig::default()
        })
        .unwrap();
        // Pole 1 starts past the limit, pole 0 upright.
        env.set_state(&[0.0, 0.0, 0.01, 0.0, 0.5, 0.0, 0.25, 0.0]).unwrap();
        let step = env.step(&[1.0, -2.0]).unwrap();
        let poles = pole_steps(&env, 0.2);
        assert!(!poles[0].terminated && poles[1].terminated);
        assert!(step.terminated);
        let mean = poles.iter().map(|p| f64::from(p.reward)).sum::<f64>() / 2.0;
        assert!((mean - step.reward).abs() < 1e-6, "{mean} vs {}", step.reward);
        assert_eq!(poles[1].reward, 0.0);
        for (i, p) in poles.iter().enumerate() {
            assert_eq!(p.obs, Composite::observation(&env, i));
        }
    }

    #[test]
    fn each_pole_learns_from_its_own_transition() {
        let mut rng = StdRng::seed_from_u64(1);
        let cfg = DdpgConfig { hidden1: 8, hidden2: 8, ..DdpgConfig::default() };
        let nets = (0..2).map(|_| Ddpg::new(4, 1, cfg.clone(), &mut rng).unwrap()).collect();
        let mut t = MultiTrainer::new(nets, 10);
        let obs = vec![vec![0.0f32; 4], vec![1.0f32; 4]];
        let after = vec![
            PoleStep { obs: vec![0.5; 4], reward: 0.9, terminated: false },
            PoleStep { obs: vec![1.5; 4], reward: 0.0, terminated: true },
        ];
        t.push(&obs, &[5.0, -10.0], &after);
        let mut b = Batch::default();
        t.replays[0].sample_into(1, &mut rng, &mut b);
        assert_eq!(
            (b.obs[0], b.action[0], b.reward[0], b.next_obs[0], b.not_done[0]),
            (0.0, 0.5, 0.9, 0.5, 1.0)
        );
        t.replays[1].sample_into(1, &mut rng, &mut b);
        assert_eq!(
            (b.obs[0], b.action[0], b.reward[0], b.next_obs[0], b.not_done[0]),
            (1.0, -1.0, 0.0, 1.5, 0.0)
        );
    }

    #[test]
    fn the_auto_session_records_each_step_once_and_the_off_session_never_adapts() {
        let every = 100;
        let warmup = 200;
        let auto = TrainAdaptation::Auto { warmup, every, iterations: 1 };
        let dir = tempfile::tempdir().unwrap();
        let s = train_composite(&small(auto, dir.path())).unwrap();
        assert_eq!(s.total_steps, 600);
        // One recorded (noise-free) proto-action per step; the noisy lookups are not.
        assert_eq!(s.stats.recorded_samples, 600);
        assert!(s.stats.adaptations >= 2, "{:?}", s.stats);
        assert!(s.stats.swaps >= 1 && s.stats.version > 1, "{:?}", s.stats);
        // No swap before the warm-up and the first adaptation's samples are in.
        for e in s.episodes.iter().filter(|e| e.total_steps < (warmup + every) as usize) {
            assert_eq!(e.version, 1, "{e:?}");
        }
        assert!(s.episodes.last().unwrap().version > 1);
        // Checkpoints in the layout `multi --composites 0+1` loads, and the set.
        for i in 0..2 {
            assert!(pole_checkpoint(dir.path(), i).exists());
        }
        let set = PointSpace::read(&dir.path().join("trained-set.csv")).unwrap();
        assert_eq!(set.len() as u64, s.stats.points);

        let dir = tempfile::tempdir().unwrap();
        let s = train_composite(&small(TrainAdaptation::Off, dir.path())).unwrap();
        assert_eq!((s.stats.adaptations, s.stats.version), (0, 1));
        assert!(s.updates > 0);
        assert!(s.episodes.iter().all(|e| e.version == 1 && e.points == 85));
    }
}
