//! Restarts over the same data directory: after kill -9 the sessions, ids, versions and
//! swapped sets are all back (a swapped set is durable before it is visible) and only
//! counters since the last write are lost; a graceful shutdown also writes what no swap
//! did (policy changes, counters); a corrupt session file is moved aside and the others
//! still load; a lower limit on restart drops nothing; one server per data directory.

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_ids_versions_points_and_shutdown_persists() {
    let dir = temp_dir();
    let mut rng = StdRng::seed_from_u64(11);
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    // A: preset samples ("custom PDF" mode), then one manual swap.
    let mut a = spec(vec![0.0], vec![1.0], 31, MANUAL, 0);
    a.preset_samples = cluster(&mut rng, &[0.2], 0.05, 2000);
    a.name = "preset".into();
    a.error_function = Some(pb::ErrorFunction { kind: 4, power: 1.5 });
    let a = c.create_session(a).await.unwrap().into_inner();
    assert_eq!(a.version, 1);
    let uniform = {
        let u =
            c.create_session(spec(vec![0.0], vec![1.0], 31, OFF, 0)).await.unwrap().into_inner();
        action_set(&mut c, &u.id).await
    };
    let preset_set = action_set(&mut c, &a.id).await;
    let low = |s: &pb::ActionSet| s.points.iter().filter(|&&p| p < 0.4).count();
    assert!(low(&preset_set) > low(&uniform), "preset samples shaped the first set");
    let mut stream = Stream::open(&mut c).await;
    stream.ask(query(&a.id, cluster(&mut rng, &[0.8], 0.05, 2000), 2)).await;
    let r =
        c.adapt(pb::AdaptRequest { session_id: a.id.clone(), max_iterations: 0 }).await.unwrap();
    assert!(r.get_ref().swapped);
    // B: auto, 2-D, untouched except for its policy and counters.
    let b = c.create_session(spec(vec![-1.0, -1.0], vec![1.0, 1.0], 50, AUTO, 5000)).await.unwrap();
    let b = b.into_inner();
    stream.ask(query(&b.id, vec![0.1, 0.1, 0.2, 0.2, 0.3, 0.3], 3)).await;

    let before_sessions = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner();
    let a_v2 = action_set(&mut c, &a.id).await;
    assert_eq!(a_v2.version, 2);

    // kill -9 right after the swap: the swapped set was durable before it was visible.
    drop(stream);
    server.kill_9();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let after = c.list_sessions(pb::ListSessionsRequest {}).await.unwrap().into_inner();
    let ids = |l: &pb::ListSessionsResponse| {
        l.sessions.iter().map(|s| (s.id.clone(), s.version, s.points)).collect::<Vec<_>>()
    };
    assert_eq!(ids(&after), ids(&before_sessions));
    assert_eq!(action_set(&mut c, &a.id).await, a_v2);
    let got_a = c.get_session(pb::GetSessionRequest { session_id: a.id.clone() }).await.unwrap();
    assert_eq!(got_a.get_ref().spec, before_sessions.sessions[0].spec);
    assert_eq!(got_a.get_ref().created_at, a.created_at);

    // Graceful shutdown persists what no swap wrote: a policy change and counters.
    let manual = pb::AdaptationPolicy {
        mode: MANUAL,
        adapt_every: 123,
        warmup: 4,
        max_iterations: 5,
        holdout_fraction: Some(0.3),
        min_level: 1,
        expansion: pb::adaptation_policy::Expansion::Thesis as i32,
        // The resolved split, as the session reports it back.
        split: pb::adaptation_policy::Split::Full as i32,
        min_interval: 700,
        max_interval: 7_000,
        decay_half_life: Some(1_500.0),
        refine_steps: Some(7),
    };
    c.update_session(pb::UpdateSessionRequest { session_id: b.id.clone(), policy: Some(manual) })
        .await
        .unwrap();
    let mut stream = Stream::open(&mut c).await;
    stream.ask(query(&b.id, vec![0.5; 20], 1)).await;
    let b_stats = stats(&mut c, &b.id).await;
    assert_eq!(b_stats.queries, 10, "counters since the last write are lost on kill -9");
    drop(stream);
    let status = server.terminate();
    assert!(status.success(), "exit status {status:?}");

    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let got_b = c.get_session(pb::GetSessionRequest { session_id: b.id.clone() }).await.unwrap();
    assert_eq!(got_b.get_ref().spec.as_ref().unwrap().policy, Some(manual));
    let restored = stats(&mut c, &b.id).await;
    assert_eq!(
        (restored.queries, restored.recorded_samples),
        (b_stats.queries, b_stats.recorded_samples)
    );
    assert_eq!(action_set(&mut c, &a.id).await, a_v2);
    // The name is still taken after the restart.
    let mut dup = spec(vec![0.0], vec![1.0], 3, AUTO, 0);
    dup.name = "preset".into();
    assert_eq!(c.create_session(dup).await.unwrap_err().code(), Code::AlreadyExists);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corrupt_session_file_is_moved_aside_and_the_others_load() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut want = Vec::new();
    for (size, mode) in [(31, MANUAL), (31, OFF), (50, AUTO)] {
        let s = c.create_session(spec(vec![0.0], vec![1.0], size, mode, 0)).await.unwrap();
        want.push(s.into_inner().id);
    }
    drop(c);
    assert!(server.terminate().success());

    // A corrupt file is moved aside; the others still load.
    std::fs::write(dir.path().join(format!("{}.session", uuid::Uuid::new_v4())), b"not a session")
        .unwrap();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut got: Vec<String> = list(&mut c).await.into_iter().map(|s| s.id).collect();
    assert_eq!(got.len(), 3);
    got.sort();
    want.sort();
    assert_eq!(got, want);
    let moved = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().contains(".corrupt-"))
        .count();
    assert_eq!(moved, 1);
    // Logged while restoring, before the listening line; waits for the stderr reader.
    server.wait_for_log("moved aside");
}

/// Three stored sessions and a restart with `--max-sessions 2` and a memory budget below
/// what they hold: all three serve (a limit governs creation, never stored data), no file
/// is moved aside, creation is refused with the limit named; back at the defaults, still
/// three.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lower_limit_on_restart_keeps_every_stored_session() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    let mut want = Vec::new();
    for size in [31, 40, 50] {
        let s = c.create_session(spec(vec![0.0], vec![1.0], size, MANUAL, 0)).await.unwrap();
        want.push(action_set(&mut c, &s.into_inner().id).await);
    }
    want.sort_by(|a, b| a.session_id.cmp(&b.session_id));
    drop(c);
    assert!(server.terminate().success());

    let check = |c: ActionSpaceClient<Channel>, want: Vec<pb::ActionSet>| async move {
        let mut c = c;
        let mut got = Vec::new();
        for s in list(&mut c).await {
            got.push(action_set(&mut c, &s.id).await);
        }
        got.sort_by(|a, b| a.session_id.cmp(&b.session_id));
        assert_eq!(got, want, "every stored session serves, unchanged");
        c
    };
    for flags in [&["--max-sessions", "2"][..], &["--max-total-points", "100"][..]] {
        let server = Server::start(dir.path(), flags);
        let mut c = check(server.client().await, want.clone()).await;
        assert!(
            !file_names(dir.path()).iter().any(|n| n.contains(".corrupt-")),
            "{flags:?}: {:?}",
            file_names(dir.path())
        );
        let err = c.create_session(spec(vec![0.0], vec![1.0], 7, MANUAL, 0)).await.unwrap_err();
        assert_eq!(err.code(), Code::ResourceExhausted, "{flags:?}: {err:?}");
        let named = if flags[0] == "--max-sessions" {
            "sessions limit reached: at most 2 live sessions".to_owned()
        } else {
            "memory budget reached: max_total_points 100, 121 points in use by 3 sessions, \
             this session asks for 7"
                .to_owned()
        };
        assert_eq!(err.message(), named);
        server.wait_for_log("no new session can be created until some are deleted");
        drop(c);
        assert!(server.terminate().success());
    }
    let server = Server::start(dir.path(), &[]);
    let c = check(server.client().await, want).await;
    drop(c);
}

/// A second server on a data directory in use refuses to start, naming the directory
/// and the first one's pid; the first keeps serving, and once it is gone the directory
/// is free again (kill -9 included: the OS drops the lock with the process).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_server_on_one_data_directory_refuses_to_start() {
    let dir = temp_dir();
    let first = Server::start(dir.path(), &[]);
    let mut c = first.client().await;
    let s = c.create_session(spec(vec![0.0], vec![1.0], 31, MANUAL, 0)).await.unwrap();
    let s = s.into_inner();
    let pid = std::fs::read_to_string(dir.path().join("adaspace.lock")).unwrap();
    let second = std::process::Command::new(env!("CARGO_BIN_EXE_adaspace"))
        .args(["serve", "--listen", "127.0.0.1:0", "--metrics-listen", "off", "--data-dir"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!second.status.success(), "the second server started: {second:?}");
    assert!(second.stdout.is_empty(), "it printed a listening line: {second:?}");
    let stderr = String::from_utf8_lossy(&second.stderr);
    let want = format!(
        "{} is in use by another adaspace process (pid {}, per adaspace.lock)",
        dir.path().display(),
        pid.trim()
    );
    assert!(stderr.contains(&want), "{stderr}");
    // The first one still serves its session, and it still holds the lock.
    assert_eq!(action_set(&mut c, &s.id).await.version, 1);
    drop(c);
    first.kill_9();
    let again = Server::start(dir.path(), &[]);
    let mut c = again.client().await;
    assert_eq!(list(&mut c).await.len(), 1);
}
