//! Fault injection: `kill -9` at random moments while sessions adapt (auto adaptations
//! triggered by live streams, snapshots being written). After every restart, each
//! session is back at a version at least the last one a client saw swapped in (on its
//! watch), with exactly the set the client read at that version, and no temp file is left.
//!
//! Short form in the normal run (3 rounds); `ADASPACE_FAULT_ROUNDS=20 cargo test
//! --release --test server faults` is the long form.

use std::{
    collections::BTreeMap,
    sync::{Arc, Mutex},
    time::Duration,
};

use adaspace_proto::v1 as pb;
use rand::{rngs::StdRng, Rng, SeedableRng};
use tokio_stream::StreamExt;

use crate::harness::*;

type Seen = Arc<Mutex<BTreeMap<u64, pb::ActionSet>>>;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_while_adapting_loses_no_swap_a_client_saw() {
    let rounds: usize =
        std::env::var("ADASPACE_FAULT_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let dir = temp_dir();
    let mut rng = StdRng::seed_from_u64(0x5eed);
    let mut ids = Vec::new();
    {
        let server = Server::start(dir.path(), &[]);
        let mut c = server.client().await;
        for _ in 0..3 {
            let mut req = spec(vec![0.0, 0.0], vec![1.0, 1.0], 85, AUTO, 400);
            req.policy.as_mut().unwrap().max_iterations = 2;
            ids.push(c.create_session(req).await.unwrap().into_inner().id);
        }
        server.kill_9();
    }
    // Per session: every set a client saw, by version.
    let mut seen: Vec<BTreeMap<u64, pb::ActionSet>> = vec![BTreeMap::new(); ids.len()];
    let (mut restored, mut swaps_seen) = (0, 0);
    for round in 0..rounds {
        let server = Server::start(dir.path(), &[]);
        let leftovers: Vec<_> =
            file_names(dir.path()).into_iter().filter(|n| n.ends_with(".tmp")).collect();
        assert!(leftovers.is_empty(), "round {round}: temp files after restart: {leftovers:?}");
        let mut c = server.client().await;
        let mut watchers = Vec::new();
        let mut logs: Vec<Seen> = Vec::new();
        for (i, id) in ids.iter().enumerate() {
            let mut watch = c
                .watch_action_set(pb::WatchActionSetRequest {
                    session_id: id.clone(),
                    include_points: true,
                })
                .await
                .unwrap()
                .into_inner();
            let now = action_set(&mut c, id).await;
            // The restored session: at least the last version seen, with that set.
            let last = seen[i].keys().next_back().copied().unwrap_or(1);
            assert!(
                now.version >= last,
                "round {round}: {id} restored at {} < {last}",
                now.version
            );
            if let Some(want) = seen[i].get(&now.version) {
                assert_eq!(&now, want, "round {round}: {id} at version {}", now.version);
            }
            restored += 1;
            let log: Seen = Arc::new(Mutex::new(BTreeMap::from([(now.version, now)])));
            logs.push(log.clone());
            watchers.push(tokio::spawn(async move {
                while let Some(Ok(ev)) = watch.next().await {
                    log.lock().unwrap().insert(ev.version, ev.action_set.unwrap());
                }
            }));
        }
        let mut streams = Vec::new();
        for (t, id) in ids.iter().cloned().enumerate() {
            let mut client = server.client().await;
            let seed = (round * 16 + t) as u64;
            streams.push(tokio::spawn(async move {
                let mut rng = StdRng::seed_from_u64(seed);
                let mut stream = Stream::open(&mut client).await;
                loop {
                    // A centre that wanders, so each adaptation has somewhere new to go.
                    let centre = [rng.random_range(0.1..0.9f32), rng.random_range(0.1..0.9f32)];
                    let batch = cluster(&mut rng, &centre, 0.05, 200);
                    stream.ask(query(&id, batch, 1)).await;
                }
            }));
        }
        tokio::time::sleep(Duration::from_millis(rng.random_range(100..800))).await;
        for s in &streams {
            s.abort();
        }
        server.kill_9();
        for w in watchers {
            let _ = w.await;
        }
        for (i, log) in logs.iter().enumerate() {
            let log = std::mem::take(&mut *log.lock().unwrap());
            swaps_seen += log.len().saturating_sub(1);
            seen[i].extend(log);
        }
    }
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    for (i, id) in ids.iter().enumerate() {
        let now = action_set(&mut c, id).await;
        let last = *seen[i].keys().next_back().unwrap();
        assert!(now.version >= last, "{id} restored at {} < {last}", now.version);
        if let Some(want) = seen[i].get(&now.version) {
            assert_eq!(&now, want, "{id} at version {}", now.version);
        }
    }
    assert!(!file_names(dir.path()).iter().any(|n| n.ends_with(".tmp") || n.contains(".corrupt-")));
    eprintln!(
        "faults: {rounds} rounds, {restored} sessions restored, {swaps_seen} swaps seen, 0 lost"
    );
    assert!(swaps_seen > 0, "no adaptation swapped: the test killed nothing interesting");
}
