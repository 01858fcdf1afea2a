//! Every size limit the server enforces on a request, in one value the registry and the
//! request conversions share. The CLI (`config.rs`) fills it from flags; an embedding
//! program builds it directly.

use adaspace_core::Limits;

/// Every size limit the server enforces on a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerLimits {
    /// What the core accepts: dimensions, points per session, depth.
    pub space: Limits,
    pub max_sessions: usize,
    pub max_batch: usize,
    pub max_k: u32,
    pub max_message_bytes: usize,
    pub buffer_samples: usize,
    pub max_preset_samples: usize,
}

impl ServerLimits {
    /// Points per session by default: 2^20 (the core itself accepts up to 2^21).
    pub const DEFAULT_MAX_SIZE: u64 = 1 << 20;
}

impl Default for ServerLimits {
    fn default() -> Self {
        Self {
            space: Limits { max_size: Self::DEFAULT_MAX_SIZE, ..Limits::default() },
            max_sessions: 256,
            max_batch: 4096,
            max_k: 1024,
            max_message_bytes: 64 << 20,
            buffer_samples: 100_000,
            max_preset_samples: 1_000_000,
        }
    }
}
