//! The action box of a session and the normalization between it and the unit cube
//! (thesis 4.2.3): the tree and the K-NN index live in `[0,1]^n`, so a stretched axis
//! does not dominate distances.

use serde::{Deserialize, Serialize};

use crate::{Limits, SpaceError};

/// An axis-aligned box `low[j] < high[j]`, all finite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    low: Vec<f64>,
    high: Vec<f64>,
}

impl Bounds {
    /// Validates a box against the configured limits.
    pub fn new(low: Vec<f64>, high: Vec<f64>, limits: &Limits) -> Result<Self, SpaceError> {
        if low.len() != high.len() {
            return Err(SpaceError::BoundsLength { low: low.len(), high: high.len() });
        }
        let max_dims = limits.max_dims.min(Limits::HARD_MAX_DIMS);
        if low.is_empty() || low.len() > max_dims {
            return Err(SpaceError::Dims { got: low.len(), max: max_dims });
        }
        for (axis, (&l, &h)) in low.iter().zip(&high).enumerate() {
            if !l.is_finite() {
                return Err(SpaceError::NonFiniteBound { field: "low", axis, value: l });
            }
            if !h.is_finite() {
                return Err(SpaceError::NonFiniteBound { field: "high", axis, value: h });
            }
            // `h - l` must be a positive finite width too, or export would overflow.
            if l >= h || !(h - l).is_finite() {
                return Err(SpaceError::EmptyAxis { axis, low: l, high: h });
            }
        }
        Ok(Self { low, high })
    }

    /// The unit cube `[0,1]^n`.
    pub fn unit(dims: usize, limits: &Limits) -> Result<Self, SpaceError> {
        Self::new(vec![0.0; dims], vec![1.0; dims], limits)
    }

    pub fn dims(&self) -> usize {
        self.low.len()
    }

    pub fn low(&self) -> &[f64] {
        &self.low
    }

    pub fn high(&self) -> &[f64] {
        &self.high
    }

    /// Box coordinates of one point → unit-cube coordinates, clamped per axis.
    /// `point` and `out` hold `dims` values.
    #[inline]
    pub fn to_unit<T: Copy + Into<f64>>(&self, point: &[T], out: &mut [f64]) {
        for j in 0..self.low.len() {
            let u = (point[j].into() - self.low[j]) / (self.high[j] - self.low[j]);
            out[j] = u.clamp(0.0, 1.0);
        }
    }

    /// Unit-cube coordinates of one point → box coordinates.
    #[inline]
    pub fn to_box(&self, unit: &[f64], out: &mut [f64]) {
        for j in 0..self.low.len() {
            out[j] = self.low[j] + unit[j] * (self.high[j] - self.low[j]);
        }
    }

    /// Imports a packed row-major batch (B×n) into unit-cube coordinates, rejecting
    /// non-finite values and ragged lengths with the index of the first bad value.
    pub fn import_batch<T: Copy + Into<f64>>(
        &self,
        field: &'static str,
        batch: &[T],
        out: &mut Vec<f64>,
    ) -> Result<(), SpaceError> {
        let n = self.dims();
        if !batch.len().is_multiple_of(n) {
            return Err(SpaceError::Ragged { field, got: batch.len(), dims: n });
        }
        if let Some(index) = batch.iter().position(|v| !(*v).into().is_finite()) {
            return Err(SpaceError::NonFiniteValue { field, index, value: batch[index].into() });
        }
        out.clear();
        out.resize(batch.len(), 0.0);
        for (src, dst) in batch.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
            self.to_unit(src, dst);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_boxes_naming_the_axis() {
        let l = Limits::default();
        assert_eq!(
            Bounds::new(vec![0.0, 1.0], vec![1.0, 1.0], &l),
            Err(SpaceError::EmptyAxis { axis: 1, low: 1.0, high: 1.0 })
        );
        assert!(matches!(
            Bounds::new(vec![0.0, f64::NAN], vec![1.0, 2.0], &l),
            Err(SpaceError::NonFiniteBound { field: "low", axis: 1, .. })
        ));
        assert!(matches!(Bounds::new(vec![], vec![], &l), Err(SpaceError::Dims { got: 0, .. })));
        assert!(Bounds::new(vec![0.0; 64], vec![1.0; 64], &l).is_ok());
        assert!(matches!(
            Bounds::new(vec![0.0; 65], vec![1.0; 65], &l),
            Err(SpaceError::Dims { got: 65, max: 64 })
        ));
        assert!(matches!(
            Bounds::new(vec![0.0; 17], vec![1.0; 17], &Limits { max_dims: 16, ..l }),
            Err(SpaceError::Dims { got: 17, max: 16 })
        ));
        assert!(matches!(
            Bounds::new(vec![-f64::MAX], vec![f64::MAX], &l),
            Err(SpaceError::EmptyAxis { axis: 0, .. })
        ));
    }

    #[test]
    fn import_clamps_and_rejects_nan() {
        let b = Bounds::new(vec![-2.0, 0.0], vec![2.0, 10.0], &Limits::default()).unwrap();
        let mut out = Vec::new();
        b.import_batch("p", &[0.0f32, 5.0, 4.0, -1.0], &mut out).unwrap();
        assert_eq!(out, vec![0.5, 0.5, 1.0, 0.0]);
        assert_eq!(
            b.import_batch("p", &[0.0f32, f32::INFINITY], &mut out),
            Err(SpaceError::NonFiniteValue { field: "p", index: 1, value: f64::INFINITY })
        );
        assert!(matches!(
            b.import_batch("p", &[0.0f32; 3], &mut out),
            Err(SpaceError::Ragged { got: 3, dims: 2, .. })
        ));
    }
}
