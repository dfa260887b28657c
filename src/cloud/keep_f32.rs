//! The crop's keep decision (depth in range, base point in the box) in f32 arithmetic, with the
//! same answer as the f64 definition for every pixel: where f32 cannot be sure, the pixel is
//! flagged and decided by the definition itself.
//!
//! The definition ([`super::crop::Extrinsic::apply`], [`super::crop::CropBox::contains`]): the
//! base point `b = fl32(fl64(R p + T))` of the f32 camera point `p`, kept when `min <= b <= max`
//! on every axis. Here `e = fl32(r p + t)` is evaluated in f32 (`r`, `t` the f32 roundings of
//! `R`, `T`; products and sums rounded to f32 in the same order). With `u = 2^-24` and
//! `S = |R0 x| + |R1 y| + |R2 z| + |T|` (per axis):
//! - `|e - (R p + T)| <= (4u / (1 - 4u)) S + u S` (a 4-term sum in f32, then the roundings of
//!   `R` and `T`),
//! - `|b - (R p + T)| <= 4 * 2^-53 S + u (S + tiny)` (the sum in f64, then the rounding to f32),
//!
//! so `|e - b| < 7u S`. The margin is `m = 16u S_max`, with `S_max` bounding `S` over every
//! pixel the depth range accepts (`|x| <= max|xs| zmax`, `|y| <= max|ys| zmax`, `|z| <= zmax`):
//! `e >= min + m` proves `b >= min`, `e < min - m` proves `b < min` (and so on), and only a point
//! within `m` of a face (~6 um on a 2.5 m range) is unsure. The thresholds are rounded outward to
//! f32. The depth range is decided exactly in f32: `f64(z) >= min_m` iff `z >= zlo`, the least
//! f32 whose f64 value is at least `min_m` (and `zhi` alike). A test compares this with the
//! definition on points placed at every distance from the faces, margin included.

use super::crop::{CropBox, Extrinsic};
use super::deproject::DepthRange;

/// One frame's f32 keep test; see the module docs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct KeepF32 {
    r: [[f32; 3]; 3],
    t: [f32; 3],
    /// `e >= lo_in && e <= hi_in` on every axis: surely inside.
    lo_in: [f32; 3],
    hi_in: [f32; 3],
    /// `e < lo_out || e > hi_out` on some axis: surely outside.
    lo_out: [f32; 3],
    hi_out: [f32; 3],
    zlo: f32,
    zhi: f32,
}

/// The least f32 whose f64 value is `>= v` (`v` finite).
fn f32_at_least(v: f64) -> f32 {
    let f = v as f32;
    if f64::from(f) < v { f.next_up() } else { f }
}

/// The greatest f32 whose f64 value is `<= v` (`v` finite).
fn f32_at_most(v: f64) -> f32 {
    let f = v as f32;
    if f64::from(f) > v { f.next_down() } else { f }
}

impl KeepF32 {
    /// The test for a frame whose column and row rays are at most `ray_x`, `ray_y` in absolute
    /// value (camera `x = xs[u] z`, `y = ys[v] z`).
    pub fn new(
        extrinsic: &Extrinsic,
        bbox: &CropBox,
        range: DepthRange,
        ray_x: f32,
        ray_y: f32,
    ) -> KeepF32 {
        const U: f64 = 1.0 / (1u64 << 24) as f64;
        let zmax = range.min_m.abs().max(range.max_m.abs());
        // Bounds of |x|, |y|, |z| over accepted pixels, one f32 rounding of the products aside.
        let reach = [
            f64::from(ray_x) * zmax * (1.0 + 4.0 * U),
            f64::from(ray_y) * zmax * (1.0 + 4.0 * U),
            zmax,
        ];
        let (mut lo_in, mut hi_in, mut lo_out, mut hi_out) =
            ([0f32; 3], [0f32; 3], [0f32; 3], [0f32; 3]);
        for a in 0..3 {
            let row = extrinsic.rotation[a];
            let s = (0..3).map(|k| row[k].abs() * reach[k]).sum::<f64>()
                + extrinsic.translation[a].abs();
            let m = 16.0 * U * s;
            let (lo, hi) = (bbox.min[a], bbox.max[a]);
            // An infinite bound is no face: every finite e is on its inner side. A margin that
            // is not finite leaves every point unsure (the thresholds are NaN), which is still
            // exact, just slow.
            (lo_in[a], lo_out[a]) = if lo == f64::NEG_INFINITY {
                (f32::NEG_INFINITY, f32::NEG_INFINITY)
            } else {
                (((lo + m) as f32).next_up(), ((lo - m) as f32).next_down())
            };
            (hi_in[a], hi_out[a]) = if hi == f64::INFINITY {
                (f32::INFINITY, f32::INFINITY)
            } else {
                (((hi - m) as f32).next_down(), ((hi + m) as f32).next_up())
            };
        }
        KeepF32 {
            r: extrinsic.rotation.map(|row| row.map(|v| v as f32)),
            t: extrinsic.translation.map(|v| v as f32),
            lo_in,
            hi_in,
            lo_out,
            hi_out,
            zlo: f32_at_least(range.min_m),
            zhi: f32_at_most(range.max_m),
        }
    }

    /// `(keep, unsure)` for the camera point `(x, y, z)`: `keep` is the definition's answer
    /// unless `unsure`. Branch-free, so that a row's loop vectorizes.
    #[inline(always)]
    pub fn classify(&self, x: f32, y: f32, z: f32) -> (bool, bool) {
        // NaN fails every comparison; +-inf fails one of the bounds, which are finite.
        let in_range = (z != 0.0) & (z >= self.zlo) & (z <= self.zhi);
        let mut inside = in_range;
        let mut outside = !in_range;
        for a in 0..3 {
            let r = &self.r[a];
            let e = r[0] * x + r[1] * y + r[2] * z + self.t[a];
            inside &= (e >= self.lo_in[a]) & (e <= self.hi_in[a]);
            outside |= (e < self.lo_out[a]) | (e > self.hi_out[a]);
        }
        (inside, !(inside | outside))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn definition(e: &Extrinsic, bbox: &CropBox, range: DepthRange, p: [f32; 3]) -> bool {
        range.accepts(p[2]) && bbox.contains(e.apply(p))
    }

    /// Camera points whose base points lie at every distance from the box's faces (0, within
    /// the margin, just past it, far), and at the depth range's ends: the f32 test is the
    /// definition wherever it is sure, and unsure only near a face.
    #[test]
    fn sure_answers_are_the_definitions() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let (mut sure, mut unsure, mut near_sure) = (0u64, 0u64, 0u64);
        for case in 0..200 {
            let e = Extrinsic::new(
                crate::geometry::sample::random_rotation(&mut rng),
                std::array::from_fn(|_| rng.random_range(-1.5..1.5)),
            )
            .unwrap();
            let lo: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.0..0.0));
            let mut min = lo;
            let mut max: [f64; 3] = std::array::from_fn(|a| lo[a] + rng.random_range(0.2..1.5));
            if case % 7 == 0 {
                (min[0], max[2]) = (f64::NEG_INFINITY, f64::INFINITY);
            }
            let bbox = CropBox::new(min, max).unwrap();
            let range =
                DepthRange::new(rng.random_range(0.0..0.5), rng.random_range(1.0..3.0)).unwrap();
            let (ray_x, ray_y) = (0.7f32, 0.5f32);
            let keep = KeepF32::new(&e, &bbox, range, ray_x, ray_y);
            let inv = |b: [f64; 3]| -> [f32; 3] {
                // p = R^T (b - T)
                let d: [f64; 3] = std::array::from_fn(|k| b[k] - e.translation[k]);
                std::array::from_fn(|i| (0..3).map(|k| e.rotation[k][i] * d[k]).sum::<f64>() as f32)
            };
            for _ in 0..400 {
                // A base point on a random face, moved off it by a random distance on a log
                // scale from 1e-9 to 1e-1 m, either way.
                let mut b: [f64; 3] = std::array::from_fn(|a| {
                    let (l, h) = (bbox.min[a].max(-2.0), bbox.max[a].min(2.0));
                    rng.random_range(l..h)
                });
                let a = rng.random_range(0..3usize);
                let face = if rng.random_bool(0.5) {
                    bbox.min[a]
                } else {
                    bbox.max[a]
                };
                if face.is_finite() {
                    let off = 10f64.powf(rng.random_range(-9.0..-1.0))
                        * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    b[a] = face + off;
                }
                let mut p = inv(b);
                if rng.random_bool(0.05) {
                    // The depth range's ends and their neighbours.
                    let z = [range.min_m as f32, range.max_m as f32][rng.random_range(0..2usize)];
                    p[2] = [z.next_down(), z, z.next_up()][rng.random_range(0..3usize)];
                }
                if !(p[0].abs() <= ray_x * p[2].abs() && p[1].abs() <= ray_y * p[2].abs()) {
                    continue; // outside the camera's rays: not a pixel of this frame
                }
                let want = definition(&e, &bbox, range, p);
                let (got, not_sure) = keep.classify(p[0], p[1], p[2]);
                if not_sure {
                    unsure += 1;
                    // Only near a face (the margin is ~8 um here) or at the range's ends.
                    let base = e.apply(p).map(f64::from);
                    let gap = (0..3)
                        .flat_map(|k| [base[k] - bbox.min[k], bbox.max[k] - base[k]])
                        .fold(f64::INFINITY, |g, d| g.min(d.abs()));
                    assert!(
                        gap < 1e-4,
                        "case {case}: {p:?} unsure {gap} m from the faces"
                    );
                } else {
                    sure += 1;
                    assert_eq!(got, want, "case {case}: {p:?} base {:?}", e.apply(p));
                    let d = (f64::from(e.apply(p)[a]) - face).abs();
                    near_sure += u64::from(d < 1e-4);
                }
            }
            // NaN, infinities, zero: out, surely.
            for z in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0] {
                assert_eq!(keep.classify(0.0, 0.0, z), (false, false));
            }
        }
        // Half the points are placed within 10 um of a face (offsets log-uniform from 1 nm to
        // 10 cm), so many are unsure; those within 0.1 mm but past the margin are sure.
        assert!(sure > 4 * unsure, "{sure} sure, {unsure} unsure");
        assert!(near_sure > 1000, "{near_sure}");
        assert!(unsure > 0, "the margin was never met");
    }

    #[test]
    fn depth_bounds_are_the_f64_comparisons() {
        for v in [0.3, 2.5, 0.1, 1.0 / 3.0, 1e-40, 7.0, -0.0, 0.0] {
            let lo = f32_at_least(v);
            let hi = f32_at_most(v);
            assert!(f64::from(lo) >= v && f64::from(lo.next_down()) < v, "{v}");
            assert!(f64::from(hi) <= v && f64::from(hi.next_up()) > v, "{v}");
        }
    }
}
