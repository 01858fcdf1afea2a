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

/// The walk of one sample in the demand mode.
struct Walk {
    /// Where the walk stopped: the node whose child towards `x` is missing.
    end: u32,
    /// The missing branch of `end`.
    missing: usize,
    best: u32,
    best_d2: f64,
    /// Squared distance from `best`'s parent (NaN for the root).
    best_parent_d2: f64,
}

impl Tree {
    /// Branch of node `s` whose cell contains `x` (upper half on a split plane).
    #[inline]
    pub(super) fn branch_towards(&self, s: u32, x: &[f64]) -> usize {
        let mut b = 0;
        for (j, &xj) in x.iter().enumerate() {
            if xj >= self.point_coord(s, j) {
                b |= 1 << j;
            }
        }
        b
    }

    #[inline]
    fn walk(&self, x: &[f64]) -> Walk {
        let mut node = ROOT;
        let mut node_d2 = self.dist2(ROOT, x);
        let (mut best, mut best_d2, mut best_parent_d2) = (ROOT, node_d2, f64::NAN);
        loop {
            let b = self.branch_towards(node, x);
            let child = self.children.get(self.fanout, node, b);
            if child == NONE {
                return Walk { end: node, missing: b, best, best_d2, best_parent_d2 };
            }
            let d2 = self.dist2(child, x);
            if d2 < best_d2 {
                (best, best_d2, best_parent_d2) = (child, d2, node_d2);
            }
            (node, node_d2) = (child, d2);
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
        if self.fanout > super::children::DENSE_FANOUT_MAX {
            // Feeding does not change the set, so the exact pass may come first.
            self.exact_errors(samples, errors);
            return self.feed_inner(samples, None);
        }
        self.feed_inner(samples, Some(errors))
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
        self.fed_walk_error += batch_error;
        FeedReport {
            samples: count,
            walk_mean_error: if count == 0 { 0.0 } else { batch_error / count as f64 },
        }
    }

    /// The demand mode's evaluation. The nearest node on the walk takes the error, its
    /// parent the pruning error; the walk's end records the demand for its missing child.
    /// When the nearest node is above the walk's end, the end is the only way to the
    /// sample's cell: cutting it would cost nothing now but would lose the route, so the
    /// sample's error counts towards its pruning error too (samples that all coincide
    /// then still pull the tree towards them).
    fn feed_demand(&mut self, samples: &[f64], mut exact: Option<&mut Vec<f64>>) -> f64 {
        let ef = self.cfg.error_fn;
        let mut batch_error = 0.0;
        let mut stack = Vec::new();
        for x in samples.chunks_exact(self.cfg.dims) {
            let w = self.walk(x);
            let e = ef.of_squared(w.best_d2);
            if self.can_grow(w.end) {
                *self.demand.entry(Children::sparse_key(w.end, w.missing)).or_insert(0.0) += e;
                if w.end != w.best {
                    self.prune_error[w.end as usize] += e;
                }
            }
            self.error[w.best as usize] += e;
            if w.best != ROOT {
                self.prune_error[w.best as usize] += ef.of_squared(w.best_parent_d2);
            }
            batch_error += e;
            if let Some(out) = exact.as_deref_mut() {
                let level = self.level[w.end as usize];
                out.push(ef.of_squared(self.deep_search(x, level, w.best_d2, &mut stack)));
            }
        }
        batch_error
    }

    /// Squared distance from `x` to its exact nearest node, given the walk's nearest
    /// (`best_d2`) and the level its walk stopped at. See the module docs.
    pub(super) fn deep_search(
        &self,
        x: &[f64],
        walk_level: u8,
        mut best: f64,
        stack: &mut Vec<(u32, f64)>,
    ) -> f64 {
        if self.deepest[ROOT as usize] <= walk_level {
            return best;
        }
        stack.clear();
        stack.push((ROOT, 0.0));
        while let Some((s, bound)) = stack.pop() {
            if bound >= best {
                continue;
            }
            let child_level = self.level[s as usize] + 1;
            let w = self.cell[child_level as usize];
            let mut visit = |c: u32| {
                if self.deepest[c as usize] <= walk_level {
                    return;
                }
                // Squared distance from x to c's closed cell: a lower bound for its subtree.
                let base = c as usize * self.cfg.dims;
                let mut bd = 0.0;
                for (j, &xj) in x.iter().enumerate() {
                    let lo = self.coords[base + j] as f64 * w;
                    let d = if xj < lo {
                        lo - xj
                    } else if xj > lo + w {
                        xj - lo - w
                    } else {
                        0.0
                    };
                    bd += d * d;
                }
                if bd >= best {
                    return;
                }
                if child_level > walk_level {
                    best = best.min(self.dist2(c, x));
                }
                stack.push((c, bd));
            };
            if let Some(block) = self.children.dense_block(self.fanout, s) {
                for &c in block {
                    if c != NONE {
                        visit(c);
                    }
                }
            } else {
                let mut kids = Vec::new();
                self.for_each_child(s, |c| kids.push(c));
                kids.into_iter().for_each(&mut visit);
            }
        }
        best
    }

    /// Each sample's exact error: `EF` of the distance to its exact nearest point, as
    /// [`PointSet::mean_error`] would give it, into `errors` (one per sample). Up to 4
    /// dims the tree searches itself (see the module docs); above, where a node can have
    /// 2^16 branches, it builds a k-d tree over its points instead.
    pub fn exact_errors(&self, samples: &[f64], errors: &mut Vec<f64>) {
        let n = self.cfg.dims;
        assert_eq!(samples.len() % n, 0, "samples must be packed rows of dims values");
        let ef = self.cfg.error_fn;
        errors.clear();
        if self.fanout > super::children::DENSE_FANOUT_MAX {
            let unit = crate::Bounds::unit(n, &crate::Limits { max_dims: n, ..Default::default() })
                .expect("dims were validated by the tree");
            let set = PointSet::from_tree(self, &unit, 0);
            errors.extend(samples.chunks_exact(n).map(|x| ef.of_squared(set.nearest_dist2(x))));
            return;
        }
        let mut stack = Vec::new();
        errors.extend(samples.chunks_exact(n).map(|x| {
            let w = self.walk(x);
            let level = self.level[w.end as usize];
            ef.of_squared(self.deep_search(x, level, w.best_d2, &mut stack))
        }));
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
