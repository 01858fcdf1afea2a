//! The uniform baseline to compare an adapted set against besides the initial tree: a
//! cell-centred grid with as many points as fit in k. Its nearest point is known in
//! closed form (round each axis to its nearest centre), so its mean error needs no
//! index.

use crate::{Bounds, ErrorFn, Limits, PointSet, SpaceError};

/// A cell-centred grid of `m^n <= k` points, `m = floor(k^(1/n))` per axis: point
/// `(i + 0.5) / m` on each axis (thesis 2.2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UniformGrid {
    dims: usize,
    per_axis: usize,
}

impl UniformGrid {
    pub fn new(dims: usize, k: usize, limits: &Limits) -> Result<Self, SpaceError> {
        Bounds::unit(dims, limits)?;
        if k == 0 {
            return Err(SpaceError::Size { got: 0, max: limits.max_size });
        }
        let mut m = (k as f64).powf(1.0 / dims as f64).floor() as usize;
        // Correct the float root either way so that m^n <= k < (m+1)^n.
        while m > 1 && m.checked_pow(dims as u32).is_none_or(|p| p > k) {
            m -= 1;
        }
        while (m + 1).checked_pow(dims as u32).is_some_and(|p| p <= k) {
            m += 1;
        }
        Ok(Self { dims, per_axis: m })
    }

    pub fn per_axis(&self) -> usize {
        self.per_axis
    }

    pub fn len(&self) -> usize {
        self.per_axis.pow(self.dims as u32)
    }

    pub fn is_empty(&self) -> bool {
        false
    }

    /// Squared distance from `x` (unit cube) to its nearest grid point.
    pub fn nearest_dist2(&self, x: &[f64]) -> f64 {
        let m = self.per_axis as f64;
        x.iter()
            .map(|&v| {
                let i = (v * m).floor().clamp(0.0, m - 1.0);
                let d = v - (i + 0.5) / m;
                d * d
            })
            .sum()
    }

    /// Mean `EF(distance)` to the nearest grid point (0 for no samples).
    pub fn mean_error(&self, samples: &[f64], error_fn: ErrorFn) -> f64 {
        let count = samples.len() / self.dims;
        if count == 0 {
            return 0.0;
        }
        let total: f64 = samples
            .chunks_exact(self.dims)
            .map(|x| error_fn.of_squared(self.nearest_dist2(x)))
            .sum();
        total / count as f64
    }

    /// The grid as a point set (for figures and K-NN).
    pub fn point_set(&self, limits: &Limits) -> Result<PointSet, SpaceError> {
        let bounds = Bounds::unit(self.dims, limits)?;
        let m = self.per_axis;
        let total = self.len();
        let mut unit = Vec::with_capacity(total * self.dims);
        for idx in 0..total {
            let mut rest = idx;
            for _ in 0..self.dims {
                unit.push(((rest % m) as f64 + 0.5) / m as f64);
                rest /= m;
            }
        }
        Ok(PointSet::from_unit_points(self.dims, &unit, &bounds, 0))
    }
}

/// The grid of [`UniformGrid`] as a point set.
pub fn uniform_grid(dims: usize, k: usize, limits: &Limits) -> Result<PointSet, SpaceError> {
    UniformGrid::new(dims, k, limits)?.point_set(limits)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_me_under_uniform_pdf_is_width_over_4k() {
        // Thesis 2.2.2: k cell-centred points on [a, b] give ME (b - a) / 4k for a
        // uniform PDF. Samples at the midpoints of 64 equal strata per cell make the
        // average exact up to the quadrature error, far below the tolerance.
        let k = 50;
        let grid = uniform_grid(1, k, &Limits::default()).unwrap();
        assert_eq!(grid.len(), k);
        let m = 64 * k;
        let samples: Vec<f64> = (0..m).map(|i| (i as f64 + 0.5) / m as f64).collect();
        let me = grid.mean_error(&samples, ErrorFn::Direct);
        let expected = 1.0 / (4.0 * k as f64);
        assert!((me - expected).abs() < 1e-3 * expected, "{me} vs {expected}");
    }

    #[test]
    fn grid_never_exceeds_k() {
        for (dims, k) in [(2, 341), (3, 1000), (4, 4369), (3, 27), (2, 3)] {
            let g = uniform_grid(dims, k, &Limits::default()).unwrap();
            assert!(g.len() <= k);
            let m = (g.len() as f64).powf(1.0 / dims as f64).round() as usize;
            assert!((m + 1).pow(dims as u32) > k, "dims {dims} k {k}: grid too small");
        }
    }

    #[test]
    fn closed_form_nearest_equals_the_index() {
        let l = Limits::default();
        for (dims, k) in [(1, 7), (2, 341), (3, 1000), (4, 4369)] {
            let grid = UniformGrid::new(dims, k, &l).unwrap();
            let set = grid.point_set(&l).unwrap();
            let samples: Vec<f64> =
                (0..dims * 500).map(|i| ((i * 7919 + 3) % 1001) as f64 / 1000.0).collect();
            for x in samples.chunks_exact(dims) {
                assert!((grid.nearest_dist2(x) - set.nearest_dist2(x)).abs() <= 1e-15, "{x:?}");
            }
        }
    }
}
