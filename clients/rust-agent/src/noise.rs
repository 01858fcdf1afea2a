//! Ornstein-Uhlenbeck exploration noise, as in DDPG (Lillicrap et al., 2016).
//!
//! `x ← x + θ(μ − x)·dt + σ·√dt·N(0, 1)` per component: temporally correlated noise, so a
//! pushed cart keeps being pushed for a while, which explores inertial systems better
//! than independent draws.

use rand::Rng;

/// One OU process per action component.
#[derive(Debug, Clone)]
pub struct OrnsteinUhlenbeck {
    pub theta: f64,
    pub sigma: f64,
    pub mu: f64,
    pub dt: f64,
    state: Vec<f64>,
}

impl OrnsteinUhlenbeck {
    /// DDPG's defaults: θ = 0.15, σ = 0.2, μ = 0, dt = 1.
    pub fn new(dim: usize) -> Self {
        Self { theta: 0.15, sigma: 0.2, mu: 0.0, dt: 1.0, state: vec![0.0; dim] }
    }

    /// Restart at the mean (at every episode start).
    pub fn reset(&mut self) {
        self.state.iter_mut().for_each(|x| *x = self.mu);
    }

    /// Advance one step and return the noise.
    pub fn sample(&mut self, rng: &mut impl Rng) -> &[f64] {
        for x in &mut self.state {
            let n = standard_normal(rng);
            *x += self.theta * (self.mu - *x) * self.dt + self.sigma * self.dt.sqrt() * n;
        }
        &self.state
    }
}

/// A standard normal draw by Box-Muller (rand without rand_distr has none).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    // 1 - u keeps the argument of ln in (0, 1].
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::SeedableRng;

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = StdRng::seed_from_u64(3);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.02, "{var}");
    }

    #[test]
    fn ou_is_correlated_and_has_the_stationary_variance() {
        // Stationary variance of the discrete process: σ²dt / (1 − (1 − θdt)²).
        let mut rng = StdRng::seed_from_u64(4);
        let mut ou = OrnsteinUhlenbeck::new(1);
        let xs: Vec<f64> = (0..200_000).map(|_| ou.sample(&mut rng)[0]).collect();
        let var = xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64;
        let want = 0.04 / (1.0 - 0.85f64.powi(2));
        assert!((var - want).abs() < 0.1 * want, "{var} vs {want}");
        let lag1 = xs.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (xs.len() - 1) as f64 / var;
        assert!((lag1 - 0.85).abs() < 0.03, "{lag1}");
        ou.reset();
        assert_eq!(ou.state, vec![0.0]);
    }
}
