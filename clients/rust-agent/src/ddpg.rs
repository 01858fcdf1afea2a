//! DDPG actor and critic on candle: networks, target networks, Adam, and the
//! action-bounds gradient inverter.
//!
//! Networks work in *normalised* action units, `[-1, 1]` per component; the agent maps
//! to and from the environment's box. Shapes follow DDPG (Lillicrap et al., 2016) and the
//! thesis's code: actor `obs → 400 → 300 → act` (ReLU, linear output), critic
//! `obs → 400`, then `[h, a] → 300 → 1` (the action joins at the second layer). Hidden
//! layers start uniform in `±1/√fan_in`, output layers in `±3·10⁻³`, from a seeded
//! generator so a run is reproducible (candle's CPU generator cannot be seeded).
//!
//! The actor's output is linear, not squashed: the *gradient inverter* (Hausknecht &
//! Stone, 2016) keeps it inside the bounds instead. For `dQ/dp` at proto-action `p`, the
//! gradient is scaled by `(1 − p)/2` when it points up and by `(p + 1)/2` when it points
//! down, so it fades at a bound and reverses beyond it, without tanh's vanishing slopes.

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Device, InplaceOp2, Layout, Tensor, Var};
use rand::rngs::StdRng;
use rand::Rng;

use crate::replay::Batch;

/// Errors from the networks.
#[derive(Debug, thiserror::Error)]
pub enum DdpgError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: String, message: String },
}

type Result<T> = std::result::Result<T, DdpgError>;

/// Hyper-parameters (the thesis's DDPG defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct DdpgConfig {
    pub hidden1: usize,
    pub hidden2: usize,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub tau: f64,
    pub gamma: f64,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        Self { hidden1: 400, hidden2: 300, actor_lr: 1e-4, critic_lr: 1e-3, tau: 1e-3, gamma: 0.99 }
    }
}

/// A dense layer `y = x·W + b`, `W` stored `in × out` so the product needs no transpose.
#[derive(Debug, Clone)]
struct Dense {
    w: Var,
    b: Var,
}

impl Dense {
    fn new(
        fan_in: usize,
        fan_out: usize,
        bound: f32,
        rng: &mut StdRng,
        dev: &Device,
    ) -> Result<Self> {
        let mut draw =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-bound..=bound)).collect() };
        Ok(Self {
            w: Var::from_vec(draw(fan_in * fan_out), (fan_in, fan_out), dev)?,
            b: Var::from_vec(draw(fan_out), (1, fan_out), dev)?,
        })
    }

    /// `detached` uses the weights as constants, so backward skips their gradients.
    fn forward(&self, x: &Tensor, detached: bool) -> Result<Tensor> {
        let (w, b) = if detached {
            (self.w.as_detached_tensor(), self.b.as_detached_tensor())
        } else {
            (self.w.as_tensor().clone(), self.b.as_tensor().clone())
        };
        Ok(x.matmul(&w)?.broadcast_add(&b)?)
    }

    fn vars(&self) -> [&Var; 2] {
        [&self.w, &self.b]
    }
}

fn fan_in_bound(n: usize) -> f32 {
    1.0 / (n as f32).sqrt()
}

const OUTPUT_INIT: f32 = 3e-3;

/// `obs → h1 → h2 → act`.
#[derive(Debug, Clone)]
struct Actor {
    l1: Dense,
    l2: Dense,
    l3: Dense,
}

impl Actor {
    fn new(
        obs: usize,
        act: usize,
        cfg: &DdpgConfig,
        rng: &mut StdRng,
        dev: &Device,
    ) -> Result<Self> {
        Ok(Self {
            l1: Dense::new(obs, cfg.hidden1, fan_in_bound(obs), rng, dev)?,
            l2: Dense::new(cfg.hidden1, cfg.hidden2, fan_in_bound(cfg.hidden1), rng, dev)?,
            l3: Dense::new(cfg.hidden2, act, OUTPUT_INIT, rng, dev)?,
        })
    }

    fn forward(&self, s: &Tensor, detached: bool) -> Result<Tensor> {
        let h = self.l1.forward(s, detached)?.relu()?;
        let h = self.l2.forward(&h, detached)?.relu()?;
        self.l3.forward(&h, detached)
    }

    fn layers(&self) -> [(&'static str, &Dense); 3] {
        [("l1", &self.l1), ("l2", &self.l2), ("l3", &self.l3)]
    }
}

/// `obs → h1`, then `[h1, act] → h2 → 1`.
#[derive(Debug, Clone)]
struct Critic {
    l1: Dense,
    l2: Dense,
    l3: Dense,
}

impl Critic {
    fn new(
        obs: usize,
        act: usize,
        cfg: &DdpgConfig,
        rng: &mut StdRng,
        dev: &Device,
    ) -> Result<Self> {
        let in2 = cfg.hidden1 + act;
        Ok(Self {
            l1: Dense::new(obs, cfg.hidden1, fan_in_bound(obs), rng, dev)?,
            l2: Dense::new(in2, cfg.hidden2, fan_in_bound(in2), rng, dev)?,
            l3: Dense::new(cfg.hidden2, 1, OUTPUT_INIT, rng, dev)?,
        })
    }

    fn forward(&self, s: &Tensor, a: &Tensor, detached: bool) -> Result<Tensor> {
        let h = self.l1.forward(s, detached)?.relu()?;
        let h = Tensor::cat(&[&h, a], 1)?;
        let h = self.l2.forward(&h, detached)?.relu()?;
        self.l3.forward(&h, detached)
    }

    /// Q for one state and many actions: the state layer runs once and is broadcast.
    fn forward_one_state(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let n = a.dim(0)?;
        let h = self.l1.forward(s, true)?.relu()?;
        let h = h.broadcast_as((n, h.dim(1)?))?;
        let h = Tensor::cat(&[&h, a], 1)?;
        let h = self.l2.forward(&h, true)?.relu()?;
        self.l3.forward(&h, true)
    }

    fn layers(&self) -> [(&'static str, &Dense); 3] {
        [("l1", &self.l1), ("l2", &self.l2), ("l3", &self.l3)]
    }
}

fn vars_of(layers: [(&'static str, &Dense); 3]) -> Vec<Var> {
    layers.iter().flat_map(|(_, d)| d.vars()).cloned().collect()
}

/// `target ← (1 − τ)·target + τ·source`, layer by layer, in place.
fn soft_update(
    target: [(&'static str, &Dense); 3],
    source: [(&'static str, &Dense); 3],
    tau: f64,
) -> Result<()> {
    let op = SoftUpdate { tau: tau as f32 };
    for ((_, t), (_, s)) in target.iter().zip(source.iter()) {
        for (tv, sv) in t.vars().into_iter().zip(s.vars()) {
            tv.as_tensor().inplace_op2(sv.as_tensor(), &op)?;
        }
    }
    Ok(())
}

/// The contiguous `f32` elements a layout describes, or an error naming the op.
fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("{op}: needs a contiguous f32 tensor"),
    }
}

fn f32_slice_mut<'a>(
    s: &'a mut CpuStorage,
    l: &Layout,
    op: &str,
) -> candle_core::Result<&'a mut [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&mut v[a..b]),
        _ => candle_core::bail!("{op}: needs a contiguous f32 tensor"),
    }
}

/// Polyak averaging as an in-place candle op: the tensor-op version built three
/// temporaries per parameter tensor (and page-faulted them in) on every update.
struct SoftUpdate {
    tau: f32,
}

impl InplaceOp2 for SoftUpdate {
    fn name(&self) -> &'static str {
        "soft-update"
    }

    fn cpu_fwd(
        &self,
        target: &mut CpuStorage,
        tl: &Layout,
        source: &CpuStorage,
        sl: &Layout,
    ) -> candle_core::Result<()> {
        let t = f32_slice_mut(target, tl, self.name())?;
        let s = f32_slice(source, sl, self.name())?;
        if t.len() != s.len() {
            candle_core::bail!("soft-update: {} target vs {} source elements", t.len(), s.len());
        }
        let keep = 1.0 - self.tau;
        for (t, s) in t.iter_mut().zip(s) {
            *t = keep * *t + self.tau * s;
        }
        Ok(())
    }
}

/// Adam (Kingma & Ba, 2015; β = 0.9, 0.999, ε = 1e-8), fused into one pass per
/// parameter tensor over plain slices.
///
/// candle's optimisers build every intermediate (moments, bias corrections, square roots)
/// as a fresh tensor; on these 120k-parameter layers that costs more than the forward and
/// backward passes together, mostly in allocation. Here the moments live in `Vec`s and an
/// in-place op updates each parameter tensor's storage in one pass.
#[derive(Debug)]
struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    t: i32,
    slots: Vec<AdamSlot>,
}

#[derive(Debug)]
struct AdamSlot {
    var: Var,
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    fn new(vars: Vec<Var>, lr: f64) -> Self {
        let slots = vars
            .into_iter()
            .map(|var| {
                let n = var.elem_count();
                AdamSlot { var, m: vec![0.0; n], v: vec![0.0; n] }
            })
            .collect();
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, t: 0, slots }
    }

    fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let bc1 = 1.0 - self.beta1.powi(self.t);
        let bc2 = 1.0 - self.beta2.powi(self.t);
        // θ ← θ − lr·m̂/(√v̂ + ε) with m̂ = m/bc1, v̂ = v/bc2, folded into two constants.
        let step = (self.lr / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        let eps = self.eps as f32;
        for slot in &mut self.slots {
            let Some(g) = grads.get(slot.var.as_tensor()) else {
                continue;
            };
            let kernel = AdamKernel {
                moments: RefCell::new((&mut slot.m, &mut slot.v)),
                b1,
                b2,
                step,
                inv_sqrt_bc2,
                eps,
            };
            slot.var.as_tensor().inplace_op2(&g.contiguous()?, &kernel)?;
        }
        Ok(())
    }
}

/// One Adam step over one parameter tensor, in place on its storage. The moments sit
/// behind a `RefCell` because candle hands in-place ops `&self`.
struct AdamKernel<'a> {
    moments: RefCell<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
    b1: f32,
    b2: f32,
    step: f32,
    inv_sqrt_bc2: f32,
    eps: f32,
}

impl InplaceOp2 for AdamKernel<'_> {
    fn name(&self) -> &'static str {
        "adam"
    }

    fn cpu_fwd(
        &self,
        theta: &mut CpuStorage,
        tl: &Layout,
        grad: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        let theta = f32_slice_mut(theta, tl, self.name())?;
        let g = f32_slice(grad, gl, self.name())?;
        let mut moments = self.moments.borrow_mut();
        let (m, v) = &mut *moments;
        let n = theta.len();
        if g.len() != n || m.len() != n || v.len() != n {
            candle_core::bail!("adam: {n} parameters but {} gradients", g.len());
        }
        let (m, v, g) = (&mut m[..n], &mut v[..n], &g[..n]);
        let (b1, b2) = (self.b1, self.b2);
        // Indexed over equal-length slices so the loop vectorises (sqrt and divide
        // included); a zip of four iterators did not.
        for i in 0..n {
            m[i] = b1 * m[i] + (1.0 - b1) * g[i];
            v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
            theta[i] -= self.step * m[i] / (v[i].sqrt() * self.inv_sqrt_bc2 + self.eps);
        }
        Ok(())
    }
}

/// Statistics of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f32,
    pub mean_q: f32,
}

/// Actor, critic, their targets and optimisers.
#[derive(Debug)]
pub struct Ddpg {
    cfg: DdpgConfig,
    obs_dim: usize,
    act_dim: usize,
    dev: Device,
    actor: Actor,
    critic: Critic,
    actor_target: Actor,
    critic_target: Critic,
    actor_opt: Adam,
    critic_opt: Adam,
}

/// Copy a network's weights into fresh variables (targets start equal to the networks).
fn clone_dense(d: &Dense) -> Result<Dense> {
    Ok(Dense {
        w: Var::from_tensor(&d.w.as_tensor().copy()?)?,
        b: Var::from_tensor(&d.b.as_tensor().copy()?)?,
    })
}

impl Ddpg {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: DdpgConfig, rng: &mut StdRng) -> Result<Self> {
        let dev = Device::Cpu;
        let actor = Actor::new(obs_dim, act_dim, &cfg, rng, &dev)?;
        let critic = Critic::new(obs_dim, act_dim, &cfg, rng, &dev)?;
        let actor_target = Actor {
            l1: clone_dense(&actor.l1)?,
            l2: clone_dense(&actor.l2)?,
            l3: clone_dense(&actor.l3)?,
        };
        let critic_target = Critic {
            l1: clone_dense(&critic.l1)?,
            l2: clone_dense(&critic.l2)?,
            l3: clone_dense(&critic.l3)?,
        };
        let actor_opt = Adam::new(vars_of(actor.layers()), cfg.actor_lr);
        let critic_opt = Adam::new(vars_of(critic.layers()), cfg.critic_lr);
        Ok(Self {
            cfg,
            obs_dim,
            act_dim,
            dev,
            actor,
            critic,
            actor_target,
            critic_target,
            actor_opt,
            critic_opt,
        })
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The actor's proto-action for one observation (normalised units, not clipped).
    pub fn proto_action(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let s = Tensor::from_slice(obs, (1, self.obs_dim), &self.dev)?;
        Ok(self.actor.forward(&s, true)?.flatten_all()?.to_vec1()?)
    }

    /// Q of one observation with each of `actions` (normalised, packed row-major), in one
    /// batch through the critic.
    pub fn q_values(&self, obs: &[f32], actions: &[f32]) -> Result<Vec<f32>> {
        let n = actions.len() / self.act_dim;
        let s = Tensor::from_slice(obs, (1, self.obs_dim), &self.dev)?;
        let a = Tensor::from_slice(actions, (n, self.act_dim), &self.dev)?;
        Ok(self.critic.forward_one_state(&s, &a)?.flatten_all()?.to_vec1()?)
    }

    /// One DDPG update on `batch`: critic regression on the target, actor ascent on the
    /// critic through the gradient inverter, then the soft target updates.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats> {
        let b = batch.len;
        let dev = &self.dev;
        let s = Tensor::from_slice(&batch.obs, (b, self.obs_dim), dev)?;
        let a = Tensor::from_slice(&batch.action, (b, self.act_dim), dev)?;
        let r = Tensor::from_slice(&batch.reward, (b, 1), dev)?;
        let s2 = Tensor::from_slice(&batch.next_obs, (b, self.obs_dim), dev)?;
        let not_done = Tensor::from_slice(&batch.not_done, (b, 1), dev)?;

        // Target: y = r + γ·(1 − done)·Q'(s', clip(μ'(s'))). The continuous target action
        // (not its K nearest discrete neighbours) keeps the update at batch cost; the
        // critic still learns from the discrete actions actually taken.
        let a2 = self.actor_target.forward(&s2, true)?.clamp(-1f32, 1f32)?;
        let q2 = self.critic_target.forward(&s2, &a2, true)?;
        let y = (r + (q2 * not_done)?.affine(self.cfg.gamma, 0.0)?)?.detach();

        let q = self.critic.forward(&s, &a, false)?;
        let critic_loss = (&q - &y)?.sqr()?.mean_all()?;
        self.critic_opt.step(&critic_loss.backward()?)?;

        let p = self.actor.forward(&s, false)?;
        let dq = self.action_gradient(&s, &p.detach())?;
        let inverted = invert_gradient(&dq, &p.detach())?;
        // Minimising −Σ p·g moves the actor's parameters along g through dp/dθ.
        let actor_loss = ((&p * inverted)?.sum_all()? * (-1.0 / b as f64))?;
        self.actor_opt.step(&actor_loss.backward()?)?;

        soft_update(self.actor_target.layers(), self.actor.layers(), self.cfg.tau)?;
        soft_update(self.critic_target.layers(), self.critic.layers(), self.cfg.tau)?;

        Ok(UpdateStats {
            critic_loss: critic_loss.to_scalar()?,
            mean_q: q.mean_all()?.to_scalar()?,
        })
    }

    /// `dQ/da` of the critic at `(s, a)`, row by row, in closed form.
    ///
    /// With `z₂ = [h₁, a]·W₂ + b₂` and `Q = relu(z₂)·W₃ + b₃`, the gradient is
    /// `(1[z₂ > 0] ⊙ W₃ᵀ)·W₂,aᵀ` where `W₂,a` are the rows of `W₂` that multiply the
    /// action. That is a `B × h₂ × act` product instead of a backward pass through the
    /// whole `(h₁ + act) × h₂` layer, which autograd would also spend on `h₁`.
    fn action_gradient(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let c = &self.critic;
        let h1 = c.l1.forward(s, true)?.relu()?;
        let z2 = c.l2.forward(&Tensor::cat(&[&h1, a], 1)?, true)?;
        let active = z2.gt(0f32)?.to_dtype(DType::F32)?;
        let w3_row = c.l3.w.as_detached_tensor().t()?;
        let g2 = active.broadcast_mul(&w3_row)?;
        let w2a = c.l2.w.as_detached_tensor().narrow(0, self.cfg.hidden1, self.act_dim)?;
        Ok(g2.matmul(&w2a.t()?)?)
    }

    /// All four networks by checkpoint name, each as its named layers.
    fn networks(&self) -> [(&'static str, [(&'static str, &Dense); 3]); 4] {
        [
            ("actor", self.actor.layers()),
            ("critic", self.critic.layers()),
            ("actor_target", self.actor_target.layers()),
            ("critic_target", self.critic_target.layers()),
        ]
    }

    /// Take over `other`'s weights (all four networks; same shapes), as a checkpoint
    /// round trip would, without the file. The optimisers' moments are not copied.
    pub fn copy_from(&mut self, other: &Ddpg) -> Result<()> {
        for ((_, mine), (_, theirs)) in self.networks().into_iter().zip(other.networks()) {
            for ((_, d), (_, o)) in mine.iter().zip(theirs.iter()) {
                for (v, ov) in d.vars().into_iter().zip(o.vars()) {
                    v.set(ov.as_tensor())?;
                }
            }
        }
        Ok(())
    }

    /// Save the actor and critic (and their targets) to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        for (net, layers) in self.networks() {
            for (name, d) in layers {
                tensors.insert(format!("{net}.{name}.weight"), d.w.as_tensor().clone());
                tensors.insert(format!("{net}.{name}.bias"), d.b.as_tensor().clone());
            }
        }
        candle_core::safetensors::save(&tensors, path)?;
        Ok(())
    }

    /// Load weights saved by [`Ddpg::save`] into networks of the same shape.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let tensors = candle_core::safetensors::load(path, &self.dev)?;
        for (net, layers) in self.networks() {
            for (name, d) in layers {
                for (var, kind) in [(&d.w, "weight"), (&d.b, "bias")] {
                    let key = format!("{net}.{name}.{kind}");
                    let t = tensors.get(&key).ok_or_else(|| DdpgError::Checkpoint {
                        path: path.display().to_string(),
                        message: format!("missing tensor {key}"),
                    })?;
                    if t.dims() != var.dims() || t.dtype() != DType::F32 {
                        return Err(DdpgError::Checkpoint {
                            path: path.display().to_string(),
                            message: format!(
                                "{key} is {:?} {:?}, expected {:?} F32",
                                t.dims(),
                                t.dtype(),
                                var.dims()
                            ),
                        });
                    }
                    var.set(t)?;
                }
            }
        }
        Ok(())
    }
}

/// The gradient inverter for bounds `[-1, 1]`: `g·(1 − p)/2` where `g > 0`, else
/// `g·(p + 1)/2`.
fn invert_gradient(g: &Tensor, p: &Tensor) -> Result<Tensor> {
    let up = (g * p.affine(-0.5, 0.5)?)?;
    let down = (g * p.affine(0.5, 0.5)?)?;
    Ok(g.gt(0f32)?.where_cond(&up, &down)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gradient_inverter_fades_at_bounds_and_reverses_beyond() {
        let dev = Device::Cpu;
        let g = Tensor::new(&[[1f32, 1.0, 1.0, -1.0, -1.0, -1.0]], &dev).unwrap();
        let p = Tensor::new(&[[0f32, 1.0, 1.5, 0.0, -1.0, -1.5]], &dev).unwrap();
        let inv: Vec<f32> =
            invert_gradient(&g, &p).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(inv, vec![0.5, 0.0, -0.25, -0.5, 0.0, 0.25]);
    }

    #[test]
    fn seeded_networks_are_reproducible_and_checkpoints_round_trip() {
        let cfg = DdpgConfig { hidden1: 16, hidden2: 8, ..DdpgConfig::default() };
        let a = Ddpg::new(4, 1, cfg.clone(), &mut StdRng::seed_from_u64(1)).unwrap();
        let b = Ddpg::new(4, 1, cfg.clone(), &mut StdRng::seed_from_u64(1)).unwrap();
        let mut c = Ddpg::new(4, 1, cfg, &mut StdRng::seed_from_u64(2)).unwrap();
        let obs = [0.1, -0.2, 0.3, 0.4];
        assert_eq!(a.proto_action(&obs).unwrap(), b.proto_action(&obs).unwrap());
        assert_ne!(a.proto_action(&obs).unwrap(), c.proto_action(&obs).unwrap());

        let dir = std::env::temp_dir().join(format!("adaspace-agent-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("agent.safetensors");
        a.save(&path).unwrap();
        c.load(&path).unwrap();
        assert_eq!(a.proto_action(&obs).unwrap(), c.proto_action(&obs).unwrap());
        let acts = [-1.0, 0.0, 1.0];
        assert_eq!(a.q_values(&obs, &acts).unwrap(), c.q_values(&obs, &acts).unwrap());
        let mut d = Ddpg::new(
            4,
            1,
            DdpgConfig { hidden1: 16, hidden2: 8, ..DdpgConfig::default() },
            &mut StdRng::seed_from_u64(3),
        )
        .unwrap();
        assert_ne!(a.proto_action(&obs).unwrap(), d.proto_action(&obs).unwrap());
        d.copy_from(&a).unwrap();
        assert_eq!(a.proto_action(&obs).unwrap(), d.proto_action(&obs).unwrap());
        assert_eq!(a.q_values(&obs, &acts).unwrap(), d.q_values(&obs, &acts).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn closed_form_action_gradient_matches_autograd() {
        let cfg = DdpgConfig { hidden1: 24, hidden2: 16, ..DdpgConfig::default() };
        let mut rng = StdRng::seed_from_u64(11);
        let d = Ddpg::new(3, 2, cfg, &mut rng).unwrap();
        let obs: Vec<f32> = (0..15).map(|_| rng.random_range(-2.0..2.0)).collect();
        let act: Vec<f32> = (0..10).map(|_| rng.random_range(-1.0..1.0)).collect();
        let s = Tensor::from_slice(&obs, (5, 3), &d.dev).unwrap();
        let a = Var::from_slice(&act, (5, 2), &d.dev).unwrap();
        let q = d.critic.forward(&s, a.as_tensor(), true).unwrap();
        let grads = q.sum_all().unwrap().backward().unwrap();
        let auto: Vec<f32> =
            grads.get(a.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let closed: Vec<f32> =
            d.action_gradient(&s, a.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert!(auto.iter().any(|g| g.abs() > 1e-6), "{auto:?}");
        for (x, y) in auto.iter().zip(&closed) {
            assert!((x - y).abs() < 1e-6, "{auto:?} vs {closed:?}");
        }
    }

    #[test]
    fn adam_matches_the_reference_update() {
        // One parameter, constant gradient g: Adam's first step is −lr·sign(g) (up to ε),
        // and every step with a constant gradient has the same size.
        let dev = Device::Cpu;
        let x = Var::new(&[1.0f32, -2.0], &dev).unwrap();
        let mut opt = Adam::new(vec![x.clone()], 0.1);
        for step in 1..=3 {
            let loss = (x.as_tensor() * &Tensor::new(&[3.0f32, -0.5], &dev).unwrap())
                .unwrap()
                .sum_all()
                .unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
            let v: Vec<f32> = x.as_tensor().to_vec1().unwrap();
            let k = step as f32;
            assert!((v[0] - (1.0 - 0.1 * k)).abs() < 1e-5, "{v:?}");
            assert!((v[1] - (-2.0 + 0.1 * k)).abs() < 1e-5, "{v:?}");
        }
    }

    #[test]
    fn q_values_of_one_state_match_the_batched_critic() {
        let cfg = DdpgConfig { hidden1: 16, hidden2: 8, ..DdpgConfig::default() };
        let d = Ddpg::new(3, 2, cfg, &mut StdRng::seed_from_u64(5)).unwrap();
        let obs = [0.5f32, -1.0, 2.0];
        let acts = [0.1f32, 0.2, -0.3, 0.9, 1.0, -1.0];
        let one = d.q_values(&obs, &acts).unwrap();
        let s = Tensor::from_slice(&[obs, obs, obs].concat(), (3, 3), &d.dev).unwrap();
        let a = Tensor::from_slice(&acts, (3, 2), &d.dev).unwrap();
        let full: Vec<f32> =
            d.critic.forward(&s, &a, true).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for (x, y) in one.iter().zip(&full) {
            assert!((x - y).abs() < 1e-6, "{one:?} vs {full:?}");
        }
    }

    #[test]
    fn critic_learns_a_fixed_target_and_actor_climbs_it() {
        // A bandit: one state, reward r(a) = −(a − 0.5)², no bootstrap. The critic must fit
        // r and the actor must move its proto-action to the maximiser 0.5.
        let cfg = DdpgConfig {
            hidden1: 32,
            hidden2: 32,
            // The actor slower than the critic, as in DDPG: Adam moves it ~lr per step
            // whatever the gradient's size, so it must not outrun an unfitted critic.
            actor_lr: 2e-3,
            critic_lr: 1e-2,
            ..DdpgConfig::default()
        };
        let mut rng = StdRng::seed_from_u64(9);
        let mut d = Ddpg::new(1, 1, cfg, &mut rng).unwrap();
        let obs = [1.0f32];
        for _ in 0..1000 {
            let mut batch = Batch::default();
            for _ in 0..64 {
                let a: f32 = rng.random_range(-1.0..=1.0);
                batch.obs.push(obs[0]);
                batch.action.push(a);
                batch.reward.push(-(a - 0.5) * (a - 0.5));
                batch.next_obs.push(obs[0]);
                batch.not_done.push(0.0);
            }
            batch.len = 64;
            d.update(&batch).unwrap();
        }
        let q = d.q_values(&obs, &[0.5, -0.5]).unwrap();
        // r ranges over [-2.25, 0]: a 0.1 fit error is a few percent of that.
        assert!(q[0].abs() < 0.1 && (q[1] + 1.0).abs() < 0.1, "{q:?}");
        let p = d.proto_action(&obs).unwrap()[0];
        assert!((p - 0.5).abs() < 0.1, "proto-action {p}");
    }
}
