//! What an embedded session is and how it adapts, validated as the server validates a
//! CreateSession or UpdateSession request (`crates/adaspace-server/src/grpc/convert.rs`),
//! so a spec the server refuses is refused here with the same exception, and one it
//! accepts behaves the same.
//! The types are the server's own (`adaspace_store`: the session file holds them), so a
//! session written here is a server session and the other way round.

use adaspace_core::{
    check_float32_box, Bounds, ErrorFn, Expansion, HalfLife, Holdout, Limits, SpaceError, Split,
    UpdateRules,
};
use adaspace_store::{Policy, PolicyMode, SessionSpec};

use crate::error::EmbedError;

/// Longest session name (the server's `MAX_NAME_LEN`).
pub const MAX_NAME_LEN: usize = 128;

pub fn parse_mode(s: &str) -> Result<PolicyMode, EmbedError> {
    match s {
        "auto" => Ok(PolicyMode::Auto),
        "manual" => Ok(PolicyMode::Manual),
        "off" => Ok(PolicyMode::Off),
        "scheduled" => Ok(PolicyMode::Scheduled),
        other => Err(EmbedError::Client(format!(
            "adaptation must be one of ['auto', 'manual', 'off', 'scheduled']; got {other:?}"
        ))),
    }
}

pub fn mode_str(mode: PolicyMode) -> &'static str {
    match mode {
        PolicyMode::Auto => "auto",
        PolicyMode::Manual => "manual",
        PolicyMode::Off => "off",
        PolicyMode::Scheduled => "scheduled",
    }
}

/// The adapt driver's options for one run: `max_iterations` of the call, else the
/// policy's.
pub fn options(policy: &Policy, max_iterations: Option<u32>) -> adaspace_core::AdaptOptions {
    policy.adapt_options(max_iterations.unwrap_or(policy.max_iterations))
}

/// The policy as Python passes it: zeros and `None` mean the defaults, as in the proto.
#[derive(Debug, Clone)]
pub struct PolicyArgs {
    pub mode: String,
    pub adapt_every: u64,
    pub warmup: u64,
    pub max_iterations: u32,
    pub holdout_fraction: Option<f64>,
    pub min_level: u32,
    pub expansion: String,
    /// `None`: the default at creation, the session's own split after.
    pub split: Option<String>,
    /// The schedule's bounds (0 = the defaults) and the decay half-life (`None` = off).
    pub min_interval: u64,
    pub max_interval: u64,
    pub decay_half_life: Option<f64>,
    /// Refinement steps (`None` = the default, 0 = off).
    pub refine_steps: Option<u32>,
}

/// `max_iterations` of a policy or an adapt call: 0 = the default.
pub fn max_iterations(field: &'static str, got: u32) -> Result<Option<u32>, EmbedError> {
    match got {
        0 => Ok(None),
        n if n <= Policy::MAX_ITERATIONS => Ok(Some(n)),
        n => Err(EmbedError::OutOfRange {
            field,
            got: n.into(),
            min: 0,
            max: Policy::MAX_ITERATIONS.into(),
        }),
    }
}

impl PolicyArgs {
    /// Validates the policy for a session of `spec` (the split must serve its dims and
    /// the floor fit in it under that split) whose tree was `built` with a split already
    /// (`None`: a new session).
    pub fn resolve(&self, spec: &SessionSpec, built: Option<Split>) -> Result<Policy, EmbedError> {
        let mode = parse_mode(&self.mode)?;
        let holdout = Holdout::new(self.holdout_fraction.unwrap_or(Holdout::DEFAULT.fraction()))?;
        let expansion: Expansion = self.expansion.parse()?;
        let asked = self.split.as_deref().map(str::parse::<Split>).transpose()?;
        let split = Split::resolve(asked, spec.dims(), built)?;
        let rules = UpdateRules { expansion, min_level: self.min_level };
        rules.validate_for(&spec.tree_config(), split)?;
        let (min_interval, max_interval) =
            Policy::check_schedule(self.min_interval, self.max_interval)?;
        let decay = self.decay_half_life.map(HalfLife::new).transpose()?;
        let refine_steps = match self.refine_steps {
            None => Policy::DEFAULT_REFINE_STEPS,
            Some(n) if n <= Policy::MAX_REFINE_STEPS => n,
            Some(n) => {
                return Err(EmbedError::OutOfRange {
                    field: "policy.refine_steps",
                    got: n.into(),
                    min: 0,
                    max: Policy::MAX_REFINE_STEPS.into(),
                })
            }
        };
        Ok(Policy {
            mode,
            adapt_every: if self.adapt_every == 0 {
                Policy::DEFAULT_ADAPT_EVERY
            } else {
                self.adapt_every
            },
            warmup: self.warmup,
            max_iterations: max_iterations("policy.max_iterations", self.max_iterations)?
                .unwrap_or(Policy::DEFAULT_MAX_ITERATIONS),
            holdout,
            rules,
            split,
            min_interval,
            max_interval,
            decay,
            refine_steps,
        })
    }
}

/// Validates a spec in the server's order: float32 box, box, error function, depth,
/// name, then the tree config against the server's default limits. An embedded session
/// never expires (`idle_ttl_secs` 0), also once a server serves its file.
pub fn new_spec(
    low: Vec<f64>,
    high: Vec<f64>,
    size: u64,
    error_fn: ErrorFn,
    max_depth: u32,
    name: String,
) -> Result<SessionSpec, EmbedError> {
    let limits = limits();
    check_float32_box(&low, &high)?;
    let bounds = Bounds::new(low, high, &limits)?;
    let error_fn = error_fn.validate()?;
    let max_depth = if max_depth == 0 { limits.max_depth } else { max_depth };
    check_name(&name)?;
    let spec = SessionSpec {
        bounds,
        size: usize::try_from(size).unwrap_or(usize::MAX),
        error_fn,
        max_depth,
        name,
        idle_ttl_secs: 0,
    };
    spec.tree_config().validate(&limits).map_err(|e| match e {
        SpaceError::Size { max, .. } => SpaceError::Size { got: size, max },
        other => other,
    })?;
    Ok(spec)
}

/// Where a file's spec differs from the constructor's, as `field: file vs asked`
/// (`None`: they agree). The idle TTL is the server's business and never differs here.
pub fn spec_mismatch(file: &SessionSpec, asked: &SessionSpec) -> Option<String> {
    let mut diffs = Vec::new();
    if file.bounds.low() != asked.bounds.low() {
        diffs.push(format!("low {:?} vs {:?}", file.bounds.low(), asked.bounds.low()));
    }
    if file.bounds.high() != asked.bounds.high() {
        diffs.push(format!("high {:?} vs {:?}", file.bounds.high(), asked.bounds.high()));
    }
    if file.size != asked.size {
        diffs.push(format!("size {} vs {}", file.size, asked.size));
    }
    if file.error_fn != asked.error_fn {
        diffs.push(format!("error_fn {} vs {}", file.error_fn, asked.error_fn));
    }
    if file.max_depth != asked.max_depth {
        diffs.push(format!("max_depth {} vs {}", file.max_depth, asked.max_depth));
    }
    if file.name != asked.name {
        diffs.push(format!("name {} vs {}", echo(&file.name), echo(&asked.name)));
    }
    (!diffs.is_empty()).then(|| diffs.join(", "))
}

/// The server's default space limits (`ServerLimits::default().space`): 2^20 points per
/// session, 64 dims, depth 24.
pub fn limits() -> Limits {
    Limits { max_size: 1 << 20, ..Limits::default() }
}

/// A client-supplied string as a message shows it (the server's `echo`): quoted, at most
/// 64 characters.
pub fn echo(s: &str) -> String {
    const ECHO_CHARS: usize = 64;
    let n = s.chars().count();
    if n <= ECHO_CHARS {
        format!("{s:?}")
    } else {
        let head: String = s.chars().take(ECHO_CHARS).collect();
        format!("{head:?}… ({n} chars)")
    }
}

fn check_name(name: &str) -> Result<(), EmbedError> {
    let ok = name.len() <= MAX_NAME_LEN
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(EmbedError::BadName { got: echo(name), max: MAX_NAME_LEN })
    }
}

/// Whether `id` is a UUID in hyphenated lower-case form: the only form the server keys
/// and restores sessions by (its registry refuses a file holding any other).
pub fn is_canonical_uuid(id: &str) -> bool {
    id.len() == 36
        && id.bytes().enumerate().all(|(i, b)| match i {
            8 | 13 | 18 | 23 => b == b'-',
            _ => b.is_ascii_digit() || (b'a'..=b'f').contains(&b),
        })
}
