//! The one brute-force K-NN oracle every test of the workspace checks answers against
//! (the core's index, the server's responses, the agent's gRPC action space). Behind the
//! `testing` feature so that it is never part of a production build.

use crate::neighbour::{by_distance_then_index, dist2};
use crate::Neighbour;

/// The `k` nearest of `q` among `unit` (packed rows of `dims` unit-cube coordinates):
/// every point sorted by `(d², index)`, the first `k` kept. This is the order the index
/// promises, ties included.
pub fn brute_force_nearest(unit: &[f64], dims: usize, q: &[f64], k: usize) -> Vec<Neighbour> {
    let mut all: Vec<Neighbour> = unit
        .chunks_exact(dims)
        .enumerate()
        .map(|(i, p)| Neighbour { index: i as u32, dist2: dist2(p, q) })
        .collect();
    all.sort_by(by_distance_then_index);
    all.truncate(k);
    all
}
