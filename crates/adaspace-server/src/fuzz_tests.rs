//! Arbitrary bytes into everything that reads untrusted input without a server around it:
//! the store decoder (`store::decode::<SessionRecord>`, raw and inside a valid frame so
//! the body decoder is reached) and every request conversion of `grpc::convert` (each
//! request message decoded from the bytes, as tonic would, then validated). Nothing may
//! panic, and a conversion that succeeds must give a value within the limits.
//!
//! `PROPTEST_CASES` sets the cases per property (default 256 here; README gives the long
//! run). Cases proptest finds are kept in `proptest-regressions/` and replayed first.

use proptest::prelude::*;
use prost::Message;

use crate::{
    grpc::convert,
    limits::ServerLimits,
    session::{NewSession, Policy, SessionRecord},
    store,
};
use adaspace_proto::v1 as pb;

/// Small limits, so arbitrary bytes can reach each limit's edge.
fn limits() -> ServerLimits {
    let mut l = ServerLimits::default();
    l.space.max_size = 1000;
    l.max_preset_samples = 500;
    l
}

/// A framed file around `body` (magic, format version, checksum), as the store writes.
fn framed(version: u32, body: &[u8]) -> Vec<u8> {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in body {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut out = b"ADASPACE".to_vec();
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&h.to_le_bytes());
    out.extend_from_slice(body);
    out
}

proptest! {
    #[test]
    fn the_store_decoder_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512),
                                      version in 0u32..4) {
        let _ = store::decode::<SessionRecord>(&bytes);
        let _ = store::decode::<SessionRecord>(&framed(version, &bytes));
    }

    #[test]
    fn create_session_conversion_never_panics_and_respects_limits(
        bytes in proptest::collection::vec(any::<u8>(), 0..256),
    ) {
        let l = limits();
        if let Ok(req) = pb::CreateSessionRequest::decode(bytes.as_slice()) {
            if let Ok(new) = NewSession::try_from((&req, &l)) {
                prop_assert!(new.spec.size >= 1 && new.spec.size as u64 <= l.space.max_size);
                prop_assert!(new.spec.dims() >= 1 && new.spec.dims() <= l.space.max_dims);
                prop_assert!(new.preset_unit.iter().all(|u| (0.0..=1.0).contains(u)));
                for (lo, hi) in new.spec.bounds.low().iter().zip(new.spec.bounds.high()) {
                    prop_assert!((*hi as f32 - *lo as f32).is_finite());
                    prop_assert!((*lo as f32) < (*hi as f32));
                }
            }
        }
    }

    #[test]
    fn policy_and_adapt_conversions_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..64),
    ) {
        if let Ok(req) = pb::UpdateSessionRequest::decode(bytes.as_slice()) {
            if let Ok(p) = convert::policy_from_proto(req.policy.as_ref()) {
                prop_assert!(p.max_iterations <= Policy::MAX_ITERATIONS && p.adapt_every > 0);
            }
        }
        if let Ok(req) = pb::AdaptRequest::decode(bytes.as_slice()) {
            if let Ok(Some(n)) = convert::max_iterations_of(&req) {
                prop_assert!(n <= Policy::MAX_ITERATIONS);
            }
        }
        let _ = convert::check_float32_box(
            &bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect::<Vec<_>>(),
            &bytes.chunks_exact(8).rev().map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect::<Vec<_>>(),
        );
    }
}
