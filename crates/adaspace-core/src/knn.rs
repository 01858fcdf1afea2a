//! The exact K-NN index of point sets in 6 to 64 dims: a k-d tree over blocks of
//! [`LANES`] points, each block stored axis-major, searched best-first with a loosely
//! bounded candidate list and a partial-distance exit.
//!
//! Why this shape: past a handful of dims a k-d tree's plane bounds prune little (on
//! 65 536 points drawn from a 17-D Gaussian, scikit-learn's KDTree is slower than a
//! numpy scan), but adapted sets concentrate where the actor acts, so the tight
//! bounding box of a few dozen nearby points is far from most queries. The index keeps
//! both: the tree only orders and skips whole blocks by their boxes, and inside a block
//! the distance of all its points is summed one axis at a time over [`LANES`]
//! contiguous values, as vectors of the widest instructions the CPU has (AVX-512, AVX2
//! or scalar code, chosen at run time by `pulp`, which holds the `unsafe` that the
//! workspace forbids), and the block is left as soon as every lane's partial sum
//! exceeds the K-th best distance.
//!
//! Exactness: distances are summed in axis order with separate multiply and add, the
//! same operations in the same order as [`crate::neighbour::dist2`] and the oracle, so
//! they are bit-identical; partial sums only grow; a box's bound is a sum of per-axis
//! gaps that are each no larger than the point's own difference (rounding is monotone),
//! shrunk by more than a change of summation order can move it, so it never exceeds
//! any of its points' distances. Only strictly larger bounds and partial sums are
//! skipped, so a point at the K-th distance with a lower index still enters, and the
//! candidates are ordered by `(d², index)`: the result is the brute-force sort's.
//!
//! Memory: the coordinates (8 B per axis), the position of each point and back (8 B),
//! and one `f64` box per node padded to 8 axes: at n = 17, k = 10^6, 178 B per point
//! with the set's keys and levels (`benches/high_dims`).

use crate::neighbour::{by_distance_then_index, Neighbour};

/// Points per block (measured in `benches/high_dims`, 17-D: 8 lanes 467 µs, 16 lanes
/// 335 µs, 32 lanes 322 µs per K = 64 query on a loaded machine).
pub(crate) const LANES: usize = 32;
/// Box rows are padded to a multiple of the widest f64 vector (AVX-512's 8 lanes).
const BOX_ALIGN: usize = 8;
const LEAF: u32 = u32::MAX;
const PADDING: u32 = u32::MAX;

#[derive(Debug, Clone, Copy)]
struct Node {
    /// Children, or [`LEAF`] and the block in `right`.
    left: u32,
    right: u32,
}

pub(crate) struct BlockIndex {
    dims: usize,
    /// Block `b`, axis `j`: lanes at `coords[(b * dims + j) * LANES..][..LANES]`;
    /// padding lanes hold +inf.
    coords: Vec<f64>,
    /// Point index of each lane (padding: [`PADDING`]), and each point's lane.
    ids: Vec<u32>,
    lane_of: Vec<u32>,
    nodes: Vec<Node>,
    /// `dims` rounded up to [`BOX_ALIGN`]: the length of a box's row.
    padded: usize,
    /// Per node `padded` lows then `padded` highs; padding axes span everything.
    boxes: Vec<f64>,
    /// The widest vector instructions this CPU has, detected once per index.
    arch: pulp::Arch,
}

/// Reused buffers of a query.
#[derive(Debug, Default)]
pub(crate) struct KnnScratch {
    stack: Vec<(f64, u32)>,
    found: Vec<Neighbour>,
    padded_q: Vec<f64>,
}

impl BlockIndex {
    /// Indexes `unit` (packed rows of `dims`, point `i` being row `i`).
    pub(crate) fn new(dims: usize, unit: &[f64]) -> Self {
        let len = unit.len() / dims;
        let mut order: Vec<u32> = (0..len as u32).collect();
        let mut index = Self {
            dims,
            coords: Vec::with_capacity(len.div_ceil(LANES) * LANES * dims),
            ids: Vec::with_capacity(len.div_ceil(LANES) * LANES),
            lane_of: vec![0; len],
            nodes: Vec::with_capacity(2 * len.div_ceil(LANES)),
            padded: dims.next_multiple_of(BOX_ALIGN),
            boxes: Vec::new(),
            arch: pulp::Arch::new(),
        };
        index.build(unit, &mut order);
        index.boxes = vec![0.0; index.nodes.len() * 2 * index.padded];
        index.fill_boxes(0);
        for (lane, &id) in index.ids.iter().enumerate() {
            if id != PADDING {
                index.lane_of[id as usize] = lane as u32;
            }
        }
        index
    }

    /// Builds the subtree of `order`'s points and returns its node: split across the
    /// axis of widest spread at a block boundary near the median, so every block but
    /// the last of a subtree is full.
    fn build(&mut self, unit: &[f64], order: &mut [u32]) -> u32 {
        let n = self.dims;
        let node = self.nodes.len() as u32;
        self.nodes.push(Node { left: LEAF, right: 0 });
        if order.len() <= LANES {
            let block = (self.ids.len() / LANES) as u32;
            self.nodes[node as usize].right = block;
            for j in 0..n {
                for lane in 0..LANES {
                    self.coords
                        .push(order.get(lane).map_or(f64::INFINITY, |&i| unit[i as usize * n + j]));
                }
            }
            for lane in 0..LANES {
                self.ids.push(order.get(lane).copied().unwrap_or(PADDING));
            }
            return node;
        }
        // The spread from a strided sample: the choice of axis only steers pruning.
        let step = (order.len() / 256).max(1);
        let mut best = (f64::NEG_INFINITY, 0);
        for j in 0..n {
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for &i in order.iter().step_by(step) {
                let v = unit[i as usize * n + j];
                lo = lo.min(v);
                hi = hi.max(v);
            }
            if hi - lo > best.0 {
                best = (hi - lo, j);
            }
        }
        let axis = best.1;
        let blocks = order.len().div_ceil(LANES);
        let left_len = blocks.div_ceil(2) * LANES;
        let key = |i: &u32| (unit[*i as usize * n + axis], *i);
        order.select_nth_unstable_by(left_len - 1, |a, b| {
            let (ka, kb) = (key(a), key(b));
            ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1))
        });
        let (l, r) = order.split_at_mut(left_len);
        let left = self.build(unit, l);
        let right = self.build(unit, r);
        self.nodes[node as usize] = Node { left, right };
        node
    }

    /// Tight boxes, children before parents.
    fn fill_boxes(&mut self, node: u32) -> (Vec<f64>, Vec<f64>) {
        let n = self.dims;
        let Node { left, right } = self.nodes[node as usize];
        let (lo, hi) = if left == LEAF {
            let (mut lo, mut hi) = (vec![f64::INFINITY; n], vec![f64::NEG_INFINITY; n]);
            let base = right as usize * LANES;
            for lane in 0..LANES {
                if self.ids[base + lane] == PADDING {
                    continue;
                }
                for j in 0..n {
                    let v = self.coords[(right as usize * n + j) * LANES + lane];
                    lo[j] = lo[j].min(v);
                    hi[j] = hi[j].max(v);
                }
            }
            (lo, hi)
        } else {
            let (mut lo, mut hi) = self.fill_boxes(left);
            let (rlo, rhi) = self.fill_boxes(right);
            for j in 0..n {
                lo[j] = lo[j].min(rlo[j]);
                hi[j] = hi[j].max(rhi[j]);
            }
            (lo, hi)
        };
        let p = self.padded;
        let (b_lo, b_hi) = self.boxes[node as usize * 2 * p..][..2 * p].split_at_mut(p);
        b_lo.fill(f64::NEG_INFINITY);
        b_hi.fill(f64::INFINITY);
        b_lo[..n].copy_from_slice(&lo);
        b_hi[..n].copy_from_slice(&hi);
        (lo, hi)
    }

    /// Bytes held on the heap.
    pub(crate) fn heap_bytes(&self) -> usize {
        self.coords.capacity() * 8
            + (self.ids.capacity() + self.lane_of.capacity()) * 4
            + self.nodes.capacity() * std::mem::size_of::<Node>()
            + self.boxes.capacity() * 8
    }

    /// Coordinate `j` of point `i`.
    #[inline]
    pub(crate) fn coord(&self, i: usize, j: usize) -> f64 {
        let lane = self.lane_of[i] as usize;
        self.coords[((lane / LANES) * self.dims + j) * LANES + lane % LANES]
    }

    /// The `k` nearest points of `q` by `(d², index)`, sorted, into `out`.
    pub(crate) fn nearest(
        &self,
        q: &[f64],
        k: usize,
        scratch: &mut KnnScratch,
        out: &mut Vec<Neighbour>,
    ) {
        // The whole search is inlined into a function compiled for the detected
        // instruction set, so the block scan's loops become AVX2 or AVX-512 code; the
        // operations (and their order) are the same, so are the distances, bit for bit.
        self.arch.dispatch(Search { index: self, q, k, scratch });
        finish(scratch, out, k)
    }

    /// [`BlockIndex::nearest`] on a given instruction set (tests run every one this
    /// CPU has, not only the widest).
    #[cfg(test)]
    fn nearest_on<S: pulp::Simd>(
        &self,
        simd: S,
        q: &[f64],
        k: usize,
        scratch: &mut KnnScratch,
        out: &mut Vec<Neighbour>,
    ) {
        simd.vectorize(Search { index: self, q, k, scratch });
        finish(scratch, out, k)
    }

    /// Best-first over the blocks: the nearer child first, a subtree or block skipped
    /// once its box is strictly farther than the K-th best.
    #[inline(always)]
    fn search<S: pulp::Simd>(&self, simd: S, q: &[f64], k: usize, scratch: &mut KnnScratch) {
        let KnnScratch { stack, found, padded_q } = scratch;
        padded_q.clear();
        padded_q.extend_from_slice(q);
        padded_q.resize(self.padded, 0.0);
        let padded_q = &padded_q[..];
        let best = &mut Best::new(found, k);
        stack.clear();
        stack.push((self.box_bound(simd, 0, padded_q), 0));
        while let Some((bound, node)) = stack.pop() {
            if bound > best.threshold() {
                continue;
            }
            let Node { left, right } = self.nodes[node as usize];
            if left == LEAF {
                self.scan_block(simd, right as usize, q, best);
                continue;
            }
            let (bl, br) =
                (self.box_bound(simd, left, padded_q), self.box_bound(simd, right, padded_q));
            let thr = best.threshold();
            let (near, far) =
                if bl <= br { ((bl, left), (br, right)) } else { ((br, right), (bl, left)) };
            if far.0 <= thr {
                stack.push(far);
            }
            if near.0 <= thr {
                stack.push(near);
            }
        }
    }

    /// Squared distance from `q` (padded to a box row with zeros) to the node's box,
    /// a lower bound of its points' distances: each axis's gap is no larger than any
    /// point's own difference (rounding is monotone), and the sum, taken in vector
    /// order rather than axis order, is shrunk by more than the two orders' rounding
    /// can differ (at most 64 terms: 2 x 63 half-ulps).
    #[inline(always)]
    fn box_bound<S: pulp::Simd>(&self, simd: S, node: u32, q: &[f64]) -> f64 {
        let p = self.padded;
        let (lo, hi) = self.boxes[node as usize * 2 * p..][..2 * p].split_at(p);
        let ((lo, _), (hi, _), (q, _)) =
            (S::as_simd_f64s(lo), S::as_simd_f64s(hi), S::as_simd_f64s(q));
        let zero = simd.splat_f64s(0.0);
        let mut d2 = zero;
        for ((&l, &h), &x) in lo.iter().zip(hi).zip(q) {
            let gap = simd.max_f64s(simd.max_f64s(simd.sub_f64s(l, x), simd.sub_f64s(x, h)), zero);
            d2 = simd.add_f64s(d2, simd.mul_f64s(gap, gap));
        }
        simd.reduce_sum_f64s(d2) * (1.0 - 1e-13) - 1e-300
    }

    /// Offers every point of the block whose distance is within the K-th best. Each
    /// lane's sum is [`crate::neighbour::dist2`]'s: the same subtraction, product and
    /// sum per axis, in axis order, only done for `S::F64_LANES` lanes at once.
    #[inline(always)]
    fn scan_block<S: pulp::Simd>(&self, simd: S, block: usize, q: &[f64], best: &mut Best<'_>) {
        let n = self.dims;
        let base = block * n * LANES;
        let thr = best.threshold();
        let vectors = LANES / S::F64_LANES;
        let mut acc = [simd.splat_f64s(0.0); LANES];
        let acc = &mut acc[..vectors];
        for (j, &x) in q.iter().enumerate() {
            let (lanes, _) = S::as_simd_f64s(&self.coords[base + j * LANES..][..LANES]);
            let x = simd.splat_f64s(x);
            for (a, &p) in acc.iter_mut().zip(lanes) {
                let d = simd.sub_f64s(p, x);
                *a = simd.add_f64s(*a, simd.mul_f64s(d, d));
            }
            // Every few axes: leave the block once no lane can enter.
            if j % 4 == 3 {
                let low =
                    acc.iter().fold(simd.splat_f64s(f64::INFINITY), |m, &a| simd.min_f64s(m, a));
                if simd.reduce_min_f64s(low) > thr {
                    return;
                }
            }
        }
        let sums: &[f64] = pulp::bytemuck::cast_slice(acc);
        let ids = &self.ids[block * LANES..(block + 1) * LANES];
        for (&d2, &id) in sums.iter().zip(ids) {
            if d2 <= best.threshold() && id != PADDING {
                best.offer(Neighbour { index: id, dist2: d2 });
            }
        }
    }
}

/// One query as pulp's dispatch takes it: `with_simd` is inlined into the function
/// compiled for the detected instruction set, and so is everything it calls.
struct Search<'a> {
    index: &'a BlockIndex,
    q: &'a [f64],
    k: usize,
    scratch: &'a mut KnnScratch,
}

impl pulp::WithSimd for Search<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        self.index.search(simd, self.q, self.k, self.scratch)
    }
}

/// The best `k` so far, kept loosely: candidates within the threshold are appended,
/// and once there are `2k + 32` the `k` best by `(d², index)` are selected and the
/// threshold drops to the k-th's distance. Amortised O(1) per candidate (a bounded heap
/// paid a sift per candidate, the larger part of a 6-D query); candidates dropped at a
/// selection are exactly those a heap would have dropped.
struct Best<'a> {
    found: &'a mut Vec<Neighbour>,
    k: usize,
    threshold: f64,
}

impl<'a> Best<'a> {
    #[inline(always)]
    fn new(found: &'a mut Vec<Neighbour>, k: usize) -> Self {
        found.clear();
        Self { found, k, threshold: f64::INFINITY }
    }

    /// A distance no smaller than the k-th best's (+inf until there are k).
    #[inline(always)]
    fn threshold(&self) -> f64 {
        self.threshold
    }

    #[inline(always)]
    fn offer(&mut self, nb: Neighbour) {
        if self.k == 1 {
            // The nearest alone (the driver's exact errors): keep the threshold tight.
            if self.found.first().is_none_or(|b| by_distance_then_index(&nb, b).is_lt()) {
                self.found.clear();
                self.found.push(nb);
                self.threshold = nb.dist2;
            }
            return;
        }
        self.found.push(nb);
        let len = self.found.len();
        if len == self.k && self.threshold == f64::INFINITY {
            self.threshold = self.found.iter().fold(0.0, |m, n| n.dist2.max(m));
        } else if len >= 2 * self.k + 32 {
            self.select();
        }
    }

    #[inline(always)]
    fn select(&mut self) {
        let k = self.k;
        if self.found.len() > k {
            self.found.select_nth_unstable_by(k - 1, by_distance_then_index);
            self.found.truncate(k);
            self.threshold = self.found[k - 1].dist2;
        }
    }
}

fn finish(scratch: &mut KnnScratch, out: &mut Vec<Neighbour>, k: usize) {
    let mut best = Best { found: &mut scratch.found, k, threshold: f64::INFINITY };
    best.select();
    out.clear();
    out.extend_from_slice(best.found);
    out.sort_unstable_by(by_distance_then_index);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::brute_force_nearest;

    /// A deterministic cloud: half the rows near a corner, half spread out, on a coarse
    /// lattice for every third row so that distances tie at the K-th.
    fn cloud(dims: usize, len: usize) -> Vec<f64> {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut rows: Vec<Vec<f64>> = (0..len)
            .map(|i| {
                (0..dims)
                    .map(|_| {
                        let v = if i % 2 == 0 { 0.2 * next() } else { next() };
                        if i % 3 == 0 {
                            (v * 4.0).round() / 4.0
                        } else {
                            v
                        }
                    })
                    .collect()
            })
            .collect();
        rows.sort_by(|a, b| a.partial_cmp(b).unwrap());
        rows.dedup();
        rows.concat()
    }

    #[test]
    fn every_instruction_set_finds_the_oracles_neighbours() {
        for dims in [6, 9, 17, 24, 33, 64] {
            let unit = cloud(dims, 700);
            let index = BlockIndex::new(dims, &unit);
            let (mut scratch, mut out) = (KnnScratch::default(), Vec::new());
            let queries = cloud(dims, 24);
            for (i, q) in queries.chunks_exact(dims).enumerate() {
                for k in [1, 7, 64, 200] {
                    let want = brute_force_nearest(&unit, dims, q, k);
                    let check = |name: &str, got: &[Neighbour]| {
                        assert_eq!(got, want.as_slice(), "{name}, dims {dims}, query {i}, k {k}")
                    };
                    index.nearest_on(pulp::Scalar::new(), q, k, &mut scratch, &mut out);
                    check("scalar", &out);
                    #[cfg(target_arch = "x86_64")]
                    {
                        if let Some(simd) = pulp::x86::V3::try_new() {
                            index.nearest_on(simd, q, k, &mut scratch, &mut out);
                            check("AVX2", &out);
                        }
                        if let Some(simd) = pulp::x86::V4::try_new() {
                            index.nearest_on(simd, q, k, &mut scratch, &mut out);
                            check("AVX-512", &out);
                        }
                    }
                    index.nearest(q, k, &mut scratch, &mut out);
                    check("dispatched", &out);
                }
            }
        }
    }
}
