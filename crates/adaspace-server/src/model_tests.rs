//! Model-based stateful fuzzing of the session API and the store: proptest draws
//! arbitrary sequences of create / query / record / adapt / update / delete / clean
//! restart / crash, runs them against the real [`Registry`] over a real data directory
//! (each server life its own tokio runtime, as each process would be), and after every
//! step compares what the registry says with a plain model of what it should say: which
//! sessions exist, which call fails with which error (sessions limit, memory budget,
//! taken name, unknown or deleted id, adaptation off), versions, counters, buffered
//! samples, policies, every nearest-neighbour answer against brute force, and after a
//! restart or crash every set exactly as it was served.
//!
//! What the model cannot predict it checks by invariant: whether an adaptation swaps is
//! the driver's business, so the model follows the report (version + 1 exactly when
//! swapped, samples = what it buffered) and keeps the set it then reads. Auto mode is
//! drawn with an `adapt_every` no sequence reaches, so nothing adapts behind the model's
//! back. A crash (the runtime dropped, no shutdown: `kill -9` in-process) may lose
//! counters and a policy change not yet written, never a swapped set; the model accepts
//! the policy as either the last one it knows was written or one set since.
//!
//! `PROPTEST_CASES` sets the sequences (default 24, up to 40 steps each); README gives
//! the long run. Failures proptest finds are kept in `proptest-regressions/` and
//! replayed first.

use std::{path::Path, sync::Arc};

use proptest::prelude::*;
use tokio::runtime::Runtime;

use crate::{
    limits::ServerLimits,
    session::{NewSession, Policy, PolicyMode, Registry, SessionError, SessionSpec},
    store::Store,
};
use adaspace_core::{testing::brute_force_nearest, Bounds, ErrorFn, Scratch};

const MAX_SESSIONS: usize = 4;
const BUDGET: u64 = 150;
/// Far beyond what any sequence records: auto mode never triggers behind the model.
const NEVER: u64 = 1 << 40;

#[derive(Debug, Clone, Copy)]
enum Mode {
    Auto,
    Manual,
    Off,
}

fn policy(mode: Mode, warmup: u64) -> Policy {
    let (mode, adapt_every) = match mode {
        Mode::Auto => (PolicyMode::Auto, NEVER),
        Mode::Manual => (PolicyMode::Manual, NEVER),
        Mode::Off => (PolicyMode::Off, NEVER),
    };
    Policy { mode, adapt_every, warmup, max_iterations: 3, ..Policy::default() }
}

#[derive(Debug, Clone)]
enum Op {
    Create {
        dims: usize,
        size: u64,
        mode: Mode,
        name: Option<u8>,
    },
    /// `s` picks a live session (modulo), or a deleted one when none is live.
    Query {
        s: usize,
        rows: Vec<f64>,
        k: usize,
        upper_case_id: bool,
    },
    Record {
        s: usize,
        rows: usize,
        centre: f64,
    },
    Adapt {
        s: usize,
        iterations: u32,
    },
    Update {
        s: usize,
        mode: Mode,
        warmup: u64,
    },
    Delete {
        s: usize,
    },
    Restart,
    Crash,
}

fn mode() -> impl Strategy<Value = Mode> {
    prop_oneof![Just(Mode::Auto), Just(Mode::Manual), Just(Mode::Off)]
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => (1usize..=3, 1u64..=70, mode(), proptest::option::of(0u8..3))
            .prop_map(|(dims, size, mode, name)| Op::Create { dims, size, mode, name }),
        4 => (0usize..8, proptest::collection::vec(0.0f64..=1.0, 1..=12), 1usize..=9, any::<bool>())
            .prop_map(|(s, rows, k, upper_case_id)| Op::Query { s, rows, k, upper_case_id }),
        4 => (0usize..8, 1usize..=150, 0.0f64..=1.0)
            .prop_map(|(s, rows, centre)| Op::Record { s, rows, centre }),
        3 => (0usize..8, 1u32..=3).prop_map(|(s, iterations)| Op::Adapt { s, iterations }),
        2 => (0usize..8, mode(), 0u64..60)
            .prop_map(|(s, mode, warmup)| Op::Update { s, mode, warmup }),
        1 => (0usize..8).prop_map(|s| Op::Delete { s }),
        1 => Just(Op::Restart),
        1 => Just(Op::Crash),
    ]
}

/// What the model knows of one session.
#[derive(Debug, Clone)]
struct Model {
    id: String,
    dims: usize,
    size: u64,
    name: String,
    policy: Policy,
    /// Policies that may be what a crash restores: the last one known written, then
    /// every one set since.
    durable_policies: Vec<Policy>,
    version: u64,
    /// The set last served: keys and unit-cube points.
    keys: Vec<u64>,
    points: Vec<f64>,
    queries: u64,
    recorded: u64,
    buffered: u64,
    adaptations: u64,
    swaps: u64,
}

/// One server life: its runtime and registry.
struct Life {
    rt: Runtime,
    registry: Arc<Registry>,
}

fn limits() -> ServerLimits {
    ServerLimits {
        max_sessions: MAX_SESSIONS,
        max_total_points: BUDGET,
        buffer_samples: 100_000,
        ..ServerLimits::default()
    }
}

fn start(dir: &Path) -> Life {
    let rt =
        tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let store = Store::open(dir).unwrap();
    let registry = rt.block_on(async { Registry::restore(store, limits()) }).unwrap();
    Life { rt, registry }
}

/// Picks the session an op means: a live one, or else a deleted id (which must be
/// NOT_FOUND everywhere).
enum Target {
    Live(usize),
    Gone(String),
    Nothing,
}

fn target(live: &[Model], gone: &[String], s: usize) -> Target {
    if !live.is_empty() {
        Target::Live(s % live.len())
    } else if !gone.is_empty() {
        Target::Gone(gone[s % gone.len()].clone())
    } else {
        Target::Nothing
    }
}

fn not_found(r: Result<impl std::fmt::Debug, SessionError>, what: &str) {
    match r {
        Err(SessionError::NotFound { .. }) => {}
        other => panic!("{what} on a deleted session: {other:?}"),
    }
}

/// The registry agrees with the model on every live session, set and counter.
fn compare(life: &Life, live: &[Model], after_crash: bool) {
    let listed: Vec<String> = life.registry.list().iter().map(|s| s.id().to_owned()).collect();
    let mut want: Vec<String> = live.iter().map(|m| m.id.clone()).collect();
    let mut got = listed.clone();
    want.sort();
    got.sort();
    assert_eq!(got, want, "live sessions");
    for m in live {
        let s = life.registry.get(&m.id).unwrap();
        assert_eq!(
            (s.spec().dims(), s.spec().size as u64, s.spec().name.as_str()),
            (m.dims, m.size, m.name.as_str())
        );
        if after_crash {
            assert!(
                m.durable_policies.contains(&s.policy()),
                "{}: policy {:?} not in {:?}",
                m.id,
                s.policy(),
                m.durable_policies
            );
        } else {
            assert_eq!(s.policy(), m.policy, "{}: policy", m.id);
        }
        let set = s.current();
        assert_eq!(set.version(), m.version, "{}: version", m.id);
        assert_eq!(set.keys(), &m.keys[..], "{}: keys", m.id);
        assert_eq!(set.unit_points(), &m.points[..], "{}: points", m.id);
        let st = s.stats();
        assert_eq!(st.buffer_fill, m.buffered, "{}: buffered", m.id);
        if !after_crash {
            let c = st.counters;
            assert_eq!(
                (c.queries, c.recorded_samples, c.adaptations, c.swaps),
                (m.queries, m.recorded, m.adaptations, m.swaps),
                "{}: counters",
                m.id
            );
        }
    }
}

/// Adopts what a crash kept (counters, the policy among the candidates).
fn adopt(life: &Life, live: &mut [Model]) {
    for m in live {
        let s = life.registry.get(&m.id).unwrap();
        let c = s.stats().counters;
        // A crash can lose counts made since the last write, never add any.
        assert!(c.swaps <= m.swaps && c.recorded_samples <= m.recorded, "{}: {c:?}", m.id);
        m.policy = s.policy();
        m.durable_policies = vec![m.policy];
        (m.queries, m.recorded, m.adaptations, m.swaps) =
            (c.queries, c.recorded_samples, c.adaptations, c.swaps);
    }
}

fn snapshot(life: &Life, m: &mut Model) {
    let s = life.registry.get(&m.id).unwrap();
    let set = s.current();
    m.version = set.version();
    m.keys = set.keys().to_vec();
    m.points = set.unit_points().to_vec();
    assert!(set.len() as u64 <= m.size, "{}: {} points over size {}", m.id, set.len(), m.size);
}

fn run(ops: Vec<Op>) {
    let dir = tempfile::tempdir().unwrap();
    let mut life = start(dir.path());
    let mut live: Vec<Model> = Vec::new();
    let mut gone: Vec<String> = Vec::new();
    let mut scratch = Scratch::default();
    for (step, op) in ops.into_iter().enumerate() {
        let at = format!("step {step}: {op:?}");
        match op {
            Op::Create { dims, size, mode, name } => {
                let name = name.map_or(String::new(), |n| format!("n{n}"));
                let l = limits();
                let spec = SessionSpec {
                    bounds: Bounds::new(vec![-1.0; dims], vec![2.0; dims], &l.space).unwrap(),
                    size: size as usize,
                    error_fn: ErrorFn::Square,
                    max_depth: 10,
                    name: name.clone(),
                    idle_ttl_secs: 0,
                };
                let p = policy(mode, 0);
                let new = NewSession { spec, policy: p, preset_unit: Vec::new() };
                let got = life.rt.block_on(life.registry.create(new));
                let used: u64 = live.iter().map(|m| m.size).sum();
                // The registry's order of checks: sessions limit, budget, name.
                if live.len() >= MAX_SESSIONS {
                    assert!(
                        matches!(got, Err(SessionError::TooManySessions { .. })),
                        "{at}: {got:?}"
                    );
                } else if used + size > BUDGET {
                    assert!(
                        matches!(got, Err(SessionError::OverBudget { used: u, asked: a, .. }) if u == used && a == size),
                        "{at}: {got:?}"
                    );
                } else if !name.is_empty() && live.iter().any(|m| m.name == name) {
                    assert!(matches!(got, Err(SessionError::NameTaken { .. })), "{at}: {got:?}");
                } else {
                    let s = got.unwrap_or_else(|e| panic!("{at}: {e}"));
                    let mut m = Model {
                        id: s.id().to_owned(),
                        dims,
                        size,
                        name,
                        policy: p,
                        durable_policies: vec![p],
                        version: 1,
                        keys: Vec::new(),
                        points: Vec::new(),
                        queries: 0,
                        recorded: 0,
                        buffered: 0,
                        adaptations: 0,
                        swaps: 0,
                    };
                    snapshot(&life, &mut m);
                    assert_eq!(m.version, 1, "{at}");
                    live.push(m);
                }
            }
            Op::Query { s, rows, k, upper_case_id } => match target(&live, &gone, s) {
                Target::Live(i) => {
                    let m = &mut live[i];
                    let id = if upper_case_id { m.id.to_uppercase() } else { m.id.clone() };
                    let session = life.registry.get(&id).unwrap_or_else(|e| panic!("{at}: {e}"));
                    let set = session.current();
                    assert_eq!(set.version(), m.version, "{at}");
                    let n = m.dims;
                    let usable = rows.len() / n * n;
                    for q in rows[..usable].chunks_exact(n) {
                        let got: Vec<_> = set.nearest(q, k, &mut scratch).to_vec();
                        let want = brute_force_nearest(&m.points, n, q, k.min(m.keys.len()));
                        let got_i: Vec<u32> = got.iter().map(|nb| nb.index).collect();
                        let want_i: Vec<u32> = want.iter().map(|nb| nb.index).collect();
                        assert_eq!(got_i, want_i, "{at}: neighbours of {q:?}");
                    }
                    session.count_queries((usable / n) as u64);
                    m.queries += (usable / n) as u64;
                }
                Target::Gone(id) => not_found(life.registry.get(&id), &at),
                Target::Nothing => {}
            },
            Op::Record { s, rows, centre } => match target(&live, &gone, s) {
                Target::Live(i) => {
                    let m = &mut live[i];
                    let session = life.registry.get(&m.id).unwrap();
                    let unit: Vec<f64> = (0..rows * m.dims)
                        .map(|j| {
                            (centre + 0.1 * ((j * 7919 % 101) as f64 / 101.0 - 0.5)).clamp(0.0, 1.0)
                        })
                        .collect();
                    let kept = session.record(&unit, step);
                    let want = if m.policy.mode == PolicyMode::Off {
                        0
                    } else {
                        let skip = m.policy.warmup.saturating_sub(m.recorded).min(rows as u64);
                        m.recorded += rows as u64;
                        rows as u64 - skip
                    };
                    assert_eq!(kept, want, "{at}: rows kept");
                    m.buffered += kept;
                }
                Target::Gone(id) => not_found(life.registry.get(&id), &at),
                Target::Nothing => {}
            },
            Op::Adapt { s, iterations } => match target(&live, &gone, s) {
                Target::Live(i) => {
                    let session = life.registry.get(&live[i].id).unwrap();
                    let got = life.rt.block_on(session.adapt_now(Some(iterations)));
                    let m = &mut live[i];
                    if m.policy.mode == PolicyMode::Off {
                        assert!(
                            matches!(got, Err(SessionError::AdaptationOff { .. })),
                            "{at}: {got:?}"
                        );
                        continue;
                    }
                    let r = got.unwrap_or_else(|e| panic!("{at}: {e}"));
                    assert_eq!(r.samples, m.buffered, "{at}: samples adapted on");
                    assert_eq!(r.version_before, m.version, "{at}");
                    assert_eq!(r.version_after, m.version + r.swapped as u64, "{at}");
                    assert!(r.samples > 0 || !r.swapped, "{at}: swapped on no samples");
                    m.adaptations += (r.samples > 0) as u64;
                    m.swaps += r.swapped as u64;
                    m.buffered = 0;
                    let before = m.keys.clone();
                    snapshot(&life, m);
                    if !r.swapped {
                        assert_eq!(m.keys, before, "{at}: the set changed without a swap");
                    } else {
                        // The swap wrote the policy of the moment with the set.
                        m.durable_policies = vec![m.policy];
                    }
                }
                Target::Gone(id) => not_found(life.registry.get(&id), &at),
                Target::Nothing => {}
            },
            Op::Update { s, mode, warmup } => match target(&live, &gone, s) {
                Target::Live(i) => {
                    let m = &mut live[i];
                    let p = policy(mode, warmup);
                    life.registry.get(&m.id).unwrap().set_policy(p);
                    m.policy = p;
                    m.durable_policies.push(p);
                }
                Target::Gone(id) => not_found(life.registry.get(&id), &at),
                Target::Nothing => {}
            },
            Op::Delete { s } => match target(&live, &gone, s) {
                Target::Live(i) => {
                    let m = live.remove(i);
                    life.rt
                        .block_on(life.registry.delete(&m.id))
                        .unwrap_or_else(|e| panic!("{at}: {e}"));
                    not_found(life.registry.get(&m.id), &at);
                    assert!(
                        !dir.path().join(format!("{}.session", m.id)).exists(),
                        "{at}: file kept"
                    );
                    gone.push(m.id);
                }
                Target::Gone(id) => not_found(life.rt.block_on(life.registry.delete(&id)), &at),
                Target::Nothing => {}
            },
            Op::Restart => {
                life.rt.block_on(life.registry.shutdown());
                drop(life);
                life = start(dir.path());
                for m in &mut live {
                    m.buffered = 0;
                    m.durable_policies = vec![m.policy];
                }
            }
            Op::Crash => {
                // No shutdown: the workers die with the runtime, as with kill -9.
                drop(life);
                life = start(dir.path());
                for m in &mut live {
                    m.buffered = 0;
                }
                compare(&life, &live, true);
                adopt(&life, &mut live);
            }
        }
        compare(&life, &live, false);
        for id in &gone {
            not_found(life.registry.get(id), &format!("{at}: deleted {id}"));
        }
    }
    // A last clean restart must give back exactly what was served.
    life.rt.block_on(life.registry.shutdown());
    drop(life);
    let life = start(dir.path());
    for m in &mut live {
        m.buffered = 0;
    }
    compare(&life, &live, false);
}

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(24)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    #[test]
    fn the_session_api_follows_its_model(ops in proptest::collection::vec(op(), 1..40)) {
        run(ops);
    }
}
