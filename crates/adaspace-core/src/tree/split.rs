//! How a node expands: along every axis at once (the thesis's 2^n children) or along
//! one axis (a binary, k-d style tree), and the binary tree's lattice: heap-coded
//! coordinates and the choice of the split axis.
//!
//! A binary node's cell is a box that has been halved `l_j` times along axis `j`. Its
//! coordinate on axis `j` is stored as the heap code `2^l_j + c_j` (`0 <= c_j < 2^l_j`),
//! so one `u32` per axis carries both the axis's level and the position, the snapshot
//! keeps the layout of the 2^n tree's (a level and `dims` coordinates per node), and
//! the root (codes all 1) tells the two kinds apart. The node's level is its depth, the
//! number of halvings, `sum l_j`. Its point is the box's centre, `(c_j + 0.5) 2^-l_j`;
//! as in the 2^n tree points never move and no two nodes share one (a descendant's
//! centre lies strictly inside a half of the box, the box's own centre on the plane
//! between the halves).
//!
//! The axis of a node is fixed when its first child is grown. It is the axis whose
//! halving most lowers the squared distance of the samples that reached the node as a
//! leaf: halving axis `j` of width `w` moves each sample's nearest point by `w / 4`
//! towards it along `j`, which lowers its squared distance by `w |x_j - p_j| / 2 - w^2
//! / 16`. Summed over the node's samples that is `w S_j / 2 - N w^2 / 16` with `S_j =
//! sum |x_j - p_j|`: wide axes along which the samples spread win, so the cells follow
//! the samples' shape (a thin cloud along one axis is cut across it). A node no sample
//! reached takes its widest axis (lowest level, lowest index first), which from the
//! root halves the axes in turn, like a cyclic k-d tree.

use std::{fmt, str::FromStr};

use serde::{Deserialize, Serialize};

use super::{Tree, NONE};
use crate::{Expansion, SpaceError};

/// How a node expands (`docs/ALGORITHM.md`, "Splits").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Along every axis: up to `2^n` children, each a cube (thesis 4.1.1). Up to
    /// [`Split::FULL_MAX_DIMS`] dims.
    Full,
    /// Along one axis, chosen by the node's samples (see the module docs): two
    /// children, so the budget moves one point at a time in any number of dims. Demand
    /// mode only.
    Widest,
}

/// Axis of a node whose axis is not chosen yet.
pub(super) const NO_AXIS: u8 = u8::MAX;
/// Deepest binary node: levels are `u8` in nodes, snapshots and point sets.
pub(super) const BINARY_MAX_LEVEL: u32 = u8::MAX as u32;

impl Split {
    /// Branch indices of the 2^n split are bit patterns of a `u32`, and above 16 dims
    /// one expansion (65 536 children) is most of any budget the server allows.
    pub const FULL_MAX_DIMS: usize = 16;

    /// The split a tree gets when none is asked for: the 2^n tree wherever it can serve
    /// (today's behaviour, up to [`Split::FULL_MAX_DIMS`]), the binary split above.
    /// Measured (`docs/measurements/high-dims.md`): at equal k on the 6-D and 8-D sets
    /// the 2^n tree's held-out error is lower on every distribution tried.
    pub fn default_for(dims: usize) -> Self {
        if dims <= Self::FULL_MAX_DIMS {
            Self::Full
        } else {
            Self::Widest
        }
    }

    /// The split a session gets from a request that asks for `asked` (`None`: none
    /// named): at creation (`built: None`) the asked one, else [`Split::default_for`]
    /// the dims; for a tree `built` already, that one, which no request can change.
    pub fn resolve(
        asked: Option<Self>,
        dims: usize,
        built: Option<Self>,
    ) -> Result<Self, SpaceError> {
        match (asked, built) {
            (Some(a), Some(b)) if a != b => {
                Err(SpaceError::SplitChange { got: a.as_str(), split: b.as_str() })
            }
            (_, Some(b)) => Ok(b),
            (Some(a), None) => Ok(a),
            (None, None) => Ok(Self::default_for(dims)),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Widest => "widest",
        }
    }

    /// Whether a tree of `dims` dims adapting by `expansion` can use this split.
    pub fn validate(self, dims: usize, expansion: Expansion) -> Result<(), SpaceError> {
        match self {
            Self::Full if dims > Self::FULL_MAX_DIMS => {
                Err(SpaceError::SplitDims { split: self.as_str(), dims, max: Self::FULL_MAX_DIMS })
            }
            Self::Widest if expansion != Expansion::Demand => Err(SpaceError::SplitExpansion {
                split: self.as_str(),
                expansion: expansion.as_str(),
            }),
            _ => Ok(()),
        }
    }

    /// Nodes of the full tree of `height` levels under this split (`None` past `u64`).
    pub fn full_size(self, dims: usize, height: u32) -> Option<u64> {
        match self {
            Self::Full => super::full_tree_size(dims, height),
            Self::Widest => 1u64.checked_shl(height + 1).map(|s| s - 1).filter(|&s| s > 0),
        }
    }

    /// The largest height whose full tree fits in `size` nodes and under the depth
    /// limit (a binary tree may halve each axis `max_depth` times).
    pub fn initial_height(self, dims: usize, size: usize, max_depth: u32) -> u32 {
        match self {
            Self::Full => super::initial_height(dims, size, max_depth),
            Self::Widest => {
                let cap = (dims as u64 * max_depth as u64).min(BINARY_MAX_LEVEL as u64) as u32;
                let mut h = 0;
                while h < cap && self.full_size(dims, h + 1).is_some_and(|s| s <= size as u64) {
                    h += 1;
                }
                h
            }
        }
    }
}

impl FromStr for Split {
    type Err = SpaceError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "full" => Ok(Self::Full),
            "widest" => Ok(Self::Widest),
            _ => Err(SpaceError::SplitName { got: s.chars().take(32).collect() }),
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Level and lattice coordinate of one axis of a heap code.
#[inline]
pub(super) fn decode(code: u32) -> (u32, u32) {
    let l = 31 - code.leading_zeros();
    (l, code ^ (1 << l))
}

/// Per-leaf sums of the samples that ended their walk at a leaf of a binary tree, from
/// which the update chooses the leaf's axis and the demand of each half:
/// `[count, error, S_j (dims), error above p_j (dims), count above p_j (dims)]`.
#[derive(Debug, Clone, Default)]
pub(super) struct LeafStats {
    row_of: rustc_hash::FxHashMap<u32, u32>,
    rows: Vec<f64>,
}

impl LeafStats {
    pub(super) fn clear(&mut self) {
        self.row_of.clear();
        self.rows.clear();
    }

    pub(super) fn heap_bytes(&self) -> usize {
        self.row_of.capacity() * (std::mem::size_of::<(u32, u32)>() + 1)
            + self.rows.capacity() * std::mem::size_of::<f64>()
    }

    fn row(&mut self, slot: u32, dims: usize) -> &mut [f64] {
        let width = 2 + 3 * dims;
        let next = (self.rows.len() / width) as u32;
        let r = *self.row_of.entry(slot).or_insert(next) as usize;
        if r as u32 == next {
            self.rows.resize(self.rows.len() + width, 0.0);
        }
        &mut self.rows[r * width..(r + 1) * width]
    }
}

impl Tree {
    #[inline]
    pub(super) fn binary(&self) -> bool {
        self.split == Split::Widest
    }

    /// Level of axis `j` of slot `s` (the node's level in the 2^n tree).
    #[inline]
    pub(super) fn axis_level(&self, s: u32, j: usize) -> u32 {
        if self.binary() {
            decode(self.coords[s as usize * self.cfg.dims + j]).0
        } else {
            self.level[s as usize] as u32
        }
    }

    /// The axis a binary node grows along next: its own once it has children (or was
    /// given one and can still halve it), else its widest growable axis; `None` at the
    /// depth limit.
    pub(super) fn grow_axis(&self, s: u32) -> Option<usize> {
        let i = s as usize;
        if self.level[i] as u32 >= BINARY_MAX_LEVEL {
            return None;
        }
        let a = self.axis[i];
        if a != NO_AXIS
            && (self.child_count[i] > 0 || self.axis_level(s, a as usize) < self.cfg.max_depth)
        {
            return Some(a as usize);
        }
        self.widest_axis(s)
    }

    /// The growable axis of lowest level, lowest index first.
    fn widest_axis(&self, s: u32) -> Option<usize> {
        (0..self.cfg.dims)
            .map(|j| (self.axis_level(s, j), j))
            .filter(|&(l, _)| l < self.cfg.max_depth)
            .min()
            .map(|(_, j)| j)
    }

    /// Records a sample whose walk ended at the binary leaf `s` with error `e`.
    pub(super) fn record_leaf_sample(&mut self, s: u32, x: &[f64], e: f64) {
        let n = self.cfg.dims;
        let mut p = [0.0f64; crate::Limits::HARD_MAX_DIMS];
        self.write_point(s, &mut p[..n]);
        // `e` is already weighted; the counts and spreads take the feed's weight too.
        let weight = self.feed_weight;
        let row = self.leaf_stats.row(s, n);
        row[0] += weight;
        row[1] += e;
        for (j, (&xj, &pj)) in x.iter().zip(&p[..n]).enumerate() {
            row[2 + j] += (xj - pj).abs() * weight;
            if xj >= pj {
                row[2 + n + j] += e;
                row[2 + 2 * n + j] += weight;
            }
        }
    }

    /// Chooses the axis of every leaf that samples reached (see the module docs) and
    /// turns their sums into the demand of each half, as the 2^n tree's walks record it
    /// directly. Leaves no sample reached keep theirs (or none).
    pub(super) fn resolve_leaf_axes(&mut self) {
        let n = self.cfg.dims;
        let width = 2 + 3 * n;
        let stats = std::mem::take(&mut self.leaf_stats);
        let mut slots: Vec<(u32, u32)> = stats.row_of.iter().map(|(&s, &r)| (s, r)).collect();
        // The demand map's contents do not depend on this order, but keep it fixed.
        slots.sort_unstable();
        for (s, r) in slots {
            let i = s as usize;
            if !self.alive[i] || self.child_count[i] > 0 {
                continue;
            }
            let row = &stats.rows[r as usize * width..(r as usize + 1) * width];
            let count = row[0];
            let mut best: Option<(f64, usize)> = None;
            for j in 0..n {
                let l = self.axis_level(s, j);
                if l >= self.cfg.max_depth {
                    continue;
                }
                let w = self.cell[l as usize];
                let gain = 0.5 * w * row[2 + j] - count * w * w / 16.0;
                // Strictly greater: ties keep the lower axis.
                if best.is_none_or(|(g, _)| gain > g) {
                    best = Some((gain, j));
                }
            }
            let Some((_, a)) = best else { continue };
            if self.level[i] as u32 >= BINARY_MAX_LEVEL {
                continue;
            }
            self.axis[i] = a as u8;
            let (up_error, up_count) = (row[2 + n + a], row[2 + 2 * n + a]);
            let key = |b| super::Children::sparse_key(s, b);
            if up_count > 0.0 {
                *self.demand.entry(key(1)).or_insert(0.0) += up_error;
            }
            if count - up_count > 0.0 {
                *self.demand.entry(key(0)).or_insert(0.0) += row[1] - up_error;
            }
        }
        self.leaf_stats = stats;
        self.leaf_stats.clear();
    }

    /// Branch of the binary node `s` towards `x` (upper half on its split plane), or 0
    /// when it has no axis yet.
    #[inline]
    pub(super) fn binary_branch(&self, s: u32, x: &[f64]) -> usize {
        match self.axis[s as usize] {
            NO_AXIS => 0,
            a => usize::from(x[a as usize] >= self.point_coord(s, a as usize)),
        }
    }

    /// Child coordinates of a binary node along its grow axis (chosen now if needed).
    pub(super) fn binary_child_coords(&mut self, parent: u32, branch: usize, out: &mut [u32]) {
        let n = self.cfg.dims;
        let a = self.grow_axis(parent).expect("only growable nodes are grown");
        if self.child_count[parent as usize] == 0 {
            self.axis[parent as usize] = a as u8;
        }
        debug_assert_eq!(self.axis[parent as usize] as usize, a);
        out.copy_from_slice(&self.coords[parent as usize * n..(parent as usize + 1) * n]);
        out[a] = 2 * out[a] + branch as u32;
        debug_assert!(self.children.get(self.fanout, parent, branch) == NONE);
    }
}
