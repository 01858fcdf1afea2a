//! The serialized form of a tree: its config and the keys of its nodes. Loading checks
//! every invariant the arena relies on, so a damaged file is refused with a typed
//! [`SnapshotReason`] instead of building a broken tree.

use rustc_hash::FxHashMap;
use serde::{Deserialize, Serialize};

use super::{Tree, TreeConfig, UpdateRules, NONE, ROOT};
use crate::{error::SnapshotReason, Limits, SpaceError};

/// Serialized form of a tree: its config and the keys of its nodes (levels and lattice
/// coordinates, `dims` per node, root first, every parent before its children). The
/// update rules are policy and are not part of it (see [`UpdateRules`]). A binary-split
/// tree stores heap codes as coordinates (see [`super::Split`]): its root's are all 1,
/// the 2^n tree's all 0, so the snapshot says which split it holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TreeSnapshot {
    pub config: TreeConfig,
    pub levels: Vec<u8>,
    pub coords: Vec<u32>,
}

impl TreeSnapshot {
    /// The split the snapshot's tree was built with, read off its root: heap codes (all
    /// 1) for the binary split, lattice coordinates (all 0) otherwise.
    pub fn split(&self) -> super::Split {
        let root = &self.coords[..self.config.dims.min(self.coords.len())];
        if !root.is_empty() && root.iter().all(|&c| c == 1) {
            super::Split::Widest
        } else {
            super::Split::Full
        }
    }
}

impl Tree {
    /// Rebuilds a tree from its snapshot with the default rules; see
    /// [`Tree::from_snapshot_with_rules`].
    pub fn from_snapshot(snap: &TreeSnapshot, limits: &Limits) -> Result<Self, SpaceError> {
        Self::from_snapshot_with_rules(snap, UpdateRules::default(), limits)
    }

    /// Rebuilds a tree from its snapshot, checking every invariant the arena relies on,
    /// then applies `rules` (completing a floor the snapshot lacks, see
    /// [`Tree::set_rules`]). The split is the snapshot's own ([`TreeSnapshot::split`]).
    pub fn from_snapshot_with_rules(
        snap: &TreeSnapshot,
        rules: UpdateRules,
        limits: &Limits,
    ) -> Result<Self, SpaceError> {
        let cfg = snap.config;
        cfg.validate(limits)?;
        let split = snap.split();
        rules.validate_for(&cfg, split)?;
        let n = cfg.dims;
        let bad = |reason: SnapshotReason| SpaceError::Snapshot { reason };
        if snap.coords.len() != snap.levels.len() * n {
            return Err(bad(SnapshotReason::CoordsLength {
                coords: snap.coords.len(),
                nodes: snap.levels.len(),
                dims: n,
            }));
        }
        if snap.levels.is_empty() || snap.levels.len() > cfg.size {
            return Err(bad(SnapshotReason::NodeCount {
                nodes: snap.levels.len(),
                size: cfg.size,
            }));
        }
        let mut t = Self::empty(cfg, split, UpdateRules::default());
        if split == super::Split::Widest {
            t.load_binary(snap)?;
            t.refresh_deepest();
            t.set_rules(rules)?;
            return Ok(t);
        }
        let mut by_key: FxHashMap<(u8, Vec<u32>), u32> = FxHashMap::default();
        for (i, (&level, c)) in snap.levels.iter().zip(snap.coords.chunks_exact(n)).enumerate() {
            if level as u32 > cfg.max_depth || c.iter().any(|&x| (x as u64) >> level != 0) {
                return Err(bad(SnapshotReason::OffLattice { node: i, level }));
            }
            let slot = if i == 0 {
                if level != 0 {
                    return Err(bad(SnapshotReason::FirstNotRoot));
                }
                t.insert(NONE, 0, 0, c)
            } else {
                if level == 0 {
                    return Err(bad(SnapshotReason::SecondRoot { node: i }));
                }
                let pc: Vec<u32> = c.iter().map(|&x| x >> 1).collect();
                let Some(&p) = by_key.get(&(level - 1, pc)) else {
                    return Err(bad(SnapshotReason::Orphan { node: i }));
                };
                let b = c.iter().enumerate().fold(0usize, |b, (j, &x)| b | ((x as usize & 1) << j));
                if t.children.get(t.fanout, p, b) != NONE {
                    return Err(bad(SnapshotReason::Duplicate { node: i }));
                }
                t.insert(p, b, level, c)
            };
            by_key.insert((level, c.to_vec()), slot);
        }
        t.refresh_deepest();
        t.set_rules(rules)?;
        Ok(t)
    }

    /// The binary-split half of [`Tree::from_snapshot_with_rules`]: every code names a
    /// box within the depth limit whose level is the node's, and every node but the root
    /// halves exactly one node before it along that node's one axis.
    fn load_binary(&mut self, snap: &TreeSnapshot) -> Result<(), SpaceError> {
        let n = self.cfg.dims;
        let bad = |reason: SnapshotReason| SpaceError::Snapshot { reason };
        let mut by_key: FxHashMap<&[u32], u32> = FxHashMap::default();
        let mut parent_codes = vec![0u32; n];
        for (i, (&level, c)) in snap.levels.iter().zip(snap.coords.chunks_exact(n)).enumerate() {
            let mut depth = 0u32;
            for &code in c {
                let (l, _) = super::split::decode(code);
                if code == 0 || l > self.cfg.max_depth {
                    return Err(bad(SnapshotReason::OffLattice { node: i, level }));
                }
                depth += l;
            }
            if depth != level as u32 {
                return Err(bad(SnapshotReason::OffLattice { node: i, level }));
            }
            let slot = if i == 0 {
                if level != 0 {
                    return Err(bad(SnapshotReason::FirstNotRoot));
                }
                self.insert(NONE, 0, 0, c)
            } else {
                if level == 0 {
                    return Err(bad(SnapshotReason::SecondRoot { node: i }));
                }
                // The parent merges the box with its sibling along one axis; in a valid
                // tree exactly one such box exists (two would overlap without nesting).
                let mut found = None;
                for j in (0..n).filter(|&j| c[j] > 1) {
                    parent_codes.copy_from_slice(c);
                    parent_codes[j] >>= 1;
                    if let Some(&p) = by_key.get(parent_codes.as_slice()) {
                        if found.replace((p, j)).is_some() {
                            return Err(bad(SnapshotReason::SplitAxis { node: i }));
                        }
                    }
                }
                let Some((p, j)) = found else {
                    return Err(bad(SnapshotReason::Orphan { node: i }));
                };
                let axis = self.axis[p as usize];
                if self.child_count[p as usize] > 0 && axis as usize != j {
                    return Err(bad(SnapshotReason::SplitAxis { node: i }));
                }
                let b = (c[j] & 1) as usize;
                if self.children.get(self.fanout, p, b) != NONE {
                    return Err(bad(SnapshotReason::Duplicate { node: i }));
                }
                self.axis[p as usize] = j as u8;
                self.insert(p, b, level, c)
            };
            by_key.insert(c, slot);
        }
        Ok(())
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
}
