//! `adaspace adapt` as a user runs it: the real binary on the committed benchmark sets.
//! Mistakes are refused before any work, as one line without a backtrace.

use std::process::Command;

fn adaspace() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_adaspace"));
    // A user's shell may have it set; the CLI must still print one clean line.
    c.env("RUST_BACKTRACE", "1").current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

const LOBE: &[&str] =
    &["adapt", "--dims", "2", "--size", "341", "--samples", "benches/data/2d-lobe/train.csv"];

#[test]
fn an_unsupported_figure_format_is_refused_before_any_iteration() {
    let dir = tempfile::tempdir().unwrap();
    let pdf = dir.path().join("lobe.pdf");
    let out = adaspace().args(LOBE).arg("--plot").arg(&pdf).output().unwrap();
    assert!(!out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stdout.contains("iteration"), "ran iterations first: {stdout}");
    assert_eq!(stderr.lines().count(), 1, "one line, no backtrace: {stderr}");
    let why = if cfg!(feature = "plot") {
        "unsupported figure format; use a .svg or .png"
    } else {
        "built without the `plot` feature"
    };
    assert!(stderr.contains(why), "{stderr}");
    assert!(!pdf.exists());
}

#[test]
fn a_figure_is_drawn_with_the_bundled_font_or_refused_without_plot() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("lobe.png");
    let out =
        adaspace().args(LOBE).args(["--iterations", "2"]).arg("--plot").arg(&png).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    if cfg!(feature = "plot") {
        assert!(out.status.success(), "{stderr}");
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
    } else {
        assert!(!out.status.success());
        assert!(stderr.contains("built without the `plot` feature"), "{stderr}");
    }
}

#[test]
fn a_bad_sample_is_reported_once() {
    let dir = tempfile::tempdir().unwrap();
    let samples = dir.path().join("bad.csv");
    std::fs::write(&samples, "a\n").unwrap();
    let out = adaspace()
        .args(["adapt", "--dims", "1", "--size", "15", "--samples"])
        .arg(&samples)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The cause is in the message, not repeated after it as its source.
    let want = format!("error: {}: line 1, column 1: \"a\" is not a number\n", samples.display());
    assert_eq!(stderr, want);
}

/// `adapt` in `cwd` on `samples` (1-D, 15 points, 2 iterations) with `extra` flags.
fn adapt_in(cwd: &std::path::Path, samples: &str, extra: &[&str]) -> std::process::Output {
    let csv = cwd.join("few.csv");
    std::fs::write(&csv, samples).unwrap();
    let mut c = Command::new(env!("CARGO_BIN_EXE_adaspace"));
    c.current_dir(cwd).args(["adapt", "--dims", "1", "--size", "15", "--iterations", "2"]);
    c.arg("--samples").arg(&csv).args(extra).output().unwrap()
}

#[test]
fn too_few_samples_to_hold_any_out_say_so_instead_of_an_error_of_nothing() {
    // Every fifth sample is held out at 0.2: four samples hold none out.
    let dir = tempfile::tempdir().unwrap();
    let out = adapt_in(dir.path(), "0.1\n0.2\n0.3\n0.4\n", &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!stdout.contains("held-out ME"), "{stdout}");
    assert!(stdout
        .lines()
        .any(|l| l.starts_with("iteration") && l.ends_with("no held-out samples")));
    assert!(
        stdout.contains("held-out: no held-out samples (--holdout 0.2 of 4 samples"),
        "{stdout}"
    );
    let json = adapt_in(dir.path(), "0.1\n0.2\n0.3\n0.4\n", &["--json"]);
    let first: serde_json::Value =
        serde_json::from_slice(json.stdout.split(|&b| b == b'\n').next().unwrap()).unwrap();
    assert_eq!(first["event"], "iteration");
    assert!(first["holdout_mean_error"].is_null(), "{first}");
}

#[test]
fn a_figure_without_a_file_name_goes_under_runs_named_after_the_samples() {
    let dir = tempfile::tempdir().unwrap();
    let out = adapt_in(dir.path(), "0.1\n0.2\n0.3\n0.4\n0.5\n0.6\n", &["--plot"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if cfg!(feature = "plot") {
        assert!(out.status.success(), "{stderr}");
        let png = std::fs::read(dir.path().join("runs/adapt/few.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        // Nothing else was written beside the samples.
        let mut names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["few.csv", "runs"]);
    } else {
        assert!(stderr.contains("built without the `plot` feature"), "{stderr}");
    }
}

/// The summary's last JSON line of a successful run.
fn summary_of(out: &std::process::Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let last = out.stdout.split(|&b| b == b'\n').rfind(|l| !l.is_empty()).unwrap();
    serde_json::from_slice(last).unwrap()
}

#[test]
fn the_split_is_chosen_by_flag_or_by_the_dims_and_one_the_dims_cannot_use_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let widest = ["--iterations", "1", "--json", "--split", "widest"];
    let s = summary_of(&adaspace().args(LOBE).args(widest).output().unwrap());
    assert_eq!((s["split"].as_str(), s["final_size"].as_u64()), (Some("widest"), Some(341)));
    let s =
        summary_of(&adaspace().args(LOBE).args(["--iterations", "1", "--json"]).output().unwrap());
    assert_eq!(s["split"], "full");

    // 17 dims: 200 points spread around the cube's centre, deterministic.
    let csv = dir.path().join("17d.csv");
    let rows: Vec<String> = (0..200)
        .map(|i| {
            let row: Vec<String> = (0..17)
                .map(|j| format!("{:.4}", 0.3 + 0.4 * (((i * 7 + j * 13) % 29) as f64 / 29.0)))
                .collect();
            row.join(",")
        })
        .collect();
    std::fs::write(&csv, rows.join("\n") + "\n").unwrap();
    let base = ["adapt", "--dims", "17", "--size", "100", "--iterations", "2", "--json"];
    let s = summary_of(&adaspace().args(base).arg("--samples").arg(&csv).output().unwrap());
    assert_eq!((s["split"].as_str(), s["final_size"].as_u64()), (Some("widest"), Some(100)));

    let full = adaspace().args(base).arg("--samples").arg(&csv).args(["--split", "full"]).output();
    let full = full.unwrap();
    assert!(!full.status.success());
    let stderr = String::from_utf8_lossy(&full.stderr);
    assert_eq!(stderr, "error: split = full supports dims up to 16, got dims = 17\n");
    // The floor is counted under the split in force: a binary floor of level 7 is 255
    // points.
    let floor =
        adaspace().args(base).arg("--samples").arg(&csv).args(["--min-level", "7"]).output();
    let stderr = String::from_utf8(floor.unwrap().stderr).unwrap();
    assert!(stderr.contains("min_level = 7 keeps the full tree of levels 0..=7, 255 points, which does not fit in size = 100"), "{stderr}");
}

#[test]
fn the_refinement_is_on_by_default_writes_its_points_and_is_off_at_zero() {
    let dir = tempfile::tempdir().unwrap();
    let test = ["--test", "benches/data/2d-lobe/test.csv", "--json", "--iterations", "3"];
    let refined_csv = dir.path().join("refined.csv");
    let s = summary_of(
        &adaspace().args(LOBE).args(test).arg("--out").arg(&refined_csv).output().unwrap(),
    );
    let (t, lattice) =
        (s["test_mean_error"].as_f64().unwrap(), s["test_lattice_mean_error"].as_f64().unwrap());
    assert!(t < lattice, "refined {t} vs lattice {lattice}: {s}");
    assert_eq!(s["refine"]["steps"].as_u64(), Some(8), "{s}");
    let off_csv = dir.path().join("lattice.csv");
    let off = summary_of(
        &adaspace()
            .args(LOBE)
            .args(test)
            .args(["--refine-steps", "0", "--out"])
            .arg(&off_csv)
            .output()
            .unwrap(),
    );
    assert!(off["refine"].is_null());
    assert_eq!(off["test_mean_error"], off["test_lattice_mean_error"]);
    assert_eq!(off["test_lattice_mean_error"], s["test_lattice_mean_error"]);
    // The files hold what was measured: the refined points, and the lattice's.
    let (refined, lattice) = (
        std::fs::read_to_string(&refined_csv).unwrap(),
        std::fs::read_to_string(&off_csv).unwrap(),
    );
    assert_eq!(refined.lines().count(), 341);
    assert_eq!(lattice.lines().count(), 341);
    assert_ne!(refined, lattice);
    let over = adaspace().args(LOBE).args(["--refine-steps", "65"]).output().unwrap();
    assert!(!over.status.success());
    let stderr = String::from_utf8_lossy(&over.stderr);
    assert!(stderr.contains("65 is not in 0..=64"), "{stderr}");
}
