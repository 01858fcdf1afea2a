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
    /// The memory budget: the sum of live sessions' sizes (points) at most. A creation
    /// over it is refused; restored sessions count but are never dropped for it.
    pub max_total_points: u64,
    /// The idle TTL a session gets when its CreateSession names none (`--session-idle-ttl`),
    /// seconds; 0 = never. Not a limit on what a client may ask.
    pub default_idle_ttl_secs: u64,
}

impl ServerLimits {
    /// Points per session by default: 2^20 (the core itself accepts up to 2^21).
    pub const DEFAULT_MAX_SIZE: u64 = 1 << 20;

    /// Resident bytes per point of a session while it adapts, rounded up from the
    /// measured peak (456 B per point of size for a 3-D session of 2^20 points adapting
    /// on 100 000 samples; 388 B steady once adapted; docs/operations.md, "Memory"). The budget is
    /// charged at this rate so that every session adapting at once still fits.
    pub const PEAK_BYTES_PER_POINT: u64 = 512;

    /// The default `--max-total-points`: half the machine's memory at
    /// [`Self::PEAK_BYTES_PER_POINT`], leaving the other half to the buffers, the
    /// connections and the rest of the machine; 4 GiB of memory assumed where
    /// `/proc/meminfo` cannot be read.
    pub fn default_max_total_points() -> u64 {
        let total = machine_memory_bytes().unwrap_or(4 << 30);
        (total / 2 / Self::PEAK_BYTES_PER_POINT).max(Self::DEFAULT_MAX_SIZE)
    }
}

/// `MemTotal` of `/proc/meminfo`, in bytes (Linux; `None` elsewhere).
fn machine_memory_bytes() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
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
            max_total_points: Self::default_max_total_points(),
            default_idle_ttl_secs: 0,
        }
    }
}
