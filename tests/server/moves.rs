//! The move protocol's transitions on real servers over loopback (`session::moves`):
//! concurrent and repeated CompleteMoves keep the winner's redirect, a move never
//! completes past the exported version, impossible transitions are refused (an old
//! export replayed into the node that moved the session away, a move to the node
//! itself or to a node that never imported it), seals are bounded and can be lifted.
//! `adaspace drain`'s own paths (concurrent drains, reruns, conflicts, a slow
//! destination, `--dry-run`, `--unseal`) are in `drains.rs`.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, Rng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

pub type Client = ActionSpaceClient<Channel>;

pub async fn get(c: &mut Client, id: &str) -> Result<pb::Session, tonic::Status> {
    c.get_session(pb::GetSessionRequest { session_id: id.into() }).await.map(|r| r.into_inner())
}

pub async fn export(c: &mut Client, id: &str, seal_seconds: u32) -> pb::SessionExport {
    let req =
        pb::ExportSessionRequest { session_id: id.into(), include_samples: false, seal_seconds };
    c.export_session(req).await.unwrap().into_inner()
}

pub async fn import(c: &mut Client, data: Vec<u8>) -> Result<pb::Session, tonic::Status> {
    c.import_session(pb::ImportSessionRequest { data }).await.map(|r| r.into_inner())
}

pub async fn complete(
    c: &mut Client,
    id: &str,
    to: &str,
    version: u64,
    receipt: Vec<u8>,
) -> Result<(), tonic::Status> {
    let req = pb::CompleteMoveRequest {
        session_id: id.into(),
        moved_to: to.into(),
        version,
        import_receipt: receipt,
    };
    c.complete_move(req).await.map(|_| ())
}

/// Records samples on `id` and adapts it until it swaps (a fresh cluster each try); the
/// version after. A refusal (sealed, moved) is the error.
pub async fn adapt_once(c: &mut Client, id: &str, rng: &mut StdRng) -> Result<u64, tonic::Status> {
    for _ in 0..8 {
        let mut s = Stream::open(c).await;
        let centre = rng.random_range(0.05..0.95);
        let mut q = query(id, cluster(rng, &[centre], 0.04, 400), 1);
        q.record = Some(true);
        s.ask(q).await;
        s.finish().await;
        let r = c.adapt(pb::AdaptRequest { session_id: id.into(), max_iterations: 1 }).await?;
        if r.get_ref().swapped {
            return Ok(r.into_inner().version_after);
        }
    }
    panic!("{id}: no adaptation swapped in 8 tries");
}

/// The owner a FAILED_PRECONDITION names in its trailer.
pub fn owner(s: &tonic::Status) -> Option<String> {
    s.metadata().get(adaspace_proto::OWNER_NODE_TRAILER).map(|v| v.to_str().unwrap().to_owned())
}

/// Two nodes, `a` and `b`, and a manual session of 40 points on `a`.
pub async fn two_nodes() -> (Server, Server, Client, Client, String, [tempfile::TempDir; 2]) {
    let dirs = [temp_dir(), temp_dir()];
    let a = Server::start(dirs[0].path(), &["--node-id", "a"]);
    let b = Server::start(dirs[1].path(), &["--node-id", "b"]);
    let (mut ca, cb) = (a.client().await, b.client().await);
    let id = ca.create_session(spec(vec![0.0], vec![1.0], 40, MANUAL, 0)).await.unwrap();
    (a, b, ca, cb, id.into_inner().id, dirs)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_and_repeated_complete_moves_keep_the_redirect() {
    let (_a, _b, mut ca, mut cb, id, _dirs) = two_nodes().await;
    let ex = export(&mut ca, &id, 30).await;
    let receipt = import(&mut cb, ex.data).await.unwrap().import_receipt;
    assert!(!receipt.is_empty());
    let (mut c1, mut c2) = (ca.clone(), ca.clone());
    let (r1, r2) = tokio::join!(
        complete(&mut c1, &id, "b", ex.version, receipt.clone()),
        complete(&mut c2, &id, "b", ex.version, receipt.clone()),
    );
    // Both say it moved: one did it, the other found it done.
    r1.unwrap();
    r2.unwrap();
    complete(&mut ca, &id, "b", ex.version, receipt).await.unwrap();
    let moved = get(&mut ca, &id).await.unwrap_err();
    assert_eq!((moved.code(), owner(&moved).as_deref()), (Code::FailedPrecondition, Some("b")));
    assert_eq!(get(&mut cb, &id).await.unwrap().version, ex.version);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn complete_move_refuses_a_source_that_adapted_past_the_export() {
    let (_a, _b, mut ca, mut cb, id, _dirs) = two_nodes().await;
    let mut rng = StdRng::seed_from_u64(5);
    let v = adapt_once(&mut ca, &id, &mut rng).await.unwrap();
    // No seal (or one that lapsed): the source goes on adapting after the copy.
    let ex = export(&mut ca, &id, 0).await;
    assert_eq!(ex.version, v);
    adapt_once(&mut ca, &id, &mut rng).await.unwrap();
    let now = adapt_once(&mut ca, &id, &mut rng).await.unwrap();
    let receipt = import(&mut cb, ex.data).await.unwrap().import_receipt;
    let e = complete(&mut ca, &id, "b", v, receipt).await.unwrap_err();
    assert_eq!(e.code(), Code::Aborted, "{e:?}");
    let lost = format!("would lose versions {}..={now}", v + 1);
    assert!(e.message().contains(&lost), "{e:?}");
    assert!(e.message().contains("nothing was deleted"), "{e:?}");
    // Nothing changed on the source: it serves its newest version, and it adapts.
    assert_eq!(get(&mut ca, &id).await.unwrap().version, now);
    adapt_once(&mut ca, &id, &mut rng).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_old_export_replayed_into_the_node_that_moved_the_session_away_is_refused() {
    let (_a, _b, mut ca, mut cb, id, _dirs) = two_nodes().await;
    let mut rng = StdRng::seed_from_u64(6);
    let ex = export(&mut ca, &id, 30).await;
    let receipt = import(&mut cb, ex.data.clone()).await.unwrap().import_receipt;
    complete(&mut ca, &id, "b", ex.version, receipt).await.unwrap();
    let on_b = adapt_once(&mut cb, &id, &mut rng).await.unwrap();
    let e = import(&mut ca, ex.data).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(e.message().contains("this export was made by this node itself"), "{e:?}");
    // The redirect stands; node b alone serves it, at its own newer version.
    let moved = get(&mut ca, &id).await.unwrap_err();
    assert_eq!(owner(&moved).as_deref(), Some("b"), "{moved:?}");
    assert_eq!(get(&mut cb, &id).await.unwrap().version, on_b);
    // Moving it back from b is a real move, and is accepted.
    let back = export(&mut cb, &id, 30).await;
    let receipt = import(&mut ca, back.data).await.unwrap().import_receipt;
    complete(&mut cb, &id, "a", back.version, receipt).await.unwrap();
    assert_eq!(get(&mut ca, &id).await.unwrap().version, on_b);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn complete_move_to_itself_or_to_a_node_that_never_imported_it_is_refused() {
    let (_a, _b, mut ca, mut cb, id, dirs) = two_nodes().await;
    let ex = export(&mut ca, &id, 30).await;
    let e = complete(&mut ca, &id, "a", ex.version, vec![]).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert_eq!(e.message(), "moved_to: a is this node: a session cannot move to the node it is on");
    // Nobody imported it: no receipt, or node b's receipt offered for node c.
    let e = complete(&mut ca, &id, "c", ex.version, vec![]).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    assert!(e.message().contains("node c never imported it"), "{e:?}");
    let receipt = import(&mut cb, ex.data).await.unwrap().import_receipt;
    let e = complete(&mut ca, &id, "c", ex.version, receipt.clone()).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    // A receipt for another version is no receipt either.
    let e = complete(&mut ca, &id, "b", ex.version + 1, receipt).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    // Nothing was deleted: the session is live and on disk on the source.
    assert_eq!(get(&mut ca, &id).await.unwrap().version, ex.version);
    assert_eq!(session_files(dirs[0].path()), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn seals_are_bounded_and_can_be_lifted() {
    let (_a, _b, mut ca, _cb, id, _dirs) = two_nodes().await;
    let mut rng = StdRng::seed_from_u64(8);
    for seal_seconds in [3601, u32::MAX] {
        let req = pb::ExportSessionRequest {
            session_id: id.clone(),
            include_samples: false,
            seal_seconds,
        };
        let e = ca.export_session(req).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert_eq!(e.message(), format!("seal_seconds must be in 0..=3600, got {seal_seconds}"));
    }
    // The refused exports sealed nothing.
    adapt_once(&mut ca, &id, &mut rng).await.unwrap();
    export(&mut ca, &id, 3600).await;
    let sealed = adapt_once(&mut ca, &id, &mut rng).await.unwrap_err();
    assert!(sealed.message().contains("is being moved"), "{sealed:?}");
    let s = ca.unseal_session(pb::UnsealSessionRequest { session_id: id.clone() }).await;
    assert_eq!(s.unwrap().into_inner().id, id);
    adapt_once(&mut ca, &id, &mut rng).await.unwrap();
    // Unsealing what is not sealed changes nothing; an unknown session is NOT_FOUND.
    ca.unseal_session(pb::UnsealSessionRequest { session_id: id.clone() }).await.unwrap();
    let unknown = format!("a.{}", uuid::Uuid::new_v4());
    let e = ca.unseal_session(pb::UnsealSessionRequest { session_id: unknown }).await;
    assert_eq!(e.unwrap_err().code(), Code::NotFound);
}
