//! The fast exact FPS: a binary tree of boxes over the points, pruned with a bound that is exact
//! in floating point, so that the picks are provably those of `fps_reference`.
//!
//! Every node keeps the largest current min-distance of its points (`max`, with the lowest index
//! that has it). When a point p is picked, a node whose box lies at computed squared distance
//! `bd >= max` from p is skipped: every point q in it has computed `dist2(q, p) >= bd` (see
//! below), so `min(m_q, dist2(q, p)) = m_q` for all of them, exactly as the reference's loop
//! leaves them. The points that are updated get the reference's very f64 values, so the arg-max
//! (ties to the lowest index, see `better`) is the reference's pick, step after step.
//!
//! Why `bd <= dist2(q, p)` holds in floating point, not only in real numbers: per axis the box
//! gap is `lo - p` (or `p - hi`, or 0) computed in f64 from the same f32 values, and for q in the
//! box `q - p >= lo - p >= 0` in reals; rounding is monotone, so `fl(q - p) >= fl(lo - p)`; squaring
//! and adding non-negative terms in the same order are monotone too.
//!
//! Correctness does not depend on how points are grouped (boxes are the points' exact bounds), so
//! the grouping is chosen for speed: a list of points ([`run`]) is put in Morton order of a coarse
//! grid ([`crate::geometry::morton::cell_order_soa`], about 4 points a cell); ingest's cloud comes
//! in pixel tiles ([`run_ordered`], `crop::deproject_and_crop_tiled`), compact enough without a
//! sort. Either is cut into leaves of `LEAF` consecutive points stored as structure of arrays
//! ([`SoaPoints`]), and the leaves into groups of `GROUP`. Two
//! flat levels, not a deep tree: a pick tests every group's box in one pass over a few kB, and
//! the leaves of the groups it may reach; a binary tree's walk from the root cost more than the
//! distance updates themselves (issue 13: 75k node visits for 256 of 150k points, ~13 ns each).

use super::fps::FpsStats;
use std::cell::RefCell;

use crate::geometry::morton::{CellScratch, cell_order_soa};

/// Leaf size: small enough to prune finely, large enough that box tests stay cheap.
const LEAF: usize = 64;
/// Side in pixels of the square image tiles whose points make runs of leaves for ingest's cloud
/// (`crop::deproject_and_crop_tiled`). Measured on five Redwood frames (~186k cropped points;
/// same picks in every order): the FPS of 256 took 3.3–3.6 ms of picks in 16×16 tiles, 3.5–3.8
/// in 8×8, 4.3–4.6 in 4×4 and 7.3–7.6 in row-major order, against 3.0 in the grid-cell order
/// that costs ~2.7 ms to sort.
pub(crate) const TILE: usize = 16;
/// Marks "no point" in a node's arg (every point of the node is selected, or none exists).
const NONE: u32 = u32::MAX;
#[derive(Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Largest min-distance of the node's unselected points (-1 if none, +inf before any pick).
    max: f64,
    /// Original index of that point (the lowest one on ties), and the leaf that holds it.
    arg: u32,
    arg_leaf: u32,
}

impl Node {
    const EMPTY: Node = Node {
        lo: [f64::INFINITY; 3],
        hi: [f64::NEG_INFINITY; 3],
        max: -1.0,
        arg: NONE,
        arg_leaf: NONE,
    };
}

/// Points as structure of arrays, in the order the FPS tree cuts into leaves: `idx[k]` is the
/// index of point k in the caller's cloud (ties and the start are decided on it), a permutation
/// of `0..len`.
#[derive(Debug, Default)]
pub(crate) struct SoaPoints {
    pub xs: Vec<f32>,
    pub ys: Vec<f32>,
    pub zs: Vec<f32>,
    pub idx: Vec<u32>,
}

impl SoaPoints {
    pub fn len(&self) -> usize {
        self.idx.len()
    }

    /// Empties the arrays, keeping their buffers.
    pub fn clear(&mut self) {
        for v in [&mut self.xs, &mut self.ys, &mut self.zs] {
            v.clear();
        }
        self.idx.clear();
    }

    pub fn point(&self, k: usize) -> [f32; 3] {
        [self.xs[k], self.ys[k], self.zs[k]]
    }
}

/// The boxes and min-distances over a [`SoaPoints`]: leaf l holds its points `l * LEAF ..`,
/// group g the leaves `g * GROUP ..`.
struct Tree {
    leaves: Vec<Node>,
    groups: Vec<Node>,
    min_d: Vec<f64>,
}

/// Leaves per group.
const GROUP: usize = 16;

/// `m = min(m, dist2(q, p))` over a leaf's points (SoA slices of one length, `idx` their original
/// indices); returns the largest m afterwards and the lowest original index that has it, or
/// (-1, NONE) when every point is selected. The picks' loop is compiled once per loop
/// ([`run_on`]) with the loop inlined into it: through a function pointer (a safe closure around
/// the AVX2 loop), each of a frame's ~23k leaf updates went through a trampoline that moved the
/// 12 arguments again (2.7% of an ingest run, issue 13).
#[cfg(test)]
type LowerFn = unsafe fn(&mut [f64], &[f32], &[f32], &[f32], &[u32], [f64; 3]) -> (f64, u32);

/// Lanes of the loops below: two AVX2 vectors of f64.
const LANES: usize = 8;

/// One point of the loop: `m = min(m, dist2(q, p))`, then `best = max(best, m)`, branch-free.
#[inline(always)]
fn lower_one(m: &mut f64, x: f32, y: f32, z: f32, p: [f64; 3], best: &mut f64) {
    let dx = f64::from(x) - p[0];
    let dy = f64::from(y) - p[1];
    let dz = f64::from(z) - p[2];
    let d = dx * dx + dy * dy + dz * dz;
    let nm = if d < *m { d } else { *m };
    *m = nm;
    *best = if nm > *best { nm } else { *best };
}

/// The plain loop: the expression of `dist2(q, p)`, branch-free so that it vectorizes, with the
/// running maximum kept per lane (a plain max reduction over f64 does not vectorize without
/// fast-math; lane arrays do); then, as branch-free, the lowest original index at that maximum
/// (Morton order is not index order, and ties go to the lowest index as in the reference). Wider
/// vectors change nothing in the result: every lane does the same IEEE operations (no FMA: Rust
/// never contracts a * b + c), and max and min are exact.
fn lower_generic(
    md: &mut [f64],
    xs: &[f32],
    ys: &[f32],
    zs: &[f32],
    idx: &[u32],
    p: [f64; 3],
) -> (f64, u32) {
    let mut best = [-1.0f64; LANES];
    let full = md.len() / LANES * LANES;
    let (md_main, md_rest) = md.split_at_mut(full);
    for (((m, x), y), z) in md_main
        .chunks_exact_mut(LANES)
        .zip(xs.chunks_exact(LANES))
        .zip(ys.chunks_exact(LANES))
        .zip(zs.chunks_exact(LANES))
    {
        for l in 0..LANES {
            lower_one(&mut m[l], x[l], y[l], z[l], p, &mut best[l]);
        }
    }
    for (k, m) in md_rest.iter_mut().enumerate() {
        lower_one(m, xs[full + k], ys[full + k], zs[full + k], p, &mut best[k]);
    }
    let best = best.iter().fold(-1.0, |a, &b| if b > a { b } else { a });
    if best < 0.0 {
        return (-1.0, NONE);
    }
    let mut low = [NONE; LANES];
    for (m, i) in md.chunks_exact(LANES).zip(idx.chunks_exact(LANES)) {
        for l in 0..LANES {
            let c = if m[l] == best { i[l] } else { NONE };
            low[l] = low[l].min(c);
        }
    }
    for (k, &m) in md[full..].iter().enumerate() {
        if m == best {
            low[k] = low[k].min(idx[full + k]);
        }
    }
    (best, low.iter().fold(NONE, |a, &b| a.min(b)))
}

/// [`lower_generic`] in AVX2 intrinsics, 4 f64 lanes: the same IEEE operations in the same order
/// (`((dx·dx + dy·dy) + dz·dz)`, separate multiplies and adds, no FMA), `min_pd(d, m)` =
/// `d < m ? d : m` and `max_pd(a, b)` = `a > b ? a : b` as in the plain loop, so its results are
/// bit-identical (a test checks it on every leaf length). LLVM's own vectorization of the lane
/// loop mixed 128-bit halves and shuffles, and left the tie search scalar.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lower_avx2(
    md: &mut [f64],
    xs: &[f32],
    ys: &[f32],
    zs: &[f32],
    idx: &[u32],
    p: [f64; 3],
) -> (f64, u32) {
    use std::arch::x86_64::*;
    let n = md
        .len()
        .min(xs.len())
        .min(ys.len())
        .min(zs.len())
        .min(idx.len());
    let (px, py, pz) = (
        _mm256_set1_pd(p[0]),
        _mm256_set1_pd(p[1]),
        _mm256_set1_pd(p[2]),
    );
    let mut best4 = _mm256_set1_pd(-1.0);
    let full = n / 4 * 4;
    for k in (0..full).step_by(4) {
        // SAFETY: k + 4 <= n <= every slice's length; unaligned loads and stores.
        unsafe {
            let x = _mm256_cvtps_pd(_mm_loadu_ps(xs.as_ptr().add(k)));
            let y = _mm256_cvtps_pd(_mm_loadu_ps(ys.as_ptr().add(k)));
            let z = _mm256_cvtps_pd(_mm_loadu_ps(zs.as_ptr().add(k)));
            let (dx, dy, dz) = (
                _mm256_sub_pd(x, px),
                _mm256_sub_pd(y, py),
                _mm256_sub_pd(z, pz),
            );
            let d = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            let m = _mm256_loadu_pd(md.as_ptr().add(k));
            let nm = _mm256_min_pd(d, m);
            _mm256_storeu_pd(md.as_mut_ptr().add(k), nm);
            best4 = _mm256_max_pd(nm, best4);
        }
    }
    let mut lanes = [0.0f64; 4];
    // SAFETY: a 4-f64 store into a local array.
    unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), best4) };
    let mut best = lanes.iter().fold(-1.0, |a, &b| if b > a { b } else { a });
    for k in full..n {
        lower_one(&mut md[k], xs[k], ys[k], zs[k], p, &mut best);
    }
    if best < 0.0 {
        return (-1.0, NONE);
    }
    // The points at the maximum: a compare per 4 lanes, the rare hits checked one by one.
    let target = _mm256_set1_pd(best);
    let mut low = NONE;
    for k in (0..full).step_by(4) {
        // SAFETY: k + 4 <= n <= md.len().
        let hits = unsafe {
            _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(
                _mm256_loadu_pd(md.as_ptr().add(k)),
                target,
            ))
        };
        let mut bits = hits as u32;
        while bits != 0 {
            let l = bits.trailing_zeros() as usize;
            low = low.min(idx[k + l]);
            bits &= bits - 1;
        }
    }
    for k in full..n {
        if md[k] == best {
            low = low.min(idx[k]);
        }
    }
    (best, low)
}

/// The widest loop this CPU runs.
#[cfg(test)]
fn pick_lower() -> LowerFn {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // Callers may call it: the CPU supports AVX2 (just detected), its only requirement.
        return lower_avx2;
    }
    lower_generic
}

impl Tree {
    fn empty() -> Tree {
        Tree {
            leaves: Vec::new(),
            groups: Vec::new(),
            min_d: Vec::new(),
        }
    }

    /// Builds the boxes over `pts`, leaves of `LEAF` consecutive points, in this tree's buffers
    /// (reused: see [`TREE`]). The caller guarantees 1 <= pts.len() <= u32::MAX and finite
    /// coordinates. (Fused with the first pick, which reaches every point, leaf by leaf while
    /// its points are in L1, it measured no faster: 4.19 -> 4.15 ms at 150k.)
    fn build(&mut self, pts: &SoaPoints) {
        let n = pts.len();
        let (xs, ys, zs) = (&pts.xs, &pts.ys, &pts.zs);
        self.leaves.clear();
        self.leaves.extend((0..n.div_ceil(LEAF)).map(|leaf| {
            let (s, e) = (leaf * LEAF, ((leaf + 1) * LEAF).min(n));
            let mut node = Node::EMPTY;
            // The bounds in f32 (min and max are exact), widened to f64 once.
            for (a, v) in [&xs[s..e], &ys[s..e], &zs[s..e]].into_iter().enumerate() {
                let (lo, hi) = f32_bounds(v);
                node.lo[a] = f64::from(lo);
                node.hi[a] = f64::from(hi);
            }
            node.max = f64::INFINITY;
            node
        }));
        self.groups.clear();
        self.groups.extend(self.leaves.chunks(GROUP).map(|leaves| {
            let mut node = Node::EMPTY;
            for l in leaves {
                for a in 0..3 {
                    node.lo[a] = node.lo[a].min(l.lo[a]);
                    node.hi[a] = node.hi[a].max(l.hi[a]);
                }
            }
            node.max = f64::INFINITY;
            node
        }));
        self.min_d.clear();
        self.min_d.resize(n, f64::INFINITY);
    }
}

/// Grid bits per axis of the tree's point order for `n` points: about 4 points a cell
/// (`2^(3 bits) ≈ n / 4`), so that a leaf of [`LEAF`] points is a run of ~16 whole cells.
fn cell_bits(n: usize) -> u32 {
    let cells = (n / 4).max(1) as f64;
    (cells.log2() / 3.0).round().clamp(1.0, 8.0) as u32
}

/// Min and max of a non-empty slice of finite values. On x86_64 in SSE (every x86_64 CPU has
/// it): LLVM compiled the plain lane loop into compares, blends and lane reversals, 7% of an
/// ingest run (issue 13); `minps` / `maxps` are exact like any min and max.
fn f32_bounds(v: &[f32]) -> (f32, f32) {
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    #[cfg(target_arch = "x86_64")]
    let v = {
        use std::arch::x86_64::*;
        let chunks = v.chunks_exact(4);
        let rest = chunks.remainder();
        let (mut l, mut h) = ([0.0f32; 4], [0.0f32; 4]);
        // SAFETY: SSE is part of x86_64's baseline; each `c` holds 4 f32 (unaligned loads), and
        // the stores go to local 4-f32 arrays.
        unsafe {
            let (mut lo4, mut hi4) = (_mm_set1_ps(lo), _mm_set1_ps(hi));
            for c in chunks {
                let x = _mm_loadu_ps(c.as_ptr());
                (lo4, hi4) = (_mm_min_ps(lo4, x), _mm_max_ps(hi4, x));
            }
            _mm_storeu_ps(l.as_mut_ptr(), lo4);
            _mm_storeu_ps(h.as_mut_ptr(), hi4);
        }
        for k in 0..4 {
            lo = lo.min(l[k]);
            hi = hi.max(h[k]);
        }
        rest
    };
    for &x in v {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    (lo, hi)
}

thread_local! {
    /// The tree of the cloud being sampled, its buffers reused from call to call (issue 13
    /// item 2: ingest samples every frame, and fresh cloud-sized buffers cost page faults).
    /// Every buffer is rebuilt by `build`, so nothing carries over but capacity: about 10 bytes
    /// a point of the largest cloud this thread sampled.
    static TREE: RefCell<Tree> = RefCell::new(Tree::empty());
    /// [`run`]'s cloud in cell order and the sort's buffers (about 25 bytes a point).
    static CELL_ORDERED: RefCell<(SoaPoints, CellScratch)> = RefCell::default();
}

/// Squared distance from p to the box, with the operations of `geometry::dist2` (see module doc).
/// An empty box (lo = +inf, hi = -inf) is infinitely far. Per axis the gap is the larger of
/// `lo - p` and `p - hi`, or 0 when both are <= 0 (p inside): at most one is positive, so it is
/// `lo - p` below the box, `p - hi` above it, 0 inside, the values the module doc reasons about;
/// computed without branches (`if a > b` compiles to `maxsd`: which side of a box a pick falls
/// is not predictable).
#[inline]
fn box_dist(p: [f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    let max = |a: f64, b: f64| if a > b { a } else { b };
    let gap = |a: usize| max(max(lo[a] - p[a], p[a] - hi[a]), 0.0);
    let (gx, gy, gz) = (gap(0), gap(1), gap(2));
    gx * gx + gy * gy + gz * gz
}

/// `a` beats `b`: larger max, or equal max and lower original index.
#[inline]
fn better(a: &Node, b: &Node) -> bool {
    a.max > b.max || (a.max == b.max && a.arg < b.arg)
}

/// The best of `nodes` by [`better`] (max, arg and its leaf); [`Node::EMPTY`]'s when none has
/// an unselected point.
fn best_of(nodes: &[Node]) -> Node {
    let mut best = Node::EMPTY;
    for node in nodes {
        if better(node, &best) {
            best = *node;
        }
    }
    best
}

impl Tree {
    /// Lowers the min-distances of a leaf's points with pick p and refreshes the leaf's arg-max.
    #[inline(always)]
    fn update_leaf(
        &mut self,
        pts: &SoaPoints,
        leaf: usize,
        p: [f64; 3],
        lower: &impl Lower,
    ) -> u64 {
        let n = pts.len();
        let (s, e) = ((leaf * LEAF).min(n), ((leaf + 1) * LEAF).min(n));
        let (best, best_i) = lower(
            &mut self.min_d[s..e],
            &pts.xs[s..e],
            &pts.ys[s..e],
            &pts.zs[s..e],
            &pts.idx[s..e],
            p,
        );
        let node = &mut self.leaves[leaf];
        (node.max, node.arg, node.arg_leaf) = if best_i == NONE {
            (-1.0, NONE, NONE)
        } else {
            (best, best_i, leaf as u32)
        };
        (e - s) as u64
    }

    /// Applies the pick at leaf-order position `pos` to every leaf and group that can change.
    #[inline(always)]
    fn apply_pick(
        &mut self,
        pts: &SoaPoints,
        pos: usize,
        stats: &mut FpsStats,
        lower: &impl Lower,
    ) {
        self.min_d[pos] = -1.0;
        let p = pts.point(pos).map(f64::from);
        let pick_leaf = pos / LEAF;
        let pick_group = pick_leaf / GROUP;
        // Counted in locals: through `stats` every count was a store to memory.
        let (mut visited, mut skipped, mut updates) = (0u64, 0u64, 0u64);
        for g in 0..self.groups.len() {
            let group = self.groups[g];
            visited += 1;
            // The pick's own leaf and group must be refreshed (its mark changed); elsewhere the
            // exact bound.
            if g != pick_group && box_dist(p, &group.lo, &group.hi) >= group.max {
                skipped += 1;
                continue;
            }
            let leaves = g * GROUP..((g + 1) * GROUP).min(self.leaves.len());
            for l in leaves.clone() {
                let leaf = self.leaves[l];
                visited += 1;
                if l != pick_leaf && box_dist(p, &leaf.lo, &leaf.hi) >= leaf.max {
                    skipped += 1;
                    continue;
                }
                updates += self.update_leaf(pts, l, p, lower);
            }
            let best = best_of(&self.leaves[leaves]);
            let group = &mut self.groups[g];
            (group.max, group.arg, group.arg_leaf) = (best.max, best.arg, best.arg_leaf);
        }
        stats.nodes_visited += visited;
        stats.nodes_skipped += skipped;
        stats.point_updates += updates;
    }
}

/// Runs the fast FPS on a list of points (their indices are the picks); arguments were checked
/// by `fps::check_args`. The tree's order: Morton order of a coarse grid.
pub(crate) fn run(points: &[[f32; 3]], n: usize, start: usize) -> (Vec<u32>, FpsStats) {
    CELL_ORDERED.with_borrow_mut(|(pts, cells)| {
        let SoaPoints { xs, ys, zs, idx } = pts;
        cell_order_soa(points, cell_bits(points.len()), cells, idx, [xs, ys, zs]);
        let (positions, stats) = run_ordered(pts, n, start);
        (
            positions.iter().map(|&k| pts.idx[k as usize]).collect(),
            stats,
        )
    })
}

/// Runs the fast FPS on points already in an order whose runs of [`LEAF`] make compact boxes
/// (ingest's pixel tiles); `start` is an index of `pts.idx`, and the picks are positions in
/// `pts`. Arguments were checked as `fps::check_args` does.
pub(crate) fn run_ordered(pts: &SoaPoints, n: usize, start: usize) -> (Vec<u32>, FpsStats) {
    TREE.with_borrow_mut(|tree| {
        tree.build(pts);
        run_on(tree, pts, n, start)
    })
}

/// A distance loop (see [`lower_generic`]).
trait Lower: Fn(&mut [f64], &[f32], &[f32], &[f32], &[u32], [f64; 3]) -> (f64, u32) {}
impl<F: Fn(&mut [f64], &[f32], &[f32], &[f32], &[u32], [f64; 3]) -> (f64, u32)> Lower for F {}

/// The picks with the widest distance loop this CPU runs, inlined.
fn run_on(tree: &mut Tree, pts: &SoaPoints, n: usize, start: usize) -> (Vec<u32>, FpsStats) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (just detected), the only requirement.
        return unsafe { run_on_avx2(tree, pts, n, start) };
    }
    run_on_with(tree, pts, n, start, &lower_generic)
}

/// [`run_on_with`] compiled for AVX2, [`lower_avx2`] inlined into it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn run_on_avx2(tree: &mut Tree, pts: &SoaPoints, n: usize, start: usize) -> (Vec<u32>, FpsStats) {
    run_on_with(
        tree,
        pts,
        n,
        start,
        &|md: &mut [f64], xs: &[f32], ys: &[f32], zs: &[f32], idx: &[u32], p: [f64; 3]| {
            lower_avx2(md, xs, ys, zs, idx, p)
        },
    )
}

#[inline(always)]
fn run_on_with(
    tree: &mut Tree,
    pts: &SoaPoints,
    n: usize,
    start: usize,
    lower: &impl Lower,
) -> (Vec<u32>, FpsStats) {
    let mut stats = FpsStats::default();
    let mut picks = Vec::with_capacity(n);
    let Some(mut pos) = pts.idx.iter().position(|&i| i as usize == start) else {
        return (picks, stats); // unreachable: start < points.len() is checked
    };
    loop {
        picks.push(pos as u32);
        if picks.len() == n {
            break;
        }
        tree.apply_pick(pts, pos, &mut stats, lower);
        let best = best_of(&tree.groups);
        if best.arg == NONE {
            break; // unreachable while n <= points.len()
        }
        // The pick's position: where its leaf holds its index.
        let s = best.arg_leaf as usize * LEAF;
        let e = (s + LEAF).min(pts.len());
        let Some(k) = pts.idx[s..e].iter().position(|&i| i == best.arg) else {
            break; // unreachable: a leaf's arg is one of its points
        };
        pos = s + k;
    }
    (picks, stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::dist2;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Both loops (the plain one and, where the CPU has it, AVX2) lower every m to exactly the
    /// definition's `min(m, dist2(q, p))` and return the exact maximum, on leaves of every length
    /// up to two full lane groups past LEAF, with selected points (-1) and ties mixed in.
    #[test]
    fn lower_loops_equal_the_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut loops: Vec<LowerFn> = vec![lower_generic];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            loops.push(pick_lower());
        } else {
            eprintln!(
                "skipped: the AVX2 loop (no AVX2 on this CPU); the plain loop is checked alone"
            );
        }
        for len in 1..=LEAF + 2 * LANES + 3 {
            let pts: Vec<[f32; 3]> = (0..len)
                .map(|_| [0, 1, 2].map(|_| rng.random_range(-2.0f32..2.0)))
                .collect();
            let mut pts = pts;
            let p = [rng.random_range(-2.0f32..2.0), 0.25, 1.5];
            let mut m0: Vec<f64> = (0..len)
                .map(|k| match k % 5 {
                    0 => -1.0,
                    1 => f64::INFINITY,
                    _ => rng.random_range(0.0..8.0),
                })
                .collect();
            // Duplicate points with equal min-distances: ties.
            for k in (3..len.saturating_sub(1)).step_by(7) {
                pts[k + 1] = pts[k];
                m0[k + 1] = m0[k];
            }
            let want: Vec<f64> = m0
                .iter()
                .zip(&pts)
                .map(|(&m, q)| {
                    let d = dist2(q, &p);
                    if d < m { d } else { m }
                })
                .collect();
            let want_max = want.iter().fold(-1.0f64, |a, &b| a.max(b));
            // Shuffled original indices; ties at the maximum go to the lowest.
            let mut idx: Vec<u32> = (0..len as u32).map(|i| i * 7 % 1009).collect();
            idx.reverse();
            let want_i = (0..len)
                .filter(|&k| want[k] == want_max && want_max >= 0.0)
                .map(|k| idx[k])
                .min()
                .unwrap_or(NONE);
            let axis = |a: usize| pts.iter().map(|q| q[a]).collect::<Vec<f32>>();
            let (xs, ys, zs) = (axis(0), axis(1), axis(2));
            for lower in &loops {
                let mut md = m0.clone();
                // SAFETY: the loops were picked for this CPU.
                let got = unsafe { lower(&mut md, &xs, &ys, &zs, &idx, p.map(f64::from)) };
                assert_eq!(md, want, "len {len}");
                let want_max = if want_i == NONE { -1.0 } else { want_max };
                assert_eq!(got, (want_max, want_i), "len {len}");
            }
        }
    }

    /// The SSE bounds equal the plain min and max on every length past two vectors, the extreme
    /// in any lane or in the scalar tail, signed zeros and infinities included.
    #[test]
    fn f32_bounds_equal_the_plain_min_and_max() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for len in 1..=11 {
            for at in 0..len {
                let mut v: Vec<f32> = (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                for (extreme, want_lo) in [(-5.0f32, true), (5.0, false), (f32::INFINITY, false)] {
                    let keep = v[at];
                    v[at] = extreme;
                    let lo = v.iter().fold(f32::INFINITY, |a, &b| a.min(b));
                    let hi = v.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
                    assert_eq!(f32_bounds(&v), (lo, hi), "len {len} at {at}");
                    assert_eq!(if want_lo { lo } else { hi }, extreme);
                    v[at] = keep;
                }
            }
            let zeros = vec![-0.0f32; len];
            let (lo, hi) = f32_bounds(&zeros);
            assert_eq!((lo, hi), (0.0, 0.0), "len {len}");
        }
    }
}
