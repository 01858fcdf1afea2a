//! The idle TTL: a session nobody uses for its TTL is deleted, file and all, with a log
//! line and a count; a session in use is not; TTL 0 never expires; a request's TTL
//! overrides `--session-idle-ttl`; the TTL survives a restart in the session's record.
//!
//! What counts as use (docs/api.md, "Idle TTL"): each request or call naming the session, at
//! its instant (so a stream whose requests come more often than the TTL keeps it, and a
//! stream left open without requests does not); work in progress for as long as it runs
//! (an Adapt, an export); a seal in force, until it ends.
//!
//! No timed assertion: each expiry is awaited as its log line, and "in use is not
//! deleted" and "0 never" are shown by order: they outlive an unused session whose TTL
//! is no longer than theirs.

use std::{
    sync::{
        atomic::{AtomicBool, Ordering},
        Arc,
    },
    time::Duration,
};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use adaspace_server::{
    server::{Server as InProcess, ServerConfig},
    store::{Store, StoreFaults, StoreOp},
};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

fn with_ttl(name: &str, ttl: Option<u64>) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        name: name.into(),
        idle_ttl_seconds: ttl,
        ..spec(vec![0.0], vec![1.0], 7, OFF, 0)
    }
}

async fn ttl_of(c: &mut ActionSpaceClient<Channel>, id: &str) -> u64 {
    let s = c.get_session(pb::GetSessionRequest { session_id: id.into() }).await.unwrap();
    s.into_inner().spec.unwrap().idle_ttl_seconds
}

/// Waits (off the runtime's threads) for the log line of `id`'s expiry.
async fn expired(server: &Arc<Server>, id: &str) -> String {
    let (server, text) = (server.clone(), format!("session expired (idle), deleted id={id}"));
    tokio::task::spawn_blocking(move || server.wait_for_log(&text)).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sessions_are_deleted_and_used_ones_are_not() {
    let dir = temp_dir();
    let server = Arc::new(Server::start(dir.path(), &["--session-idle-ttl", "2"]));
    let mut c = server.client().await;
    let used = c.create_session(with_ttl("used", None)).await.unwrap().into_inner();
    let never = c.create_session(with_ttl("never", Some(0))).await.unwrap().into_inner();
    let short = c.create_session(with_ttl("short", Some(1))).await.unwrap().into_inner();
    assert_eq!(ttl_of(&mut c, &used.id).await, 2, "the server's default");
    assert_eq!(ttl_of(&mut c, &never.id).await, 0);
    assert_eq!(ttl_of(&mut c, &short.id).await, 1);
    assert_eq!(session_files(dir.path()), 3);

    // `used` is queried every 50 ms (its TTL is 2 s) until `short` has expired.
    let stop = Arc::new(AtomicBool::new(false));
    let mut stream = Stream::open(&mut c).await;
    let (id, flag) = (used.id.clone(), stop.clone());
    let user = tokio::spawn(async move {
        while !flag.load(Ordering::Relaxed) {
            let r = stream.ask(query(&id, vec![0.5], 1)).await;
            assert!(r.error.is_none(), "{:?}", r.error);
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
        stream
    });
    let line = expired(&server, &short.id).await;
    assert!(line.contains("name=short") && line.contains("idle_ttl_secs=1"), "{line}");
    let err = c.get_session(pb::GetSessionRequest { session_id: short.id.clone() }).await;
    assert_eq!(err.unwrap_err().code(), Code::NotFound);
    assert_eq!(session_files(dir.path()), 2, "the file went with it");
    stop.store(true, Ordering::Relaxed);
    let mut stream = user.await.unwrap();
    assert_eq!(list(&mut c).await.len(), 2, "the session in use was kept");

    // Unused now, `used` expires too; its open stream then gets NOT_FOUND in-band.
    expired(&server, &used.id).await;
    let r = stream.ask(query(&used.id, vec![0.5], 1)).await;
    assert_eq!(r.error.map(|e| e.code), Some(Code::NotFound as i32));
    let left = list(&mut c).await;
    assert_eq!(left.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), [never.id.as_str()]);
    assert_eq!(session_files(dir.path()), 1);
    let m = scrape(server.metrics_addr()).await;
    assert_eq!(metric_value(&m, "adaspace_expired_sessions_total"), 2.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ttl_is_kept_in_the_session_record_across_a_restart() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let s = c.create_session(with_ttl("kept", Some(3600))).await.unwrap().into_inner();
    let default = c.create_session(with_ttl("default", None)).await.unwrap().into_inner();
    assert_eq!(ttl_of(&mut c, &default.id).await, 0, "--session-idle-ttl defaults to never");
    drop(c);
    assert!(server.terminate().success());

    // A restart with another default does not change what a session was created with.
    let server = Server::start(dir.path(), &["--session-idle-ttl", "5"]);
    let mut c = server.client().await;
    assert_eq!(ttl_of(&mut c, &s.id).await, 3600);
    assert_eq!(ttl_of(&mut c, &default.id).await, 0);
}

/// Polls (never times the wait) until `id` is no longer listed. ListSessions names no
/// session, so polling it is no use of any.
async fn gone(c: &mut ActionSpaceClient<Channel>, id: &str) {
    guard("the session's expiry", async {
        while list(c).await.iter().any(|s| s.id == id) {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
}

async fn listed(c: &mut ActionSpaceClient<Channel>, id: &str) -> bool {
    list(c).await.iter().any(|s| s.id == id)
}

/// An Adapt is use for as long as it runs: here it is held mid-swap by a stalled disk
/// (the store's fault seam, so the server runs in this process) for longer than the
/// session's TTL, while an unused session that was created before the call with a
/// longer TTL expires. The call then answers, the session and its file are still there,
/// and its idle clock restarts from the call's end.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_adapt_in_progress_is_use_for_as_long_as_it_runs() {
    let dir = temp_dir();
    let faults = Arc::new(StoreFaults::default());
    let store = Store::open(dir.path()).unwrap().with_faults(faults.clone());
    let running = InProcess::bind_with_store(ServerConfig::local(dir.path()), store).await.unwrap();
    let mut c = ActionSpaceClient::connect(format!("http://{}", running.addr())).await.unwrap();
    let mut rng = StdRng::seed_from_u64(7);
    let busy = pb::CreateSessionRequest {
        idle_ttl_seconds: Some(2),
        ..spec(vec![0.0], vec![1.0], 31, MANUAL, 0)
    };
    let busy = c.create_session(busy).await.unwrap().into_inner().id;
    let mut stream = Stream::open(&mut c).await;
    let rows = cluster(&mut rng, &[0.2], 0.05, 500);
    stream.ask(pb::NearestActionsRequest { record: Some(true), ..query(&busy, rows, 1) }).await;
    stream.finish().await;
    // Last used before the Adapt starts, with twice the TTL.
    let earlier = c.create_session(with_ttl("earlier", Some(4))).await.unwrap().into_inner().id;

    faults.hold(StoreOp::Create);
    // Released however the test ends: a failing assertion must not leave the swap's
    // write waiting for ever (the runtime waits for it when it shuts down).
    struct ReleaseOnDrop(Arc<StoreFaults>);
    impl Drop for ReleaseOnDrop {
        fn drop(&mut self) {
            self.0.release();
        }
    }
    let _release = ReleaseOnDrop(faults.clone());
    let (mut caller, id) = (c.clone(), busy.clone());
    let call = tokio::spawn(async move {
        caller.adapt(pb::AdaptRequest { session_id: id, max_iterations: 0 }).await
    });
    guard("the swap reaching the disk", async {
        while faults.waiting() == 0 {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    gone(&mut c, &earlier).await;
    assert!(listed(&mut c, &busy).await, "reaped during its own Adapt");
    faults.release();
    let report = call.await.unwrap().expect("the Adapt answers").into_inner();
    assert!(report.swapped);
    assert!(dir.path().join(format!("{busy}.session")).exists(), "the file stays");

    // Its clock restarted at the call's end: it outlives a session made after that with
    // a shorter TTL, and then expires like any idle session.
    let after = c.create_session(with_ttl("after", Some(1))).await.unwrap().into_inner().id;
    gone(&mut c, &after).await;
    assert!(listed(&mut c, &busy).await, "reaped from the Adapt's start, not its end");
    gone(&mut c, &busy).await;
    assert!(!dir.path().join(format!("{busy}.session")).exists());
}

/// A seal is use while it is in force: a session sealed by an export for longer than its
/// TTL outlives unused sessions with the same TTL made after the export, and its idle
/// clock starts when the seal ends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sealed_session_is_in_use_until_its_seal_ends() {
    let dir = temp_dir();
    let server = Arc::new(Server::start(dir.path(), &[]));
    let mut c = server.client().await;
    let sealed = c.create_session(with_ttl("sealed", Some(1))).await.unwrap().into_inner().id;
    let req = pb::ExportSessionRequest {
        session_id: sealed.clone(),
        include_samples: false,
        seal_seconds: 6,
    };
    c.export_session(req).await.unwrap();
    // Two reaper passes that each see an unused session with the same TTL expire; the
    // sealed one was last used before either was made.
    for name in ["first", "second"] {
        let other = c.create_session(with_ttl(name, Some(1))).await.unwrap().into_inner().id;
        expired(&server, &other).await;
        assert!(listed(&mut c, &sealed).await, "reaped while sealed (after {name})");
    }
    assert_eq!(session_files(dir.path()), 1);
    // Once the seal is over, it is idle like any other session.
    let line = expired(&server, &sealed).await;
    assert!(line.contains("name=sealed"), "{line}");
}
