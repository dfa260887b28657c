//! k nearest neighbours of every point of a (canonical) cloud, for the encoder's local features.
//!
//! Definition (ARCHITECTURE.md "Canonicalization"): for point i, the `q` indices j (the point itself
//! included) with the smallest `d(i, j) = dx² + dy² + dz²`, computed in f64 from the f32
//! coordinates in that order of summation ([`dist2`]), ties broken by the lower index; listed in
//! increasing (d, j). A duplicate point at a lower index therefore comes before the point itself.
//! Every path below returns exactly this, for any input (tests compare them with [`knn_exact`]).
//!
//! Two exact algorithms, chosen by size:
//! - up to [`CHUNKS_MAX_POINTS`] points, [`knn_chunks`]: per query, f32 distances in SIMD over
//!   the box-pruned chunks of 16 points near it keep a handful of candidates; their f32 order is
//!   the answer unless two are too close to call, when f64 decides (module [`chunks`]).
//! - larger clouds, kiddo ([`knn_tree`]): `q + 1` candidates from an f32 tree, re-scored in f64
//!   and re-sorted; the set is accepted only when the q-th f64 distance lies clearly below
//!   kiddo's f32 distance to its last candidate, so that every point kiddo did not return is
//!   strictly farther whatever its rounding; otherwise (ties or near-ties at the q-th place)
//!   that query falls back to an exact scan of all points (module [`tree`]).

mod chunks;
mod tree;

pub use chunks::knn_chunks;
pub use tree::knn_tree;

/// The largest cloud whose indices fit `u16`.
pub const MAX_POINTS: usize = u16::MAX as usize;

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

// The f64 squared distance of the definition (the one FPS uses too).
use crate::geometry::dist2;

/// Clouds up to this size take [`knn_chunks`] (each query tests every chunk's box: O(N / 16)),
/// larger ones the kd-tree.
/// Measured in `benches/canon.rs` (one thread, q = 10).
pub const CHUNKS_MAX_POINTS: usize = 4096;

/// Counts of how queries were answered (for tests and benches).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct KnnStats {
    /// Queries answered by [`knn_chunks`].
    pub chunks: usize,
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
    if points.len() <= CHUNKS_MAX_POINTS {
        let v = knn_chunks(points, q)?;
        let stats = KnnStats {
            chunks: points.len(),
            ..KnnStats::default()
        };
        Ok((v, stats))
    } else {
        knn_tree(points, q)
    }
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

pub(crate) fn check(points: &[[f32; 3]], q: usize) -> Result<(), KnnError> {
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
pub(crate) fn exact_scan(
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
        assert_eq!(knn_chunks(&pts, 10).unwrap(), exact);
        let (nn, stats) = knn_tree(&pts, 10).unwrap();
        assert_eq!(nn, exact);
        assert_eq!(stats.from_tree + stats.exact_scans, pts.len());
        assert!(stats.exact_scans > 0 && stats.from_tree > 0, "{stats:?}");
    }

    #[test]
    fn extreme_scales_match_the_exact_scan() {
        // Distances that underflow f32 (1e-20 m apart: squares below 2^-126) or come near its
        // largest value, a cloud of one repeated point, and every q up to n.
        let base: Vec<[f32; 3]> = (0..67u32)
            .map(|i| {
                let h = i.wrapping_mul(2_654_435_761);
                [
                    (h % 97) as f32,
                    ((h >> 8) % 89) as f32,
                    ((h >> 16) % 13) as f32,
                ]
            })
            .collect();
        for scale in [1e-20f32, 1e-3, 1.0, 1e17] {
            let pts: Vec<[f32; 3]> = base.iter().map(|p| p.map(|v| v * scale)).collect();
            for q in [1, 2, 10, 17, 66, 67] {
                let exact = knn_exact(&pts, q).unwrap();
                assert_eq!(knn_chunks(&pts, q).unwrap(), exact, "scale {scale} q {q}");
                assert_eq!(knn_tree(&pts, q).unwrap().0, exact, "scale {scale} q {q}");
            }
        }
        let same = vec![[0.25f32, -1.0, 3.0]; 40];
        let want: Vec<u16> = (0..40).flat_map(|_| 0..5u16).collect();
        assert_eq!(knn_chunks(&same, 5).unwrap(), want);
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
