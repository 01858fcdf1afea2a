//! The thesis mode ([`Expansion::Thesis`](super::Expansion)): evaluation and update as
//! the thesis describes them (4.1.2-4.1.4) and as its author's reference implementation
//! (the `adiscr` package's `Node.search`, `Tree.update`) runs them, so that one update
//! from the initial tree gives the reference's point set. Where the thesis's prose is
//! open, the reference decides:
//!
//! - **Who takes a sample's error.** The recursion returns upwards the nearest distance
//!   found below; a node on the walk takes `EF(its distance)` when it is strictly nearer
//!   than everything below it, otherwise it records `EF(its distance)` as the pruning
//!   error of the branch the walk took. The walk's last node takes its error only if it
//!   is no farther than every node above it (and than 1, the recursion's start value).
//!   So a walk whose distances do not shrink monotonically charges more than one node:
//!   not only "the nearest" of 4.1.2.
//! - **Split planes.** A sample on a node's split plane may go either way; the walk takes
//!   the first existing child in the order upper-before-lower, axis 0 outermost.
//! - **Pruning.** Leaves of the outer layer whose pruning error (their parent's record
//!   for them) is below the mean node error `m` (sum of node errors over the number of
//!   nodes) are cut, whatever the growth then needs: the tree can end an update short of
//!   k (thesis 4.1.4 says so; "it will be fixed on the next update").
//! - **Growth order.** Nodes with error, in descending error; equal errors in reverse
//!   pre-order (the reference sorts its pre-order list stably by ascending error and
//!   walks it from the end). A node grows its own missing children first, in the order
//!   upper-before-lower with axis 0 outermost (the reference's branch matrix read
//!   backwards), then, through each existing child in the matrix's order, the one child
//!   of that child's outer layer pointing at the node's point.
//!
//! Deliberate differences: the depth limit stops growth (the reference only stops at
//! the float precision floor); a tree of only the root does not count the root as cut
//! (the reference does and then grows one node too many); the coverage floor
//! ([`UpdateRules::min_level`](super::UpdateRules)) applies in this mode too. The
//! reference's initial tree comes from a level formula with `2n` branches per node,
//! which differs from the thesis's `s = sum 2^(n l)` above 2 dims; this mode starts, like
//! the demand mode, from the thesis's initial tree (4.1.1).

use super::{Tree, NONE, ROOT};

impl Tree {
    /// The reference's branch index `r` (axis 0 is the most significant bit) as this
    /// tree's branch (bit `j` is axis `j`).
    #[inline]
    fn branch_of_reference(&self, r: usize) -> usize {
        let n = self.cfg.dims;
        (0..n).fold(0, |b, j| b | (((r >> (n - 1 - j)) & 1) << j))
    }

    /// The first existing child of `s` among the branches whose closed cell holds `x`,
    /// in the reference's order.
    fn thesis_child(&self, s: u32, x: &[f64]) -> u32 {
        let mut base = 0usize;
        let mut ties = [0usize; 16];
        let mut m = 0;
        for (j, &xj) in x.iter().enumerate() {
            let p = self.point_coord(s, j);
            if xj > p {
                base |= 1 << j;
            } else if xj == p {
                ties[m] = j;
                m += 1;
            }
        }
        if m == 0 {
            return self.children.get(self.fanout, s, base);
        }
        // Tie axes in ascending order, the first outermost, upper before lower.
        for idx in 0..1usize << m {
            let mut b = base;
            for (q, &j) in ties[..m].iter().enumerate() {
                if (idx >> (m - 1 - q)) & 1 == 0 {
                    b |= 1 << j;
                }
            }
            let c = self.children.get(self.fanout, s, b);
            if c != NONE {
                return c;
            }
        }
        NONE
    }

    /// The thesis mode's evaluation; see the module docs. Returns the batch's walk error
    /// (`EF` of the nearest distance on each walk).
    pub(super) fn feed_thesis(&mut self, samples: &[f64], mut exact: Option<&mut Vec<f64>>) -> f64 {
        let ef = self.cfg.error_fn;
        let mut batch_error = 0.0;
        let mut path: Vec<(u32, f64)> = Vec::new();
        let mut scratch = super::feed::SearchScratch::default();
        for x in samples.chunks_exact(self.cfg.dims) {
            path.clear();
            let mut node = ROOT;
            let mut best_d2 = f64::INFINITY;
            // The recursion's running minimum starts at 1.
            let mut min_above = 1.0f64;
            scratch.path.clear();
            loop {
                let (d2, _, clear) = self.probe(node, x);
                scratch.path.push((node, clear));
                best_d2 = best_d2.min(d2);
                let d = d2.sqrt();
                path.push((node, d));
                let next = self.thesis_child(node, x);
                if next == NONE {
                    break;
                }
                if min_above > d {
                    min_above = d;
                }
                node = next;
            }
            let (leaf, leaf_d) = *path.last().expect("the walk holds the root");
            let min_all = if min_above > leaf_d { leaf_d } else { min_above };
            let weight = self.feed_weight;
            self.error[leaf as usize] +=
                ef.of_distance(if min_all == leaf_d { leaf_d } else { 0.0 }) * weight;
            let mut below = leaf_d;
            for i in (0..path.len() - 1).rev() {
                let (s, d) = path[i];
                if below > d {
                    self.error[s as usize] += ef.of_distance(d) * weight;
                    below = d;
                } else {
                    self.prune_error[path[i + 1].0 as usize] += ef.of_distance(d) * weight;
                }
            }
            batch_error += ef.of_distance(below);
            if let Some(out) = exact.as_deref_mut() {
                out.push(ef.of_squared(self.deep_search(x, leaf, best_d2, &mut scratch)));
            }
        }
        batch_error
    }

    /// The thesis mode's update after the mean node error; returns the number of nodes
    /// pruned for good (a cut leaf the growth grew again is not counted).
    pub(super) fn update_thesis(&mut self, mean: f64) -> usize {
        let cut = self.prune_outer_layer(mean);

        let rank = self.reference_preorder();
        let mut order: Vec<u32> = (0..self.alive.len() as u32)
            .filter(|&s| self.alive[s as usize] && self.error[s as usize] > 0.0)
            .collect();
        order.sort_unstable_by(|&a, &b| {
            self.error[b as usize]
                .total_cmp(&self.error[a as usize])
                .then(rank[b as usize].cmp(&rank[a as usize]))
        });

        let mut budget = self.cfg.size - self.len;
        let mut target = vec![0.0; self.cfg.dims];
        let mut kids = Vec::new();
        for &s in &order {
            if budget == 0 {
                break;
            }
            // The node itself, if it has missing children: all of them.
            if self.can_grow(s) && (self.child_count[s as usize] as usize) < self.fanout {
                for r in (0..self.fanout).rev() {
                    if budget == 0 {
                        break;
                    }
                    let b = self.branch_of_reference(r);
                    if self.children.get(self.fanout, s, b) == NONE {
                        self.grow_child(s, b);
                        budget -= 1;
                    }
                }
            }
            // Through each child that was there before the growth, in the matrix's order.
            self.write_point(s, &mut target);
            kids.clear();
            for r in 0..self.fanout {
                let c = self.children.get(self.fanout, s, self.branch_of_reference(r));
                if c != NONE && self.born[c as usize] != self.epoch {
                    kids.push(c);
                }
            }
            for &c in &kids {
                if budget == 0 {
                    break;
                }
                if let Some((d, b)) = self.outer_towards(c, &target) {
                    self.grow_child(d, b);
                    budget -= 1;
                }
            }
        }
        cut.keys()
            .filter(|&&k| {
                self.children.get(self.fanout, (k >> 32) as u32, k as u32 as usize) == NONE
            })
            .count()
    }

    /// Each live slot's position in the reference's pre-order (children in its branch
    /// matrix order), for breaking ties between equal errors as it does.
    fn reference_preorder(&self) -> Vec<u32> {
        let mut rank = vec![u32::MAX; self.alive.len()];
        let mut stack = vec![ROOT];
        let mut next = 0u32;
        while let Some(s) = stack.pop() {
            rank[s as usize] = next;
            next += 1;
            if self.child_count[s as usize] == 0 {
                continue;
            }
            // Pushed in reverse so that the lowest matrix index is visited first.
            for r in (0..self.fanout).rev() {
                let c = self.children.get(self.fanout, s, self.branch_of_reference(r));
                if c != NONE {
                    stack.push(c);
                }
            }
        }
        rank
    }
}
