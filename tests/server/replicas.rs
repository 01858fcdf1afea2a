//! Node ids and moving sessions between replicas, on real servers over loopback: ids
//! name their node (`<node>.<uuid>`, plain UUIDs without a node id), a call that reaches
//! the wrong replica is FAILED_PRECONDITION naming the owner (never NOT_FOUND), and
//! ExportSession / ImportSession / CompleteMove move a session whole (same id, version,
//! set and counters; versions continue) and refuse bad input with the documented codes.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

async fn info(c: &mut ActionSpaceClient<Channel>) -> pb::ServerInfo {
    c.get_server_info(pb::GetServerInfoRequest {}).await.unwrap().into_inner()
}

async fn get(c: &mut ActionSpaceClient<Channel>, id: &str) -> Result<pb::Session, tonic::Status> {
    c.get_session(pb::GetSessionRequest { session_id: id.into() }).await.map(|r| r.into_inner())
}

async fn export(
    c: &mut ActionSpaceClient<Channel>,
    id: &str,
    samples: bool,
    seal_seconds: u32,
) -> pb::SessionExport {
    let req =
        pb::ExportSessionRequest { session_id: id.into(), include_samples: samples, seal_seconds };
    c.export_session(req).await.unwrap().into_inner()
}

async fn import(
    c: &mut ActionSpaceClient<Channel>,
    data: Vec<u8>,
) -> Result<pb::Session, tonic::Status> {
    c.import_session(pb::ImportSessionRequest { data }).await.map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ids_name_their_node_and_the_wrong_replica_is_told_the_owner() {
    let (d1, d2, d3) = (temp_dir(), temp_dir(), temp_dir());
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    // This machine's hostname has no ordinal: no node id, plain UUIDs as before.
    let single = Server::start(d3.path(), &[]);
    let (mut c1, mut c2, mut c3) = (one.client().await, two.client().await, single.client().await);
    assert_eq!(info(&mut c1).await.node_id, "1");
    assert_eq!(info(&mut c3).await.node_id, "");

    let s = c1.create_session(spec(vec![0.0], vec![1.0], 15, MANUAL, 0)).await.unwrap();
    let id = s.into_inner().id;
    let (node, uuid) = id.split_once('.').expect("a node-owned id");
    assert_eq!(node, "1");
    uuid::Uuid::parse_str(uuid).unwrap();
    let plain = c3.create_session(spec(vec![0.0], vec![1.0], 15, MANUAL, 0)).await.unwrap();
    uuid::Uuid::parse_str(&plain.get_ref().id).unwrap();
    let info1 = info(&mut c1).await;
    assert_eq!((info1.sessions, info1.points_in_use), (1, 15));

    // Canonical comparison covers the node form: upper case and a simple UUID find it.
    let loud = format!("1.{}", uuid::Uuid::parse_str(uuid).unwrap().simple()).to_uppercase();
    assert_eq!(get(&mut c1, &loud).await.unwrap().id, id);

    // The wrong replica: FAILED_PRECONDITION naming the owner, in words and a trailer.
    let wrong = get(&mut c2, &id).await.unwrap_err();
    assert_eq!(wrong.code(), Code::FailedPrecondition);
    assert_eq!(
        wrong.message(),
        format!("session {id} is owned by node 1, not this node (2): send the call to node 1")
    );
    assert_eq!(wrong.metadata().get(adaspace_proto::OWNER_NODE_TRAILER).unwrap(), "1");
    let wrong_single = get(&mut c3, &id).await.unwrap_err();
    assert_eq!(wrong_single.code(), Code::FailedPrecondition);
    assert!(wrong_single.message().ends_with("send the call to node 1"));
    // On a stream the same status comes in-band, and the stream stays open.
    let mut stream = Stream::open(&mut c2).await;
    let r = stream.ask(query(&id, vec![0.5], 1)).await;
    let e = r.error.expect("an in-band error");
    assert_eq!(e.code, Code::FailedPrecondition as i32);
    assert!(e.message.ends_with("send the call to node 1"), "{}", e.message);
    assert_eq!(e.owner_node, "1", "the in-band owner field");
    let own = c2.create_session(spec(vec![0.0], vec![1.0], 15, MANUAL, 0)).await.unwrap();
    assert!(stream.ask(query(&own.get_ref().id, vec![0.5], 1)).await.error.is_none());
    stream.finish().await;
    // Every other call by id, too.
    let adapt = c2.adapt(pb::AdaptRequest { session_id: id.clone(), max_iterations: 0 }).await;
    assert_eq!(adapt.unwrap_err().code(), Code::FailedPrecondition);
    let del = c2.delete_session(pb::DeleteSessionRequest { session_id: id.clone() }).await;
    assert_eq!(del.unwrap_err().code(), Code::FailedPrecondition);
    get(&mut c1, &id).await.unwrap();

    // Its own node's unknown ids, and plain unknown UUIDs, are NOT_FOUND.
    let unknown = format!("2.{}", uuid::Uuid::new_v4());
    assert_eq!(get(&mut c2, &unknown).await.unwrap_err().code(), Code::NotFound);
    let unknown = uuid::Uuid::new_v4().to_string();
    assert_eq!(get(&mut c2, &unknown).await.unwrap_err().code(), Code::NotFound);
    // Anything but the two forms is INVALID_ARGUMENT.
    let u = uuid::Uuid::new_v4();
    for bad in [format!("1.{u}x"), format!("a.b.{u}"), format!("no_de.{u}"), format!(".{u}")] {
        let e = get(&mut c1, &bad).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{bad}");
        assert!(e.message().ends_with("is not a session id (a UUID or <node>.<UUID>)"), "{e:?}");
    }
}

#[test]
fn a_bad_node_id_is_refused_at_start() {
    let dir = temp_dir();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .args(["serve", "--listen", "127.0.0.1:0", "--metrics-listen", "off", "--node-id"])
        .arg("Node.1")
        .arg("--data-dir")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--node-id must be 1..=32 characters of [a-z0-9-]"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_moves_whole_and_its_versions_continue() {
    let (d1, d2) = (temp_dir(), temp_dir());
    let mut rng = StdRng::seed_from_u64(3);
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    let (mut c1, mut c2) = (one.client().await, two.client().await);
    let mut req = spec(vec![-1.0, 0.0], vec![1.0, 2.0], 85, MANUAL, 0);
    req.name = "arm".into();
    let id = c1.create_session(req).await.unwrap().into_inner().id;
    let mut stream = Stream::open(&mut c1).await;
    stream.ask(query(&id, cluster(&mut rng, &[0.5, 1.5], 0.1, 3000), 2)).await;
    let r = c1.adapt(pb::AdaptRequest { session_id: id.clone(), max_iterations: 1 }).await;
    assert!(r.unwrap().get_ref().swapped);
    // Samples waiting for the next adaptation travel when asked.
    stream.ask(query(&id, cluster(&mut rng, &[-0.5, 0.5], 0.1, 500), 2)).await;
    stream.finish().await;
    let before = (get(&mut c1, &id).await.unwrap(), action_set(&mut c1, &id).await);
    let stats_before = stats(&mut c1, &id).await;
    assert_eq!(before.0.version, 2);

    let ex = export(&mut c1, &id, true, 30).await;
    assert_eq!(
        (ex.session_id.as_str(), ex.version, ex.source_node.as_str()),
        (id.as_str(), 2, "1")
    );
    // Sealed on the source: still answers, no longer adapts or changes policy.
    let mut s1 = Stream::open(&mut c1).await;
    assert_eq!(s1.ask(query(&id, vec![0.0, 1.0], 1)).await.version, 2);
    s1.finish().await;
    let sealed = c1.adapt(pb::AdaptRequest { session_id: id.clone(), max_iterations: 1 }).await;
    let sealed = sealed.unwrap_err();
    assert_eq!(sealed.code(), Code::FailedPrecondition);
    assert!(sealed.message().contains("is being moved"), "{}", sealed.message());

    let imported = import(&mut c2, ex.data.clone()).await.unwrap();
    assert_eq!(imported.id, id);
    assert_eq!(
        (imported.version, imported.points, &imported.spec),
        (2, before.0.points, &before.0.spec)
    );
    assert_eq!(action_set(&mut c2, &id).await, before.1);
    let stats_after = stats(&mut c2, &id).await;
    assert_eq!(stats_after.queries, stats_before.queries);
    assert_eq!(stats_after.recorded_samples, stats_before.recorded_samples);
    assert_eq!((stats_after.adaptations, stats_after.swaps), (1, 1));
    assert_eq!(stats_after.buffer_fill, stats_before.buffer_fill);
    // Importing the same state again (a rerun of an interrupted move): OK, unchanged,
    // with the same receipt.
    let again = import(&mut c2, ex.data.clone()).await.unwrap();
    assert_eq!((&again.id, again.version), (&id, 2));
    assert_eq!(again.import_receipt, imported.import_receipt);
    assert_eq!(list(&mut c2).await.len(), 1);

    // The last step: deleted at the source, which now redirects to the importer.
    let done = c1
        .complete_move(pb::CompleteMoveRequest {
            session_id: id.clone(),
            moved_to: "2".into(),
            version: ex.version,
            import_receipt: imported.import_receipt.clone(),
        })
        .await;
    done.unwrap();
    let moved = get(&mut c1, &id).await.unwrap_err();
    assert_eq!(moved.code(), Code::FailedPrecondition);
    assert_eq!(moved.message(), format!("session {id} moved to node 2: send the call to node 2"));
    assert_eq!(moved.metadata().get(adaspace_proto::OWNER_NODE_TRAILER).unwrap(), "2");
    assert_eq!(session_files(d1.path()), 0);
    // The importer serves it and adapts it: the version continues from the source's.
    let r = c2.adapt(pb::AdaptRequest { session_id: id.clone(), max_iterations: 1 }).await;
    let r = r.unwrap().into_inner();
    assert_eq!((r.version_before, r.samples > 0), (2, true));
    if r.swapped {
        assert_eq!(r.version_after, 3);
    }
    // Both survive restarts: the import is on disk, and so is the redirect.
    drop((c1, c2));
    assert!(one.terminate().success());
    assert!(two.terminate().success());
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    let two = Server::start(d2.path(), &["--node-id", "2"]);
    let (mut c1, mut c2) = (one.client().await, two.client().await);
    assert_eq!(get(&mut c1, &id).await.unwrap_err().code(), Code::FailedPrecondition);
    assert_eq!(get(&mut c2, &id).await.unwrap().version, r.version_after);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_imports_get_exact_statuses_and_change_nothing() {
    let (d1, d2) = (temp_dir(), temp_dir());
    let one = Server::start(d1.path(), &["--node-id", "1"]);
    // Room for one session of 40 points only.
    let two = Server::start(
        d2.path(),
        &["--node-id", "2", "--max-sessions", "2", "--max-total-points", "60"],
    );
    let (mut c1, mut c2) = (one.client().await, two.client().await);
    let small = c1.create_session(spec(vec![0.0], vec![1.0], 15, OFF, 0)).await.unwrap();
    let big = c1.create_session(spec(vec![0.0], vec![1.0], 50, OFF, 0)).await.unwrap();
    let ex = export(&mut c1, &small.get_ref().id, false, 0).await;
    let ex_big = export(&mut c1, &big.get_ref().id, false, 0).await;

    let mut flipped = ex.data.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x55;
    let mut short = ex.data.clone();
    short.truncate(ex.data.len() - 3);
    // A session file is adaspace data in the store's frame, but not an export.
    let file = std::fs::read(d1.path().join(format!("{}.session", small.get_ref().id))).unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty", vec![], "shorter than the 20-byte header"),
        ("garbage", b"{\"session\": \"not an export\"}".to_vec(), "bad magic"),
        ("a flipped byte", flipped, "checksum mismatch"),
        ("truncated", short, "checksum mismatch"),
        ("a session file", file, "not a valid adaspace session export"),
    ];
    for (what, data, want) in cases {
        let e = import(&mut c2, data).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{what}: {e:?}");
        assert!(
            e.message().starts_with("data is not a valid adaspace session export"),
            "{what}: {e:?}"
        );
        assert!(e.message().contains(want), "{what}: {e:?}");
    }
    // The budget: 50 points do not fit in 60 once 15 are used; the sessions limit.
    import(&mut c2, ex.data.clone()).await.unwrap();
    let e = import(&mut c2, ex_big.data.clone()).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(e.message().starts_with("memory budget reached: max_total_points 60"), "{e:?}");
    c2.create_session(spec(vec![0.0], vec![1.0], 15, OFF, 0)).await.unwrap();
    c2.delete_session(pb::DeleteSessionRequest { session_id: small.get_ref().id.clone() })
        .await
        .unwrap();
    c2.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap();
    let e = import(&mut c2, ex.data.clone()).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert_eq!(e.message(), "sessions limit reached: at most 2 live sessions");
    assert_eq!(list(&mut c2).await.len(), 2);
    assert_eq!(session_files(d2.path()), 2);
    // A bad node in CompleteMove is refused before anything is deleted.
    let e = c1
        .complete_move(pb::CompleteMoveRequest {
            session_id: small.get_ref().id.clone(),
            moved_to: "Node.2".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    get(&mut c1, &small.get_ref().id).await.unwrap();
}
