//! Depth image -> camera-frame points (REP-103 optical frame: x right, y down, z forward), in
//! row-major pixel order, each with its pixel index `v * width + u` (for the colour lookup).
//!
//! Fixed f32 arithmetic (ARCHITECTURE.md): `z = f32(raw) / f32(depth_scale)` for u16 depth (f32 depth is
//! metres as is), `x = xs[u] * z`, `y = ys[v] * z` with the tables of [`RayTables`].

use super::error::CloudError;
use super::intrinsics::{Intrinsics, RayTables};

/// A depth image's values: packed (`width * height` values, row-major), or the byte rows of a
/// raw `sensor_msgs/Image` read in place (no decoded copy of the image per frame, issue 13).
#[derive(Debug, Clone, Copy)]
pub enum Depth<'a> {
    /// `16UC1`: metres = raw / depth_scale (1000 for millimetres); raw 0 is invalid.
    U16 { data: &'a [u16], depth_scale: f64 },
    /// `32FC1`: metres; 0, NaN and infinities are invalid.
    F32(&'a [f32]),
    /// `16UC1` as an Image message stores it: row v starts at byte `v * step`, two bytes a
    /// sample in the given byte order; the last row may omit its padding.
    U16Rows {
        rows: &'a [u8],
        step: usize,
        big_endian: bool,
        depth_scale: f64,
    },
    /// `32FC1` rows, laid out as [`Depth::U16Rows`] with four bytes a sample.
    F32Rows {
        rows: &'a [u8],
        step: usize,
        big_endian: bool,
    },
}

impl Depth<'_> {
    /// Checks that the buffer holds a `width x height` image (`expected` = their product).
    fn check_size(&self, width: u32, height: u32, expected: usize) -> Result<(), CloudError> {
        let packed = |len: usize| {
            if len == expected {
                Ok(())
            } else {
                Err(CloudError::DepthSizeMismatch {
                    width,
                    height,
                    len,
                    expected,
                })
            }
        };
        let rows = |rows: &[u8], step: usize, bytes: usize| {
            // width, height <= 2^24 (checked by pixel_count), so none of this overflows u64.
            let row_len = width as usize * bytes;
            let need = (height as usize - 1) * step + row_len;
            if step < row_len || rows.len() < need {
                Err(CloudError::DepthRowsTooShort {
                    width,
                    height,
                    step,
                    len: rows.len(),
                })
            } else {
                Ok(())
            }
        };
        match *self {
            Depth::U16 { data, .. } => packed(data.len()),
            Depth::F32(data) => packed(data.len()),
            Depth::U16Rows { rows: r, step, .. } => rows(r, step, 2),
            Depth::F32Rows { rows: r, step, .. } => rows(r, step, 4),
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

    /// `z` is finite, non-zero and inside the range (NaN fails every comparison). `&`, not
    /// `&&`: branch-free, so that the crop's row loop vectorizes.
    #[inline]
    pub(crate) fn accepts(&self, z: f32) -> bool {
        let z64 = f64::from(z);
        (z != 0.0) & (z64 >= self.min_m) & (z64 <= self.max_m) & z.is_finite()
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

    /// Deprojects one frame; the depth buffer must hold exactly `width * height` values (or, for
    /// byte rows, `height` rows of `step` bytes).
    pub fn deproject(&self, depth: Depth<'_>) -> Result<CameraPoints, CloudError> {
        let mut out = CameraPoints::default();
        self.for_each_point(depth, |xyz, pixel| {
            out.xyz.push(xyz);
            out.pixel.push(pixel);
        })?;
        Ok(out)
    }

    /// Calls `f(camera point, pixel index)` for every valid depth pixel, in row-major order
    /// ([`Deprojector::deproject`] collects them).
    pub fn for_each_point(
        &self,
        depth: Depth<'_>,
        mut f: impl FnMut([f32; 3], u32),
    ) -> Result<(), CloudError> {
        let w = self.intrinsics.width as usize;
        self.for_each_row(depth, |v, yv, zs| {
            for (u, (&xu, &z)) in self.tables.xs.iter().zip(zs).enumerate() {
                if self.range.accepts(z) {
                    // v * w + u < width * height <= u32::MAX (checked by pixel_count).
                    f([xu * z, yv * z, z], (v * w + u) as u32);
                }
            }
        })
    }

    /// Calls `row(v, ys[v], z)` for every row v of the image with the row's depths in metres
    /// (before the range check): the one place depth values are decoded, shared by
    /// [`Deprojector::for_each_point`] and [`super::crop::deproject_and_crop_into`]. u16 depth
    /// is `z = f32(raw) / f32(depth_scale)`, a division rather than a multiplication by the
    /// reciprocal so that the last bit is the reference's (raw 0 gives 0, which no range
    /// accepts); a row is decoded into one buffer of `width` values in a loop that vectorizes.
    pub(crate) fn for_each_row(
        &self,
        depth: Depth<'_>,
        mut row: impl FnMut(usize, f32, &[f32]),
    ) -> Result<(), CloudError> {
        let (width, height) = (self.intrinsics.width, self.intrinsics.height);
        let expected = self.intrinsics.pixel_count()?;
        depth.check_size(width, height, expected)?;
        let scale = match depth {
            Depth::U16 { depth_scale, .. } | Depth::U16Rows { depth_scale, .. } => {
                let s = depth_scale as f32;
                if !(s.is_finite() && s > 0.0) {
                    return Err(CloudError::InvalidDepthScale(depth_scale));
                }
                s
            }
            Depth::F32(_) | Depth::F32Rows { .. } => 1.0,
        };
        let w = width as usize;
        let ys = &self.tables.ys;
        let mut z = vec![0.0f32; w];
        // Sizes were checked above, so every row below is whole; `get` keeps a short one an
        // error rather than a panic all the same.
        let short = |step: usize, len: usize| CloudError::DepthRowsTooShort {
            width,
            height,
            step,
            len,
        };
        match depth {
            Depth::U16 { data, .. } => {
                for (v, (raw, &yv)) in data.chunks_exact(w).zip(ys).enumerate() {
                    for (z, &raw) in z.iter_mut().zip(raw) {
                        *z = f32::from(raw) / scale;
                    }
                    row(v, yv, &z);
                }
            }
            Depth::F32(data) => {
                for (v, (zs, &yv)) in data.chunks_exact(w).zip(ys).enumerate() {
                    row(v, yv, zs);
                }
            }
            Depth::U16Rows {
                rows,
                step,
                big_endian,
                ..
            } => decode_rows(rows, step, ys, &mut z, short, &mut row, |b: [u8; 2]| {
                let raw = if big_endian {
                    u16::from_be_bytes(b)
                } else {
                    u16::from_le_bytes(b)
                };
                f32::from(raw) / scale
            })?,
            Depth::F32Rows {
                rows,
                step,
                big_endian,
            } => decode_rows(rows, step, ys, &mut z, short, &mut row, |b: [u8; 4]| {
                if big_endian {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                }
            })?,
        }
        Ok(())
    }
}

/// The byte-row layouts' loop: row v is the `width` samples of `N` bytes at `v * step`, each
/// decoded to metres by `decode` into `z`, then handed to `row` as in
/// [`Deprojector::for_each_row`]. A row the bytes cannot hold is `short(step, len)`.
fn decode_rows<const N: usize>(
    rows: &[u8],
    step: usize,
    ys: &[f32],
    z: &mut [f32],
    short: impl Fn(usize, usize) -> CloudError,
    row: &mut impl FnMut(usize, f32, &[f32]),
    decode: impl Fn([u8; N]) -> f32,
) -> Result<(), CloudError> {
    let w = z.len();
    for (v, &yv) in ys.iter().enumerate() {
        let bytes = rows
            .get(v * step..v * step + N * w)
            .ok_or_else(|| short(step, rows.len()))?;
        for (z, &b) in z.iter_mut().zip(bytes.as_chunks::<N>().0) {
            *z = decode(b);
        }
        row(v, yv, z);
    }
    Ok(())
}

/// One-shot [`Deprojector::deproject`] (builds the tables for this call).
pub fn deproject(
    intrinsics: &Intrinsics,
    depth: Depth<'_>,
    range: DepthRange,
) -> Result<CameraPoints, CloudError> {
    Deprojector::new(*intrinsics, range)?.deproject(depth)
}
