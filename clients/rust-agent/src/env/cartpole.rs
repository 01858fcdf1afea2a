//! Cart-pole with gymnasium's CartPole-v1 physics and a continuous force.
//!
//! The state is `(x, ẋ, θ, θ̇)` (metres, m/s, radians from upright, positive leaning
//! towards +x, rad/s). Constants are CartPole-v1's: `g = 9.8`, cart mass `m_c = 1.0`,
//! pole mass `m_p = 0.1`, pole half-length `l = 0.5`, `τ = 0.02` s, all in `f64`.
//! With `M = m_p + m_c` and a force `F` (the action, clamped to `[-10, 10]` N) one step is,
//! exactly as gymnasium's `step` evaluates it (same operations, same order, so the
//! results agree bit for bit up to the platform's `sin`/`cos`):
//!
//! ```text
//! temp  = (F + (m_p·l)·θ̇²·sin θ) / M
//! θ̈     = (g·sin θ − cos θ·temp) / (l·(4/3 − m_p·cos²θ / M))
//! ẍ     = temp − (m_p·l)·θ̈·cos θ / M
//! x'  = x + τ·ẋ        ẋ' = ẋ + τ·ẍ          (explicit Euler: every update uses
//! θ'  = θ + τ·θ̇        θ̇' = θ̇ + τ·θ̈           the old state, "euler" integrator)
//! ```
//!
//! These are the frictionless equations of a uniform rod of length `2l` on a cart
//! (Florian, "Correct equations for the dynamics of the cart-pole system", 2007).
//!
//! Episode rules (options from thesis 5.2.2): terminate when `|θ| > θ_max` (0.2 rad by
//! default; gymnasium's is 12° ≈ 0.2094) or, unless the track is unbounded,
//! `|x| > 2.4`; truncate after `max_steps` (500, CartPole-v1's limit). The survival
//! reward is gymnasium's +1 per step including the terminating one; the precision reward
//! is `max(0, 1 − |θ|/θ_max)`. Resets draw every component uniformly in `[-0.05, 0.05]`.

use nalgebra::Vector4;

use super::{precision_reward, Env, EnvError, Episode, RewardKind, Step};

pub const GRAVITY: f64 = 9.8;
pub const MASS_CART: f64 = 1.0;
pub const MASS_POLE: f64 = 0.1;
pub const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length (gymnasium calls it `length`).
pub const HALF_LENGTH: f64 = 0.5;
pub const POLEMASS_LENGTH: f64 = MASS_POLE * HALF_LENGTH;
pub const TAU: f64 = 0.02;

const STATE_NAMES: &[&str] = &["x", "x_dot", "theta", "theta_dot"];

/// Episode rules and action range.
#[derive(Debug, Clone, PartialEq)]
pub struct CartPoleConfig {
    /// Largest force magnitude in newtons; actions are clamped to `[-force_max, force_max]`.
    pub force_max: f64,
    /// Termination angle in radians.
    pub theta_threshold: f64,
    /// Termination distance of the cart from the centre; `None` for an unbounded track.
    pub x_threshold: Option<f64>,
    /// Truncation step count; `None` for no limit.
    pub max_steps: Option<u32>,
    pub reward: RewardKind,
    /// Half-width of the uniform reset distribution of every state component.
    pub reset_bound: f64,
}

impl Default for CartPoleConfig {
    fn default() -> Self {
        Self {
            force_max: 10.0,
            theta_threshold: 0.2,
            x_threshold: Some(2.4),
            max_steps: Some(500),
            reward: RewardKind::Survival,
            reset_bound: 0.05,
        }
    }
}

/// The 1-D cart-pole environment.
#[derive(Debug)]
pub struct CartPole {
    cfg: CartPoleConfig,
    episode: Episode<4, 1>,
}

impl CartPole {
    pub fn new(cfg: CartPoleConfig) -> Self {
        Self { episode: Episode::new([-cfg.force_max], [cfg.force_max], STATE_NAMES), cfg }
    }

    pub fn config(&self) -> &CartPoleConfig {
        &self.cfg
    }
}

/// Accelerations `(ẍ, θ̈)` under `force`, in gymnasium's order of operations.
pub fn accelerations(theta: f64, theta_dot: f64, force: f64) -> (f64, f64) {
    let costheta = theta.cos();
    let sintheta = theta.sin();
    let temp = (force + POLEMASS_LENGTH * theta_dot.powi(2) * sintheta) / TOTAL_MASS;
    let thetaacc = (GRAVITY * sintheta - costheta * temp)
        / (HALF_LENGTH * (4.0 / 3.0 - MASS_POLE * costheta.powi(2) / TOTAL_MASS));
    let xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
    (xacc, thetaacc)
}

/// One explicit-Euler step of `τ` seconds from `s = (x, ẋ, θ, θ̇)` under `force` (not clamped).
pub fn euler_step(s: &Vector4<f64>, force: f64) -> Vector4<f64> {
    let (x, x_dot, theta, theta_dot) = (s[0], s[1], s[2], s[3]);
    let (xacc, thetaacc) = accelerations(theta, theta_dot, force);
    Vector4::new(
        x + TAU * x_dot,
        x_dot + TAU * xacc,
        theta + TAU * theta_dot,
        theta_dot + TAU * thetaacc,
    )
}

impl Env for CartPole {
    fn name(&self) -> &'static str {
        "cartpole"
    }

    fn state_names(&self) -> &'static [&'static str] {
        STATE_NAMES
    }

    fn action_low(&self) -> &[f64] {
        self.episode.action_low()
    }

    fn action_high(&self) -> &[f64] {
        self.episode.action_high()
    }

    fn reset(&mut self, seed: Option<u64>) -> Vec<f64> {
        self.episode.reset(seed, self.cfg.reset_bound)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        let [force] = self.episode.action(action)?;
        let s = euler_step(&self.episode.state, force);
        self.episode.state = s;
        let (x, theta) = (s[0], s[2]);
        let off_track = self.cfg.x_threshold.is_some_and(|lim| x.abs() > lim);
        let terminated =
            !s.iter().all(|v| v.is_finite()) || theta.abs() > self.cfg.theta_threshold || off_track;
        let reward = match self.cfg.reward {
            RewardKind::Survival => 1.0,
            RewardKind::Precision => precision_reward(theta, self.cfg.theta_threshold),
        };
        Ok(self.episode.finish(reward, terminated, self.cfg.max_steps))
    }

    fn state(&self) -> Vec<f64> {
        self.episode.state()
    }

    fn max_steps(&self) -> Option<u32> {
        self.cfg.max_steps
    }

    fn observation_scale(&self) -> &'static [f64] {
        &[2.4, 2.0, 0.2, 2.0]
    }

    fn tilt(&self) -> f64 {
        self.episode.state[2].abs()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.episode.set_state(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Run `forces` from `start` and return every state after the first.
    fn rollout(start: [f64; 4], forces: &[f64]) -> Vec<Vec<f64>> {
        let mut env = CartPole::new(CartPoleConfig {
            x_threshold: None,
            max_steps: None,
            ..CartPoleConfig::default()
        });
        env.set_state(&start).unwrap();
        forces.iter().map(|&f| env.step(&[f]).unwrap().obs).collect()
    }

    fn assert_close(got: &[f64], want: &[f64], tol: f64) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= tol * w.abs().max(1e-300),
                "component {i}: got {g:e}, want {w:e}"
            );
        }
    }

    #[test]
    fn first_step_matches_hand_computation() {
        // From rest, upright, F = 10 N: sin 0 = 0, cos 0 = 1, so by hand
        //   temp = 10/1.1, θ̈ = −temp / (0.5·(4/3 − 0.1/1.1)), ẍ = temp − 0.05·θ̈/1.1,
        // and one Euler step moves only the velocities.
        let temp = 10.0 / 1.1;
        let thetaacc = -temp / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
        let xacc = temp - 0.05 * thetaacc / 1.1;
        let got = rollout([0.0; 4], &[10.0]);
        assert_close(&got[0], &[0.0, 0.02 * xacc, 0.0, 0.02 * thetaacc], 1e-15);
        // In exact arithmetic: 4/3 − 1/11 = 41/33, so θ̈ = −(100/11)/(41/66) = −600/41 and
        // ẍ = 100/11 + (1/20)(600/41)/(11/10) = 4400/451.
        assert!((thetaacc + 600.0 / 41.0).abs() < 1e-12, "{thetaacc}");
        assert!((xacc - 4400.0 / 451.0).abs() < 1e-12, "{xacc}");
    }

    #[test]
    fn trajectory_matches_gymnasium() {
        // Produced by tools/gym_reference.py with gymnasium 1.4.0's CartPoleEnv (its own
        // step(), force_mag set to each force, state as Python floats), printed with repr.
        let forces = [3.5, -10.0, 7.25, 0.0, -2.5];
        let want: [[f64; 4]; 5] = [
            [0.0112, 0.12857639674067553, -0.0246, -0.3387236308855859],
            [
                0.01377152793481351,
                -0.06618702774135898,
                -0.031374472617711716,
                -0.05389855754242684,
            ],
            [0.01244778737998633, 0.07571574125840116, -0.032452443768560255, -0.27587053906366665],
            [0.013962102205154354, 0.07617838533410382, -0.037969854549833586, -0.2861034836314441],
            [0.01548566991183643, 0.027943971931725195, -0.043691924222462465, -0.224964467380832],
        ];
        let got = rollout([0.01, 0.06, -0.02, -0.23], &forces);
        for (g, w) in got.iter().zip(&want) {
            // Identical operations in f64: only libm's sin/cos could differ, by an ulp.
            assert_close(g, w, 1e-14);
        }
    }

    #[test]
    fn force_is_clamped_to_ten_newtons() {
        let a = rollout([0.0, 0.0, 0.05, 0.0], &[1e6]);
        let b = rollout([0.0, 0.0, 0.05, 0.0], &[10.0]);
        assert_eq!(a, b);
    }

    #[test]
    fn terminates_past_angle_limit_and_track_end() {
        let mut env = CartPole::new(CartPoleConfig::default());
        env.set_state(&[0.0, 0.0, 0.199, 2.0]).unwrap();
        let s = env.step(&[0.0]).unwrap();
        assert!(s.terminated, "θ = {}", s.obs[2]);
        assert_eq!(s.reward, 1.0);

        env.set_state(&[2.399, 1.0, 0.0, 0.0]).unwrap();
        assert!(env.step(&[0.0]).unwrap().terminated);

        let mut free =
            CartPole::new(CartPoleConfig { x_threshold: None, ..CartPoleConfig::default() });
        free.set_state(&[2.399, 1.0, 0.0, 0.0]).unwrap();
        assert!(!free.step(&[0.0]).unwrap().terminated);
    }

    #[test]
    fn truncates_at_step_limit() {
        let mut env =
            CartPole::new(CartPoleConfig { max_steps: Some(2), ..CartPoleConfig::default() });
        env.set_state(&[0.0; 4]).unwrap();
        assert!(!env.step(&[0.0]).unwrap().truncated);
        assert!(env.step(&[0.0]).unwrap().truncated);
    }

    #[test]
    fn reset_is_seeded_and_bounded() {
        let mut a = CartPole::new(CartPoleConfig::default());
        let mut b = CartPole::new(CartPoleConfig::default());
        let sa = a.reset(Some(7));
        assert_eq!(sa, b.reset(Some(7)));
        assert_ne!(sa, a.reset(None));
        assert!(sa.iter().all(|v| v.abs() <= 0.05));
    }

    #[test]
    fn precision_reward_tracks_angle() {
        let mut env = CartPole::new(CartPoleConfig {
            reward: RewardKind::Precision,
            ..CartPoleConfig::default()
        });
        env.set_state(&[0.0, 0.0, 0.1, 0.0]).unwrap();
        let s = env.step(&[0.0]).unwrap();
        // θ is unchanged by the first Euler step when θ̇ = 0.
        assert!((s.reward - 0.5).abs() < 1e-12, "{}", s.reward);
    }
}
