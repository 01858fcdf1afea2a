//! The adaptive 2^n-ary tree over the unit cube (thesis 4.1; `docs/ALGORITHM.md`).
//!
//! Every node is a discrete point: the centre of its cube. A node is identified by its
//! level `l` and integer lattice coordinates `c` (`0 <= c[j] < 2^l`); its point is
//! `(c + 0.5) / 2^l` and its child in branch `b` (bit `j` of `b` = upper half on axis
//! `j`) has coordinates `2c + bit_j(b)`. Points are therefore fixed for ever: adaptation
//! only chooses which lattice nodes exist.
//!
//! Storage is an arena of parallel vectors indexed by slot (no `Rc`/`Box` graph); child
//! lookup is in [`children`]. What the tree does is split by job: [`feed`] (evaluation,
//! thesis 4.1.2, and the exact nearest-point search), [`update`] (the default,
//! demand-driven update), [`thesis`] (the thesis's update as its reference
//! implementation runs it), [`snapshot`] (the serialized form), [`keys`] (ids, sizes).
//!
//! Choices the thesis leaves open, made here for the default [`Expansion::Demand`] mode
//! (the thesis mode's choices are listed in [`thesis`]):
//! - A sample on a split plane goes to the upper half (cells are half-open
//!   `[lo, hi)`, the last one closed at 1). Such a sample is equidistant from both
//!   sibling points, so this never changes the distance to the nearest node at that
//!   level; it makes every walk one path, so it terminates and counts the sample once.
//! - Pruning error is kept per node for the branch that leads to it from its parent
//!   (the parent's record "for that branch" lives on the child). Only the nearest
//!   node's parent records it: pruning only ever cuts leaves, and a leaf's cost after
//!   the cut is what its parent would have paid for the samples the leaf served.
//! - Missing children of a node are grown in ascending branch order when the budget
//!   cuts an expansion short.

mod children;
mod feed;
mod keys;
mod snapshot;
mod split;
#[cfg(test)]
mod tests;
mod thesis;
mod update;

use std::{fmt, str::FromStr};

use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};

use crate::{ErrorFn, Limits, SpaceError};
use children::Children;
use keys::mix64;
pub use keys::{full_tree_size, initial_height, key_id};
pub use snapshot::TreeSnapshot;
pub use split::Split;
use split::{LeafStats, NO_AXIS};

/// Slot of the root; the root is never removed.
pub const ROOT: u32 = 0;
const NONE: u32 = u32::MAX;

/// What a tree is: its dimensionality, target size, error function and depth limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TreeConfig {
    pub dims: usize,
    /// k: the tree never holds more nodes than this.
    pub size: usize,
    pub error_fn: ErrorFn,
    /// Deepest level a node may have (the root is level 0).
    pub max_depth: u32,
}

impl TreeConfig {
    /// Checks the config against the limits. The depth limit is also capped at what the
    /// lattice coordinates and the `f64` mantissa can represent exactly.
    pub fn validate(&self, limits: &Limits) -> Result<(), SpaceError> {
        let max_dims = limits.max_dims.min(Limits::HARD_MAX_DIMS);
        if self.dims == 0 || self.dims > max_dims {
            return Err(SpaceError::Dims { got: self.dims, max: max_dims });
        }
        if self.size == 0 || self.size as u64 > limits.max_size {
            return Err(SpaceError::Size { got: self.size as u64, max: limits.max_size });
        }
        let max_depth = limits.max_depth.min(Limits::HARD_MAX_DEPTH);
        if self.max_depth == 0 || self.max_depth > max_depth {
            return Err(SpaceError::MaxDepth { got: self.max_depth, max: max_depth });
        }
        self.error_fn.validate()?;
        Ok(())
    }
}

/// How an update grows the tree (`docs/ALGORITHM.md`, "Two expansion modes").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Expansion {
    /// The default: cells that samples fell in are grown first, then the thesis's
    /// suggestions; an update prunes only what it grows into, so the size stays k, and
    /// a leaf that is the way to samples beyond it is not cut as error-free.
    #[default]
    Demand,
    /// The thesis's update exactly as its reference implementation runs it (thesis
    /// 4.1.2-4.1.4), shrinking included: for reproducing the thesis.
    Thesis,
}

impl Expansion {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Demand => "demand",
            Self::Thesis => "thesis",
        }
    }
}

impl FromStr for Expansion {
    type Err = SpaceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "demand" => Ok(Self::Demand),
            "thesis" => Ok(Self::Thesis),
            _ => Err(SpaceError::ExpansionName { got: s.to_owned() }),
        }
    }
}

impl fmt::Display for Expansion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How the tree adapts, as opposed to what it is ([`TreeConfig`]). These are policy:
/// they may change over a tree's life ([`Tree::set_rules`]) and are not part of its
/// snapshot, so the caller persists them with the rest of its policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct UpdateRules {
    pub expansion: Expansion,
    /// The coverage floor: no node at a level `<= min_level` is ever pruned, so the full
    /// tree down to that level stays and every point of the cube is within half a
    /// level-`min_level` cell (per axis) of a discrete point. 0 = no floor (the root is
    /// never pruned anyway).
    pub min_level: u32,
}

impl UpdateRules {
    /// [`UpdateRules::validate_for`] under the split a tree of `cfg.dims` gets by
    /// default ([`Split::default_for`]).
    pub fn validate(&self, cfg: &TreeConfig) -> Result<(), SpaceError> {
        self.validate_for(cfg, Split::default_for(cfg.dims))
    }

    /// The split must serve the dims and the expansion mode, and the floor's full tree
    /// (under that split) must fit in k and under the depth limit.
    pub fn validate_for(&self, cfg: &TreeConfig, split: Split) -> Result<(), SpaceError> {
        split.validate(cfg.dims, self.expansion)?;
        if self.min_level > cfg.max_depth {
            return Err(SpaceError::MinLevelDepth {
                min_level: self.min_level,
                max_depth: cfg.max_depth,
            });
        }
        let floor_size = split.full_size(cfg.dims, self.min_level).unwrap_or(u64::MAX);
        if floor_size > cfg.size as u64 {
            return Err(SpaceError::MinLevelSize {
                min_level: self.min_level,
                floor_size,
                size: cfg.size as u64,
            });
        }
        Ok(())
    }
}

/// What one `feed` saw.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct FeedReport {
    pub samples: usize,
    /// Mean `EF(distance)` to each sample's nearest node *along its walk*: an estimate
    /// of the true mean error, which needs the exact nearest point (see `PointSet`).
    pub walk_mean_error: f64,
}

/// What one adaptation update did.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct UpdateReport {
    /// Nodes of the old set missing from the new one, and the other way round.
    pub pruned: usize,
    pub expanded: usize,
    pub size: usize,
    /// `k - size` after the update: points that could not be placed. Always 0 in the
    /// demand mode unless every cell the tree could grow is at the depth limit; the
    /// thesis mode leaves the tree short when its suggestions run out (thesis 4.1.4).
    pub unplaced: usize,
    /// Whether the set of points differs from the one before the update.
    pub changed: bool,
    /// `m`: sum of node errors over the number of nodes, the pruning threshold.
    pub mean_node_error: f64,
    /// Samples fed since the last reset, and their walk mean error.
    pub samples: usize,
    pub walk_mean_error: f64,
}

/// The adaptive tree. See the module docs for the geometry.
#[derive(Clone)]
pub struct Tree {
    cfg: TreeConfig,
    rules: UpdateRules,
    split: Split,
    fanout: usize,
    /// `1 / 2^l` for every level up to the depth limit, exact in `f64`.
    cell: Vec<f64>,
    // Arena, indexed by slot. A dead slot has `alive[s] == false` and sits in `free`.
    level: Vec<u8>,
    coords: Vec<u32>,
    parent: Vec<u32>,
    branch: Vec<u32>,
    child_count: Vec<u32>,
    error: Vec<f64>,
    prune_error: Vec<f64>,
    /// Demand mode: error of the samples whose walk passed through this node to an
    /// empty cell below it while their nearest node was above it (see `feed_demand`).
    route: Vec<f64>,
    born: Vec<u32>,
    alive: Vec<bool>,
    /// Deepest level in each node's subtree, for the exact nearest-point search; kept
    /// current by every operation that changes the set of nodes.
    deepest: Vec<u8>,
    /// Binary split: each node's split axis ([`NO_AXIS`] until it has one).
    axis: Vec<u8>,
    /// Binary split: what the samples that ended at a leaf say about its axes.
    leaf_stats: LeafStats,
    free: Vec<u32>,
    children: Children,
    len: usize,
    /// Order-independent hash of the set of node keys (sum of mixed key hashes).
    fingerprint: u64,
    /// Update counter: nodes born in the running update are not grown again in it.
    epoch: u32,
    fed: usize,
    fed_walk_error: f64,
    /// What each sample of the running feed counts for in the statistics: 1, or less
    /// for a decayed past batch ([`Tree::feed_weighted`]).
    feed_weight: f64,
    /// Binary split: the samples fed since the last reset, which an update walks again
    /// to grow a region by up to `dims` halvings (see `deepen`).
    fed_samples: Vec<f64>,
    /// Demand for missing children: `(walk end, branch) -> error` of the samples whose
    /// walk stopped because that child was missing, i.e. that fall in its cell.
    demand: FxHashMap<u64, f64>,
}

impl fmt::Debug for Tree {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Tree")
            .field("cfg", &self.cfg)
            .field("rules", &self.rules)
            .field("split", &self.split)
            .field("len", &self.len)
            .field("fingerprint", &self.fingerprint)
            .finish_non_exhaustive()
    }
}

impl Tree {
    fn empty(cfg: TreeConfig, split: Split, rules: UpdateRules) -> Self {
        let fanout = match split {
            Split::Full => 1usize << cfg.dims,
            Split::Widest => 2,
        };
        let cell = (0..=cfg.max_depth).map(|l| 0.5f64.powi(l as i32)).collect();
        Self {
            cfg,
            rules,
            split,
            fanout,
            cell,
            level: Vec::new(),
            coords: Vec::new(),
            parent: Vec::new(),
            branch: Vec::new(),
            child_count: Vec::new(),
            error: Vec::new(),
            prune_error: Vec::new(),
            route: Vec::new(),
            born: Vec::new(),
            alive: Vec::new(),
            deepest: Vec::new(),
            axis: Vec::new(),
            leaf_stats: LeafStats::default(),
            free: Vec::new(),
            children: Children::new(fanout),
            len: 0,
            fingerprint: 0,
            epoch: 0,
            fed: 0,
            fed_walk_error: 0.0,
            feed_weight: 1.0,
            fed_samples: Vec::new(),
            demand: FxHashMap::default(),
        }
    }

    /// The initial tree with the default rules: full to the largest height whose size
    /// does not exceed k.
    pub fn new(cfg: TreeConfig, limits: &Limits) -> Result<Self, SpaceError> {
        Self::with_rules(cfg, UpdateRules::default(), limits)
    }

    /// [`Tree::with_split`] under the split a tree of `cfg.dims` gets by default
    /// ([`Split::default_for`]).
    pub fn with_rules(
        cfg: TreeConfig,
        rules: UpdateRules,
        limits: &Limits,
    ) -> Result<Self, SpaceError> {
        Self::with_split(cfg, Split::default_for(cfg.dims), rules, limits)
    }

    /// The initial tree (thesis 4.1.1): full to the largest height whose size does not
    /// exceed k, under `split` (a binary tree halves its axes in turn). A valid floor
    /// is below the initial height, so the initial tree holds it.
    pub fn with_split(
        cfg: TreeConfig,
        split: Split,
        rules: UpdateRules,
        limits: &Limits,
    ) -> Result<Self, SpaceError> {
        cfg.validate(limits)?;
        rules.validate_for(&cfg, split)?;
        let mut t = Self::empty(cfg, split, rules);
        let root_code = u32::from(split == Split::Widest);
        t.insert(NONE, 0, 0, &vec![root_code; cfg.dims]);
        let height = split.initial_height(cfg.dims, cfg.size, cfg.max_depth);
        let mut frontier = vec![ROOT];
        for _ in 0..height {
            let mut next = Vec::with_capacity(frontier.len() * t.fanout);
            for &p in &frontier {
                for b in 0..t.fanout {
                    next.push(t.grow_child(p, b));
                }
            }
            frontier = next;
        }
        t.refresh_deepest();
        Ok(t)
    }

    pub fn rules(&self) -> UpdateRules {
        self.rules
    }

    /// Changes the rules. A raised floor is completed at once: its missing nodes are
    /// grown and, if that takes the tree over k, the deepest leaves above the floor are
    /// cut (the next update re-adapts). Forgets accumulated errors when it changes the
    /// tree. Nothing changes when the rules are refused.
    pub fn set_rules(&mut self, rules: UpdateRules) -> Result<(), SpaceError> {
        rules.validate_for(&self.cfg, self.split)?;
        self.rules = rules;
        let floor = rules.min_level;
        let mut frontier = vec![ROOT];
        let mut grown = false;
        for _ in 0..floor {
            let mut next = Vec::with_capacity(frontier.len() * self.fanout);
            for &p in &frontier {
                for b in 0..self.fanout {
                    let c = match self.children.get(self.fanout, p, b) {
                        NONE => {
                            grown = true;
                            self.grow_child(p, b)
                        }
                        c => c,
                    };
                    next.push(c);
                }
            }
            frontier = next;
        }
        if grown {
            let mut leaves: Vec<u32> = (0..self.alive.len() as u32)
                .filter(|&s| {
                    let i = s as usize;
                    self.alive[i] && self.child_count[i] == 0 && self.level[i] as u32 > floor
                })
                .collect();
            // Deepest first; each cut may turn its parent into the next candidate.
            while self.len > self.cfg.size {
                leaves.sort_unstable_by(|&a, &b| {
                    self.level[a as usize].cmp(&self.level[b as usize]).then(b.cmp(&a))
                });
                let Some(s) = leaves.pop() else { break };
                let p = self.parent[s as usize];
                self.remove_leaf(s);
                if self.child_count[p as usize] == 0 && self.level[p as usize] as u32 > floor {
                    leaves.push(p);
                }
            }
            self.refresh_deepest();
            self.reset();
        }
        Ok(())
    }

    pub fn config(&self) -> &TreeConfig {
        &self.cfg
    }

    /// How the tree's nodes expand.
    pub fn split(&self) -> Split {
        self.split
    }

    pub fn dims(&self) -> usize {
        self.cfg.dims
    }

    /// Number of nodes, i.e. discrete points.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Bytes the tree holds on the heap (capacities of its arena, child index and
    /// demand map), for the memory-per-point figure in the benchmarks.
    pub fn heap_bytes(&self) -> usize {
        fn vec<T>(v: &Vec<T>) -> usize {
            v.capacity() * std::mem::size_of::<T>()
        }
        // A hashbrown entry costs its key, value and one control byte.
        let demand = self.demand.capacity() * (std::mem::size_of::<(u64, f64)>() + 1);
        vec(&self.cell)
            + vec(&self.level)
            + vec(&self.coords)
            + vec(&self.parent)
            + vec(&self.branch)
            + vec(&self.child_count)
            + vec(&self.error)
            + vec(&self.prune_error)
            + vec(&self.route)
            + vec(&self.born)
            + vec(&self.alive)
            + vec(&self.deepest)
            + vec(&self.axis)
            + self.leaf_stats.heap_bytes()
            + vec(&self.free)
            + vec(&self.fed_samples)
            + self.children.heap_bytes()
            + demand
    }

    /// Order-independent hash of the set of points: equal sets give equal fingerprints.
    pub fn fingerprint(&self) -> u64 {
        self.fingerprint
    }

    fn coords_of(&self, s: u32) -> &[u32] {
        let n = self.cfg.dims;
        &self.coords[s as usize * n..(s as usize + 1) * n]
    }

    /// Calls `f(node)` for every live node.
    pub fn for_each_node<'a>(&'a self, mut f: impl FnMut(NodeRef<'a>)) {
        for s in 0..self.alive.len() {
            if self.alive[s] {
                f(NodeRef { tree: self, slot: s as u32 });
            }
        }
    }

    fn for_each_child(&self, s: u32, mut f: impl FnMut(u32)) {
        if let Some(block) = self.children.dense_block(self.fanout, s) {
            for &c in block {
                if c != NONE {
                    f(c);
                }
            }
        } else if self.fanout > children::DENSE_FANOUT_MAX {
            // A sparse parent can have up to 2^16 branches: scan only while children
            // remain unfound.
            let mut left = self.child_count[s as usize];
            let mut b = 0;
            while left > 0 && b < self.fanout {
                let c = self.children.get(self.fanout, s, b);
                if c != NONE {
                    f(c);
                    left -= 1;
                }
                b += 1;
            }
        }
    }

    #[inline]
    fn point_coord(&self, s: u32, j: usize) -> f64 {
        let n = self.cfg.dims;
        let code = self.coords[s as usize * n + j];
        if self.binary() {
            let (l, c) = split::decode(code);
            (c as f64 + 0.5) * self.cell[l as usize]
        } else {
            (code as f64 + 0.5) * self.cell[self.level[s as usize] as usize]
        }
    }

    /// The wire identity of a node key under this tree's split (see [`key_id`]).
    #[inline]
    fn key_of(&self, level: u8, coords: &[u32]) -> u64 {
        if self.binary() {
            keys::binary_key_id(coords)
        } else {
            key_id(level, coords)
        }
    }

    /// Writes the unit-cube point of slot `s` into `out`.
    fn write_point(&self, s: u32, out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate() {
            *o = self.point_coord(s, j);
        }
    }

    #[inline]
    fn dist2(&self, s: u32, x: &[f64]) -> f64 {
        let mut d2 = 0.0;
        for (j, &xj) in x.iter().enumerate() {
            let d = self.point_coord(s, j) - xj;
            d2 += d * d;
        }
        d2
    }

    #[inline]
    fn can_grow(&self, s: u32) -> bool {
        if self.binary() {
            self.grow_axis(s).is_some()
        } else {
            (self.level[s as usize] as u32) < self.cfg.max_depth
        }
    }

    /// Whether a leaf may be cut: never the root, never the coverage floor.
    #[inline]
    fn prunable(&self, s: u32) -> bool {
        s != ROOT && self.level[s as usize] as u32 > self.rules.min_level
    }

    fn insert(&mut self, parent: u32, branch: usize, level: u8, coords: &[u32]) -> u32 {
        let s = match self.free.pop() {
            Some(s) => {
                let i = s as usize;
                let n = self.cfg.dims;
                self.level[i] = level;
                self.coords[i * n..(i + 1) * n].copy_from_slice(coords);
                self.parent[i] = parent;
                self.branch[i] = branch as u32;
                self.child_count[i] = 0;
                self.error[i] = 0.0;
                self.prune_error[i] = 0.0;
                self.route[i] = 0.0;
                self.born[i] = self.epoch;
                self.alive[i] = true;
                self.deepest[i] = level;
                self.axis[i] = NO_AXIS;
                s
            }
            None => {
                self.level.push(level);
                self.coords.extend_from_slice(coords);
                self.parent.push(parent);
                self.branch.push(branch as u32);
                self.child_count.push(0);
                self.error.push(0.0);
                self.prune_error.push(0.0);
                self.route.push(0.0);
                self.born.push(self.epoch);
                self.alive.push(true);
                self.deepest.push(level);
                self.axis.push(NO_AXIS);
                self.children.grow_slot();
                (self.alive.len() - 1) as u32
            }
        };
        if parent != NONE {
            self.children.set(self.fanout, parent, branch, s);
            self.child_count[parent as usize] += 1;
        }
        self.len += 1;
        self.fingerprint = self.fingerprint.wrapping_add(mix64(self.key_of(level, coords)));
        s
    }

    fn grow_child(&mut self, parent: u32, branch: usize) -> u32 {
        let level = self.level[parent as usize] + 1;
        let mut coords = [0u32; Limits::HARD_MAX_DIMS];
        let n = self.cfg.dims;
        if self.binary() {
            self.binary_child_coords(parent, branch, &mut coords[..n]);
        } else {
            for (j, c) in coords[..n].iter_mut().enumerate() {
                *c = 2 * self.coords[parent as usize * n + j] + ((branch >> j) & 1) as u32;
            }
        }
        self.insert(parent, branch, level, &coords[..n])
    }

    fn remove_leaf(&mut self, s: u32) {
        let i = s as usize;
        debug_assert!(self.alive[i] && self.child_count[i] == 0 && s != ROOT);
        let p = self.parent[i];
        self.child_count[p as usize] -= 1;
        let childless = self.child_count[p as usize] == 0;
        self.children.unset(self.fanout, p, self.branch[i] as usize, childless);
        self.alive[i] = false;
        self.free.push(s);
        self.len -= 1;
        self.fingerprint =
            self.fingerprint.wrapping_sub(mix64(self.key_of(self.level[i], self.coords_of(s))));
    }

    /// Recomputes every node's deepest subtree level: children before parents, by
    /// descending level. O(k).
    fn refresh_deepest(&mut self) {
        let max_level =
            if self.binary() { split::BINARY_MAX_LEVEL } else { self.cfg.max_depth } as usize;
        let mut by_level: Vec<Vec<u32>> = vec![Vec::new(); max_level + 1];
        for s in 0..self.alive.len() {
            if self.alive[s] {
                self.deepest[s] = self.level[s];
                by_level[self.level[s] as usize].push(s as u32);
            }
        }
        for slots in by_level.iter().skip(1).rev() {
            for &s in slots {
                let p = self.parent[s as usize] as usize;
                self.deepest[p] = self.deepest[p].max(self.deepest[s as usize]);
            }
        }
    }
}

/// A read-only view of one live node.
#[derive(Debug, Clone, Copy)]
pub struct NodeRef<'a> {
    tree: &'a Tree,
    slot: u32,
}

impl NodeRef<'_> {
    pub fn level(&self) -> u8 {
        self.tree.level[self.slot as usize]
    }

    /// Lattice coordinates; in a binary-split tree the heap codes `2^l_j + c_j` of each
    /// axis (see [`Split`]).
    pub fn coords(&self) -> &[u32] {
        self.tree.coords_of(self.slot)
    }

    /// The wire identity of this node (see [`key_id`]).
    pub fn id(&self) -> u64 {
        self.tree.key_of(self.level(), self.coords())
    }

    pub fn write_point(&self, out: &mut [f64]) {
        self.tree.write_point(self.slot, out);
    }

    /// Accumulated `EF` error since the last reset.
    pub fn error(&self) -> f64 {
        self.tree.error[self.slot as usize]
    }

    /// Accumulated error of the parent for the branch leading here (thesis 4.1.2).
    pub fn prune_error(&self) -> f64 {
        self.tree.prune_error[self.slot as usize]
    }

    pub fn is_leaf(&self) -> bool {
        self.tree.child_count[self.slot as usize] == 0
    }

    /// The parent's key, or `None` for the root.
    pub fn parent_coords(&self) -> Option<(u8, &[u32])> {
        let p = self.tree.parent[self.slot as usize];
        (p != NONE).then(|| (self.tree.level[p as usize], self.tree.coords_of(p)))
    }
}
