//! The lab's binary run as a user runs it: what `experiment` prints on stdout is one
//! thing, the results.csv it writes (header and rows alike), so it can be piped.

use std::process::Command;

#[test]
fn experiment_stdout_is_its_results_csv() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_adaspace-lab"))
        .args(["experiment", "--env", "cartpole", "--sizes", "15", "--k-ratios", "0.2"])
        .args(["--seeds", "1", "--train-steps", "300", "--warmup", "100"])
        .args(["--eval-steps", "200", "--adapt-every", "50", "--quiet", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let stdout = String::from_utf8(out.stdout).unwrap();
    let file = std::fs::read_to_string(dir.path().join("results.csv")).unwrap();
    assert_eq!(stdout, file);
    let mut lines = stdout.lines();
    let columns = lines.next().unwrap().split(',').count();
    assert_eq!(columns, 22);
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 1, "{stdout}");
    for row in rows {
        assert_eq!(row.split(',').count(), columns, "{row}");
    }
    assert!(stderr.contains("results in"), "{stderr}");
}
