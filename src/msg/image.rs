//! Pixel payloads of `sensor_msgs/msg/Image`: depth (`16UC1`/`mono16`, `32FC1`) and colour
//! (`rgb8`, `bgr8`, `rgba8`, `bgra8`) into tightly packed buffers.
//!
//! `step` (row length in bytes) may exceed `width * bytes per pixel` (row padding); the last
//! row may omit its padding. `is_bigendian` is honoured for multi-byte samples. Encoding names
//! compare case-insensitively (drivers differ on `16UC1` vs `16uc1`).

use super::error::MsgError;
use super::sensor_msgs::Image;

/// Depth samples in row-major order, `width * height` of them.
#[derive(Debug, Clone, PartialEq)]
pub enum DepthData {
    /// Raw units (`16UC1`/`mono16`; the pipeline's `depth_scale` converts to metres), 0 = invalid.
    U16(Vec<u16>),
    /// Metres (`32FC1`), NaN / 0 = invalid.
    F32(Vec<f32>),
}

/// A decoded depth image.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: DepthData,
}

/// A decoded colour image, RGB interleaved, row-major, `3 * width * height` bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Row geometry of an `Image` payload, checked against its buffer.
struct Layout {
    /// Bytes of pixels in one row (`width * bytes per pixel`).
    row_len: usize,
    /// Bytes from one row's start to the next (`step`, >= `row_len`).
    step: usize,
    height: usize,
}

impl Layout {
    /// Checks `step` and the buffer size: all rows but the last need `step` bytes, the last
    /// needs `row_len` (some writers omit its padding).
    fn of(img: &Image<'_>, bytes_per_pixel: usize) -> Result<Layout, MsgError> {
        const WHAT: &str = "sensor_msgs/msg/Image";
        let (width, height, step) = (img.width as usize, img.height as usize, img.step as usize);
        let row_len = width
            .checked_mul(bytes_per_pixel)
            .ok_or_else(|| MsgError::bad_image(WHAT, format!("width {width} overflows")))?;
        if step < row_len {
            return Err(MsgError::bad_image(
                WHAT,
                format!(
                    "step {step} < width {width} x {bytes_per_pixel} bytes ({})",
                    img.encoding
                ),
            ));
        }
        let need = match height.checked_sub(1) {
            None => 0,
            Some(h1) => h1
                .checked_mul(step)
                .and_then(|n| n.checked_add(row_len))
                .ok_or_else(|| MsgError::bad_image(WHAT, "height x step overflows"))?,
        };
        if img.data.len() < need {
            return Err(MsgError::bad_image(
                WHAT,
                format!(
                    "data has {} bytes, {width}x{height} {} with step {step} needs {need}",
                    img.data.len(),
                    img.encoding
                ),
            ));
        }
        Ok(Layout {
            row_len,
            step,
            height,
        })
    }

    /// Number of pixels (bounded by the buffer size once `of` succeeded).
    fn pixels(&self, bytes_per_pixel: usize) -> usize {
        self.row_len / bytes_per_pixel * self.height
    }

    /// The pixel bytes of each row.
    fn rows<'a>(&self, data: &'a [u8]) -> impl Iterator<Item = &'a [u8]> + use<'a> {
        let (row_len, step, height) = (self.row_len, self.step, self.height);
        // A 0-width image has no bytes to walk (and `chunks` needs a non-zero size).
        let rows = if row_len == 0 { 0 } else { height };
        // `of` checked that every row start + row_len is inside `data`.
        data.chunks(step.max(1))
            .take(rows)
            .map(move |chunk| &chunk[..row_len])
    }
}

/// `16UC1`/`mono16` (raw u16) or `32FC1` (f32 metres) into packed samples.
pub fn decode_depth(img: &Image<'_>) -> Result<DepthImage, MsgError> {
    let big = img.is_bigendian != 0;
    let enc = img.encoding.to_ascii_lowercase();
    let data = match enc.as_str() {
        "16uc1" | "mono16" => {
            let layout = Layout::of(img, 2)?;
            let mut out = Vec::with_capacity(layout.pixels(2));
            for row in layout.rows(img.data) {
                out.extend(row.chunks_exact(2).map(|c| {
                    let b = [c[0], c[1]];
                    if big {
                        u16::from_be_bytes(b)
                    } else {
                        u16::from_le_bytes(b)
                    }
                }));
            }
            DepthData::U16(out)
        }
        "32fc1" => {
            let layout = Layout::of(img, 4)?;
            let mut out = Vec::with_capacity(layout.pixels(4));
            for row in layout.rows(img.data) {
                out.extend(row.chunks_exact(4).map(|c| {
                    let b = [c[0], c[1], c[2], c[3]];
                    if big {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    }
                }));
            }
            DepthData::F32(out)
        }
        _ => {
            return Err(MsgError::UnsupportedEncoding {
                what: "depth image encoding",
                encoding: img.encoding.clone(),
            });
        }
    };
    Ok(DepthImage {
        width: img.width,
        height: img.height,
        data,
    })
}

/// `rgb8`, `bgr8`, `rgba8`, `bgra8` into packed RGB (alpha dropped).
pub fn decode_color(img: &Image<'_>) -> Result<RgbImage, MsgError> {
    let enc = img.encoding.to_ascii_lowercase();
    // (bytes per pixel, index of R, G, B in a pixel)
    let (bpp, [r, g, b]) = match enc.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        _ => {
            return Err(MsgError::UnsupportedEncoding {
                what: "colour image encoding",
                encoding: img.encoding.clone(),
            });
        }
    };
    let layout = Layout::of(img, bpp)?;
    let mut out = Vec::with_capacity(layout.pixels(bpp) * 3);
    for row in layout.rows(img.data) {
        for px in row.chunks_exact(bpp) {
            out.extend_from_slice(&[px[r], px[g], px[b]]);
        }
    }
    Ok(RgbImage {
        width: img.width,
        height: img.height,
        data: out,
    })
}

/// Serializes u16 samples for an `Image` payload (`16UC1`, step = 2 * width).
pub fn pack_u16(values: &[u16], big_endian: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * 2);
    for &v in values {
        out.extend_from_slice(&if big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        });
    }
    out
}

/// Serializes f32 samples for an `Image` payload (`32FC1`, step = 4 * width).
pub fn pack_f32(values: &[f32], big_endian: bool) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * 4);
    for &v in values {
        out.extend_from_slice(&if big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        });
    }
    out
}
