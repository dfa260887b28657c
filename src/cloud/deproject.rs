//! Depth image -> camera-frame points (REP-103 optical frame: x right, y down, z forward), in
//! row-major pixel order, each with its pixel index `v * width + u` (for the colour lookup).
//!
//! Fixed f32 arithmetic (ARCHITECTURE.md): `z = f32(raw) / f32(depth_scale)` for u16 depth (f32 depth is
//! metres as is), `x = xs[u] * z`, `y = ys[v] * z` with the tables of [`RayTables`].

use super::error::CloudError;
use super::intrinsics::{Intrinsics, RayTables};

/// A depth image's values, row-major without padding (`width * height` values).
#[derive(Debug, Clone, Copy)]
pub enum Depth<'a> {
    /// `16UC1`: metres = raw / depth_scale (1000 for millimetres); raw 0 is invalid.
    U16 { data: &'a [u16], depth_scale: f64 },
    /// `32FC1`: metres; 0, NaN and infinities are invalid.
    F32(&'a [f32]),
}

impl Depth<'_> {
    fn len(&self) -> usize {
        match self {
            Depth::U16 { data, .. } => data.len(),
            Depth::F32(data) => data.len(),
        }
    }
}

/// Inclusive range of valid depths in metres, compared on `f64(z)` of the f32 depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRange {
    pub min_m: f64,
    pub max_m: f64,
}

impl DepthRange {
    pub fn new(min_m: f64, max_m: f64) -> Result<Self, CloudError> {
        let r = Self { min_m, max_m };
        r.validate()?;
        Ok(r)
    }

    pub fn validate(&self) -> Result<(), CloudError> {
        if self.min_m.is_finite() && self.max_m.is_finite() && self.min_m <= self.max_m {
            Ok(())
        } else {
            Err(CloudError::InvalidDepthRange {
                min_m: self.min_m,
                max_m: self.max_m,
            })
        }
    }

    /// `z` is finite, non-zero and inside the range (NaN fails every comparison).
    #[inline]
    fn accepts(&self, z: f32) -> bool {
        let z64 = f64::from(z);
        z != 0.0 && z64 >= self.min_m && z64 <= self.max_m && z.is_finite()
    }
}

/// Valid depth pixels as camera-frame points, in row-major pixel order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraPoints {
    /// Camera-frame coordinates (metres, f32).
    pub xyz: Vec<[f32; 3]>,
    /// Pixel index `v * width + u` of each point.
    pub pixel: Vec<u32>,
}

impl CameraPoints {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }

    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}

/// A camera's deprojection, set up once (tables) and applied to every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Deprojector {
    intrinsics: Intrinsics,
    tables: RayTables,
    range: DepthRange,
}

impl Deprojector {
    pub fn new(intrinsics: Intrinsics, range: DepthRange) -> Result<Self, CloudError> {
        range.validate()?;
        let tables = RayTables::new(&intrinsics)?;
        Ok(Self {
            intrinsics,
            tables,
            range,
        })
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    pub fn tables(&self) -> &RayTables {
        &self.tables
    }

    pub fn range(&self) -> DepthRange {
        self.range
    }

    /// Deprojects one frame; the depth buffer must hold exactly `width * height` values.
    pub fn deproject(&self, depth: Depth<'_>) -> Result<CameraPoints, CloudError> {
        let (width, height) = (self.intrinsics.width, self.intrinsics.height);
        let expected = self.intrinsics.pixel_count()?;
        if depth.len() != expected {
            return Err(CloudError::DepthSizeMismatch {
                width,
                height,
                len: depth.len(),
                expected,
            });
        }
        let scale = match depth {
            Depth::U16 { depth_scale, .. } => {
                let s = depth_scale as f32;
                if !(s.is_finite() && s > 0.0) {
                    return Err(CloudError::InvalidDepthScale(depth_scale));
                }
                s
            }
            Depth::F32(_) => 1.0,
        };
        let mut out = CameraPoints::default();
        let w = width as usize;
        for (v, &yv) in self.tables.ys.iter().enumerate() {
            let row_start = v * w;
            for (u, &xu) in self.tables.xs.iter().enumerate() {
                let i = row_start + u;
                let z = match depth {
                    Depth::U16 { data, .. } => match data.get(i) {
                        // raw 0 is invalid whatever the range says.
                        Some(&0) | None => continue,
                        // z = f32(raw) / f32(depth_scale): a division, not a multiplication
                        // by the reciprocal, so the last bit is the reference's.
                        Some(&raw) => f32::from(raw) / scale,
                    },
                    Depth::F32(data) => match data.get(i) {
                        Some(&z) => z,
                        None => continue,
                    },
                };
                if !self.range.accepts(z) {
                    continue;
                }
                out.xyz.push([xu * z, yv * z, z]);
                // i < width * height <= u32::MAX (checked by pixel_count).
                out.pixel.push(i as u32);
            }
        }
        Ok(out)
    }
}

/// One-shot [`Deprojector::deproject`] (builds the tables for this call).
pub fn deproject(
    intrinsics: &Intrinsics,
    depth: Depth<'_>,
    range: DepthRange,
) -> Result<CameraPoints, CloudError> {
    Deprojector::new(*intrinsics, range)?.deproject(depth)
}
