//! `adaspace drain` on real servers over loopback: two drains at once move every session
//! exactly once and say so truthfully; a rerun completes an interrupted move, replaces
//! the older copy a lapsed seal left, reports a real conflict (leaving the session live
//! and unsealed on the source), and gives a lost redirect back; a destination slower
//! than the seal loses no version; what a drain does not move is unsealed; `--dry-run`
//! changes nothing; `--unseal` lifts seals.

use std::{
    process::Output,
    sync::{
        atomic::{AtomicBool, Ordering},
        Arc,
    },
};

use adaspace_proto::v1 as pb;
use rand::{rngs::StdRng, SeedableRng};
use tokio::{
    io::{AsyncReadExt, AsyncWriteExt},
    net::{TcpListener, TcpStream},
    sync::Notify,
};
use tonic::Code;

use crate::{harness::*, moves::*};

/// `adaspace drain --target http://from --to http://to EXTRA...`, run to its end.
pub async fn drain(from: &Server, to: &str, extra: &[&str]) -> Output {
    let mut args = vec!["drain".to_owned(), "--target".into(), format!("http://{}", from.addr)];
    args.extend(["--to".to_owned(), to.to_owned()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let run = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_adaspace")).args(args).output().unwrap()
    });
    guard("drain", run).await.unwrap()
}

pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn url(s: &Server) -> String {
    format!("http://{}", s.addr)
}

/// Creates `n` manual sessions of 40 points on `c`, each adapted once (version 2).
async fn sessions(c: &mut Client, n: usize, rng: &mut StdRng) -> Vec<String> {
    let mut ids = Vec::new();
    for _ in 0..n {
        let id = c.create_session(spec(vec![0.0], vec![1.0], 40, MANUAL, 0)).await.unwrap();
        let id = id.into_inner().id;
        adapt_once(c, &id, rng).await.unwrap();
        ids.push(id);
    }
    ids
}

/// Every id is live on `holder` at `versions[i]` and redirected there by `other`.
async fn served_by_one(
    holder: &mut Client,
    name: &str,
    other: &mut Client,
    ids: &[String],
    versions: &[u64],
) {
    for (id, &v) in ids.iter().zip(versions) {
        assert_eq!(get(holder, id).await.unwrap().version, v, "{id}");
        let e = get(other, id).await.unwrap_err();
        assert_eq!(e.code(), Code::FailedPrecondition, "{id}: {e:?}");
        assert_eq!(owner(&e).as_deref(), Some(name), "{id}: {e:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_drains_at_once_move_every_session_once() {
    let TwoNodes { dirs: [da, _db], one: a, two: b } = two_nodes_with(["a", "b"], [&[]; 2]);
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let mut rng = StdRng::seed_from_u64(21);
    let ids = sessions(&mut ca, 30, &mut rng).await;
    let to = url(&b);
    let (one, two) = tokio::join!(drain(&a, &to, &[]), drain(&a, &to, &[]));
    for out in [&one, &two] {
        let text = stdout(out);
        assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(!text.contains("left live on the source"), "{text}");
    }
    assert!(list(&mut ca).await.is_empty());
    assert_eq!(session_files(da.path()), 0);
    served_by_one(&mut cb, "b", &mut ca, &ids, &vec![2; ids.len()]).await;
    // A third run finds everything moved and confirms every redirect.
    let again = drain(&a, &url(&b), &[]).await;
    let text = stdout(&again);
    assert!(again.status.success(), "{text}");
    assert!(text.contains("0 sessions, 0 moved, 0 not moved; 30 redirects confirmed"), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rerun_completes_replaces_or_reports_what_an_interrupted_drain_left() {
    let TwoNodes { dirs: _dirs, one: a, two: b } = two_nodes_with(["a", "b"], [&[]; 2]);
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let mut rng = StdRng::seed_from_u64(22);
    let ids = sessions(&mut ca, 3, &mut rng).await;
    // What a drain killed after the import leaves, three ways: the copy exact; the
    // source adapted on after its seal lapsed (the copy older); the copy adapted on the
    // destination (neither may replace the other).
    for id in &ids {
        let ex = export(&mut ca, id, 0).await;
        import(&mut cb, ex.data).await.unwrap();
    }
    let newer_on_a = adapt_once(&mut ca, &ids[1], &mut rng).await.unwrap();
    let newer_on_b = adapt_once(&mut cb, &ids[2], &mut rng).await.unwrap();
    let out = drain(&a, &url(&b), &["--seal-secs", "30"]).await;
    let text = stdout(&out);
    assert!(!out.status.success(), "{text}");
    assert!(text.contains(&format!("moved {} (version 2)", ids[0])), "{text}");
    assert!(text.contains(&format!("moved {} (version {newer_on_a})", ids[1])), "{text}");
    let conflict =
        format!("conflict {}: version 2 on the source, {newer_on_b} on the destination", ids[2]);
    assert!(text.contains(&conflict), "{text}");
    assert!(text.contains("left live on the source at version 2, unsealed"), "{text}");
    assert!(text.contains("3 sessions, 2 moved, 1 not moved"), "{text}");
    served_by_one(&mut cb, "b", &mut ca, &ids[..2], &[2, newer_on_a]).await;
    // The conflict is left where it was, unsealed on the source: it adapts there.
    adapt_once(&mut ca, &ids[2], &mut rng).await.unwrap();
    assert_eq!(get(&mut cb, &ids[2]).await.unwrap().version, newer_on_b);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rerun_gives_a_lost_redirect_back() {
    let TwoNodes { dirs: _dirs, one: a, two: b } = two_nodes_with(["a", "b"], [&[]; 2]);
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let mut rng = StdRng::seed_from_u64(23);
    let ids = sessions(&mut ca, 2, &mut rng).await;
    // What a CompleteMove whose rollback erased the redirect left: the session on the
    // destination only, and the source knows nothing of it.
    let ex = export(&mut ca, &ids[0], 0).await;
    import(&mut cb, ex.data).await.unwrap();
    ca.delete_session(pb::DeleteSessionRequest { session_id: ids[0].clone() }).await.unwrap();
    assert_eq!(get(&mut ca, &ids[0]).await.unwrap_err().code(), Code::NotFound);
    let out = drain(&a, &url(&b), &[]).await;
    let text = stdout(&out);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains(&format!("restored the redirect of {} (version 2", ids[0])), "{text}");
    assert!(text.contains("1 redirects confirmed, 1 restored, 0 wrong"), "{text}");
    served_by_one(&mut cb, "b", &mut ca, &ids, &[2, 2]).await;
    // Not left sealed on the destination by the way back.
    adapt_once(&mut cb, &ids[0], &mut rng).await.unwrap();
}

/// A loopback TCP proxy to `to` that holds every client-to-server read larger than
/// `big` bytes (an ImportSession carrying an export: about 1 200 bytes for 400 points;
/// the other calls a drain makes take under 100)
/// until `release` is notified; `held` is notified when it first holds one.
async fn gated_proxy(to: std::net::SocketAddr, big: usize) -> (String, Arc<Notify>, Arc<Notify>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (held, release) = (Arc::new(Notify::new()), Arc::new(Notify::new()));
    let open = Arc::new(AtomicBool::new(false));
    let (h, r) = (held.clone(), release.clone());
    tokio::spawn(async move {
        while let Ok((client, _)) = listener.accept().await {
            let server = TcpStream::connect(to).await.unwrap();
            let (mut cr, mut cw) = client.into_split();
            let (mut sr, mut sw) = server.into_split();
            tokio::spawn(async move { tokio::io::copy(&mut sr, &mut cw).await });
            let (h, r, open) = (h.clone(), r.clone(), open.clone());
            tokio::spawn(async move {
                let mut buf = vec![0; 1 << 16];
                loop {
                    let n = match cr.read(&mut buf).await {
                        Ok(0) | Err(_) => return,
                        Ok(n) => n,
                    };
                    if n > big && !open.load(Ordering::Acquire) {
                        h.notify_one();
                        r.notified().await;
                        open.store(true, Ordering::Release);
                    }
                    if sw.write_all(&buf[..n]).await.is_err() {
                        return;
                    }
                }
            });
        }
    });
    (format!("http://{addr}"), held, release)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_destination_slower_than_the_seal_loses_no_version() {
    let TwoNodes { dirs: _dirs, one: a, two: b } = two_nodes_with(["a", "b"], [&[]; 2]);
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let mut rng = StdRng::seed_from_u64(24);
    let id = ca.create_session(spec(vec![0.0], vec![1.0], 400, MANUAL, 0)).await.unwrap();
    let id = id.into_inner().id;
    let exported = adapt_once(&mut ca, &id, &mut rng).await.unwrap();
    let (to, held, release) = gated_proxy(b.addr, 500).await;
    let run = {
        let from = format!("http://{}", a.addr);
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_adaspace"))
                .args(["drain", "--target", &from, "--to", &to, "--seal-secs", "1"])
                .output()
                .unwrap()
        })
    };
    // The import is held: the seal lapses and the source adapts on, twice.
    let mut run = run;
    tokio::select! {
        () = guard("the import held", held.notified()) => {}
        out = &mut run => {
            let out = out.unwrap();
            panic!("the drain ended before its import:\n{}\n{}", stdout(&out), String::from_utf8_lossy(&out.stderr));
        }
    }
    let mut latest = exported;
    while latest < exported + 2 {
        match adapt_once(&mut ca, &id, &mut rng).await {
            Ok(v) => latest = v,
            Err(e) if e.message().contains("is being moved") => {
                tokio::time::sleep(std::time::Duration::from_millis(100)).await
            }
            Err(e) => panic!("{e:?}"),
        }
    }
    release.notify_one();
    let out = guard("drain", run).await.unwrap();
    let text = stdout(&out);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    let lost = format!("would lose versions {}..={latest}", exported + 1);
    assert!(text.contains(&format!("retrying {id}:")) && text.contains(&lost), "{text}");
    assert!(text.contains(&format!("moved {id} (version {latest})")), "{text}");
    served_by_one(&mut cb, "b", &mut ca, std::slice::from_ref(&id), &[latest]).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn what_a_drain_does_not_move_is_unsealed_and_says_where_it_is() {
    // Room for one session only on b.
    let nodes = two_nodes_with(["a", "b"], [&[], &["--max-sessions", "1"]]);
    let TwoNodes { dirs: _dirs, one: a, two: b } = nodes;
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let mut rng = StdRng::seed_from_u64(25);
    let ids = sessions(&mut ca, 3, &mut rng).await;
    let out = drain(&a, &url(&b), &["--seal-secs", "3600"]).await;
    let text = stdout(&out);
    assert!(!out.status.success(), "{text}");
    assert!(text.contains("3 sessions, 1 moved, 2 not moved"), "{text}");
    assert_eq!(text.matches("left live on the source at version 2, unsealed").count(), 2, "{text}");
    assert_eq!(list(&mut cb).await.len(), 1);
    // The two left behind adapt at once, not an hour later.
    for id in &ids[1..] {
        adapt_once(&mut ca, id, &mut rng).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dry_run_moves_nothing_and_unseal_lifts_every_seal() {
    let TwoNodes { dirs: _dirs, one: a, two: b } = two_nodes_with(["a", "b"], [&[]; 2]);
    let (mut ca, mut cb) = (a.client().await, b.client().await);
    let mut rng = StdRng::seed_from_u64(26);
    let ids = sessions(&mut ca, 3, &mut rng).await;
    let out = drain(&a, &url(&b), &["--dry-run"]).await;
    let text = stdout(&out);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for id in &ids {
        assert!(text.contains(&format!("would move {id} (version 2, ")), "{text}");
    }
    assert!(
        text.contains("dry run: would drain node a into node b: 3 sessions; nothing was changed"),
        "{text}"
    );
    assert!(list(&mut cb).await.is_empty());
    // Nothing sealed either: each adapts.
    for id in &ids {
        adapt_once(&mut ca, id, &mut rng).await.unwrap();
    }
    // Seals an interrupted drain left behind, lifted by `drain --unseal` (no --to).
    for id in &ids {
        export(&mut ca, id, 3600).await;
    }
    let run = {
        let from = url(&a);
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_adaspace"))
                .args(["drain", "--target", &from, "--unseal"])
                .output()
                .unwrap()
        })
    };
    let out = guard("drain --unseal", run).await.unwrap();
    let text = stdout(&out);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("unsealed 3 of 3 sessions"), "{text}");
    for id in &ids {
        adapt_once(&mut ca, id, &mut rng).await.unwrap();
    }
}
