//! `adaspace-agent train` with its output redirected, as under nohup or a batch job:
//! stderr is a pipe, not a terminal, and must still carry the run's progress and its
//! periodic evaluations (a progress bar draws nothing there).

use std::process::Command;

#[test]
fn a_redirected_train_run_logs_its_progress_and_evaluations() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_adaspace-agent"))
        .args(["train", "--env", "cartpole", "--local-grid", "--points", "15"])
        .args(["--steps", "600", "--warmup", "100", "--eval-every", "200"])
        .args(["--periodic-eval-episodes", "1", "--eval-episodes", "1", "--max-steps", "50"])
        .args(["--no-early-stop", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stderr}");
    // The loop reports its position every 100 steps, so 600 steps give a line at each
    // hundred (a twentieth of a longer run otherwise).
    let progress = stderr.lines().filter(|l| l.starts_with("progress ")).count();
    assert!(progress >= 5, "{progress} progress lines in:\n{stderr}");
    assert!(stderr.lines().any(|l| l.contains("/600 steps (100%)")), "{stderr}");
    let evaluations = stderr.lines().filter(|l| l.starts_with("evaluation at ")).count();
    assert!(evaluations >= 2, "{evaluations} evaluation lines in:\n{stderr}");
    assert!(stdout.contains("learning-curve --runs"), "{stdout}");
    // With --quiet the progress goes, the evaluations stay.
    let quiet = Command::new(env!("CARGO_BIN_EXE_adaspace-agent"))
        .args(["train", "--env", "cartpole", "--local-grid", "--points", "15"])
        .args(["--steps", "600", "--warmup", "100", "--eval-every", "200"])
        .args(["--periodic-eval-episodes", "1", "--eval-episodes", "1", "--max-steps", "50"])
        .args(["--no-early-stop", "--quiet", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&quiet.stderr);
    assert!(quiet.status.success(), "{stderr}");
    assert!(!stderr.lines().any(|l| l.starts_with("progress ")), "{stderr}");
    assert!(stderr.lines().any(|l| l.starts_with("evaluation at ")), "{stderr}");
}
