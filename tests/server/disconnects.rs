//! Clients that vanish, and sessions deleted under them: a client disconnects mid-stream
//! (requests sent, answers never read), mid-batch (a maximal batch in flight) and
//! mid-adapt (an `Adapt` running on 100 000 samples), first with the session left alive
//! and then with the session deleted during each. Throughout, a bystander session keeps
//! answering exactly (brute force) at its own version.
//!
//! Leaks are caught three ways. The server runs with room for exactly the bystander and
//! one victim (`max_sessions` 2, `max_total_points` their two sizes), so a victim whose
//! slot or points were not given back makes the next round's `CreateSession` fail. The
//! server runs in this process (the real server on loopback TCP, as `Server::bind` starts
//! it for `adaspace serve`) so the test can count the runtime's live tasks: once every
//! vanished client's connection has closed, the count is back to what it was before the
//! first round (no stream, worker or connection task left behind). And the data
//! directory holds exactly the bystander's file, which the `adaspace` binary restores
//! unchanged.
//!
//! `ADASPACE_DISCONNECT_ROUNDS` (default 2) sets the rounds.

use std::time::Duration;

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use adaspace_server::{
    limits::ServerLimits,
    server::{Server as InProcess, ServerConfig},
};
use rand::{rngs::StdRng, Rng, SeedableRng};
use tokio_stream::StreamExt;
use tonic::{transport::Channel, Code};

use crate::harness::*;

const VICTIM_SIZE: u64 = 1024;
const BYSTANDER_SIZE: u64 = 85;

fn alive_tasks() -> usize {
    tokio::runtime::Handle::current().metrics().num_alive_tasks()
}

/// Waits until `f` holds, polling: the hang guard fails the test if it never does.
async fn until(what: &str, mut f: impl AsyncFnMut() -> bool) {
    guard(what, async {
        while !f().await {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
}

struct Bystander {
    id: String,
    set: pb::ActionSet,
    stream: Stream,
    rng: StdRng,
}

impl Bystander {
    /// One query, answered exactly from the bystander's unchanged set.
    async fn check(&mut self, when: &str) {
        let rows = cluster(&mut self.rng, &[0.0, 0.0], 0.9, 16);
        let q = query(&self.id, rows, 5);
        let resp = self.stream.ask(q.clone()).await;
        assert_eq!(resp.error, None, "{when}");
        assert_eq!(resp.version, self.set.version, "{when}");
        check_brute_force(&resp, &q, &self.set, &bounds(&[-1.0, -1.0], &[1.0, 1.0]))
            .unwrap_or_else(|e| panic!("{when}: {e}"));
    }
}

/// 100 000 recorded samples on `id`, in maximal batches.
async fn fill_buffer(c: &mut ActionSpaceClient<Channel>, id: &str, rng: &mut StdRng) {
    let mut s = Stream::open(c).await;
    let centre = [rng.random_range(-0.5..0.5f32), rng.random_range(-0.5..0.5f32)];
    for _ in 0..25 {
        let q = pb::NearestActionsRequest {
            record: Some(true),
            ..query(id, cluster(rng, &centre, 0.2, 4000), 1)
        };
        assert_eq!(s.ask(q).await.error, None);
    }
}

async fn buffer_fill(c: &mut ActionSpaceClient<Channel>, id: &str) -> u64 {
    stats(c, id).await.buffer_fill
}

/// An `Adapt` on its own connection, started and then cut off mid-run: returns once the
/// worker has taken the samples (the buffer emptied), with the call still in flight.
async fn adapt_then_vanish(
    addr: std::net::SocketAddr,
    id: &str,
    c: &mut ActionSpaceClient<Channel>,
) {
    let mut own = ActionSpaceClient::connect(format!("http://{addr}")).await.unwrap();
    let req = pb::AdaptRequest { session_id: id.into(), max_iterations: 20 };
    let call = tokio::spawn(async move { own.adapt(req).await });
    until("the adaptation took the samples", async || buffer_fill(c, id).await < 50_000).await;
    // Dropping the call's task drops its channel: the connection closes mid-adapt.
    call.abort();
    let _ = call.await;
}

/// A stream on its own connection: some requests answered, more sent and never read,
/// then the connection dropped.
async fn stream_then_vanish(addr: std::net::SocketAddr, id: &str, rng: &mut StdRng, batch: usize) {
    let mut own = ActionSpaceClient::connect(format!("http://{addr}")).await.unwrap();
    let mut s = Stream::open(&mut own).await;
    let first = s.ask(query(id, cluster(rng, &[0.0, 0.0], 0.5, 4), 3)).await;
    assert_eq!(first.error, None);
    let (tx, rx) = tokio::sync::mpsc::channel(8);
    let responses = own.nearest_actions(tokio_stream::wrappers::ReceiverStream::new(rx)).await;
    for _ in 0..4 {
        let q = query(id, cluster(rng, &[0.0, 0.0], 0.9, batch), 25);
        tx.send(q).await.unwrap();
    }
    drop((responses, tx, s, own));
}

/// A watch on `id` that must end with NOT_FOUND once the session is deleted.
fn watch_until_deleted(
    mut c: ActionSpaceClient<Channel>,
    id: String,
) -> tokio::task::JoinHandle<Code> {
    tokio::spawn(async move {
        let req = pb::WatchActionSetRequest { session_id: id, include_points: false };
        let mut w = c.watch_action_set(req).await.unwrap().into_inner();
        loop {
            match w.next().await {
                Some(Ok(_)) => continue,
                Some(Err(status)) => return status.code(),
                None => return Code::Ok,
            }
        }
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vanishing_clients_and_deletes_leave_no_trace() {
    let rounds: usize =
        std::env::var("ADASPACE_DISCONNECT_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    let dir = temp_dir();
    let mut cfg = ServerConfig::local(dir.path());
    cfg.limits = ServerLimits {
        max_sessions: 2,
        max_total_points: BYSTANDER_SIZE + VICTIM_SIZE,
        ..ServerLimits::default()
    };
    let running = InProcess::bind(cfg).await.unwrap();
    let addr = running.addr();
    let mut c = ActionSpaceClient::connect(format!("http://{addr}")).await.unwrap();
    let mut rng = StdRng::seed_from_u64(0xd15c);

    let b = c.create_session(spec(vec![-1.0, -1.0], vec![1.0, 1.0], BYSTANDER_SIZE, MANUAL, 0));
    let b = b.await.unwrap().into_inner().id;
    let mut bystander = Bystander {
        set: action_set(&mut c, &b).await,
        stream: Stream::open(&mut c).await,
        id: b.clone(),
        rng: StdRng::seed_from_u64(1),
    };
    bystander.check("before").await;
    let baseline = alive_tasks();

    for round in 0..rounds {
        let victim = || spec(vec![-1.0, -1.0], vec![1.0, 1.0], VICTIM_SIZE, MANUAL, 0);
        // 1. Disconnects, the session left alive: it serves on, and adapts on.
        let v = c.create_session(victim()).await.unwrap().into_inner().id;
        stream_then_vanish(addr, &v, &mut rng, 4).await;
        bystander.check(&format!("round {round}: after a vanished stream")).await;
        stream_then_vanish(addr, &v, &mut rng, 4096).await;
        bystander.check(&format!("round {round}: after a vanished batch")).await;
        fill_buffer(&mut c, &v, &mut rng).await;
        let before = stats(&mut c, &v).await;
        adapt_then_vanish(addr, &v, &mut c).await;
        // The adaptation runs to its end without its caller; the session stays whole.
        until("the orphaned adaptation ends", async || {
            stats(&mut c, &v).await.adaptations == before.adaptations + 1
        })
        .await;
        bystander.check(&format!("round {round}: after a vanished adapt")).await;
        let set = action_set(&mut c, &v).await;
        assert!(set.version >= before.version, "round {round}");
        let q = query(&v, cluster(&mut rng, &[0.0, 0.0], 0.9, 32), 7);
        let resp = Stream::open(&mut c).await.ask(q.clone()).await;
        assert_eq!(resp.version, set.version, "round {round}");
        check_brute_force(&resp, &q, &set, &bounds(&[-1.0, -1.0], &[1.0, 1.0])).unwrap();
        c.delete_session(pb::DeleteSessionRequest { session_id: v.clone() }).await.unwrap();

        // 2. The same, with the session deleted during each.
        for case in ["stream", "batch", "adapt"] {
            let when = format!("round {round}: delete mid-{case}");
            let v = c.create_session(victim()).await.unwrap_or_else(|e| {
                panic!("{when}: a slot or points of an earlier victim leaked: {e:?}")
            });
            let v = v.into_inner().id;
            let watch = watch_until_deleted(c.clone(), v.clone());
            let del = pb::DeleteSessionRequest { session_id: v.clone() };
            match case {
                "adapt" => {
                    fill_buffer(&mut c, &v, &mut rng).await;
                    let own = ActionSpaceClient::connect(format!("http://{addr}")).await;
                    let mut own = own.unwrap();
                    let req = pb::AdaptRequest { session_id: v.clone(), max_iterations: 20 };
                    let call = tokio::spawn(async move { own.adapt(req).await });
                    until("the adaptation took the samples", async || {
                        buffer_fill(&mut c, &v).await < 50_000
                    })
                    .await;
                    c.delete_session(del).await.unwrap();
                    // The caller gets its report or an error; it is not left hanging.
                    let _ = guard("the adapt call of a deleted session", call).await;
                }
                _ => {
                    let batch = if case == "batch" { 4096 } else { 4 };
                    let own = ActionSpaceClient::connect(format!("http://{addr}")).await;
                    let mut own = own.unwrap();
                    let mut s = Stream::open(&mut own).await;
                    assert_eq!(s.ask(query(&v, vec![0.0, 0.0], 1)).await.error, None);
                    let (tx, rx) = tokio::sync::mpsc::channel(8);
                    let rx = tokio_stream::wrappers::ReceiverStream::new(rx);
                    let mut responses = own.nearest_actions(rx).await.unwrap().into_inner();
                    for _ in 0..3 {
                        let q = query(&v, cluster(&mut rng, &[0.0, 0.0], 0.9, batch), 25);
                        tx.send(q).await.unwrap();
                    }
                    c.delete_session(del).await.unwrap();
                    // Answers already under way come from the set they loaded; after the
                    // delete, the stream's next request gets an in-band NOT_FOUND.
                    tx.send(query(&v, vec![0.0, 0.0], 1)).await.unwrap();
                    for i in 0..4 {
                        let r = guard("a stream of a deleted session", responses.next()).await;
                        let r = r.expect("the stream stays open").expect("no stream error");
                        match r.error {
                            Some(e) => assert_eq!(e.code, Code::NotFound as i32, "{when}: {e:?}"),
                            None => {
                                assert!(i < 3, "{when}: the request after the delete was answered")
                            }
                        }
                    }
                    // And now the client vanishes, requests in flight.
                    tx.send(query(&v, vec![0.0, 0.0], 1)).await.unwrap();
                    drop((responses, tx, s, own));
                }
            }
            assert_eq!(
                guard("the watch of a deleted session", watch).await.unwrap(),
                Code::NotFound
            );
            let err = c.get_session(pb::GetSessionRequest { session_id: v.clone() }).await;
            assert_eq!(err.unwrap_err().code(), Code::NotFound, "{when}");
            assert_eq!(session_files(dir.path()), 1, "{when}: the deleted session's file");
            bystander.check(&when).await;
        }
    }

    // Nothing left behind: one session, one file, and every task the vanished clients,
    // their streams and the deleted sessions' workers had is gone.
    assert_eq!(list(&mut c).await.len(), 1);
    until("the runtime's tasks back to the baseline", async || alive_tasks() <= baseline).await;
    bystander.check("at the end").await;
    let set = bystander.set.clone();
    drop((bystander, c));
    running.shutdown().await.unwrap();
    until("the in-process server's store lock", async || {
        adaspace_server::store::Store::open(dir.path()).is_ok()
    })
    .await;

    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let sessions = list(&mut c).await;
    assert_eq!(sessions.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), [b.as_str()]);
    assert_eq!(action_set(&mut c, &b).await, set);
    let names = file_names(dir.path());
    assert!(!names.iter().any(|n| n.ends_with(".tmp") || n.contains(".corrupt-")), "{names:?}");
}

/// An `Adapt` whose session is deleted while the adaptation runs: the set it built was
/// never written (the file is gone) nor served, so the call must not report a swap. It
/// gets NOT_FOUND saying the session was deleted, and the deleted file stays deleted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_adapt_overtaken_by_a_delete_reports_no_swap() {
    let dir = temp_dir();
    let running = InProcess::bind(ServerConfig::local(dir.path())).await.unwrap();
    let addr = running.addr();
    let mut c = ActionSpaceClient::connect(format!("http://{addr}")).await.unwrap();
    let mut rng = StdRng::seed_from_u64(0xde1);
    // Catching the adaptation in flight takes one try in practice (it runs for seconds on
    // 100 000 samples, the delete reaches the file in milliseconds); a try where it had
    // already answered proves nothing, so it is retried rather than judged.
    for attempt in 0..3 {
        let v = c.create_session(spec(vec![-1.0, -1.0], vec![1.0, 1.0], VICTIM_SIZE, MANUAL, 0));
        let v = v.await.unwrap().into_inner().id;
        fill_buffer(&mut c, &v, &mut rng).await;
        let mut own = ActionSpaceClient::connect(format!("http://{addr}")).await.unwrap();
        let req = pb::AdaptRequest { session_id: v.clone(), max_iterations: 20 };
        let call = tokio::spawn(async move { own.adapt(req).await });
        until("the adaptation took the samples", async || buffer_fill(&mut c, &v).await < 50_000)
            .await;
        let in_flight = !call.is_finished();
        c.delete_session(pb::DeleteSessionRequest { session_id: v.clone() }).await.unwrap();
        let answer = guard("the adapt call of a deleted session", call).await.unwrap();
        if !in_flight {
            eprintln!("attempt {attempt}: the adaptation answered before the delete; again");
            continue;
        }
        let status = match answer {
            Ok(report) => panic!("an adaptation of a deleted session answered {report:?}"),
            Err(status) => status,
        };
        assert_eq!(status.code(), Code::NotFound, "{status:?}");
        assert!(status.message().contains("deleted"), "{}", status.message());
        assert!(status.message().contains("nothing was swapped"), "{}", status.message());
        let gone = c.get_stats(pb::GetStatsRequest { session_id: v.clone() }).await.unwrap_err();
        assert_eq!(gone.code(), Code::NotFound);
        assert_eq!(session_files(dir.path()), 0, "the deleted session's file came back");
        // A later Adapt on the deleted id is NOT_FOUND too.
        let again = pb::AdaptRequest { session_id: v, max_iterations: 1 };
        assert_eq!(c.adapt(again).await.unwrap_err().code(), Code::NotFound);
        drop(c);
        running.shutdown().await.unwrap();
        return;
    }
    panic!("the adaptation never ran long enough to be deleted under");
}
