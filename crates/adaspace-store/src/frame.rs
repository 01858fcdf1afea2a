//! The framing of a stored record. File format: the 8-byte magic `ADASPACE`, the format
//! version (u32 LE), an FNV-1a 64 checksum of the body (u64 LE), then the body
//! (postcard). A newer format gets a new version number and a decoder in the record's
//! [`Record::decode_body`]; an unknown version is never guessed at.

use serde::Serialize;

/// The first bytes of every session file.
pub const MAGIC: &[u8; 8] = b"ADASPACE";
/// Magic, version, checksum.
pub const HEADER_LEN: usize = 8 + 4 + 8;

/// What can be stored: a value with an id (the server names its file by it) that encodes
/// to the current format and decodes from every format this build still reads.
pub trait Record: Serialize + Sized {
    /// The format version this build writes.
    const FORMAT_VERSION: u32;
    /// The id the file is named by; the server refuses a file whose record names another.
    fn id(&self) -> &str;
    /// Decodes a checksummed body written at `version`.
    fn decode_body(version: u32, body: &[u8]) -> Result<Self, DecodeError>;
}

/// A record postcard could not encode.
#[derive(Debug, thiserror::Error)]
#[error("encoding session {id}: {cause}")]
pub struct EncodeError {
    pub id: String,
    pub cause: postcard::Error,
}

/// Why a file could not be read back.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error("file is {len} bytes, shorter than the {HEADER_LEN}-byte header")]
    Short { len: usize },
    #[error("not an adaspace session file (bad magic)")]
    Magic,
    #[error("unsupported format version {got} (this build reads 1..={reads})")]
    Version { got: u32, reads: u32 },
    #[error("checksum mismatch (stored {stored:016x}, computed {computed:016x})")]
    Checksum { stored: u64, computed: u64 },
    #[error("body does not decode: {0}")]
    Body(postcard::Error),
}

// By hand rather than `#[from]`, which would also make the postcard error the
// `source()` and print it twice wherever the chain is printed after the message.
impl From<postcard::Error> for DecodeError {
    fn from(e: postcard::Error) -> Self {
        Self::Body(e)
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// `body` framed as format `version`: magic, version, checksum, body. What [`encode`]
/// writes; tests use it to frame bodies of their own.
pub fn frame(version: u32, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&fnv1a(body).to_le_bytes());
    out.extend_from_slice(body);
    out
}

/// The bytes of a record's file, in the current format.
pub fn encode<R: Record>(rec: &R) -> Result<Vec<u8>, EncodeError> {
    let body =
        postcard::to_stdvec(rec).map_err(|cause| EncodeError { id: rec.id().to_owned(), cause })?;
    Ok(frame(R::FORMAT_VERSION, &body))
}

/// Reads a record's file back, whichever format version this build reads it was
/// written in.
pub fn decode<R: Record>(bytes: &[u8]) -> Result<R, DecodeError> {
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Short { len: bytes.len() });
    }
    if &bytes[..8] != MAGIC {
        return Err(DecodeError::Magic);
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version == 0 || version > R::FORMAT_VERSION {
        return Err(DecodeError::Version { got: version, reads: R::FORMAT_VERSION });
    }
    let stored = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let body = &bytes[HEADER_LEN..];
    let computed = fnv1a(body);
    if stored != computed {
        return Err(DecodeError::Checksum { stored, computed });
    }
    R::decode_body(version, body)
}

#[cfg(test)]
pub(crate) mod tests {
    use serde::{Deserialize, Serialize};

    use super::*;

    /// A record of two formats: v1 held a name, v2 adds a count.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub(crate) struct Note {
        pub(crate) id: String,
        pub(crate) name: String,
        pub(crate) count: u32,
    }

    #[derive(Deserialize)]
    struct NoteV1 {
        id: String,
        name: String,
    }

    impl Record for Note {
        const FORMAT_VERSION: u32 = 2;
        fn id(&self) -> &str {
            &self.id
        }
        fn decode_body(version: u32, body: &[u8]) -> Result<Self, DecodeError> {
            Ok(match version {
                1 => {
                    let v1: NoteV1 = postcard::from_bytes(body)?;
                    Note { id: v1.id, name: v1.name, count: 0 }
                }
                _ => postcard::from_bytes(body)?,
            })
        }
    }

    pub(crate) fn note(id: &str) -> Note {
        Note { id: id.into(), name: "arm".into(), count: 3 }
    }

    #[test]
    fn round_trips_and_detects_damage() {
        let rec = note("a");
        let bytes = encode(&rec).unwrap();
        assert_eq!(&bytes[..8], MAGIC);
        assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 2);
        assert_eq!(decode::<Note>(&bytes).unwrap(), rec);
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 1;
        assert!(matches!(decode::<Note>(&flipped), Err(DecodeError::Checksum { .. })));
        assert!(matches!(decode::<Note>(&bytes[..5]), Err(DecodeError::Short { len: 5 })));
        let mut v3 = bytes.clone();
        v3[8] = 3;
        assert!(matches!(decode::<Note>(&v3), Err(DecodeError::Version { got: 3, reads: 2 })));
        let mut v0 = bytes.clone();
        v0[8] = 0;
        assert!(matches!(decode::<Note>(&v0), Err(DecodeError::Version { got: 0, .. })));
        assert!(matches!(decode::<Note>(b"NOTADASPACE-AT-ALL-xxxx"), Err(DecodeError::Magic)));
        // A valid frame around a body that is not a record: postcard's own error.
        assert!(matches!(decode::<Note>(&frame(2, &[0xff; 3])), Err(DecodeError::Body(_))));
    }

    #[test]
    fn an_older_format_still_decodes() {
        let body = postcard::to_stdvec(&("old".to_owned(), "arm".to_owned())).unwrap();
        let got = decode::<Note>(&frame(1, &body)).unwrap();
        assert_eq!(got, Note { id: "old".into(), name: "arm".into(), count: 0 });
    }

    /// The checksum is FNV-1a 64 exactly: files written before this crate existed must
    /// keep verifying.
    #[test]
    fn the_checksum_is_fnv1a_64() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
