//! The exact K-NN index of point sets in 17 to 64 dims: a k-d tree over blocks of
//! [`LANES`] points, each block stored axis-major, searched best-first with a bounded
//! heap and a partial-distance exit.
//!
//! Why this shape: past a handful of dims a k-d tree's plane bounds prune little (on
//! 65 536 points drawn from a 17-D Gaussian, scikit-learn's KDTree is slower than a
//! numpy scan), but adapted sets concentrate where the actor acts, so the tight
//! bounding box of a few dozen nearby points is far from most queries. The index keeps
//! both: the tree only orders and skips whole blocks by their boxes, and inside a block
//! the distance of all its points is summed one axis at a time over [`LANES`]
//! contiguous values, which the compiler turns into vector code (the baseline target's:
//! the workspace forbids the `unsafe` a runtime feature dispatch needs), and the block is left
//! as soon as every lane's partial sum exceeds the K-th best distance.
//!
//! Exactness: distances are summed in axis order with separate multiply and add, the
//! same operations in the same order as [`crate::neighbour::dist2`] and the oracle, so
//! they are bit-identical; partial sums only grow; a box's bound is a sum of per-axis
//! gaps that are each no larger than the point's own difference (rounding is monotone),
//! so it never exceeds any of its points' distances. Only strictly larger bounds and
//! partial sums are skipped, so a point at the K-th distance with a lower index still
//! enters, and the heap orders by `(d², index)`: the result is the brute-force sort's.
//!
//! Memory: the coordinates (8 B per axis), the position of each point and back (8 B),
//! and one `f32` box per node (rounded outwards, so still a lower bound): at n = 17,
//! k = 10^6, 171 B per point with the set's keys and levels (`benches/high_dims`).

use crate::neighbour::{by_distance_then_index, Neighbour};

/// Points per block (measured in `benches/high_dims`, 17-D: 8 lanes 467 µs, 16 lanes
/// 335 µs, 32 lanes 322 µs per K = 64 query on a loaded machine).
pub(crate) const LANES: usize = 32;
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
    /// Per node `dims` lows then `dims` highs.
    boxes: Vec<f32>,
}

/// Reused buffers of a query.
#[derive(Debug, Default)]
pub(crate) struct KnnScratch {
    stack: Vec<(f64, u32)>,
    heap: Vec<Neighbour>,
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
            boxes: Vec::new(),
        };
        index.build(unit, &mut order);
        index.boxes = vec![0.0; index.nodes.len() * 2 * dims];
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

    /// Tight boxes, children before parents, rounded outwards to `f32`.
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
        let b = &mut self.boxes[node as usize * 2 * n..(node as usize + 1) * 2 * n];
        for j in 0..n {
            b[j] = round_down(lo[j]);
            b[n + j] = round_up(hi[j]);
        }
        (lo, hi)
    }

    /// Bytes held on the heap.
    pub(crate) fn heap_bytes(&self) -> usize {
        self.coords.capacity() * 8
            + (self.ids.capacity() + self.lane_of.capacity()) * 4
            + self.nodes.capacity() * std::mem::size_of::<Node>()
            + self.boxes.capacity() * 4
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
        self.search(q, k, scratch);
        finish(scratch, out)
    }

    /// Best-first over the blocks: the nearer child first, a subtree or block skipped
    /// once its box is strictly farther than the K-th best.
    fn search(&self, q: &[f64], k: usize, scratch: &mut KnnScratch) {
        let KnnScratch { stack, heap } = scratch;
        heap.clear();
        stack.clear();
        stack.push((self.box_bound(0, q), 0));
        while let Some((bound, node)) = stack.pop() {
            if bound > threshold(heap, k) {
                continue;
            }
            let Node { left, right } = self.nodes[node as usize];
            if left == LEAF {
                self.scan_block(right as usize, q, k, heap);
                continue;
            }
            let (bl, br) = (self.box_bound(left, q), self.box_bound(right, q));
            let thr = threshold(heap, k);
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

    /// Squared distance from `q` to the node's box, a lower bound of its points'.
    #[inline(always)]
    fn box_bound(&self, node: u32, q: &[f64]) -> f64 {
        let n = self.dims;
        let b = &self.boxes[node as usize * 2 * n..(node as usize + 1) * 2 * n];
        let (lo, hi) = b.split_at(n);
        let mut d2 = 0.0;
        for j in 0..n {
            let (l, h, x) = (lo[j] as f64, hi[j] as f64, q[j]);
            let gap = if x < l {
                l - x
            } else if x > h {
                x - h
            } else {
                0.0
            };
            d2 += gap * gap;
        }
        d2
    }

    /// Offers every point of the block whose distance is within the K-th best.
    #[inline(always)]
    fn scan_block(&self, block: usize, q: &[f64], k: usize, heap: &mut Vec<Neighbour>) {
        let n = self.dims;
        let base = block * n * LANES;
        let mut acc = [0.0f64; LANES];
        let thr = threshold(heap, k);
        for (j, &x) in q.iter().enumerate() {
            let lanes: &[f64; LANES] =
                self.coords[base + j * LANES..base + (j + 1) * LANES].try_into().expect("a block");
            for (a, &p) in acc.iter_mut().zip(lanes) {
                let d = p - x;
                *a += d * d;
            }
            // Every few axes: leave the block once no lane can enter.
            if j % 4 == 3 && acc.iter().fold(f64::INFINITY, |m, &a| m.min(a)) > thr {
                return;
            }
        }
        let ids = &self.ids[block * LANES..(block + 1) * LANES];
        for (&d2, &id) in acc.iter().zip(ids) {
            if d2 <= threshold(heap, k) && id != PADDING {
                offer(heap, k, Neighbour { index: id, dist2: d2 });
            }
        }
    }
}

fn round_down(v: f64) -> f32 {
    let f = v as f32;
    if f as f64 > v {
        f.next_down()
    } else {
        f
    }
}

fn round_up(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) < v {
        f.next_up()
    } else {
        f
    }
}

#[inline(always)]
fn greater(a: &Neighbour, b: &Neighbour) -> bool {
    by_distance_then_index(a, b).is_gt()
}

/// The K-th best distance so far (+inf until there are K).
#[inline(always)]
fn threshold(heap: &[Neighbour], k: usize) -> f64 {
    if heap.len() < k {
        f64::INFINITY
    } else {
        heap[0].dist2
    }
}

/// A max-heap by `(d², index)` of at most `k` entries.
#[inline(always)]
fn offer(heap: &mut Vec<Neighbour>, k: usize, nb: Neighbour) {
    if heap.len() < k {
        heap.push(nb);
        let mut i = heap.len() - 1;
        while i > 0 {
            let p = (i - 1) / 2;
            if !greater(&heap[i], &heap[p]) {
                break;
            }
            heap.swap(i, p);
            i = p;
        }
        return;
    }
    if !greater(&heap[0], &nb) {
        return;
    }
    heap[0] = nb;
    let mut i = 0;
    loop {
        let (l, r) = (2 * i + 1, 2 * i + 2);
        let mut top = i;
        if l < heap.len() && greater(&heap[l], &heap[top]) {
            top = l;
        }
        if r < heap.len() && greater(&heap[r], &heap[top]) {
            top = r;
        }
        if top == i {
            break;
        }
        heap.swap(i, top);
        i = top;
    }
}

fn finish(scratch: &mut KnnScratch, out: &mut Vec<Neighbour>) {
    out.clear();
    out.extend_from_slice(&scratch.heap);
    out.sort_unstable_by(by_distance_then_index);
}
