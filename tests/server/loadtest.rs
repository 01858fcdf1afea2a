//! `adaspace loadtest` against a real server: the JSON report has every phase, each ended
//! by its request budget, and the load generator deletes the sessions it made. And the
//! soak's CI form: 64 adapting streams for 60 s with no error and bounded memory (the
//! README's 10-minute soak holds it to the strict criteria).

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
    let phases = report["phases"].as_array().unwrap();
    let names: Vec<_> = phases.iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["ping", "nearest", "nearest_adapting"]);
    for p in phases {
        // The request budget, not the 30 s, ends each phase.
        assert_eq!(p["requests"], 600, "{p}");
        assert!(p["p50_us"].as_f64().unwrap() <= p["p99_us"].as_f64().unwrap());
    }
    assert_eq!(phases[1]["proto_actions"], 2400);
    assert_eq!(phases[1]["adaptations"], 0, "manual mode while measuring the baseline");
    // How many adaptations finish inside the phase is up to the scheduler; that they
    // happen at all is the adaptation tests' business.
    assert!(phases[2]["adaptations"].is_u64() && phases[2]["swaps"].is_u64());
    let mut c = server.client().await;
    assert!(list(&mut c).await.is_empty());
}

/// The CI form of the soak: `--soak` for 60 s in 10 s intervals. Checked here: the run
/// ends without an error (the first RPC or in-band error would fail it), every interval
/// answered requests and the server adapted, and the server's RSS after the warm-up
/// interval stays within 2× (loose: a 60 s run on a shared CI machine is no place for
/// the 10% the long form checks; latency is not checked at all).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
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
