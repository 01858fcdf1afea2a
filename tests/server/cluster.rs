//! Three replicas on loopback, each its own `adaspace serve` process, data directory and
//! node id, behind the Rust routing client (`adaspace_proto::routing`): 30 sessions
//! created across them (named ones on the node their name hashes to) and each queried;
//! one replica killed with `kill -9` and restarted on its address while the others are
//! queried (its sessions come back on it, the others' queries never fail); one replica
//! drained into another with `adaspace drain` while its sessions are queried (every
//! query answered: a FAILED_PRECONDITION naming the new owner is followed there, and the
//! versions are the source's).

use std::{
    collections::HashMap,
    sync::{
        atomic::{AtomicBool, AtomicU64, Ordering},
        Arc,
    },
};

use adaspace_proto::{
    routing::{node_of, owner_in_band, RoutingClient},
    v1 as pb,
};
use rand::{rngs::StdRng, SeedableRng};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

use crate::harness::*;

/// One NearestActions query of `id` through the router (a fresh stream on the node it
/// routes to); an in-band FAILED_PRECONDITION naming another owner is followed and
/// learnt. The version that answered, or why nothing did.
async fn ask(rc: &RoutingClient, id: &str, rows: Vec<f32>, record: bool) -> Result<u64, String> {
    for _ in 0..3 {
        let node = rc.node_for_session(id);
        let mut c = rc.node(&node).unwrap();
        let (tx, rx) = mpsc::channel(1);
        let mut req = query(id, rows.clone(), 1);
        req.record = Some(record);
        tx.send(req).await.unwrap();
        let mut out = c
            .nearest_actions(ReceiverStream::new(rx))
            .await
            .map_err(|s| format!("{id} on node {node}: {s:?}"))?
            .into_inner();
        let r = guard("answer", out.message())
            .await
            .map_err(|s| format!("{id} on node {node}: {s:?}"))?
            .ok_or_else(|| format!("{id} on node {node}: the stream ended"))?;
        drop(tx);
        match r.error {
            None => return Ok(r.version),
            Some(e) if e.code == Code::FailedPrecondition as i32 => {
                let owner = owner_in_band(&e).ok_or(e.message)?;
                rc.learn(id, &owner);
            }
            Some(e) => return Err(format!("{id} on node {node}: {} {}", e.code, e.message)),
        }
    }
    Err(format!("{id}: too many redirects"))
}

/// Queries `ids` round after round until `stop`, counting answers; every failure is
/// kept. A query that names a version must get exactly `versions[id]`.
fn keep_asking(
    rc: &RoutingClient,
    ids: Vec<String>,
    versions: HashMap<String, u64>,
    stop: Arc<AtomicBool>,
) -> (Arc<AtomicU64>, tokio::task::JoinHandle<Vec<String>>) {
    let answered = Arc::new(AtomicU64::new(0));
    let (rc, count) = (rc.clone(), answered.clone());
    let task = tokio::spawn(async move {
        let mut failures = Vec::new();
        while !stop.load(Ordering::Acquire) {
            for id in &ids {
                match ask(&rc, id, vec![0.3], false).await {
                    Ok(v) if versions.get(id).is_none_or(|&want| want == v) => {
                        count.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(v) => failures.push(format!("{id}: version {v}, want {}", versions[id])),
                    Err(e) => failures.push(e),
                }
            }
        }
        failures
    });
    (answered, task)
}

async fn version(rc: &RoutingClient, id: &str) -> u64 {
    let id = id.to_owned();
    let s = rc
        .call(&id, |mut c| {
            let id = id.clone();
            async move { c.get_session(pb::GetSessionRequest { session_id: id }).await }
        })
        .await
        .unwrap();
    s.into_inner().version
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_replicas_route_survive_a_kill_9_and_a_drain() {
    let dirs = [temp_dir(), temp_dir(), temp_dir()];
    let mut servers: Vec<Option<Server>> = (0..3)
        .map(|i| Some(Server::start(dirs[i].path(), &["--node-id", &i.to_string()])))
        .collect();
    let addrs: Vec<String> = servers.iter().map(|s| s.as_ref().unwrap().addr.to_string()).collect();
    let targets: Vec<String> = addrs.iter().map(|a| format!("http://{a}")).collect();
    let rc = RoutingClient::connect(&targets).await.unwrap();
    assert_eq!(rc.node_ids(), ["0", "1", "2"]);

    // 30 sessions: 20 named (placed by their name's hash), 10 unnamed (least loaded).
    let mut ids = Vec::new();
    for i in 0..30 {
        let mut req = spec(vec![0.0], vec![1.0], 15, MANUAL, 0);
        if i < 20 {
            req.name = format!("job-{i}");
        }
        let s = rc.create_session(req.clone()).await.unwrap();
        if i < 20 {
            assert_eq!(node_of(&s.id), Some(rc.node_for_name(&req.name)), "{}", req.name);
        }
        ids.push(s.id);
    }
    let on = |node: &str| -> Vec<String> {
        ids.iter().filter(|id| node_of(id) == Some(node)).cloned().collect()
    };
    for n in ["0", "1", "2"] {
        let mut c = rc.node(n).unwrap();
        assert_eq!(list(&mut c).await.len(), on(n).len(), "node {n}");
        assert!(!on(n).is_empty(), "node {n} got no session");
    }
    for id in &ids {
        assert_eq!(ask(&rc, id, vec![0.5], false).await, Ok(1));
    }
    // Node 2's sessions adapt once, so the drain below moves versions above 1.
    let mut rng = StdRng::seed_from_u64(14);
    for id in on("2") {
        ask(&rc, &id, cluster(&mut rng, &[0.8], 0.05, 500), true).await.unwrap();
        let adapt = |mut c: pb::action_space_client::ActionSpaceClient<_>| {
            let session_id = id.clone();
            async move { c.adapt(pb::AdaptRequest { session_id, max_iterations: 1 }).await }
        };
        rc.call(&id, adapt).await.unwrap();
    }

    // kill -9 node 1 while the others' sessions are queried; restart it on its address.
    let stop = Arc::new(AtomicBool::new(false));
    let others: Vec<String> = on("0").into_iter().chain(on("2")).collect();
    let (answered, bystanders) = keep_asking(&rc, others, HashMap::new(), stop.clone());
    let before: Vec<(String, u64)> = {
        let mut v = Vec::new();
        for id in on("1") {
            v.push((id.clone(), version(&rc, &id).await));
        }
        v
    };
    servers[1].take().unwrap().kill_9();
    let n = answered.load(Ordering::Relaxed);
    servers[1] = Some(Server::start_at(&addrs[1], dirs[1].path(), &["--node-id", "1"]));
    for (id, v) in &before {
        assert_eq!(ask(&rc, id, vec![0.5], false).await, Ok(*v), "{id} after the restart");
    }
    while answered.load(Ordering::Relaxed) < n + 20 {
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    stop.store(true, Ordering::Release);
    let failures = bystanders.await.unwrap();
    assert!(failures.is_empty(), "the other replicas' queries failed: {failures:?}");

    // Drain node 2 into node 0 while node 2's sessions are queried.
    let moving = on("2");
    let mut versions = HashMap::new();
    for id in &moving {
        versions.insert(id.clone(), version(&rc, id).await);
    }
    assert!(versions.values().any(|&v| v > 1), "{versions:?}");
    let stop = Arc::new(AtomicBool::new(false));
    let (answered, queries) = keep_asking(&rc, moving.clone(), versions.clone(), stop.clone());
    let drain = {
        let (from, to) = (targets[2].clone(), targets[0].clone());
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_adaspace"))
                .args(["drain", "--target", &from, "--to", &to])
                .output()
                .unwrap()
        })
    };
    let out = guard("drain", drain).await.unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let summary = format!(
        "drained node 2 into node 0: {n} sessions, {n} moved, 0 not moved",
        n = moving.len()
    );
    assert!(stdout.contains(&summary), "{stdout}");
    let n = answered.load(Ordering::Relaxed);
    // At least two more rounds after the drain, so queries met the redirects.
    while answered.load(Ordering::Relaxed) < n + 2 * moving.len() as u64 {
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    stop.store(true, Ordering::Release);
    let failures = queries.await.unwrap();
    assert!(failures.is_empty(), "queries during the drain failed: {failures:?}");
    for id in &moving {
        assert_eq!(rc.node_for_session(id), "0", "{id} was learnt on its new node");
        assert_eq!(ask(&rc, id, vec![0.5], false).await, Ok(versions[id]));
    }
    let mut c2 = rc.node("2").unwrap();
    assert!(list(&mut c2).await.is_empty());
    assert_eq!(session_files(dirs[2].path()), 0);
    let mut c0 = rc.node("0").unwrap();
    assert_eq!(list(&mut c0).await.len(), on("0").len() + moving.len());
    // A client that never saw the move is told at the old node, and follows.
    let fresh = RoutingClient::connect(&targets).await.unwrap();
    assert_eq!(version(&fresh, &moving[0]).await, versions[&moving[0]]);
    assert_eq!(fresh.node_for_session(&moving[0]), "0");
}
