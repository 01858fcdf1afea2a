//! The one error type of the pure core. Every variant names the offending field and,
//! where there is one, the limit, so the transport layer can pass the message through.

/// Why the core refused a request. Nothing was changed when one of these is returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpaceError {
    #[error("dims must be in 1..={max}, got {got}")]
    Dims { got: usize, max: usize },
    #[error("low has {low} entries but high has {high}")]
    BoundsLength { low: usize, high: usize },
    #[error("{field}[{axis}] must be finite, got {value}")]
    NonFiniteBound { field: &'static str, axis: usize, value: f64 },
    #[error("low[{axis}] = {low} must be below high[{axis}] = {high}")]
    EmptyAxis { axis: usize, low: f64, high: f64 },
    #[error("size must be in 1..={max}, got {got}")]
    Size { got: u64, max: u64 },
    #[error("max_depth must be in 1..={max}, got {got}")]
    MaxDepth { got: u32, max: u32 },
    #[error("error function power must be finite and > 0, got {got}")]
    Power { got: f64 },
    #[error("unknown error function {got:?}: expected direct, square, sqrt or power:P")]
    ErrorFnName { got: String },
    #[error("{field} has {got} values, which is not a multiple of dims = {dims}")]
    Ragged { field: &'static str, got: usize, dims: usize },
    #[error("{field}[{index}] must be finite, got {value}")]
    NonFiniteValue { field: &'static str, index: usize, value: f64 },
    #[error("k must be >= 1, got 0")]
    ZeroK,
    #[error("holdout_fraction must be in [0, {max}], got {got}")]
    HoldoutFraction { got: f64, max: f64 },
    #[error("decay_half_life must be in [{min}, {max}] samples, got {got}")]
    HalfLife { got: f64, min: f64, max: f64 },
    /// A bound of the scheduled mode, in recorded samples.
    #[error("{field} must be in {min}..={max} samples, got {got}")]
    Interval { field: &'static str, got: u64, min: u64, max: u64 },
    #[error("max_interval = {max_interval} must not be below min_interval = {min_interval}")]
    IntervalOrder { min_interval: u64, max_interval: u64 },
    /// The coverage floor's full tree (levels 0..=min_level) must fit in k.
    #[error(
        "min_level = {min_level} keeps the full tree of levels 0..={min_level}, {floor_size} points, which does not fit in size = {size}"
    )]
    MinLevelSize { min_level: u32, floor_size: u64, size: u64 },
    #[error("min_level = {min_level} must not exceed max_depth = {max_depth}")]
    MinLevelDepth { min_level: u32, max_depth: u32 },
    #[error("unknown expansion {got:?}: expected demand or thesis")]
    ExpansionName { got: String },
    /// The split cannot serve this many dims (the 2^n split enumerates branches as
    /// bit patterns of a `u32`).
    #[error("split = {split} supports dims up to {max}, got dims = {dims}")]
    SplitDims { split: &'static str, dims: usize, max: usize },
    /// The thesis mode reproduces the thesis's 2^n tree and has no binary form.
    #[error("split = {split} supports expansion = demand only, got expansion = {expansion}")]
    SplitExpansion { split: &'static str, expansion: &'static str },
    #[error("unknown split {got:?}: expected full or widest")]
    SplitName { got: String },
    /// A tree's split is fixed when it is built: a policy change cannot name another.
    #[error("split = {got} cannot change: the session's tree was built with split = {split}")]
    SplitChange { got: &'static str, split: &'static str },
    #[error("snapshot is inconsistent: {reason}")]
    Snapshot { reason: SnapshotReason },
}

/// What is wrong with a snapshot; `node` is the index in the snapshot's node list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SnapshotReason {
    #[error("{coords} coordinates for {nodes} nodes of {dims} dims")]
    CoordsLength { coords: usize, nodes: usize, dims: usize },
    #[error("{nodes} nodes for size {size}")]
    NodeCount { nodes: usize, size: usize },
    #[error("node {node} (level {level}) is off the lattice")]
    OffLattice { node: usize, level: u8 },
    #[error("the first node is not the root")]
    FirstNotRoot,
    #[error("node {node} is a second root")]
    SecondRoot { node: usize },
    #[error("node {node} comes before its parent")]
    Orphan { node: usize },
    #[error("node {node} is a duplicate")]
    Duplicate { node: usize },
    /// A binary-split node whose parent is split along another axis by a sibling, or
    /// whose box has more than one possible parent.
    #[error("node {node} does not halve its parent along the parent's one split axis")]
    SplitAxis { node: usize },
}
