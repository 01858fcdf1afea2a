//! How far adapted sets are from k-means at equal k, with and without the refinement
//! (`adaspace_core::refine`), and what the refinement costs against the driver run.
//!
//! For each benchmark set of `benches/data` (trained on `train.csv`, measured on
//! `test.csv`, direct error): the adapted tree (the driver, 10 iterations, default
//! held-out fraction, as `scripts/quality-table`), the refined set on the same split
//! ([`RefineOptions::default`]), and Lloyd's k-means with k-means++ seeding, several
//! seeded restarts, on all of `train.csv` (the reference's protocol), the best restart
//! by training error. A second arm runs a session's rhythm: adaptations of one driver
//! update each (the policy's default), each followed by a short refinement started
//! from the serving set ([`refine_from`]).
//!
//! CPU time is the thread's own (`/proc/thread-self/schedstat`), per call over calls
//! filling a quarter second, the median of interleaved repetitions: the ratios, not the
//! absolute times, are what holds on a loaded machine. `cost` is (driver + refinement)
//! over the driver, the 10-iteration driver for the first arm and one update for the
//! session's.
//!
//! `cargo run --release -p adaspace-core --example kmeans_gap -- [OUT.csv] [--steps N] [--write-sets]`
//!
//! `--steps N` sets [`RefineOptions::max_steps`] (default 8).
//!
//! `--write-sets` first writes the generated sets (`2d-ring`, `3d-two-lobes`, fixed
//! seeds) into `benches/data`.

use std::{fmt::Write as _, fs, time::Instant};

use adaspace_core::{
    adapt_with,
    refine::{adapt_refined, refine, refine_from, RefineOptions},
    samples::{parse_csv, to_csv},
    AdaptOptions, Bounds, ErrorFn, Limits, PointSet, Scratch, Tree, TreeConfig,
};
use rand::{rngs::StdRng, Rng, SeedableRng};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../benches/data");

/// The sets and their k: the committed ones at the README's k, the generated ones at
/// full-tree sizes.
const SETS: [(&str, usize, usize); 5] = [
    ("1d-bimodal", 1, 127),
    ("2d-lobe", 2, 341),
    ("2d-ring", 2, 341),
    ("3d-two-lobes", 3, 585),
    ("4d-product", 4, 4369),
];

const KMEANS_RESTARTS: u64 = 3;
/// The session arm: adaptations of one update each, refinement steps per adaptation.
const SESSION_ROUNDS: u32 = 10;
const SESSION_STEPS: u32 = 2;
const KMEANS_MAX_ITERATIONS: u32 = 100;

fn normal(rng: &mut StdRng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A ring of radius 0.3 about the centre, radial spread 0.03.
fn ring(count: usize, seed: u64) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(2 * count);
    for _ in 0..count {
        let angle = rng.random::<f64>() * std::f64::consts::TAU;
        let r = 0.3 + 0.03 * normal(&mut rng);
        out.push((0.5 + r * angle.cos()).clamp(0.0, 1.0));
        out.push((0.5 + r * angle.sin()).clamp(0.0, 1.0));
    }
    out
}

/// Two Gaussian lobes of unequal weight and spread.
fn two_lobes(count: usize, seed: u64) -> Vec<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(3 * count);
    for _ in 0..count {
        let (centre, sd) = if rng.random::<f64>() < 0.6 {
            ([0.3, 0.3, 0.35], 0.06)
        } else {
            ([0.7, 0.65, 0.6], 0.09)
        };
        for c in centre {
            out.push((c + sd * normal(&mut rng)).clamp(0.0, 1.0));
        }
    }
    out
}

fn write_sets() {
    for (name, dims, gen) in
        [("2d-ring", 2, ring as fn(usize, u64) -> Vec<f64>), ("3d-two-lobes", 3, two_lobes)]
    {
        let dir = format!("{DATA}/{name}");
        fs::create_dir_all(&dir).expect("data directory");
        fs::write(format!("{dir}/train.csv"), to_csv(&gen(20_000, 1), dims)).unwrap();
        fs::write(format!("{dir}/test.csv"), to_csv(&gen(20_000, 2), dims)).unwrap();
    }
}

/// This thread's CPU time in seconds (falls back to wall time where the kernel does not
/// expose it).
fn cpu_seconds(wall: Instant) -> f64 {
    fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .map_or_else(|| wall.elapsed().as_secs_f64(), |ns| ns as f64 * 1e-9)
}

/// CPU seconds per call of `f`, over as many calls as fill a quarter second (the
/// kernel's CPU clock may tick in milliseconds).
fn timed(mut f: impl FnMut()) -> f64 {
    let wall = Instant::now();
    let start = cpu_seconds(wall);
    let mut calls = 0u32;
    loop {
        f();
        calls += 1;
        let spent = cpu_seconds(wall) - start;
        if spent >= 0.25 {
            return spent / f64::from(calls);
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn unit(dims: usize) -> Bounds {
    Bounds::unit(dims, &Limits::default()).unwrap()
}

/// Lloyd's k-means from k-means++ seeds; returns the centres and their training SSE.
fn kmeans(dims: usize, k: usize, train: &[f64], seed: u64) -> (Vec<f64>, f64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let count = train.len() / dims;
    let row = |i: usize| &train[i * dims..(i + 1) * dims];
    let d2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    let mut centres = row(rng.random_range(0..count)).to_vec();
    let mut nearest: Vec<f64> = (0..count).map(|i| d2(row(i), &centres[..dims])).collect();
    while centres.len() < k * dims {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut target = rng.random::<f64>() * total;
            nearest.iter().position(|&d| {
                target -= d;
                target <= 0.0
            })
        } else {
            None
        }
        .unwrap_or_else(|| rng.random_range(0..count));
        let c = row(pick).to_vec();
        for (i, n) in nearest.iter_mut().enumerate() {
            *n = n.min(d2(row(i), &c));
        }
        centres.extend_from_slice(&c);
    }
    let bounds = unit(dims);
    let mut scratch = Scratch::default();
    let mut owner = vec![u32::MAX; count];
    let mut sse = f64::INFINITY;
    for _ in 0..KMEANS_MAX_ITERATIONS {
        let set = PointSet::from_keyed_points(
            dims,
            centres.clone(),
            (0..k as u64).collect(),
            vec![0; k],
            &bounds,
            0,
        );
        let mut changed = false;
        sse = 0.0;
        for (i, o) in owner.iter_mut().enumerate() {
            let n = set.nearest(row(i), 1, &mut scratch)[0];
            let key = set.keys()[n.index as usize] as u32;
            changed |= key != *o;
            *o = key;
            sse += n.dist2;
        }
        if !changed {
            break;
        }
        let mut sums = vec![0.0; k * dims];
        let mut counts = vec![0usize; k];
        for (i, &o) in owner.iter().enumerate() {
            counts[o as usize] += 1;
            for (s, x) in sums[o as usize * dims..].iter_mut().zip(row(i)) {
                *s += x;
            }
        }
        for j in 0..k {
            if counts[j] > 0 {
                for a in 0..dims {
                    centres[j * dims + a] = sums[j * dims + a] / counts[j] as f64;
                }
            }
        }
    }
    (centres, sse)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--write-sets") {
        write_sets();
    }
    let steps = args.iter().position(|a| a == "--steps").map(|i| {
        args.get(i + 1).and_then(|v| v.parse::<u32>().ok()).expect("--steps takes a count")
    });
    let out = args
        .iter()
        .enumerate()
        .find(|(i, a)| !a.starts_with("--") && (*i == 0 || args[i - 1] != "--steps"))
        .map(|(_, a)| a.clone());
    let limits = Limits::default();
    let options = AdaptOptions { max_iterations: 10, ..AdaptOptions::default() };
    let mut refine_options = RefineOptions::default();
    if let Some(steps) = steps {
        refine_options.max_steps = steps;
    }
    let mut csv = String::from(
        "set,dims,k,adapted_test_me,refined_test_me,kmeans_test_me,adapted_ratio,refined_ratio,\
         refine_steps,refine_best_step,points_moved,driver_cpu_s,refine_cpu_s,cost_ratio,\
         session_lattice_test_me,session_refined_test_me,session_refined_ratio,\
         one_update_cpu_s,warm_refine_cpu_s,session_cost_ratio\n",
    );
    println!(
        "| set | dims | k | adapted | refined | k-means | adapted / k-means | refined / k-means | \
         steps (kept) | cost | session: lattice / refined / k-means | session cost |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (set, dims, k) in SETS {
        let read = |file: &str| {
            let text = fs::read_to_string(format!("{DATA}/{set}/{file}"))
                .unwrap_or_else(|e| panic!("{set}/{file}: {e} (run with --write-sets)"));
            parse_csv(&text, dims).expect("valid csv")
        };
        let (train, test) = (read("train.csv"), read("test.csv"));
        let cfg = TreeConfig { dims, size: k, error_fn: ErrorFn::Direct, max_depth: 24 };
        let fresh = || Tree::new(cfg, &limits).unwrap();

        let mut tree = fresh();
        let (_, refined) = adapt_refined(&mut tree, &train, &options, &refine_options);
        assert_eq!(tree.len(), k, "{set}: the tree holds k points");
        let adapted_me = tree.mean_error(&test);
        let refined_me = refined.point_set(&unit(dims), 1).mean_error(&test, ErrorFn::Direct);

        let kmeans_me = (0..KMEANS_RESTARTS)
            .map(|seed| kmeans(dims, k, &train, seed))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(centres, _)| {
                PointSet::from_unit_points(dims, &centres, &unit(dims), 1)
                    .mean_error(&test, ErrorFn::Direct)
            })
            .unwrap();

        // A session's rhythm: one driver update per adaptation (the policy's default),
        // then a refinement of `SESSION_STEPS` steps warm-started from the serving set.
        let (held_train, held) = options.holdout.split(&train, dims);
        let one = AdaptOptions { max_iterations: 1, ..options };
        let session_options = RefineOptions { max_steps: SESSION_STEPS, ..refine_options };
        let mut session_tree = fresh();
        let mut serving: Option<PointSet> = None;
        for _ in 0..SESSION_ROUNDS {
            adapt_with(&mut session_tree, &train, &one);
            let r =
                refine_from(&session_tree, serving.as_ref(), &held_train, &held, &session_options);
            serving = Some(r.point_set(&unit(dims), 1));
        }
        let session_lattice_me = session_tree.mean_error(&test);
        let session_me = serving.expect("rounds ran").mean_error(&test, ErrorFn::Direct);

        // Interleaved repetitions of each timed part, from the same starting trees.
        let reps = 3;
        let start = fresh();
        let mut warm_tree = session_tree.clone();
        adapt_with(&mut warm_tree, &train, &one);
        let warm_set = refined.point_set(&unit(dims), 1);
        let (mut driver, mut driver1, mut refinement, mut warm) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..reps {
            driver.push(timed(|| {
                adapt_with(&mut start.clone(), &train, &options);
            }));
            refinement.push(timed(|| {
                refine(&tree, &held_train, &held, &refine_options);
            }));
            driver1.push(timed(|| {
                adapt_with(&mut session_tree.clone(), &train, &one);
            }));
            warm.push(timed(|| {
                refine_from(&warm_tree, Some(&warm_set), &held_train, &held, &session_options);
            }));
        }
        let (driver, driver1, refinement, warm) =
            (median(driver), median(driver1), median(refinement), median(warm));
        let cost = (driver + refinement) / driver;
        let cost1 = (driver1 + warm) / driver1;
        let r = &refined.report;
        eprintln!("{set}: {r:?}");
        writeln!(
            csv,
            "{set},{dims},{k},{adapted_me:.7},{refined_me:.7},{kmeans_me:.7},{:.4},{:.4},{},{},{},\
             {driver:.5},{refinement:.5},{cost:.3},{session_lattice_me:.7},{session_me:.7},{:.4},\
             {driver1:.5},{warm:.5},{cost1:.3}",
            adapted_me / kmeans_me,
            refined_me / kmeans_me,
            r.steps,
            r.best_step,
            r.moved,
            session_me / kmeans_me,
        )
        .unwrap();
        println!(
            "| {set} | {dims} | {k} | {adapted_me:.7} | **{refined_me:.7}** | {kmeans_me:.7} | \
             {:.3} | **{:.3}** | {} ({}) | {cost:.2}× | {:.3} / **{:.3}** | {cost1:.2}× |",
            adapted_me / kmeans_me,
            refined_me / kmeans_me,
            r.steps,
            r.best_step,
            session_lattice_me / kmeans_me,
            session_me / kmeans_me,
        );
    }
    match out {
        Some(path) => fs::write(&path, csv).expect("output file"),
        None => eprint!("{csv}"),
    }
}
