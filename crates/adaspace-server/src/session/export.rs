//! The ExportSession / ImportSession blob: one session's full state, moved between
//! replicas. It is the store's framing twice over: the outer frame (magic, format
//! version, checksum, postcard body) holds a kind tag, the session id, the exporting
//! node, the key its import receipt is made with (`super::moves`), the optional
//! buffered samples, and the session's [`SessionRecord`] as the exact
//! bytes its file would hold (itself framed, versioned and checksummed by the store).
//! So the record's format and its decoders for older versions are reused unchanged,
//! and this module touches the store only through `encode`/`decode` and the `Record`
//! trait: the seam that must follow the store if it moves.

use serde::{Deserialize, Serialize};

use super::{moves::MoveKey, SessionError, SessionRecord};
use crate::store::{decode, encode, DecodeError, Record, StoreError};

/// Sets an export apart from every other adaspace frame (a session file has the same
/// magic): a body without it is refused as foreign.
const KIND: [u8; 8] = *b"SESSEXPT";

/// The outer record of an export.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ExportBody {
    kind: [u8; 8],
    id: String,
    source_node: String,
    /// `store::encode(&SessionRecord)`: the session file's bytes.
    record: Vec<u8>,
    /// Buffered samples, unit-cube rows packed; empty unless asked for.
    samples: Vec<f64>,
    /// The source's key for this session's import receipts.
    move_key: MoveKey,
}

/// Format 1: no move key (its imports answer no receipt, so CompleteMove refuses them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct ExportBodyV1 {
    kind: [u8; 8],
    id: String,
    source_node: String,
    record: Vec<u8>,
    samples: Vec<f64>,
}

impl Record for ExportBody {
    /// 1: the first export format. 2: the move key.
    const FORMAT_VERSION: u32 = 2;

    fn id(&self) -> &str {
        &self.id
    }

    fn decode_body(version: u32, body: &[u8]) -> Result<Self, DecodeError> {
        if version == 1 {
            let v1: ExportBodyV1 = postcard::from_bytes(body)?;
            return Ok(Self {
                kind: v1.kind,
                id: v1.id,
                source_node: v1.source_node,
                record: v1.record,
                samples: v1.samples,
                move_key: [0; 32],
            });
        }
        Ok(postcard::from_bytes(body)?)
    }
}

/// A decoded export.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    pub record: SessionRecord,
    pub source_node: String,
    pub samples: Vec<f64>,
    /// `None` for a format-1 export.
    pub move_key: Option<MoveKey>,
}

/// The blob of `record` (and `samples`), exported by `source_node`, whose importer
/// makes its receipt with `move_key`.
pub fn encode_export(
    record: &SessionRecord,
    source_node: &str,
    samples: Vec<f64>,
    move_key: &MoveKey,
) -> Result<Vec<u8>, StoreError> {
    let body = ExportBody {
        kind: KIND,
        id: record.id.clone(),
        source_node: source_node.to_owned(),
        record: encode(record)?,
        samples,
        move_key: *move_key,
    };
    Ok(encode(&body)?)
}

/// Reads a blob back; anything that is not a whole export of this or an older format is
/// [`SessionError::BadExport`] saying what is wrong with it.
pub fn decode_export(data: &[u8]) -> Result<Exported, SessionError> {
    let bad = |why: String| SessionError::BadExport { why };
    let body = decode::<ExportBody>(data).map_err(|e| bad(e.to_string()))?;
    if body.kind != KIND {
        return Err(bad("not a session export (another kind of adaspace data)".into()));
    }
    let record = decode::<SessionRecord>(&body.record)
        .map_err(|e| bad(format!("the session record inside: {e}")))?;
    if record.id != body.id {
        return Err(bad(format!(
            "the export names session {} but holds session {}",
            super::echo(&body.id),
            super::echo(&record.id)
        )));
    }
    let move_key = (body.move_key != [0; 32]).then_some(body.move_key);
    Ok(Exported { record, source_node: body.source_node, samples: body.samples, move_key })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::{Counters, Policy, SessionSpec};
    use adaspace_core::{Bounds, ErrorFn, Limits, Tree, TreeConfig};

    fn record() -> SessionRecord {
        let l = Limits::default();
        let cfg = TreeConfig { dims: 1, size: 7, error_fn: ErrorFn::Square, max_depth: 10 };
        SessionRecord {
            id: "1.6f1c2a3e-9b7d-4e21-8f00-5a4b3c2d1e0f".into(),
            created_at_ms: 1,
            spec: SessionSpec {
                bounds: Bounds::new(vec![0.0], vec![1.0], &l).unwrap(),
                size: 7,
                error_fn: ErrorFn::Square,
                max_depth: 10,
                name: String::new(),
                idle_ttl_secs: 0,
            },
            policy: Policy::default(),
            version: 5,
            tree: Tree::new(cfg, &l).unwrap().snapshot(),
            refined: None,
            counters: Counters { queries: 3, ..Counters::default() },
        }
    }

    #[test]
    fn round_trips_and_refuses_damage_and_foreign_data() {
        let rec = record();
        let key = [7; 32];
        let blob = encode_export(&rec, "1", vec![0.5, 0.25], &key).unwrap();
        let back = decode_export(&blob).unwrap();
        assert_eq!(
            back,
            Exported {
                record: rec.clone(),
                source_node: "1".into(),
                samples: vec![0.5, 0.25],
                move_key: Some(key),
            }
        );
        // A format-1 export (no key) still imports, without a key.
        let v1 = ExportBodyV1 {
            kind: KIND,
            id: rec.id.clone(),
            source_node: "1".into(),
            record: encode(&rec).unwrap(),
            samples: vec![],
        };
        let v1 = adaspace_store::frame(1, &postcard::to_allocvec(&v1).unwrap());
        assert_eq!(decode_export(&v1).unwrap().move_key, None);
        let mut flipped = blob.clone();
        *flipped.last_mut().unwrap() ^= 0x40;
        let e = decode_export(&flipped).unwrap_err().to_string();
        assert!(e.contains("checksum mismatch"), "{e}");
        // A session file is adaspace data, but not an export.
        let e = decode_export(&encode(&rec).unwrap()).unwrap_err().to_string();
        assert!(e.contains("not a valid adaspace session export"), "{e}");
        assert!(decode_export(b"").is_err());
        assert!(decode_export(b"{\"id\": 1}").is_err());
    }
}
