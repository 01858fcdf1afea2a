//! Inverted pendulum on a cart: a rigid-body model of MuJoCo's InvertedPendulum-v5.
//!
//! # The model, read off `inverted_pendulum.xml`
//! - `inertiafromgeom="true"` and no explicit masses, so every body gets the mass and
//!   inertia of its geoms at MuJoCo's default density of 1000 kg/m³.
//! - Cart: a capsule of radius 0.1 and half-length 0.1 on a `slide` joint along x with
//!   range ±1 m. Capsule volume is `π(r²h + 4r³/3)` with `h` the cylinder length, so
//!   `m_c = 1000·π·(0.01·0.2 + 4·0.001/3) = 10.4720 kg`. The cart only translates, so its
//!   inertia never enters.
//! - Pole: a capsule of radius 0.049 from `(0,0,0)` to `(0.001, 0, 0.6)` on a `hinge`
//!   about y at the cart's origin (range ±90°). Its length is `L = √(0.001² + 0.6²)`,
//!   `m_p = 1000·π·(0.049²·L + 4·0.049³/3) = 5.01859 kg`, its centre of mass is the
//!   midpoint, at distance `l = L/2` from the hinge and tilted by `φ₀ = atan2(0.001, 0.6)`
//!   (1.67 mrad) from vertical, towards +x; that tiny tilt is kept, because it makes
//!   upright slightly unstable to the right exactly as in MuJoCo. Its moment of inertia
//!   about the y axis through the centre of mass is MuJoCo's solid-capsule formula
//!   (cylinder plus two hemispheres shifted to the ends):
//!   `I = m_cyl(3r² + L²)/12 + m_sph(2r²/5 + L(3r + 2L)/8)`, with the mass split by
//!   volume, `m_sph = m_p·4r/(4r + 3L)`; `I = 0.188750 kg·m²`. The y axis is a principal
//!   axis whatever the tilt in the xz-plane, so no products of inertia appear.
//! - Every joint has `damping="1"` (viscous, N·s/m and N·m·s/rad), no armature, no
//!   friction loss; geoms have `contype="0"`, so there are no contacts.
//! - The actuator is a motor on the slider with `gear="100"` and `ctrlrange="-3 3"`:
//!   force `F = 100·u`, `u` clamped to [-3, 3].
//! - `gravity="0 0 -9.81"`, `integrator="RK4"`, `timestep="0.02"`; gymnasium's
//!   InvertedPendulum-v5 steps `frame_skip = 2` times per action, so one action lasts
//!   0.04 s. Both numbers are configurable.
//!
//! The state is MuJoCo's observation order `(x, θ, ẋ, θ̇)` with θ the hinge angle
//! (positive tilts the pole's top towards +x).
//!
//! # Equations (Lagrangian)
//! With `ψ = θ + φ₀`, the pole's centre of mass is at `(x + l sin ψ, l cos ψ)`, so
//!
//! ```text
//! T = ½(m_c + m_p)ẋ² + m_p·l·cos ψ·ẋθ̇ + ½(I + m_p l²)θ̇²,     V = m_p·g·l·cos ψ
//!
//! [ m_c + m_p       m_p l cos ψ ] [ẍ]   [ F − b_x ẋ + m_p l sin ψ · θ̇² ]
//! [ m_p l cos ψ     I + m_p l²  ] [θ̈] = [ m_p g l sin ψ − b_θ θ̇       ]
//! ```
//!
//! # Joint limits
//! MuJoCo enforces the slider and hinge ranges as soft unilateral constraints. They are
//! reproduced here the way MuJoCo's solver resolves a single constraint: for an active
//! limit with signed distance `r < 0`, Jacobian `J` (±1 on one coordinate) and
//! unconstrained acceleration `a₀`, the constraint force `f ≥ 0` makes
//! `J q̈ = (1 − d)·J a₀ + d·a_ref` with `a_ref = −B·J q̇ − K·d·r`, `B = 2/(d_max·t_c)`,
//! `K = 1/(d_max²·t_c²)`, the default `solref = (0.02, 1)` with MuJoCo's safety floor
//! `t_c = max(0.02, 2·timestep)`, and the impedance `d(r)` of the default
//! `solimp = (0.9, 0.95, 0.001, 0.5, 2)`. MuJoCo scales its regulariser by the inverse
//! inertia at the reference pose (`dof_invweight0`) rather than the current one; that is
//! done here too. Two limits active at once are solved jointly by projected
//! Gauss-Seidel. Against MuJoCo 3 itself (tools/gym_reference.py) trajectories agree to
//! ~1e-12 inside the range and to ~1e-7 through hits on the rail ends and the hinge stops.
//!
//! # Episode
//! Terminate when `|θ| > 0.2` (configurable) or the state is not finite; truncate after
//! 1000 steps; survival reward is v5's `1` per non-terminal step (`0` on the terminal
//! one); the precision reward of thesis 5.2.1 is `max(0, 1 − |θ|/θ_max)`. Resets add
//! `U[-0.01, 0.01]` to every component of the zero state, as v5 does.

use nalgebra::{Matrix2, Vector2, Vector4};

use super::{precision_reward, rk4_step, Env, EnvError, Episode, RewardKind, Step};

const STATE_NAMES: &[&str] = &["x", "theta", "x_dot", "theta_dot"];

/// MuJoCo's default material density (kg/m³), which sets every mass in the model.
const DENSITY: f64 = 1000.0;

/// Physical parameters of the cart-pole, as MuJoCo compiles them from the MJCF.
#[derive(Debug, Clone, PartialEq)]
pub struct PendulumParams {
    pub mass_cart: f64,
    pub mass_pole: f64,
    /// Hinge to the pole's centre of mass.
    pub com_distance: f64,
    /// Tilt of the centre of mass from the hinge's zero (from the 0.001 m `fromto` offset).
    pub com_angle: f64,
    /// Pole inertia about the hinge-parallel axis through its centre of mass.
    pub inertia_com: f64,
    pub gravity: f64,
    pub damping_slider: f64,
    pub damping_hinge: f64,
    pub gear: f64,
    pub slider_range: f64,
    pub hinge_range: f64,
}

/// Mass of a solid capsule of `radius` and cylinder length `height` at `DENSITY`.
fn capsule_mass(radius: f64, height: f64) -> f64 {
    DENSITY * std::f64::consts::PI * (radius * radius * height + 4.0 * radius.powi(3) / 3.0)
}

/// MuJoCo's inertia of a solid capsule about an axis through its centre, perpendicular
/// to its own axis.
fn capsule_inertia_perp(mass: f64, radius: f64, height: f64) -> f64 {
    let sphere_mass = mass * 4.0 * radius / (4.0 * radius + 3.0 * height);
    let cylinder_mass = mass - sphere_mass;
    cylinder_mass * (3.0 * radius * radius + height * height) / 12.0
        + 2.0 * sphere_mass * radius * radius / 5.0
        + sphere_mass * height * (3.0 * radius + 2.0 * height) / 8.0
}

impl PendulumParams {
    /// The parameters of gymnasium's `inverted_pendulum.xml` (see the module doc).
    pub fn mujoco() -> Self {
        let mass_cart = capsule_mass(0.1, 0.2);
        let (dx, dz, radius) = (0.001_f64, 0.6_f64, 0.049);
        let length = (dx * dx + dz * dz).sqrt();
        let mass_pole = capsule_mass(radius, length);
        Self {
            mass_cart,
            mass_pole,
            com_distance: length / 2.0,
            com_angle: dx.atan2(dz),
            inertia_com: capsule_inertia_perp(mass_pole, radius, length),
            gravity: 9.81,
            damping_slider: 1.0,
            damping_hinge: 1.0,
            gear: 100.0,
            slider_range: 1.0,
            hinge_range: std::f64::consts::FRAC_PI_2,
        }
    }

    fn mass_matrix(&self, theta: f64) -> Matrix2<f64> {
        let ml = self.mass_pole * self.com_distance;
        let c = ml * (theta + self.com_angle).cos();
        Matrix2::new(
            self.mass_cart + self.mass_pole,
            c,
            c,
            self.inertia_com + ml * self.com_distance,
        )
    }
}

/// Episode rules and integration settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PendulumConfig {
    pub params: PendulumParams,
    /// RK4 step in seconds (MuJoCo's `timestep`).
    pub timestep: f64,
    /// RK4 steps per action (gymnasium's `frame_skip`).
    pub frame_skip: u32,
    pub theta_threshold: f64,
    pub max_steps: Option<u32>,
    pub reward: RewardKind,
    pub reset_noise: f64,
}

impl Default for PendulumConfig {
    fn default() -> Self {
        Self {
            params: PendulumParams::mujoco(),
            timestep: 0.02,
            frame_skip: 2,
            theta_threshold: 0.2,
            max_steps: Some(1000),
            reward: RewardKind::Survival,
            reset_noise: 0.01,
        }
    }
}

/// MuJoCo's default limit constraint parameters (`solref`, `solimp`).
const SOLREF_TIMECONST: f64 = 0.02;
const SOLIMP: [f64; 5] = [0.9, 0.95, 0.001, 0.5, 2.0];

/// MuJoCo's impedance `d(r)` for a constraint violated by `|r|`.
fn impedance(r: f64) -> f64 {
    let [dmin, dmax, width, mid, power] = SOLIMP;
    let x = (r.abs() / width).min(1.0);
    let y = if x >= 1.0 {
        1.0
    } else if x <= mid {
        x.powf(power) / mid.powf(power - 1.0)
    } else {
        1.0 - (1.0 - x).powf(power) / (1.0 - mid).powf(power - 1.0)
    };
    dmin + y * (dmax - dmin)
}

/// Right-hand side of the first-order system for state `(x, θ, ẋ, θ̇)` under `force`.
#[derive(Debug, Clone)]
struct Dynamics {
    p: PendulumParams,
    /// `diag(M⁻¹)` at θ = 0, MuJoCo's `dof_invweight0`, used to scale the regulariser.
    invweight0: [f64; 2],
    timeconst: f64,
}

impl Dynamics {
    fn new(p: PendulumParams, timestep: f64) -> Self {
        let minv0 = p.mass_matrix(0.0).try_inverse().expect("the mass matrix is positive definite");
        Self {
            p,
            invweight0: [minv0[(0, 0)], minv0[(1, 1)]],
            timeconst: SOLREF_TIMECONST.max(2.0 * timestep),
        }
    }

    fn deriv(&self, s: &Vector4<f64>, force: f64) -> Vector4<f64> {
        let p = &self.p;
        let (x, theta, x_dot, theta_dot) = (s[0], s[1], s[2], s[3]);
        let psi = theta + p.com_angle;
        let ml = p.mass_pole * p.com_distance;
        let m = p.mass_matrix(theta);
        let rhs = Vector2::new(
            force - p.damping_slider * x_dot + ml * psi.sin() * theta_dot * theta_dot,
            ml * p.gravity * psi.sin() - p.damping_hinge * theta_dot,
        );
        // 2x2 and symmetric positive definite: the closed-form inverse is exact enough.
        let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(0, 1)];
        let minv = Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det;
        let mut acc = minv * rhs;
        self.apply_limits(&minv, &mut acc, [x, theta], [x_dot, theta_dot]);
        Vector4::new(x_dot, theta_dot, acc[0], acc[1])
    }

    /// Add the soft joint-limit forces, MuJoCo style (see the module doc).
    fn apply_limits(&self, minv: &Matrix2<f64>, acc: &mut Vector2<f64>, q: [f64; 2], v: [f64; 2]) {
        let ranges = [self.p.slider_range, self.p.hinge_range];
        // (dof, Jacobian sign, reference acceleration, regulariser) per active limit.
        let mut active: [(usize, f64, f64, f64); 2] = [(0, 0.0, 0.0, 0.0); 2];
        let mut n = 0;
        for dof in 0..2 {
            let (sign, r) = if q[dof] > ranges[dof] {
                (-1.0, ranges[dof] - q[dof])
            } else if q[dof] < -ranges[dof] {
                (1.0, q[dof] + ranges[dof])
            } else {
                continue;
            };
            let d = impedance(r);
            let dmax = SOLIMP[1];
            let b = 2.0 / (dmax * self.timeconst);
            let k = 1.0 / (dmax * dmax * self.timeconst * self.timeconst);
            let aref = -b * sign * v[dof] - k * d * r;
            let reg = (1.0 - d) / d * self.invweight0[dof];
            active[n] = (dof, sign, aref, reg);
            n += 1;
        }
        if n == 0 {
            return;
        }
        let mut f = [0.0; 2];
        // One constraint converges in one sweep; two coupled ones in a few dozen.
        let sweeps = if n == 1 { 1 } else { 50 };
        for _ in 0..sweeps {
            for i in 0..n {
                let (dof, sign, aref, reg) = active[i];
                // Constraint-space acceleration with the current forces.
                let mut a = sign * acc[dof];
                for (j, &(dj, sj, _, _)) in active[..n].iter().enumerate() {
                    a += sign * minv[(dof, dj)] * sj * f[j];
                }
                let aii = minv[(dof, dof)];
                let fi = (f[i] + (aref - a - reg * f[i]) / (aii + reg)).max(0.0);
                f[i] = fi;
            }
        }
        for (j, &(dj, sj, _, _)) in active[..n].iter().enumerate() {
            acc[0] += minv[(0, dj)] * sj * f[j];
            acc[1] += minv[(1, dj)] * sj * f[j];
        }
    }
}

/// The inverted-pendulum environment.
#[derive(Debug)]
pub struct InvertedPendulum {
    cfg: PendulumConfig,
    dynamics: Dynamics,
    episode: Episode<4, 1>,
}

impl InvertedPendulum {
    pub fn new(cfg: PendulumConfig) -> Self {
        Self {
            dynamics: Dynamics::new(cfg.params.clone(), cfg.timestep),
            episode: Episode::new([-3.0], [3.0], STATE_NAMES),
            cfg,
        }
    }

    pub fn config(&self) -> &PendulumConfig {
        &self.cfg
    }

    /// Total mechanical energy (kinetic plus gravitational potential), for tests.
    pub fn energy(&self) -> f64 {
        let p = &self.cfg.params;
        let s = &self.episode.state;
        let (theta, x_dot, theta_dot) = (s[1], s[2], s[3]);
        let v = Vector2::new(x_dot, theta_dot);
        let kinetic = 0.5 * v.dot(&(p.mass_matrix(theta) * v));
        kinetic + p.mass_pole * p.gravity * p.com_distance * (theta + p.com_angle).cos()
    }
}

impl Env for InvertedPendulum {
    fn name(&self) -> &'static str {
        "pendulum"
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
        self.episode.reset(seed, self.cfg.reset_noise)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        let [u] = self.episode.action(action)?;
        let force = self.cfg.params.gear * u;
        let mut s = self.episode.state;
        for _ in 0..self.cfg.frame_skip {
            s = rk4_step(&s, self.cfg.timestep, |s| self.dynamics.deriv(s, force));
        }
        self.episode.state = s;
        let theta = s[1];
        let terminated = !s.iter().all(|v| v.is_finite()) || theta.abs() > self.cfg.theta_threshold;
        let reward = match (self.cfg.reward, terminated) {
            (_, true) => 0.0,
            (RewardKind::Survival, false) => 1.0,
            (RewardKind::Precision, false) => precision_reward(theta, self.cfg.theta_threshold),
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
        &[1.0, 0.2, 2.0, 2.0]
    }

    fn tilt(&self) -> f64 {
        self.episode.state[1].abs()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        self.episode.set_state(state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rollout(env: &mut InvertedPendulum, start: [f64; 4], actions: &[f64]) -> Vec<Vec<f64>> {
        env.set_state(&start).unwrap();
        actions.iter().map(|&a| env.step(&[a]).unwrap().obs).collect()
    }

    #[test]
    fn parameters_match_mujoco_compiler() {
        // body_mass and body_inertia as MuJoCo 3 compiles gymnasium's
        // inverted_pendulum.xml (tools/gym_reference.py prints them).
        let p = PendulumParams::mujoco();
        assert!((p.mass_cart - 10.47197551196598).abs() < 1e-12, "{}", p.mass_cart);
        assert!((p.mass_pole - 5.018591641363306).abs() < 1e-12, "{}", p.mass_pole);
        assert!((p.inertia_com - 0.1887497668730885).abs() < 1e-12, "{}", p.inertia_com);
        // body_ipos of the pole: (0.0005, 0, 0.3).
        let (cx, cz) = (p.com_distance * p.com_angle.sin(), p.com_distance * p.com_angle.cos());
        assert!((cx - 0.0005).abs() < 1e-15 && (cz - 0.3).abs() < 1e-15, "{cx} {cz}");
    }

    #[test]
    fn trajectory_inside_limits_matches_mujoco() {
        // MuJoCo 3.x, gymnasium's model, ctrl set then mj_step twice per action
        // (tools/gym_reference.py, case "free"). Same equations, same RK4: agreement
        // to rounding, far tighter than any modelling slip would allow.
        let want: [[f64; 4]; 6] = [
            [0.09525663822899659, 0.05512993541249147, -0.03780684181131824, -0.03768716975169226],
            [0.0856404827586142, 0.07337289707221299, -0.4417509827175884, 0.9393537951269235],
            [0.08786744365488897, 0.06557100449335711, 0.5498815624558092, -1.3000463314492834],
            [0.10952203421919013, 0.0168531030897519, 0.5339145333590175, -1.1474071333388611],
            [0.11735672365736569, 0.0036524624436978367, -0.13946203895549625, 0.46224810303514463],
            [0.12181031689208194, -0.0013870355750575953, 0.360440704842877, -0.6989278650574944],
        ];
        let mut env = InvertedPendulum::new(PendulumConfig::default());
        let got = rollout(&mut env, [0.1, 0.05, -0.2, 0.3], &[0.5, -1.2, 3.0, 0.0, -2.0, 1.5]);
        assert_rows_close(&got, &want, 1e-9);
    }

    #[test]
    fn slider_limit_follows_mujoco_soft_constraint() {
        // Case "limit": driven into the rail end at full force. MuJoCo's soft limit lets
        // the cart overshoot ~2 cm and pushes it back; ours resolves the constraint the
        // same way, so it must follow to well under a micrometre.
        let want: [[f64; 4]; 6] = [
            [1.0018969249040162, -0.04592365398318496, 1.4114923003923174, -1.3789420400749308],
            [1.0226274328208838, -0.01822766679643096, 0.003513693428908893, 1.846687590095255],
            [1.017218082655552, 0.0663075667230687, -0.18871199018993964, 2.189204663589075],
            [1.009550737564701, 0.1532205708882594, -0.1893600829230858, 2.157733350474542],
            [1.001993163016258, 0.2401553186527072, -0.18967205666256773, 2.2042696428778195],
            [0.9942973223737992, 0.3307199927630315, -0.19594264589656557, 2.3377127791572803],
        ];
        let mut env = InvertedPendulum::new(PendulumConfig::default());
        let got = rollout(&mut env, [0.95, 0.0, 0.8, 0.0], &[3.0, 3.0, 3.0, 0.0, 0.0, 0.0]);
        assert_rows_close(&got, &want, 1e-6);
    }

    #[test]
    fn hinge_limit_follows_mujoco_soft_constraint() {
        // Case "hinge": the pole thrown past 90° into its joint limit.
        let want: [[f64; 4]; 6] = [
            [0.0006356290150338377, 1.5340722228213424, 0.03643697360260749, 3.699242723185955],
            [0.002617073730347399, 1.6094050931068518, 0.05125698810138673, 0.3752281613364057],
            [-0.01088773589288914, 1.6053865841626864, -0.7251312779212449, -0.3306283787263231],
            [-0.03984744202667524, 1.5920113058577474, -0.7227533042246195, -0.2956352635868529],
            [-0.06871052873526388, 1.5826746155975746, -0.720460873373886, -0.17332416306969417],
            [-0.09748808619091606, 1.5776083433439694, -0.7184470311297876, -0.08747103544303904],
        ];
        let mut env = InvertedPendulum::new(PendulumConfig::default());
        let got = rollout(&mut env, [0.0, 1.4, 0.0, 3.0], &[0.0, 0.0, -3.0, 0.0, 0.0, 0.0]);
        assert_rows_close(&got, &want, 1e-6);
    }

    fn assert_rows_close(got: &[Vec<f64>], want: &[[f64; 4]], tol: f64) {
        assert_eq!(got.len(), want.len());
        for (step, (g, w)) in got.iter().zip(want).enumerate() {
            for i in 0..4 {
                assert!(
                    (g[i] - w[i]).abs() < tol,
                    "step {step} component {i}: {} vs {}",
                    g[i],
                    w[i]
                );
            }
        }
    }

    /// Largest energy error over 20 s of unforced, undamped motion at `timestep`.
    fn energy_drift(timestep: f64) -> (f64, f64, f64) {
        let mut cfg = PendulumConfig::default();
        cfg.params.damping_slider = 0.0;
        cfg.params.damping_hinge = 0.0;
        cfg.params.hinge_range = 10.0; // let it swing freely below the horizontal
        cfg.params.slider_range = 1e9;
        cfg.timestep = timestep;
        let steps = (20.0 / (timestep * 2.0)).round() as usize;
        let mut env = InvertedPendulum::new(cfg);
        env.set_state(&[0.0, 0.3, 0.2, -0.5]).unwrap();
        let e0 = env.energy();
        let mut worst: f64 = 0.0;
        let mut lowest = f64::INFINITY;
        for _ in 0..steps {
            env.step(&[0.0]).unwrap();
            worst = worst.max((env.energy() - e0).abs());
            lowest = lowest.min(env.state()[1].cos());
        }
        (worst, e0, lowest)
    }

    #[test]
    fn conserves_energy_without_damping_or_force() {
        let (coarse, e0, lowest) = energy_drift(0.02);
        let (fine, _, _) = energy_drift(0.01);
        // The pole really falls and swings through the bottom.
        assert!(lowest < -0.9, "{lowest}");
        // The exact dynamics conserve energy, so what is left is RK4's O(h⁴) global
        // error: small, and shrinking ~16x when the step halves. A mismatch between the
        // equations of motion and the energy would leave a drift that does not shrink.
        assert!(coarse < 1e-3 * e0.abs(), "drift {coarse} of {e0}");
        assert!(coarse / fine > 10.0, "drift {coarse} at 0.02 s, {fine} at 0.01 s");
    }

    #[test]
    fn damping_dissipates_energy() {
        let mut cfg = PendulumConfig::default();
        cfg.params.hinge_range = 10.0;
        let mut env = InvertedPendulum::new(cfg);
        env.set_state(&[0.0, 1.5, 0.0, 0.0]).unwrap();
        let e0 = env.energy();
        let mut previous = e0;
        for _ in 0..200 {
            env.step(&[0.0]).unwrap();
            // Viscous damping never adds energy (up to integration error).
            assert!(env.energy() < previous + 1e-6, "{} after {previous}", env.energy());
            previous = env.energy();
        }
        assert!(env.energy() < e0 - 1.0, "{} vs {e0}", env.energy());
    }

    #[test]
    fn control_is_clamped_and_scaled_by_gear() {
        let mut a = InvertedPendulum::new(PendulumConfig::default());
        let mut b = InvertedPendulum::new(PendulumConfig::default());
        assert_eq!(rollout(&mut a, [0.0; 4], &[50.0]), rollout(&mut b, [0.0; 4], &[3.0]));
        // 300 N on ~15.5 kg: the cart accelerates at roughly F/(m_c + m_p·(1 − …)) > 15 m/s².
        let s = a.state();
        assert!(s[2] > 15.0 * 0.04 && s[3] < 0.0, "{s:?}");
    }

    #[test]
    fn terminates_past_point_two_radians() {
        let mut env = InvertedPendulum::new(PendulumConfig::default());
        env.set_state(&[0.0, 0.19, 0.0, 1.0]).unwrap();
        let s = env.step(&[0.0]).unwrap();
        assert!(s.terminated && s.reward == 0.0, "{s:?}");
        env.set_state(&[0.0, 0.0, 0.0, 0.0]).unwrap();
        let s = env.step(&[0.0]).unwrap();
        assert!(!s.terminated && s.reward == 1.0);
    }

    #[test]
    fn impedance_matches_solimp_shape() {
        assert!((impedance(0.0) - 0.9).abs() < 1e-15);
        assert!((impedance(-0.01) - 0.95).abs() < 1e-15);
        // Midpoint of the width: halfway between dmin and dmax.
        assert!((impedance(0.0005) - 0.925).abs() < 1e-12);
    }
}
