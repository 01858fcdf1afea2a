//! Cart-pole in the plane: a spherical pendulum balanced on a cart that moves in x and y.
//!
//! Thesis 5.2.2 extends the cart-pole to two action dimensions, with one axis given twice
//! the force range of the other so that an adaptive action set has to adapt differently
//! per axis. Physical constants are CartPole-v1's (cart 1.0 kg, pole 0.1 kg, half-length
//! `l = 0.5` m, `g = 9.8`, 0.02 s per action), forces are `F_x ∈ [-10, 10]` N and
//! `F_y ∈ [-5, 5]` N, and the equations are integrated with one RK4 step per action.
//!
//! # Coordinates
//! Cart position `c = (x, y, 0)`. The pole's direction is the unit vector
//! `u(θ, φ) = (cos φ sin θ, sin φ, cos φ cos θ)`: θ tilts it towards +x (the 1-D cart-pole's
//! angle), then φ towards +y. Upright is `θ = φ = 0`; the chart is singular only at
//! `φ = ±π/2` (pole horizontal along y), far outside the balancing region. The state is
//! `(x, ẋ, y, ẏ, θ, θ̇, φ, φ̇)`.
//!
//! # Lagrangian
//! The pole is a uniform thin rod (as in the 1-D equations): mass `m`, centre of mass at
//! `c + l·u`, moment of inertia `I = m l²/3` about any axis through the centre of mass
//! perpendicular to the rod, none about the rod. Since `u̇ = ω × u`, the rod's rotational
//! energy is `½ I |u̇|²`, and
//!
//! ```text
//! T = ½ M |ċ|² + ½ m |ċ + l u̇|² + ½ I |u̇|²
//!   = ½ (M + m) |ċ|² + m l ċ·u̇ + ½ J |u̇|²,          J = m l² + I = (4/3) m l²
//! V = m g l u_z
//! ```
//!
//! Two identities make the Euler-Lagrange equations short. For the cart coordinates,
//! `d/dt ∂T/∂ċ = (M + m) c̈ + m l ü`. For an angle `q ∈ {θ, φ}`, if `T = ½|ṙ(q)|²` then
//! `d/dt ∂T/∂q̇ − ∂T/∂q = r̈·∂r/∂q`; applied to both the cross term and the rod term,
//!
//! ```text
//! (M + m) c̈_xy + m l ü_xy = F − b_c ċ_xy                        (2 equations)
//! u_q · (m l c̈ + J ü + m g l e_z) = −b_p (u_q·u̇)                  (q = θ, φ)
//! ```
//!
//! where the right side of the angle equations is the pivot's viscous friction (Rayleigh
//! dissipation `½ b_p |u̇|²`, zero by default) and `ü = u_θ θ̈ + u_φ φ̈ + a_v` with the
//! velocity terms `a_v = u_θθ θ̇² + 2 u_θφ θ̇φ̇ + u_φφ φ̇²`. The partial derivatives are
//!
//! ```text
//! u_θ  = ( cφ cθ, 0,   −cφ sθ)     u_φ  = (−sφ sθ, cφ, −sφ cθ)
//! u_θθ = (−cφ sθ, 0,   −cφ cθ)     u_θφ = (−sφ cθ, 0,   sφ sθ)     u_φφ = −u
//! ```
//!
//! with `|u_θ|² = cos²φ`, `|u_φ|² = 1`, `u_θ·u_φ = 0`. This is a linear system in
//! `(ẍ, ÿ, θ̈, φ̈)` with the symmetric positive-definite mass matrix
//!
//! ```text
//! [ M+m    0      m l cφ cθ   −m l sφ sθ ]
//! [ 0      M+m    0            m l cφ     ]
//! [ ·      ·      J cos²φ      0          ]
//! [ ·      ·      0            J          ]
//! ```
//!
//! solved by Cholesky at every RK4 stage. With `φ ≡ 0` the (x, θ) rows reduce exactly to
//! the 1-D cart-pole's equations, and with `θ ≡ 0` the (y, φ) rows do (tested).
//!
//! # Episode
//! Terminate when the pole's tilt from vertical, `acos(cos φ cos θ)`, exceeds 0.2 rad, or
//! the cart leaves the square `|x|, |y| ≤ 2.4` unless the track is unbounded; truncate
//! after 500 steps. Survival reward +1 per step, precision reward
//! `max(0, 1 − tilt/tilt_max)`. Resets draw every component uniformly in `[-0.05, 0.05]`.

use nalgebra::{Matrix4, SVector, Vector3, Vector4};

use super::{precision_reward, rk4_step, Env, EnvError, Episode, RewardKind, Step};

const STATE_NAMES: &[&str] = &["x", "x_dot", "y", "y_dot", "theta", "theta_dot", "phi", "phi_dot"];

type State = SVector<f64, 8>;

/// Physical constants.
#[derive(Debug, Clone, PartialEq)]
pub struct CartPole2dParams {
    pub gravity: f64,
    pub mass_cart: f64,
    pub mass_pole: f64,
    pub half_length: f64,
    /// Viscous friction of the cart on the plane (N·s/m).
    pub cart_friction: f64,
    /// Viscous friction at the pivot (N·m·s/rad).
    pub pivot_friction: f64,
}

impl Default for CartPole2dParams {
    fn default() -> Self {
        Self {
            gravity: 9.8,
            mass_cart: 1.0,
            mass_pole: 0.1,
            half_length: 0.5,
            cart_friction: 0.0,
            pivot_friction: 0.0,
        }
    }
}

impl CartPole2dParams {
    /// Moment of inertia about the pivot, `m l² + m l²/3`.
    fn pivot_inertia(&self) -> f64 {
        4.0 / 3.0 * self.mass_pole * self.half_length * self.half_length
    }

    /// State derivative under force `(fx, fy)`.
    pub fn deriv(&self, s: &State, fx: f64, fy: f64) -> State {
        let (x_dot, y_dot, theta, theta_dot, phi, phi_dot) = (s[1], s[3], s[4], s[5], s[6], s[7]);
        let (st, ct) = theta.sin_cos();
        let (sp, cp) = phi.sin_cos();
        let u = Vector3::new(cp * st, sp, cp * ct);
        let u_t = Vector3::new(cp * ct, 0.0, -cp * st);
        let u_p = Vector3::new(-sp * st, cp, -sp * ct);
        let u_tt = Vector3::new(-cp * st, 0.0, -cp * ct);
        let u_tp = Vector3::new(-sp * ct, 0.0, sp * st);
        let a_v = u_tt * (theta_dot * theta_dot) + u_tp * (2.0 * theta_dot * phi_dot)
            - u * (phi_dot * phi_dot);
        let u_dot = u_t * theta_dot + u_p * phi_dot;

        let total = self.mass_cart + self.mass_pole;
        let ml = self.mass_pole * self.half_length;
        let j = self.pivot_inertia();
        let mgl = ml * self.gravity;
        let mass = Matrix4::new(
            total,
            0.0,
            ml * u_t.x,
            ml * u_p.x,
            0.0,
            total,
            ml * u_t.y,
            ml * u_p.y,
            ml * u_t.x,
            ml * u_t.y,
            j * u_t.norm_squared(),
            j * u_t.dot(&u_p),
            ml * u_p.x,
            ml * u_p.y,
            j * u_p.dot(&u_t),
            j * u_p.norm_squared(),
        );
        let rhs = Vector4::new(
            fx - self.cart_friction * x_dot - ml * a_v.x,
            fy - self.cart_friction * y_dot - ml * a_v.y,
            -j * u_t.dot(&a_v) - mgl * u_t.z - self.pivot_friction * u_t.dot(&u_dot),
            -j * u_p.dot(&a_v) - mgl * u_p.z - self.pivot_friction * u_p.dot(&u_dot),
        );
        // Positive definite away from the chart singularity cos φ = 0; past it the state
        // is meaningless anyway, so NaNs (and termination) are the honest answer.
        let acc = mass.cholesky().map_or(Vector4::repeat(f64::NAN), |c| c.solve(&rhs));
        State::from([x_dot, acc[0], y_dot, acc[1], theta_dot, acc[2], phi_dot, acc[3]])
    }

    /// Kinetic plus potential energy of state `s`.
    pub fn energy(&self, s: &State) -> f64 {
        let (theta, theta_dot, phi, phi_dot) = (s[4], s[5], s[6], s[7]);
        let (st, ct) = theta.sin_cos();
        let (sp, cp) = phi.sin_cos();
        let u_dot = Vector3::new(cp * ct, 0.0, -cp * st) * theta_dot
            + Vector3::new(-sp * st, cp, -sp * ct) * phi_dot;
        let c_dot = Vector3::new(s[1], s[3], 0.0);
        let l = self.half_length;
        let inertia_com = self.mass_pole * l * l / 3.0;
        let kinetic = 0.5 * self.mass_cart * c_dot.norm_squared()
            + 0.5 * self.mass_pole * (c_dot + u_dot * l).norm_squared()
            + 0.5 * inertia_com * u_dot.norm_squared();
        kinetic + self.mass_pole * self.gravity * l * cp * ct
    }
}

/// The pole's tilt from vertical for angles `(θ, φ)`.
pub fn tilt(theta: f64, phi: f64) -> f64 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    // atan2 keeps precision near upright, where acos(cφ cθ) loses half the digits.
    let horizontal = ((cp * st).powi(2) + sp * sp).sqrt();
    horizontal.atan2(cp * ct)
}

/// Episode rules and action range.
#[derive(Debug, Clone, PartialEq)]
pub struct CartPole2dConfig {
    pub params: CartPole2dParams,
    /// Largest force magnitude on x (N).
    pub force_max_x: f64,
    /// Largest force magnitude on y (N): half of x's, per the thesis.
    pub force_max_y: f64,
    /// Seconds per action.
    pub tau: f64,
    /// RK4 steps per action.
    pub substeps: u32,
    pub tilt_threshold: f64,
    /// Termination half-width of the square track; `None` for unbounded.
    pub track_limit: Option<f64>,
    pub max_steps: Option<u32>,
    pub reward: RewardKind,
    pub reset_bound: f64,
}

impl Default for CartPole2dConfig {
    fn default() -> Self {
        Self {
            params: CartPole2dParams::default(),
            force_max_x: 10.0,
            force_max_y: 5.0,
            tau: 0.02,
            substeps: 1,
            tilt_threshold: 0.2,
            track_limit: Some(2.4),
            max_steps: Some(500),
            reward: RewardKind::Survival,
            reset_bound: 0.05,
        }
    }
}

/// The 2-D cart-pole environment.
#[derive(Debug)]
pub struct CartPole2d {
    cfg: CartPole2dConfig,
    episode: Episode<8, 2>,
}

impl CartPole2d {
    pub fn new(cfg: CartPole2dConfig) -> Self {
        let (fx, fy) = (cfg.force_max_x, cfg.force_max_y);
        Self { episode: Episode::new([-fx, -fy], [fx, fy], STATE_NAMES), cfg }
    }

    pub fn config(&self) -> &CartPole2dConfig {
        &self.cfg
    }

    pub fn energy(&self) -> f64 {
        self.cfg.params.energy(&self.episode.state)
    }
}

impl Env for CartPole2d {
    fn name(&self) -> &'static str {
        "cartpole2d"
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
        let [fx, fy] = self.episode.action(action)?;
        let h = self.cfg.tau / f64::from(self.cfg.substeps.max(1));
        let mut s = self.episode.state;
        for _ in 0..self.cfg.substeps.max(1) {
            s = rk4_step(&s, h, |s| self.cfg.params.deriv(s, fx, fy));
        }
        self.episode.state = s;
        let angle = tilt(s[4], s[6]);
        let off_track =
            self.cfg.track_limit.is_some_and(|lim| s[0].abs() > lim || s[2].abs() > lim);
        let terminated =
            !s.iter().all(|v| v.is_finite()) || angle > self.cfg.tilt_threshold || off_track;
        let reward = match self.cfg.reward {
            RewardKind::Survival => 1.0,
            RewardKind::Precision => precision_reward(angle, self.cfg.tilt_threshold),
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
        &[2.4, 2.0, 2.4, 2.0, 0.2, 2.0, 0.2, 2.0]
    }

    fn tilt(&self) -> f64 {
        tilt(self.episode.state[4], self.episode.state[6])
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.episode.set_state(state)
    }
}

#[cfg(test)]
mod tests {
    use super::super::cartpole;
    use super::*;

    fn free_env() -> CartPole2d {
        CartPole2d::new(CartPole2dConfig {
            track_limit: None,
            max_steps: None,
            ..CartPole2dConfig::default()
        })
    }

    #[test]
    fn planar_motion_in_x_reduces_to_cartpole() {
        let p = CartPole2dParams::default();
        for &(theta, theta_dot, force) in &[(0.1, -0.5, 3.0), (-0.7, 2.0, -10.0), (1.2, 0.3, 0.0)] {
            let s = State::from([0.3, 0.1, 0.0, 0.0, theta, theta_dot, 0.0, 0.0]);
            let d = p.deriv(&s, force, 0.0);
            let (xacc, thetaacc) = cartpole::accelerations(theta, theta_dot, force);
            assert!((d[1] - xacc).abs() < 1e-12, "ẍ {} vs {xacc}", d[1]);
            assert!((d[5] - thetaacc).abs() < 1e-12, "θ̈ {} vs {thetaacc}", d[5]);
            assert!(d[3].abs() < 1e-15 && d[7].abs() < 1e-15, "{d:?}");
        }
    }

    #[test]
    fn planar_motion_in_y_reduces_to_cartpole() {
        let p = CartPole2dParams::default();
        for &(phi, phi_dot, force) in &[(0.1, -0.5, 3.0), (-0.7, 2.0, -10.0)] {
            let s = State::from([0.0, 0.0, 0.3, 0.1, 0.0, 0.0, phi, phi_dot]);
            let d = p.deriv(&s, 0.0, force);
            let (yacc, phiacc) = cartpole::accelerations(phi, phi_dot, force);
            assert!((d[3] - yacc).abs() < 1e-12, "ÿ {} vs {yacc}", d[3]);
            assert!((d[7] - phiacc).abs() < 1e-12, "φ̈ {} vs {phiacc}", d[7]);
            assert!(d[1].abs() < 1e-15 && d[5].abs() < 1e-15, "{d:?}");
        }
    }

    #[test]
    fn conserves_energy_without_force_or_friction() {
        // A genuinely 3-D motion: tilted on both axes, spinning, cart drifting diagonally.
        // Falling from near upright and, separately, swinging below the pivot.
        for start in
            [[0.0, 0.3, 0.0, -0.2, 0.15, 0.5, 0.1, -0.4], [0.0, 0.1, 0.0, 0.2, 2.6, 0.0, 0.3, 1.0]]
        {
            let mut env = free_env();
            env.set_state(&start).unwrap();
            let e0 = env.energy();
            let mut worst: f64 = 0.0;
            for _ in 0..100 {
                env.step(&[0.0, 0.0]).unwrap();
                worst = worst.max((env.energy() - e0).abs());
            }
            let s = env.state();
            assert!(s.iter().all(|v| v.is_finite()), "{s:?}");
            // Moved far from where it started (the test would be vacuous otherwise).
            assert!((s[4] - start[4]).abs() + (s[6] - start[6]).abs() > 0.5, "{s:?}");
            assert!(worst < 1e-6, "energy drift {worst} from {e0}");
        }
    }

    #[test]
    fn conserves_momentum_in_the_plane() {
        // No horizontal external force: the total horizontal momentum is constant.
        let p = CartPole2dParams::default();
        let momentum = |s: &[f64]| {
            let (st, ct) = s[4].sin_cos();
            let (sp, cp) = s[6].sin_cos();
            let u_dot = Vector3::new(cp * ct, 0.0, -cp * st) * s[5]
                + Vector3::new(-sp * st, cp, -sp * ct) * s[7];
            let total = p.mass_cart + p.mass_pole;
            let ml = p.mass_pole * p.half_length;
            (total * s[1] + ml * u_dot.x, total * s[3] + ml * u_dot.y)
        };
        let mut env = free_env();
        env.set_state(&[0.0, 0.3, 0.0, -0.2, 0.15, 0.5, 0.1, -0.4]).unwrap();
        let m0 = momentum(&env.state());
        for _ in 0..50 {
            env.step(&[0.0, 0.0]).unwrap();
        }
        let m1 = momentum(&env.state());
        assert!((m1.0 - m0.0).abs() < 1e-6 && (m1.1 - m0.1).abs() < 1e-6, "{m0:?} {m1:?}");
    }

    #[test]
    fn friction_dissipates_energy() {
        let mut cfg =
            CartPole2dConfig { track_limit: None, max_steps: None, ..CartPole2dConfig::default() };
        cfg.params.cart_friction = 0.5;
        cfg.params.pivot_friction = 0.05;
        let mut env = CartPole2d::new(cfg);
        env.set_state(&[0.0, 0.1, 0.0, 0.2, 2.6, 0.0, 0.3, 1.0]).unwrap();
        let e0 = env.energy();
        for _ in 0..200 {
            env.step(&[0.0, 0.0]).unwrap();
        }
        assert!(env.energy() < e0 - 0.05, "{} vs {e0}", env.energy());
    }

    #[test]
    fn y_axis_has_half_the_force_range() {
        let env = CartPole2d::new(CartPole2dConfig::default());
        assert_eq!(env.action_low(), &[-10.0, -5.0]);
        assert_eq!(env.action_high(), &[10.0, 5.0]);
        let mut a = free_env();
        let mut b = free_env();
        a.set_state(&[0.0; 8]).unwrap();
        b.set_state(&[0.0; 8]).unwrap();
        assert_eq!(a.step(&[100.0, -100.0]).unwrap().obs, b.step(&[10.0, -5.0]).unwrap().obs);
    }

    #[test]
    fn tilt_combines_both_angles() {
        assert!((tilt(0.1, 0.0) - 0.1).abs() < 1e-15);
        assert!((tilt(0.0, -0.1) - 0.1).abs() < 1e-15);
        let t = tilt(0.15, 0.15);
        assert!((t - (0.15f64.cos() * 0.15f64.cos()).acos()).abs() < 1e-12);
        let mut env = CartPole2d::new(CartPole2dConfig::default());
        // Each angle alone is inside 0.2, together they are not.
        env.set_state(&[0.0, 0.0, 0.0, 0.0, 0.15, 0.0, 0.15, 0.0]).unwrap();
        assert!(env.step(&[0.0, 0.0]).unwrap().terminated);
    }

    #[test]
    fn rk4_step_pinned_against_independent_small_step_integration() {
        // One 0.02 s RK4 step agrees with 2000 explicit-Euler steps of 1e-5 s to the
        // Euler error (~1e-5 relative), which would catch any slip in the stage weights.
        let p = CartPole2dParams::default();
        let s0 = State::from([0.0, 0.3, 0.0, -0.2, 0.15, 0.5, 0.1, -0.4]);
        let rk = rk4_step(&s0, 0.02, |s| p.deriv(s, 4.0, -2.0));
        let mut e = s0;
        for _ in 0..2000 {
            e += p.deriv(&e, 4.0, -2.0) * 1e-5;
        }
        for i in 0..8 {
            assert!((rk[i] - e[i]).abs() < 1e-5, "component {i}: {} vs {}", rk[i], e[i]);
        }
    }
}
