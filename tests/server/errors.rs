//! Refusals: every bad CreateSession, unary call and NearestActions message gets its
//! exact status code and message, changes nothing, and (in band on a stream) leaves the
//! stream open. The server runs with small limits so each limit can be hit.

use std::time::Duration;

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use tonic::{transport::Channel, Code};

use crate::harness::*;

const LIMITS: [&str; 12] = [
    "--max-sessions",
    "4",
    "--max-batch",
    "64",
    "--max-k",
    "32",
    "--max-size",
    "1000",
    "--max-message-bytes",
    "16384",
    "--max-preset-samples",
    "500",
];

/// The request every refused create edits: a valid 2-D manual session of 21 points.
fn base() -> pb::CreateSessionRequest {
    spec(vec![0.0, 0.0], vec![1.0, 1.0], 21, MANUAL, 0)
}

/// A server with [`LIMITS`], and two sessions on it: `s` (manual, named "taken") and `t`
/// (off, asked for 25 points, which the tree can only give as 21).
struct Limited {
    _dir: tempfile::TempDir,
    _server: Server,
    c: ActionSpaceClient<Channel>,
    s: pb::Session,
    t: pb::Session,
}

async fn limited() -> Limited {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &LIMITS);
    let mut c = server.client().await;
    let s = c
        .create_session(pb::CreateSessionRequest { name: "taken".into(), ..base() })
        .await
        .unwrap()
        .into_inner();
    let t = c
        .create_session(spec(vec![0.0, 0.0], vec![1.0, 1.0], 25, OFF, 0))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((t.points, t.spec.as_ref().unwrap().size), (21, 25));
    Limited { _dir: dir, _server: server, c, s, t }
}

/// The session ids the server lists.
async fn ids(c: &mut ActionSpaceClient<Channel>) -> Vec<String> {
    list(c).await.into_iter().map(|x| x.id).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_creates_get_exact_statuses_and_create_nothing() {
    let Limited { _dir, _server, mut c, s, t } = limited().await;
    type Edit = fn(&mut pb::CreateSessionRequest);
    let creates: &[(&str, Edit, Code, &str)] = &[
        (
            "no dims",
            |r| (r.low, r.high) = (vec![], vec![]),
            Code::InvalidArgument,
            "dims must be in 1..=64, got 0",
        ),
        (
            "65 dims",
            |r| (r.low, r.high) = (vec![0.0; 65], vec![1.0; 65]),
            Code::InvalidArgument,
            "dims must be in 1..=64, got 65",
        ),
        (
            "ragged box",
            |r| r.high = vec![1.0],
            Code::InvalidArgument,
            "low has 2 entries but high has 1",
        ),
        (
            "NaN low",
            |r| r.low[1] = f64::NAN,
            Code::InvalidArgument,
            "low[1] must be finite, got NaN",
        ),
        (
            "inf high",
            |r| r.high[0] = f64::INFINITY,
            Code::InvalidArgument,
            "high[0] must be finite, got inf",
        ),
        (
            "low >= high",
            |r| r.low[0] = 1.0,
            Code::InvalidArgument,
            "low[0] = 1 must be below high[0] = 1",
        ),
        ("size 0", |r| r.size = 0, Code::InvalidArgument, "size must be in 1..=1000, got 0"),
        (
            "size over limit",
            |r| r.size = 1001,
            Code::InvalidArgument,
            "size must be in 1..=1000, got 1001",
        ),
        (
            "depth over limit",
            |r| r.max_depth = 30,
            Code::InvalidArgument,
            "max_depth must be in 1..=24, got 30",
        ),
        (
            "power 0",
            |r| r.error_function = Some(pb::ErrorFunction { kind: 4, power: 0.0 }),
            Code::InvalidArgument,
            "error function power must be finite and > 0, got 0",
        ),
        (
            "unknown error fn",
            |r| r.error_function = Some(pb::ErrorFunction { kind: 9, power: 0.0 }),
            Code::InvalidArgument,
            "error_function.kind: unknown enum value 9",
        ),
        (
            "unknown mode",
            |r| r.policy.as_mut().unwrap().mode = 7,
            Code::InvalidArgument,
            "policy.mode: unknown enum value 7",
        ),
        (
            "iterations over limit",
            |r| r.policy.as_mut().unwrap().max_iterations = 1001,
            Code::InvalidArgument,
            "policy.max_iterations must be in 0..=1000, got 1001",
        ),
        (
            "bad name",
            |r| r.name = "has space".into(),
            Code::InvalidArgument,
            "name must be 1..=128 characters of [A-Za-z0-9._-]",
        ),
        (
            "long name",
            |r| r.name = "n".repeat(129),
            Code::InvalidArgument,
            "name must be 1..=128 characters of [A-Za-z0-9._-]",
        ),
        (
            "NaN preset",
            |r| r.preset_samples = vec![0.5, f32::NAN],
            Code::InvalidArgument,
            "preset_samples[1] must be finite, got NaN",
        ),
        (
            "ragged preset",
            |r| r.preset_samples = vec![0.5; 3],
            Code::InvalidArgument,
            "preset_samples has 3 values, which is not a multiple of dims = 2",
        ),
        (
            "preset over limit",
            |r| r.preset_samples = vec![0.5; 1002],
            Code::InvalidArgument,
            "preset_samples (proto-actions) must be in 0..=500, got 501",
        ),
        (
            "message over limit",
            |r| r.preset_samples = vec![0.5; 20_000],
            Code::OutOfRange,
            "decoded message length too large",
        ),
        (
            "name taken",
            |r| r.name = "taken".into(),
            Code::AlreadyExists,
            "name \"taken\" is already used by session",
        ),
    ];
    for (what, edit, code, msg) in creates {
        let mut req = base();
        edit(&mut req);
        let err = c.create_session(req).await.unwrap_err();
        assert_eq!((err.code(), what), (*code, what), "{err:?}");
        assert!(err.message().contains(msg), "{what}: {:?}", err.message());
    }
    assert_eq!(ids(&mut c).await, [s.id.clone(), t.id.clone()]);

    // The sessions limit is a server capacity: RESOURCE_EXHAUSTED.
    c.create_session(base()).await.unwrap();
    c.create_session(base()).await.unwrap();
    let err = c.create_session(base()).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted);
    assert_eq!(err.message(), "sessions limit reached: at most 4 live sessions");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_unary_calls_get_exact_statuses_and_change_nothing() {
    let Limited { _dir, _server, mut c, s, t } = limited().await;
    let unknown = uuid::Uuid::new_v4().to_string();
    let bad_policy = Some(pb::AdaptationPolicy { mode: 5, ..Default::default() });
    // A deadline too short to adapt in: DEADLINE_EXCEEDED at once, from the server itself
    // (tonic's own timer would answer CANCELLED at 30 ms).
    let mut short =
        tonic::Request::new(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 0 });
    short.set_timeout(Duration::from_millis(30));
    let unary: Vec<(&str, Result<(), tonic::Status>, Code, String)> = vec![
        (
            "adapt deadline",
            c.adapt(short).await.map(drop),
            Code::DeadlineExceeded,
            "the call deadline leaves under 50 ms to adapt session".into(),
        ),
        (
            "get empty id",
            c.get_session(pb::GetSessionRequest { session_id: "".into() }).await.map(drop),
            Code::InvalidArgument,
            "session_id \"\" is not a session id (a UUID or <node>.<UUID>)".into(),
        ),
        (
            "get bad id",
            c.get_session(pb::GetSessionRequest { session_id: "nope".into() }).await.map(drop),
            Code::InvalidArgument,
            "session_id \"nope\" is not a session id".into(),
        ),
        (
            "get unknown",
            c.get_session(pb::GetSessionRequest { session_id: unknown.clone() }).await.map(drop),
            Code::NotFound,
            format!("session {unknown} not found"),
        ),
        (
            "delete unknown",
            c.delete_session(pb::DeleteSessionRequest { session_id: unknown.clone() })
                .await
                .map(drop),
            Code::NotFound,
            format!("session {unknown} not found"),
        ),
        (
            "update unknown",
            c.update_session(pb::UpdateSessionRequest {
                session_id: unknown.clone(),
                policy: None,
            })
            .await
            .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "update bad policy",
            c.update_session(pb::UpdateSessionRequest {
                session_id: s.id.clone(),
                policy: bad_policy,
            })
            .await
            .map(drop),
            Code::InvalidArgument,
            "policy.mode: unknown enum value 5".into(),
        ),
        (
            "adapt iterations",
            c.adapt(pb::AdaptRequest { session_id: s.id.clone(), max_iterations: 1001 })
                .await
                .map(drop),
            Code::InvalidArgument,
            "max_iterations must be in 0..=1000, got 1001".into(),
        ),
        (
            "adapt off",
            c.adapt(pb::AdaptRequest { session_id: t.id.clone(), max_iterations: 0 })
                .await
                .map(drop),
            Code::FailedPrecondition,
            "policy mode is off".into(),
        ),
        (
            "adapt unknown",
            c.adapt(pb::AdaptRequest { session_id: unknown.clone(), max_iterations: 0 })
                .await
                .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "action set unknown",
            c.get_action_set(pb::GetActionSetRequest { session_id: unknown.clone() })
                .await
                .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "stats unknown",
            c.get_stats(pb::GetStatsRequest { session_id: unknown.clone() }).await.map(drop),
            Code::NotFound,
            "not found".into(),
        ),
        (
            "watch unknown",
            c.watch_action_set(pb::WatchActionSetRequest {
                session_id: unknown.clone(),
                include_points: false,
            })
            .await
            .map(drop),
            Code::NotFound,
            "not found".into(),
        ),
    ];
    for (what, got, code, msg) in unary {
        let err = got.unwrap_err();
        assert_eq!((err.code(), what), (code, what), "{err:?}");
        assert!(err.message().contains(&msg), "{what}: {:?}", err.message());
    }

    // Nothing changed: the same sessions, s's policy (the refused update) and counters.
    assert_eq!(ids(&mut c).await, [s.id.clone(), t.id.clone()]);
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap();
    assert_eq!(got.into_inner().spec, s.spec);
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill, st.version), (0, 0, 0, 1));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_stream_messages_get_in_band_statuses_and_the_stream_stays_open() {
    let Limited { _dir, _server, mut c, s, t } = limited().await;
    let unknown = uuid::Uuid::new_v4().to_string();
    // In-band errors: each bad request gets its status, and the stream stays open.
    let mut stream = Stream::open(&mut c).await;
    let good = query(&s.id, vec![0.3, 0.3], 2);
    let cases: Vec<(&str, pb::NearestActionsRequest, Code, String)> = vec![
        (
            "NaN",
            query(&s.id, vec![0.1, f32::NAN], 1),
            Code::InvalidArgument,
            "proto_actions[1] must be finite, got NaN".into(),
        ),
        (
            "-inf",
            query(&s.id, vec![f32::NEG_INFINITY, 0.1], 1),
            Code::InvalidArgument,
            "proto_actions[0] must be finite, got -inf".into(),
        ),
        (
            "ragged",
            query(&s.id, vec![0.1; 3], 1),
            Code::InvalidArgument,
            "proto_actions has 3 values, which is not a multiple of dims = 2".into(),
        ),
        (
            "empty",
            query(&s.id, vec![], 1),
            Code::InvalidArgument,
            "proto_actions is empty: send at least one proto-action of 2 values".into(),
        ),
        (
            "k 0",
            query(&s.id, vec![0.1, 0.1], 0),
            Code::InvalidArgument,
            "k must be >= 1, got 0".into(),
        ),
        (
            "k over limit",
            query(&s.id, vec![0.1, 0.1], 33),
            Code::InvalidArgument,
            "k must be in 1..=32, got 33".into(),
        ),
        (
            "k over size",
            query(&s.id, vec![0.1, 0.1], 22),
            Code::InvalidArgument,
            "k = 22 is above the session size 21".into(),
        ),
        (
            "batch over limit",
            query(&s.id, vec![0.1; 130], 1),
            Code::InvalidArgument,
            "batch size (proto_actions / dims) must be in 1..=64, got 65".into(),
        ),
        (
            "response over message limit",
            query(&s.id, vec![0.1; 128], 21),
            Code::InvalidArgument,
            "the response would take up to 26944 bytes, above the message limit of 16384 bytes (max_message_bytes): send fewer proto-actions or a smaller k".into(),
        ),
        (
            "unknown session",
            query(&unknown, vec![0.1, 0.1], 1),
            Code::NotFound,
            format!("session {unknown} not found"),
        ),
        (
            "bad id",
            query("x", vec![0.1, 0.1], 1),
            Code::InvalidArgument,
            "session_id \"x\" is not a session id (a UUID or <node>.<UUID>)".into(),
        ),
    ];
    for (i, (what, mut req, code, msg)) in cases.into_iter().enumerate() {
        req.request_id = 100 + i as u64;
        let resp = stream.ask(req).await;
        let err = resp.error.clone().unwrap_or_else(|| panic!("{what}: no error"));
        assert_eq!((err.code, what), (code as i32, what), "{err:?}");
        assert_eq!(err.message, msg, "{what}");
        assert_eq!(resp.request_id, 100 + i as u64);
        assert!(resp.actions.is_empty() && resp.keys.is_empty() && resp.distances.is_empty());
        let ok = stream.ask(good.clone()).await;
        assert!(ok.error.is_none() && ok.keys.len() == 2, "{what}: the stream did not recover");
    }
    // K above the points the set has now (but within its size): all points, flagged.
    let resp = stream.ask(query(&t.id, vec![0.5, 0.5], 25)).await;
    assert_eq!((resp.k, resp.k_truncated, resp.keys.len(), resp.error), (21, true, 21, None));

    // Nothing changed: the same sessions, versions, and counters of good requests only.
    let st = stats(&mut c, &s.id).await;
    assert_eq!((st.queries, st.recorded_samples, st.buffer_fill, st.version), (11, 11, 11, 1));
    assert_eq!(ids(&mut c).await, [s.id.clone(), t.id.clone()]);
}

/// What a hostile client sends is echoed short: a 100 000-character session id gets
/// INVALID_ARGUMENT with a bounded message on a unary call and in band; a box of ±1e308
/// is refused without printing 309 digits. Ids are compared in canonical form: the
/// upper-case (or simple, or braced) form of a live id finds it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_values_get_short_messages_and_ids_match_in_canonical_form() {
    let Limited { _dir, _server, mut c, s, t } = limited().await;
    // The id alone is over the limited server's message limit: ask a default one.
    let wide_dir = temp_dir();
    let wide = Server::start(wide_dir.path(), &[]);
    let mut w = wide.client().await;
    let huge = "a".repeat(100_000);
    let short = format!(
        "session_id \"{}\"… (100000 chars) is not a session id (a UUID or <node>.<UUID>)",
        "a".repeat(64)
    );
    let err = w.get_session(pb::GetSessionRequest { session_id: huge.clone() }).await.unwrap_err();
    assert_eq!((err.code(), err.message()), (Code::InvalidArgument, short.as_str()));
    let mut wide_stream = Stream::open(&mut w).await;
    let resp = wide_stream.ask(query(&huge, vec![0.1, 0.1], 1)).await;
    let e = resp.error.unwrap();
    assert_eq!((e.code, e.message.as_str()), (Code::InvalidArgument as i32, short.as_str()));
    drop((wide_stream, w, wide));
    let mut stream = Stream::open(&mut c).await;
    let mut name = base();
    name.name = "b".repeat(5000);
    let err = c.create_session(name).await.unwrap_err();
    assert_eq!(
        err.message(),
        format!(
            "name must be 1..=128 characters of [A-Za-z0-9._-], got \"{}\"… (5000 chars)",
            "b".repeat(64)
        )
    );

    // Boxes float32 cannot carry: named axis and limit, short numbers.
    let why = "beyond float32 (|value| <= 3.4028234663852886e38), which actions travel as";
    for (low, high, msg) in [
        (vec![-1e39, 0.0], vec![1e39, 1.0], format!("low[0] = -1e39: {why}")),
        (vec![0.0, -1e308], vec![1.0, 1e308], format!("low[1] = -1e308: {why}")),
        (
            vec![0.0, 0.0],
            vec![1.0, 1e-300],
            "high[1] = 1e-300: low = 0 and high are the same float32 value, which actions \
             travel as"
                .to_owned(),
        ),
    ] {
        let err = c.create_session(pb::CreateSessionRequest { low, high, ..base() }).await;
        let err = err.unwrap_err();
        assert_eq!((err.code(), err.message()), (Code::InvalidArgument, msg.as_str()));
    }

    // UpdateSession without a policy is refused, and the manual session stays manual.
    let err = c
        .update_session(pb::UpdateSessionRequest { session_id: s.id.clone(), policy: None })
        .await
        .unwrap_err();
    assert_eq!((err.code(), err.message()), (Code::InvalidArgument, "policy is required"));
    let got = c.get_session(pb::GetSessionRequest { session_id: s.id.clone() }).await.unwrap();
    assert_eq!(got.into_inner().spec, s.spec);

    // Canonical ids: other spellings of a live id find it and answer with its own form.
    let u = uuid::Uuid::parse_str(&t.id).unwrap();
    for spelling in [t.id.to_uppercase(), u.simple().to_string(), u.braced().to_string()] {
        let got = c.get_session(pb::GetSessionRequest { session_id: spelling.clone() }).await;
        assert_eq!(got.unwrap().into_inner().id, t.id, "{spelling}");
        let resp = stream.ask(query(&spelling, vec![0.1, 0.1], 1)).await;
        assert_eq!((resp.error, resp.keys.len()), (None, 1), "{spelling}");
    }
    c.delete_session(pb::DeleteSessionRequest { session_id: t.id.to_uppercase() }).await.unwrap();
    assert_eq!(ids(&mut c).await, std::slice::from_ref(&s.id));
}

/// The memory budget: a creation that would take the sum of sizes past
/// `--max-total-points` is RESOURCE_EXHAUSTED naming the budget and the use; deleting
/// frees the room.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_memory_budget_refuses_a_creation_beyond_it() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &["--max-total-points", "100"]);
    let mut c = server.client().await;
    let a = c.create_session(spec(vec![0.0], vec![1.0], 60, MANUAL, 0)).await.unwrap();
    let err = c.create_session(spec(vec![0.0], vec![1.0], 41, MANUAL, 0)).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted);
    assert_eq!(
        err.message(),
        "memory budget reached: max_total_points 100, 60 points in use by 1 sessions, this \
         session asks for 41"
    );
    c.create_session(spec(vec![0.0], vec![1.0], 40, MANUAL, 0)).await.unwrap();
    let err = c.create_session(spec(vec![0.0], vec![1.0], 1, MANUAL, 0)).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted);
    c.delete_session(pb::DeleteSessionRequest { session_id: a.into_inner().id }).await.unwrap();
    c.create_session(spec(vec![0.0], vec![1.0], 60, MANUAL, 0)).await.unwrap();
}
