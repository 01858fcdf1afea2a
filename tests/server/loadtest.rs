//! `adaspace loadtest` against a real server: the JSON report has every phase, each ended
//! by its request budget, its counts agree with the arguments and with the server's own
//! counters, and the load generator deletes the sessions it made. And the soak's CI
//! form: 64 adapting streams for 60 s with no error and bounded memory (the 10-minute
//! soak of docs/measurements/ holds it to the strict criteria); it is `#[ignore]`d so
//! the quick `cargo test` stays quick, and `scripts/test-all` runs it by name.

use std::process::Command;

use crate::harness::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn loadtest_reports_every_phase_and_cleans_up() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let target = format!("http://{}", server.addr);
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_adaspace"))
            .args(["loadtest", "--target", &target, "--streams", "3", "--batch", "4", "--k", "5"])
            .args(["--dims", "2", "--size", "85", "--duration", "30", "--max-requests", "600"])
            .args(["--adapt-every", "300", "--json"])
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let shape = ["dims", "size", "k", "batch", "adapt_every"].map(|f| report[f].as_u64());
    assert_eq!(shape, [2, 85, 5, 4, 300].map(Some), "{report}");
    let phases = report["phases"].as_array().unwrap();
    let names: Vec<_> = phases.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["ping", "nearest", "nearest_adapting"]);
    let count =
        |p: &serde_json::Value, f: &str| p[f].as_u64().unwrap_or_else(|| panic!("{f}: {p}"));
    for p in phases {
        // The request budget, not the 30 s, ends each phase.
        assert_eq!((count(p, "requests"), count(p, "streams")), (600, 3), "{p}");
        let [p50, p90, p99, max] =
            ["p50_us", "p90_us", "p99_us", "max_us"].map(|f| p[f].as_f64().unwrap());
        assert!(0.0 < p50 && p50 <= p90 && p90 <= p99 && p99 <= max, "{p}");
        let (seconds, rate) =
            (p["seconds"].as_f64().unwrap(), p["requests_per_sec"].as_f64().unwrap());
        assert!((rate * seconds - 600.0).abs() < 1.0, "{p}");
    }
    assert_eq!(count(&phases[0], "proto_actions"), 0, "a ping carries no proto-action");
    // Every NearestActions request of the budget carried --batch proto-actions.
    assert_eq!(count(&phases[1], "proto_actions"), 600 * 4);
    assert_eq!(count(&phases[2], "proto_actions"), 600 * 4);
    assert_eq!(count(&phases[1], "adaptations"), 0, "manual mode while measuring the baseline");
    // How many adaptations finish inside the phase is up to the scheduler, but auto mode
    // starts at most one per --adapt-every samples recorded since the last one (the
    // baseline's samples are still pending when it turns auto on), and each swaps at most
    // once.
    let (adaptations, swaps) = (count(&phases[2], "adaptations"), count(&phases[2], "swaps"));
    assert!(swaps <= adaptations && adaptations <= 2 * 600 * 4 / 300, "{}", phases[2]);

    // The server counted the same: the two NearestActions phases' requests, all answered,
    // none refused, and every proto-action they carried.
    let metrics = scrape(server.metrics_addr()).await;
    assert_eq!(metric_value(&metrics, r#"adaspace_requests_total{outcome="ok"}"#), 1200.0);
    assert_eq!(metric_value(&metrics, r#"adaspace_requests_total{outcome="error"}"#), 0.0);
    assert_eq!(metric_value(&metrics, "adaspace_queries_total "), 4800.0);
    let mut c = server.client().await;
    assert!(list(&mut c).await.is_empty());
}

/// The CI form of the soak: `--soak` for 60 s in 10 s intervals. Checked here: the run
/// ends without an error (the first RPC or in-band error would fail it), every interval
/// answered requests and the server adapted, and the server's RSS after the warm-up
/// interval stays within 2× (loose: a 60 s run on a shared CI machine is no place for
/// the 10% the long form checks; latency is not checked at all).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "runs for 60 s: scripts/test-all runs it with --ignored"]
async fn a_short_soak_has_no_errors_and_bounded_memory() {
    let dir = temp_dir();
    let server = Server::start(dir.path(), &[]);
    let target = format!("http://{}", server.addr);
    let pid = server.pid().to_string();
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_adaspace"))
            .args(["loadtest", "--target", &target, "--soak", "--streams", "64"])
            .args(["--batch", "1", "--k", "25", "--dims", "1", "--size", "255"])
            .args(["--duration", "60", "--interval", "10", "--adapt-every", "10000"])
            .args(["--server-pid", &pid, "--max-rss-growth", "1.0", "--max-p99-ratio", "0"])
            .arg("--json")
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    eprintln!("{report}");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let soak = &report["soak"];
    assert_eq!(soak["errors"], 0);
    assert_eq!(soak["failures"].as_array().unwrap().len(), 0, "{soak}");
    let intervals = soak["intervals"].as_array().unwrap();
    assert_eq!(intervals.len(), 6);
    assert!(intervals.iter().all(|i| i["requests"].as_u64().unwrap() > 0), "{soak}");
    assert!(intervals.iter().all(|i| i["rss_mib"].as_f64().unwrap() > 0.0), "{soak}");
    let adaptations: u64 = intervals.iter().map(|i| i["adaptations"].as_u64().unwrap()).sum();
    assert!(adaptations > 0, "the soak adapts throughout: {soak}");
    assert!(soak["rss_growth"].as_f64().unwrap() <= 1.0, "{soak}");
    let mut c = server.client().await;
    assert!(list(&mut c).await.is_empty(), "the soak's session was deleted");
}
