//! Proto ⇄ domain. Every check of a request happens here, as `TryFrom` or a
//! `*_from_proto` function (with the limits beside the message where a check needs
//! them), before anything is changed; the other direction is plain `From` or a
//! `*_to_proto` function (functions where both types are other crates').

use prost_types::Timestamp;

use crate::{
    limits::ServerLimits,
    session::{
        check_name, check_policy, check_spec, AdaptReport, NewSession, Policy, PolicyMode, Session,
        SessionError, SessionSpec,
    },
};
use adaspace_core::{
    Bounds, ErrorFn, Expansion, HalfLife, Holdout, PointSet, SpaceError, Split, UpdateRules,
};
use adaspace_proto::v1 as pb;
use adaspace_session::ScheduleDecision;

use pb::{
    adaptation_policy::{Expansion as PbExpansion, Mode, Split as PbSplit},
    error_function::Kind,
};

/// Longest client-chosen session name (the session layer's, which every RPC's check
/// shares).
pub use crate::session::MAX_NAME_LEN;

pub fn timestamp(ms: u64) -> Timestamp {
    Timestamp { seconds: (ms / 1000) as i64, nanos: ((ms % 1000) * 1_000_000) as i32 }
}

/// The request's error function; unset is the default (square).
pub fn error_fn_from_proto(ef: Option<&pb::ErrorFunction>) -> Result<ErrorFn, SessionError> {
    {
        let Some(ef) = ef else { return Ok(ErrorFn::default()) };
        match Kind::try_from(ef.kind) {
            Ok(Kind::Unspecified | Kind::Square) => Ok(ErrorFn::Square),
            Ok(Kind::Direct) => Ok(ErrorFn::Direct),
            Ok(Kind::Sqrt) => Ok(ErrorFn::Sqrt),
            Ok(Kind::Power) => Ok(ErrorFn::power(ef.power)?),
            Err(_) => {
                Err(SessionError::UnknownEnum { field: "error_function.kind", value: ef.kind })
            }
        }
    }
}

pub fn error_fn_to_proto(ef: ErrorFn) -> pb::ErrorFunction {
    {
        let (kind, power) = match ef {
            ErrorFn::Direct => (Kind::Direct, 0.0),
            ErrorFn::Square => (Kind::Square, 0.0),
            ErrorFn::Sqrt => (Kind::Sqrt, 0.0),
            ErrorFn::Power(p) => (Kind::Power, p),
        };
        pb::ErrorFunction { kind: kind as i32, power }
    }
}

fn max_iterations(field: &'static str, got: u32) -> Result<Option<u32>, SessionError> {
    match got {
        0 => Ok(None),
        n if n <= Policy::MAX_ITERATIONS => Ok(Some(n)),
        n => Err(SessionError::OutOfRange {
            field,
            got: n as u64,
            min: 0,
            max: Policy::MAX_ITERATIONS as u64,
        }),
    }
}

// The policy conversions are functions, not `TryFrom`/`From`: `Policy` lives in
// `adaspace-store` (the embedded mode shares the file format) and the proto types in
// `adaspace-proto`, so a trait impl between the two would be an orphan here.

/// The request's policy for a session of `dims` dims whose tree was `built` with a
/// split already (`None`: a new session), validated; unset and zeros mean the defaults,
/// as the proto documents (an unset split: the dims' default, or the built one).
pub fn policy_from_proto(
    p: Option<&pb::AdaptationPolicy>,
    dims: usize,
    built: Option<Split>,
) -> Result<Policy, SessionError> {
    let Some(p) = p else {
        let split = Split::resolve(None, dims, built)?;
        return Ok(Policy { split, ..Policy::default() });
    };
    let mode = match Mode::try_from(p.mode) {
        Ok(Mode::Unspecified | Mode::Auto) => PolicyMode::Auto,
        Ok(Mode::Manual) => PolicyMode::Manual,
        Ok(Mode::Off) => PolicyMode::Off,
        Ok(Mode::Scheduled) => PolicyMode::Scheduled,
        Err(_) => return Err(SessionError::UnknownEnum { field: "policy.mode", value: p.mode }),
    };
    let expansion = match PbExpansion::try_from(p.expansion) {
        Ok(PbExpansion::Unspecified | PbExpansion::Demand) => Expansion::Demand,
        Ok(PbExpansion::Thesis) => Expansion::Thesis,
        Err(_) => {
            return Err(SessionError::UnknownEnum { field: "policy.expansion", value: p.expansion })
        }
    };
    let asked = match PbSplit::try_from(p.split) {
        Ok(PbSplit::Unspecified) => None,
        Ok(PbSplit::Full) => Some(Split::Full),
        Ok(PbSplit::Widest) => Some(Split::Widest),
        Err(_) => return Err(SessionError::UnknownEnum { field: "policy.split", value: p.split }),
    };
    let split = Split::resolve(asked, dims, built)?;
    let (min_interval, max_interval) = Policy::check_schedule(p.min_interval, p.max_interval)?;
    Ok(Policy {
        mode,
        adapt_every: if p.adapt_every == 0 { Policy::DEFAULT_ADAPT_EVERY } else { p.adapt_every },
        warmup: p.warmup,
        max_iterations: max_iterations("policy.max_iterations", p.max_iterations)?
            .unwrap_or(Policy::DEFAULT_MAX_ITERATIONS),
        holdout: p.holdout_fraction.map_or(Ok(Holdout::DEFAULT), Holdout::new)?,
        rules: UpdateRules { expansion, min_level: p.min_level },
        split,
        min_interval,
        max_interval,
        decay: p.decay_half_life.map(HalfLife::new).transpose()?,
        refine_steps: refine_steps(p.refine_steps)?,
    })
}

/// The request's refinement steps: unset is the default, 0 is off.
fn refine_steps(got: Option<u32>) -> Result<u32, SessionError> {
    match got {
        None => Ok(Policy::DEFAULT_REFINE_STEPS),
        Some(n) if n <= Policy::MAX_REFINE_STEPS => Ok(n),
        Some(n) => Err(SessionError::OutOfRange {
            field: "policy.refine_steps",
            got: n.into(),
            min: 0,
            max: Policy::MAX_REFINE_STEPS.into(),
        }),
    }
}

/// The stats' name for why the last adaptation ran or a check skipped one.
pub fn schedule_decision(d: ScheduleDecision) -> pb::session_stats::ScheduleDecision {
    use pb::session_stats::ScheduleDecision as Pb;
    match d {
        ScheduleDecision::None => Pb::Unspecified,
        ScheduleDecision::Interval => Pb::Interval,
        ScheduleDecision::Manual => Pb::Manual,
        ScheduleDecision::ErrorRose => Pb::ErrorRose,
        ScheduleDecision::ReachCollapsed => Pb::ReachCollapsed,
        ScheduleDecision::MaxInterval => Pb::MaxInterval,
        ScheduleDecision::Stable => Pb::Stable,
        ScheduleDecision::NoBaseline => Pb::NoBaseline,
        ScheduleDecision::Converging => Pb::Converging,
    }
}

pub fn policy_to_proto(p: Policy) -> pb::AdaptationPolicy {
    let mode = match p.mode {
        PolicyMode::Auto => Mode::Auto,
        PolicyMode::Manual => Mode::Manual,
        PolicyMode::Off => Mode::Off,
        PolicyMode::Scheduled => Mode::Scheduled,
    };
    pb::AdaptationPolicy {
        mode: mode as i32,
        adapt_every: p.adapt_every,
        warmup: p.warmup,
        max_iterations: p.max_iterations,
        holdout_fraction: Some(p.holdout.fraction()),
        min_level: p.rules.min_level,
        expansion: match p.rules.expansion {
            Expansion::Demand => PbExpansion::Demand,
            Expansion::Thesis => PbExpansion::Thesis,
        } as i32,
        split: match p.split {
            Split::Full => PbSplit::Full,
            Split::Widest => PbSplit::Widest,
        } as i32,
        min_interval: p.min_interval,
        max_interval: p.max_interval,
        decay_half_life: p.decay.map(f64::from),
        refine_steps: Some(p.refine_steps),
    }
}

impl TryFrom<(&pb::CreateSessionRequest, &ServerLimits)> for NewSession {
    type Error = SessionError;

    fn try_from(
        (req, limits): (&pb::CreateSessionRequest, &ServerLimits),
    ) -> Result<Self, SessionError> {
        check_float32_box(&req.low, &req.high)?;
        let bounds = Bounds::new(req.low.clone(), req.high.clone(), &limits.space)?;
        let size = usize::try_from(req.size).unwrap_or(usize::MAX);
        let error_fn = error_fn_from_proto(req.error_function.as_ref())?;
        let max_depth = if req.max_depth == 0 { limits.space.max_depth } else { req.max_depth };
        check_name(&req.name)?;
        let idle_ttl_secs = req.idle_ttl_seconds.unwrap_or(limits.default_idle_ttl_secs);
        let spec = SessionSpec {
            bounds,
            size,
            error_fn,
            max_depth,
            name: req.name.clone(),
            idle_ttl_secs,
        };
        // The checks every RPC carrying a spec or policy runs (ImportSession too).
        check_spec(&spec, limits).map_err(|e| match e {
            // `validate` names usize sizes; keep the request's own value in the message.
            SessionError::Space(SpaceError::Size { max, .. }) => {
                SpaceError::Size { got: req.size, max }.into()
            }
            other => other,
        })?;
        let policy = policy_from_proto(req.policy.as_ref(), spec.dims(), None)?;
        check_policy(&policy, &spec)?;
        let rows = req.preset_samples.len() / spec.dims();
        if rows > limits.max_preset_samples {
            return Err(SessionError::OutOfRange {
                field: "preset_samples (proto-actions)",
                got: rows as u64,
                min: 0,
                max: limits.max_preset_samples as u64,
            });
        }
        let mut preset_unit = Vec::new();
        spec.bounds.import_batch("preset_samples", &req.preset_samples, &mut preset_unit)?;
        Ok(NewSession { spec, policy, preset_unit })
    }
}

/// The float32 box check (the core's, which the embedded mode runs too; its doc gives
/// the reasons).
pub use adaspace_core::check_float32_box;

/// The validated shape of one NearestActions request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Query {
    /// K actually returned: `min(k, points)`.
    pub k: usize,
    pub k_truncated: bool,
    pub record: bool,
    pub rows: usize,
}

/// Validates one NearestActions request against its session and the set that will
/// answer it, importing the proto-actions into `unit` (reused across the stream).
pub fn query(
    req: &pb::NearestActionsRequest,
    session: &Session,
    set: &PointSet,
    limits: &ServerLimits,
    unit: &mut Vec<f64>,
) -> Result<Query, SessionError> {
    let spec = session.spec();
    if req.k == 0 {
        return Err(SpaceError::ZeroK.into());
    }
    if req.k > limits.max_k {
        return Err(SessionError::OutOfRange {
            field: "k",
            got: req.k as u64,
            min: 1,
            max: limits.max_k as u64,
        });
    }
    if req.k as usize > spec.size {
        return Err(SessionError::KAboveSize { k: req.k, size: spec.size });
    }
    let n = spec.dims();
    if req.proto_actions.is_empty() {
        return Err(SessionError::EmptyBatch { dims: n });
    }
    let rows = req.proto_actions.len().div_ceil(n);
    if rows > limits.max_batch {
        return Err(SessionError::OutOfRange {
            field: "batch size (proto_actions / dims)",
            got: rows as u64,
            min: 1,
            max: limits.max_batch as u64,
        });
    }
    let k = (req.k as usize).min(set.len());
    // An answer tonic could not encode would end the stream; refuse it in band instead.
    // Per neighbour: n packed floats, a fixed64 key, a float; 64 bytes of framing.
    let bytes = (rows * k) as u64 * (4 * n as u64 + 12) + 64;
    if bytes > limits.max_message_bytes as u64 {
        return Err(SessionError::ResponseTooLarge { bytes, max: limits.max_message_bytes });
    }
    spec.bounds.import_batch("proto_actions", &req.proto_actions, unit)?;
    Ok(Query { k, k_truncated: k < req.k as usize, record: req.record != Some(false), rows })
}

pub fn max_iterations_of(req: &pb::AdaptRequest) -> Result<Option<u32>, SessionError> {
    max_iterations("max_iterations", req.max_iterations)
}

impl From<&Session> for pb::Session {
    fn from(s: &Session) -> Self {
        let spec = s.spec();
        let set = s.current();
        Self {
            id: s.id().to_owned(),
            spec: Some(pb::SessionSpec {
                low: spec.bounds.low().to_vec(),
                high: spec.bounds.high().to_vec(),
                size: spec.size as u64,
                error_function: Some(error_fn_to_proto(spec.error_fn)),
                policy: Some(policy_to_proto(s.policy())),
                name: spec.name.clone(),
                max_depth: spec.max_depth,
                idle_ttl_seconds: spec.idle_ttl_secs,
            }),
            dims: spec.dims() as u32,
            version: set.version(),
            points: set.len() as u64,
            created_at: Some(timestamp(s.created_at_ms())),
            import_receipt: Vec::new(),
        }
    }
}

pub fn action_set(session_id: &str, set: &PointSet) -> pb::ActionSet {
    pb::ActionSet {
        session_id: session_id.to_owned(),
        version: set.version(),
        dims: set.dims() as u32,
        points: set.box_points().to_vec(),
        keys: set.keys().to_vec(),
        levels: set.levels().iter().map(|&l| l as u32).collect(),
    }
}

pub fn adapt_report(session_id: &str, r: AdaptReport) -> pb::AdaptReport {
    pb::AdaptReport {
        session_id: session_id.to_owned(),
        samples: r.samples,
        mean_error_before: r.mean_error_before,
        mean_error_after: r.mean_error_after,
        size_before: r.size_before,
        size_after: r.size_after,
        pruned: r.pruned,
        expanded: r.expanded,
        swapped: r.swapped,
        stop_reason: r.stop_reason.as_str().to_owned(),
        version_before: r.version_before,
        version_after: r.version_after,
        seconds: r.seconds,
        iterations: r
            .iterations
            .iter()
            .map(|i| pb::IterationReport {
                iteration: i.iteration,
                size: i.size as u64,
                pruned: i.pruned as u64,
                expanded: i.expanded as u64,
                changed: i.changed,
                mean_node_error: i.mean_node_error,
                sample_mean_error: i.sample_mean_error,
                unplaced: i.unplaced as u64,
                holdout_mean_error: i.holdout_mean_error,
            })
            .collect(),
        holdout_samples: r.holdout_samples,
        holdout_error_before: r.holdout_error_before,
        holdout_error_after: r.holdout_error_after,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn create(f: impl FnOnce(&mut pb::CreateSessionRequest)) -> Result<NewSession, SessionError> {
        let mut req = pb::CreateSessionRequest {
            low: vec![-1.0],
            high: vec![1.0],
            size: 15,
            ..Default::default()
        };
        f(&mut req);
        NewSession::try_from((&req, &ServerLimits::default()))
    }

    #[test]
    fn defaults_resolve_and_values_pass_through() {
        let s = create(|_| {}).unwrap();
        assert_eq!(s.spec.error_fn, ErrorFn::Square);
        assert_eq!(s.policy, Policy::default());
        assert_eq!(s.spec.max_depth, ServerLimits::default().space.max_depth);
        let s = create(|r| {
            r.error_function = Some(pb::ErrorFunction { kind: Kind::Power as i32, power: 1.5 });
            r.policy = Some(pb::AdaptationPolicy {
                mode: 2,
                adapt_every: 5,
                warmup: 7,
                max_iterations: 3,
                holdout_fraction: Some(0.5),
                min_level: 2,
                expansion: PbExpansion::Thesis as i32,
                split: PbSplit::Unspecified as i32,
                min_interval: 300,
                max_interval: 0,
                decay_half_life: Some(900.0),
                refine_steps: Some(6),
            });
            r.preset_samples = vec![0.0, 1.0, 3.0];
            r.name = "a-b.c_1".into();
        })
        .unwrap();
        assert_eq!(s.spec.error_fn, ErrorFn::Power(1.5));
        assert_eq!(
            s.policy,
            Policy {
                mode: PolicyMode::Manual,
                adapt_every: 5,
                warmup: 7,
                max_iterations: 3,
                holdout: Holdout::new(0.5).unwrap(),
                rules: UpdateRules { expansion: Expansion::Thesis, min_level: 2 },
                split: Split::Full,
                min_interval: 300,
                max_interval: 30_000,
                decay: Some(HalfLife::new(900.0).unwrap()),
                refine_steps: 6,
            }
        );
        let back = policy_to_proto(s.policy);
        assert_eq!(
            (back.holdout_fraction, back.min_level, back.expansion, back.split, back.refine_steps),
            (Some(0.5), 2, PbExpansion::Thesis as i32, PbSplit::Full as i32, Some(6))
        );
        // An unset split is the dims' default at creation, the built one after; a named
        // one other than the built one is refused by name.
        let split_of = |p: Option<&pb::AdaptationPolicy>, dims, built| {
            policy_from_proto(p, dims, built).map(|p| p.split)
        };
        let unset = pb::AdaptationPolicy::default();
        let full = pb::AdaptationPolicy { split: PbSplit::Full as i32, ..Default::default() };
        assert_eq!(split_of(None, 17, None).unwrap(), Split::Widest);
        assert_eq!(split_of(Some(&unset), 16, None).unwrap(), Split::Full);
        assert_eq!(split_of(Some(&unset), 3, Some(Split::Widest)).unwrap(), Split::Widest);
        assert_eq!(
            split_of(Some(&full), 3, Some(Split::Widest)).unwrap_err().to_string(),
            "split = full cannot change: the session's tree was built with split = widest"
        );
        assert_eq!(
            (back.min_interval, back.max_interval, back.decay_half_life),
            (300, 30_000, Some(900.0))
        );
        // Unset is the default fraction; 0 is off.
        let holdout = |h: Option<f64>| {
            create(|r| {
                r.policy = Some(pb::AdaptationPolicy { holdout_fraction: h, ..Default::default() })
            })
            .unwrap()
            .policy
            .holdout
        };
        assert_eq!((holdout(None), holdout(Some(0.0))), (Holdout::DEFAULT, Holdout::OFF));
        assert_eq!(s.preset_unit, vec![0.5, 1.0, 1.0]);
        assert_eq!(policy_to_proto(s.policy).mode, Mode::Manual as i32);
    }

    #[test]
    fn bad_specs_name_field_and_limit() {
        let msg = |f: fn(&mut pb::CreateSessionRequest)| create(f).unwrap_err().to_string();
        assert_eq!(msg(|r| r.size = 0), "size must be in 1..=1048576, got 0");
        assert_eq!(
            msg(|r| r.size = u64::MAX),
            format!("size must be in 1..=1048576, got {}", u64::MAX)
        );
        assert_eq!(msg(|r| r.high = vec![-1.0]), "low[0] = -1 must be below high[0] = -1");
        assert_eq!(msg(|r| r.max_depth = 99), "max_depth must be in 1..=24, got 99");
        assert_eq!(
            msg(|r| r.name = "a b".into()),
            "name must be 1..=128 characters of [A-Za-z0-9._-], got \"a b\""
        );
        assert_eq!(
            msg(|r| r.policy = Some(pb::AdaptationPolicy { mode: 9, ..Default::default() })),
            "policy.mode: unknown enum value 9"
        );
        assert_eq!(
            msg(|r| r.policy = Some(pb::AdaptationPolicy { expansion: 3, ..Default::default() })),
            "policy.expansion: unknown enum value 3"
        );
        assert_eq!(
            msg(|r| r.policy = Some(pb::AdaptationPolicy { split: 3, ..Default::default() })),
            "policy.split: unknown enum value 3"
        );
        assert_eq!(
            msg(|r| r.policy = Some(pb::AdaptationPolicy {
                split: PbSplit::Widest as i32,
                expansion: PbExpansion::Thesis as i32,
                ..Default::default()
            })),
            "split = widest supports expansion = demand only, got expansion = thesis"
        );
        for bad in [f64::NAN, -0.1, 0.95] {
            let err = create(|r| {
                r.policy =
                    Some(pb::AdaptationPolicy { holdout_fraction: Some(bad), ..Default::default() })
            })
            .unwrap_err();
            assert_eq!(err.to_string(), format!("holdout_fraction must be in [0, 0.9], got {bad}"));
        }
        // 1-D, size 15: levels 0..=3 are exactly 15 points; level 4 would need 31.
        assert!(create(
            |r| r.policy = Some(pb::AdaptationPolicy { min_level: 3, ..Default::default() })
        )
        .is_ok());
        assert_eq!(
            msg(|r| r.policy = Some(pb::AdaptationPolicy { min_level: 4, ..Default::default() })),
            "min_level = 4 keeps the full tree of levels 0..=4, 31 points, which does not fit in size = 15"
        );
        assert_eq!(
            msg(|r| {
                r.max_depth = 2;
                r.size = 7;
                r.policy = Some(pb::AdaptationPolicy { min_level: 3, ..Default::default() });
            }),
            "min_level = 3 must not exceed max_depth = 2"
        );
        assert_eq!(
            msg(|r| r.preset_samples = vec![f32::NAN]),
            "preset_samples[0] must be finite, got NaN"
        );
    }

    #[test]
    fn boxes_beyond_float32_are_refused_naming_axis_and_limit() {
        let msg = |low: Vec<f64>, high: Vec<f64>| {
            create(|r| (r.low, r.high) = (low, high)).unwrap_err().to_string()
        };
        let why = "beyond float32 (|value| <= 3.4028234663852886e38), which actions travel as";
        assert_eq!(msg(vec![-1e39], vec![1e39]), format!("low[0] = -1e39: {why}"));
        assert_eq!(msg(vec![0.0, 0.0], vec![1.0, 1e308]), format!("high[1] = 1e308: {why}"));
        assert_eq!(
            msg(vec![-3e38], vec![3e38]),
            "high[0] = 3e38: the width high - low = 6e38 \
             is beyond float32 (<= 3.4028234663852886e38), which actions travel as"
        );
        assert_eq!(
            msg(vec![1e-300], vec![2e-300]),
            "high[0] = 2e-300: low = 1e-300 and high are the same float32 value, which \
             actions travel as"
        );
        // The largest float32 box still passes, and so does a tiny but float32-wide one.
        create(|r| (r.low, r.high) = (vec![-1.5e38], vec![1.5e38])).unwrap();
        create(|r| (r.low, r.high) = (vec![0.0], vec![1e-30])).unwrap();
        for r in [msg(vec![-1e308], vec![1e308]), msg(vec![0.0], vec![1e-300])] {
            assert!(r.len() < 200, "{r}");
        }
    }
}
