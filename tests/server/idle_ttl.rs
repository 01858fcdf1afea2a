//! The idle TTL: a session nobody uses for its TTL is deleted, file and all, with a log
//! line and a count; a session in use is not; TTL 0 never expires; a request's TTL
//! overrides `--session-idle-ttl`; the TTL survives a restart in the session's record.
//!
//! No timed assertion: each expiry is awaited as its log line, and "in use is not
//! deleted" and "0 never" are shown by order: they outlive an unused session whose TTL
//! is no longer than theirs.

use std::sync::{
    atomic::{AtomicBool, Ordering},
    Arc,
};

use adaspace_proto::v1 as pb;
use tonic::Code;

use crate::harness::*;

fn with_ttl(name: &str, ttl: Option<u64>) -> pb::CreateSessionRequest {
    pb::CreateSessionRequest {
        name: name.into(),
        idle_ttl_seconds: ttl,
        ..spec(vec![0.0], vec![1.0], 7, OFF, 0)
    }
}

async fn ttl_of(
    c: &mut adaspace_proto::v1::action_space_client::ActionSpaceClient<tonic::transport::Channel>,
    id: &str,
) -> u64 {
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
