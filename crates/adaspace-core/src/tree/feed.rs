//! Evaluation (thesis 4.1.2): feeding samples down the tree to accumulate node errors,
//! pruning errors and demand; and the exact nearest-point search, which needs no index.
//!
//! The exact search rests on one fact of the lattice: at every level, the centres of a
//! level's cells form a regular grid whose Voronoi cells are the cells themselves, so of
//! all level-`l` nodes the one whose cell holds `x` is the nearest. A sample's walk
//! visits that node at every level down to where it stops (level `L`), so only nodes
//! deeper than `L` can beat the walk's nearest. The search visits just the subtrees that
//! reach below `L` and whose cell is nearer than the best distance so far. On a full
//! tree it costs nothing beyond the walk; on an adapted one it looks at the few deep
//! neighbours of the sample's cell. That is what makes the driver's exact mean errors
//! cheap: no k-d tree is built per shape.

use super::{Children, Expansion, FeedReport, Tree, NONE, ROOT};
use crate::PointSet;

/// Reused buffers of the exact search, so that a pass over many samples allocates once.
#[derive(Debug, Default)]
pub(super) struct SearchScratch {
    stack: Vec<(u32, f64)>,
    near: Vec<(u32, f64)>,
    /// The last walk: each node and its clearance, the distance from `x` to the
    /// nearest face of its cell.
    pub(super) path: Vec<(u32, f64)>,
}

/// The walk of one sample in the demand mode.
pub(super) struct Walk {
    /// Where the walk stopped: the node whose child towards `x` is missing.
    pub(super) end: u32,
    /// The missing branch of `end`.
    pub(super) missing: usize,
    pub(super) best: u32,
    pub(super) best_d2: f64,
    /// Squared distance from `best`'s parent (NaN for the root).
    pub(super) best_parent_d2: f64,
}

impl Tree {
    /// For node `s` and a point `x` in its cell: the squared distance to its point, the
    /// branch whose cell holds `x` (upper half on a split plane) and the clearance of
    /// `x` (distance to the cell's nearest face), in one pass over the axes.
    #[inline]
    pub(super) fn probe(&self, s: u32, x: &[f64]) -> (f64, usize, f64) {
        if self.binary() {
            return self.probe_binary(s, x);
        }
        let n = x.len();
        let w = self.cell[self.level[s as usize] as usize];
        let coords = &self.coords[s as usize * n..(s as usize + 1) * n];
        let (mut d2, mut b, mut far) = (0.0, 0, 0.0f64);
        for (j, (&c, &xj)) in coords.iter().zip(x).enumerate() {
            // x - p >= 0 exactly when x >= p: the branch_towards rule.
            let d = xj - (c as f64 + 0.5) * w;
            if d >= 0.0 {
                b |= 1 << j;
            }
            d2 += d * d;
            far = far.max(d.abs());
        }
        (d2, b, 0.5 * w - far)
    }

    /// [`Tree::probe`] of a binary node, whose cell has a width per axis.
    #[inline]
    fn probe_binary(&self, s: u32, x: &[f64]) -> (f64, usize, f64) {
        let n = x.len();
        let coords = &self.coords[s as usize * n..(s as usize + 1) * n];
        let (mut d2, mut clear) = (0.0, f64::INFINITY);
        for (&code, &xj) in coords.iter().zip(x) {
            let (l, c) = super::split::decode(code);
            let w = self.cell[l as usize];
            let d = xj - (c as f64 + 0.5) * w;
            d2 += d * d;
            clear = clear.min(0.5 * w - d.abs());
        }
        (d2, self.binary_branch(s, x), clear)
    }

    /// The demand mode's walk; records the path in `path`.
    #[inline]
    pub(super) fn walk(&self, x: &[f64], path: &mut Vec<(u32, f64)>) -> Walk {
        if self.binary() {
            return self.walk_binary(x, path);
        }
        self.walk_probing(x, path)
    }

    /// [`Tree::walk`] of a binary tree. A child's point differs from its parent's on
    /// the parent's split axis only, so the walk keeps each axis's squared difference
    /// and clearance and recomputes only that axis's: a node costs a sum of the kept
    /// terms instead of a decode, a lookup and a product per axis. The terms are the
    /// ones [`Tree::probe_binary`] computes and are summed in the same axis order, so
    /// every distance is bit-identical to a probe's.
    fn walk_binary(&self, x: &[f64], path: &mut Vec<(u32, f64)>) -> Walk {
        path.clear();
        let n = x.len();
        let mut square = [0.0f64; crate::Limits::HARD_MAX_DIMS];
        let mut clearance = [0.0f64; crate::Limits::HARD_MAX_DIMS];
        let term = |s: u32, j: usize| {
            let (l, c) = super::split::decode(self.coords[s as usize * n + j]);
            let w = self.cell[l as usize];
            let d = x[j] - (c as f64 + 0.5) * w;
            (d * d, 0.5 * w - d.abs())
        };
        let (square, clearance) = (&mut square[..n], &mut clearance[..n]);
        for j in 0..n {
            (square[j], clearance[j]) = term(ROOT, j);
        }
        let sum = |square: &[f64]| {
            let mut d2 = 0.0;
            for &t in square {
                d2 += t;
            }
            d2
        };
        let clear = |clearance: &[f64]| clearance.iter().fold(f64::INFINITY, |m, &c| m.min(c));
        let mut node = ROOT;
        let mut node_d2 = sum(square);
        path.push((ROOT, clear(clearance)));
        let (mut best, mut best_d2, mut best_parent_d2) = (ROOT, node_d2, f64::NAN);
        loop {
            let b = self.binary_branch(node, x);
            let child = if self.child_count[node as usize] == 0 {
                NONE
            } else {
                self.children.get(self.fanout, node, b)
            };
            if child == NONE {
                return Walk { end: node, missing: b, best, best_d2, best_parent_d2 };
            }
            let axis = self.axis[node as usize];
            if axis == super::split::NO_AXIS {
                for j in 0..n {
                    (square[j], clearance[j]) = term(child, j);
                }
            } else {
                let a = axis as usize;
                (square[a], clearance[a]) = term(child, a);
            }
            let d2 = sum(square);
            path.push((child, clear(clearance)));
            if d2 < best_d2 {
                (best, best_d2, best_parent_d2) = (child, d2, node_d2);
            }
            (node, node_d2) = (child, d2);
        }
    }

    /// [`Tree::walk`] by probing every node on the way.
    #[inline]
    pub(super) fn walk_probing(&self, x: &[f64], path: &mut Vec<(u32, f64)>) -> Walk {
        path.clear();
        let mut node = ROOT;
        let (mut node_d2, mut b, clear) = self.probe(ROOT, x);
        path.push((ROOT, clear));
        let (mut best, mut best_d2, mut best_parent_d2) = (ROOT, node_d2, f64::NAN);
        loop {
            // A binary leaf has no axis to name a missing branch by: its samples are
            // summed per axis instead (`record_leaf_sample`).
            let child = if self.child_count[node as usize] == 0 {
                NONE
            } else {
                self.children.get(self.fanout, node, b)
            };
            if child == NONE {
                return Walk { end: node, missing: b, best, best_d2, best_parent_d2 };
            }
            let (d2, next, clear) = self.probe(child, x);
            path.push((child, clear));
            if d2 < best_d2 {
                (best, best_d2, best_parent_d2) = (child, d2, node_d2);
            }
            (node, node_d2, b) = (child, d2, next);
        }
    }

    /// Feeds a batch of samples (unit-cube coordinates, packed row-major), accumulating
    /// node errors, pruning errors and demand (thesis 4.1.2) by the rules of the tree's
    /// [`Expansion`] mode. Costs O(depth) per sample.
    ///
    /// # Panics
    /// If `samples.len()` is not a multiple of `dims`; callers validate first.
    pub fn feed(&mut self, samples: &[f64]) -> FeedReport {
        self.feed_inner(samples, None)
    }

    /// [`Tree::feed`] that also writes each sample's exact error, `EF` of the distance to
    /// its exact nearest point of the set as it was fed, into `errors` (one per sample):
    /// the walk is shared, so this is cheaper than a feed and a separate exact pass.
    pub fn feed_exact(&mut self, samples: &[f64], errors: &mut Vec<f64>) -> FeedReport {
        errors.clear();
        if self.searches_by_point_set() {
            // Feeding does not change the set, so the exact pass may come first.
            self.exact_errors(samples, errors);
            return self.feed_inner(samples, None);
        }
        self.feed_inner(samples, Some(errors))
    }

    /// [`Tree::feed`] of a past batch whose samples count `weight` each (in `(0, 1]`) in
    /// the node errors, pruning errors, route errors and demand: how decayed statistics
    /// ([`crate::DecayedHistory`]) enter an update. Evaluated on the tree as it is now,
    /// so a statistic never belongs to a node that the batch's own update removed. The
    /// binary split's re-walk below new leaves (`deepen`) uses the unweighted feeds only.
    ///
    /// # Panics
    /// If `weight` is not in `(0, 1]`, or as [`Tree::feed`].
    pub fn feed_weighted(&mut self, samples: &[f64], weight: f64) -> FeedReport {
        assert!(weight > 0.0 && weight <= 1.0, "a feed weight is in (0, 1], got {weight}");
        let fed_samples = std::mem::take(&mut self.fed_samples);
        self.feed_weight = weight;
        let report = self.feed_inner(samples, None);
        self.feed_weight = 1.0;
        self.fed_samples = fed_samples;
        report
    }

    fn feed_inner(&mut self, samples: &[f64], exact: Option<&mut Vec<f64>>) -> FeedReport {
        let n = self.cfg.dims;
        assert_eq!(samples.len() % n, 0, "samples must be packed rows of dims values");
        let count = samples.len() / n;
        let batch_error = match self.rules.expansion {
            Expansion::Demand => self.feed_demand(samples, exact),
            Expansion::Thesis => self.feed_thesis(samples, exact),
        };
        self.fed += count;
        self.fed_walk_error += batch_error * self.feed_weight;
        if self.binary() && self.feed_weight == 1.0 {
            self.fed_samples.extend_from_slice(samples);
        }
        FeedReport {
            samples: count,
            walk_mean_error: if count == 0 { 0.0 } else { batch_error / count as f64 },
        }
    }

    /// The demand mode's evaluation. The nearest node on the walk takes the error, its
    /// parent the pruning error; the walk's end records the demand for its missing child.
    /// When the nearest node is above the walk's end, the end is the only way to the
    /// sample's cell: cutting it would cost nothing now but would lose the route. The
    /// sample's error is recorded as the end's route error, which keeps it from being cut
    /// when it carries a node's worth of error (see `prune_outer_layer`).
    fn feed_demand(&mut self, samples: &[f64], mut exact: Option<&mut Vec<f64>>) -> f64 {
        let ef = self.cfg.error_fn;
        let mut batch_error = 0.0;
        let mut scratch = SearchScratch::default();
        // About one demand entry per sample at most; growing the map by rehashing cost
        // more than reserving.
        self.demand.reserve((samples.len() / self.cfg.dims).min(self.cfg.size * 4));
        for x in samples.chunks_exact(self.cfg.dims) {
            let w = self.walk(x, &mut scratch.path);
            let e = ef.of_squared(w.best_d2);
            let weighted = e * self.feed_weight;
            if self.can_grow(w.end) {
                if self.binary() && self.child_count[w.end as usize] == 0 {
                    self.record_leaf_sample(w.end, x, weighted);
                } else {
                    *self.demand.entry(Children::sparse_key(w.end, w.missing)).or_insert(0.0) +=
                        weighted;
                }
                if w.end != w.best {
                    self.route[w.end as usize] += weighted;
                }
            }
            self.error[w.best as usize] += weighted;
            if w.best != ROOT {
                self.prune_error[w.best as usize] +=
                    ef.of_squared(w.best_parent_d2) * self.feed_weight;
            }
            batch_error += e;
            if let Some(out) = exact.as_deref_mut() {
                out.push(ef.of_squared(self.deep_search(x, w.end, w.best_d2, &mut scratch)));
            }
        }
        batch_error
    }

    /// Squared distance from `x` to its exact nearest node, given the walk's nearest
    /// (`best_d2`), the node its walk stopped at, and the walk's path in `scratch`. See
    /// the module docs.
    pub(super) fn deep_search(
        &self,
        x: &[f64],
        walk_end: u32,
        mut best: f64,
        scratch: &mut SearchScratch,
    ) -> f64 {
        let walk_level = self.level[walk_end as usize];
        // Every candidate lies in the ball of radius sqrt(best) around x, so the search
        // starts at the deepest node of the walk whose cell holds that ball (with a
        // margin against rounding: a doubtful case starts higher).
        let need = best * (1.0 + 1e-9);
        let top = scratch
            .path
            .iter()
            .rev()
            .find(|&&(_, clear)| clear > 0.0 && clear * clear > need)
            .map_or(ROOT, |&(s, _)| s);
        if self.deepest[top as usize] <= walk_level {
            return best;
        }
        let SearchScratch { stack, near, .. } = scratch;
        stack.clear();
        stack.push((top, 0.0));
        while let Some((s, bound)) = stack.pop() {
            if bound >= best {
                continue;
            }
            let child_level = self.level[s as usize] + 1;
            let w = self.cell[child_level as usize];
            near.clear();
            let mut visit = |c: u32| {
                if self.deepest[c as usize] <= walk_level {
                    return;
                }
                // Every point of c's subtree is the centre of a cell of c at a level down
                // to deepest[c], so it keeps half that level's width off c's faces: the
                // squared distance from x to c's cell shrunk by that much is a lower bound.
                let base = c as usize * self.cfg.dims;
                let margin = 0.5 * self.cell[self.deepest[c as usize] as usize];
                let mut bd = 0.0;
                for (j, &xj) in x.iter().enumerate() {
                    let lo = self.coords[base + j] as f64 * w + margin;
                    let hi = lo + w - 2.0 * margin;
                    let d = if xj < lo {
                        lo - xj
                    } else if xj > hi {
                        xj - hi
                    } else {
                        0.0
                    };
                    bd += d * d;
                }
                if bd < best {
                    near.push((c, bd));
                }
            };
            if let Some(block) = self.children.dense_block(self.fanout, s) {
                // A cheap first cut for all children at once: the squared distance from x
                // to each child's (unshrunk) cell is a sum of one per-axis term for the
                // lower or upper half, so child b's is child (b without its lowest bit)'s
                // plus one difference. Only the children that pass get the exact test.
                let base = s as usize * self.cfg.dims;
                let mut half = [(0.0f64, 0.0f64); 4];
                let mut coarse = [0.0f64; 16];
                for (j, &xj) in x.iter().enumerate() {
                    let lo = self.coords[base + j] as f64 * (2.0 * w);
                    let mid = lo + w;
                    let gap = |a: f64, b: f64| {
                        let d = if xj < a {
                            a - xj
                        } else if xj > b {
                            xj - b
                        } else {
                            0.0
                        };
                        d * d
                    };
                    half[j] = (gap(lo, mid), gap(mid, mid + w));
                    coarse[0] += half[j].0;
                }
                for b in 1..block.len() {
                    let j = b.trailing_zeros() as usize;
                    coarse[b] = coarse[b & (b - 1)] + (half[j].1 - half[j].0);
                }
                // Summed in another order than a direct sum: keep borderline cells.
                let cut = best * (1.0 + 1e-12);
                for (b, &c) in block.iter().enumerate() {
                    if c != NONE && coarse[b] < cut {
                        visit(c);
                    }
                }
            } else {
                let mut kids = Vec::new();
                self.for_each_child(s, |c| kids.push(c));
                kids.into_iter().for_each(&mut visit);
            }
            // Nearest cell last on the stack, so it is searched first and the bound
            // shrinks before the farther ones are looked at.
            if near.len() > 1 {
                near.sort_unstable_by(|a, b| b.1.total_cmp(&a.1));
            }
            for &(c, bd) in near.iter() {
                if child_level > walk_level {
                    best = best.min(self.dist2(c, x));
                }
                stack.push((c, bd));
            }
        }
        best
    }

    /// Each sample's exact error: `EF` of the distance to its exact nearest point, as
    /// [`PointSet::mean_error`] would give it, into `errors` (one per sample). The 2^n
    /// tree up to 4 dims searches itself (see the module docs); above, where a node can
    /// have 2^16 branches, and under the binary split, whose levels are no grids, it
    /// builds the point set's index over its points instead.
    pub fn exact_errors(&self, samples: &[f64], errors: &mut Vec<f64>) {
        let n = self.cfg.dims;
        assert_eq!(samples.len() % n, 0, "samples must be packed rows of dims values");
        let ef = self.cfg.error_fn;
        errors.clear();
        if self.searches_by_point_set() {
            let unit = crate::Bounds::unit(n, &crate::Limits { max_dims: n, ..Default::default() })
                .expect("dims were validated by the tree");
            let set = PointSet::from_tree(self, &unit, 0);
            let mut scratch = crate::Scratch::default();
            errors.extend(
                samples
                    .chunks_exact(n)
                    .map(|x| ef.of_squared(set.nearest_dist2_with(x, &mut scratch))),
            );
            return;
        }
        let mut scratch = SearchScratch::default();
        errors.extend(samples.chunks_exact(n).map(|x| {
            let w = self.walk(x, &mut scratch.path);
            ef.of_squared(self.deep_search(x, w.end, w.best_d2, &mut scratch))
        }));
    }

    pub(crate) fn searches_by_point_set(&self) -> bool {
        self.binary() || self.fanout > super::children::DENSE_FANOUT_MAX
    }

    /// Mean exact error over `samples` (0 for none): [`PointSet::mean_error`] without
    /// building a point set.
    pub fn mean_error(&self, samples: &[f64]) -> f64 {
        let mut errors = Vec::new();
        self.exact_errors(samples, &mut errors);
        if errors.is_empty() {
            0.0
        } else {
            errors.iter().sum::<f64>() / errors.len() as f64
        }
    }
}
