//! Local refinement of an adapted set: Lloyd-style steps that start from the tree's
//! points and move them off the lattice, towards the samples they serve.
//!
//! The tree's points are cell centres, so an adapted set can only approximate the
//! optimum its lattice allows; on the benchmark sets that left it 1-10% above k-means's
//! mean error at equal k. A refinement step assigns every training sample to its exact
//! nearest point, then moves each point to the minimiser of its own samples' error, one
//! majorise-minimise step at a time: for `EF(d) = d^p` with `p <= 2` the weighted mean
//! with weights `d_i^(p-2)` (Weiszfeld's step for the direct error, the centroid for the
//! square; for `p > 2` the centroid, kept only where it helps). A move is kept only if
//! it lowers its samples' error, so the training error never rises. The held-out samples pick the step to keep, and the refined set replaces
//! the tree's only if it beats it on them by more than their noise ([`compare_paired`]).
//!
//! # Why refinement and not lookahead or a freer lattice
//!
//! Lookahead over the prune and grow candidates keeps every point a cell centre, so it
//! cannot close the part of the gap that comes from the lattice itself; refinement
//! closes it at the cost of a few nearest-point passes. What that costs elsewhere:
//!
//! - **Keys.** A refined point keeps the key and level of the node it started from, so
//!   an action id names the same node across versions (nodes that survive an update
//!   keep their ids). What changes is the coordinate behind an id: a client that caches
//!   coordinates by id must refresh them with each version, as it must already for ids
//!   the update removed.
//! - **Exact K-NN.** Unchanged: [`PointSet::from_keyed_points`] builds the same exact
//!   index for any points. Refined points stay in the unit cube (every move is a convex
//!   combination of samples, which are in it, and is clamped to it besides) and stay
//!   distinct (a move onto another point is refused).
//! - **Persistence.** A session file stores the tree, and the tree alone does not give
//!   the refined points back: they depend on the samples, which a restart no longer
//!   has. A session that serves refined sets stores the points with the tree (the
//!   tree keeps adapting on the lattice; the refinement runs after each update).
//! - **The swap rule.** It compares the errors of two point sets on the same samples,
//!   and refined sets are point sets: it applies unchanged, and it must measure them
//!   through [`PointSet`] (the tree's own exact search knows only lattice points).
//! - **Cost.** Each step is one pass of exact nearest-point queries over the training
//!   and held-out samples plus one index build, about one driver iteration; the step
//!   count is bounded ([`RefineOptions::max_steps`]) and stops early once the held-out
//!   error stops falling. Measured (`examples/kmeans_gap.rs`,
//!   `docs/measurements/kmeans-gap.md`): 8 steps after the 10-iteration driver cost
//!   1.2-1.9× the driver alone; 2 steps warm-started from the serving set
//!   ([`refine_from`]) after a single update cost 1.6-2.6× that update, and over 10
//!   adaptations reach the same distance to k-means.
//!
//! # How sessions serve refined sets
//!
//! `adaspace-session`'s adapter (its `refined` module): after the driver it calls
//! [`refine_from`] with the serving set as the warm start, on the driver's split of the
//! buffered samples ([`crate::Holdout::split`]); builds the candidate with
//! [`Refined::point_set`]; applies the swap rule to that point set's held-out errors
//! against the serving set's; and the session record (format 4) stores the refined
//! coordinates by key beside the tree snapshot, restored with it (the lattice centres
//! for a record without them). The step count is the policy's `refine_steps` (at most
//! [`RefineOptions::MAX_STEPS`]). Measured in the session's rhythm:
//! `docs/measurements/session-refinement.md`.

use rustc_hash::{FxHashMap, FxHashSet};
use serde::Serialize;

use crate::{
    adapt_with, compare_paired, AdaptOptions, AdaptRun, Bounds, ErrorFn, Limits, PairedComparison,
    PointSet, Scratch, Tree,
};

/// How a refinement runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RefineOptions {
    /// Steps at most (0: no refinement).
    pub max_steps: u32,
    /// Stop once no point moved farther than this (unit-cube distance).
    pub tolerance: f64,
    /// Stop after this many steps without a lower held-out error (ignored without
    /// held-out samples).
    pub patience: u32,
}

impl RefineOptions {
    /// The most steps a session's policy or `adaspace adapt` may ask for: each is one
    /// exact nearest-point pass over the samples, about one tree update.
    pub const MAX_STEPS: u32 = 64;
}

impl Default for RefineOptions {
    /// 8 steps: on the benchmark sets the held-out error stops falling after 3-8, and
    /// the bound keeps the cost within a small multiple of the update's.
    fn default() -> Self {
        Self { max_steps: 8, tolerance: 1e-7, patience: 2 }
    }
}

/// What a refinement did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RefineReport {
    /// Steps run.
    pub steps: u32,
    /// The step whose points were kept (0: the start, when refinement was refused or
    /// did nothing).
    pub best_step: u32,
    /// Points the kept set moved off their start.
    pub moved: usize,
    /// Mean error over the training samples of the start and of the kept set.
    pub train_error_before: f64,
    pub train_error_after: f64,
    /// The same over the held-out samples (equal to the training figures without any).
    pub held_error_before: f64,
    pub held_error_after: f64,
    /// The swap test of the best step against the start on the held-out samples.
    pub comparison: Option<PairedComparison>,
}

/// A refined point set: the tree's nodes, each at its refined coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    dims: usize,
    unit: Vec<f64>,
    keys: Vec<u64>,
    levels: Vec<u8>,
    pub report: RefineReport,
}

impl Refined {
    /// Row-major unit-cube points, one per node of the tree, in the tree's node order.
    pub fn unit_points(&self) -> &[f64] {
        &self.unit
    }

    /// The node key of each point.
    pub fn keys(&self) -> &[u64] {
        &self.keys
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The action set `version` over `bounds`.
    ///
    /// # Panics
    /// If `bounds` has other dims than the points.
    pub fn point_set(&self, bounds: &Bounds, version: u64) -> PointSet {
        PointSet::from_keyed_points(
            self.dims,
            self.unit.clone(),
            self.keys.clone(),
            self.levels.clone(),
            bounds,
            version,
        )
    }
}

/// Exact nearest-point assignment and per-sample errors of `points` on `samples`.
struct Assignment {
    owner: Vec<u32>,
    dist2: Vec<f64>,
    errors: Vec<f64>,
}

fn unit_bounds(dims: usize) -> Bounds {
    let limits = Limits { max_dims: Limits::HARD_MAX_DIMS, ..Limits::default() };
    Bounds::unit(dims, &limits).expect("dims within the hard limit")
}

fn assign(
    set: &PointSet,
    samples: &[f64],
    error_fn: ErrorFn,
    scratch: &mut Scratch,
    out: &mut Assignment,
) {
    let n = set.dims();
    out.owner.clear();
    out.dist2.clear();
    out.errors.clear();
    for x in samples.chunks_exact(n) {
        let nearest = set.nearest_one_with(x, scratch);
        out.owner.push(set.keys()[nearest.index as usize] as u32);
        out.dist2.push(nearest.dist2);
        out.errors.push(error_fn.of_squared(nearest.dist2));
    }
}

fn indexed_set(dims: usize, points: &[f64], bounds: &Bounds) -> PointSet {
    let len = points.len() / dims;
    PointSet::from_keyed_points(
        dims,
        points.to_vec(),
        (0..len as u64).collect(),
        vec![0; len],
        bounds,
        0,
    )
}

/// The exponent `p` of `EF(d) = d^p`.
fn exponent(error_fn: ErrorFn) -> f64 {
    match error_fn {
        ErrorFn::Direct => 1.0,
        ErrorFn::Square => 2.0,
        ErrorFn::Sqrt => 0.5,
        ErrorFn::Power(p) => p,
    }
}

/// One move of every point that has samples, given the assignment of `train` to
/// `points`. Returns the farthest move.
fn move_points(
    dims: usize,
    points: &mut [f64],
    train: &[f64],
    assignment: &Assignment,
    error_fn: ErrorFn,
) -> f64 {
    let len = points.len() / dims;
    // Samples grouped by owner (a counting sort keeps batch order within a group).
    let mut starts = vec![0usize; len + 1];
    for &o in &assignment.owner {
        starts[o as usize + 1] += 1;
    }
    for j in 0..len {
        starts[j + 1] += starts[j];
    }
    let mut next = starts.clone();
    let mut order = vec![0u32; assignment.owner.len()];
    for (i, &o) in assignment.owner.iter().enumerate() {
        order[next[o as usize]] = i as u32;
        next[o as usize] += 1;
    }
    let bits = |p: &[f64]| p.iter().map(|v| v.to_bits()).collect::<Vec<u64>>();
    let mut occupied: FxHashSet<Vec<u64>> = points.chunks_exact(dims).map(bits).collect();
    let p = exponent(error_fn);
    // A sample on the point itself would get an infinite weight; below this distance
    // its weight is capped (the objective check below keeps the step safe anyway).
    let floor = 1e-12f64;
    let mut farthest = 0.0f64;
    let mut candidate = vec![0.0; dims];
    for j in 0..len {
        let group = &order[starts[j]..starts[j + 1]];
        if group.is_empty() {
            continue;
        }
        let row = |i: u32| &train[i as usize * dims..(i as usize + 1) * dims];
        candidate.fill(0.0);
        let mut total = 0.0;
        for &i in group {
            let w = if p >= 2.0 {
                1.0
            } else {
                assignment.dist2[i as usize].sqrt().max(floor).powf(p - 2.0)
            };
            total += w;
            for (c, x) in candidate.iter_mut().zip(row(i)) {
                *c += w * x;
            }
        }
        for c in &mut candidate {
            *c = (*c / total).clamp(0.0, 1.0);
        }
        let current = &points[j * dims..(j + 1) * dims];
        if candidate == current {
            continue;
        }
        let before: f64 = group.iter().map(|&i| assignment.errors[i as usize]).sum();
        let after: f64 = group
            .iter()
            .map(|&i| error_fn.of_squared(crate::neighbour::dist2(row(i), &candidate)))
            .sum();
        // Written so that a NaN (from a non-finite sample) refuses the move.
        let lowers = after < before;
        if !lowers || occupied.contains(&bits(&candidate)) {
            continue;
        }
        farthest = farthest.max(crate::neighbour::dist2(current, &candidate).sqrt());
        occupied.remove(&bits(current));
        occupied.insert(bits(&candidate));
        points[j * dims..(j + 1) * dims].copy_from_slice(&candidate);
    }
    farthest
}

/// The step a refinement keeps, with its figures.
struct Kept {
    step: u32,
    points: Vec<f64>,
    train_error: f64,
    held_errors: Vec<f64>,
    test: PairedComparison,
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Refines arbitrary distinct unit-cube `points` (dims-packed rows) on `train`, keeping
/// the step with the lowest error on `held` (on `train` when `held` is empty) if it
/// passes the swap test against the start there. Returns the kept points, in the given
/// order, and the report.
///
/// # Panics
/// If `points` is empty or ragged.
pub fn refine_points(
    dims: usize,
    points: &[f64],
    train: &[f64],
    held: &[f64],
    error_fn: ErrorFn,
    options: &RefineOptions,
) -> (Vec<f64>, RefineReport) {
    let bounds = unit_bounds(dims);
    let validate = !held.is_empty();
    let mut scratch = Scratch::default();
    let mut current = points.to_vec();
    let mut train_fit = Assignment { owner: Vec::new(), dist2: Vec::new(), errors: Vec::new() };
    let mut held_fit = Assignment { owner: Vec::new(), dist2: Vec::new(), errors: Vec::new() };
    let set = indexed_set(dims, &current, &bounds);
    assign(&set, train, error_fn, &mut scratch, &mut train_fit);
    assign(&set, held, error_fn, &mut scratch, &mut held_fit);
    let train_start = mean(&train_fit.errors);
    let held_start = held_fit.errors.clone();
    let mut report = RefineReport {
        steps: 0,
        best_step: 0,
        moved: 0,
        train_error_before: train_start,
        train_error_after: train_start,
        held_error_before: if validate { mean(&held_start) } else { train_start },
        held_error_after: if validate { mean(&held_start) } else { train_start },
        comparison: None,
    };
    if train.is_empty() {
        return (current, report);
    }
    // Kept: the step with the lowest held-out error among those that pass the swap test
    // against the start (the lowest training error without held-out samples). A lower
    // mean can fail the test where an earlier step passed it (its differences scatter
    // more), so every step is tested, not only the lowest.
    let mut kept: Option<Kept> = None;
    let mut lowest = (0u32, mean(&held_fit.errors), None::<PairedComparison>);
    let mut lowest_train = train_start;
    for step in 1..=options.max_steps {
        let farthest = move_points(dims, &mut current, train, &train_fit, error_fn);
        report.steps = step;
        if farthest == 0.0 {
            break;
        }
        let set = indexed_set(dims, &current, &bounds);
        assign(&set, train, error_fn, &mut scratch, &mut train_fit);
        assign(&set, held, error_fn, &mut scratch, &mut held_fit);
        let train_error = mean(&train_fit.errors);
        if validate {
            let test = compare_paired(&held_start, &held_fit.errors);
            let held_error = test.mean_after;
            if test.better && kept.as_ref().is_none_or(|k| held_error < k.test.mean_after) {
                kept = Some(Kept {
                    step,
                    points: current.clone(),
                    train_error,
                    held_errors: held_fit.errors.clone(),
                    test,
                });
            }
            if held_error < lowest.1 {
                lowest = (step, held_error, Some(test));
            } else if step - lowest.0 >= options.patience {
                break;
            }
        } else if train_error < lowest_train {
            lowest_train = train_error;
            let none = compare_paired(&[], &[]);
            kept = Some(Kept {
                step,
                points: current.clone(),
                train_error,
                held_errors: Vec::new(),
                test: none,
            });
        }
        if farthest <= options.tolerance {
            break;
        }
    }
    let Some(Kept {
        step: best_step,
        points: best_points,
        train_error: best_train,
        held_errors: best_held,
        test,
    }) = kept
    else {
        report.comparison = lowest.2;
        return (points.to_vec(), report);
    };
    report.comparison = validate.then_some(test);
    report.best_step = best_step;
    report.moved = best_points
        .chunks_exact(dims)
        .zip(points.chunks_exact(dims))
        .filter(|(a, b)| a != b)
        .count();
    report.train_error_after = best_train;
    report.held_error_after = if validate { mean(&best_held) } else { best_train };
    (best_points, report)
}

/// Refines the points of `tree` (its nodes, lattice centres) on `train`, validated on
/// `held`, with the tree's error function. The tree is left as it is: it goes on
/// adapting on the lattice, and the refined set is what a session would serve.
pub fn refine(tree: &Tree, train: &[f64], held: &[f64], options: &RefineOptions) -> Refined {
    refine_from(tree, None, train, held, options)
}

/// [`refine`], starting each node whose key `warm` holds (the serving set, refined in
/// an earlier adaptation) at that point's coordinates instead of its cell's centre, so
/// that steps accumulate over adaptations: a session can run few steps per adaptation
/// and still converge. A warm point that is some node's centre or another warm point
/// starts at its own centre instead, which keeps the start distinct.
///
/// # Panics
/// If `warm` has other dims than the tree.
pub fn refine_from(
    tree: &Tree,
    warm: Option<&PointSet>,
    train: &[f64],
    held: &[f64],
    options: &RefineOptions,
) -> Refined {
    let dims = tree.dims();
    let mut unit = vec![0.0; tree.len() * dims];
    let mut keys = Vec::with_capacity(tree.len());
    let mut levels = Vec::with_capacity(tree.len());
    let mut rows = unit.chunks_exact_mut(dims);
    tree.for_each_node(|node| {
        node.write_point(rows.next().expect("one row per node"));
        keys.push(node.id());
        levels.push(node.level());
    });
    if let Some(warm) = warm {
        assert_eq!(warm.dims(), dims, "the warm set has the tree's dims");
        let bits = |p: &[f64]| p.iter().map(|v| v.to_bits()).collect::<Vec<u64>>();
        let by_key: FxHashMap<u64, usize> =
            warm.keys().iter().enumerate().map(|(i, &k)| (k, i)).collect();
        let mut taken: FxHashSet<Vec<u64>> = unit.chunks_exact(dims).map(bits).collect();
        for (row, key) in unit.chunks_exact_mut(dims).zip(&keys) {
            if let Some(&i) = by_key.get(key) {
                let p = warm.unit_point(i);
                if p.iter().all(|v| (0.0..=1.0).contains(v)) && taken.insert(bits(&p)) {
                    row.copy_from_slice(&p);
                }
            }
        }
    }
    let (unit, report) = refine_points(dims, &unit, train, held, tree.config().error_fn, options);
    Refined { dims, unit, keys, levels, report }
}

/// The driver ([`adapt_with`]) followed by a refinement of the shape it kept, on the
/// same split of `samples` into adaptation and held-out samples.
pub fn adapt_refined(
    tree: &mut Tree,
    samples: &[f64],
    adapt: &AdaptOptions,
    options: &RefineOptions,
) -> (AdaptRun, Refined) {
    let run = adapt_with(tree, samples, adapt);
    let (train, held) = if adapt.holdout.fraction() > 0.0 {
        adapt.holdout.split(samples, tree.dims())
    } else {
        (samples.to_vec(), Vec::new())
    };
    let refined = refine(tree, &train, &held, options);
    (run, refined)
}
