//! Fault injection for moves: round after round, `adaspace drain` moves every session
//! between two replicas (back and forth), and one party — the source, the destination
//! or the drain itself — is killed with `kill -9` at a random moment; the dead replica
//! restarts on its address and data directory and the drain is run again. After every
//! round every session is served by exactly one node, at its latest version (versions
//! move between rounds: the holder adapts some sessions), and the other node redirects
//! to it. The short form runs in CI; `ADASPACE_MOVE_FAULT_ROUNDS=N` runs N rounds and
//! `ADASPACE_MOVE_FAULT_SEED=S` replays a seed (both printed).

use std::{collections::HashMap, process::Stdio, time::Duration};

use rand::{rngs::StdRng, Rng, SeedableRng};
use tonic::Code;

use crate::{harness::*, moves::*};

/// Rounds of the CI form: enough to hit each party at several points of a move.
const CI_ROUNDS: u64 = 20;
const CI_SEED: u64 = 0x5eed_0020;
const SESSIONS: usize = 6;

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

struct Node {
    name: &'static str,
    dir: tempfile::TempDir,
    listen: String,
    server: Option<Server>,
}

impl Node {
    fn start(name: &'static str) -> Self {
        let dir = temp_dir();
        let server = Server::start(dir.path(), &["--node-id", name]);
        Self { name, listen: server.addr.to_string(), dir, server: Some(server) }
    }

    fn restart(&mut self) {
        let server = Server::start_at(&self.listen, self.dir.path(), &["--node-id", self.name]);
        self.server = Some(server);
    }

    fn url(&self) -> String {
        format!("http://{}", self.listen)
    }

    async fn client(&self) -> Client {
        self.server.as_ref().unwrap().client().await
    }
}

fn spawn_drain(from: &Node, to: &Node) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .args(["drain", "--target", &from.url(), "--to", &to.url(), "--seal-secs", "30"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

async fn finish(child: std::process::Child) -> std::process::Output {
    let wait = tokio::task::spawn_blocking(move || child.wait_with_output().unwrap());
    guard("drain", wait).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn moves_survive_a_kill_9_of_any_party_at_any_point() {
    let rounds = env_u64("ADASPACE_MOVE_FAULT_ROUNDS", CI_ROUNDS);
    let seed = env_u64("ADASPACE_MOVE_FAULT_SEED", CI_SEED);
    println!("move faults: {rounds} rounds, seed {seed} (ADASPACE_MOVE_FAULT_SEED={seed})");
    let mut rng = StdRng::seed_from_u64(seed);
    let mut nodes = [Node::start("a"), Node::start("b")];
    let mut latest: HashMap<String, u64> = HashMap::new();
    {
        let mut c = nodes[0].client().await;
        for _ in 0..SESSIONS {
            let id = c.create_session(spec(vec![0.0], vec![1.0], 40, MANUAL, 0)).await.unwrap();
            let id = id.into_inner().id;
            latest.insert(id.clone(), adapt_once(&mut c, &id, &mut rng).await.unwrap());
        }
    }
    let mut holder = 0;
    for round in 0..rounds {
        let (from, to) = (holder, 1 - holder);
        let mut c = nodes[from].client().await;
        for (id, v) in latest.iter_mut() {
            if rng.random_bool(0.5) {
                *v = adapt_once(&mut c, id, &mut rng).await.unwrap();
            }
        }
        let victim = rng.random_range(0..3);
        let delay = Duration::from_millis(rng.random_range(0..150));
        let party = ["source", "destination", "drain"][victim];
        println!(
            "round {round}: drain {} -> {}, kill -9 of the {party} after {delay:?}",
            nodes[from].name, nodes[to].name
        );
        let mut child = spawn_drain(&nodes[from], &nodes[to]);
        tokio::time::sleep(delay).await;
        match victim {
            2 => {
                let _ = child.kill();
            }
            n => {
                let node = if n == 0 { from } else { to };
                nodes[node].server.take().unwrap().kill_9();
            }
        }
        let first = finish(child).await;
        let done = String::from_utf8_lossy(&first.stdout).matches("moved ").count();
        println!("  the interrupted run had moved {done} of {SESSIONS}");
        if victim < 2 {
            let node = if victim == 0 { from } else { to };
            nodes[node].restart();
        }
        let rerun = finish(spawn_drain(&nodes[from], &nodes[to])).await;
        let text = String::from_utf8_lossy(&rerun.stdout);
        assert!(
            rerun.status.success(),
            "round {round} (seed {seed}): the rerun failed:\n{text}\n{}\nthe interrupted run:\n{}",
            String::from_utf8_lossy(&rerun.stderr),
            String::from_utf8_lossy(&first.stdout)
        );
        let (mut src, mut dst) = (nodes[from].client().await, nodes[to].client().await);
        assert!(list(&mut src).await.is_empty(), "round {round} (seed {seed}): {text}");
        assert_eq!(session_files(nodes[from].dir.path()), 0, "round {round} (seed {seed})");
        assert_eq!(list(&mut dst).await.len(), SESSIONS, "round {round} (seed {seed})");
        for (id, &v) in &latest {
            let held = get(&mut dst, id).await.unwrap();
            assert_eq!(held.version, v, "round {round} (seed {seed}): {id}\n{text}");
            let e = get(&mut src, id).await.unwrap_err();
            assert_eq!(e.code(), Code::FailedPrecondition, "round {round} (seed {seed}): {e:?}");
            assert_eq!(owner(&e).as_deref(), Some(nodes[to].name), "round {round}: {e:?}");
        }
        holder = to;
    }
}
