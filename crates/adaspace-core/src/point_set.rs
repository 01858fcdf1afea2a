//! `PointSet`: an immutable snapshot of a discrete action set with an exact
//! K-nearest-neighbour index. This is what the hot path reads; it is never mutated
//! after it is built, so readers share it freely.
//!
//! Results are exact and deterministic: neighbours come sorted by squared distance,
//! ties broken by point index, exactly as a brute-force sort of `(d², index)` would
//! give. Points are stored in lexicographic order of their unit-cube coordinates, so
//! the same set always gets the same indices.
//!
//! The index is chosen by shape, from measurements (see README, `cargo bench --bench
//! knn`): 1-D sets are a sorted line searched outward from a binary search; small sets
//! are scanned; larger ones use kiddo's `ImmutableKdTree` up to
//! [`KIDDO_MAX_DIMS`] dims and the blocked k-d index of [`crate::knn`] above, which
//! holds the coordinates itself: such a set keeps no row-major copy unless
//! [`PointSet::unit_points`] or [`PointSet::box_points`] asks for one.

use std::{num::NonZeroUsize, ops::Deref, sync::OnceLock};

use kiddo::{ImmutableKdTree, SquaredEuclidean};

pub use crate::neighbour::Neighbour;
use crate::neighbour::{by_distance_then_index, dist2};
use crate::{
    knn::{BlockIndex, KnnScratch},
    Bounds, ErrorFn, Limits, Tree,
};

/// Up to this many dims kiddo's tree is used, the blocked index above: at 6-D, K = 64
/// of 4 161 adapted points, the blocked index on AVX-512 took 10.8 µs per query where
/// kiddo took 17-23 µs (`benches/high_dims`, same load), so kiddo is compiled for 2-5 only.
const KIDDO_MAX_DIMS: usize = 5;

/// Below this many points a linear scan beats the k-d tree (measured in `benches/knn`).
const SCAN_MAX_POINTS: usize = 48;

trait KdIndex: Send + Sync {
    /// The `k` nearest by kiddo's metric, unsorted ties not yet resolved.
    fn nearest_n(&self, q: &[f64], k: usize, out: &mut Vec<u32>);
    /// Squared distance to the nearest point (ties do not matter for a distance).
    fn nearest_dist2(&self, q: &[f64]) -> f64;
    /// One nearest point (on a tie, whichever the tree finds first).
    fn nearest_one(&self, q: &[f64]) -> u32;
    /// Every point with squared distance `<= radius2`.
    fn within(&self, q: &[f64], radius2: f64, out: &mut Vec<u32>);
}

struct Kd<const K: usize>(ImmutableKdTree<f64, K>);

impl<const K: usize> KdIndex for Kd<K> {
    fn nearest_n(&self, q: &[f64], k: usize, out: &mut Vec<u32>) {
        let q: &[f64; K] = q.try_into().expect("query has the index's dims");
        let k = NonZeroUsize::new(k).expect("k >= 1");
        out.clear();
        out.extend(
            // Unsorted: the caller sorts by (d², index) anyway, so kiddo need not.
            self.0
                .query(q)
                .nearest_n::<SquaredEuclidean<f64>>(k)
                .unsorted()
                .execute()
                .iter()
                .map(|r| r.item),
        );
    }

    fn nearest_dist2(&self, q: &[f64]) -> f64 {
        let q: &[f64; K] = q.try_into().expect("query has the index's dims");
        self.0.query(q).nearest_one::<SquaredEuclidean<f64>>().execute().distance
    }

    fn nearest_one(&self, q: &[f64]) -> u32 {
        let q: &[f64; K] = q.try_into().expect("query has the index's dims");
        self.0.query(q).nearest_one::<SquaredEuclidean<f64>>().execute().item
    }

    fn within(&self, q: &[f64], radius2: f64, out: &mut Vec<u32>) {
        let q: &[f64; K] = q.try_into().expect("query has the index's dims");
        out.clear();
        out.extend(
            self.0
                .query(q)
                .within::<SquaredEuclidean<f64>>(radius2)
                .unsorted()
                .execute()
                .into_iter()
                .map(|r| r.item),
        );
    }
}

fn build_kd(dims: usize, unit: &[f64]) -> Box<dyn KdIndex> {
    macro_rules! dispatch {
        ($($k:literal)*) => {
            match dims {
                $($k => {
                    let rows: Vec<[f64; $k]> = unit
                        .chunks_exact($k)
                        .map(|c| c.try_into().expect("row of dims values"))
                        .collect();
                    Box::new(Kd::<$k>(
                        ImmutableKdTree::new_from_slice(&rows).expect("non-empty point set"),
                    ))
                })*
                _ => unreachable!("dims {dims} is outside 2..=5"),
            }
        };
    }
    dispatch!(2 3 4 5)
}

enum Index {
    /// 1-D: the points themselves, sorted (the set's order is already sorted).
    Line,
    Scan,
    Kd(Box<dyn KdIndex>),
    Blocks(BlockIndex),
}

/// Per-caller scratch space, so a stream of queries does not allocate per query.
#[derive(Debug, Default)]
pub struct Scratch {
    candidates: Vec<u32>,
    neighbours: Vec<Neighbour>,
    blocks: KnnScratch,
}

/// One point's coordinates, by value (a set indexed by blocks stores them axis-major).
#[derive(Clone, Copy)]
pub struct Coords {
    values: [f64; Limits::HARD_MAX_DIMS],
    len: usize,
}

impl Deref for Coords {
    type Target = [f64];

    fn deref(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

impl std::fmt::Debug for Coords {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

/// An immutable discrete action set: points in unit-cube and box coordinates, their
/// node keys and levels, a version, and an exact K-NN index.
pub struct PointSet {
    dims: usize,
    version: u64,
    bounds: Bounds,
    /// Row-major unit-cube points: built eagerly unless the index holds them.
    unit: OnceLock<Vec<f64>>,
    boxed: OnceLock<Vec<f64>>,
    keys: Vec<u64>,
    levels: Vec<u8>,
    index: Index,
}

impl std::fmt::Debug for PointSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PointSet")
            .field("dims", &self.dims)
            .field("version", &self.version)
            .field("len", &self.len())
            .finish_non_exhaustive()
    }
}

impl PointSet {
    /// Snapshots the nodes of `tree` as the action set `version` over `bounds`.
    ///
    /// # Panics
    /// If `bounds` and `tree` disagree on dims.
    pub fn from_tree(tree: &Tree, bounds: &Bounds, version: u64) -> Self {
        let n = tree.dims();
        assert_eq!(bounds.dims(), n, "bounds and tree dims differ");
        let mut unit = vec![0.0; tree.len() * n];
        let mut keys = Vec::with_capacity(tree.len());
        let mut levels = Vec::with_capacity(tree.len());
        let mut rows = unit.chunks_exact_mut(n);
        tree.for_each_node(|node| {
            node.write_point(rows.next().expect("one row per node"));
            keys.push(node.id());
            levels.push(node.level());
        });
        Self::from_parts(n, unit, keys, levels, bounds, version)
    }

    /// A set from arbitrary distinct unit-cube points (for baselines and tests); keys are
    /// the point indices in the set's (sorted) order.
    ///
    /// # Panics
    /// If `unit` is empty or ragged.
    pub fn from_unit_points(dims: usize, unit: &[f64], bounds: &Bounds, version: u64) -> Self {
        assert!(
            !unit.is_empty() && unit.len().is_multiple_of(dims),
            "points must be dims-packed rows"
        );
        let len = unit.len() / dims;
        let mut set =
            Self::from_parts(dims, unit.to_vec(), vec![0; len], vec![0; len], bounds, version);
        set.keys = (0..len as u64).collect();
        set
    }

    /// A set from unit-cube points that keep the keys and levels of the tree nodes they
    /// came from (a refined set, [`crate::refine`]): the points may lie off the lattice,
    /// the K-NN index is the same exact one.
    ///
    /// # Panics
    /// If `unit` is empty or ragged, or `keys` and `levels` do not have one entry per
    /// point.
    pub fn from_keyed_points(
        dims: usize,
        unit: Vec<f64>,
        keys: Vec<u64>,
        levels: Vec<u8>,
        bounds: &Bounds,
        version: u64,
    ) -> Self {
        assert!(
            !unit.is_empty() && unit.len().is_multiple_of(dims),
            "points must be dims-packed rows"
        );
        assert_eq!(bounds.dims(), dims, "bounds and points dims differ");
        let len = unit.len() / dims;
        assert!(keys.len() == len && levels.len() == len, "one key and level per point");
        Self::from_parts(dims, unit, keys, levels, bounds, version)
    }

    fn from_parts(
        n: usize,
        unit: Vec<f64>,
        keys: Vec<u64>,
        levels: Vec<u8>,
        bounds: &Bounds,
        version: u64,
    ) -> Self {
        let row = |i: u32| &unit[i as usize * n..(i as usize + 1) * n];
        let mut order: Vec<u32> = (0..keys.len() as u32).collect();
        order.sort_unstable_by(|&a, &b| {
            row(a)
                .iter()
                .zip(row(b))
                .map(|(x, y)| x.total_cmp(y))
                .find(|o| o.is_ne())
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        let mut sorted = Vec::with_capacity(unit.len());
        for &i in &order {
            sorted.extend_from_slice(row(i));
        }
        let keys: Vec<u64> = order.iter().map(|&i| keys[i as usize]).collect();
        let levels: Vec<u8> = order.iter().map(|&i| levels[i as usize]).collect();
        let unit = sorted;
        let len = keys.len();
        let index = if n == 1 {
            Index::Line
        } else if len <= SCAN_MAX_POINTS {
            Index::Scan
        } else if n <= KIDDO_MAX_DIMS {
            Index::Kd(build_kd(n, &unit))
        } else {
            Index::Blocks(BlockIndex::new(n, &unit))
        };
        let unit = match index {
            Index::Blocks(_) => OnceLock::new(),
            _ => OnceLock::from(unit),
        };
        Self {
            dims: n,
            version,
            bounds: bounds.clone(),
            unit,
            boxed: OnceLock::new(),
            keys,
            levels,
            index,
        }
    }

    /// Writes point `i`'s unit-cube coordinates into `out`.
    #[inline]
    fn write_unit(&self, i: usize, out: &mut [f64]) {
        match (&self.index, self.unit.get()) {
            (_, Some(unit)) => out.copy_from_slice(&unit[i * self.dims..(i + 1) * self.dims]),
            (Index::Blocks(b), None) => {
                for (j, o) in out.iter_mut().enumerate() {
                    *o = b.coord(i, j);
                }
            }
            (_, None) => unreachable!("only a blocked set holds no row-major points"),
        }
    }

    /// Heap bytes of the points, keys, levels and index (not of row-major copies made
    /// on request), for the memory-per-point figure.
    pub fn heap_bytes(&self) -> usize {
        let index = match &self.index {
            Index::Blocks(b) => b.heap_bytes(),
            // kiddo's tree stores each point once more, plus its indices.
            Index::Kd(_) => self.len() * (self.dims * 8 + 4),
            Index::Line | Index::Scan => 0,
        };
        let own = match &self.index {
            Index::Blocks(_) => 0,
            _ => self.unit.get().map_or(0, |u| u.capacity() * 8),
        };
        index + own + self.keys.capacity() * 8 + self.levels.capacity()
    }

    pub fn dims(&self) -> usize {
        self.dims
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Unit-cube coordinates, packed row-major. A set indexed by blocks builds them on
    /// the first call and keeps them.
    pub fn unit_points(&self) -> &[f64] {
        self.unit.get_or_init(|| {
            let mut unit = vec![0.0; self.len() * self.dims];
            for (i, row) in unit.chunks_exact_mut(self.dims).enumerate() {
                self.write_unit(i, row);
            }
            unit
        })
    }

    /// Box coordinates, packed row-major, built on the first call and kept.
    pub fn box_points(&self) -> &[f64] {
        self.boxed.get_or_init(|| {
            let mut boxed = vec![0.0; self.len() * self.dims];
            for (i, row) in boxed.chunks_exact_mut(self.dims).enumerate() {
                row.copy_from_slice(&self.box_point(i));
            }
            boxed
        })
    }

    /// Point `i` in the unit cube.
    pub fn unit_point(&self, i: usize) -> Coords {
        let mut c = Coords { values: [0.0; Limits::HARD_MAX_DIMS], len: self.dims };
        self.write_unit(i, &mut c.values[..self.dims]);
        c
    }

    /// Point `i` in the box: computed from its unit-cube point, as `box_points` holds it.
    pub fn box_point(&self, i: usize) -> Coords {
        let u = self.unit_point(i);
        let mut c = Coords { values: [0.0; Limits::HARD_MAX_DIMS], len: self.dims };
        self.bounds.to_box(&u, &mut c.values[..self.dims]);
        c
    }

    /// Row `i` of the row-major points of a set that keeps them.
    #[inline]
    fn row(&self, i: usize) -> &[f64] {
        let unit = self.unit.get().expect("kept by every index but the blocked one");
        &unit[i * self.dims..(i + 1) * self.dims]
    }

    pub fn keys(&self) -> &[u64] {
        &self.keys
    }

    pub fn levels(&self) -> &[u8] {
        &self.levels
    }

    /// The `min(k, len)` nearest points to `q` (unit-cube coordinates), nearest first,
    /// ties by index. The result lives in `scratch` until the next call.
    ///
    /// # Panics
    /// If `q` does not have `dims` values or `k == 0`.
    pub fn nearest<'s>(&self, q: &[f64], k: usize, scratch: &'s mut Scratch) -> &'s [Neighbour] {
        assert_eq!(q.len(), self.dims, "query has the wrong dims");
        assert!(k > 0, "k must be >= 1");
        let k = k.min(self.len());
        let out = &mut scratch.neighbours;
        out.clear();
        match &self.index {
            Index::Line => self.nearest_on_line(q[0], k, out),
            Index::Scan => {
                out.extend(
                    (0..self.len())
                        .map(|i| Neighbour { index: i as u32, dist2: dist2(self.row(i), q) }),
                );
                if k < out.len() {
                    out.select_nth_unstable_by(k - 1, by_distance_then_index);
                    out.truncate(k);
                }
                out.sort_unstable_by(by_distance_then_index);
            }
            Index::Kd(kd) => {
                // Ask for one more than k: if the (k+1)-th is strictly farther than the
                // k-th, the k returned are exactly the k nearest; otherwise a tie sits on
                // the boundary and every point at that distance must be considered.
                let want = (k + 1).min(self.len());
                kd.nearest_n(q, want, &mut scratch.candidates);
                out.extend(
                    scratch
                        .candidates
                        .iter()
                        .map(|&i| Neighbour { index: i, dist2: dist2(self.row(i as usize), q) }),
                );
                out.sort_unstable_by(by_distance_then_index);
                if out.len() > k && out[k].dist2 <= out[k - 1].dist2 {
                    let boundary = out[k - 1].dist2;
                    // kiddo sums in the same axis order, but leave room for rounding.
                    kd.within(q, boundary * (1.0 + 1e-9) + 1e-300, &mut scratch.candidates);
                    out.clear();
                    out.extend(scratch.candidates.iter().filter_map(|&i| {
                        let d2 = dist2(self.row(i as usize), q);
                        (d2 <= boundary).then_some(Neighbour { index: i, dist2: d2 })
                    }));
                    out.sort_unstable_by(by_distance_then_index);
                }
                out.truncate(k);
            }
            Index::Blocks(b) => b.nearest(q, k, &mut scratch.blocks, out),
        }
        out
    }

    fn nearest_on_line(&self, x: f64, k: usize, out: &mut Vec<Neighbour>) {
        let pts = self.unit_points();
        // `right` is the first point >= x; walk outward, preferring the left (lower index)
        // on equal distance, which is the brute-force tie order.
        let mut right = pts.partition_point(|&p| p < x);
        let mut left = right;
        while out.len() < k {
            let dl = (left > 0).then(|| (x - pts[left - 1]) * (x - pts[left - 1]));
            let dr = (right < pts.len()).then(|| (pts[right] - x) * (pts[right] - x));
            match (dl, dr) {
                (Some(a), Some(b)) if a <= b => {
                    left -= 1;
                    out.push(Neighbour { index: left as u32, dist2: a });
                }
                (Some(a), None) => {
                    left -= 1;
                    out.push(Neighbour { index: left as u32, dist2: a });
                }
                (_, Some(b)) => {
                    out.push(Neighbour { index: right as u32, dist2: b });
                    right += 1;
                }
                (None, None) => break,
            }
        }
    }

    /// Squared distance from `q` (unit-cube coordinates) to its exact nearest point.
    pub fn nearest_dist2(&self, q: &[f64]) -> f64 {
        self.nearest_dist2_with(q, &mut Scratch::default())
    }

    /// [`PointSet::nearest_dist2`] reusing `scratch`, for a stream of queries.
    pub fn nearest_dist2_with(&self, q: &[f64], scratch: &mut Scratch) -> f64 {
        match &self.index {
            Index::Kd(kd) => kd.nearest_dist2(q),
            Index::Scan => {
                (0..self.len()).map(|i| dist2(self.row(i), q)).fold(f64::INFINITY, f64::min)
            }
            Index::Line => {
                let unit = self.unit_points();
                let right = unit.partition_point(|&p| p < q[0]);
                let d = |i: usize| (unit[i] - q[0]) * (unit[i] - q[0]);
                let left = right.checked_sub(1).map_or(f64::INFINITY, d);
                unit.get(right).map_or(left, |_| left.min(d(right)))
            }
            Index::Blocks(b) => {
                b.nearest(q, 1, &mut scratch.blocks, &mut scratch.neighbours);
                scratch.neighbours[0].dist2
            }
        }
    }

    /// One exact nearest point of `q`: its distance is the nearest distance, but on a
    /// tie it may be any of the tied points (deterministically for a given set). For
    /// passes that need the owner of each sample and not the tie order (the
    /// refinement's assignments): cheaper than [`PointSet::nearest`] with `k = 1`.
    pub fn nearest_one_with(&self, q: &[f64], scratch: &mut Scratch) -> Neighbour {
        let index = match &self.index {
            Index::Kd(kd) => kd.nearest_one(q),
            _ => return self.nearest(q, 1, scratch)[0],
        };
        Neighbour { index, dist2: dist2(self.row(index as usize), q) }
    }

    /// Mean `EF(distance)` from each sample (unit-cube, packed rows) to its exact nearest
    /// point: the error an agent acting through K-NN experiences.
    pub fn mean_error(&self, samples: &[f64], error_fn: ErrorFn) -> f64 {
        let count = samples.len() / self.dims;
        if count == 0 {
            return 0.0;
        }
        let mut scratch = Scratch::default();
        let total: f64 = samples
            .chunks_exact(self.dims)
            .map(|x| error_fn.of_squared(self.nearest_dist2_with(x, &mut scratch)))
            .sum();
        total / count as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Limits, TreeConfig};

    fn tree_set(dims: usize, size: usize) -> PointSet {
        let l = Limits::default();
        let cfg = TreeConfig { dims, size, error_fn: ErrorFn::Square, max_depth: 20 };
        PointSet::from_tree(&Tree::new(cfg, &l).unwrap(), &Bounds::unit(dims, &l).unwrap(), 1)
    }

    #[test]
    fn lattice_ties_follow_the_oracle() {
        // Queries on the lattice's symmetry planes tie heavily; every path must agree.
        for (dims, size) in [(1, 255), (2, 21), (2, 341), (3, 585)] {
            let set = tree_set(dims, size);
            let mut s = Scratch::default();
            for q in [vec![0.5; dims], vec![0.25; dims], vec![0.0; dims], vec![0.3125; dims]] {
                for k in [1, 2, 5, 9, 25] {
                    let got = set.nearest(&q, k, &mut s).to_vec();
                    let want = crate::testing::brute_force_nearest(
                        set.unit_points(),
                        dims,
                        &q,
                        k.min(set.len()),
                    );
                    assert_eq!(got, want, "dims {dims} size {size} q {q:?} k {k}");
                }
            }
        }
    }

    #[test]
    fn nearest_distance_agrees_with_the_oracle_on_every_index() {
        for (dims, size) in [(1, 255), (2, 21), (3, 585)] {
            let set = tree_set(dims, size);
            for i in 0..200 {
                let q: Vec<f64> =
                    (0..dims).map(|j| ((i * 37 + j * 11) % 101) as f64 / 100.0).collect();
                let want =
                    crate::testing::brute_force_nearest(set.unit_points(), dims, &q, 1)[0].dist2;
                assert!((set.nearest_dist2(&q) - want).abs() <= 1e-15, "dims {dims} q {q:?}");
            }
        }
    }

    #[test]
    fn k_above_len_returns_everything() {
        let set = tree_set(2, 5);
        assert_eq!(set.nearest(&[0.1, 0.1], 50, &mut Scratch::default()).len(), 5);
    }

    #[test]
    fn points_are_exported_to_the_box() {
        let l = Limits::default();
        let cfg = TreeConfig { dims: 1, size: 3, error_fn: ErrorFn::Square, max_depth: 20 };
        let b = Bounds::new(vec![-10.0], vec![10.0], &l).unwrap();
        let set = PointSet::from_tree(&Tree::new(cfg, &l).unwrap(), &b, 7);
        assert_eq!(set.box_points(), &[-5.0, 0.0, 5.0]);
        assert_eq!(set.version(), 7);
    }
}
