//! The neighbour type every K-NN path returns, its total order (distance, then index:
//! what makes answers deterministic) and the squared distance they all compute the same
//! way. A leaf module so that the point set and the high-dimensional index can share
//! them without importing each other.

/// One neighbour: the index of a point in its `PointSet` and its squared distance in
/// the unit cube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub index: u32,
    pub dist2: f64,
}

#[inline(always)]
pub(crate) fn by_distance_then_index(a: &Neighbour, b: &Neighbour) -> std::cmp::Ordering {
    a.dist2.total_cmp(&b.dist2).then(a.index.cmp(&b.index))
}

#[inline]
pub(crate) fn dist2(a: &[f64], b: &[f64]) -> f64 {
    let mut d2 = 0.0;
    for (x, y) in a.iter().zip(b) {
        let d = x - y;
        d2 += d * d;
    }
    d2
}
