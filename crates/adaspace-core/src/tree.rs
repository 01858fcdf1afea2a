//! The adaptive 2^n-ary tree over the unit cube (thesis 4.1; `docs/ALGORITHM.md`).
//!
//! Every node is a discrete point: the centre of its cube. A node is identified by its
//! level `l` and integer lattice coordinates `c` (`0 <= c[j] < 2^l`); its point is
//! `(c + 0.5) / 2^l` and its child in branch `b` (bit `j` of `b` = upper half on axis
//! `j`) has coordinates `2c + bit_j(b)`. Points are therefore fixed for ever: adaptation
//! only chooses which lattice nodes exist.
//!
//! Storage is an arena of parallel vectors indexed by slot (no `Rc`/`Box` graph). Child
//! lookup is a dense block of `2^n` slots per parent for `n <= 4` (cheap, cache
//! friendly) and a hash map from `(parent, branch)` above that, so a 16-D node with one
//! child costs one entry, not 65 536.
//!
//! Choices the thesis leaves open, made here:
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

use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};

use crate::{ErrorFn, Limits, SpaceError};

/// Slot of the root; the root is never removed.
pub const ROOT: u32 = 0;
const NONE: u32 = u32::MAX;
/// Above this fan-out child lookup uses a hash map instead of dense blocks.
const DENSE_FANOUT_MAX: usize = 16;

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
        if self.dims == 0 || self.dims > limits.max_dims {
            return Err(SpaceError::Dims { got: self.dims, max: limits.max_dims });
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

/// Number of nodes of a full tree of height `h` in `n` dimensions: `sum 2^(n l)`,
/// or `None` if it overflows `u64`.
pub fn full_tree_size(dims: usize, height: u32) -> Option<u64> {
    let mut total: u64 = 0;
    for l in 0..=height {
        let shift = (dims as u64).checked_mul(l as u64)?;
        if shift >= 64 {
            return None;
        }
        total = total.checked_add(1u64 << shift)?;
    }
    Some(total)
}

/// The largest height whose full tree fits in `size` nodes (thesis 4.1.1), capped at
/// `max_depth`.
pub fn initial_height(dims: usize, size: usize, max_depth: u32) -> u32 {
    let mut h = 0;
    while h < max_depth && full_tree_size(dims, h + 1).is_some_and(|s| s <= size as u64) {
        h += 1;
    }
    h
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
    pub pruned: usize,
    pub expanded: usize,
    pub size: usize,
    /// Whether the set of points differs from the one before the update.
    pub changed: bool,
    /// `m`: sum of node errors over the number of nodes, the pruning threshold.
    pub mean_node_error: f64,
    /// Samples fed since the last reset, and their walk mean error.
    pub samples: usize,
    pub walk_mean_error: f64,
}

enum Children {
    Dense { block_of: Vec<u32>, slots: Vec<u32>, free_blocks: Vec<u32> },
    Sparse(FxHashMap<u64, u32>),
}

impl Children {
    fn new(fanout: usize) -> Self {
        if fanout <= DENSE_FANOUT_MAX {
            Self::Dense { block_of: Vec::new(), slots: Vec::new(), free_blocks: Vec::new() }
        } else {
            Self::Sparse(FxHashMap::default())
        }
    }

    #[inline]
    fn sparse_key(parent: u32, branch: usize) -> u64 {
        ((parent as u64) << 32) | branch as u64
    }

    #[inline]
    fn get(&self, fanout: usize, parent: u32, branch: usize) -> u32 {
        match self {
            Self::Dense { block_of, slots, .. } => {
                let block = block_of[parent as usize];
                if block == NONE {
                    NONE
                } else {
                    slots[block as usize * fanout + branch]
                }
            }
            Self::Sparse(map) => {
                map.get(&Self::sparse_key(parent, branch)).copied().unwrap_or(NONE)
            }
        }
    }

    /// Makes room for one more slot in the arena.
    fn grow_slot(&mut self) {
        if let Self::Dense { block_of, .. } = self {
            block_of.push(NONE);
        }
    }

    fn set(&mut self, fanout: usize, parent: u32, branch: usize, child: u32) {
        match self {
            Self::Dense { block_of, slots, free_blocks } => {
                let mut block = block_of[parent as usize];
                if block == NONE {
                    block = match free_blocks.pop() {
                        Some(b) => b,
                        None => {
                            slots.resize(slots.len() + fanout, NONE);
                            (slots.len() / fanout - 1) as u32
                        }
                    };
                    block_of[parent as usize] = block;
                }
                slots[block as usize * fanout + branch] = child;
            }
            Self::Sparse(map) => {
                map.insert(Self::sparse_key(parent, branch), child);
            }
        }
    }

    /// Removes one child; `now_childless` releases the parent's dense block.
    fn unset(&mut self, fanout: usize, parent: u32, branch: usize, now_childless: bool) {
        match self {
            Self::Dense { block_of, slots, free_blocks } => {
                let block = block_of[parent as usize];
                slots[block as usize * fanout + branch] = NONE;
                if now_childless {
                    block_of[parent as usize] = NONE;
                    free_blocks.push(block);
                }
            }
            Self::Sparse(map) => {
                map.remove(&Self::sparse_key(parent, branch));
            }
        }
    }
}

/// The adaptive tree. See the module docs for the geometry.
pub struct Tree {
    cfg: TreeConfig,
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
    born: Vec<u32>,
    alive: Vec<bool>,
    free: Vec<u32>,
    children: Children,
    len: usize,
    /// Order-independent hash of the set of node keys (sum of mixed key hashes).
    fingerprint: u64,
    /// Update counter: nodes born in the running update are not grown again in it.
    epoch: u32,
    fed: usize,
    fed_walk_error: f64,
    /// Demand for missing children: `(walk end, branch) -> error` of the samples whose
    /// walk stopped because that child was missing, i.e. that fall in its cell.
    demand: FxHashMap<u64, f64>,
}

impl std::fmt::Debug for Tree {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tree")
            .field("cfg", &self.cfg)
            .field("len", &self.len)
            .field("fingerprint", &self.fingerprint)
            .finish_non_exhaustive()
    }
}

impl Clone for Tree {
    fn clone(&self) -> Self {
        // Children are rebuilt rather than cloned: the dense/sparse choice is derived.
        let mut t = Self::empty(self.cfg);
        t.level.clone_from(&self.level);
        t.coords.clone_from(&self.coords);
        t.parent.clone_from(&self.parent);
        t.branch.clone_from(&self.branch);
        t.child_count.clone_from(&self.child_count);
        t.error.clone_from(&self.error);
        t.prune_error.clone_from(&self.prune_error);
        t.born.clone_from(&self.born);
        t.alive.clone_from(&self.alive);
        t.free.clone_from(&self.free);
        t.children = match &self.children {
            Children::Dense { block_of, slots, free_blocks } => Children::Dense {
                block_of: block_of.clone(),
                slots: slots.clone(),
                free_blocks: free_blocks.clone(),
            },
            Children::Sparse(map) => Children::Sparse(map.clone()),
        };
        t.len = self.len;
        t.fingerprint = self.fingerprint;
        t.epoch = self.epoch;
        t.fed = self.fed;
        t.fed_walk_error = self.fed_walk_error;
        t.demand.clone_from(&self.demand);
        t
    }
}

/// Serialized form of a tree: its config and the keys of its nodes (levels and lattice
/// coordinates, `dims` per node, root first, every parent before its children).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TreeSnapshot {
    pub config: TreeConfig,
    pub levels: Vec<u8>,
    pub coords: Vec<u32>,
}

#[inline]
fn mix64(mut z: u64) -> u64 {
    // splitmix64 finalizer: a good avalanche for the order-independent fingerprint.
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stable 64-bit identity for a node key, used on the wire. Where `n * level + 6`
/// bits suffice it is an exact packing (level in the top 6 bits, then each axis's
/// `level` coordinate bits); deeper keys in high dimensions get a 58-bit hash under the
/// level marker 63 (a collision among a million keys has probability about 1e-6).
pub fn key_id(level: u8, coords: &[u32]) -> u64 {
    let n = coords.len();
    let l = level as usize;
    if n * l <= 58 {
        let mut id = (level as u64) << 58;
        for (j, &c) in coords.iter().enumerate() {
            id |= (c as u64) << (j * l);
        }
        id
    } else {
        let mut h = mix64(level as u64);
        for &c in coords {
            h = mix64(h ^ c as u64);
        }
        (63u64 << 58) | (h >> 6)
    }
}

impl Tree {
    fn empty(cfg: TreeConfig) -> Self {
        let fanout = 1usize << cfg.dims;
        let cell = (0..=cfg.max_depth).map(|l| 0.5f64.powi(l as i32)).collect();
        Self {
            cfg,
            fanout,
            cell,
            level: Vec::new(),
            coords: Vec::new(),
            parent: Vec::new(),
            branch: Vec::new(),
            child_count: Vec::new(),
            error: Vec::new(),
            prune_error: Vec::new(),
            born: Vec::new(),
            alive: Vec::new(),
            free: Vec::new(),
            children: Children::new(fanout),
            len: 0,
            fingerprint: 0,
            epoch: 0,
            fed: 0,
            fed_walk_error: 0.0,
            demand: FxHashMap::default(),
        }
    }

    /// The initial tree: full to the largest height whose size does not exceed k.
    pub fn new(cfg: TreeConfig, limits: &Limits) -> Result<Self, SpaceError> {
        cfg.validate(limits)?;
        let mut t = Self::empty(cfg);
        t.insert(NONE, 0, 0, &vec![0; cfg.dims]);
        let height = initial_height(cfg.dims, cfg.size, cfg.max_depth);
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
        Ok(t)
    }

    /// Rebuilds a tree from its snapshot, checking every invariant the arena relies on.
    pub fn from_snapshot(snap: &TreeSnapshot, limits: &Limits) -> Result<Self, SpaceError> {
        let cfg = snap.config;
        cfg.validate(limits)?;
        let n = cfg.dims;
        let bad = |reason: String| SpaceError::Snapshot { reason };
        if snap.coords.len() != snap.levels.len() * n {
            return Err(bad(format!(
                "{} coordinates for {} nodes of {n} dims",
                snap.coords.len(),
                snap.levels.len()
            )));
        }
        if snap.levels.is_empty() || snap.levels.len() > cfg.size {
            return Err(bad(format!("{} nodes for size {}", snap.levels.len(), cfg.size)));
        }
        let mut t = Self::empty(cfg);
        let mut by_key: FxHashMap<(u8, Vec<u32>), u32> = FxHashMap::default();
        for (i, (&level, c)) in snap.levels.iter().zip(snap.coords.chunks_exact(n)).enumerate() {
            if level as u32 > cfg.max_depth || c.iter().any(|&x| (x as u64) >> level != 0) {
                return Err(bad(format!("node {i} (level {level}) is off the lattice")));
            }
            if i == 0 {
                if level != 0 {
                    return Err(bad("the first node is not the root".into()));
                }
                t.insert(NONE, 0, 0, c);
            } else {
                if level == 0 {
                    return Err(bad(format!("node {i} is a second root")));
                }
                let pc: Vec<u32> = c.iter().map(|&x| x >> 1).collect();
                let Some(&p) = by_key.get(&(level - 1, pc)) else {
                    return Err(bad(format!("node {i} comes before its parent")));
                };
                let b = c.iter().enumerate().fold(0usize, |b, (j, &x)| b | ((x as usize & 1) << j));
                if t.children.get(t.fanout, p, b) != NONE {
                    return Err(bad(format!("node {i} is a duplicate")));
                }
                t.insert(p, b, level, c);
            }
            by_key.insert((level, c.to_vec()), (t.len - 1) as u32);
        }
        Ok(t)
    }

    /// The keys of all nodes, parents before children (a breadth-first order).
    pub fn snapshot(&self) -> TreeSnapshot {
        let n = self.cfg.dims;
        let mut levels = Vec::with_capacity(self.len);
        let mut coords = Vec::with_capacity(self.len * n);
        for s in self.bfs_order() {
            levels.push(self.level[s as usize]);
            coords.extend_from_slice(self.coords_of(s));
        }
        TreeSnapshot { config: self.cfg, levels, coords }
    }

    fn bfs_order(&self) -> Vec<u32> {
        let mut order = Vec::with_capacity(self.len);
        order.push(ROOT);
        let mut i = 0;
        while i < order.len() {
            let s = order[i];
            i += 1;
            if self.child_count[s as usize] > 0 {
                self.for_each_child(s, |c| order.push(c));
            }
        }
        order
    }

    pub fn config(&self) -> &TreeConfig {
        &self.cfg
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
        fn map<K, V>(m: &FxHashMap<K, V>) -> usize {
            m.capacity() * (std::mem::size_of::<(K, V)>() + 1)
        }
        let children = match &self.children {
            Children::Dense { block_of, slots, free_blocks } => {
                vec(block_of) + vec(slots) + vec(free_blocks)
            }
            Children::Sparse(m) => map(m),
        };
        vec(&self.cell)
            + vec(&self.level)
            + vec(&self.coords)
            + vec(&self.parent)
            + vec(&self.branch)
            + vec(&self.child_count)
            + vec(&self.error)
            + vec(&self.prune_error)
            + vec(&self.born)
            + vec(&self.alive)
            + vec(&self.free)
            + children
            + map(&self.demand)
    }

    /// Order-independent hash of the set of points: equal sets give equal fingerprints.
    pub fn fingerprint(&self) -> u64 {
        self.fingerprint
    }

    fn coords_of(&self, s: u32) -> &[u32] {
        let n = self.cfg.dims;
        &self.coords[s as usize * n..(s as usize + 1) * n]
    }

    /// Calls `f(slot)` for every live node.
    pub fn for_each_node<'a>(&'a self, mut f: impl FnMut(NodeRef<'a>)) {
        for s in 0..self.alive.len() {
            if self.alive[s] {
                f(NodeRef { tree: self, slot: s as u32 });
            }
        }
    }

    fn for_each_child(&self, s: u32, mut f: impl FnMut(u32)) {
        match &self.children {
            Children::Dense { block_of, slots, .. } => {
                let block = block_of[s as usize];
                if block != NONE {
                    let start = block as usize * self.fanout;
                    for &c in &slots[start..start + self.fanout] {
                        if c != NONE {
                            f(c);
                        }
                    }
                }
            }
            Children::Sparse(_) => {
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
    }

    #[inline]
    fn point_coord(&self, s: u32, j: usize) -> f64 {
        let n = self.cfg.dims;
        (self.coords[s as usize * n + j] as f64 + 0.5) * self.cell[self.level[s as usize] as usize]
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
                self.born[i] = self.epoch;
                self.alive[i] = true;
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
                self.born.push(self.epoch);
                self.alive.push(true);
                self.children.grow_slot();
                (self.alive.len() - 1) as u32
            }
        };
        if parent != NONE {
            self.children.set(self.fanout, parent, branch, s);
            self.child_count[parent as usize] += 1;
        }
        self.len += 1;
        self.fingerprint = self.fingerprint.wrapping_add(mix64(key_id(level, coords)));
        s
    }

    fn grow_child(&mut self, parent: u32, branch: usize) -> u32 {
        let level = self.level[parent as usize] + 1;
        let coords: Vec<u32> = self
            .coords_of(parent)
            .iter()
            .enumerate()
            .map(|(j, &c)| 2 * c + ((branch >> j) & 1) as u32)
            .collect();
        self.insert(parent, branch, level, &coords)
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
            self.fingerprint.wrapping_sub(mix64(key_id(self.level[i], self.coords_of(s))));
    }

    /// Branch of node `s` whose cell contains `x` (upper half on a split plane).
    #[inline]
    fn branch_towards(&self, s: u32, x: &[f64]) -> usize {
        let mut b = 0;
        for (j, &xj) in x.iter().enumerate() {
            if xj >= self.point_coord(s, j) {
                b |= 1 << j;
            }
        }
        b
    }

    /// Feeds a batch of samples (unit-cube coordinates, packed row-major), accumulating
    /// node errors and pruning errors (thesis 4.1.2). Costs O(depth) per sample.
    ///
    /// # Panics
    /// If `samples.len()` is not a multiple of `dims`; callers validate first.
    pub fn feed(&mut self, samples: &[f64]) -> FeedReport {
        let n = self.cfg.dims;
        assert_eq!(samples.len() % n, 0, "samples must be packed rows of dims values");
        let ef = self.cfg.error_fn;
        let mut batch_error = 0.0;
        let count = samples.len() / n;
        for x in samples.chunks_exact(n) {
            let mut node = ROOT;
            let mut node_d2 = self.dist2(ROOT, x);
            let (mut best, mut best_d2, mut best_parent_d2) = (ROOT, node_d2, f64::NAN);
            let missing = loop {
                let b = self.branch_towards(node, x);
                let child = self.children.get(self.fanout, node, b);
                if child == NONE {
                    break b;
                }
                let d2 = self.dist2(child, x);
                if d2 < best_d2 {
                    (best, best_d2, best_parent_d2) = (child, d2, node_d2);
                }
                (node, node_d2) = (child, d2);
            };
            let e = ef.of_squared(best_d2);
            if self.can_grow(node) {
                *self.demand.entry(Children::sparse_key(node, missing)).or_insert(0.0) += e;
            }
            self.error[best as usize] += e;
            if best != ROOT {
                self.prune_error[best as usize] += ef.of_squared(best_parent_d2);
            }
            batch_error += e;
        }
        self.fed += count;
        self.fed_walk_error += batch_error;
        FeedReport {
            samples: count,
            walk_mean_error: if count == 0 { 0.0 } else { batch_error / count as f64 },
        }
    }

    /// Forgets all accumulated errors.
    pub fn reset(&mut self) {
        self.error.iter_mut().for_each(|e| *e = 0.0);
        self.prune_error.iter_mut().for_each(|e| *e = 0.0);
        self.fed = 0;
        self.fed_walk_error = 0.0;
        self.demand.clear();
    }

    /// One adaptation update (thesis 4.1.3-4.1.4): prune the leaves whose error after
    /// the cut is below the mean node error, expand in descending error order back to
    /// k nodes, reset the errors. Each region loses or gains at most one level.
    pub fn update(&mut self) -> UpdateReport {
        let before = self.fingerprint;
        let samples = self.fed;
        let walk_mean_error = if samples == 0 { 0.0 } else { self.fed_walk_error / samples as f64 };
        self.epoch = self.epoch.wrapping_add(1);

        let mut total = 0.0;
        self.for_each_node(|node| total += node.error());
        let mean = total / self.len as f64;

        // Prune: only the leaves there were before this step (the outer layer).
        let doomed: Vec<u32> = (0..self.alive.len() as u32)
            .filter(|&s| {
                let i = s as usize;
                s != ROOT && self.alive[i] && self.child_count[i] == 0 && self.prune_error[i] < mean
            })
            .collect();
        for &s in &doomed {
            self.remove_leaf(s);
        }

        // Expand, hungriest node first.
        let mut order: Vec<u32> = (0..self.alive.len() as u32)
            .filter(|&s| self.alive[s as usize] && self.error[s as usize] > 0.0)
            .collect();
        order.sort_unstable_by(|&a, &b| {
            self.error[b as usize].total_cmp(&self.error[a as usize]).then(a.cmp(&b))
        });
        // Demand grouped by walk end, largest first, so each node finds its own quickly.
        let mut wanted: Vec<(u32, u32, f64)> =
            self.demand.iter().map(|(&k, &v)| ((k >> 32) as u32, k as u32, v)).collect();
        wanted.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(b.2.total_cmp(&a.2)).then(a.1.cmp(&b.1)));
        let mut budget = self.cfg.size - self.len;
        let mut expanded = 0;
        // Pass 1 grows only cells that samples fell in; pass 2, the thesis's rule, spends
        // what is left on every suggestion so the tree returns to k points.
        for demand_driven in [true, false] {
            expanded += self.expand_pass(&order, &wanted, demand_driven, &mut budget);
        }

        self.reset();
        UpdateReport {
            pruned: doomed.len(),
            expanded,
            size: self.len,
            changed: self.fingerprint != before,
            mean_node_error: mean,
            samples,
            walk_mean_error,
        }
    }

    /// One pass over the nodes in descending error order (thesis 4.1.4, step 3). Each
    /// node suggests itself (all its missing children) and, through each existing
    /// child, the outer-layer node nearest to its own point (its one child pointing at
    /// that point). With `demand_driven`, only children whose cell received samples
    /// are grown, the hungriest first. Returns the number of nodes grown.
    fn expand_pass(
        &mut self,
        order: &[u32],
        wanted: &[(u32, u32, f64)],
        demand_driven: bool,
        budget: &mut usize,
    ) -> usize {
        let demand_of = |d: u32, b: usize| {
            let lo = wanted.partition_point(|w| w.0 < d);
            wanted[lo..].iter().take_while(|w| w.0 == d).any(|w| w.1 as usize == b)
        };
        let mut expanded = 0;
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
                    let lo = wanted.partition_point(|w| w.0 < s);
                    for w in wanted[lo..].iter().take_while(|w| w.0 == s) {
                        if *budget == 0 {
                            break;
                        }
                        if self.children.get(self.fanout, s, w.1 as usize) == NONE {
                            self.grow_child(s, w.1 as usize);
                            *budget -= 1;
                            expanded += 1;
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
                            expanded += 1;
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
                let mut d = c;
                while self.can_grow(d) {
                    let b = self.branch_towards_corner(d, &target);
                    match self.children.get(self.fanout, d, b) {
                        NONE => {
                            if !demand_driven || demand_of(d, b) {
                                self.grow_child(d, b);
                                *budget -= 1;
                                expanded += 1;
                            }
                            break;
                        }
                        next if self.born[next as usize] == self.epoch => break,
                        next => d = next,
                    }
                }
            }
        }
        expanded
    }

    #[inline]
    fn can_grow(&self, s: u32) -> bool {
        (self.level[s as usize] as u32) < self.cfg.max_depth
    }

    /// Branch of `s` pointing at `target`, a corner of `s`'s cell (strictly off every
    /// split plane of `s`, so the comparison is exact).
    #[inline]
    fn branch_towards_corner(&self, s: u32, target: &[f64]) -> usize {
        let mut b = 0;
        for (j, &t) in target.iter().enumerate() {
            if t > self.point_coord(s, j) {
                b |= 1 << j;
            }
        }
        b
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

    pub fn coords(&self) -> &[u32] {
        self.tree.coords_of(self.slot)
    }

    /// The wire identity of this node (see [`key_id`]).
    pub fn id(&self) -> u64 {
        key_id(self.level(), self.coords())
    }

    pub fn write_point(&self, out: &mut [f64]) {
        self.tree.write_point(self.slot, out);
    }

    /// Accumulated `EF` error since the last reset.
    pub fn error(&self) -> f64 {
        self.tree.error[self.slot as usize]
    }

    /// Accumulated error of the parent for the branch leading here.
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

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(dims: usize, size: usize) -> TreeConfig {
        TreeConfig { dims, size, error_fn: ErrorFn::Direct, max_depth: 20 }
    }

    fn points(t: &Tree) -> Vec<Vec<f64>> {
        let mut v = Vec::new();
        t.for_each_node(|n| {
            let mut p = vec![0.0; t.dims()];
            n.write_point(&mut p);
            v.push(p);
        });
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v
    }

    fn find<'a>(t: &'a Tree, p: &[f64]) -> Option<NodeRef<'a>> {
        let mut found = None;
        t.for_each_node(|n| {
            let mut q = vec![0.0; t.dims()];
            n.write_point(&mut q);
            if q == p {
                found = Some(n);
            }
        });
        found
    }

    #[test]
    fn thesis_1d_tree_of_height_two() {
        let t = Tree::new(cfg(1, 7), &Limits::default()).unwrap();
        let got: Vec<f64> = points(&t).into_iter().map(|p| p[0]).collect();
        assert_eq!(got, vec![0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875]);
    }

    #[test]
    fn thesis_search_example_x_0_3() {
        let mut t = Tree::new(cfg(1, 7), &Limits::default()).unwrap();
        t.feed(&[0.3]);
        let n25 = find(&t, &[0.25]).unwrap();
        assert!((n25.error() - 0.05).abs() < 1e-12);
        // The root's record for the branch towards node 0.25 is dist(0.5, 0.3) = 0.2.
        assert!((n25.prune_error() - 0.2).abs() < 1e-12);
        assert_eq!(find(&t, &[0.5]).unwrap().error(), 0.0);
        assert_eq!(find(&t, &[0.375]).unwrap().error(), 0.0);
    }

    #[test]
    fn thesis_3d_1000_starts_at_585() {
        let t = Tree::new(cfg(3, 1000), &Limits::default()).unwrap();
        assert_eq!(t.len(), 585);
        assert_eq!(full_tree_size(3, 3), Some(585));
    }

    #[test]
    fn sixteen_dims_small_k_is_just_the_root_and_fills_one_budget_at_a_time() {
        let mut t = Tree::new(cfg(16, 100), &Limits::default()).unwrap();
        assert_eq!(t.len(), 1);
        t.feed(&[0.1; 16]);
        let r = t.update();
        assert_eq!(r.size, 100);
        assert_eq!(r.expanded, 99);
    }

    #[test]
    fn key_ids_pack_exactly_and_are_distinct() {
        assert_eq!(key_id(0, &[0]), 0);
        assert_eq!(key_id(2, &[3]), (2 << 58) | 3);
        let t = Tree::new(cfg(2, 341), &Limits::default()).unwrap();
        let mut ids = Vec::new();
        t.for_each_node(|n| ids.push(n.id()));
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 341);
    }

    #[test]
    fn update_moves_points_towards_the_samples() {
        let mut t = Tree::new(cfg(1, 15), &Limits::default()).unwrap();
        let samples: Vec<f64> = (0..200).map(|i| 0.8 + 0.1 * (i as f64 / 200.0)).collect();
        for _ in 0..5 {
            t.feed(&samples);
            t.update();
        }
        let pts = points(&t);
        let near = pts.iter().filter(|p| p[0] >= 0.75).count();
        assert!(near > 8, "most of 15 points should gather in [0.75, 1]: {pts:?}");
        assert!(t.len() <= 15);
    }

    #[test]
    fn snapshot_round_trips_and_rejects_orphans() {
        let mut t = Tree::new(cfg(2, 50), &Limits::default()).unwrap();
        t.feed(&[0.1, 0.2, 0.9, 0.9, 0.15, 0.22]);
        t.update();
        let snap = t.snapshot();
        let back = Tree::from_snapshot(&snap, &Limits::default()).unwrap();
        assert_eq!(points(&back), points(&t));
        assert_eq!(back.fingerprint(), t.fingerprint());

        let mut orphan = snap.clone();
        orphan.levels.push(5);
        orphan.coords.extend([31, 31]);
        assert!(matches!(
            Tree::from_snapshot(&orphan, &Limits::default()),
            Err(SpaceError::Snapshot { .. })
        ));
    }
}
