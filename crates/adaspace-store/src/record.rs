//! What survives a restart of one session, how each stored format version of it decodes,
//! and the checks a decoded record must pass before it is served again. The framing
//! ([`crate::frame`]) checksums it; this module owns its contents.

use serde::{Deserialize, Serialize};

use crate::{
    frame::{DecodeError, Record},
    spec::{Counters, Policy, PolicyMode, SessionSpec},
};
use adaspace_core::{Holdout, Limits, PointSet, SpaceError, Tree, TreeSnapshot, UpdateRules};
use std::collections::{HashMap, HashSet};

/// Everything that survives a restart of one session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionRecord {
    pub id: String,
    pub created_at_ms: u64,
    pub spec: SessionSpec,
    pub policy: Policy,
    pub version: u64,
    pub tree: TreeSnapshot,
    pub counters: Counters,
    /// The served set's points when they left the lattice (a refined set), by node key;
    /// `None`: the set is the tree's nodes at their cells' centres.
    pub refined: Option<RefinedPoints>,
}

/// A refined set's points, one per node of the tree: `keys[i]`'s unit-cube point is row
/// `i` of `unit`. Stored as the set holds them, so a restart serves the same `f64`s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinedPoints {
    pub keys: Vec<u64>,
    pub unit: Vec<f64>,
}

impl RefinedPoints {
    /// The points of `set`, in its order (one row at a time: a set of many dims keeps no
    /// row-major copy, and this makes none).
    pub fn of(set: &PointSet) -> Self {
        let mut unit = Vec::with_capacity(set.len() * set.dims());
        for i in 0..set.len() {
            unit.extend_from_slice(&set.unit_point(i));
        }
        Self { keys: set.keys().to_vec(), unit }
    }
}

impl Record for SessionRecord {
    /// 4: the policy gained the refinement's step count, and the record the refined
    /// points of the set it serves. 3: the policy gained the split (sessions of up to 64 dims), the scheduled mode's
    /// intervals and the decay half-life. 2: the policy gained the held-out fraction, the
    /// coverage floor and the expansion mode, and the spec the idle TTL. 1: the first
    /// format.
    const FORMAT_VERSION: u32 = 4;

    fn id(&self) -> &str {
        &self.id
    }

    fn decode_body(version: u32, body: &[u8]) -> Result<Self, DecodeError> {
        match version {
            1 => Ok(postcard::from_bytes::<v1::SessionRecord>(body)?.into()),
            2 => Ok(postcard::from_bytes::<v2::SessionRecord>(body)?.into()),
            3 => Ok(postcard::from_bytes::<v3::SessionRecord>(body)?.into()),
            _ => Ok(postcard::from_bytes(body)?),
        }
    }
}

/// Why a record that decoded still cannot be served.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("its spec or tree is refused by the limits: {0}")]
    Space(SpaceError),
    #[error("the tree does not match the session spec")]
    TreeMismatch,
    #[error("the policy's split = {policy} is not the tree's, {tree}")]
    SplitMismatch { policy: adaspace_core::Split, tree: adaspace_core::Split },
    #[error("version must be in 1..={max}, got {got}")]
    Version { got: u64, max: u64 },
    #[error("its refined points do not fit the tree: {why}")]
    Refined { why: &'static str },
}

// By hand, not `#[from]`: the message already holds the cause (see `DecodeError`).
impl From<SpaceError> for RecordError {
    fn from(e: SpaceError) -> Self {
        Self::Space(e)
    }
}

impl SessionRecord {
    /// The last action-set version: 2^53 - 1, the largest integer every client reads
    /// exactly (a JSON number, a JavaScript number, the float of a Prometheus gauge)
    /// and far from wrapping in any integer type. A swap a millisecond would reach it
    /// in 285 000 years; a version at it serves on but never advances, and a version
    /// past it is never written, so a record holding one is refused.
    pub const MAX_VERSION: u64 = (1 << 53) - 1;

    /// The version after `version`, if there is one (at most [`Self::MAX_VERSION`]):
    /// the only way a version advances, so it never wraps.
    pub fn next_version(version: u64) -> Option<u64> {
        version.checked_add(1).filter(|&v| v <= Self::MAX_VERSION)
    }

    /// The record's tree, after the checks serde skipped: the spec's box and the tree
    /// pass the constructors' validation under `limits`, the tree is the spec's, and
    /// the version is a real one (1 is the first, [`Self::MAX_VERSION`] the last). The
    /// server's restore and the
    /// embedded mode's open both run it, so a file one serves the other serves.
    pub fn restore_tree(&self, limits: &Limits) -> Result<Tree, RecordError> {
        let bounds = adaspace_core::Bounds::new(
            self.spec.bounds.low().to_vec(),
            self.spec.bounds.high().to_vec(),
            limits,
        )?;
        let tree = Tree::from_snapshot_with_rules(&self.tree, self.policy.rules, limits)?;
        if *tree.config() != self.spec.tree_config() || bounds != self.spec.bounds {
            return Err(RecordError::TreeMismatch);
        }
        if tree.split() != self.policy.split {
            return Err(RecordError::SplitMismatch {
                policy: self.policy.split,
                tree: tree.split(),
            });
        }
        if !(1..=Self::MAX_VERSION).contains(&self.version) {
            return Err(RecordError::Version { got: self.version, max: Self::MAX_VERSION });
        }
        Ok(tree)
    }

    /// The set the record serves, over `tree` (what [`Self::restore_tree`] returned):
    /// the refined points when it holds them, checked against the tree (one finite
    /// unit-cube point per node, no two alike), else the tree's lattice points.
    pub fn restore_set(&self, tree: &Tree) -> Result<PointSet, RecordError> {
        let bounds = &self.spec.bounds;
        let Some(refined) = &self.refined else {
            return Ok(PointSet::from_tree(tree, bounds, self.version));
        };
        let n = tree.dims();
        let refuse = |why| Err(RecordError::Refined { why });
        if refined.keys.len() != tree.len() || refined.unit.len() != tree.len() * n {
            return refuse("not one point of the tree's dims per node");
        }
        let mut levels: HashMap<u64, u8> = HashMap::with_capacity(tree.len());
        tree.for_each_node(|node| {
            levels.insert(node.id(), node.level());
        });
        let mut seen = HashSet::with_capacity(tree.len());
        let mut by_key = Vec::with_capacity(refined.keys.len());
        for key in &refined.keys {
            match levels.get(key) {
                Some(&level) if seen.insert(*key) => by_key.push(level),
                _ => return refuse("a key is not a node of the tree, or repeats"),
            }
        }
        if !refined.unit.iter().all(|v| (0.0..=1.0).contains(v)) {
            return refuse("a coordinate is outside the unit cube");
        }
        let mut points = HashSet::with_capacity(tree.len());
        for row in refined.unit.chunks_exact(n) {
            if !points.insert(row.iter().map(|v| v.to_bits()).collect::<Vec<u64>>()) {
                return refuse("two points coincide");
            }
        }
        Ok(PointSet::from_keyed_points(
            n,
            refined.unit.clone(),
            refined.keys.clone(),
            by_key,
            bounds,
            self.version,
        ))
    }
}

/// Format 1, field for field as it was written (postcard is not self-describing, so an
/// old file decodes only through its own layout).
mod v1 {
    use super::*;

    #[derive(Deserialize)]
    pub(super) struct Policy {
        mode: PolicyMode,
        adapt_every: u64,
        warmup: u64,
        max_iterations: u32,
    }

    #[derive(Deserialize)]
    pub(super) struct SessionSpec {
        bounds: adaspace_core::Bounds,
        size: usize,
        error_fn: adaspace_core::ErrorFn,
        max_depth: u32,
        name: String,
    }

    #[derive(Deserialize)]
    pub(super) struct SessionRecord {
        id: String,
        created_at_ms: u64,
        spec: SessionSpec,
        policy: Policy,
        version: u64,
        tree: TreeSnapshot,
        counters: Counters,
    }

    impl From<SessionRecord> for super::SessionRecord {
        /// A format-1 session was adapted without validation, floor or the thesis mode;
        /// it keeps adapting without the floor and in demand mode, and gets the default
        /// held-out validation that every session now has.
        fn from(r: SessionRecord) -> Self {
            let (p, s) = (r.policy, r.spec);
            Self {
                id: r.id,
                created_at_ms: r.created_at_ms,
                // Created before idle TTLs: never expires.
                spec: super::SessionSpec {
                    bounds: s.bounds,
                    size: s.size,
                    error_fn: s.error_fn,
                    max_depth: s.max_depth,
                    name: s.name,
                    idle_ttl_secs: 0,
                },
                policy: super::Policy {
                    mode: p.mode,
                    adapt_every: p.adapt_every,
                    warmup: p.warmup,
                    max_iterations: p.max_iterations,
                    holdout: Holdout::DEFAULT,
                    rules: UpdateRules::default(),
                    split: r.tree.split(),
                    refine_steps: 0,
                    ..super::Policy::default()
                },
                version: r.version,
                tree: r.tree,
                counters: r.counters,
                refined: None,
            }
        }
    }
}

/// Format 2, field for field as it was written: the spec is today's, the policy ends
/// at the update rules (no split, no schedule, no decay).
mod v2 {
    use super::*;

    #[derive(Deserialize)]
    pub(super) struct Policy {
        mode: PolicyMode,
        adapt_every: u64,
        warmup: u64,
        max_iterations: u32,
        holdout: Holdout,
        rules: UpdateRules,
    }

    #[derive(Deserialize)]
    pub(super) struct SessionRecord {
        id: String,
        created_at_ms: u64,
        spec: super::SessionSpec,
        policy: Policy,
        version: u64,
        tree: TreeSnapshot,
        counters: Counters,
    }

    impl From<SessionRecord> for super::SessionRecord {
        /// Format 2 was written by builds of at most 16 dims, all with the 2^n split; the
        /// tree's snapshot says which split it holds, and that is the policy's. It had no
        /// schedule and no decay: it keeps its mode, with the default intervals should it
        /// switch to the schedule, and no decay.
        fn from(r: SessionRecord) -> Self {
            let p = r.policy;
            Self {
                id: r.id,
                created_at_ms: r.created_at_ms,
                spec: r.spec,
                policy: super::Policy {
                    mode: p.mode,
                    adapt_every: p.adapt_every,
                    warmup: p.warmup,
                    max_iterations: p.max_iterations,
                    holdout: p.holdout,
                    rules: p.rules,
                    split: r.tree.split(),
                    refine_steps: 0,
                    ..super::Policy::default()
                },
                version: r.version,
                tree: r.tree,
                counters: r.counters,
                refined: None,
            }
        }
    }
}

/// Format 3, field for field as it was written: the policy ends at the decay, the
/// record at the counters (no refinement).
mod v3 {
    use super::*;
    use adaspace_core::{HalfLife, Split};

    #[derive(Deserialize)]
    pub(super) struct Policy {
        mode: PolicyMode,
        adapt_every: u64,
        warmup: u64,
        max_iterations: u32,
        holdout: Holdout,
        rules: UpdateRules,
        split: Split,
        min_interval: u64,
        max_interval: u64,
        decay: Option<HalfLife>,
    }

    #[derive(Deserialize)]
    pub(super) struct SessionRecord {
        id: String,
        created_at_ms: u64,
        spec: super::SessionSpec,
        policy: Policy,
        version: u64,
        tree: TreeSnapshot,
        counters: Counters,
    }

    impl From<SessionRecord> for super::SessionRecord {
        /// A format-3 session served the lattice: it keeps serving it (no refinement)
        /// until a policy change asks for refinement.
        fn from(r: SessionRecord) -> Self {
            let p = r.policy;
            Self {
                id: r.id,
                created_at_ms: r.created_at_ms,
                spec: r.spec,
                policy: super::Policy {
                    mode: p.mode,
                    adapt_every: p.adapt_every,
                    warmup: p.warmup,
                    max_iterations: p.max_iterations,
                    holdout: p.holdout,
                    rules: p.rules,
                    split: p.split,
                    min_interval: p.min_interval,
                    max_interval: p.max_interval,
                    decay: p.decay,
                    refine_steps: 0,
                },
                version: r.version,
                tree: r.tree,
                counters: r.counters,
                refined: None,
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frame::{decode, encode};
    use adaspace_core::{Bounds, ErrorFn, Expansion, Limits, Split, Tree, TreeConfig};

    pub(crate) fn record(id: &str) -> SessionRecord {
        let l = Limits::default();
        let cfg = TreeConfig { dims: 2, size: 21, error_fn: ErrorFn::Power(1.5), max_depth: 10 };
        SessionRecord {
            id: id.into(),
            created_at_ms: 1_700_000_000_000,
            spec: SessionSpec {
                bounds: Bounds::new(vec![-1.0, 0.0], vec![1.0, 5.0], &l).unwrap(),
                size: 21,
                error_fn: ErrorFn::Power(1.5),
                max_depth: 10,
                name: "arm".into(),
                idle_ttl_secs: 3600,
            },
            policy: Policy {
                mode: PolicyMode::Manual,
                adapt_every: 7,
                warmup: 3,
                max_iterations: 4,
                holdout: Holdout::new(0.25).unwrap(),
                rules: UpdateRules { expansion: Expansion::Thesis, min_level: 1 },
                split: Split::Full,
                min_interval: 500,
                max_interval: 9_000,
                decay: Some(adaspace_core::HalfLife::new(2_500.0).unwrap()),
                refine_steps: 3,
            },
            version: 9,
            tree: Tree::new(cfg, &l).unwrap().snapshot(),
            counters: Counters { queries: 5, best_mean_error: 0.25, ..Counters::default() },
            refined: None,
        }
    }

    /// `record` serving a refined set: every node's centre nudged off the lattice.
    pub(crate) fn refined_record(id: &str) -> SessionRecord {
        let mut rec = record(id);
        let tree = rec.restore_tree(&Limits::default()).unwrap();
        let lattice = PointSet::from_tree(&tree, &rec.spec.bounds, rec.version);
        let mut points = RefinedPoints::of(&lattice);
        for (i, v) in points.unit.iter_mut().enumerate() {
            *v = (*v + 1e-3 * (i % 7) as f64 - 3e-3).clamp(0.0, 1.0);
        }
        rec.refined = Some(points);
        rec
    }

    /// Written by the format-1 build (before the policy gained hold-out, floor and
    /// expansion); it must load for as long as format 1 is read.
    const V1_FILE: &[u8] = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f.session"
    ));

    #[test]
    fn a_format_1_file_still_loads() {
        assert_eq!(u32::from_le_bytes(V1_FILE[8..12].try_into().unwrap()), 1);
        let rec = decode::<SessionRecord>(V1_FILE).unwrap();
        assert_eq!(rec.id, "6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f");
        assert_eq!((rec.spec.name.as_str(), rec.spec.idle_ttl_secs), ("v1-fixture", 0));
        assert_eq!(
            (rec.spec.size, rec.spec.bounds.low(), rec.spec.bounds.high()),
            (85, &[-2.0, 0.0][..], &[2.0, 1.0][..])
        );
        assert_eq!(rec.policy.mode, PolicyMode::Auto);
        assert_eq!(
            (rec.policy.adapt_every, rec.policy.warmup, rec.policy.max_iterations),
            (500, 10, 3)
        );
        assert_eq!(
            (rec.policy.holdout, rec.policy.rules),
            (Holdout::DEFAULT, UpdateRules::default())
        );
        assert_eq!(rec.version, 4);
        assert_eq!(rec.tree.levels.len(), 28);
        assert_eq!(rec.counters.queries, 12345);
        let tree = rec.restore_tree(&Limits::default()).unwrap();
        assert_eq!(tree.len(), 28);
    }

    /// Written by the format-2 build (before the policy gained the schedule and the
    /// decay): `record` of that build, named "v2-fixture"
    /// (the other format-2 fixture below is a server's file).
    const V2_RECORD_FILE: &[u8] = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/3b0e7c52-41d8-4f6a-9c2e-7d5a1b8e0f34.session"
    ));

    #[test]
    fn a_format_2_file_still_loads_without_schedule_or_decay() {
        assert_eq!(u32::from_le_bytes(V2_RECORD_FILE[8..12].try_into().unwrap()), 2);
        let rec = decode::<SessionRecord>(V2_RECORD_FILE).unwrap();
        let mut expected = record("3b0e7c52-41d8-4f6a-9c2e-7d5a1b8e0f34");
        expected.spec.name = "v2-fixture".into();
        let d = Policy::default();
        expected.policy.min_interval = d.min_interval;
        expected.policy.max_interval = d.max_interval;
        expected.policy.decay = None;
        expected.policy.refine_steps = 0;
        assert_eq!(rec, expected);
        rec.restore_tree(&Limits::default()).unwrap();
    }

    /// Written by the format-3 build (before the policy gained the refinement's step
    /// count and the record the refined points): `record` of that build, named
    /// "v3-fixture"; it must load for as long as format 3 is read.
    const V3_RECORD_FILE: &[u8] = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/3e4de211-fb51-4484-bc86-c91f85a70142.session"
    ));

    #[test]
    fn a_format_3_file_still_loads() {
        assert_eq!(u32::from_le_bytes(V3_RECORD_FILE[8..12].try_into().unwrap()), 3);
        let rec = decode::<SessionRecord>(V3_RECORD_FILE).unwrap();
        let mut expected = record("3e4de211-fb51-4484-bc86-c91f85a70142");
        expected.spec.name = "v3-fixture".into();
        // It served the lattice and keeps doing so: no refinement, no refined points.
        expected.policy.refine_steps = 0;
        assert_eq!(rec, expected);
        let tree = rec.restore_tree(&Limits::default()).unwrap();
        let set = rec.restore_set(&tree).unwrap();
        let lattice = PointSet::from_tree(&tree, &rec.spec.bounds, rec.version);
        assert_eq!(set.unit_points(), lattice.unit_points());
    }

    #[test]
    fn a_session_round_trips_through_the_store_format() {
        let rec = record("a");
        let bytes = encode(&rec).unwrap();
        assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 4);
        assert_eq!(decode::<SessionRecord>(&bytes).unwrap(), rec);
        rec.restore_tree(&Limits::default()).unwrap();
    }

    /// A refined set comes back from its file bit for bit, keys and levels included.
    #[test]
    fn a_refined_set_round_trips_bit_for_bit() {
        let rec = refined_record("a");
        let back = decode::<SessionRecord>(&encode(&rec).unwrap()).unwrap();
        assert_eq!(back, rec);
        let tree = back.restore_tree(&Limits::default()).unwrap();
        let set = back.restore_set(&tree).unwrap();
        let original = PointSet::from_keyed_points(
            2,
            rec.refined.as_ref().unwrap().unit.clone(),
            rec.refined.as_ref().unwrap().keys.clone(),
            {
                let lattice = PointSet::from_tree(&tree, &rec.spec.bounds, 1);
                let level: std::collections::HashMap<u64, u8> =
                    lattice.keys().iter().copied().zip(lattice.levels().iter().copied()).collect();
                rec.refined.as_ref().unwrap().keys.iter().map(|k| level[k]).collect()
            },
            &rec.spec.bounds,
            rec.version,
        );
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(set.unit_points()), bits(original.unit_points()));
        assert_eq!(bits(set.box_points()), bits(original.box_points()));
        assert_eq!((set.keys(), set.levels()), (original.keys(), original.levels()));
        assert_ne!(
            set.unit_points(),
            PointSet::from_tree(&tree, &rec.spec.bounds, 1).unit_points()
        );
        // Written again from the restored set, the same points.
        assert_eq!(RefinedPoints::of(&set), RefinedPoints::of(&original));
    }

    #[test]
    fn refined_points_that_do_not_fit_the_tree_are_refused() {
        let l = Limits::default();
        let tree = record("a").restore_tree(&l).unwrap();
        type Spoil = fn(&mut RefinedPoints);
        let cases: [(Spoil, &str); 5] = [
            (|p| p.unit.truncate(p.unit.len() - 1), "not one point of the tree's dims per node"),
            (|p| p.keys[0] = u64::MAX, "a key is not a node of the tree, or repeats"),
            (|p| p.keys[1] = p.keys[0], "a key is not a node of the tree, or repeats"),
            (|p| p.unit[3] = f64::NAN, "a coordinate is outside the unit cube"),
            (
                |p| {
                    let first = p.unit[..2].to_vec();
                    p.unit[2..4].copy_from_slice(&first);
                },
                "two points coincide",
            ),
        ];
        for (spoil, why) in cases {
            let mut rec = refined_record("a");
            spoil(rec.refined.as_mut().unwrap());
            let e = rec.restore_set(&tree).unwrap_err().to_string();
            assert_eq!(e, format!("its refined points do not fit the tree: {why}"));
        }
    }

    /// Written by the format-2 build (an `adaspace serve` of at most 16 dims: a 3-D
    /// manual session with hold-out 0.25, floor 1 and warm-up 5, adapted once to 3000
    /// queries); it must load for as long as format 2 is read.
    const V2_FILE: &[u8] = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/9323d77a-e2c7-4405-8b1b-b0955679b8f0.session"
    ));

    #[test]
    fn a_format_2_file_still_loads_with_the_split_its_tree_holds() {
        assert_eq!(u32::from_le_bytes(V2_FILE[8..12].try_into().unwrap()), 2);
        let rec = decode::<SessionRecord>(V2_FILE).unwrap();
        assert_eq!(rec.id, "9323d77a-e2c7-4405-8b1b-b0955679b8f0");
        assert_eq!((rec.spec.name.as_str(), rec.spec.size, rec.spec.dims()), ("v2-fixture", 73, 3));
        assert_eq!(
            (rec.spec.bounds.low(), rec.spec.bounds.high()),
            (&[-1.0, 0.0, -3.0][..], &[1.0, 2.0, 3.0][..])
        );
        assert_eq!(
            (rec.policy.mode, rec.policy.warmup, rec.policy.max_iterations),
            (PolicyMode::Manual, 5, 2)
        );
        assert_eq!(rec.policy.holdout, Holdout::new(0.25).unwrap());
        assert_eq!(rec.policy.rules, UpdateRules { expansion: Expansion::Demand, min_level: 1 });
        assert_eq!((rec.policy.split, rec.policy.refine_steps), (Split::Full, 0));
        assert_eq!((rec.version, rec.counters.queries, rec.counters.swaps), (2, 3000, 1));
        let tree = rec.restore_tree(&Limits::default()).unwrap();
        assert_eq!((tree.len(), tree.split()), (73, Split::Full));
        // Written again, it is a format-3 file of the same session.
        let again = encode(&rec).unwrap();
        assert_eq!(u32::from_le_bytes(again[8..12].try_into().unwrap()), 4);
        assert_eq!(decode::<SessionRecord>(&again).unwrap(), rec);
    }

    /// A 17-D session (the binary split, past the 2^n split's 16 dims) round-trips, and
    /// a record whose policy names another split than its tree holds is refused.
    #[test]
    fn a_17_dim_binary_split_session_round_trips_and_its_split_must_match_the_tree() {
        let l = Limits::default();
        assert!(l.max_dims >= 17);
        let cfg = TreeConfig { dims: 17, size: 300, error_fn: ErrorFn::Square, max_depth: 24 };
        let tree = Tree::with_split(cfg, Split::Widest, UpdateRules::default(), &l).unwrap();
        let mut rec = record("b");
        rec.spec.bounds = Bounds::new(vec![-1.0; 17], vec![1.0; 17], &l).unwrap();
        rec.spec.size = 300;
        rec.spec.error_fn = ErrorFn::Square;
        rec.spec.max_depth = 24;
        rec.policy.rules = UpdateRules::default();
        rec.policy.split = Split::Widest;
        rec.tree = tree.snapshot();
        let back = decode::<SessionRecord>(&encode(&rec).unwrap()).unwrap();
        assert_eq!(back, rec);
        assert_eq!(back.restore_tree(&l).unwrap().split(), Split::Widest);
        let mut wrong = rec.clone();
        wrong.policy.split = Split::Full;
        let e = wrong.restore_tree(&l).unwrap_err().to_string();
        assert_eq!(e, "the policy's split = full is not the tree's, widest");
        let mut wrong = record("a");
        wrong.policy.split = Split::Widest;
        let e = wrong.restore_tree(&l).unwrap_err().to_string();
        assert_eq!(e, "the policy's split = widest is not the tree's, full");
    }

    /// The bytes of format 4 are the postcard of the record's fields in declaration
    /// order (format 3's, then the step count at the policy's end and the refined points
    /// at the record's).
    #[test]
    fn format_4_bytes_are_the_fields_in_order() {
        let rec = refined_record("a");
        let body = postcard::to_stdvec(&(
            &rec.id,
            rec.created_at_ms,
            (
                &rec.spec.bounds,
                rec.spec.size,
                rec.spec.error_fn,
                rec.spec.max_depth,
                &rec.spec.name,
                rec.spec.idle_ttl_secs,
            ),
            (
                rec.policy.mode,
                rec.policy.adapt_every,
                rec.policy.warmup,
                rec.policy.max_iterations,
                rec.policy.holdout,
                rec.policy.rules,
                rec.policy.split,
                rec.policy.min_interval,
                rec.policy.max_interval,
                rec.policy.decay,
                rec.policy.refine_steps,
            ),
            rec.version,
            &rec.tree,
            rec.counters,
            Some((&rec.refined.as_ref().unwrap().keys, &rec.refined.as_ref().unwrap().unit)),
        ))
        .unwrap();
        assert_eq!(encode(&rec).unwrap(), crate::frame::frame(4, &body));
    }

    #[test]
    fn a_record_that_does_not_match_its_spec_is_refused() {
        let l = Limits::default();
        let mut bigger = record("a");
        bigger.spec.size = 22;
        assert!(matches!(bigger.restore_tree(&l), Err(RecordError::TreeMismatch)));
        let mut zero = record("a");
        zero.version = 0;
        assert!(matches!(zero.restore_tree(&l), Err(RecordError::Version { got: 0, .. })));
        let mut last = record("a");
        last.version = SessionRecord::MAX_VERSION;
        last.restore_tree(&l).unwrap();
        for past in [SessionRecord::MAX_VERSION + 1, u64::MAX] {
            last.version = past;
            let e = last.restore_tree(&l).unwrap_err().to_string();
            assert_eq!(e, format!("version must be in 1..=9007199254740991, got {past}"));
        }
        assert_eq!(SessionRecord::next_version(1), Some(2));
        assert_eq!(SessionRecord::next_version(SessionRecord::MAX_VERSION), None);
        assert_eq!(SessionRecord::next_version(u64::MAX), None);
        let tight = Limits { max_size: 10, ..l };
        assert!(matches!(record("a").restore_tree(&tight), Err(RecordError::Space(_))));
        let mut torn = record("a");
        torn.tree.coords.pop();
        assert!(matches!(torn.restore_tree(&l), Err(RecordError::Space(_))));
    }
}
