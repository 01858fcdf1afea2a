//! The K-NN answer of one batch: every row answered from one published version, the
//! actions in box coordinates as float32 (as the wire carries them), and a strided
//! sample of (nearest, K-th) distances into the recent-distance window.

use adaspace_core::{PointSet, Scratch};

use crate::RecentDistances;

/// One answered batch: row-major (rows, k, n) actions and (rows, k) keys and distances,
/// all from the set of `version`.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    pub actions: Vec<f32>,
    pub keys: Vec<u64>,
    pub distances: Vec<f32>,
    pub version: u64,
}

/// The `k` nearest points of `set` to each unit-cube row of `unit` (`k` at most the
/// set's size: the caller truncates and says so), recording every
/// [`RecentDistances::stride`]-th row's nearest and K-th distance in `recent`.
pub fn nearest(
    set: &PointSet,
    unit: &[f64],
    k: usize,
    scratch: &mut Scratch,
    recent: &RecentDistances,
) -> Answer {
    let n = set.dims();
    let rows = unit.len() / n;
    let mut actions = Vec::with_capacity(rows * k * n);
    let mut keys = Vec::with_capacity(rows * k);
    let mut distances = Vec::with_capacity(rows * k);
    let all_keys = set.keys();
    let stride = RecentDistances::stride(rows);
    for (r, row) in unit.chunks_exact(n).enumerate() {
        let first = distances.len();
        for nb in set.nearest(row, k, scratch) {
            let i = nb.index as usize;
            actions.extend(set.box_point(i).iter().map(|&v| v as f32));
            keys.push(all_keys[i]);
            distances.push(nb.dist2.sqrt() as f32);
        }
        if r % stride == 0 {
            if let (Some(&near), Some(&far)) = (distances.get(first), distances.last()) {
                recent.record(near, far);
            }
        }
    }
    Answer { actions, keys, distances, version: set.version() }
}
