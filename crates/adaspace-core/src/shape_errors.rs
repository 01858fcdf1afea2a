//! The driver's exact errors over the successive shapes of one run, computed from what
//! each update changed.
//!
//! Why: in high dimensions a sample's nearest point is about as far as thousands of
//! others, so no box is skipped and each exact error is nearly a scan of the whole set
//! (17-D, k = 65 536: most of an adaptation's time). But one update changes a few
//! percent of the points (there: 1 700 to 3 400 of 65 536), so most samples keep their
//! nearest point. For those, the new nearest distance is the old one or that of a point
//! the update added, whichever is smaller: one search in the small set of added points.
//! Only samples whose nearest point was removed search the whole new set.
//!
//! The result is exactly what a search of the whole set gives: every distance is
//! [`crate::neighbour::dist2`] of the same coordinates (the blocked index's are
//! bit-identical to it), and a minimum does not depend on where it was taken. Points
//! are matched across shapes by their key and checked by their coordinates, so a
//! hashed key that names another point is a new point, and a shape whose keys collide
//! is measured from scratch.

use rustc_hash::FxHashMap;

use crate::{Bounds, Limits, PointSet, Scratch, Tree};

/// One shape's points, row-major, with their keys, and the row of each key.
struct Shape {
    unit: Vec<f64>,
    keys: Vec<u64>,
    row_of: FxHashMap<u64, u32>,
}

impl Shape {
    fn of(tree: &Tree) -> Self {
        let n = tree.dims();
        let mut unit = vec![0.0; tree.len() * n];
        let mut keys = Vec::with_capacity(tree.len());
        let mut rows = unit.chunks_exact_mut(n);
        tree.for_each_node(|node| {
            node.write_point(rows.next().expect("one row per node"));
            keys.push(node.id());
        });
        let row_of = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
        Self { unit, keys, row_of }
    }

    fn row(&self, i: usize, n: usize) -> &[f64] {
        &self.unit[i * n..(i + 1) * n]
    }

    /// Whether every key names one point.
    fn keys_are_unique(&self) -> bool {
        self.row_of.len() == self.keys.len()
    }
}

/// The exact errors of a fixed list of sample sets (the driver's adaptation and
/// held-out samples), shape after shape.
pub(crate) struct ShapeErrors {
    dims: usize,
    bounds: Bounds,
    last: Option<Shape>,
    /// Per sample set, per sample: the key of one nearest point and its squared
    /// distance, on the last shape.
    nearest: Vec<Vec<(u64, f64)>>,
}

impl ShapeErrors {
    pub(crate) fn new(dims: usize, sets: usize) -> Self {
        let limits = Limits { max_dims: dims, ..Limits::default() };
        Self {
            dims,
            bounds: Bounds::unit(dims, &limits).expect("dims were validated by the tree"),
            last: None,
            nearest: vec![Vec::new(); sets],
        }
    }

    /// Moves to `tree`'s shape and writes, for each sample set (packed rows, the same
    /// sets in the same order at every call), `EF` of each sample's exact nearest
    /// distance into `errors`.
    pub(crate) fn measure(&mut self, tree: &Tree, sets: &[&[f64]], errors: &mut [&mut Vec<f64>]) {
        let n = self.dims;
        let ef = tree.config().error_fn;
        let shape = Shape::of(tree);
        let whole = || {
            PointSet::from_keyed_points(
                n,
                shape.unit.clone(),
                shape.keys.clone(),
                vec![0; shape.keys.len()],
                &self.bounds,
                0,
            )
        };
        // On the last shape's points that are still there, and the set of added ones.
        let diff = self.last.as_ref().filter(|_| shape.keys_are_unique()).map(|last| {
            let mut kept = rustc_hash::FxHashSet::default();
            let (mut added, mut added_keys) = (Vec::new(), Vec::new());
            for (i, &key) in shape.keys.iter().enumerate() {
                let same = last
                    .row_of
                    .get(&key)
                    .is_some_and(|&r| last.row(r as usize, n) == shape.row(i, n));
                if same {
                    kept.insert(key);
                } else {
                    added.extend_from_slice(shape.row(i, n));
                    added_keys.push(key);
                }
            }
            let added = (!added_keys.is_empty()).then(|| {
                let levels = vec![0; added_keys.len()];
                PointSet::from_keyed_points(n, added, added_keys, levels, &self.bounds, 0)
            });
            (kept, added)
        });
        let mut full: Option<PointSet> = None;
        let mut scratch = Scratch::default();
        for ((samples, out), nearest) in sets.iter().zip(errors.iter_mut()).zip(&mut self.nearest) {
            let count = samples.len() / n;
            out.clear();
            let incremental = diff.as_ref().filter(|_| nearest.len() == count);
            if incremental.is_none() {
                nearest.clear();
                nearest.resize(count, (0, f64::INFINITY));
            }
            for (x, slot) in samples.chunks_exact(n).zip(nearest.iter_mut()) {
                match incremental {
                    Some((kept, added)) if kept.contains(&slot.0) => {
                        if let Some(added) = added {
                            let nb = added.nearest_one_with(x, &mut scratch);
                            if nb.dist2 < slot.1 {
                                *slot = (added.keys()[nb.index as usize], nb.dist2);
                            }
                        }
                    }
                    _ => {
                        let set = full.get_or_insert_with(whole);
                        let nb = set.nearest_one_with(x, &mut scratch);
                        *slot = (set.keys()[nb.index as usize], nb.dist2);
                    }
                }
                out.push(ef.of_squared(slot.1));
            }
        }
        self.last = Some(shape);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ErrorFn, Split, TreeConfig, UpdateRules};

    /// Shape after shape (updates prune points that were some samples' nearest and add
    /// others), the incremental errors equal a whole search of each shape, bit for bit.
    #[test]
    fn incremental_errors_equal_a_whole_search_of_every_shape() {
        let limits = Limits { max_dims: Limits::HARD_MAX_DIMS, ..Limits::default() };
        for (dims, split, size) in
            [(17, Split::Widest, 900), (5, Split::Full, 1000), (3, Split::Widest, 200)]
        {
            let cfg = TreeConfig { dims, size, error_fn: ErrorFn::Square, max_depth: 20 };
            let mut tree = Tree::with_split(cfg, split, UpdateRules::default(), &limits).unwrap();
            let wave = |i: usize, phase: usize| ((i * 7919 + phase) % 1000) as f64 / 1000.0;
            let train: Vec<f64> =
                (0..dims * 1500).map(|i| 0.3 + 0.3 * wave(i, 13).powi(2)).collect();
            let held: Vec<f64> = (0..dims * 300).map(|i| wave(i, 457)).collect();
            let mut shapes = ShapeErrors::new(dims, 2);
            let (mut got_train, mut got_held, mut want) = (Vec::new(), Vec::new(), Vec::new());
            let mut removed = 0;
            for round in 0..5 {
                shapes.measure(&tree, &[&train, &held], &mut [&mut got_train, &mut got_held]);
                tree.exact_errors(&train, &mut want);
                assert_eq!(got_train, want, "dims {dims}, shape {round}, adaptation samples");
                tree.exact_errors(&held, &mut want);
                assert_eq!(got_held, want, "dims {dims}, shape {round}, held-out samples");
                // Alternate the samples fed, so that updates also take points away.
                if round % 2 == 0 {
                    tree.feed(&train)
                } else {
                    tree.feed(&held)
                };
                removed += tree.update().pruned;
            }
            assert!(removed > 0, "dims {dims}: the updates never removed a point");
        }
    }
}
