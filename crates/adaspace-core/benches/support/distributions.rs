//! The high-dimensional sample distributions of the benchmarks and the
//! `high_dims` measurement, drawn from fixed seeds so every run sees the same data.

use rand::{rngs::StdRng, Rng, SeedableRng};

/// One normal draw (Box-Muller).
fn normal(rng: &mut StdRng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `count` samples of the named distribution in `dims` dims, clamped to the cube. The
/// distribution's parameters come from `seed`; the draws from `seed + draw`.
pub fn samples(kind: &str, dims: usize, count: usize, seed: u64, draw: u64) -> Vec<f64> {
    let mut params = StdRng::seed_from_u64(seed);
    let mut rng = StdRng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(draw));
    let mut out = Vec::with_capacity(count * dims);
    match kind {
        "unimodal" => {
            for _ in 0..count * dims {
                out.push((0.5 + 0.1 * normal(&mut rng)).clamp(0.0, 1.0));
            }
        }
        "mixture" => {
            let centres: Vec<Vec<f64>> = (0..5)
                .map(|_| (0..dims).map(|_| params.random_range(0.2..0.8)).collect())
                .collect();
            for i in 0..count {
                let c = &centres[i % centres.len()];
                for &cj in c {
                    out.push((cj + 0.05 * normal(&mut rng)).clamp(0.0, 1.0));
                }
            }
        }
        "manifold" => {
            // A 2-D sheet bent through the cube: x = 0.5 + A (sin, cos of the latent) +
            // a little noise off the sheet.
            let a: Vec<[f64; 4]> = (0..dims)
                .map(|_| std::array::from_fn(|_| params.random_range(-0.15..0.15)))
                .collect();
            for _ in 0..count {
                let (s, t): (f64, f64) = (rng.random_range(0.0..3.0), rng.random_range(0.0..3.0));
                let f = [s.sin(), s.cos(), t.sin(), (s + t).cos()];
                for aj in &a {
                    let v: f64 = aj.iter().zip(&f).map(|(x, y)| x * y).sum();
                    out.push((0.5 + v + 0.01 * normal(&mut rng)).clamp(0.0, 1.0));
                }
            }
        }
        _ => panic!("unknown distribution {kind}"),
    }
    out
}
