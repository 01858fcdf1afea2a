//! What an embedded session is and how it adapts, validated as the server validates a
//! CreateSession or UpdateSession request (`src/grpc/convert.rs`), so a spec the server
//! refuses is refused here with the same exception, and one it accepts behaves the same.

use adaspace_core::{
    AdaptOptions, Bounds, ErrorFn, Expansion, Holdout, Limits, SpaceError, TreeConfig, UpdateRules,
};

use crate::error::EmbedError;

/// Longest session name (the server's `MAX_NAME_LEN`).
pub const MAX_NAME_LEN: usize = 128;

/// When a session adapts (the server's `PolicyMode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Auto,
    Manual,
    Off,
}

impl Mode {
    pub fn parse(s: &str) -> Result<Self, EmbedError> {
        match s {
            "auto" => Ok(Self::Auto),
            "manual" => Ok(Self::Manual),
            "off" => Ok(Self::Off),
            other => Err(EmbedError::Client(format!(
                "adaptation must be one of ['auto', 'manual', 'off']; got {other:?}"
            ))),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Manual => "manual",
            Self::Off => "off",
        }
    }
}

/// A session's adaptation policy, defaults resolved: the server's `Policy` plus the
/// held-out fraction and the update rules of issue 10, which the core already has.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Policy {
    pub mode: Mode,
    pub adapt_every: u64,
    pub warmup: u64,
    pub max_iterations: u32,
    pub holdout: Holdout,
    pub rules: UpdateRules,
}

impl Policy {
    pub const DEFAULT_ADAPT_EVERY: u64 = 10_000;
    pub const DEFAULT_MAX_ITERATIONS: u32 = 10;
    pub const MAX_ITERATIONS: u32 = 1000;

    pub fn options(&self, max_iterations: Option<u32>) -> AdaptOptions {
        AdaptOptions {
            max_iterations: max_iterations.unwrap_or(self.max_iterations),
            holdout: self.holdout,
        }
    }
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
    /// Validates the policy for a tree of `cfg` (the floor must fit in it).
    pub fn resolve(&self, cfg: &TreeConfig) -> Result<Policy, EmbedError> {
        let mode = Mode::parse(&self.mode)?;
        let holdout = Holdout::new(self.holdout_fraction.unwrap_or(Holdout::DEFAULT.fraction()))?;
        let expansion: Expansion = self.expansion.parse()?;
        let rules = UpdateRules { expansion, min_level: self.min_level };
        rules.validate(cfg)?;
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
        })
    }
}

/// What a session is; fixed at creation.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    pub bounds: Bounds,
    pub size: usize,
    pub error_fn: ErrorFn,
    pub max_depth: u32,
    pub name: String,
}

impl Spec {
    pub fn dims(&self) -> usize {
        self.bounds.dims()
    }

    pub fn tree_config(&self) -> TreeConfig {
        TreeConfig {
            dims: self.dims(),
            size: self.size,
            error_fn: self.error_fn,
            max_depth: self.max_depth,
        }
    }

    /// Validates a spec in the server's order: float32 box, box, error function, depth,
    /// name, then the tree config against the server's default limits.
    pub fn new(
        low: Vec<f64>,
        high: Vec<f64>,
        size: u64,
        error_fn: ErrorFn,
        max_depth: u32,
        name: String,
    ) -> Result<Self, EmbedError> {
        let limits = limits();
        check_float32_box(&low, &high)?;
        let bounds = Bounds::new(low, high, &limits)?;
        let error_fn = error_fn.validate()?;
        let max_depth = if max_depth == 0 { limits.max_depth } else { max_depth };
        check_name(&name)?;
        let spec = Self {
            bounds,
            size: usize::try_from(size).unwrap_or(usize::MAX),
            error_fn,
            max_depth,
            name,
        };
        spec.tree_config().validate(&limits).map_err(|e| match e {
            SpaceError::Size { max, .. } => SpaceError::Size { got: size, max },
            other => other,
        })?;
        Ok(spec)
    }
}

/// The server's default space limits (`ServerLimits::default().space`): 2^20 points per
/// session, 16 dims, depth 24.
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

fn echo_f64(v: f64) -> String {
    let s = v.to_string();
    if s.len() <= 24 {
        s
    } else {
        format!("{v:e}")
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

/// The server's `check_float32_box` (`src/grpc/convert.rs`, whose doc gives the reasons):
/// actions come back as float32 here too. A pure function that belongs in the core.
fn check_float32_box(low: &[f64], high: &[f64]) -> Result<(), EmbedError> {
    let max = f32::MAX as f64;
    let beyond = |field, axis, v: f64| EmbedError::BeyondFloat32 {
        field,
        axis,
        got: echo_f64(v),
        why: format!("beyond float32 (|value| <= {max:e}), which actions travel as"),
    };
    for (axis, (&l, &h)) in low.iter().zip(high).enumerate() {
        if l.is_finite() && l.abs() > max {
            return Err(beyond("low", axis, l));
        }
        if h.is_finite() && h.abs() > max {
            return Err(beyond("high", axis, h));
        }
        if !(l.is_finite() && h.is_finite() && l < h) {
            continue;
        }
        let width = h as f32 - l as f32;
        if !width.is_finite() {
            return Err(EmbedError::BeyondFloat32 {
                field: "high",
                axis,
                got: echo_f64(h),
                why: format!(
                    "the width high - low = {} is beyond float32 (<= {max:e}), which actions \
                     travel as",
                    echo_f64(h - l)
                ),
            });
        }
        if width <= 0.0 {
            return Err(EmbedError::BeyondFloat32 {
                field: "high",
                axis,
                got: echo_f64(h),
                why: format!(
                    "low = {} and high are the same float32 value, which actions travel as",
                    echo_f64(l)
                ),
            });
        }
    }
    Ok(())
}
