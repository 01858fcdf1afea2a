//! Simulated control environments the reference agent trains on, behind one [`Env`] trait.
//!
//! Three environments, each a module documenting its equations:
//! - [`cartpole`]: gymnasium's CartPole-v1 physics (explicit Euler) with a continuous force;
//! - [`cartpole2d`]: a spherical pendulum on a cart moving in the plane (RK4);
//! - [`pendulum`]: a rigid-body model of MuJoCo's InvertedPendulum-v5 (RK4).
//!
//! Every environment exposes its full physical state as the observation, so the same
//! vector can be printed by `adaspace-agent simulate`, fed to the networks, and set back
//! with [`Env::set_state`] to replay a trajectory from a given point.

pub mod cartpole;
pub mod cartpole2d;
pub mod pendulum;

use std::fmt;

use nalgebra::SVector;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

pub use cartpole::{CartPole, CartPoleConfig};
pub use cartpole2d::{CartPole2d, CartPole2dConfig};
pub use pendulum::{InvertedPendulum, PendulumConfig};

/// Errors from driving an environment with malformed input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error("action has {got} components, the environment takes {expected}")]
    ActionDim { expected: usize, got: usize },
    #[error("action component {index} is not finite ({value})")]
    NonFiniteAction { index: usize, value: f64 },
    #[error("state has {got} components, the environment has {expected} ({names})")]
    StateDim { expected: usize, got: usize, names: String },
    #[error("state component {name} is not finite ({value})")]
    NonFiniteState { name: &'static str, value: f64 },
}

/// What one [`Env::step`] returns, gymnasium-style.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The full state after the step (the same vector as [`Env::state`]).
    pub obs: Vec<f64>,
    pub reward: f64,
    /// The episode ended for a physical reason (the pole fell, the cart left the track).
    pub terminated: bool,
    /// The episode hit its step limit without terminating.
    pub truncated: bool,
}

/// How a step is rewarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RewardKind {
    /// The environment's own reward: +1 per step (gymnasium's semantics per environment).
    #[default]
    Survival,
    /// Thesis 5.2.1: pay for being near upright, `max(0, 1 - |θ|/θ_max)` per step, so an
    /// agent that swings the pole inside the allowed range earns less than one that
    /// holds it still.
    Precision,
}

/// The precision reward of thesis 5.2.1 for a tilt `angle` and the termination angle.
pub fn precision_reward(angle: f64, angle_max: f64) -> f64 {
    (1.0 - angle.abs() / angle_max).max(0.0)
}

/// A simulated control task with a continuous box action space.
pub trait Env: Send + fmt::Debug {
    /// Short name, as on the command line.
    fn name(&self) -> &'static str;
    /// Names of the state components, in the order of [`Env::state`] (the CSV header).
    fn state_names(&self) -> &'static [&'static str];
    /// Lower bound of each action component; actions are clamped into the box.
    fn action_low(&self) -> &[f64];
    /// Upper bound of each action component.
    fn action_high(&self) -> &[f64];
    fn action_dim(&self) -> usize {
        self.action_low().len()
    }
    fn state_dim(&self) -> usize {
        self.state_names().len()
    }
    /// Start a new episode from a random initial state. `Some(seed)` reseeds the
    /// environment's generator first (gymnasium's `reset(seed=...)`); `None` continues it.
    fn reset(&mut self, seed: Option<u64>) -> Vec<f64>;
    /// Apply one action (clamped to the bounds) and advance one control period. Stepping
    /// past termination is allowed and keeps integrating, so trajectories can be
    /// compared with other simulators beyond the failure point.
    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError>;
    /// The current state.
    fn state(&self) -> Vec<f64>;
    /// The episode step limit (truncation), if any.
    fn max_steps(&self) -> Option<u32>;
    /// A typical magnitude of each state component while balancing, in the order of
    /// [`Env::state`]. The agent divides observations by it so every network input is
    /// O(1): raw, the angle (±0.2 rad) is an order of magnitude smaller than the rest,
    /// and the first layer learns it last.
    fn observation_scale(&self) -> &'static [f64];
    /// The pole's current tilt from vertical in radians, `≥ 0` (the thesis's precision
    /// measure; for the 2-D cart-pole the angle between the pole and the vertical).
    fn tilt(&self) -> f64;
    /// Overwrite the state and restart the episode's step count.
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError>;
}

/// Which environment to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvKind {
    CartPole,
    CartPole2d,
    InvertedPendulum,
}

/// Options shared by all environments, as the command line exposes them.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvOptions {
    pub reward: RewardKind,
    /// Remove the cart's position limit (thesis 5.2.2). Ignored by `pendulum`, whose
    /// slider is a joint limit of the MuJoCo model, not a termination rule.
    pub unbounded_track: bool,
    /// Termination angle in radians; `None` keeps each environment's default (0.2).
    pub angle_limit: Option<f64>,
    /// Step limit (truncation); `None` keeps each environment's default, `Some(0)` means none.
    pub max_steps: Option<u32>,
}

impl Default for EnvOptions {
    fn default() -> Self {
        Self {
            reward: RewardKind::Survival,
            unbounded_track: false,
            angle_limit: None,
            max_steps: None,
        }
    }
}

/// Build an environment of `kind` with `opts` layered over its defaults.
pub fn make_env(kind: EnvKind, opts: &EnvOptions) -> Box<dyn Env> {
    let max_steps = |default: Option<u32>| match opts.max_steps {
        None => default,
        Some(0) => None,
        Some(n) => Some(n),
    };
    match kind {
        EnvKind::CartPole => {
            let mut c = CartPoleConfig { reward: opts.reward, ..CartPoleConfig::default() };
            if opts.unbounded_track {
                c.x_threshold = None;
            }
            if let Some(a) = opts.angle_limit {
                c.theta_threshold = a;
            }
            c.max_steps = max_steps(c.max_steps);
            Box::new(CartPole::new(c))
        }
        EnvKind::CartPole2d => {
            let mut c = CartPole2dConfig { reward: opts.reward, ..CartPole2dConfig::default() };
            if opts.unbounded_track {
                c.track_limit = None;
            }
            if let Some(a) = opts.angle_limit {
                c.tilt_threshold = a;
            }
            c.max_steps = max_steps(c.max_steps);
            Box::new(CartPole2d::new(c))
        }
        EnvKind::InvertedPendulum => {
            let mut c = PendulumConfig { reward: opts.reward, ..PendulumConfig::default() };
            if let Some(a) = opts.angle_limit {
                c.theta_threshold = a;
            }
            c.max_steps = max_steps(c.max_steps);
            Box::new(InvertedPendulum::new(c))
        }
    }
}

/// What every simulator keeps besides its physics and rules: the action box, the state,
/// the episode's step count and the reset generator, with the [`Env`] methods that touch
/// only those. Each simulator's `Env` impl forwards to it, so resets, state checks and
/// truncation behave the same in all of them.
#[derive(Debug)]
pub(crate) struct Episode<const N: usize, const A: usize> {
    low: [f64; A],
    high: [f64; A],
    names: &'static [&'static str],
    /// The physical state, advanced by the simulator's own integrator.
    pub(crate) state: SVector<f64, N>,
    steps: u32,
    rng: StdRng,
}

impl<const N: usize, const A: usize> Episode<N, A> {
    /// An episode at the zero state, with a generator from the OS until a seeded reset.
    pub(crate) fn new(low: [f64; A], high: [f64; A], names: &'static [&'static str]) -> Self {
        Self { low, high, names, state: SVector::zeros(), steps: 0, rng: new_rng(None) }
    }

    pub(crate) fn action_low(&self) -> &[f64] {
        &self.low
    }

    pub(crate) fn action_high(&self) -> &[f64] {
        &self.high
    }

    /// [`Env::reset`] to every component uniform in `[-bound, bound]`.
    pub(crate) fn reset(&mut self, seed: Option<u64>, bound: f64) -> Vec<f64> {
        if seed.is_some() {
            self.rng = new_rng(seed);
        }
        self.state = uniform_state(&mut self.rng, bound);
        self.steps = 0;
        self.state()
    }

    pub(crate) fn state(&self) -> Vec<f64> {
        self.state.as_slice().to_vec()
    }

    /// [`Env::set_state`]: checked against the state's names, and the step count restarts.
    pub(crate) fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.state = check_state::<N>(state, self.names)?;
        self.steps = 0;
        Ok(())
    }

    /// `action` checked and clamped into the box.
    pub(crate) fn action(&self, action: &[f64]) -> Result<[f64; A], EnvError> {
        clamp_action(action, &self.low, &self.high)
    }

    /// Closes a step the simulator has integrated: counts it, and truncates at
    /// `max_steps` unless it `terminated`.
    pub(crate) fn finish(&mut self, reward: f64, terminated: bool, max_steps: Option<u32>) -> Step {
        self.steps = self.steps.saturating_add(1);
        let truncated = !terminated && max_steps.is_some_and(|n| self.steps >= n);
        Step { obs: self.state(), reward, terminated, truncated }
    }
}

/// Check an action's shape and clamp it into `[low, high]`.
pub(crate) fn clamp_action<const A: usize>(
    action: &[f64],
    low: &[f64; A],
    high: &[f64; A],
) -> Result<[f64; A], EnvError> {
    if action.len() != A {
        return Err(EnvError::ActionDim { expected: A, got: action.len() });
    }
    let mut out = [0.0; A];
    for (i, &a) in action.iter().enumerate() {
        if !a.is_finite() {
            return Err(EnvError::NonFiniteAction { index: i, value: a });
        }
        out[i] = a.clamp(low[i], high[i]);
    }
    Ok(out)
}

/// Check a state's shape and finiteness against `names`.
pub(crate) fn check_state<const N: usize>(
    state: &[f64],
    names: &'static [&'static str],
) -> Result<SVector<f64, N>, EnvError> {
    if state.len() != N {
        return Err(EnvError::StateDim { expected: N, got: state.len(), names: names.join(",") });
    }
    for (&v, &name) in state.iter().zip(names) {
        if !v.is_finite() {
            return Err(EnvError::NonFiniteState { name, value: v });
        }
    }
    Ok(SVector::from_column_slice(state))
}

/// A fresh generator: seeded when asked, else from the OS like gymnasium's first reset.
pub(crate) fn new_rng(seed: Option<u64>) -> StdRng {
    match seed {
        Some(s) => StdRng::seed_from_u64(s),
        None => StdRng::from_os_rng(),
    }
}

/// A state with every component uniform in `[-bound, bound]`.
pub(crate) fn uniform_state<const N: usize>(rng: &mut StdRng, bound: f64) -> SVector<f64, N> {
    SVector::from_fn(|_, _| rng.random_range(-bound..=bound))
}

/// One classic fourth-order Runge-Kutta step of `dy/dt = f(y)` (the 1/6, 1/3, 1/3, 1/6
/// tableau MuJoCo's `RK4` integrator uses).
pub(crate) fn rk4_step<const N: usize>(
    y: &SVector<f64, N>,
    h: f64,
    f: impl Fn(&SVector<f64, N>) -> SVector<f64, N>,
) -> SVector<f64, N> {
    let k1 = f(y);
    let k2 = f(&(y + k1 * (h / 2.0)));
    let k3 = f(&(y + k2 * (h / 2.0)));
    let k4 = f(&(y + k3 * h));
    y + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_integrates_exponential_to_fourth_order() {
        // y' = y from 1 over one unit: error must shrink ~16x per halving of h.
        let err = |n: u32| {
            let h = 1.0 / f64::from(n);
            let mut y = SVector::<f64, 1>::new(1.0);
            for _ in 0..n {
                y = rk4_step(&y, h, |y| *y);
            }
            (y[0] - std::f64::consts::E).abs()
        };
        let ratio = err(10) / err(20);
        assert!((14.0..18.0).contains(&ratio), "ratio {ratio}");
    }

    #[test]
    fn clamp_action_checks_shape_and_values() {
        let low = [-1.0, -2.0];
        let high = [1.0, 2.0];
        assert_eq!(clamp_action(&[5.0, -5.0], &low, &high), Ok([1.0, -2.0]));
        assert_eq!(
            clamp_action(&[0.0], &low, &high),
            Err(EnvError::ActionDim { expected: 2, got: 1 })
        );
        assert!(matches!(
            clamp_action(&[0.0, f64::NAN], &low, &high),
            Err(EnvError::NonFiniteAction { index: 1, .. })
        ));
    }

    #[test]
    fn precision_reward_is_one_upright_and_zero_at_limit() {
        assert_eq!(precision_reward(0.0, 0.2), 1.0);
        assert!((precision_reward(-0.1, 0.2) - 0.5).abs() < 1e-15);
        assert_eq!(precision_reward(0.3, 0.2), 0.0);
    }

    #[test]
    fn make_env_applies_options() {
        let opts = EnvOptions {
            reward: RewardKind::Precision,
            unbounded_track: true,
            angle_limit: Some(0.1),
            max_steps: Some(3),
        };
        for kind in [EnvKind::CartPole, EnvKind::CartPole2d, EnvKind::InvertedPendulum] {
            let mut env = make_env(kind, &opts);
            env.reset(Some(1));
            let zero = vec![0.0; env.action_dim()];
            let steps: Vec<Step> = (0..3).map(|_| env.step(&zero).unwrap()).collect();
            assert!(!steps[1].truncated, "{kind:?}");
            assert!(steps[2].truncated || steps[2].terminated, "{kind:?}");
            // Precision reward is below 1 once the pole is off vertical.
            assert!(steps[0].reward < 1.0 && steps[0].reward > 0.0, "{kind:?}");
        }
    }
}
