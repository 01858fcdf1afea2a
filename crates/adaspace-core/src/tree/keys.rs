//! Node identities and tree sizes: the stable 64-bit wire id of a lattice node, the
//! order-independent fingerprint mixer, and the sizes of full trees (thesis 4.1.1).

/// splitmix64 finalizer: a good avalanche for the order-independent fingerprint (a sum
/// of mixed key ids) and for hashed ids.
#[inline]
pub(super) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stable 64-bit identity for a node key, used on the wire. Where `n * level + 6`
/// bits suffice it is an exact packing (level in the top 6 bits, then each axis's
/// `level` coordinate bits); deeper keys in high dimensions get a 58-bit hash under the
/// level marker 63 (a collision among a million keys has probability about 1e-6).
pub fn key_id(level: u8, coords: &[u32]) -> u64 {
    let n = coords.len();
    let l = level as usize;
    if n * l <= 58 {
        let mut id = (level as u64) << 58;
        for (j, &c) in coords.iter().enumerate() {
            id |= (c as u64) << (j * l);
        }
        id
    } else {
        let mut h = mix64(level as u64);
        for &c in coords {
            h = mix64(h ^ c as u64);
        }
        (63u64 << 58) | (h >> 6)
    }
}

/// The wire identity of a binary-split node from its heap codes (see [`super::Split`]):
/// a 58-bit hash under the level marker 62, which no key of the 2^n tree carries.
pub fn binary_key_id(codes: &[u32]) -> u64 {
    let mut h = mix64(codes.len() as u64);
    for &c in codes {
        h = mix64(h ^ c as u64);
    }
    (62u64 << 58) | (h >> 6)
}

/// Number of nodes of a full tree of height `h` in `n` dimensions: `sum 2^(n l)`,
/// or `None` if it overflows `u64`.
pub fn full_tree_size(dims: usize, height: u32) -> Option<u64> {
    let mut total: u64 = 0;
    for l in 0..=height {
        let shift = (dims as u64).checked_mul(l as u64)?;
        if shift >= 64 {
            return None;
        }
        total = total.checked_add(1u64 << shift)?;
    }
    Some(total)
}

/// The largest height whose full tree fits in `size` nodes (thesis 4.1.1), capped at
/// `max_depth`.
pub fn initial_height(dims: usize, size: usize, max_depth: u32) -> u32 {
    let mut h = 0;
    while h < max_depth && full_tree_size(dims, h + 1).is_some_and(|s| s <= size as u64) {
        h += 1;
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_ids_pack_exactly() {
        assert_eq!(key_id(0, &[0]), 0);
        assert_eq!(key_id(2, &[3]), (2 << 58) | 3);
        assert_eq!(key_id(3, &[1, 2]), (3 << 58) | 1 | (2 << 3));
        // 16 dims at level 4 needs 64 + 6 bits: hashed, under the marker.
        assert_eq!(key_id(4, &[1; 16]) >> 58, 63);
    }

    #[test]
    fn full_tree_sizes_follow_the_thesis() {
        assert_eq!(full_tree_size(3, 3), Some(585));
        assert_eq!(full_tree_size(4, 3), Some(4369));
        assert_eq!(full_tree_size(16, 4), None);
        assert_eq!(initial_height(3, 1000, 24), 3);
        assert_eq!(initial_height(1, 255, 24), 7);
        assert_eq!(initial_height(1, 255, 5), 5);
    }
}
