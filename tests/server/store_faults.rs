//! A failing disk under the real server: disk full, permission denied and fsync errors
//! are injected at the store's file operations (`adaspace_server::store::StoreFaults`, the one
//! seam; everything above it is the real server on loopback TCP, in this process so the
//! test can arm and clear the faults). While the disk fails, a swap is refused and the
//! old set keeps serving, exactly as it was; each failed write is counted in the
//! session's `persist_failures` and in `adaspace_persist_failures_total`, and logged; the
//! file on disk stays the last good snapshot; creation and deletion fail cleanly without
//! half-doing anything. When the disk recovers, the next adaptation swaps and persists,
//! and the `adaspace` binary restarted on the directory restores exactly what was served.

use std::{
    io::Write,
    path::Path,
    sync::{Arc, Mutex, OnceLock},
};

use adaspace_proto::v1::{self as pb, action_space_client::ActionSpaceClient};
use adaspace_server::{
    server::{Server as InProcess, ServerConfig},
    session::SessionRecord,
    store::{self, Store, StoreFaults, StoreOp},
};
use rand::{rngs::StdRng, SeedableRng};
use tonic::{transport::Channel, Code};

use crate::harness::*;

/// What the in-process server logged (a global subscriber: only this test installs one).
fn captured() -> &'static Arc<Mutex<Vec<u8>>> {
    static LOG: OnceLock<Arc<Mutex<Vec<u8>>>> = OnceLock::new();
    LOG.get_or_init(|| {
        let log = Arc::new(Mutex::new(Vec::new()));
        let sink = log.clone();
        tracing_subscriber::fmt()
            .with_ansi(false)
            .with_writer(move || Capture(sink.clone()))
            .try_init()
            .expect("no other tracing subscriber in this test binary");
        log
    })
}

struct Capture(Arc<Mutex<Vec<u8>>>);

impl Write for Capture {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        std::io::stderr().write_all(buf)?;
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn log_lines_with(text: &str) -> usize {
    let log = captured().lock().unwrap();
    String::from_utf8_lossy(&log).lines().filter(|l| l.contains(text)).count()
}

/// The session's file as a restart would read it.
fn on_disk(dir: &Path, id: &str) -> SessionRecord {
    let bytes = std::fs::read(dir.join(format!("{id}.session"))).unwrap();
    store::decode::<SessionRecord>(&bytes).unwrap()
}

async fn adapt(
    c: &mut ActionSpaceClient<Channel>,
    id: &str,
) -> Result<pb::AdaptReport, tonic::Status> {
    c.adapt(pb::AdaptRequest { session_id: id.into(), max_iterations: 0 })
        .await
        .map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_disk_refuses_swaps_keeps_serving_and_recovers() {
    captured();
    let dir = temp_dir();
    let faults = Arc::new(StoreFaults::default());
    let store = Store::open(dir.path()).unwrap().with_faults(faults.clone());
    let mut cfg = ServerConfig::local(dir.path());
    cfg.metrics_listen = Some("127.0.0.1:0".parse().unwrap());
    let running = InProcess::bind_with_store(cfg, store).await.unwrap();
    let metrics = running.metrics_addr().unwrap();
    let mut c = ActionSpaceClient::connect(format!("http://{}", running.addr())).await.unwrap();
    let mut rng = StdRng::seed_from_u64(7);

    let a = c.create_session(spec(vec![0.0], vec![1.0], 31, MANUAL, 0)).await.unwrap();
    let a = a.into_inner().id;
    let other = c.create_session(spec(vec![-1.0, -1.0], vec![1.0, 1.0], 50, MANUAL, 0)).await;
    let other = other.unwrap().into_inner().id;
    let other_set = action_set(&mut c, &other).await;
    let mut stream = Stream::open(&mut c).await;
    let feed = |stream_rng: &mut StdRng, centre: f32| {
        let rows = cluster(stream_rng, &[centre], 0.05, 500);
        pb::NearestActionsRequest { record: Some(true), ..query(&a, rows, 1) }
    };
    stream.ask(feed(&mut rng, 0.2)).await;
    assert!(adapt(&mut c, &a).await.unwrap().swapped);
    let served = action_set(&mut c, &a).await;
    assert_eq!(served.version, 2);
    let a_bounds = bounds(&[0.0], &[1.0]);

    let failing = [
        (StoreOp::Create, StoreFaults::PERMISSION_DENIED, "Permission denied"),
        (StoreOp::Write, StoreFaults::DISK_FULL, "No space left on device"),
        (StoreOp::Sync, StoreFaults::IO_ERROR, "Input/output error"),
        (StoreOp::Rename, StoreFaults::IO_ERROR, "Input/output error"),
    ];
    for (n, (op, errno, text)) in failing.into_iter().enumerate() {
        let n = n as u64 + 1;
        faults.arm(op, errno);
        // Samples somewhere new, so the adaptation has a better set to offer.
        let centre = if n % 2 == 1 { 0.8 } else { 0.5 };
        stream.ask(feed(&mut rng, centre)).await;
        let err = adapt(&mut c, &a).await.unwrap_err();
        assert_eq!(err.code(), Code::Internal, "{op:?}: {err:?}");
        assert!(err.message().contains("nothing was swapped"), "{op:?}: {}", err.message());
        assert!(err.message().contains(text), "{op:?}: {}", err.message());

        // Still serving the old set, exactly, and answering from it.
        assert_eq!(action_set(&mut c, &a).await, served, "{op:?}");
        let q = query(&a, vec![0.1, 0.45, 0.9], 3);
        let resp = stream.ask(q.clone()).await;
        assert_eq!(resp.version, 2, "{op:?}");
        check_brute_force(&resp, &q, &served, &a_bounds).unwrap();
        let st = stats(&mut c, &a).await;
        assert_eq!((st.persist_failures, st.swaps, st.version), (n, 1, 2), "{op:?}");
        assert_eq!(
            metric_value(&scrape(metrics).await, "adaspace_persist_failures_total"),
            n as f64
        );
        assert_eq!(log_lines_with("persisting the session failed"), n as usize, "{op:?}");
        // The file a restart (or a kill -9 now) would load is the last good snapshot.
        assert_eq!(on_disk(dir.path(), &a).version, 2, "{op:?}");
        assert!(!file_names(dir.path()).iter().any(|f| f.ends_with(".tmp")), "{op:?}");
        faults.clear();
    }
    let failures = 4;

    // Creation on a full disk: refused, nothing listed, no file, no budget held.
    faults.arm(StoreOp::Write, StoreFaults::DISK_FULL);
    let err = c.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap_err();
    assert_eq!(err.code(), Code::Internal, "{err:?}");
    assert!(err.message().contains("No space left on device"), "{}", err.message());
    assert_eq!(list(&mut c).await.len(), 2);
    assert_eq!(session_files(dir.path()), 2);
    faults.clear();

    // Deletion when the file cannot be removed: refused, the session still serves, and
    // a later delete works. An OK here would be a lie a restart exposes.
    let doomed = c.create_session(spec(vec![0.0], vec![1.0], 7, OFF, 0)).await.unwrap();
    let doomed = doomed.into_inner().id;
    faults.arm(StoreOp::Remove, StoreFaults::PERMISSION_DENIED);
    let del = || pb::DeleteSessionRequest { session_id: doomed.clone() };
    let err = c.delete_session(del()).await.unwrap_err();
    assert_eq!(err.code(), Code::Internal, "{err:?}");
    assert!(err.message().contains("Permission denied"), "{}", err.message());
    assert_eq!(action_set(&mut c, &doomed).await.version, 1);
    assert_eq!(session_files(dir.path()), 3);
    faults.clear();
    c.delete_session(del()).await.unwrap();
    assert_eq!(session_files(dir.path()), 2);
    let prom = metric_value(&scrape(metrics).await, "adaspace_persist_failures_total");
    assert_eq!(prom, (failures + 2) as f64, "the failed create and delete count too");

    // The disk recovers: the next adaptation swaps and lands on disk.
    stream.ask(feed(&mut rng, 0.8)).await;
    let report = adapt(&mut c, &a).await.unwrap();
    assert!(report.swapped, "{report:?}");
    assert_eq!(report.version_after, 3);
    let recovered = action_set(&mut c, &a).await;
    assert_ne!(recovered.points, served.points);
    assert_eq!(on_disk(dir.path(), &a).version, 3);
    assert_eq!(stats(&mut c, &a).await.persist_failures, failures);
    assert_eq!(action_set(&mut c, &other).await, other_set, "the other session is untouched");
    drop((stream, c));
    assert_eq!(faults.injected(), failures + 2);
    running.shutdown().await.unwrap();
    // The lock goes with the last task holding the store (connection tasks end as they
    // notice their client is gone): wait for it, as a restarting process would.
    guard("the in-process server's store lock", async {
        while Store::open(dir.path()).is_err() {
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    })
    .await;

    // The real binary on the same directory restores exactly what was served.
    let server = Server::start(dir.path(), &[]);
    let mut c = server.client().await;
    assert_eq!(action_set(&mut c, &a).await, recovered);
    assert_eq!(action_set(&mut c, &other).await, other_set);
    assert_eq!(list(&mut c).await.len(), 2);
    let names = file_names(dir.path());
    assert!(!names.iter().any(|n| n.ends_with(".tmp") || n.contains(".corrupt-")), "{names:?}");
}
