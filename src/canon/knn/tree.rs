//! kNN of large clouds with kiddo, re-checked in f64 (see the parent module's doc).

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use super::{KnnError, KnnStats, check, dist2, exact_scan};

/// Relative margin between the f64 distance of the q-th neighbour and kiddo's f32 distance to its
/// last candidate: f32 rounding of kiddo's distances and of its pruning bounds is a few ulps
/// (~1e-7 relative); 2^-16 is about 250 ulps.
const KIDDO_MARGIN: f64 = 1.0 / 65536.0;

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
