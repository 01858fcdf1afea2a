//! The drift benchmark: how well a session's served set follows a moving actor under
//! each adaptation arm (a fixed interval, the schedule, each with and without decayed
//! statistics), and how often it adapts on a stream that does not move. The streams are
//! synthetic 2-D ones (a Gaussian drifting at three speeds, a mixture whose weights
//! shift, a stationary Gaussian) and a recorded one: a TD3 actor's actions on
//! Hopper-v5, replayed in order (`benches/data/hopper-td3-actions/`).
//!
//! It drives the real session engine synchronously: `SessionState` answers every batch
//! (K-NN, the recent-distance window) and records it, and the `Adapter` runs the auto
//! trigger after each batch, exactly as a host's worker does between batches. The
//! error is prequential: each proto-action's squared distance to its nearest action in
//! the set serving when it arrives, before any adaptation has seen it (held out by
//! construction), averaged over the stream. Deterministic for a seed: the buffer is
//! large enough never to sample a reservoir.
//!
//! ```text
//! cargo run --release -p adaspace-session --example drift -- \
//!     --seeds 5 --samples 400000 --out docs/measurements/drift.csv
//! cargo run --release -p adaspace-session --example drift -- --table docs/measurements/drift.csv
//! ```
//! The second form prints the table from a CSV alone.

use std::{fmt::Write as _, fs, time::Duration};

use adaspace_core::{Bounds, ErrorFn, HalfLife, Limits, PointSet, Scratch, Tree};
use adaspace_session::{AdaptError, Adapter, Host, ScheduleDecision, SessionState};
use adaspace_store::{Counters, Policy, PolicyMode, SessionRecord, SessionSpec};
use rand::{rngs::SmallRng, Rng, SeedableRng};

/// Samples between adaptations at a fixed interval: the server's default.
const ADAPT_EVERY: u64 = 10_000;
/// The scheduled arms check every quarter of that.
const MIN_INTERVAL: u64 = 2_500;
/// The decayed arms' half-life: one fixed interval.
const HALF_LIFE: f64 = 10_000.0;
/// Proto-actions per batch, answered and recorded together.
const BATCH: usize = 500;
/// K of every query (for the reach window).
const K: usize = 16;
/// 2-D, k = 341 (the full tree of 5 levels).
const SIZE: usize = 341;

/// `fixed_min`: the fixed interval at the schedule's minimum, for telling better
/// timing from more adaptations.
/// `scheduled_decay_short`: decayed with a half-life of one check (`MIN_INTERVAL`).
const ARMS: [&str; 6] =
    ["fixed", "fixed_decay", "scheduled", "scheduled_decay", "scheduled_decay_short", "fixed_min"];
const STREAMS: [&str; 6] =
    ["gauss_slow", "gauss_medium", "gauss_fast", "mixture_shift", "stationary", "hopper_td3"];
/// The recorded stream: a TD3 actor's actions on Hopper-v5 (3-D, little-endian f32 rows
/// in [-1, 1]; `benches/data/hopper-td3-actions/README.md`), replayed in order.
const HOPPER_ACTIONS: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../benches/data/hopper-td3-actions/actions.f32");
/// The recorded stream's dims and k: the full tree of 4 levels in 3-D.
const HOPPER_DIMS: usize = 3;
const HOPPER_SIZE: usize = 585;

struct NoFile {
    /// Thread CPU time spent in the adapter.
    cpu: Duration,
    skipped: u64,
    /// Adaptations by the schedule's reason, in [`ScheduleDecision::ALL`]'s order.
    reasons: [u64; ScheduleDecision::ALL.len()],
}

impl Host for NoFile {
    type Error = AdaptError;

    fn save(&mut self, _rec: &SessionRecord) -> Result<(), AdaptError> {
        Ok(())
    }

    fn decided(&mut self, decision: ScheduleDecision) {
        self.skipped += u64::from(decision == ScheduleDecision::Stable);
        if let Some(i) = ScheduleDecision::ALL.iter().position(|&d| d == decision) {
            self.reasons[i] += 1;
        }
    }
}

/// This thread's CPU time (Linux's schedstat: nanoseconds on a CPU).
fn thread_cpu() -> Duration {
    let stat = fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    let ns = stat.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or(0);
    Duration::from_nanos(ns)
}

/// Every arm serves lattice sets (`refine_steps` 0): the benchmark measures when to
/// adapt, and `drift.csv` was measured before sessions refined by default.
fn policy(arm: &str) -> Policy {
    let lattice = Policy { refine_steps: 0, ..Policy::default() };
    let half_life = if arm.ends_with("_decay_short") { MIN_INTERVAL as f64 } else { HALF_LIFE };
    let decay = arm.contains("_decay").then(|| HalfLife::new(half_life).unwrap());
    if arm.starts_with("scheduled") {
        let (min_interval, max_interval) = Policy::check_schedule(MIN_INTERVAL, 0).unwrap();
        Policy { mode: PolicyMode::Scheduled, min_interval, max_interval, decay, ..lattice }
    } else {
        let adapt_every = if arm == "fixed_min" { MIN_INTERVAL } else { ADAPT_EVERY };
        Policy { mode: PolicyMode::Auto, adapt_every, decay, ..lattice }
    }
}

fn normal(rng: &mut SmallRng) -> f64 {
    let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Sample `i` of `total` of a stream, in the unit square.
fn sample(stream: &str, rng: &mut SmallRng, i: usize, total: usize) -> [f64; 2] {
    let t = i as f64 / total as f64;
    let (centre, sd) = match stream {
        "stationary" => ([0.35, 0.6], 0.06),
        "mixture_shift" => {
            // Three fixed components whose weights rotate twice over the stream.
            let centres = [[0.25, 0.25], [0.75, 0.3], [0.5, 0.78]];
            let w: Vec<f64> = (0..3)
                .map(|c| {
                    let phase = std::f64::consts::TAU * (2.0 * t + c as f64 / 3.0);
                    (1.0 + phase.cos()).powi(2) + 0.05
                })
                .collect();
            let mut u = rng.random::<f64>() * w.iter().sum::<f64>();
            let mut pick = 2;
            for (c, &wc) in w.iter().enumerate() {
                if u < wc {
                    pick = c;
                    break;
                }
                u -= wc;
            }
            (centres[pick], 0.06)
        }
        gauss => {
            // The mean goes round a circle of radius 0.25 this many times.
            let turns = match gauss {
                "gauss_slow" => 0.25,
                "gauss_medium" => 1.0,
                _ => 4.0,
            };
            let a = std::f64::consts::TAU * turns * t;
            ([0.5 + 0.25 * a.cos(), 0.5 + 0.25 * a.sin()], 0.06)
        }
    };
    [(centre[0] + sd * normal(rng)).clamp(0.0, 1.0), (centre[1] + sd * normal(rng)).clamp(0.0, 1.0)]
}

/// The recorded actor's actions mapped to the unit cube as a session maps its box
/// [-1, 1]^3: `(a + 1) / 2`.
fn hopper_rows() -> Vec<f64> {
    let bytes = fs::read(HOPPER_ACTIONS).expect("the recorded actions (benches/data)");
    assert_eq!(bytes.len() % (4 * HOPPER_DIMS), 0, "whole rows of 3 f32");
    bytes
        .chunks_exact(4)
        .map(|b| (f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])) + 1.0) / 2.0)
        .map(|u| u.clamp(0.0, 1.0))
        .collect()
}

struct Row {
    stream: &'static str,
    arm: &'static str,
    seed: u64,
    samples: usize,
    mean_error: f64,
    late_mean_error: f64,
    adaptations: u64,
    late_adaptations: u64,
    swaps: u64,
    skipped_checks: u64,
    adapter_cpu_s: f64,
    /// The adaptations by reason: `reason:count` pairs joined by `;` (those that ran).
    reasons: String,
}

const HEADER: &str = "stream,arm,seed,samples,mean_error,late_mean_error,adaptations,\
late_adaptations,swaps,skipped_checks,adapter_cpu_s,reasons";

fn run(stream: &'static str, arm: &'static str, seed: u64, total: usize, recorded: &[f64]) -> Row {
    let limits = Limits::default();
    let (dims, size, total) = if stream == "hopper_td3" {
        (HOPPER_DIMS, HOPPER_SIZE, recorded.len() / HOPPER_DIMS)
    } else {
        (2, SIZE, total)
    };
    let spec = SessionSpec {
        bounds: Bounds::new(vec![0.0; dims], vec![1.0; dims], &limits).unwrap(),
        size,
        error_fn: ErrorFn::Square,
        max_depth: 16,
        name: String::new(),
        idle_ttl_secs: 0,
    };
    let policy = policy(arm);
    let tree = Tree::with_rules(spec.tree_config(), policy.rules, &limits).unwrap();
    let set = PointSet::from_tree(&tree, &spec.bounds, 1);
    // Twice the stream: no shard of the buffer ever samples a reservoir.
    let s = SessionState::new(stream.into(), 0, spec, policy, set, &Counters::default(), 2 * total);
    let mut adapter = Adapter::new(tree);
    let mut host =
        NoFile { cpu: Duration::ZERO, skipped: 0, reasons: [0; ScheduleDecision::ALL.len()] };
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut scratch = Scratch::default();
    let late_from = total / 4;
    let (mut sum, mut late_sum, mut late_adaptations) = (0.0, 0.0, 0);
    let mut rows = Vec::with_capacity(BATCH * 2);
    for (b, start) in (0..total).step_by(BATCH).enumerate() {
        rows.clear();
        let end = (start + BATCH).min(total);
        if stream == "hopper_td3" {
            rows.extend_from_slice(&recorded[start * dims..end * dims]);
        } else {
            for i in start..end {
                rows.extend_from_slice(&sample(stream, &mut rng, i, total));
            }
        }
        let set = s.current_arc();
        let answer = s.answer(&set, &rows, K, &mut scratch);
        for (r, i) in (start..end).enumerate() {
            let d = f64::from(answer.distances[r * K]);
            sum += d * d;
            if i >= late_from {
                late_sum += d * d;
            }
        }
        s.record(&rows, b);
        let before = thread_cpu();
        let adapted = adapter.adapt_due(&s, &mut host).unwrap().is_some();
        host.cpu += thread_cpu() - before;
        if adapted && start >= late_from {
            late_adaptations += 1;
        }
    }
    let c = s.counters();
    let reasons = ScheduleDecision::ALL
        .iter()
        .zip(host.reasons)
        .filter(|(d, n)| d.adapts() && *n > 0)
        .map(|(d, n)| format!("{}:{n}", d.as_str()))
        .collect::<Vec<_>>()
        .join(";");
    Row {
        stream,
        arm,
        seed,
        samples: total,
        mean_error: sum / total as f64,
        late_mean_error: late_sum / (total - late_from) as f64,
        adaptations: c.adaptations,
        late_adaptations,
        swaps: c.swaps,
        skipped_checks: host.skipped,
        adapter_cpu_s: host.cpu.as_secs_f64(),
        reasons,
    }
}

fn csv_line(r: &Row) -> String {
    format!(
        "{},{},{},{},{:.9},{:.9},{},{},{},{},{:.4},{}",
        r.stream,
        r.arm,
        r.seed,
        r.samples,
        r.mean_error,
        r.late_mean_error,
        r.adaptations,
        r.late_adaptations,
        r.swaps,
        r.skipped_checks,
        r.adapter_cpu_s,
        r.reasons
    )
}

fn parse(line: &str) -> Row {
    let f: Vec<&str> = line.split(',').collect();
    let leak = |s: &str| -> &'static str {
        ARMS.iter().chain(STREAMS.iter()).find(|&&a| a == s).copied().expect("a known name")
    };
    Row {
        stream: leak(f[0]),
        arm: leak(f[1]),
        seed: f[2].parse().unwrap(),
        samples: f[3].parse().unwrap(),
        mean_error: f[4].parse().unwrap(),
        late_mean_error: f[5].parse().unwrap(),
        adaptations: f[6].parse().unwrap(),
        late_adaptations: f[7].parse().unwrap(),
        swaps: f[8].parse().unwrap(),
        skipped_checks: f[9].parse().unwrap(),
        adapter_cpu_s: f[10].parse().unwrap(),
        reasons: f.get(11).copied().unwrap_or_default().to_owned(),
    }
}

/// The table: per stream and arm, means over the seeds, and the error relative to the
/// fixed interval's on the same stream.
fn table(rows: &[Row]) -> String {
    let mut out = String::new();
    out.push_str(
        "| stream | arm | mean error | vs fixed | 95% CI | adaptations | after the first quarter | swaps | skipped checks | adapter CPU s |\n",
    );
    out.push_str("|---|---|---:|---:|---|---:|---:|---:|---:|---:|\n");
    let mean =
        |v: &[&Row], f: &dyn Fn(&Row) -> f64| v.iter().map(|r| f(r)).sum::<f64>() / v.len() as f64;
    for stream in STREAMS {
        let of = |arm: &str| -> Vec<&Row> {
            rows.iter().filter(|r| r.stream == stream && r.arm == arm).collect()
        };
        let fixed = of("fixed");
        if fixed.is_empty() {
            continue;
        }
        let base = mean(&fixed, &|r| r.mean_error);
        for arm in ARMS {
            let v = of(arm);
            if v.is_empty() {
                continue;
            }
            let e = mean(&v, &|r| r.mean_error);
            // The ratio per seed (a seed draws the same stream in every arm), then its
            // mean and Student-t interval over the seeds.
            let ratios: Vec<f64> = v
                .iter()
                .filter_map(|r| {
                    let f = fixed.iter().find(|f| f.seed == r.seed)?;
                    Some(r.mean_error / f.mean_error)
                })
                .collect();
            let ci = match ratio_interval(&ratios) {
                Some((lo, hi)) => format!("[{lo:.3}, {hi:.3}]"),
                None => "n/a".into(),
            };
            let _ = writeln!(
                out,
                "| {stream} | {arm} | {:.6} | {:.3} | {ci} | {:.1} | {:.1} | {:.1} | {:.1} | {:.3} |",
                e,
                e / base,
                mean(&v, &|r| r.adaptations as f64),
                mean(&v, &|r| r.late_adaptations as f64),
                mean(&v, &|r| r.swaps as f64),
                mean(&v, &|r| r.skipped_checks as f64),
                mean(&v, &|r| r.adapter_cpu_s),
            );
        }
    }
    let seeds: std::collections::BTreeSet<u64> = rows.iter().map(|r| r.seed).collect();
    let _ = writeln!(
        out,
        "\nMeans over {} seeds ({:?}; the recorded stream is one run: it is the same for every seed). \
         95% CI: Student-t over the seeds' paired ratios to `fixed`.",
        seeds.len(),
        seeds
    );
    out
}

/// The 95% Student-t interval of the mean of `v` (`None` below 2 values).
fn ratio_interval(v: &[f64]) -> Option<(f64, f64)> {
    // Two-sided 97.5% quantiles of Student's t for 1..=10 degrees of freedom, then the
    // normal's for more.
    const T: [f64; 10] = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228];
    let n = v.len();
    if n < 2 {
        return None;
    }
    let m = v.iter().sum::<f64>() / n as f64;
    let sd = (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64).sqrt();
    let t = T.get(n - 2).copied().unwrap_or(1.96);
    let half = t * sd / (n as f64).sqrt();
    Some((m - half, m + half))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value =
        |name: &str| args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned();
    if let Some(path) = value("--table") {
        let text = fs::read_to_string(&path).expect("a readable CSV");
        let rows: Vec<Row> = text.lines().skip(1).filter(|l| !l.is_empty()).map(parse).collect();
        print!("{}", table(&rows));
        return;
    }
    let seeds: u64 = value("--seeds").map_or(3, |v| v.parse().expect("--seeds N"));
    let total: usize = value("--samples").map_or(400_000, |v| v.parse().expect("--samples N"));
    let out = value("--out");
    // Subsets for exploring (comma-separated names); the committed CSV has them all.
    let pick = |name: &str, all: &[&'static str]| -> Vec<&'static str> {
        match value(name) {
            None => all.to_vec(),
            Some(list) => {
                let v: Vec<&'static str> =
                    all.iter().copied().filter(|a| list.split(',').any(|l| l == *a)).collect();
                assert!(!v.is_empty(), "{name}: none of {all:?}");
                v
            }
        }
    };
    let (streams, arms) = (pick("--streams", &STREAMS), pick("--arms", &ARMS));
    let recorded = if streams.contains(&"hopper_td3") { hopper_rows() } else { Vec::new() };
    let mut csv = String::from(HEADER);
    csv.push('\n');
    let mut rows = Vec::new();
    for &stream in &streams {
        for &arm in &arms {
            // The recorded stream is the same for every seed, and so is its run.
            let seeds = if stream == "hopper_td3" { 1 } else { seeds };
            for seed in 0..seeds {
                let r = run(stream, arm, seed, total, &recorded);
                eprintln!("{}", csv_line(&r));
                csv.push_str(&csv_line(&r));
                csv.push('\n');
                rows.push(r);
            }
        }
    }
    if let Some(path) = out {
        fs::write(&path, &csv).expect("a writable CSV path");
    }
    print!("{}", table(&rows));
}
