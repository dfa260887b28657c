//! Camera -> base frame (`p_base = R p_cam + t`, in f64 from the f32 camera point, stored as f32)
//! and the inclusive axis-aligned crop box in the base frame. Row-major order is kept, and so are
//! both coordinate sets: FPS runs on the camera-frame ones, so its picks cannot depend on the
//! extrinsic, while the dataset stores the base-frame ones.

use super::deproject::{CameraPoints, Deprojector, Depth, DepthRange};
use super::error::CloudError;
use super::fps_tree::{SoaPoints, TILE};
use super::keep_f32::KeepF32;

/// Largest deviation of `R R^T` from the identity (and of det R from 1) accepted as a rotation:
/// loose enough for hand-written 4-decimal matrices, tight enough to catch a wrong matrix.
const ROTATION_TOLERANCE: f64 = 1e-3;

/// The `camera_to_base` transform: `p_base = rotation * p_cam + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extrinsic {
    /// Row-major rotation matrix.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl Extrinsic {
    pub const IDENTITY: Self = Self {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };

    /// Checked constructor: finite entries and a proper rotation (within 1e-3).
    pub fn new(rotation: [[f64; 3]; 3], translation: [f64; 3]) -> Result<Self, CloudError> {
        let e = Self {
            rotation,
            translation,
        };
        e.validate()?;
        Ok(e)
    }

    pub fn validate(&self) -> Result<(), CloudError> {
        let r = &self.rotation;
        if !r
            .iter()
            .flatten()
            .chain(self.translation.iter())
            .all(|v| v.is_finite())
        {
            return Err(CloudError::NonFiniteExtrinsic);
        }
        let mut max_error: f64 = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                max_error = max_error.max((dot - want).abs());
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        max_error = max_error.max((det - 1.0).abs());
        if max_error > ROTATION_TOLERANCE {
            return Err(CloudError::NotARotation { max_error });
        }
        Ok(())
    }

    /// `R p + t` in f64 (sum order: R_i0 x + R_i1 y + R_i2 z, then + t_i), rounded to f32.
    #[inline]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        // Spelled out rather than `p.map(f64::from)`, which the profile showed not inlined
        // (4% of an ingest run, issue 13); the same conversions either way.
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let r = &self.rotation;
        let t = &self.translation;
        [
            (r[0][0] * x + r[0][1] * y + r[0][2] * z + t[0]) as f32,
            (r[1][0] * x + r[1][1] * y + r[1][2] * z + t[1]) as f32,
            (r[2][0] * x + r[2][1] * y + r[2][2] * z + t[2]) as f32,
        ]
    }
}

/// Inclusive axis-aligned box in the base frame (metres); infinite bounds leave an axis open.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl CropBox {
    /// The box that keeps every finite point.
    pub const EVERYTHING: Self = Self {
        min: [f64::NEG_INFINITY; 3],
        max: [f64::INFINITY; 3],
    };

    pub fn new(min: [f64; 3], max: [f64; 3]) -> Result<Self, CloudError> {
        let b = Self { min, max };
        b.validate()?;
        Ok(b)
    }

    /// No NaN bound and `min <= max` on every axis.
    pub fn validate(&self) -> Result<(), CloudError> {
        for axis in 0..3 {
            let (min, max) = (self.min[axis], self.max[axis]);
            if min.is_nan() || max.is_nan() || min > max {
                return Err(CloudError::InvalidCropBox { axis, min, max });
            }
        }
        Ok(())
    }

    /// Inclusive test of the stored f32 base-frame point, compared in f64 (so every point the
    /// dataset stores lies inside the box as written). Branch-free (`&`), so that the crop's
    /// row loop vectorizes.
    #[inline]
    pub fn contains(&self, p: [f32; 3]) -> bool {
        let inside = |a: usize| {
            let v = f64::from(p[a]);
            (v >= self.min[a]) & (v <= self.max[a])
        };
        inside(0) & inside(1) & inside(2)
    }
}

/// The cropped cloud: camera-frame and base-frame coordinates and pixel index, row-major order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CroppedCloud {
    pub cam: Vec<[f32; 3]>,
    pub base: Vec<[f32; 3]>,
    pub pixel: Vec<u32>,
}

impl CroppedCloud {
    pub fn len(&self) -> usize {
        self.cam.len()
    }

    pub fn is_empty(&self) -> bool {
        self.cam.is_empty()
    }

    /// Empties the cloud, keeping its buffers (and room for `points` points).
    fn clear_for(&mut self, points: usize) {
        for v in [&mut self.cam, &mut self.base] {
            v.clear();
            v.reserve(points);
        }
        self.pixel.clear();
        self.pixel.reserve(points);
    }
}

/// Transforms every camera point to the base frame and keeps those inside `bbox`.
pub fn transform_and_crop(
    points: &CameraPoints,
    extrinsic: &Extrinsic,
    bbox: &CropBox,
) -> Result<CroppedCloud, CloudError> {
    extrinsic.validate()?;
    bbox.validate()?;
    if points.xyz.len() != points.pixel.len() {
        return Err(CloudError::LengthMismatch {
            what: "points xyz / pixel",
            a: points.xyz.len(),
            b: points.pixel.len(),
        });
    }
    let mut out = CroppedCloud::default();
    for (&cam, &pixel) in points.xyz.iter().zip(&points.pixel) {
        let base = extrinsic.apply(cam);
        if bbox.contains(base) {
            out.cam.push(cam);
            out.base.push(base);
            out.pixel.push(pixel);
        }
    }
    Ok(out)
}

/// Deprojects `depth`, transforms and crops in one pass over the image, into `out` (cleared
/// first; its buffers are reused, so a caller that keeps `out` allocates nothing per frame).
/// The same points in the same order as [`Deprojector::deproject`] then [`transform_and_crop`]
/// (issue 13 item 2: no camera-point list between the two). Row by row: [`RowPoints::fill`]
/// computes every pixel's camera and base point and whether it is kept, branch-free so that it
/// vectorizes (the same IEEE operations per pixel as the two-step chain, so the same points),
/// then the kept ones are appended.
pub fn deproject_and_crop_into(
    deprojector: &Deprojector,
    depth: Depth<'_>,
    extrinsic: &Extrinsic,
    bbox: &CropBox,
    out: &mut CroppedCloud,
) -> Result<(), CloudError> {
    extrinsic.validate()?;
    bbox.validate()?;
    out.clear_for(deprojector.intrinsics().pixel_count()?);
    let frame = FrameCrop::new(deprojector, extrinsic, bbox);
    let width = frame.xs.len();
    let mut row = RowPoints::new(width);
    let fill = pick_fill();
    deprojector.for_each_row(depth, |v, yv, zs| {
        fill(&mut row, &frame, yv, zs);
        // v * width + u < width * height <= u32::MAX (checked by pixel_count).
        row.append_kept(zs, (v * width) as u32, out);
    })
}

/// The cropped cloud of [`deproject_and_crop_tiled`]: camera coordinates in pixel-tile order
/// with each point's position in the row-major cropped list (`points.idx`, what FPS breaks ties
/// and starts on), and each point's pixel index. Base-frame coordinates are not kept: the
/// sampler recomputes them for its picks with the same [`Extrinsic::apply`].
#[derive(Debug, Default)]
pub(crate) struct TiledCloud {
    pub points: SoaPoints,
    pub pixel: Vec<u32>,
    /// The band of `TILE` rows being filled (kept here so that no frame allocates it).
    band: Vec<RowPoints>,
}

impl TiledCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Appends the kept pixels of `rows` (image rows `v0 ..`, the first kept one at row-major
    /// position `first`) tile by tile, each tile's rows top to bottom; returns the position
    /// after the band's last kept pixel. A tile row kept whole is copied; one kept in part is
    /// appended branch-free: every pixel is written to the next free slot and only a kept one
    /// advances it (whether a pixel is kept changes at every depth edge, a branch on it was
    /// mispredicted; issue 13, README "FPS leaves from pixel tiles").
    fn append_band(&mut self, rows: &[RowPoints], v0: usize, width: usize, first: u32) -> u32 {
        let mut next = [0u32; TILE];
        let mut end = first;
        for (r, row) in rows.iter().enumerate() {
            next[r] = end;
            end += row.keep[..width].iter().map(|&k| u32::from(k)).sum::<u32>();
        }
        let added = (end - first) as usize;
        let SoaPoints { xs, ys, zs, idx } = &mut self.points;
        let len = idx.len();
        // One slot past the band's points: the pixels after its last kept one are written there.
        for v in [&mut *xs, &mut *ys, &mut *zs] {
            v.reserve(added + 1);
        }
        idx.reserve(added + 1);
        self.pixel.reserve(added + 1);
        let (sx, sy, sz) = (
            &mut xs.spare_capacity_mut()[..=added],
            &mut ys.spare_capacity_mut()[..=added],
            &mut zs.spare_capacity_mut()[..=added],
        );
        let si = &mut idx.spare_capacity_mut()[..=added];
        let sp = &mut self.pixel.spare_capacity_mut()[..=added];
        let mut k = 0;
        for u0 in (0..width).step_by(TILE) {
            let u1 = (u0 + TILE).min(width);
            for (r, row) in rows.iter().enumerate() {
                // (v0 + r) * width + u < width * height <= u32::MAX (checked by pixel_count).
                let row_first = ((v0 + r) * width) as u32;
                let [cx, cy] = &row.cam;
                let (keep, cx, cy, cz) =
                    (&row.keep[u0..u1], &cx[u0..u1], &cy[u0..u1], &row.z[u0..u1]);
                let kept = keep.iter().map(|&k| usize::from(k)).sum::<usize>();
                if kept == 0 {
                    continue;
                }
                let first_pixel = row_first + u0 as u32;
                if kept == keep.len() && k + kept <= added {
                    // A whole tile row kept (most of them, inside the box): plain copies.
                    let end = k + kept;
                    for (d, &v) in sx[k..end].iter_mut().zip(cx) {
                        d.write(v);
                    }
                    for (d, &v) in sy[k..end].iter_mut().zip(cy) {
                        d.write(v);
                    }
                    for (d, &v) in sz[k..end].iter_mut().zip(cz) {
                        d.write(v);
                    }
                    for (j, (di, dp)) in si[k..end].iter_mut().zip(&mut sp[k..end]).enumerate() {
                        di.write(next[r] + j as u32);
                        dp.write(first_pixel + j as u32);
                    }
                    next[r] += kept as u32;
                    k = end;
                    continue;
                }
                let mut rank = next[r];
                for j in 0..keep.len() {
                    // k <= added: it counts the kept pixels before this one.
                    let k1 = k.min(added);
                    sx[k1].write(cx[j]);
                    sy[k1].write(cy[j]);
                    sz[k1].write(cz[j]);
                    si[k1].write(rank);
                    sp[k1].write(first_pixel + j as u32);
                    rank += u32::from(keep[j]);
                    k += usize::from(keep[j]);
                }
                next[r] = rank;
            }
        }
        let k = k.min(added);
        // SAFETY: slots len .. len + k were written above (slot j by the j-th kept pixel, and
        // k = added is the number of kept pixels), within the capacity reserved for them.
        unsafe {
            for v in [&mut *xs, &mut *ys, &mut *zs] {
                v.set_len(len + k);
            }
            idx.set_len(len + k);
            self.pixel.set_len(len + k);
        }
        end
    }
}

/// [`deproject_and_crop_into`]'s points, in `TILE`×`TILE` pixel tiles for the FPS tree (issue
/// 13): the tree cuts its leaves from runs of this order as it is, where a row-major list would
/// first be sorted into grid cells. `out.points.idx` sorted back gives exactly
/// [`deproject_and_crop_into`]'s list (same fill, same kept pixels; a test checks it).
pub(crate) fn deproject_and_crop_tiled(
    deprojector: &Deprojector,
    depth: Depth<'_>,
    extrinsic: &Extrinsic,
    bbox: &CropBox,
    out: &mut TiledCloud,
) -> Result<(), CloudError> {
    extrinsic.validate()?;
    bbox.validate()?;
    // No frame-sized reserve: each band reserves what it appends, and the buffers keep their
    // capacity from frame to frame (the image's size is checked by `for_each_row`).
    out.points.clear();
    out.pixel.clear();
    let frame = FrameCrop::new(deprojector, extrinsic, bbox);
    let (width, height) = (frame.xs.len(), deprojector.intrinsics().height as usize);
    let mut band = std::mem::take(&mut out.band);
    if band.len() != TILE || band[0].keep.len() != width {
        band = (0..TILE).map(|_| RowPoints::new(width)).collect();
    }
    let fill = pick_fill_keep();
    let mut kept = 0u32;
    let result = deprojector.for_each_row(depth, |v, yv, zs| {
        let r = v % TILE;
        let row = &mut band[r];
        fill(row, &frame, yv, zs);
        row.z[..zs.len()].copy_from_slice(zs);
        if r == TILE - 1 || v + 1 == height {
            kept = out.append_band(&band[..=r], v - r, width, kept);
        }
    });
    out.band = band;
    result
}

/// One image row's points as structure of arrays: camera x, y (z is the depth row), base
/// x, y, z, and whether the pixel is kept.
#[derive(Debug)]
struct RowPoints {
    cam: [Vec<f32>; 2],
    /// The row's depths, kept by [`deproject_and_crop_tiled`] for its band (the fill reads
    /// them from the decoder's buffer).
    z: Vec<f32>,
    base: [Vec<f32>; 3],
    keep: Vec<bool>,
    /// Pixels [`KeepF32`] was unsure of ([`RowPoints::fill_keep`]).
    unsure: Vec<bool>,
}

/// What every row of a frame shares: the column ray table, the depth range, the extrinsic and
/// the box.
struct FrameCrop<'a> {
    xs: &'a [f32],
    range: DepthRange,
    extrinsic: &'a Extrinsic,
    bbox: &'a CropBox,
    /// The same keep test in f32 ([`RowPoints::fill_keep`]).
    keep32: KeepF32,
}

impl<'a> FrameCrop<'a> {
    fn new(deprojector: &'a Deprojector, extrinsic: &'a Extrinsic, bbox: &'a CropBox) -> Self {
        let tables = deprojector.tables();
        let reach = |v: &[f32]| v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        let range = deprojector.range();
        Self {
            xs: &tables.xs,
            range,
            extrinsic,
            bbox,
            keep32: KeepF32::new(extrinsic, bbox, range, reach(&tables.xs), reach(&tables.ys)),
        }
    }
}

/// [`RowPoints::fill`] for one row: the frame's setup, `ys[v]` and the row's depths.
type FillFn = fn(&mut RowPoints, &FrameCrop<'_>, f32, &[f32]);

impl RowPoints {
    fn new(width: usize) -> Self {
        let zeros = || vec![0.0f32; width];
        Self {
            cam: [zeros(), zeros()],
            z: zeros(),
            base: [zeros(), zeros(), zeros()],
            keep: vec![false; width],
            unsure: vec![false; width],
        }
    }

    /// Every pixel of the row: `(xs[u] z, yv z, z)`, its base point ([`Extrinsic::apply`]) and
    /// kept = depth in range and base point in the box.
    #[inline(always)]
    fn fill(&mut self, frame: &FrameCrop<'_>, yv: f32, zs: &[f32]) {
        let FrameCrop {
            xs,
            range,
            extrinsic,
            bbox,
            ..
        } = frame;
        let [cx, cy] = &mut self.cam;
        let [bx, by, bz] = &mut self.base;
        let n = xs.len().min(zs.len());
        let (cx, cy, bx, by, bz, keep) = (
            &mut cx[..n],
            &mut cy[..n],
            &mut bx[..n],
            &mut by[..n],
            &mut bz[..n],
            &mut self.keep[..n],
        );
        for u in 0..n {
            let z = zs[u];
            let cam = [xs[u] * z, yv * z, z];
            let base = extrinsic.apply(cam);
            (cx[u], cy[u]) = (cam[0], cam[1]);
            (bx[u], by[u], bz[u]) = (base[0], base[1], base[2]);
            keep[u] = range.accepts(z) & bbox.contains(base);
        }
    }

    /// The camera points and kept flags of [`RowPoints::fill`], for the tiled cloud, which keeps
    /// no base points: the flags from [`KeepF32`] (8 f32 lanes where `fill` has 4 f64 ones)
    /// and, for the few pixels it is unsure of (within ~6 um of a face), from the definition,
    /// so the same flags (a test compares them).
    #[inline(always)]
    fn fill_keep(&mut self, frame: &FrameCrop<'_>, yv: f32, zs: &[f32]) {
        let xs = frame.xs;
        let [cx, cy] = &mut self.cam;
        let n = xs.len().min(zs.len());
        let (cx, cy, keep, unsure) = (
            &mut cx[..n],
            &mut cy[..n],
            &mut self.keep[..n],
            &mut self.unsure[..n],
        );
        let mut any = false;
        for u in 0..n {
            let z = zs[u];
            let (x, y) = (xs[u] * z, yv * z);
            (cx[u], cy[u]) = (x, y);
            let (k, not_sure) = frame.keep32.classify(x, y, z);
            keep[u] = k;
            unsure[u] = not_sure;
            any |= not_sure;
        }
        if any {
            for u in 0..n {
                if unsure[u] {
                    let cam = [cx[u], cy[u], zs[u]];
                    keep[u] = frame.range.accepts(zs[u])
                        & frame.bbox.contains(frame.extrinsic.apply(cam));
                }
            }
        }
    }

    /// Appends the kept pixels of the row (pixel indices from `first`) to `out`. (A branch-free
    /// version, writing every pixel to the next free slot, measured no faster: the appends are
    /// bound by the stores of the kept points, 28 bytes each.)
    fn append_kept(&self, zs: &[f32], first: u32, out: &mut CroppedCloud) {
        let [cx, cy] = &self.cam;
        let [bx, by, bz] = &self.base;
        for (u, &keep) in self.keep.iter().enumerate() {
            if keep {
                out.cam.push([cx[u], cy[u], zs[u]]);
                out.base.push([bx[u], by[u], bz[u]]);
                out.pixel.push(first + u as u32);
            }
        }
    }
}

/// [`RowPoints::fill`] compiled for AVX2 (4 f64 lanes) where the CPU has it: the same
/// operations lane by lane, so the same points as the baseline (SSE2) build.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fill_avx2(row: &mut RowPoints, frame: &FrameCrop<'_>, yv: f32, zs: &[f32]) {
    row.fill(frame, yv, zs);
}

/// [`RowPoints::fill_keep`] compiled for AVX2 (8 f32 lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fill_keep_avx2(row: &mut RowPoints, frame: &FrameCrop<'_>, yv: f32, zs: &[f32]) {
    row.fill_keep(frame, yv, zs);
}

/// The widest [`RowPoints::fill_keep`] this CPU runs.
fn pick_fill_keep() -> FillFn {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (just detected), the only requirement.
        return |row, frame, yv, zs| unsafe { fill_keep_avx2(row, frame, yv, zs) };
    }
    |row, frame, yv, zs| row.fill_keep(frame, yv, zs)
}

/// The widest row fill this CPU runs.
fn pick_fill() -> FillFn {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (just detected), the only requirement of `fill_avx2`.
        return |row, frame, yv, zs| unsafe { fill_avx2(row, frame, yv, zs) };
    }
    |row, frame, yv, zs| row.fill(frame, yv, zs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The plain row fill and the one this CPU runs (AVX2 where it has it) give the same bits,
    /// and both the per-point definition: in range, `Extrinsic::apply`, `CropBox::contains`.
    #[test]
    fn row_fills_equal_the_per_point_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let range = DepthRange::new(0.3, 2.5).unwrap();
        let (c, s) = (0.4f64.cos(), 0.4f64.sin());
        let e = Extrinsic::new(
            [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]],
            [0.2, -0.1, 0.05],
        )
        .unwrap();
        let bbox = CropBox::new([-0.6, -0.5, 0.2], [0.7, 0.4, 2.2]).unwrap();
        #[cfg(target_arch = "x86_64")]
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!(
                "skipped: the AVX2 fill (no AVX2 on this CPU); the plain fill is checked alone"
            );
        }
        for n in [1, 3, 4, 7, 8, 31, 640] {
            let xs: Vec<f32> = (0..n).map(|_| rng.random_range(-0.6..0.6)).collect();
            let zs: Vec<f32> = (0..n)
                .map(|u| match u % 9 {
                    0 => 0.0,
                    1 => f32::NAN,
                    2 => f32::INFINITY,
                    3 => 0.3, // the range's ends are inclusive
                    4 => 2.5,
                    _ => rng.random_range(0.1..3.0),
                })
                .collect();
            let yv: f32 = rng.random_range(-0.4..0.4);
            let ray = xs.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            let frame = FrameCrop {
                xs: &xs,
                range,
                extrinsic: &e,
                bbox: &bbox,
                keep32: KeepF32::new(&e, &bbox, range, ray, yv.abs()),
            };
            let (mut plain, mut fast) = (RowPoints::new(n), RowPoints::new(n));
            plain.fill(&frame, yv, &zs);
            pick_fill()(&mut fast, &frame, yv, &zs);
            // The f32 keep test, plain and AVX2: the same camera points and flags.
            for fill_keep in [
                pick_fill_keep(),
                |r: &mut RowPoints, f: &FrameCrop<'_>, yv: f32, zs: &[f32]| r.fill_keep(f, yv, zs),
            ] {
                let mut lean = RowPoints::new(n);
                fill_keep(&mut lean, &frame, yv, &zs);
                let cam_bits = |r: &RowPoints| -> Vec<u32> {
                    r.cam.iter().flatten().map(|x| x.to_bits()).collect()
                };
                assert_eq!(cam_bits(&lean), cam_bits(&plain), "{n}");
                assert_eq!(lean.keep, plain.keep, "{n}");
            }
            let bits = |r: &RowPoints| {
                let mut v: Vec<u32> = r
                    .cam
                    .iter()
                    .chain(&r.base)
                    .flatten()
                    .map(|x| x.to_bits())
                    .collect();
                v.extend(r.keep.iter().map(|&k| u32::from(k)));
                v
            };
            assert_eq!(bits(&plain), bits(&fast), "{n}");
            for u in 0..n {
                let cam = [xs[u] * zs[u], yv * zs[u], zs[u]];
                let base = e.apply(cam);
                let keep = zs[u] != 0.0
                    && zs[u].is_finite()
                    && (0.3..=2.5).contains(&f64::from(zs[u]))
                    && bbox.contains(base);
                assert_eq!(fast.keep[u], keep, "{n} {u}");
                if keep {
                    assert_eq!([fast.cam[0][u], fast.cam[1][u]], [cam[0], cam[1]]);
                    assert_eq!([fast.base[0][u], fast.base[1][u], fast.base[2][u]], base);
                }
            }
        }
    }

    /// The tiled crop keeps exactly the row-major crop's points, each with its row-major
    /// position as `idx`, in `TILE`×`TILE` tiles (tiles of a band left to right, a tile's rows
    /// top to bottom), on an image with a partial band and a partial tile, and reuses its
    /// buffers from frame to frame (a second, smaller image after a larger one).
    #[test]
    fn tiled_crop_is_the_row_major_crop_in_tile_order() {
        use super::super::intrinsics::Intrinsics;
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let (c, s) = (0.3f64.cos(), 0.3f64.sin());
        let e = Extrinsic::new(
            [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            [0.1, 0.0, 0.2],
        )
        .unwrap();
        let bbox = CropBox::new([-0.7, -0.6, 0.3], [0.8, 0.5, 2.4]).unwrap();
        let mut tiled = TiledCloud::default();
        for (w, h) in [(2 * TILE + 5, 2 * TILE + 3), (TILE + 1, 3), (1, 1)] {
            let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
            let k = Intrinsics::new(w as u32, h as u32, 60.0, 60.0, cx, cy).unwrap();
            let d = Deprojector::new(k, DepthRange::new(0.3, 2.5).unwrap()).unwrap();
            // Odd rows at 1.2 m, inside the box: tile rows kept whole (copied); even rows
            // random, holes included: kept in part (appended branch-free).
            let raw: Vec<u16> = (0..w * h)
                .map(|i| match ((i / w) % 2, rng.random_range(0..6)) {
                    (1, _) => 1200,
                    (_, 0) => 0,
                    _ => rng.random_range(200..2800),
                })
                .collect();
            let depth = Depth::U16 {
                data: &raw,
                depth_scale: 1000.0,
            };
            let mut rows = CroppedCloud::default();
            deproject_and_crop_into(&d, depth, &e, &bbox, &mut rows).unwrap();
            deproject_and_crop_tiled(&d, depth, &e, &bbox, &mut tiled).unwrap();
            let pts = &tiled.points;
            assert_eq!((pts.len(), tiled.pixel.len()), (rows.len(), rows.len()));
            let kept_in_row =
                |v: usize| rows.pixel.iter().filter(|&&p| p as usize / w == v).count();
            if h > 1 {
                assert_eq!(kept_in_row(1), w, "{w}x{h}: row 1 is kept whole");
                assert!(kept_in_row(0) < w, "{w}x{h}: row 0 is kept in part");
            }
            let tile_of = |px: u32| {
                let (v, u) = (px as usize / w, px as usize % w);
                (v / TILE, u / TILE, v, u)
            };
            for k in 0..pts.len() {
                let i = pts.idx[k] as usize;
                assert_eq!(pts.point(k), rows.cam[i], "{w}x{h} {k}");
                assert_eq!(tiled.pixel[k], rows.pixel[i]);
                if k > 0 {
                    assert!(tile_of(tiled.pixel[k - 1]) < tile_of(tiled.pixel[k]));
                }
            }
        }
    }
}
