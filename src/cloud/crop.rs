//! Camera -> base frame (`p_base = R p_cam + t`, in f64 from the f32 camera point, stored as f32)
//! and the inclusive axis-aligned crop box in the base frame. Row-major order is kept, and so are
//! both coordinate sets: FPS runs on the camera-frame ones, so its picks cannot depend on the
//! extrinsic, while the dataset stores the base-frame ones.

use super::deproject::{CameraPoints, Deprojector, Depth};
use super::error::CloudError;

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
    /// dataset stores lies inside the box as written).
    #[inline]
    pub fn contains(&self, p: [f32; 3]) -> bool {
        let inside = |a: usize| {
            let v = f64::from(p[a]);
            v >= self.min[a] && v <= self.max[a]
        };
        inside(0) && inside(1) && inside(2)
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

    /// Transforms one camera point and keeps it when it is inside `bbox`: the crop step of both
    /// [`transform_and_crop`] and [`deproject_and_crop_into`].
    #[inline(always)]
    fn keep_if_inside(&mut self, cam: [f32; 3], pixel: u32, extrinsic: &Extrinsic, bbox: &CropBox) {
        let base = extrinsic.apply(cam);
        if bbox.contains(base) {
            self.cam.push(cam);
            self.base.push(base);
            self.pixel.push(pixel);
        }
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
        out.keep_if_inside(cam, pixel, extrinsic, bbox);
    }
    Ok(out)
}

/// Deprojects `depth`, transforms and crops in one pass over the image, into `out` (cleared
/// first; its buffers are reused, so a caller that keeps `out` allocates nothing per frame).
/// The same points in the same order as [`Deprojector::deproject`] then [`transform_and_crop`]
/// (issue 13 item 2: no camera-point list between the two).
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
    deprojector.for_each_point(depth, |cam, pixel| {
        out.keep_if_inside(cam, pixel, extrinsic, bbox);
    })
}
