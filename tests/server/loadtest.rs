//! `adaspace loadtest` against a real server: the JSON report has every phase, each ended
//! by its request budget, and the load generator deletes the sessions it made.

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
