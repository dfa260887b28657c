//! k nearest neighbours of every point of a (canonical) cloud, for the encoder's local features.
//!
//! Definition (DESIGN.md "Canonicalization"): for point i, the `q` indices j (the point itself
//! included) with the smallest `d(i, j) = dx² + dy² + dz²`, computed in f64 from the f32
//! coordinates in that order of summation ([`dist2`]), ties broken by the lower index; listed in
//! increasing (d, j). A duplicate point at a lower index therefore comes before the point itself.
//! Every path below returns exactly this, for any input (tests compare them with [`knn_exact`]).
//!
//! Two exact algorithms, chosen by size:
//! - up to [`SWEEP_MAX_POINTS`] points, a sorted sweep ([`knn_sweep`]): points sorted along the
//!   axis of largest spread (for a canonical cloud the principal axis); each query walks outwards
//!   from its own position in blocks of 8, alternately below and above, and stops on a side when
//!   the squared gap along the axis exceeds its current q-th distance (the axis term alone bounds `d` from below, also in
//!   floating point: adding non-negative terms never rounds below a term). For a few hundred
//!   points this visits a thin slab and beats a tree, whose per-query overhead dominates there.
//! - larger clouds, kiddo ([`knn_tree`]): `q + 1` candidates from an f32 tree, re-scored in f64
//!   and re-sorted; the set is accepted only when the q-th f64 distance lies clearly below
//!   kiddo's f32 distance to its last candidate, so that every point kiddo did not return is
//!   strictly farther whatever its rounding; otherwise (ties or near-ties at the q-th place)
//!   that query falls back to an exact scan of all points.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// The largest cloud whose indices fit `u16`.
pub const MAX_POINTS: usize = u16::MAX as usize;

/// Relative margin between the f64 distance of the q-th neighbour and kiddo's f32 distance to its
/// last candidate: f32 rounding of kiddo's distances and of its pruning bounds is a few ulps
/// (~1e-7 relative); 2^-16 is about 250 ulps.
const KIDDO_MARGIN: f64 = 1.0 / 65536.0;

/// Why neighbours could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KnnError {
    #[error("{points} points: neighbour indices are u16, at most {MAX_POINTS} points")]
    TooManyPoints { points: usize },
    #[error("{q} neighbours asked of a cloud of {points} points (q must be in 1..=points)")]
    BadQ { q: usize, points: usize },
    #[error("non-finite point at index {0}")]
    NonFinite(usize),
    #[error("kd-tree: {0}")]
    Tree(String),
}

/// The f64 squared distance of the definition.
#[inline]
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let dx = f64::from(a[0]) - f64::from(b[0]);
    let dy = f64::from(a[1]) - f64::from(b[1]);
    let dz = f64::from(a[2]) - f64::from(b[2]);
    dx * dx + dy * dy + dz * dz
}

/// Clouds up to this size take the sorted sweep, larger ones the kd-tree. Measured (one thread,
/// q = 10): on uniform 0.5 x 0.3 x 0.1 m clouds the sweep is ~1.3x faster at 256 points, even at
/// 1024, 1.7x slower at 4096; on the canonical clouds of `benches/canon.rs` ~1.2x faster at 256.
pub const SWEEP_MAX_POINTS: usize = 1024;

/// Counts of how queries were answered (for tests and benches).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct KnnStats {
    /// Queries answered by the sorted sweep.
    pub swept: usize,
    /// Queries answered from kiddo's candidates.
    pub from_tree: usize,
    /// Queries that fell back to the exact scan (ties or near-ties at the q-th place).
    pub exact_scans: usize,
}

/// The neighbours of every point: `N * q` indices, row i = point i's neighbours.
pub fn knn(points: &[[f32; 3]], q: usize) -> Result<Vec<u16>, KnnError> {
    knn_with_stats(points, q).map(|(v, _)| v)
}

/// [`knn`], with counts of how the queries were answered.
pub fn knn_with_stats(points: &[[f32; 3]], q: usize) -> Result<(Vec<u16>, KnnStats), KnnError> {
    if points.len() <= SWEEP_MAX_POINTS {
        let v = knn_sweep(points, q)?;
        let stats = KnnStats {
            swept: points.len(),
            ..KnnStats::default()
        };
        Ok((v, stats))
    } else {
        knn_tree(points, q)
    }
}

/// The axis (0, 1, 2) along which the points spread most (variance in f64).
fn widest_axis(points: &[[f32; 3]]) -> usize {
    let n = points.len().max(1) as f64;
    let mut mean = [0f64; 3];
    for p in points {
        for k in 0..3 {
            mean[k] += f64::from(p[k]);
        }
    }
    let mean = mean.map(|m| m / n);
    let mut var = [0f64; 3];
    for p in points {
        for k in 0..3 {
            let d = f64::from(p[k]) - mean[k];
            var[k] += d * d;
        }
    }
    if var[0] >= var[1] && var[0] >= var[2] {
        0
    } else if var[1] >= var[2] {
        1
    } else {
        2
    }
}

/// Points per block of the sweep: distances of a block are computed together (vectorizable),
/// and a side stops at the first block whose nearest gap already exceeds the q-th distance.
const BLOCK: usize = 8;

/// The q best candidates of one query, sorted by (d, j), kept by insertion.
struct Best {
    d: Vec<f64>,
    j: Vec<u16>,
    len: usize,
    /// The q-th (d, j) once full; +inf before.
    worst: f64,
    worst_j: u16,
}

impl Best {
    fn new(q: usize) -> Best {
        Best {
            d: vec![0.0; q],
            j: vec![0; q],
            len: 0,
            worst: f64::INFINITY,
            worst_j: u16::MAX,
        }
    }

    fn reset(&mut self) {
        self.len = 0;
        self.worst = f64::INFINITY;
        self.worst_j = u16::MAX;
    }

    /// Inserts (d, j) if it is among the q best so far (each j is offered at most once).
    #[inline]
    fn offer(&mut self, d: f64, j: u16) {
        if d > self.worst || (d == self.worst && j > self.worst_j) {
            return;
        }
        let q = self.d.len();
        // Invariant: len <= q, so k < q and k - 1 < len.
        let mut k = self.len.min(q - 1);
        while k > 0 && (self.d[k - 1] > d || (self.d[k - 1] == d && self.j[k - 1] > j)) {
            self.d[k] = self.d[k - 1];
            self.j[k] = self.j[k - 1];
            k -= 1;
        }
        self.d[k] = d;
        self.j[k] = j;
        if self.len < q {
            self.len += 1;
        }
        if self.len == q {
            self.worst = self.d[q - 1];
            self.worst_j = self.j[q - 1];
        }
    }
}

/// The sorted sweep (see the module doc). Any size up to [`MAX_POINTS`]; O(N log N + N s) for
/// s points in a query's slab (s = N for a cloud flat across the sweep axis).
pub fn knn_sweep(points: &[[f32; 3]], q: usize) -> Result<Vec<u16>, KnnError> {
    check(points, q)?;
    let n = points.len();
    let axis = widest_axis(points);
    // `check` bounds n by u16::MAX, so every index fits u16.
    let mut order: Vec<u16> = (0..n).map(|j| j as u16).collect();
    let coord = |j: u16| points.get(usize::from(j)).map_or(0.0, |p| p[axis]);
    order.sort_unstable_by(|&a, &b| coord(a).total_cmp(&coord(b)).then(a.cmp(&b)));
    // Sorted structure-of-arrays in f64 (exact widening); the distance is summed in x, y, z
    // order as `dist2` does, the sweep axis is only used for the gap bound.
    let widen = |k: usize| -> Vec<f64> {
        order
            .iter()
            .map(|&j| points.get(usize::from(j)).map_or(0.0, |p| f64::from(p[k])))
            .collect()
    };
    let (xs, ys, zs) = (widen(0), widen(1), widen(2));
    let keys = match axis {
        0 => &xs,
        1 => &ys,
        _ => &zs,
    };
    let mut out = vec![0u16; n * q];
    let mut best = Best::new(q);
    let mut dist = [0f64; BLOCK];
    for (at, &i) in order.iter().enumerate() {
        best.reset();
        let (x, y, z, key) = (xs[at], ys[at], zs[at], keys[at]);
        // Blocks below end at `down` (exclusive), blocks above start at `up`; the query itself
        // is the last point of the first block below.
        let (mut down, mut up) = (at + 1, at + 1);
        let (mut go_down, mut go_up) = (true, up < n);
        while go_down || go_up {
            if go_down {
                let g = key - keys[down - 1];
                if g * g > best.worst {
                    go_down = false;
                } else {
                    let lo = down.saturating_sub(BLOCK);
                    let m = down - lo;
                    for (k, d) in dist.iter_mut().enumerate().take(m) {
                        let p = lo + k;
                        let (dx, dy, dz) = (x - xs[p], y - ys[p], z - zs[p]);
                        *d = dx * dx + dy * dy + dz * dz;
                    }
                    for k in (0..m).rev() {
                        if dist[k] <= best.worst {
                            best.offer(dist[k], order[lo + k]);
                        }
                    }
                    down = lo;
                    go_down = down > 0;
                }
            }
            if go_up {
                let g = keys[up] - key;
                if g * g > best.worst {
                    go_up = false;
                } else {
                    let hi = (up + BLOCK).min(n);
                    let m = hi - up;
                    for (k, d) in dist.iter_mut().enumerate().take(m) {
                        let p = up + k;
                        let (dx, dy, dz) = (x - xs[p], y - ys[p], z - zs[p]);
                        *d = dx * dx + dy * dy + dz * dz;
                    }
                    for k in 0..m {
                        if dist[k] <= best.worst {
                            best.offer(dist[k], order[up + k]);
                        }
                    }
                    up = hi;
                    go_up = up < n;
                }
            }
        }
        let row = usize::from(i) * q;
        out[row..row + q].copy_from_slice(&best.j);
    }
    Ok(out)
}

/// kiddo's candidates re-checked in f64 (see the module doc).
pub fn knn_tree(points: &[[f32; 3]], q: usize) -> Result<(Vec<u16>, KnnStats), KnnError> {
    let n = points.len();
    check(points, q)?;
    let mut out = Vec::with_capacity(n * q);
    let mut stats = KnnStats::default();
    // With q + 1 >= n every point is a candidate: the exact scan is all there is.
    if q + 1 >= n {
        let mut buf = Vec::with_capacity(n);
        for p in points {
            exact_scan(points, p, q, &mut buf, &mut out);
            stats.exact_scans += 1;
        }
        return Ok((out, stats));
    }
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(points).map_err(|e| KnnError::Tree(e.to_string()))?;
    let want = NonZeroUsize::new(q + 1).ok_or(KnnError::BadQ { q, points: n })?;
    let mut scratch = tree.create_scratch::<SquaredEuclidean<f32>>();
    let mut cand: Vec<(f64, u32)> = Vec::with_capacity(q + 1);
    let mut buf = Vec::with_capacity(n);
    for p in points {
        let found = tree
            .query(p)
            .nearest_n::<SquaredEuclidean<f32>>(want)
            .with_scratch(&mut scratch)
            .execute();
        cand.clear();
        let mut last_f32 = 0f32;
        for r in &found {
            last_f32 = last_f32.max(r.distance);
            let j = r.item as usize;
            let d = points.get(j).map(|b| dist2(p, b)).unwrap_or(f64::INFINITY);
            cand.push((d, r.item));
        }
        cand.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let qth = cand.get(q - 1).map(|c| c.0);
        let accept = found.len() == q + 1
            && qth.is_some_and(|d| d < f64::from(last_f32) * (1.0 - KIDDO_MARGIN));
        if accept {
            out.extend(cand.iter().take(q).map(|c| c.1 as u16));
            stats.from_tree += 1;
        } else {
            exact_scan(points, p, q, &mut buf, &mut out);
            stats.exact_scans += 1;
        }
    }
    Ok((out, stats))
}

/// The definition, by brute force: O(N² log N). The reference for tests.
pub fn knn_exact(points: &[[f32; 3]], q: usize) -> Result<Vec<u16>, KnnError> {
    check(points, q)?;
    let mut out = Vec::with_capacity(points.len() * q);
    let mut buf = Vec::with_capacity(points.len());
    for p in points {
        exact_scan(points, p, q, &mut buf, &mut out);
    }
    Ok(out)
}

fn check(points: &[[f32; 3]], q: usize) -> Result<(), KnnError> {
    let n = points.len();
    if n > MAX_POINTS {
        return Err(KnnError::TooManyPoints { points: n });
    }
    if q == 0 || q > n {
        return Err(KnnError::BadQ { q, points: n });
    }
    if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(KnnError::NonFinite(i));
    }
    Ok(())
}

/// The q nearest of all points to `p`, appended to `out`.
fn exact_scan(
    points: &[[f32; 3]],
    p: &[f32; 3],
    q: usize,
    buf: &mut Vec<(f64, u16)>,
    out: &mut Vec<u16>,
) {
    buf.clear();
    // `check` bounds the length by u16::MAX + 1 indices.
    buf.extend(
        points
            .iter()
            .enumerate()
            .map(|(j, b)| (dist2(p, b), j as u16)),
    );
    let by = |a: &(f64, u16), b: &(f64, u16)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if q < buf.len() {
        buf.select_nth_unstable_by(q - 1, by);
        buf.truncate(q);
    }
    buf.sort_unstable_by(by);
    out.extend(buf.iter().map(|c| c.1));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ties_go_to_the_lower_index() {
        // A unit-spaced line: point 2's neighbours at distance 1 are 1 and 3, at 4 are 0 and 4.
        let pts: Vec<[f32; 3]> = (0..6).map(|i| [i as f32, 0.0, 0.0]).collect();
        let nn = knn(&pts, 5).unwrap();
        assert_eq!(&nn[10..15], &[2, 1, 3, 0, 4]);
        assert_eq!(nn, knn_exact(&pts, 5).unwrap());
        assert_eq!(knn_tree(&pts, 5).unwrap().0, nn);
        // A duplicate at a lower index comes before the point itself.
        let dup = vec![[0.5f32, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]];
        assert_eq!(knn(&dup, 2).unwrap(), vec![0, 2, 1, 0, 0, 2]);
        assert_eq!(knn_tree(&dup, 2).unwrap().0, vec![0, 2, 1, 0, 0, 2]);
    }

    #[test]
    fn grid_ties_match_the_exact_scan() {
        // A 8 x 8 x 4 grid: every distance is tied many times; the tree answers some queries
        // and the near-tie check sends the others to the exact scan.
        let mut pts = Vec::new();
        for i in 0..8 {
            for j in 0..8 {
                for k in 0..4 {
                    pts.push([i as f32 * 0.01, j as f32 * 0.01, k as f32 * 0.01]);
                }
            }
        }
        let exact = knn_exact(&pts, 10).unwrap();
        assert_eq!(knn_sweep(&pts, 10).unwrap(), exact);
        let (nn, stats) = knn_tree(&pts, 10).unwrap();
        assert_eq!(nn, exact);
        assert_eq!(stats.from_tree + stats.exact_scans, pts.len());
        assert!(stats.exact_scans > 0 && stats.from_tree > 0, "{stats:?}");
    }

    #[test]
    fn bad_inputs_are_errors() {
        let pts = vec![[0f32; 3]; 4];
        assert_eq!(knn(&pts, 0), Err(KnnError::BadQ { q: 0, points: 4 }));
        assert_eq!(knn(&pts, 5), Err(KnnError::BadQ { q: 5, points: 4 }));
        let mut bad = pts.clone();
        bad[2][1] = f32::NAN;
        assert_eq!(knn(&bad, 2), Err(KnnError::NonFinite(2)));
        let big = vec![[0f32; 3]; MAX_POINTS + 1];
        assert!(matches!(knn(&big, 2), Err(KnnError::TooManyPoints { .. })));
    }
}
