//! The adaptation update (thesis 4.1.3-4.1.4) and the default, demand-driven version of
//! it. Both modes share the frame: the mean node error `m` as the pruning threshold,
//! cutting only the outer layer, growing in descending error order, one level per
//! region per update, then forgetting the errors.
//!
//! What the demand mode changes, and why:
//! - Growth goes first to cells that samples fell in (their walks stopped there); the
//!   thesis's suggestions (thesis 4.1.3) only spend what is left.
//! - An update prunes only what it grows into. The thesis cuts every leaf under `m`
//!   first and then grows as far as its suggestions reach, so the tree shrinks whenever
//!   they run out (samples piled on a bound or a corner, identical samples: the thesis
//!   notes the shortfall in 4.1.4). Here leaves under `m` are cut, the growth runs, and
//!   then the cut leaves the growth did not need come back, costliest first.
//! - A tree below k (the initial tree is one level short of k, thesis 4.1.7) is filled:
//!   first cells samples fell in, by their error, then breadth-first, so every point k
//!   buys is placed. Only the depth limit can leave it short, and the report says so.

use rustc_hash::FxHashMap;

use super::{Children, Expansion, Tree, UpdateReport, NONE};

impl Tree {
    /// One adaptation update by the tree's [`Expansion`] mode: prune leaves whose error
    /// after the cut is below the mean node error, grow in descending error order, reset
    /// the errors. Each region loses or gains at most one level.
    pub fn update(&mut self) -> UpdateReport {
        let before = self.fingerprint;
        let size_before = self.len;
        let samples = self.fed;
        let walk_mean_error = if samples == 0 { 0.0 } else { self.fed_walk_error / samples as f64 };
        self.epoch = self.epoch.wrapping_add(1);

        let mut total = 0.0;
        self.for_each_node(|node| total += node.error());
        let mean = total / self.len as f64;

        let pruned = match self.rules.expansion {
            Expansion::Demand => self.update_demand(mean),
            Expansion::Thesis => self.update_thesis(mean),
        };

        self.reset();
        self.refresh_deepest();
        UpdateReport {
            pruned,
            expanded: self.len + pruned - size_before,
            size: self.len,
            unplaced: self.cfg.size - self.len,
            changed: self.fingerprint != before,
            mean_node_error: mean,
            samples,
            walk_mean_error,
        }
    }

    /// Forgets all accumulated errors.
    pub fn reset(&mut self) {
        self.error.iter_mut().for_each(|e| *e = 0.0);
        self.prune_error.iter_mut().for_each(|e| *e = 0.0);
        self.route.iter_mut().for_each(|e| *e = 0.0);
        self.fed = 0;
        self.fed_walk_error = 0.0;
        self.demand.clear();
        self.leaf_stats.clear();
        self.fed_samples.clear();
    }

    /// The outer layer's leaves whose cut costs less than `mean`, cut. Returns, per cut
    /// leaf, `(parent, branch) -> (pruning error, level)`.
    ///
    /// A leaf is kept, too, when the samples routed through it to an empty cell below
    /// (their nearest node being above it) carry at least `mean`: at least a node's
    /// worth of error waits behind it, and only through it can the next growth reach
    /// them. Samples that all coincide are the extreme case: every cut leaf is free,
    /// the one on their way included, and without this rule the tree would never move
    /// towards them. (Route error is only recorded in the demand mode.)
    pub(super) fn prune_outer_layer(&mut self, mean: f64) -> FxHashMap<u64, (f64, u8)> {
        let doomed: Vec<u32> = (0..self.alive.len() as u32)
            .filter(|&s| {
                let i = s as usize;
                self.alive[i]
                    && self.child_count[i] == 0
                    && self.prunable(s)
                    && self.prune_error[i] < mean
                    && self.route[i] < mean
            })
            .collect();
        let mut cut = FxHashMap::default();
        for &s in &doomed {
            let i = s as usize;
            let key = Children::sparse_key(self.parent[i], self.branch[i] as usize);
            cut.insert(key, (self.prune_error[i], self.level[i]));
            self.remove_leaf(s);
        }
        cut
    }

    /// Returns the number of nodes pruned for good.
    fn update_demand(&mut self, mean: f64) -> usize {
        if self.binary() {
            self.resolve_leaf_axes();
        }
        let cut = self.prune_outer_layer(mean);

        // Expand, hungriest node first.
        let mut keyed: Vec<(f64, u32)> = (0..self.alive.len() as u32)
            .filter(|&s| self.alive[s as usize] && self.error[s as usize] > 0.0)
            .map(|s| (self.error[s as usize], s))
            .collect();
        keyed.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let order: Vec<u32> = keyed.into_iter().map(|(_, s)| s).collect();
        let wanted = Wanted::new(&self.demand, self.alive.len());
        let mut budget = self.cfg.size - self.len;
        // Pass 1 grows only cells that samples fell in; pass 2, the thesis's rule, spends
        // what is left on every suggestion.
        for demand_driven in [true, false] {
            self.expand_pass(&order, &wanted, demand_driven, &mut budget);
            if demand_driven && self.binary() {
                self.deepen(&mut budget);
            }
        }

        // The cut leaves the growth did not need come back, costliest cut first (ties:
        // shallowest first, for coverage), so the update prunes only what it grew into.
        let mut back: Vec<(u64, f64, u8)> = cut
            .iter()
            .filter(|(&k, _)| {
                self.children.get(self.fanout, (k >> 32) as u32, k as u32 as usize) == NONE
            })
            .map(|(&k, &(e, l))| (k, e, l))
            .collect();
        back.sort_unstable_by(|a, b| b.1.total_cmp(&a.1).then(a.2.cmp(&b.2)).then(a.0.cmp(&b.0)));
        let restored = back.len().min(budget);
        for &(k, _, _) in &back[..restored] {
            self.grow_child((k >> 32) as u32, k as u32 as usize);
        }
        budget -= restored;
        if budget > 0 {
            self.fill(&wanted, &mut budget);
        }
        back.len() - restored
    }

    /// The binary split's growth below the cells grown in this update. One level of the
    /// 2^n tree halves every axis; a binary level halves one, so a region may gain up
    /// to `dims` binary levels per update, the same refinement as one 2^n level. Each
    /// round walks the update's samples again: the new leaves they end at choose their
    /// axis and the demand of each half (as in `resolve_leaf_axes`), and the demanded
    /// halves grow, hungriest first, while budget lasts.
    fn deepen(&mut self, budget: &mut usize) {
        let n = self.cfg.dims;
        let samples = std::mem::take(&mut self.fed_samples);
        let ef = self.cfg.error_fn;
        let mut path = Vec::new();
        let earlier = std::mem::take(&mut self.demand);
        // Each sample's walk end and nearest distance. Rounds only add nodes, so a walk
        // that ended at a node still without children ends there again with the same
        // nearest node: only the walks of samples whose end has grown are walked again.
        let mut walks: Vec<(u32, f64)> = Vec::with_capacity(samples.len() / n);
        for _ in 1..n {
            if *budget == 0 {
                break;
            }
            for (i, x) in samples.chunks_exact(n).enumerate() {
                let (end, best_d2) = match walks.get(i) {
                    Some(&(end, d2)) if self.child_count[end as usize] == 0 => (end, d2),
                    _ => {
                        let w = self.walk(x, &mut path);
                        if i < walks.len() {
                            walks[i] = (w.end, w.best_d2);
                        } else {
                            walks.push((w.end, w.best_d2));
                        }
                        (w.end, w.best_d2)
                    }
                };
                let e = end as usize;
                if self.born[e] == self.epoch && self.child_count[e] == 0 && self.can_grow(end) {
                    self.record_leaf_sample(end, x, ef.of_squared(best_d2));
                }
            }
            self.resolve_leaf_axes();
            let mut wanted: Vec<(f64, u64)> = self.demand.drain().map(|(k, e)| (e, k)).collect();
            wanted.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            let mut grown = 0;
            for &(_, key) in &wanted {
                if *budget == 0 {
                    break;
                }
                let (s, b) = ((key >> 32) as u32, key as u32 as usize);
                if self.children.get(self.fanout, s, b) == NONE {
                    self.grow_child(s, b);
                    *budget -= 1;
                    grown += 1;
                }
            }
            if grown == 0 {
                break;
            }
        }
        self.demand = earlier;
        self.fed_samples = samples;
    }

    /// Spends budget a tree below k still has: cells samples fell in, by their error,
    /// then missing children breadth-first (shallowest nodes first, in slot order).
    fn fill(&mut self, wanted: &Wanted, budget: &mut usize) {
        let mut by_error: Vec<(u32, u32, f64)> = wanted.all().collect();
        by_error
            .sort_unstable_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(&b.0)).then(a.1.cmp(&b.1)));
        for &(d, b, _) in &by_error {
            if *budget == 0 {
                return;
            }
            // A slot freed by this update's cuts may hold a new node now: skip those.
            let original = self.alive[d as usize] && self.born[d as usize] != self.epoch;
            if original && self.can_grow(d) && self.children.get(self.fanout, d, b as usize) == NONE
            {
                self.grow_child(d, b as usize);
                *budget -= 1;
            }
        }
        let mut frontier: Vec<u32> =
            (0..self.alive.len() as u32).filter(|&s| self.alive[s as usize]).collect();
        frontier.sort_by_key(|&s| self.level[s as usize]);
        let mut i = 0;
        while *budget > 0 && i < frontier.len() {
            let s = frontier[i];
            i += 1;
            if !self.can_grow(s) {
                continue;
            }
            for b in 0..self.fanout {
                if *budget == 0 {
                    return;
                }
                if self.children.get(self.fanout, s, b) == NONE {
                    frontier.push(self.grow_child(s, b));
                    *budget -= 1;
                }
            }
        }
    }

    /// One pass over the nodes in descending error order (thesis 4.1.4, step 3). Each
    /// node suggests itself (all its missing children) and, through each existing
    /// child, the outer-layer node nearest to its own point (its one child pointing at
    /// that point). With `demand_driven`, only children whose cell received samples
    /// are grown, the hungriest first.
    fn expand_pass(
        &mut self,
        order: &[u32],
        wanted: &Wanted,
        demand_driven: bool,
        budget: &mut usize,
    ) {
        let demand_of = |d: u32, b: usize| wanted.of(d).iter().any(|w| w.0 as usize == b);
        let mut kids = Vec::new();
        let mut target = vec![0.0; self.cfg.dims];
        for &s in order {
            if *budget == 0 {
                break;
            }
            if !self.alive[s as usize] || self.born[s as usize] == self.epoch {
                continue;
            }
            if self.can_grow(s) && (self.child_count[s as usize] as usize) < self.fanout {
                if demand_driven {
                    for w in wanted.of(s) {
                        if *budget == 0 {
                            break;
                        }
                        if self.children.get(self.fanout, s, w.0 as usize) == NONE {
                            self.grow_child(s, w.0 as usize);
                            *budget -= 1;
                        }
                    }
                } else {
                    for b in 0..self.fanout {
                        if *budget == 0 {
                            break;
                        }
                        if self.children.get(self.fanout, s, b) == NONE {
                            self.grow_child(s, b);
                            *budget -= 1;
                        }
                    }
                }
            }
            self.write_point(s, &mut target);
            kids.clear();
            self.for_each_child(s, |c| kids.push(c));
            for &c in &kids {
                if *budget == 0 {
                    break;
                }
                if self.born[c as usize] == self.epoch {
                    continue;
                }
                if let Some((d, b)) = self.outer_towards(c, &target) {
                    if !demand_driven || demand_of(d, b) {
                        self.grow_child(d, b);
                        *budget -= 1;
                    }
                }
            }
        }
    }

    /// From `c` down towards `target` (a corner of `c`'s cell) through nodes that are
    /// not new in this update: the outer-layer node there and its missing branch, or
    /// `None` when the way is at the depth limit or already grown in this update.
    pub(super) fn outer_towards(&self, c: u32, target: &[f64]) -> Option<(u32, usize)> {
        let mut d = c;
        while self.can_grow(d) {
            let b = self.branch_towards_corner(d, target);
            match self.children.get(self.fanout, d, b) {
                NONE => return Some((d, b)),
                next if self.born[next as usize] == self.epoch => return None,
                next => d = next,
            }
        }
        None
    }

    /// Branch of `s` pointing at `target`, a corner of `s`'s cell (strictly off every
    /// split plane of `s`, so the comparison is exact).
    #[inline]
    fn branch_towards_corner(&self, s: u32, target: &[f64]) -> usize {
        if self.binary() {
            // The parent's point lies on a face of a binary child's cell, and may lie
            // on a descendant's split plane: the upper half then, as for samples.
            let a = self.grow_axis(s).expect("outer_towards walks growable nodes");
            return usize::from(target[a] >= self.point_coord(s, a));
        }
        let mut b = 0;
        for (j, &t) in target.iter().enumerate() {
            if t > self.point_coord(s, j) {
                b |= 1 << j;
            }
        }
        b
    }
}

/// The demand of a feed grouped by walk end (a counting sort by slot), each group
/// hungriest first, so a node finds its own in O(1).
struct Wanted {
    /// Group of slot `s`: `entries[start[s]..start[s + 1]]`.
    start: Vec<u32>,
    /// `(branch, error)`.
    entries: Vec<(u32, f64)>,
}

impl Wanted {
    fn new(demand: &FxHashMap<u64, f64>, slots: usize) -> Self {
        let mut start = vec![0u32; slots + 1];
        for &k in demand.keys() {
            start[(k >> 32) as usize + 1] += 1;
        }
        for s in 0..slots {
            start[s + 1] += start[s];
        }
        let mut next = start.clone();
        let mut entries = vec![(0u32, 0.0f64); demand.len()];
        for (&k, &v) in demand {
            let s = (k >> 32) as usize;
            entries[next[s] as usize] = (k as u32, v);
            next[s] += 1;
        }
        for s in 0..slots {
            let group = &mut entries[start[s] as usize..start[s + 1] as usize];
            if group.len() > 1 {
                group.sort_unstable_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            }
        }
        Self { start, entries }
    }

    fn of(&self, s: u32) -> &[(u32, f64)] {
        &self.entries[self.start[s as usize] as usize..self.start[s as usize + 1] as usize]
    }

    /// Every entry as `(walk end, branch, error)`.
    fn all(&self) -> impl Iterator<Item = (u32, u32, f64)> + '_ {
        (0..self.start.len() - 1)
            .flat_map(move |s| self.of(s as u32).iter().map(move |&(b, v)| (s as u32, b, v)))
    }
}
