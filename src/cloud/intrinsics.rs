//! Pinhole intrinsics and the per-column / per-row ray tables of ARCHITECTURE.md's fixed arithmetic:
//! `xs[u] = (f32(u) - f32(cx)) / f32(fx)`, `ys[v] = (f32(v) - f32(cy)) / f32(fy)`.

use super::error::CloudError;

/// Largest width / height: every column and row index is then exact as f32 (2^24).
const MAX_SIDE: u32 = 1 << 24;

/// Pinhole camera intrinsics of the depth image (values as CameraInfo carries them, f64).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Checked constructor: sizes in `1..=2^24` with at most `u32::MAX` pixels, `f32(fx)`, `f32(fy)`
    /// finite and > 0, `f32(cx)`, `f32(cy)` finite.
    pub fn new(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
    ) -> Result<Self, CloudError> {
        let k = Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        };
        k.validate()?;
        Ok(k)
    }

    /// From a row-major CameraInfo `K` = [fx, s, cx, 0, fy, cy, 0, 0, 1]; a non-zero skew or a
    /// last row other than (0, 0, 1) is rejected, since the deprojection is a plain pinhole.
    pub fn from_k(width: u32, height: u32, k: &[f64; 9]) -> Result<Self, CloudError> {
        let fixed: [(&'static str, usize, f64); 5] = [
            ("K[1] (skew)", 1, 0.0),
            ("K[3]", 3, 0.0),
            ("K[6]", 6, 0.0),
            ("K[7]", 7, 0.0),
            ("K[8]", 8, 1.0),
        ];
        for (field, i, want) in fixed {
            let value = k[i];
            if value != want {
                return Err(CloudError::InvalidIntrinsics {
                    field,
                    value,
                    why: "not a plain pinhole K",
                });
            }
        }
        Self::new(width, height, k[0], k[4], k[2], k[5])
    }

    /// Checks the invariants documented on [`Intrinsics::new`].
    pub fn validate(&self) -> Result<(), CloudError> {
        self.pixel_count()?;
        for (field, value) in [("fx", self.fx), ("fy", self.fy)] {
            let v32 = value as f32;
            if !(v32.is_finite() && v32 > 0.0) {
                return Err(CloudError::InvalidIntrinsics {
                    field,
                    value,
                    why: "must be finite and > 0 as f32",
                });
            }
        }
        for (field, value) in [("cx", self.cx), ("cy", self.cy)] {
            if !(value as f32).is_finite() {
                return Err(CloudError::InvalidIntrinsics {
                    field,
                    value,
                    why: "must be finite as f32",
                });
            }
        }
        Ok(())
    }

    /// `width * height`, checked (at most `u32::MAX`, so a pixel index fits a u32).
    pub fn pixel_count(&self) -> Result<usize, CloudError> {
        let too_large = CloudError::ImageTooLarge {
            width: self.width,
            height: self.height,
        };
        if self.width == 0 || self.height == 0 {
            return Err(CloudError::InvalidIntrinsics {
                field: if self.width == 0 { "width" } else { "height" },
                value: 0.0,
                why: "must be > 0",
            });
        }
        if self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(too_large);
        }
        let count =
            u32::try_from(u64::from(self.width) * u64::from(self.height)).map_err(|_| too_large)?;
        Ok(count as usize)
    }
}

/// Per-column and per-row ray factors: the camera point of pixel (u, v) at depth z is
/// `(xs[u] * z, ys[v] * z, z)`, every step in f32.
#[derive(Debug, Clone, PartialEq)]
pub struct RayTables {
    pub xs: Vec<f32>,
    pub ys: Vec<f32>,
}

impl RayTables {
    pub fn new(k: &Intrinsics) -> Result<Self, CloudError> {
        k.validate()?;
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        // `u as f32` is exact: sides are at most 2^24 (checked by validate).
        let xs = (0..k.width).map(|u| (u as f32 - cx) / fx).collect();
        let ys = (0..k.height).map(|v| (v as f32 - cy) / fy).collect();
        Ok(Self { xs, ys })
    }
}
