//! `run_experiment` end to end on a tiny grid (1 size, 1 K ratio, 1 seed, a few hundred
//! steps, small networks) against an embedded server: checks the shape of every output
//! file, not the numbers (a few hundred steps train nothing worth comparing).

use adaspace_agent::ddpg::DdpgConfig;
use adaspace_agent::env::{EnvKind, EnvOptions};
use adaspace_lab::experiment::{results_csv_header, run_experiment, ExperimentConfig};

fn tiny(out: std::path::PathBuf, seeds: u64) -> ExperimentConfig {
    ExperimentConfig {
        policy: Default::default(),
        env: EnvKind::CartPole,
        env_options: EnvOptions::default(),
        sizes: vec![15],
        k_ratios: vec![0.2],
        seeds,
        ddpg: DdpgConfig { hidden1: 32, hidden2: 32, ..DdpgConfig::default() },
        train_steps: 300,
        warmup_steps: 100,
        train_every: 2,
        batch_size: 32,
        train_eval_every: 0,
        train_size: None,
        adaptive_neighbours: Default::default(),
        coverage: 0.0,
        checkpoints: Vec::new(),
        eval_steps: 200,
        adapt_every: 50,
        scheduled: false,
        server: None,
        out,
        progress: false,
    }
}

#[test]
fn tiny_experiment_writes_tables_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = run_experiment(&tiny(dir.path().to_path_buf(), 1)).unwrap();
    assert_eq!(out.runs.len(), 1);

    // results.csv: the header and one row per (size, K ratio), CIs n/a with one seed.
    let csv = std::fs::read_to_string(dir.path().join("results.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 2, "{csv}");
    assert_eq!(lines[0], results_csv_header());
    let header: Vec<&str> = lines[0].split(',').collect();
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(row.len(), header.len());
    assert_eq!(&row[..2], &["cartpole", "15"]);
    for (h, v) in header.iter().zip(&row) {
        if h.ends_with("_ci95") {
            assert_eq!(*v, "n/a", "{h}");
        } else if !["env"].contains(h) {
            assert!(v.parse::<f64>().is_ok(), "{h} = {v}");
        }
    }

    // results.json: the same row, each metric a {mean, ci95} with ci95 null.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap())
            .unwrap();
    assert_eq!(json["reward"], "precision");
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    for m in ["uniform_reward", "adaptive_abs_theta", "abs_theta_ratio_avg", "reward_ratio_best"] {
        assert!(rows[0][m]["mean"].is_number(), "{m}: {}", rows[0][m]);
        assert!(rows[0][m]["ci95"].is_null(), "{m}");
    }
    // Adapting every 50 of 200 steps: before steps 50, 100 and 150.
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 1);
    assert_eq!(runs[0]["adaptive"]["adaptation_steps"], serde_json::json!([50, 100, 150]));

    // runs.csv one row per seed; episodes.csv covers both evaluations' 200 steps each.
    let runs_csv = std::fs::read_to_string(dir.path().join("runs.csv")).unwrap();
    assert_eq!(runs_csv.lines().count(), 2);
    assert!(runs_csv.lines().nth(1).unwrap().ends_with(",50;100;150"));
    let episodes = std::fs::read_to_string(dir.path().join("episodes.csv")).unwrap();
    for set in ["uniform", "adaptive"] {
        let steps: usize = episodes
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| f[3] == set)
            .map(|f| f[6].parse::<usize>().unwrap())
            .sum();
        assert_eq!(steps, 200, "{set}");
    }

    for name in
        ["reward_s15_k0.2_seed0.png", "distribution_s15_k0.2_seed0.png", "ratio_vs_size.png"]
    {
        let bytes = std::fs::read(dir.path().join("figures").join(name)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "{name}");
    }
    let svg = std::fs::read_to_string(dir.path().join("figures/ratio_vs_size.svg")).unwrap();
    assert!(svg.contains("<svg"));
}

#[test]
fn two_seeds_give_confidence_intervals() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(dir.path().to_path_buf(), 2);
    cfg.train_steps = 250;
    // Also the best-checkpoint path: a greedy evaluation after 100 training steps.
    cfg.train_eval_every = 100;
    cfg.eval_steps = 100;
    let out = run_experiment(&cfg).unwrap();
    assert_eq!(out.runs.len(), 2);
    assert_eq!(out.cells.len(), 1);
    let (_, ci) = out.cells[0].get("uniform_abs_theta").unwrap();
    assert!(ci.is_some_and(f64::is_finite));
    let csv = std::fs::read_to_string(dir.path().join("results.csv")).unwrap();
    assert!(!csv.contains("n/a"), "{csv}");
}

#[test]
fn a_shared_agent_per_seed_is_saved_and_compared_with_an_eightfold_uniform_set() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(dir.path().to_path_buf(), 2);
    cfg.sizes = vec![15, 127];
    cfg.train_size = Some(31);
    cfg.train_steps = 250;
    cfg.eval_steps = 100;
    let out = run_experiment(&cfg).unwrap();
    assert_eq!(out.runs.len(), 4);
    for seed in 0..2 {
        assert!(dir.path().join(format!("agents/seed{seed}.safetensors")).exists());
        // One agent per seed: its cells share the training run.
        let secs: Vec<f64> =
            out.runs.iter().filter(|r| r.seed == seed).map(|r| r.train_seconds).collect();
        assert!(secs.windows(2).all(|w| w[0] == w[1]), "{secs:?}");
    }
    // 127 points ≥ 8 × 15: one comparison row, over both seeds.
    let csv = std::fs::read_to_string(dir.path().join("size_comparison.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 2, "{csv}");
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(&row[..6], &["0.2", "15", "15", "127", "127", "2"]);
    assert!(row[6].parse::<f64>().unwrap() > 0.0);
    // The final adaptive set and every proto-action are kept per run.
    let r = &out.runs[0];
    assert!(!r.final_set.is_empty() && r.final_set.len() <= r.points);
    assert_eq!(r.adaptive.protos.len(), 100);

    // The saved agents evaluate again as checkpoints, identically: same networks, same
    // episode seeds, same sets.
    let again = tempfile::tempdir().unwrap();
    let mut cfg2 = tiny(again.path().to_path_buf(), 2);
    cfg2.sizes = vec![15, 127];
    cfg2.eval_steps = 100;
    cfg2.checkpoints =
        (0..2).map(|s| dir.path().join(format!("agents/seed{s}.safetensors"))).collect();
    let out2 = run_experiment(&cfg2).unwrap();
    for (a, b) in out.runs.iter().zip(&out2.runs) {
        assert_eq!((a.size, a.seed), (b.size, b.seed));
        assert_eq!(a.uniform.tilts, b.uniform.tilts);
    }
}

#[test]
fn uniform_reach_gives_the_adaptive_critic_at_least_the_k_nearest() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(dir.path().to_path_buf(), 1);
    cfg.adaptive_neighbours = adaspace_lab::experiment::NeighbourRule::UniformReach;
    cfg.coverage = 0.2;
    let out = run_experiment(&cfg).unwrap();
    // Before the first adaptation both sets are the uniform one, where the reach adds
    // nothing: in 1-D with K = 3, a proto-action between grid points has at most its 2
    // nearest within the distance from a grid point to its 3rd nearest.
    let r = &out.runs[0];
    let first = r.adaptive.adaptations[0].step;
    assert_eq!(r.uniform.tilts[..first], r.adaptive.tilts[..first]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap())
            .unwrap();
    assert_eq!(json["config"]["adaptive_neighbours"], "uniform-reach");
    assert_eq!(json["config"]["coverage"], 0.2);
    // 50 agent samples per adaptation, and with coverage 0.2 about 12 more.
    let samples = json["runs"][0]["adaptive"]["adaptations"][0]["samples"].as_u64().unwrap();
    assert!((55..=75).contains(&samples), "{samples}");
}

#[test]
fn rejects_a_grid_that_cannot_adapt_or_is_empty() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = tiny(dir.path().to_path_buf(), 1);
    cfg.adapt_every = cfg.eval_steps;
    assert!(run_experiment(&cfg).is_err());
    let mut cfg = tiny(dir.path().to_path_buf(), 0);
    assert!(run_experiment(&cfg).is_err());
    let mut bad = tiny(dir.path().to_path_buf(), 1);
    bad.coverage = 0.95;
    let err = run_experiment(&bad).unwrap_err().to_string();
    assert!(err.contains("coverage must be in [0, 0.9], got 0.95"), "{err}");
    // Each checkpoint is one seed: two files for one seed is refused before any work.
    let mut bad = tiny(dir.path().to_path_buf(), 1);
    bad.checkpoints = vec!["a.safetensors".into(), "b.safetensors".into()];
    let err = run_experiment(&bad).unwrap_err().to_string();
    assert!(err.contains("2 checkpoints for 1 seeds"), "{err}");
    cfg.seeds = 1;
    cfg.k_ratios = vec![0.0];
    assert!(run_experiment(&cfg).is_err());
}

#[test]
fn a_scheduled_adaptive_evaluation_notes_the_steps_its_session_swapped_at() {
    let dir = tempfile::tempdir().unwrap();
    // Checks every 100 proto-actions (400 / 4): the first has no baseline and adapts.
    let cfg = ExperimentConfig {
        eval_steps: 1_000,
        adapt_every: 400,
        scheduled: true,
        ..tiny(dir.path().to_path_buf(), 1)
    };
    let out = run_experiment(&cfg).unwrap();
    let steps = out.runs[0].adaptive.adaptations.iter().map(|a| a.step).collect::<Vec<_>>();
    // The session adapts on its own worker: a swap shows from the step after its
    // version moved, at the earliest after the first check's 100 proto-actions.
    assert!(!steps.is_empty(), "no swap in 1 000 scheduled steps");
    assert!(steps[0] >= 100, "{steps:?}");
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap())
            .unwrap();
    assert_eq!(json["config"]["scheduled"], true);
}
