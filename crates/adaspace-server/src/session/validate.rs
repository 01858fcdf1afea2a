//! The checks a session's spec and policy pass before a session is made of them,
//! whichever way they arrive: CreateSession (once the request's defaults are resolved),
//! ImportSession (the store record an export carries, which serde decoded without any
//! constructor's checks), UpdateSession (a new policy). One function each, used by all,
//! so no RPC creates what another refuses. Each error names the field and its limit and
//! echoes at most [`super::ECHO_CHARS`] characters of what was sent.

use super::{echo, Policy, SessionError, SessionRecord, SessionSpec};
use crate::limits::ServerLimits;
use adaspace_core::{check_float32_box, Bounds, HalfLife, Holdout, SpaceError};

/// Longest client-chosen session name.
pub const MAX_NAME_LEN: usize = 128;

/// Empty (no name) or 1..=[`MAX_NAME_LEN`] characters of `[A-Za-z0-9._-]`: a name ends
/// up in log lines and metric labels, where a newline or a megabyte would do harm.
pub fn check_name(name: &str) -> Result<(), SessionError> {
    let ok = name.len() <= MAX_NAME_LEN
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(SessionError::BadName { got: echo(name), max: MAX_NAME_LEN })
    }
}

/// A session spec this server can serve: its name, a box float32 can carry (actions
/// travel as float32: a bound beyond it answers infinities, an axis it collapses answers
/// one value), the box, error function, size and depth under `limits`.
pub fn check_spec(spec: &SessionSpec, limits: &ServerLimits) -> Result<(), SessionError> {
    check_name(&spec.name)?;
    let (low, high) = (spec.bounds.low(), spec.bounds.high());
    check_float32_box(low, high)?;
    Bounds::new(low.to_vec(), high.to_vec(), &limits.space)?;
    spec.error_fn.validate()?;
    spec.tree_config().validate(&limits.space)?;
    Ok(())
}

/// A policy `spec` can run, defaults resolved (a 0 that a request reads as "the default"
/// is a value here, and refused): `adapt_every` and `max_iterations` at least 1, at most
/// [`Policy::MAX_ITERATIONS`] iterations, the held-out fraction in range, a split that
/// serves the spec's dims and expansion, and a coverage floor that fits the spec under
/// that split.
pub fn check_policy(policy: &Policy, spec: &SessionSpec) -> Result<(), SessionError> {
    if policy.adapt_every == 0 {
        return Err(SessionError::OutOfRange {
            field: "policy.adapt_every",
            got: 0,
            min: 1,
            max: u64::MAX,
        });
    }
    if !(1..=Policy::MAX_ITERATIONS).contains(&policy.max_iterations) {
        return Err(SessionError::OutOfRange {
            field: "policy.max_iterations",
            got: policy.max_iterations.into(),
            min: 1,
            max: Policy::MAX_ITERATIONS.into(),
        });
    }
    Holdout::new(policy.holdout.fraction())?;
    policy.rules.validate_for(&spec.tree_config(), policy.split)?;
    // Resolved bounds: a 0 here is a value (an import's), refused by the range.
    for (field, got) in
        [("min_interval", policy.min_interval), ("max_interval", policy.max_interval)]
    {
        if got == 0 {
            let (min, max) = (Policy::MIN_INTERVAL, Policy::MAX_INTERVAL);
            return Err(SpaceError::Interval { field, got, min, max }.into());
        }
    }
    Policy::check_schedule(policy.min_interval, policy.max_interval)?;
    if let Some(h) = policy.decay {
        HalfLife::new(h.samples())?;
    }
    if policy.refine_steps > Policy::MAX_REFINE_STEPS {
        return Err(SessionError::OutOfRange {
            field: "policy.refine_steps",
            got: policy.refine_steps.into(),
            min: 0,
            max: Policy::MAX_REFINE_STEPS.into(),
        });
    }
    Ok(())
}

/// A session record from outside (an export) this server can take on: its spec and
/// policy pass [`check_spec`] and [`check_policy`], and its version can still advance
/// (below [`SessionRecord::MAX_VERSION`]: a session that cannot swap is no session to
/// move in).
pub fn check_imported(rec: &SessionRecord, limits: &ServerLimits) -> Result<(), SessionError> {
    check_spec(&rec.spec, limits)?;
    check_policy(&rec.policy, &rec.spec)?;
    if SessionRecord::next_version(rec.version).is_none() || rec.version == 0 {
        return Err(SessionError::OutOfRange {
            field: "version",
            got: rec.version,
            min: 1,
            max: SessionRecord::MAX_VERSION - 1,
        });
    }
    Ok(())
}
