//! The session's rhythm with and without refinement, through the real session engine
//! (state, buffer, adapter, swap rule; a host without a file): on each benchmark set of
//! `benches/data`, a session of the README's k records batches of `adapt_every`
//! (10 000) samples from `train.csv` and adapts after each (one tree update, the
//! policy's default), for 10 adaptations; the served set's mean error on `test.csv` is
//! set against k-means's (`docs/measurements/kmeans-gap.csv`, Lloyd's with k-means++
//! seeds at equal k), and each adaptation's CPU time against the arm without
//! refinement.
//!
//! `cargo run --release -p adaspace-session --example refine_rhythm -- [OUT.csv]`

use std::{collections::HashMap, fmt::Write as _, fs, time::Instant};

use adaspace_core::{samples::parse_csv, Bounds, ErrorFn, Limits, PointSet, Tree};
use adaspace_session::{AdaptError, Adapter, Host, SessionState};
use adaspace_store::{Counters, Policy, PolicyMode, SessionRecord, SessionSpec};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../benches/data");
const KMEANS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/measurements/kmeans-gap.csv");
const SETS: [(&str, usize, usize); 5] = [
    ("1d-bimodal", 1, 127),
    ("2d-lobe", 2, 341),
    ("2d-ring", 2, 341),
    ("3d-two-lobes", 3, 585),
    ("4d-product", 4, 4369),
];
const ROUNDS: usize = 10;
const BATCH: usize = 10_000;
const ARMS: [u32; 4] = [0, 1, 2, 4];
/// Rounds after which the served set's test error is reported.
const REPORTED: [usize; 3] = [1, 3, 10];

struct NoFile;

impl Host for NoFile {
    type Error = AdaptError;

    fn save(&mut self, _rec: &SessionRecord) -> Result<(), AdaptError> {
        Ok(())
    }
}

/// This thread's CPU time in seconds (wall time where the kernel does not expose it).
fn cpu_seconds(wall: Instant) -> f64 {
    fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .map_or_else(|| wall.elapsed().as_secs_f64(), |ns| ns as f64 * 1e-9)
}

/// k-means's test error per set, from the committed measurement.
fn kmeans() -> HashMap<String, f64> {
    let text = fs::read_to_string(KMEANS).expect("docs/measurements/kmeans-gap.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "kmeans_test_me").unwrap();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].to_owned(), f[col].parse().unwrap())
        })
        .collect()
}

struct Arm {
    test_me: Vec<f64>,
    cpu_per_adaptation: f64,
    swaps: u64,
}

fn run_arm(dims: usize, k: usize, steps: u32, train: &[f64], test: &[f64]) -> Arm {
    let limits = Limits::default();
    let spec = SessionSpec {
        bounds: Bounds::unit(dims, &limits).unwrap(),
        size: k,
        error_fn: ErrorFn::Direct,
        max_depth: 24,
        name: String::new(),
        idle_ttl_secs: 0,
    };
    let policy = Policy { mode: PolicyMode::Manual, refine_steps: steps, ..Policy::default() };
    let tree = Tree::with_rules(spec.tree_config(), policy.rules, &limits).unwrap();
    let set = PointSet::from_tree(&tree, &spec.bounds, 1);
    let s = SessionState::new("r".into(), 0, spec, policy, set, &Counters::default(), 1 << 20);
    let mut adapter = Adapter::new(tree);
    let rows = train.len() / dims;
    let mut test_me = Vec::new();
    let mut cpu = 0.0;
    for round in 0..ROUNDS {
        // Batches walk through train.csv, wrapping around.
        let batch: Vec<f64> = (0..BATCH)
            .flat_map(|i| {
                let r = (round * BATCH + i) % rows;
                train[r * dims..(r + 1) * dims].iter().copied()
            })
            .collect();
        s.record(&batch, 0);
        let wall = Instant::now();
        let start = cpu_seconds(wall);
        adapter.adapt(&s, None, &mut NoFile).unwrap();
        cpu += cpu_seconds(wall) - start;
        if REPORTED.contains(&(round + 1)) {
            test_me.push(s.current_arc().mean_error(test, ErrorFn::Direct));
        }
    }
    Arm { test_me, cpu_per_adaptation: cpu / ROUNDS as f64, swaps: s.counters().swaps }
}

fn main() {
    let out = std::env::args().nth(1);
    let kmeans = kmeans();
    let mut csv = String::from(
        "set,dims,k,refine_steps,kmeans_test_me,test_me_1,test_me_3,test_me_10,ratio_1,ratio_3,\
         ratio_10,swaps,cpu_per_adaptation_s,cpu_ratio\n",
    );
    println!("| set | k | refine steps | served / k-means after 1, 3, 10 adaptations | swaps | CPU per adaptation | vs no refinement |");
    println!("|---|---|---|---|---|---|---|");
    for (set, dims, k) in SETS {
        let read = |file: &str| {
            let text = fs::read_to_string(format!("{DATA}/{set}/{file}")).expect("bench data");
            parse_csv(&text, dims).expect("valid csv")
        };
        let (train, test) = (read("train.csv"), read("test.csv"));
        let km = kmeans[set];
        let mut base_cpu = None;
        for steps in ARMS {
            let arm = run_arm(dims, k, steps, &train, &test);
            let base = *base_cpu.get_or_insert(arm.cpu_per_adaptation);
            let ratio: Vec<f64> = arm.test_me.iter().map(|m| m / km).collect();
            let cpu_ratio = arm.cpu_per_adaptation / base;
            writeln!(
                csv,
                "{set},{dims},{k},{steps},{km:.7},{:.7},{:.7},{:.7},{:.4},{:.4},{:.4},{},{:.5},{cpu_ratio:.3}",
                arm.test_me[0], arm.test_me[1], arm.test_me[2], ratio[0], ratio[1], ratio[2],
                arm.swaps, arm.cpu_per_adaptation,
            )
            .unwrap();
            println!(
                "| {set} | {k} | {steps} | {:.3} / {:.3} / **{:.3}** | {} | {:.1} ms | {cpu_ratio:.2}× |",
                ratio[0],
                ratio[1],
                ratio[2],
                arm.swaps,
                arm.cpu_per_adaptation * 1e3,
            );
        }
    }
    match out {
        Some(path) => fs::write(path, csv).expect("output file"),
        None => eprint!("{csv}"),
    }
}
