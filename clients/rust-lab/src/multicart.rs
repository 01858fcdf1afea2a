//! n independent cart-poles on unbounded tracks, driven by one n-D action.
//!
//! The multi-dimensional task: component `i` of the action is the force on cart
//! `i`, and each cart-pole follows exactly the 1-D [`CartPole`] physics (gymnasium's
//! CartPole-v1, explicit Euler) on a track without bounds (`x_threshold: None`, the
//! option `--unbounded-track` sets for `cartpole`). Nothing couples the poles, so the
//! task isolates what the dimension of the action space costs: a 1-D agent trained on
//! `cartpole` solves each component, and a uniform grid of resolution `r` per axis
//! needs `r^n` points.
//!
//! State: the n 4-vectors `(x, ẋ, θ, θ̇)` concatenated (pole 0 first). The episode
//! terminates when any pole passes the angle limit (the first pole to fall ends it);
//! truncation at `max_steps` counts the composite's steps. The reward is the mean of the
//! poles' rewards. [`Env::tilt`] is the mean of the poles' `|θ_i|`. Resets: pole `i`
//! of `reset(Some(s))` is reset with seed `s·n + i`, so every pole starts from its own
//! seeded draw and runs repeat.

use adaspace_agent::env::cartpole::{CartPole, CartPoleConfig};
use adaspace_agent::env::{Env, EnvError, RewardKind, Step};

const NAMES_2: &[&str] =
    &["x0", "x_dot0", "theta0", "theta_dot0", "x1", "x_dot1", "theta1", "theta_dot1"];
const NAMES_3: &[&str] = &[
    "x0",
    "x_dot0",
    "theta0",
    "theta_dot0",
    "x1",
    "x_dot1",
    "theta1",
    "theta_dot1",
    "x2",
    "x_dot2",
    "theta2",
    "theta_dot2",
];
const SCALE_1: [f64; 4] = [2.4, 2.0, 0.2, 2.0];
const SCALE_2: &[f64] = &[2.4, 2.0, 0.2, 2.0, 2.4, 2.0, 0.2, 2.0];
const SCALE_3: &[f64] = &[2.4, 2.0, 0.2, 2.0, 2.4, 2.0, 0.2, 2.0, 2.4, 2.0, 0.2, 2.0];

/// Errors building a multi-cart-pole.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MultiCartError {
    #[error("the multi-cart-pole has 2 or 3 poles, not {0}")]
    Poles(usize),
}

/// Episode rules of the composite (each pole keeps the 1-D physics and angle limit).
#[derive(Debug, Clone, PartialEq)]
pub struct MultiCartConfig {
    pub poles: usize,
    /// Termination angle of every pole, radians.
    pub theta_threshold: f64,
    /// Truncation step count of the composite; `None` for no limit.
    pub max_steps: Option<u32>,
    pub reward: RewardKind,
}

impl Default for MultiCartConfig {
    fn default() -> Self {
        Self { poles: 2, theta_threshold: 0.2, max_steps: Some(500), reward: RewardKind::Survival }
    }
}

/// n unbounded-track cart-poles under one n-D force.
#[derive(Debug)]
pub struct MultiCartPole {
    cfg: MultiCartConfig,
    poles: Vec<CartPole>,
    low: Vec<f64>,
    high: Vec<f64>,
    steps: u32,
}

impl MultiCartPole {
    pub fn new(cfg: MultiCartConfig) -> Result<Self, MultiCartError> {
        if !(2..=3).contains(&cfg.poles) {
            return Err(MultiCartError::Poles(cfg.poles));
        }
        let one = Self::pole_config(&cfg);
        let poles: Vec<CartPole> = (0..cfg.poles).map(|_| CartPole::new(one.clone())).collect();
        let low = vec![-one.force_max; cfg.poles];
        let high = vec![one.force_max; cfg.poles];
        Ok(Self { cfg, poles, low, high, steps: 0 })
    }

    /// The 1-D cart-pole each component runs: unbounded track, no step limit of its own.
    pub fn pole_config(cfg: &MultiCartConfig) -> CartPoleConfig {
        CartPoleConfig {
            theta_threshold: cfg.theta_threshold,
            x_threshold: None,
            max_steps: None,
            reward: cfg.reward,
            ..CartPoleConfig::default()
        }
    }

    pub fn poles(&self) -> usize {
        self.poles.len()
    }

    /// Pole `i`'s state `(x, ẋ, θ, θ̇)`.
    pub fn pole_state(&self, i: usize) -> Vec<f64> {
        self.poles[i].state()
    }

    /// The 1-D observation scale of one pole (the 1-D agent's input normalisation).
    pub fn pole_observation_scale() -> &'static [f64; 4] {
        &SCALE_1
    }
}

impl Env for MultiCartPole {
    fn name(&self) -> &'static str {
        "multicart"
    }

    fn state_names(&self) -> &'static [&'static str] {
        if self.poles.len() == 2 {
            NAMES_2
        } else {
            NAMES_3
        }
    }

    fn action_low(&self) -> &[f64] {
        &self.low
    }

    fn action_high(&self) -> &[f64] {
        &self.high
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        let n = self.poles.len() as u64;
        for (i, p) in self.poles.iter_mut().enumerate() {
            p.reset(seed.map(|s| s.wrapping_mul(n).wrapping_add(i as u64)));
        }
        self.steps = 0;
        self.state()
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        let n = self.poles.len();
        if action.len() != n {
            return Err(EnvError::ActionDim { expected: n, got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        let mut reward = 0.0;
        let mut terminated = false;
        for (p, &a) in self.poles.iter_mut().zip(action) {
            let s = p.step(&[a])?;
            reward += s.reward;
            terminated |= s.terminated;
        }
        self.steps = self.steps.saturating_add(1);
        let truncated = !terminated && self.cfg.max_steps.is_some_and(|m| self.steps >= m);
        Ok(Step { obs: self.state(), reward: reward / n as f64, terminated, truncated })
    }

    fn state(&self) -> Vec<f64> {
        self.poles.iter().flat_map(|p| p.state()).collect()
    }

    fn max_steps(&self) -> Option<u32> {
        self.cfg.max_steps
    }

    fn observation_scale(&self) -> &'static [f64] {
        if self.poles.len() == 2 {
            SCALE_2
        } else {
            SCALE_3
        }
    }

    fn tilt(&self) -> f64 {
        self.poles.iter().map(|p| p.tilt()).sum::<f64>() / self.poles.len() as f64
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        let n = self.poles.len();
        if state.len() != 4 * n {
            return Err(EnvError::StateDim {
                expected: 4 * n,
                got: state.len(),
                names: self.state_names().join(","),
            });
        }
        for (p, s) in self.poles.iter_mut().zip(state.chunks(4)) {
            p.set_state(s)?;
        }
        self.steps = 0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn cfg(poles: usize) -> MultiCartConfig {
        MultiCartConfig { poles, max_steps: None, ..MultiCartConfig::default() }
    }

    #[test]
    fn each_component_is_a_one_d_cartpole_bit_for_bit() {
        for n in [2, 3] {
            let mut multi = MultiCartPole::new(cfg(n)).unwrap();
            let start = multi.reset(Some(11));
            let mut singles: Vec<CartPole> = (0..n)
                .map(|i| {
                    let mut c = CartPole::new(MultiCartPole::pole_config(&cfg(n)));
                    c.set_state(&start[4 * i..4 * i + 4]).unwrap();
                    c
                })
                .collect();
            let mut rng = StdRng::seed_from_u64(3);
            for _ in 0..300 {
                // Random forces, some beyond the bounds (clamped alike in both).
                let a: Vec<f64> = (0..n).map(|_| rng.random_range(-12.0..12.0)).collect();
                let m = multi.step(&a).unwrap();
                for (i, c) in singles.iter_mut().enumerate() {
                    let s = c.step(&[a[i]]).unwrap();
                    assert_eq!(s.obs, m.obs[4 * i..4 * i + 4].to_vec(), "n {n} pole {i}");
                    assert_eq!(s.obs, multi.pole_state(i));
                }
            }
        }
    }

    #[test]
    fn episode_ends_exactly_when_the_first_pole_falls() {
        let mut multi = MultiCartPole::new(cfg(3)).unwrap();
        // Pole 1 leans and falls under zero force; poles 0 and 2 stay upright.
        multi.set_state(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.15, 0.5, 3.0, 0.0, 0.0, 0.0]).unwrap();
        let mut single = CartPole::new(MultiCartPole::pole_config(&cfg(3)));
        single.set_state(&[0.0, 0.0, 0.15, 0.5]).unwrap();
        let mut fell_at = None;
        for t in 0..200 {
            let s = multi.step(&[0.0, 0.0, 0.0]).unwrap();
            let one = single.step(&[0.0]).unwrap();
            assert_eq!(s.terminated, one.terminated, "step {t}");
            if s.terminated {
                fell_at = Some(t);
                break;
            }
        }
        let t = fell_at.expect("pole 1 must fall");
        assert!(t > 0, "not at the first step: the pole starts inside the limit");
        assert!(multi.pole_state(1)[2].abs() > 0.2);
        assert!(multi.pole_state(0)[2].abs() < 0.2 && multi.pole_state(2)[2].abs() < 0.2);
        // The track is unbounded: a cart far out does not end the episode.
        assert!(multi.pole_state(2)[0] > 2.4);
    }

    #[test]
    fn truncation_reward_and_checks() {
        let mut multi = MultiCartPole::new(MultiCartConfig {
            poles: 2,
            max_steps: Some(2),
            reward: RewardKind::Precision,
            ..MultiCartConfig::default()
        })
        .unwrap();
        multi.set_state(&[0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
        let s = multi.step(&[0.0, 0.0]).unwrap();
        // Pole 0 at θ = 0.1 earns 0.5, pole 1 upright earns 1: the mean is 0.75.
        assert!((s.reward - 0.75).abs() < 1e-12, "{}", s.reward);
        assert!((multi.tilt() - 0.05).abs() < 1e-12);
        assert!(!s.truncated);
        assert!(multi.step(&[0.0, 0.0]).unwrap().truncated);
        assert_eq!(multi.step(&[0.0]), Err(EnvError::ActionDim { expected: 2, got: 1 }));
        assert_eq!(MultiCartPole::new(cfg(4)).unwrap_err(), MultiCartError::Poles(4));
        let a = multi.reset(Some(5));
        assert_eq!(a, multi.reset(Some(5)));
        assert_ne!(a[0..4], a[4..8]);
    }
}
