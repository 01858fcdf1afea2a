//! ImportSession of forged exports, on real servers over loopback: a blob whose frame
//! and checksums are sound but whose session CreateSession would refuse (a bad name, a
//! box float32 cannot carry, a policy with a zero or an unbounded count) is refused
//! with the same words, and so is a version that cannot advance (versions never wrap):
//! INVALID_ARGUMENT naming the field and the limit, nothing echoed unbounded, nothing
//! created. A session brought in near the last version swaps up to it and then stops
//! adapting (FAILED_PRECONDITION), and a restart restores it rather than quarantining it.
//!
//! The forgeries are made the way a hostile peer would: a real export decoded, its
//! record changed, and encoded again with the server's own `encode_export`, so only the
//! import's checks stand between them and a live session.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use adaspace_server::session::{decode_export, encode_export, SessionRecord};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

async fn import(
    c: &mut ActionSpaceClient<Channel>,
    data: Vec<u8>,
) -> Result<pb::Session, tonic::Status> {
    c.import_session(pb::ImportSessionRequest { data }).await.map(|r| r.into_inner())
}

/// The blob of `base` changed by `forge`.
fn forged(base: &[u8], forge: impl FnOnce(&mut SessionRecord)) -> Vec<u8> {
    let ex = decode_export(base).unwrap();
    let mut rec = ex.record;
    forge(&mut rec);
    let key = ex.move_key.expect("a current export carries its move key");
    encode_export(&rec, &ex.source_node, ex.samples, &key).unwrap()
}

/// The message CreateSession gives for the same fault, which the import's must end with.
async fn create_error(c: &mut ActionSpaceClient<Channel>, req: pb::CreateSessionRequest) -> String {
    let e = c.create_session(req).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    e.message().to_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_import_runs_the_checks_of_create_session() {
    let (d1, d2) = (temp_dir(), temp_dir());
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    let (mut c1, mut c2) = (one.client().await, two.client().await);
    let id = c1.create_session(spec(vec![0.0], vec![1.0], 15, MANUAL, 0)).await.unwrap();
    let id = id.into_inner().id;
    let req = pb::ExportSessionRequest { session_id: id, include_samples: false, seal_seconds: 0 };
    let base = c1.export_session(req).await.unwrap().into_inner().data;

    let long = "x".repeat(100_000);
    let on_create = |f: fn(&mut pb::CreateSessionRequest)| {
        let mut req = spec(vec![0.0], vec![1.0], 15, MANUAL, 0);
        f(&mut req);
        req
    };
    type Forge = Box<dyn FnOnce(&mut SessionRecord)>;
    let cases: Vec<(&str, Forge, Option<pb::CreateSessionRequest>, &str)> = vec![
        (
            "a newline in the name",
            Box::new(|r| r.spec.name = "a\nb".into()),
            Some(on_create(|r| r.name = "a\nb".into())),
            "name must be 1..=128 characters of [A-Za-z0-9._-], got \"a\\nb\"",
        ),
        (
            "a name of 100 000 characters",
            Box::new(move |r| r.spec.name = long),
            Some(on_create(|r| r.name = "x".repeat(100_000))),
            "(100000 chars)",
        ),
        (
            "bounds beyond float32",
            Box::new(|r| r.spec.bounds = bounds(&[-1e39], &[1e39])),
            Some(on_create(|r| (r.low, r.high) = (vec![-1e39], vec![1e39]))),
            "low[0] = -1e39: beyond float32 (|value| <= 3.4028234663852886e38)",
        ),
        (
            "an axis float32 collapses",
            Box::new(|r| r.spec.bounds = bounds(&[1e-300], &[2e-300])),
            Some(on_create(|r| (r.low, r.high) = (vec![1e-300], vec![2e-300]))),
            "low = 1e-300 and high are the same float32 value",
        ),
        (
            "adapt_every = 0",
            Box::new(|r| r.policy.adapt_every = 0),
            None,
            "policy.adapt_every must be in 1..=18446744073709551615, got 0",
        ),
        (
            "max_iterations = 2^32 - 1",
            // (CreateSession's field reads 0 as the default: its range starts at 0.)
            Box::new(|r| r.policy.max_iterations = u32::MAX),
            None,
            "policy.max_iterations must be in 1..=1000, got 4294967295",
        ),
        (
            "max_iterations = 0",
            Box::new(|r| r.policy.max_iterations = 0),
            None,
            "policy.max_iterations must be in 1..=1000, got 0",
        ),
        (
            "a version that cannot advance",
            Box::new(|r| r.version = SessionRecord::MAX_VERSION),
            None,
            "version must be in 1..=9007199254740990, got 9007199254740991",
        ),
        (
            "a version at u64::MAX",
            Box::new(|r| r.version = u64::MAX),
            None,
            "version must be in 1..=9007199254740990, got 18446744073709551615",
        ),
        (
            "version 0",
            Box::new(|r| r.version = 0),
            None,
            "version must be in 1..=9007199254740990, got 0",
        ),
    ];
    for (what, forge, create, want) in cases {
        let e = import(&mut c2, forged(&base, forge)).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{what}: {e:?}");
        let m = e.message();
        assert!(m.starts_with("data is not a valid adaspace session export: its session: "));
        assert!(m.contains(want), "{what}: {m}");
        assert!(m.len() < 400, "{what}: an unbounded echo: {} bytes", m.len());
        if let Some(req) = create {
            // One validation, whichever RPC carries the spec.
            let on_create = create_error(&mut c2, req).await;
            assert!(m.ends_with(&on_create), "{what}: import {m:?}, create {on_create:?}");
        }
        assert!(list(&mut c2).await.is_empty(), "{what}: nothing created");
        assert_eq!(session_files(d2.path()), 0, "{what}: nothing written");
    }
    // The unforged blob still goes in.
    import(&mut c2, base).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_version_stops_at_the_last_one_and_survives_a_restart() {
    let (d1, d2) = (temp_dir(), temp_dir());
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    let (mut c1, mut c2) = (one.client().await, two.client().await);
    let mut rng = StdRng::seed_from_u64(7);
    let id = c1.create_session(spec(vec![0.0], vec![1.0], 31, MANUAL, 0)).await.unwrap();
    let id = id.into_inner().id;
    let req = pb::ExportSessionRequest {
        session_id: id.clone(),
        include_samples: false,
        seal_seconds: 0,
    };
    let base = c1.export_session(req).await.unwrap().into_inner().data;
    let last = SessionRecord::MAX_VERSION;
    let s = import(&mut c2, forged(&base, |r| r.version = last - 1)).await.unwrap();
    assert_eq!(s.version, last - 1);

    let feed = |rng: &mut StdRng, centre: f32| pb::NearestActionsRequest {
        record: Some(true),
        ..query(&id, cluster(rng, &[centre], 0.05, 500), 1)
    };
    let mut stream = Stream::open(&mut c2).await;
    stream.ask(feed(&mut rng, 0.2)).await;
    let adapt = pb::AdaptRequest { session_id: id.clone(), max_iterations: 0 };
    let r = c2.adapt(adapt.clone()).await.unwrap().into_inner();
    assert!(r.swapped);
    assert_eq!((r.version_before, r.version_after), (last - 1, last));
    // At the last version: it serves on, but no adaptation may swap past it.
    stream.ask(feed(&mut rng, 0.8)).await;
    let e = c2.adapt(adapt).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert_eq!(
        e.message(),
        format!(
            "session {id} is at version {last}, the last one: it serves on but cannot adapt any more"
        )
    );
    assert_eq!(stats(&mut c2, &id).await.buffer_fill, 500, "the refused adaptation took nothing");
    let answer = stream.ask(query(&id, vec![0.5], 1)).await;
    assert_eq!((answer.error, answer.version), (None, last));
    stream.finish().await;

    // A restart serves it at that version: not quarantined, not wrapped.
    drop(c2);
    assert!(two.terminate().success());
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    let mut c2 = two.client().await;
    let s = c2.get_session(pb::GetSessionRequest { session_id: id.clone() }).await.unwrap();
    assert_eq!(s.into_inner().version, last);
    assert_eq!(session_files(d2.path()), 1);
    assert!(!file_names(d2.path()).iter().any(|f| f.contains(".corrupt-")), "not moved aside");
}
