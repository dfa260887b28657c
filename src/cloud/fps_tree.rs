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
//! the grouping is chosen for speed: points sorted by a 24-bit Morton code
//! ([`crate::geometry::morton::morton_order`]), cut into leaves of `LEAF` consecutive points stored as structure-of-arrays, and an
//! implicit complete binary tree over the leaves (node i has children 2i and 2i + 1).

use super::fps::FpsStats;
use std::cell::RefCell;

use crate::geometry::morton::{MortonScratch, morton_order_into};

/// Leaf size: small enough to prune finely, large enough that box tests stay cheap.
const LEAF: usize = 64;
/// Marks "no point" in a node's arg (every point of the node is selected, or none exists).
const NONE: u32 = u32::MAX;
#[derive(Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Largest min-distance of the node's unselected points (-1 if none, +inf before any pick).
    max: f64,
    /// Original index of that point (the lowest one on ties), and its position in leaf order.
    arg: u32,
    arg_pos: u32,
}

impl Node {
    const EMPTY: Node = Node {
        lo: [f64::INFINITY; 3],
        hi: [f64::NEG_INFINITY; 3],
        max: -1.0,
        arg: NONE,
        arg_pos: NONE,
    };
}

struct Tree {
    /// Implicit tree: root 1, children 2i and 2i + 1, leaves `first_leaf..2 * first_leaf`.
    nodes: Vec<Node>,
    first_leaf: usize,
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    idx: Vec<u32>,
    min_d: Vec<f64>,
    lower: LowerFn,
    morton: MortonScratch,
    /// `apply_pick`'s visit order and stack.
    visit: Vec<usize>,
    stack: Vec<usize>,
}

/// `m = min(m, dist2(q, p))` over a leaf's points (SoA slices of one length).
type LowerFn = fn(&mut [f64], &[f32], &[f32], &[f32], [f64; 3]);

/// The one loop body: the expression of `dist2(q, p)`, branch-free so that it vectorizes. Wider
/// vectors change nothing in the result: every lane does the same IEEE operations (no FMA: Rust
/// never contracts a * b + c).
#[inline(always)]
fn lower_body(md: &mut [f64], xs: &[f32], ys: &[f32], zs: &[f32], p: [f64; 3]) {
    for (((m, &x), &y), &z) in md.iter_mut().zip(xs).zip(ys).zip(zs) {
        let dx = f64::from(x) - p[0];
        let dy = f64::from(y) - p[1];
        let dz = f64::from(z) - p[2];
        let d = dx * dx + dy * dy + dz * dz;
        *m = if d < *m { d } else { *m };
    }
}

fn lower_generic(md: &mut [f64], xs: &[f32], ys: &[f32], zs: &[f32], p: [f64; 3]) {
    lower_body(md, xs, ys, zs, p);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lower_avx2(md: &mut [f64], xs: &[f32], ys: &[f32], zs: &[f32], p: [f64; 3]) {
    lower_body(md, xs, ys, zs, p);
}

/// The widest loop this CPU runs (checked once per FPS call).
fn pick_lower() -> LowerFn {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (just detected), the only requirement of `lower_avx2`.
        return |md, xs, ys, zs, p| unsafe { lower_avx2(md, xs, ys, zs, p) };
    }
    lower_generic
}

impl Tree {
    fn empty() -> Tree {
        Tree {
            nodes: Vec::new(),
            first_leaf: 1,
            xs: Vec::new(),
            ys: Vec::new(),
            zs: Vec::new(),
            idx: Vec::new(),
            min_d: Vec::new(),
            lower: lower_generic,
            morton: MortonScratch::default(),
            visit: Vec::new(),
            stack: Vec::new(),
        }
    }

    /// Builds the tree over `points` in this tree's buffers (reused: see [`TREE`]). The caller
    /// guarantees 1 <= points.len() <= u32::MAX and finite coordinates.
    fn build(&mut self, points: &[[f32; 3]]) {
        morton_order_into(points, &mut self.morton, &mut self.idx);
        let n = points.len();
        let (xs, ys, zs) = (&mut self.xs, &mut self.ys, &mut self.zs);
        for v in [&mut *xs, &mut *ys, &mut *zs] {
            v.clear();
        }
        for &i in &self.idx {
            let p = points[i as usize];
            xs.push(p[0]);
            ys.push(p[1]);
            zs.push(p[2]);
        }
        let n_leaves = n.div_ceil(LEAF);
        let first_leaf = n_leaves.next_power_of_two();
        let nodes = &mut self.nodes;
        nodes.clear();
        nodes.resize(2 * first_leaf, Node::EMPTY);
        for (leaf, node) in nodes[first_leaf..first_leaf + n_leaves]
            .iter_mut()
            .enumerate()
        {
            let (s, e) = (leaf * LEAF, ((leaf + 1) * LEAF).min(n));
            for k in s..e {
                let c = [xs[k], ys[k], zs[k]].map(f64::from);
                for (a, &v) in c.iter().enumerate() {
                    node.lo[a] = node.lo[a].min(v);
                    node.hi[a] = node.hi[a].max(v);
                }
            }
            node.max = f64::INFINITY;
        }
        for id in (1..first_leaf).rev() {
            let (l, r) = (nodes[2 * id], nodes[2 * id + 1]);
            let node = &mut nodes[id];
            for a in 0..3 {
                node.lo[a] = l.lo[a].min(r.lo[a]);
                node.hi[a] = l.hi[a].max(r.hi[a]);
            }
            node.max = l.max.max(r.max);
        }
        self.first_leaf = first_leaf;
        self.min_d.clear();
        self.min_d.resize(n, f64::INFINITY);
        self.lower = pick_lower();
    }
}

thread_local! {
    /// The tree of the cloud being sampled, its buffers reused from call to call (issue 13
    /// item 2: ingest samples every frame, and fresh cloud-sized buffers cost page faults).
    /// Every buffer is rebuilt from the points by `build`, so nothing carries over but capacity:
    /// about 45 bytes a point of the largest cloud this thread sampled.
    static TREE: RefCell<Tree> = RefCell::new(Tree::empty());
}

/// Squared distance from p to the box, with the operations of `geometry::dist2` (see module doc).
/// An empty box (lo = +inf) is infinitely far.
#[inline]
fn box_dist(p: [f64; 3], lo: &[f64; 3], hi: &[f64; 3]) -> f64 {
    let gap = |a: usize| {
        if p[a] < lo[a] {
            lo[a] - p[a]
        } else if p[a] > hi[a] {
            p[a] - hi[a]
        } else {
            0.0
        }
    };
    let (gx, gy, gz) = (gap(0), gap(1), gap(2));
    gx * gx + gy * gy + gz * gz
}

/// `a` beats `b`: larger max, or equal max and lower original index.
#[inline]
fn better(a: &Node, b: &Node) -> bool {
    a.max > b.max || (a.max == b.max && a.arg < b.arg)
}

impl Tree {
    /// Lowers the min-distances of a leaf's points with pick p and refreshes the leaf's arg-max.
    fn update_leaf(&mut self, leaf: usize, p: [f64; 3]) -> u64 {
        let n = self.xs.len();
        let (s, e) = ((leaf * LEAF).min(n), ((leaf + 1) * LEAF).min(n));
        let md = &mut self.min_d[s..e];
        (self.lower)(md, &self.xs[s..e], &self.ys[s..e], &self.zs[s..e], p);
        // Morton order is not index order: ties are broken on the original index explicitly.
        let (mut best, mut best_i, mut best_k) = (-0.5, NONE, NONE as usize);
        for (k, (&m, &i)) in md.iter().zip(&self.idx[s..e]).enumerate() {
            if m > best || (m == best && i < best_i) {
                (best, best_i, best_k) = (m, i, k);
            }
        }
        let node = &mut self.nodes[self.first_leaf + leaf];
        if best_i == NONE {
            *node = Node {
                max: -1.0,
                arg: NONE,
                arg_pos: NONE,
                ..*node
            };
        } else {
            *node = Node {
                max: best,
                arg: best_i,
                arg_pos: (s + best_k) as u32,
                ..*node
            };
        }
        (e - s) as u64
    }

    /// Applies the pick at leaf-order position `pos` to every node that can change.
    fn apply_pick(
        &mut self,
        pos: usize,
        order: &mut Vec<usize>,
        stack: &mut Vec<usize>,
        stats: &mut FpsStats,
    ) {
        self.min_d[pos] = -1.0;
        let p = [self.xs[pos], self.ys[pos], self.zs[pos]].map(f64::from);
        let pick_leaf = self.first_leaf + pos / LEAF;
        let leaf_level = self.first_leaf.trailing_zeros();
        order.clear();
        stack.clear();
        stack.push(1);
        while let Some(id) = stack.pop() {
            let node = self.nodes[id];
            stats.nodes_visited += 1;
            let level = usize::BITS - 1 - id.leading_zeros();
            // The pick's own path must be refreshed (its mark changed); elsewhere the exact bound.
            let holds_pick = pick_leaf >> (leaf_level - level) == id;
            if !holds_pick && box_dist(p, &node.lo, &node.hi) >= node.max {
                stats.nodes_skipped += 1;
                continue;
            }
            if id >= self.first_leaf {
                stats.point_updates += self.update_leaf(id - self.first_leaf, p);
            } else {
                order.push(id);
                stack.push(2 * id + 1);
                stack.push(2 * id);
            }
        }
        // Children come after their parent in visit order: refresh bottom-up.
        for &id in order.iter().rev() {
            let (l, r) = (self.nodes[2 * id], self.nodes[2 * id + 1]);
            let win = if better(&l, &r) { l } else { r };
            let node = &mut self.nodes[id];
            (node.max, node.arg, node.arg_pos) = (win.max, win.arg, win.arg_pos);
        }
    }
}

/// Runs the fast FPS; arguments were checked by `fps::check_args`.
pub(crate) fn run(points: &[[f32; 3]], n: usize, start: usize) -> (Vec<u32>, FpsStats) {
    TREE.with_borrow_mut(|tree| {
        tree.build(points);
        run_on(tree, n, start)
    })
}

fn run_on(tree: &mut Tree, n: usize, start: usize) -> (Vec<u32>, FpsStats) {
    let mut stats = FpsStats::default();
    let mut picks = Vec::with_capacity(n);
    let Some(mut pos) = tree.idx.iter().position(|&i| i as usize == start) else {
        return (picks, stats); // unreachable: start < points.len() is checked
    };
    let (mut order, mut stack) = (
        std::mem::take(&mut tree.visit),
        std::mem::take(&mut tree.stack),
    );
    loop {
        picks.push(tree.idx[pos]);
        if picks.len() == n {
            break;
        }
        tree.apply_pick(pos, &mut order, &mut stack, &mut stats);
        let root = tree.nodes[1];
        if root.arg == NONE {
            break; // unreachable while n <= points.len()
        }
        pos = root.arg_pos as usize;
    }
    (tree.visit, tree.stack) = (order, stack);
    (picks, stats)
}
