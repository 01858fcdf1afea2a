//! What survives a restart of one session, and how each stored format version of it
//! decodes. The store frames and checksums it; this module owns its contents.

use serde::{Deserialize, Serialize};

use super::{Counters, Policy, PolicyMode, SessionSpec};
use crate::store::{DecodeError, Record};
use adaspace_core::{Holdout, TreeSnapshot, UpdateRules};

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
}

impl Record for SessionRecord {
    /// 2: the policy gained the held-out fraction, the coverage floor and the expansion
    /// mode. 1: the first format.
    const FORMAT_VERSION: u32 = 2;

    fn id(&self) -> &str {
        &self.id
    }

    fn decode_body(version: u32, body: &[u8]) -> Result<Self, DecodeError> {
        match version {
            1 => Ok(postcard::from_bytes::<v1::SessionRecord>(body)?.into()),
            _ => Ok(postcard::from_bytes(body)?),
        }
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
                    holdout: Holdout::DEFAULT,
                    rules: UpdateRules::default(),
                },
                version: r.version,
                tree: r.tree,
                counters: r.counters,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{decode, encode};
    use adaspace_core::{Bounds, ErrorFn, Expansion, Limits, Tree, TreeConfig};

    fn record(id: &str) -> SessionRecord {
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
            },
            policy: Policy {
                mode: PolicyMode::Manual,
                adapt_every: 7,
                warmup: 3,
                max_iterations: 4,
                holdout: Holdout::new(0.25).unwrap(),
                rules: UpdateRules { expansion: Expansion::Thesis, min_level: 1 },
            },
            version: 9,
            tree: Tree::new(cfg, &l).unwrap().snapshot(),
            counters: Counters { queries: 5, best_mean_error: 0.25, ..Counters::default() },
        }
    }

    /// Written by the format-1 build (before the policy gained hold-out, floor and
    /// expansion); it must load for as long as format 1 is read.
    const V1_FILE: &[u8] = include_bytes!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f.session"
    ));

    #[test]
    fn a_format_1_file_still_loads() {
        assert_eq!(u32::from_le_bytes(V1_FILE[8..12].try_into().unwrap()), 1);
        let rec = decode::<SessionRecord>(V1_FILE).unwrap();
        assert_eq!(rec.id, "6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f");
        assert_eq!(rec.spec.name, "v1-fixture");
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
        let tree = adaspace_core::Tree::from_snapshot(&rec.tree, &Limits::default()).unwrap();
        assert_eq!(tree.len(), 28);
    }

    #[test]
    fn a_session_round_trips_through_the_store_format() {
        let rec = record("a");
        let bytes = encode(&rec).unwrap();
        assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 2);
        assert_eq!(decode::<SessionRecord>(&bytes).unwrap(), rec);
    }
}
