//! The uniform baseline to compare an adapted set against besides the initial tree: a
//! cell-centred grid with as many points as fit in k.

use crate::{Bounds, Limits, PointSet, SpaceError};

/// A cell-centred grid of `m^n <= k` points, `m = floor(k^(1/n))` per axis: point
/// `(i + 0.5) / m` on each axis (thesis 2.2.2).
pub fn uniform_grid(dims: usize, k: usize, limits: &Limits) -> Result<PointSet, SpaceError> {
    let bounds = Bounds::unit(dims, limits)?;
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
    let total = m.pow(dims as u32);
    let mut unit = Vec::with_capacity(total * dims);
    for idx in 0..total {
        let mut rest = idx;
        for _ in 0..dims {
            unit.push(((rest % m) as f64 + 0.5) / m as f64);
            rest /= m;
        }
    }
    Ok(PointSet::from_unit_points(dims, &unit, &bounds, 0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ErrorFn;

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
}
