//! What survives a restart of one session, and how each stored format version of it
//! decodes. The store frames and checksums it; this module owns its contents.

use serde::{Deserialize, Serialize};

use super::{Counters, Policy, SessionSpec};
use crate::store::{DecodeError, Record};
use adaspace_core::TreeSnapshot;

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
    const FORMAT_VERSION: u32 = 1;

    fn id(&self) -> &str {
        &self.id
    }

    fn decode_body(_version: u32, body: &[u8]) -> Result<Self, DecodeError> {
        Ok(postcard::from_bytes(body)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::PolicyMode;
    use crate::store::{decode, encode};
    use adaspace_core::{Bounds, ErrorFn, Limits, Tree, TreeConfig};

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
            },
            version: 9,
            tree: Tree::new(cfg, &l).unwrap().snapshot(),
            counters: Counters { queries: 5, best_mean_error: 0.25, ..Counters::default() },
        }
    }

    #[test]
    fn a_session_round_trips_through_the_store_format() {
        let rec = record("a");
        let bytes = encode(&rec).unwrap();
        assert_eq!(decode::<SessionRecord>(&bytes).unwrap(), rec);
    }
}
