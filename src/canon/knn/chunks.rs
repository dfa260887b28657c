//! The kNN of clouds of up to a few thousand points: per query, f32 distances in SIMD over the
//! chunks of 16 points near it keep a handful of candidates, and their f32 order is the answer
//! unless two of them are too close to call, when f64 decides (the definition in the parent
//! module). For such sizes a flat pass with box pruning beats a tree, whose branches and
//! bookkeeping per query cost more than the distances they save.
//!
//! The points are in Morton order, in chunks of 16 consecutive positions with their boxes. Per
//! query, in that order (so that consecutive queries are close):
//! 1. thresholds `τ_k = LADDER[k] · t'`, `t'` the previous query's q-th f32 distance;
//! 2. every chunk whose box is within `cut(τ_3)` (below): its f32 distances `(dx² + dy²) + dz²`,
//!    the points within `cut(τ_3)` kept, and those within each `τ_k` counted;
//! 3. the smallest `τ_k` with q points within it decides (when none has, the ladder is raised
//!    and step 2 repeated); the kept points within `cut(τ_k)` are the candidates;
//! 4. the candidates sorted by f32 distance. Two f32 distances more than a cut apart are in the
//!    same order in f64; so when no two of the first q + 1 are that close, the first q are the
//!    answer. Otherwise (a near-tie: duplicates, grids) the candidates within `cut(t)`, `t` the
//!    q-th f32 distance, are re-scored in f64 and sorted by (d, index).
//!
//! Rounding: an f32 distance is within `2^-20 · d + 1e-37` of the exact one (six roundings of at
//! most 2^-24 relative each, plus underflow of at most a few 2^-149 steps), and the f64
//! distance of the definition within 2^-50 of it; so with `t` the q-th smallest f32 distance,
//! the q-th f64 distance is at most `(t + 1e-37)(1 + 2^-20)`, and any point at or below that in
//! f64 has an f32 distance at most `(t + 1e-37)(1 + 3 · 2^-20) + 1e-37`. [`cut`] rounds that up
//! generously, in f32. With `τ >= t`, `cut(τ) >= cut(t)`: the candidates hold every point that
//! can be among the q nearest. Conversely `d32_b > cut(d32_a)` implies `d64_b > d64_a`. A box's
//! distance uses the point formula with each difference clamped at 0; rounding is monotone, so
//! it never exceeds the f32 distance of a point inside, and a skipped chunk holds no candidate.

use super::{KnnError, check, dist2};
use crate::geometry::morton::morton_order;

/// Points per chunk, each chunk with its box: two AVX2 registers.
const CHUNK: usize = 16;

/// `cut(t) = t · CUT_SCALE + CUT_ADD` in f32 is at least the bound of the module doc:
/// `1 + 2^-17` exceeds `1 + 3 · 2^-20` plus an f32 rounding of the product, and `4e-37`
/// exceeds twice `1e-37` plus an f32 rounding of the sum.
const CUT_SCALE: f32 = 1.0 + 1.0 / 131072.0;
const CUT_ADD: f32 = 4e-37;

/// The f32 distance up to which a point may still be among the q nearest, when the q-th
/// smallest f32 distance is `t` (module doc). Monotone in `t`; +inf stays +inf.
#[inline(always)]
fn cut(t: f32) -> f32 {
    t * CUT_SCALE + CUT_ADD
}

/// The points in Morton order as structure of arrays padded to whole chunks (padding at x =
/// NaN: its distance is NaN, which no threshold test keeps). Consecutive queries are then
/// close, so that the previous query's q-th distance is a good guess for the next.
struct Soa {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// The original index of each position (padding 0).
    index: Vec<u16>,
    /// Per chunk, its box: `[lo x, lo y, lo z, hi x, hi y, hi z]`, each padded to a multiple
    /// of 8 chunks (one AVX2 register of boxes) with empty boxes (lo = +inf, hi = -inf), whose
    /// distance is +inf.
    boxes: [Vec<f32>; 6],
    /// Chunks holding points.
    chunks: usize,
    /// Sum of the squared extents of the cloud's bounding box.
    diagonal2: f32,
}

impl Soa {
    fn new(points: &[[f32; 3]]) -> Soa {
        let n = points.len();
        let padded = n.div_ceil(CHUNK) * CHUNK;
        let order = morton_order(points);
        let mut x = Vec::with_capacity(padded);
        let mut y = Vec::with_capacity(padded);
        let mut z = Vec::with_capacity(padded);
        let mut index = Vec::with_capacity(padded);
        for &i in &order {
            let p = points[i as usize];
            x.push(p[0]);
            y.push(p[1]);
            z.push(p[2]);
            // `check` bounds n by u16::MAX + 1, so every index fits u16.
            index.push(i as u16);
        }
        x.resize(padded, f32::NAN);
        y.resize(padded, 0.0);
        z.resize(padded, 0.0);
        index.resize(padded, 0);
        let chunks = padded / CHUNK;
        let mut boxes: [Vec<f32>; 6] = [0; 6].map(|k| {
            let empty = if k < 3 {
                f32::INFINITY
            } else {
                f32::NEG_INFINITY
            };
            vec![empty; chunks.div_ceil(8) * 8]
        });
        for (k, col) in [&x, &y, &z].into_iter().enumerate() {
            for (c, chunk) in col[..n].chunks(CHUNK).enumerate() {
                let (lo, hi) = chunk
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                        (if v < lo { v } else { lo }, if v > hi { v } else { hi })
                    });
                boxes[k][c] = lo;
                boxes[k + 3][c] = hi;
            }
        }
        let extent = |k: usize| {
            let lo = boxes[k][..chunks]
                .iter()
                .fold(f32::INFINITY, |a, &v| a.min(v));
            let hi = boxes[k + 3][..chunks]
                .iter()
                .fold(f32::NEG_INFINITY, |a, &v| a.max(v));
            f64::from(hi) - f64::from(lo)
        };
        let diagonal2 = (0..3).map(|k| extent(k).powi(2)).sum::<f64>() as f32;
        Soa {
            x,
            y,
            z,
            index,
            boxes,
            chunks,
            diagonal2,
        }
    }
}

/// The f32 squared distance from `p` to a box: per axis the gap `lo - v` or `v - hi` clamped
/// at 0, then `(gx² + gy²) + gz²`, the point formula's order. Rounding is monotone and the
/// gap never exceeds `|x - v|` for a point x in the box, so the box's distance never exceeds
/// any of its points' distances: a box beyond `keep` holds no point within it.
#[inline(always)]
fn box_dist(b: [f32; 6], p: [f32; 3]) -> f32 {
    let g = |k: usize| (b[k] - p[k]).max(p[k] - b[k + 3]).max(0.0);
    let (gx, gy, gz) = (g(0), g(1), g(2));
    gx * gx + gy * gy + gz * gz
}

/// Thresholds tried at once, increasing: the previous query's q-th f32 distance times these.
/// The smallest that holds q points decides, so that about a dozen candidates remain; a second
/// pass is needed only when the q-th distance grows by more than the last factor from one
/// query to the next.
const LADDER: [f32; 4] = [0.9, 1.1, 1.3, 1.6];

/// The points within `keep` of one query as [`key`]s, in position order, and how many lie
/// within each threshold of the ladder.
struct Kept {
    keys: Vec<u64>,
    len: usize,
    within: [u32; 4],
}

/// Keeps the points whose f32 distance `(dx² + dy²) + dz²` to `p` is at most `keep`, in
/// position order, skipping chunks whose box is beyond `keep`, and counts those within each
/// `tau[k]` (all <= keep). `kept` has room for every position plus 8.
fn gather_generic(s: &Soa, p: [f32; 3], tau: &[f32; 4], keep: f32, kept: &mut Kept) {
    let mut m = 0;
    kept.within = [0; 4];
    for c in 0..s.chunks {
        let b = [0, 1, 2, 3, 4, 5].map(|k| s.boxes[k][c]);
        // Real chunks have finite boxes, so the distance is never NaN.
        if box_dist(b, p) > keep {
            continue;
        }
        for at in c * CHUNK..c * CHUNK + CHUNK {
            let (dx, dy, dz) = (s.x[at] - p[0], s.y[at] - p[1], s.z[at] - p[2]);
            let v = dx * dx + dy * dy + dz * dz;
            kept.keys[m] = key(v, at as u32);
            m += usize::from(v <= keep);
            for (w, &t) in kept.within.iter_mut().zip(tau) {
                *w += u32::from(v <= t);
            }
        }
    }
    kept.len = m;
}

/// `COMPRESS[m]` lists the set bits of the 8-bit mask m, lowest first (then zeros): the lane
/// permutation that packs the kept lanes of one AVX2 compare to the front.
#[cfg(target_arch = "x86_64")]
const COMPRESS: [[u32; 8]; 256] = {
    let mut t = [[0u32; 8]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut k, mut l) = (0, 0);
        while l < 8 {
            if m & (1 << l) != 0 {
                t[m][k] = l as u32;
                k += 1;
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// [`gather_generic`] with AVX2, branch-free: 8 distances at a time (the same IEEE operations
/// lane by lane; Rust never contracts a * b + c), one compare, and the kept lanes packed by a
/// table permutation and stored unconditionally.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn gather_avx2(s: &Soa, p: [f32; 3], tau: &[f32; 4], keep: f32, kept: &mut Kept) {
    use std::arch::x86_64::{
        __m128i, _mm256_castps_si256, _mm256_castsi256_si128, _mm256_cvtepu32_epi64,
        _mm256_extracti128_si256, _mm256_or_si256, _mm256_slli_epi64,
    };
    use std::arch::x86_64::{
        __m256i, _CMP_LE_OQ, _mm256_add_epi32, _mm256_add_ps, _mm256_cmp_ps, _mm256_loadu_ps,
        _mm256_loadu_si256, _mm256_movemask_ps, _mm256_mul_ps, _mm256_permutevar8x32_epi32,
        _mm256_permutevar8x32_ps, _mm256_set1_epi32, _mm256_set1_ps, _mm256_setr_epi32,
        _mm256_storeu_si256, _mm256_sub_ps,
    };
    use std::arch::x86_64::{_mm256_max_ps, _mm256_setzero_ps};
    let k = _mm256_set1_ps(keep);
    let t = [0, 1, 2, 3].map(|r| _mm256_set1_ps(tau[r]));
    let (px, py, pz) = (
        _mm256_set1_ps(p[0]),
        _mm256_set1_ps(p[1]),
        _mm256_set1_ps(p[2]),
    );
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let zero = _mm256_setzero_ps();
    let mut m = 0usize;
    let mut within = [0u32; 4];
    let [lx, ly, lz, hx, hy, hz] = &s.boxes;
    for g in 0..lx.len() / 8 {
        // Eight boxes at a time; `box_dist` lane by lane.
        let at = g * 8..g * 8 + 8;
        // SAFETY: the box arrays are padded to a multiple of 8: each range holds 8 f32.
        let load = |v: &[f32]| unsafe { _mm256_loadu_ps(v[at.clone()].as_ptr()) };
        let gap = |lo, hi, v| {
            _mm256_max_ps(
                _mm256_max_ps(_mm256_sub_ps(lo, v), _mm256_sub_ps(v, hi)),
                zero,
            )
        };
        let (gx, gy, gz) = (
            gap(load(lx), load(hx), px),
            gap(load(ly), load(hy), py),
            gap(load(lz), load(hz), pz),
        );
        let gxy = _mm256_add_ps(_mm256_mul_ps(gx, gx), _mm256_mul_ps(gy, gy));
        let bd = _mm256_add_ps(gxy, _mm256_mul_ps(gz, gz));
        let mut near = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(bd, k)) as u32;
        while near != 0 {
            let c = g * 8 + near.trailing_zeros() as usize;
            near &= near - 1;
            if c >= s.chunks {
                break;
            }
            // Two halves of 8.
            for o in [c * CHUNK, c * CHUNK + 8] {
                // SAFETY: positions are padded to whole chunks: each range holds 8 f32.
                let (x, y, z) = unsafe {
                    (
                        _mm256_loadu_ps(s.x[o..o + 8].as_ptr()),
                        _mm256_loadu_ps(s.y[o..o + 8].as_ptr()),
                        _mm256_loadu_ps(s.z[o..o + 8].as_ptr()),
                    )
                };
                let (dx, dy, dz) = (
                    _mm256_sub_ps(x, px),
                    _mm256_sub_ps(y, py),
                    _mm256_sub_ps(z, pz),
                );
                let xy = _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy));
                let d = _mm256_add_ps(xy, _mm256_mul_ps(dz, dz));
                let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(d, k)) as usize;
                // SAFETY: COMPRESS rows are 8 u32 (one unaligned 256-bit load).
                let perm =
                    unsafe { _mm256_loadu_si256(COMPRESS[mask & 255].as_ptr().cast::<__m256i>()) };
                let base = _mm256_add_epi32(lanes, _mm256_set1_epi32(o as i32));
                let pos = _mm256_permutevar8x32_epi32(base, perm);
                let bits = _mm256_castps_si256(_mm256_permutevar8x32_ps(d, perm));
                // Keys `bits << 32 | pos`, lanes 0-3 then 4-7.
                let keys = |pos: __m128i, bits: __m128i| {
                    _mm256_or_si256(
                        _mm256_cvtepu32_epi64(pos),
                        _mm256_slli_epi64::<32>(_mm256_cvtepu32_epi64(bits)),
                    )
                };
                let low = keys(_mm256_castsi256_si128(pos), _mm256_castsi256_si128(bits));
                let high = keys(
                    _mm256_extracti128_si256::<1>(pos),
                    _mm256_extracti128_si256::<1>(bits),
                );
                let dst = &mut kept.keys[m..m + 8];
                // SAFETY: `dst` is 8 u64 long (room for every position plus 8): two 256-bit stores.
                unsafe {
                    _mm256_storeu_si256(dst.as_mut_ptr().cast::<__m256i>(), low);
                    _mm256_storeu_si256(dst.as_mut_ptr().add(4).cast::<__m256i>(), high);
                }
                m += mask.count_ones() as usize;
                for (w, t) in within.iter_mut().zip(t) {
                    *w +=
                        (_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LE_OQ>(d, t)) as u32).count_ones();
                }
            }
        }
    }
    kept.len = m;
    kept.within = within;
}

type GatherFn = fn(&Soa, [f32; 3], &[f32; 4], f32, &mut Kept);

/// The widest version this CPU runs; both keep the same points with the same distances.
fn pick_gather() -> GatherFn {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
    {
        // SAFETY: the CPU supports AVX2 and POPCNT (just detected), the only requirements.
        return |s, p, tau, keep, kept| unsafe { gather_avx2(s, p, tau, keep, kept) };
    }
    gather_generic
}

/// A candidate as one integer: its f32 distance's bits (non-negative floats order as their
/// bits) above its position, so that candidates sort by (distance, position) as integers.
#[inline(always)]
fn key(d: f32, pos: u32) -> u64 {
    (u64::from(d.to_bits()) << 32) | u64::from(pos)
}

/// The kNN by per-query SIMD passes (see the module doc); any size up to
/// [`super::MAX_POINTS`], O(N²): best for a few hundred points.
pub fn knn_chunks(points: &[[f32; 3]], q: usize) -> Result<Vec<u16>, KnnError> {
    knn_chunks_with(points, q, pick_gather())
}

/// The candidates of a query and its buffers.
struct General {
    kept: Kept,
    cand: Vec<u64>,
    best: Vec<(f64, u16)>,
}

/// [`knn_chunks`] with a given gather (tests run both on the same clouds).
fn knn_chunks_with(points: &[[f32; 3]], q: usize, gather: GatherFn) -> Result<Vec<u16>, KnnError> {
    check(points, q)?;
    let n = points.len();
    let soa = Soa::new(points);
    let mut out = vec![0u16; n * q];
    let mut g = General {
        kept: Kept {
            keys: vec![0u64; soa.x.len() + 8],
            len: 0,
            within: [0; 4],
        },
        cand: vec![0u64; soa.x.len()],
        best: Vec::with_capacity(q),
    };
    // A density guess for the first query: in a flat cloud the q nearest of n points lie
    // within about q / n of the bounding box's squared diagonal (0 only when every point is
    // the same, where the threshold loop needs no guess).
    let guess = soa.diagonal2 * q as f32 / n as f32;
    let mut prev_t = guess;
    for (at, &i) in soa.index[..n].iter().enumerate() {
        let row = &mut out[usize::from(i) * q..][..q];
        prev_t = general_query(&soa, at, prev_t, guess, gather, &mut g, row);
    }
    Ok(out)
}

/// One query by steps 1-4 of the module doc; returns its q-th f32 distance.
fn general_query(
    soa: &Soa,
    at: usize,
    prev_t: f32,
    guess: f32,
    gather: GatherFn,
    g: &mut General,
    row: &mut [u16],
) -> f32 {
    let q = row.len();
    let p = [soa.x[at], soa.y[at], soa.z[at]];
    let kept = &mut g.kept;
    let mut base = prev_t;
    let tau = loop {
        let tau = LADDER.map(|f| base * f);
        gather(soa, p, &tau, cut(tau[3]), kept);
        if let Some(k) = (0..4).find(|&k| kept.within[k] as usize >= q) {
            break tau[k];
        }
        if base == f32::INFINITY {
            break base;
        }
        // Raised (+inf eventually: then every point is kept, and n >= q).
        base = (base * LADDER[3] * LADDER[3]).max(guess * 1e-4);
    };
    // The candidates within the cut of the chosen threshold, branch-free (whether one
    // passes is a coin flip for the branch predictor): keys order as their distances.
    let last = key(cut(tau), u32::MAX);
    let mut m = 0;
    for &k in &kept.keys[..kept.len] {
        g.cand[m] = k;
        m += usize::from(k <= last);
    }
    let cand = &mut g.cand[..m];
    sort_keys(cand);
    let dist = |k: u64| f32::from_bits((k >> 32) as u32);
    let t = dist(cand[q - 1]);
    // Two f32 distances more than a cut apart are in the same order in f64 (module doc):
    // when no two of the first q + 1 candidates are closer than that, the f32 order is the
    // answer. Otherwise (a near-tie) the candidates within the cut of the q-th are
    // re-scored in f64 and sorted by (d, index).
    let near_tie = cand
        .iter()
        .zip(cand.iter().skip(1))
        .take(q)
        .any(|(&a, &b)| dist(b) <= cut(dist(a)));
    if near_tie {
        let keep = cut(t);
        let best = &mut g.best;
        best.clear();
        for &k in cand.iter() {
            if dist(k) > keep {
                break;
            }
            let c = (k & u64::from(u32::MAX)) as usize;
            best.push((dist2(&p, &[soa.x[c], soa.y[c], soa.z[c]]), soa.index[c]));
        }
        insertion_sort(best);
        for (o, b) in row.iter_mut().zip(best.iter()) {
            *o = b.1;
        }
    } else {
        for (o, &k) in row.iter_mut().zip(cand.iter()) {
            *o = soa.index[(k & u64::from(u32::MAX)) as usize];
        }
    }
    t
}

/// Sorts candidate keys: up to 16 (nine queries in ten) with a sorting network, more with the
/// library sort.
fn sort_keys(keys: &mut [u64]) {
    if keys.len() > 16 {
        keys.sort_unstable();
        return;
    }
    let m = keys.len();
    let mut v = [u64::MAX; 16];
    v[..m].copy_from_slice(keys);
    network16(&mut v);
    keys.copy_from_slice(&v[..m]);
}

/// Batcher's odd-even merge sort of 16 slots (63 compare-exchanges, checked on all 2^16 0-1
/// inputs when written): straight-line min / max with no branch, where a comparison sort's
/// branches on random keys are coin flips for the branch predictor.
fn network16(v: &mut [u64; 16]) {
    macro_rules! network {
        ($($a:literal, $b:literal);*) => {
            $(
                let (x, y) = (v[$a], v[$b]);
                v[$a] = x.min(y);
                v[$b] = x.max(y);
            )*
        };
    }
    network!(
        0, 1; 2, 3; 4, 5; 6, 7; 8, 9; 10, 11; 12, 13; 14, 15; 0, 2; 1, 3; 4, 6; 5, 7; 8, 10; 9, 11; 12, 14; 13, 15; 1, 2; 5, 6; 9, 10; 13, 14; 0, 4; 1, 5; 2, 6; 3, 7; 8, 12; 9, 13; 10, 14; 11, 15; 2, 4; 3, 5; 10, 12; 11, 13; 1, 2; 3, 4; 5, 6; 9, 10; 11, 12; 13, 14; 0, 8; 1, 9; 2, 10; 3, 11; 4, 12; 5, 13; 6, 14; 7, 15; 4, 8; 5, 9; 6, 10; 7, 11; 2, 4; 3, 5; 6, 8; 7, 9; 10, 12; 11, 13; 1, 2; 3, 4; 5, 6; 7, 8; 9, 10; 11, 12; 13, 14
    );
}

/// Sorts by (distance, index); the input is nearly sorted (by f32 distance), so an insertion
/// sort does about one comparison per element.
fn insertion_sort(v: &mut [(f64, u16)]) {
    let less = |u: &(f64, u16), w: &(f64, u16)| u.0 < w.0 || (u.0 == w.0 && u.1 < w.1);
    for i in 1..v.len() {
        let mut k = i;
        while k > 0 && less(&v[k], &v[k - 1]) {
            v.swap(k, k - 1);
            k -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canon::knn::knn_exact;

    /// Both gathers (the plain one runs where AVX2 does not) give the definition's answer, on clouds with near-ties,
    /// duplicates, and sizes that are not multiples of a chunk.
    #[test]
    fn every_path_gives_the_definition() {
        let mut h = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            h ^= h << 13;
            h ^= h >> 7;
            h ^= h << 17;
            (h >> 40) as f32 / (1u64 << 24) as f32
        };
        for n in [1usize, 7, 8, 9, 16, 17, 63, 200, 257, 1000] {
            let mut pts: Vec<[f32; 3]> = (0..n)
                .map(|_| [next(), next() * 0.5, next() * 0.01])
                .collect();
            for k in (0..n).step_by(11) {
                pts[k] = pts[k / 2];
            }
            for q in [1, n.min(10), n.min(15), n.min(16), n] {
                let want = knn_exact(&pts, q).unwrap();
                for (name, gather) in [
                    ("plain", gather_generic as GatherFn),
                    ("widest", pick_gather()),
                ] {
                    let got = knn_chunks_with(&pts, q, gather).unwrap();
                    assert_eq!(got, want, "n {n} q {q} gather {name}");
                }
            }
        }
    }
}
