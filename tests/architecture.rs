//! The crate graph is the architecture's guard: the compiler already refuses a module of
//! `adaspace-core` that uses tokio, since the core does not depend on it. What the
//! compiler cannot see is someone adding such a dependency to a manifest; this test asks
//! cargo for each guarded crate's normal dependency closure and refuses the crates that
//! would break the layering (and, for the session-file crate, anything beyond its
//! allow-list).

use std::process::Command;

/// The names in `cargo tree -p PACKAGE -e normal` (with `extra` arguments).
fn normal_dependencies(package: &str, extra: &[&str]) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "--locked", "-e", "normal", "--prefix", "none", "-p", package])
        .args(extra)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo tree runs");
    assert!(out.status.success(), "cargo tree failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

fn assert_none_of(package: &str, extra: &[&str], forbidden: &[&str]) {
    let deps = normal_dependencies(package, extra);
    assert!(deps.len() > 1, "cargo tree listed nothing for {package}: {deps:?}");
    let hits: Vec<&String> =
        deps.iter().filter(|d| forbidden.iter().any(|f| d.starts_with(f))).collect();
    assert!(hits.is_empty(), "{package} {extra:?} must not depend on {hits:?}");
}

/// Refuses any direct dependency of `package` outside `allowed`.
fn assert_direct_only(package: &str, allowed: &[&str]) {
    let direct = normal_dependencies(package, &["--depth", "1"]);
    let extra: Vec<&String> = direct.iter().filter(|d| !allowed.contains(&d.as_str())).collect();
    assert!(extra.is_empty(), "{package} may depend on {allowed:?} only, not {extra:?}");
}

#[test]
fn the_core_knows_nothing_of_runtime_transport_plotting_or_cli() {
    assert_none_of(
        "adaspace-core",
        &[],
        &["tokio", "tonic", "prost", "hyper", "plotters", "clap", "tempfile"],
    );
}

#[test]
fn the_server_without_plot_links_no_plotting_or_font_library() {
    assert_none_of(
        "adaspace",
        &["--no-default-features"],
        &["plotters", "yeslogic-fontconfig", "freetype", "font-kit", "ab_glyph", "dejavu"],
    );
}

#[test]
fn no_build_of_the_workspace_needs_a_system_font_library() {
    // The default features of every member: fontconfig and freetype need system
    // libraries and pkg-config, which a bare machine does not have.
    for package in ["adaspace", "adaspace-agent", "adaspace-lab"] {
        assert_none_of(package, &[], &["yeslogic-fontconfig", "freetype", "font-kit"]);
    }
}

#[test]
fn the_agent_links_neither_its_lab_nor_a_plotting_or_statistics_crate() {
    // The lab depends on the agent, never the reverse: whoever uses the agent as a
    // library gets the simulators and the learner, not the experiments' figures.
    for extra in [&[][..], &["--no-default-features"]] {
        assert_none_of("adaspace-agent", extra, &["adaspace-lab", "plotters", "statrs"]);
    }
    // The agent itself writes no JSON (serde_json still arrives through candle's
    // safetensors, which the checkpoints need).
    let direct = normal_dependencies("adaspace-agent", &["--depth", "1"]);
    assert!(!direct.iter().any(|d| d == "serde_json"), "{direct:?}");
    // The lab does reach the agent (the check above would pass on a renamed package).
    let lab = normal_dependencies("adaspace-lab", &[]);
    assert!(lab.iter().any(|d| d == "adaspace-agent"), "{lab:?}");
}

#[test]
fn the_embedded_python_mode_links_the_core_not_the_server() {
    // It runs inside the agent's process: the server crate would bring tokio, tonic and
    // a gRPC stack into every Python training loop.
    let deps = normal_dependencies("adaspace-embedded", &[]);
    assert!(
        !deps.iter().any(|d| d == "adaspace" || d == "adaspace-server"),
        "adaspace-embedded must not depend on the server crate"
    );
    assert_none_of(
        "adaspace-embedded",
        &[],
        &["adaspace-proto", "tokio", "tonic", "prost", "hyper", "plotters"],
    );
}

#[test]
fn the_session_file_crate_is_the_format_alone() {
    // The server and the embedded mode both link it: a runtime, a transport or a log
    // framework here would reach every Python training loop. Its direct dependencies are
    // an allow-list, and its whole closure is checked like the core's.
    assert_direct_only(
        "adaspace-store",
        &["adaspace-store", "adaspace-core", "postcard", "serde", "thiserror"],
    );
    let deps = normal_dependencies("adaspace-store", &[]);
    assert!(!deps.iter().any(|d| d == "adaspace"), "adaspace-store must not depend on the server");
    assert_none_of(
        "adaspace-store",
        &[],
        &[
            "adaspace-proto",
            "tokio",
            "tonic",
            "prost",
            "hyper",
            "plotters",
            "clap",
            "tracing-subscriber",
        ],
    );
}

#[test]
fn the_session_engine_has_no_runtime_transport_metrics_logging_or_cli() {
    // The server's tokio worker and the embedded mode's plain thread both run it: what
    // it links, every Python training loop links. Its direct dependencies are an
    // allow-list; the runtime, the transport, the metrics, the log subscriber and the
    // CLI stay with the hosts.
    assert_direct_only(
        "adaspace-session",
        &["adaspace-session", "adaspace-core", "adaspace-store", "arc-swap", "rand", "thiserror"],
    );
    assert_none_of(
        "adaspace-session",
        &[],
        // `tracing` itself arrives through kiddo, as a facade; no subscriber does.
        &[
            "adaspace-proto",
            "tokio",
            "tonic",
            "prost",
            "hyper",
            "metrics",
            "clap",
            "tracing-subscriber",
        ],
    );
    // Both hosts run it (the check above would pass on a renamed package).
    for host in ["adaspace-server", "adaspace-embedded"] {
        let deps = normal_dependencies(host, &["--depth", "1"]);
        assert!(deps.iter().any(|d| d == "adaspace-session"), "{host}: {deps:?}");
    }
}
