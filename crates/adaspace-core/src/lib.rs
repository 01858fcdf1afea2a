//! The pure domain core of adaspace: the action box and its normalization, error
//! functions, the adaptive tree (2^n-ary, or binary k-d style in high dimensions), the
//! adaptation driver with held-out validation, immutable point sets with exact K-NN, uniform
//! baselines, the float32 check of an action box, and the strict CSV parser for sample
//! files. `docs/ALGORITHM.md` states the algorithm.
//!
//! This crate knows nothing of tokio, tonic, prost or the file system: its dependency
//! list is the guard (kiddo, pulp, rustc-hash, serde, thiserror), so the compiler enforces it.
//! Everything here is synchronous and deterministic, and it is the algorithm only: what
//! a live session keeps around it (the sample buffer, the recent distances, the swap
//! rule) is `adaspace-session`'s.

mod adapt;
pub mod baseline;
mod bounds;
mod decay;
mod error;
mod error_fn;
mod float32;
mod knn;
mod neighbour;
mod point_set;
pub mod refine;
pub mod samples;
mod shape_errors;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
mod tree;

pub use adapt::{
    adapt, adapt_with, adapt_with_history, compare_paired, compare_paired_at, AdaptOptions,
    AdaptOutcome, AdaptRun, Holdout, HoldoutReport, IterationReport, PairedComparison, StopReason,
    SWAP_Z,
};
pub use bounds::Bounds;
pub use decay::{DecayedHistory, HalfLife};
pub use error::{SnapshotReason, SpaceError};
pub use error_fn::ErrorFn;
pub use float32::{check_float32_box, echo_f64, BeyondFloat32};
pub use point_set::{Coords, Neighbour, PointSet, Scratch};
pub use tree::{
    full_tree_size, initial_height, key_id, Expansion, FeedReport, NodeRef, Split, Tree,
    TreeConfig, TreeSnapshot, UpdateReport, UpdateRules, ROOT,
};

/// Sizes the core accepts. Each is configuration (`adaspace serve` flags, whose
/// defaults these are: `serve` starts from `Limits::default()`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Dimensions of an action box, at most [`Limits::HARD_MAX_DIMS`]. The 2^n split
    /// ([`Split::Full`]) stops at [`Split::FULL_MAX_DIMS`]; the binary split goes on.
    pub max_dims: usize,
    /// Points (k) per tree.
    pub max_size: u64,
    /// Deepest tree level a session may ask for (and the default it gets).
    pub max_depth: u32,
}

impl Limits {
    /// Lattice coordinates are `u32` and every point must be exact in `f64`.
    pub const HARD_MAX_DEPTH: u32 = 31;
    pub const DEFAULT_MAX_DEPTH: u32 = 24;
    /// Keys are hashed past 58 bits and the K-NN index is dimension-generic; 64 keeps a
    /// point (8 B per axis) within a few cache lines.
    pub const HARD_MAX_DIMS: usize = 64;
}

impl Default for Limits {
    /// The defaults of `adaspace serve`'s `--max-dims`, `--max-size` and `--max-depth`:
    /// every dimension count the core serves (a 17-D Humanoid-v5 or a 30-D robot hand
    /// needs no flag; `--max-size` and the server's point budget bound the memory).
    fn default() -> Self {
        Self {
            max_dims: Self::HARD_MAX_DIMS,
            max_size: 1 << 20,
            max_depth: Self::DEFAULT_MAX_DEPTH,
        }
    }
}
