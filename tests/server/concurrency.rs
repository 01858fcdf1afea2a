//! Swaps under load: many NearestActions streams over two connections while automatic
//! adaptations swap sets in; every response must be wholly from one version (brute force
//! over that version's set agrees with it) and no stream may go back in versions.

use std::{
    collections::BTreeMap,
    sync::{Arc, Mutex},
};

use adaspace_proto::v1 as pb;
use rand::{rngs::StdRng, SeedableRng};
use tokio_stream::StreamExt;

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_streams_each_answer_from_exactly_one_version_while_swapping() {
    const STREAMS: usize = 32;
    const TARGET_VERSION: u64 = 4;
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let (low, high) = (vec![0.0, 0.0], vec![1.0, 1.0]);
    let bounds = bounds(&low, &high);
    let mut req = spec(low, high, 85, AUTO, 1000);
    req.policy.as_mut().unwrap().max_iterations = 3;
    let s = c.create_session(req).await.unwrap().into_inner();

    // Every version's set: the first from GetActionSet, the rest from the watch.
    let sets = Arc::new(Mutex::new(BTreeMap::new()));
    let mut watch = c
        .watch_action_set(pb::WatchActionSetRequest {
            session_id: s.id.clone(),
            include_points: true,
        })
        .await
        .unwrap()
        .into_inner();
    let first = action_set(&mut c, &s.id).await;
    sets.lock().unwrap().insert(1, first);
    let (seen_tx, mut seen_rx) = tokio::sync::watch::channel(1u64);
    let watcher = {
        let sets = sets.clone();
        tokio::spawn(async move {
            while let Some(ev) = watch.next().await {
                let ev = ev.unwrap();
                sets.lock().unwrap().insert(ev.version, ev.action_set.unwrap());
                seen_tx.send_replace(ev.version);
            }
        })
    };

    let mut tasks = Vec::new();
    for t in 0..STREAMS {
        // Two connections, sixteen streams on each.
        let mut client = if t % 2 == 0 { c.clone() } else { server.client().await };
        let id = s.id.clone();
        tasks.push(tokio::spawn(async move {
            let mut rng = StdRng::seed_from_u64(t as u64);
            let mut stream = Stream::open(&mut client).await;
            let mut log = Vec::new();
            for i in 0..5000u64 {
                // The queries drift, so each adaptation finds a new shape to swap in.
                let phase = (i as f32 * 0.01 + t as f32 * 0.2).sin() * 0.4 + 0.5;
                let mut req = query(&id, cluster(&mut rng, &[phase, 1.0 - phase], 0.05, 4), 5);
                req.request_id = i;
                let resp = stream.ask(req.clone()).await;
                assert_eq!((resp.request_id, &resp.error), (i, &None));
                let version = resp.version;
                log.push((req, resp));
                if version >= TARGET_VERSION {
                    break;
                }
            }
            log
        }));
    }
    let mut logs = Vec::new();
    for t in tasks {
        logs.push(guard("stream task", t).await.unwrap());
    }
    let newest = logs.iter().flatten().map(|(_, r)| r.version).max().unwrap();
    assert!(newest >= TARGET_VERSION, "only reached version {newest}");
    guard("watch catches up", seen_rx.wait_for(|v| *v >= newest)).await.unwrap();

    let sets = sets.lock().unwrap();
    let mut by_version = BTreeMap::<u64, usize>::new();
    for log in &logs {
        let mut last = 0;
        for (req, resp) in log {
            assert!(resp.version >= last, "a stream went back in versions");
            last = resp.version;
            let set = sets.get(&resp.version).unwrap_or_else(|| panic!("no set {}", resp.version));
            check_brute_force(resp, req, set, &bounds).unwrap_or_else(|e| {
                panic!(
                    "response {} is not wholly from version {}: {e}",
                    resp.request_id, resp.version
                )
            });
            *by_version.entry(resp.version).or_default() += 1;
        }
    }
    assert!(by_version.len() >= 3, "responses spanned only versions {by_version:?}");
    drop(sets);
    watcher.abort();
}
