//! Child lookup of the arena: a dense block of `2^n` slots per parent for `n <= 4`
//! (cheap, cache friendly) and a hash map from `(parent, branch)` above that, so a 16-D
//! node with one child costs one entry, not 65 536.

use rustc_hash::FxHashMap;

use super::NONE;

/// Above this fan-out child lookup uses a hash map instead of dense blocks.
pub(super) const DENSE_FANOUT_MAX: usize = 16;

#[derive(Debug, Clone)]
pub(super) enum Children {
    Dense { block_of: Vec<u32>, slots: Vec<u32>, free_blocks: Vec<u32> },
    Sparse(FxHashMap<u64, u32>),
}

impl Children {
    pub(super) fn new(fanout: usize) -> Self {
        if fanout <= DENSE_FANOUT_MAX {
            Self::Dense { block_of: Vec::new(), slots: Vec::new(), free_blocks: Vec::new() }
        } else {
            Self::Sparse(FxHashMap::default())
        }
    }

    /// `(parent, branch)` packed into one key; also the key of the demand map.
    #[inline]
    pub(super) fn sparse_key(parent: u32, branch: usize) -> u64 {
        ((parent as u64) << 32) | branch as u64
    }

    #[inline]
    pub(super) fn get(&self, fanout: usize, parent: u32, branch: usize) -> u32 {
        match self {
            Self::Dense { block_of, slots, .. } => {
                let block = block_of[parent as usize];
                if block == NONE {
                    NONE
                } else {
                    slots[block as usize * fanout + branch]
                }
            }
            Self::Sparse(map) => {
                map.get(&Self::sparse_key(parent, branch)).copied().unwrap_or(NONE)
            }
        }
    }

    /// The dense block of `parent`'s children, if it has one (`n <= 4` only).
    #[inline]
    pub(super) fn dense_block(&self, fanout: usize, parent: u32) -> Option<&[u32]> {
        match self {
            Self::Dense { block_of, slots, .. } => {
                let block = block_of[parent as usize];
                (block != NONE)
                    .then(|| &slots[block as usize * fanout..(block as usize + 1) * fanout])
            }
            Self::Sparse(_) => None,
        }
    }

    /// Makes room for one more slot in the arena.
    pub(super) fn grow_slot(&mut self) {
        if let Self::Dense { block_of, .. } = self {
            block_of.push(NONE);
        }
    }

    pub(super) fn set(&mut self, fanout: usize, parent: u32, branch: usize, child: u32) {
        match self {
            Self::Dense { block_of, slots, free_blocks } => {
                let mut block = block_of[parent as usize];
                if block == NONE {
                    block = match free_blocks.pop() {
                        Some(b) => b,
                        None => {
                            slots.resize(slots.len() + fanout, NONE);
                            (slots.len() / fanout - 1) as u32
                        }
                    };
                    block_of[parent as usize] = block;
                }
                slots[block as usize * fanout + branch] = child;
            }
            Self::Sparse(map) => {
                map.insert(Self::sparse_key(parent, branch), child);
            }
        }
    }

    /// Removes one child; `now_childless` releases the parent's dense block.
    pub(super) fn unset(&mut self, fanout: usize, parent: u32, branch: usize, now_childless: bool) {
        match self {
            Self::Dense { block_of, slots, free_blocks } => {
                let block = block_of[parent as usize];
                slots[block as usize * fanout + branch] = NONE;
                if now_childless {
                    block_of[parent as usize] = NONE;
                    free_blocks.push(block);
                }
            }
            Self::Sparse(map) => {
                map.remove(&Self::sparse_key(parent, branch));
            }
        }
    }

    /// Heap bytes of the lookup (a hashbrown entry costs its key, value and one control
    /// byte).
    pub(super) fn heap_bytes(&self) -> usize {
        fn vec<T>(v: &Vec<T>) -> usize {
            v.capacity() * std::mem::size_of::<T>()
        }
        match self {
            Self::Dense { block_of, slots, free_blocks } => {
                vec(block_of) + vec(slots) + vec(free_blocks)
            }
            Self::Sparse(m) => m.capacity() * (std::mem::size_of::<(u64, u32)>() + 1),
        }
    }
}
