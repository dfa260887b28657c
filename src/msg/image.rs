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

/// The depth samples of a raw `Image`, read in place: its checked row layout over the message's
/// bytes (what ingest deprojects from, without a decoded copy per frame: issue 13 item 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRows<'a> {
    pub width: u32,
    pub height: u32,
    /// Bytes from one row's start to the next (`step`); the last row may omit its padding.
    pub step: usize,
    pub big_endian: bool,
    /// `32FC1` (4-byte f32 metres) rather than `16UC1`/`mono16` (2-byte raw units).
    pub float: bool,
    /// The message's pixel bytes, at least `(height - 1) * step + width * bytes` of them.
    pub data: &'a [u8],
}

/// Checks a `16UC1`/`mono16` or `32FC1` image's encoding and layout; the samples stay in place.
pub fn depth_rows<'a>(img: &Image<'a>) -> Result<DepthRows<'a>, MsgError> {
    let float = match img.encoding.to_ascii_lowercase().as_str() {
        "16uc1" | "mono16" => false,
        "32fc1" => true,
        _ => {
            return Err(MsgError::UnsupportedEncoding {
                what: "depth image encoding",
                encoding: img.encoding.clone(),
            });
        }
    };
    let layout = Layout::of(img, if float { 4 } else { 2 })?;
    Ok(DepthRows {
        width: img.width,
        height: img.height,
        step: layout.step,
        big_endian: img.is_bigendian != 0,
        float,
        data: img.data,
    })
}

/// `16UC1`/`mono16` (raw u16) or `32FC1` (f32 metres) into packed samples.
pub fn decode_depth(img: &Image<'_>) -> Result<DepthImage, MsgError> {
    let rows = depth_rows(img)?;
    let big = rows.big_endian;
    let layout = Layout::of(img, if rows.float { 4 } else { 2 })?;
    let data = if rows.float {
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
    } else {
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
    };
    Ok(DepthImage {
        width: img.width,
        height: img.height,
        data,
    })
}

/// Bytes per pixel and the positions of R, G, B in a pixel of a raw colour encoding.
fn color_layout(img: &Image<'_>) -> Result<(usize, [usize; 3]), MsgError> {
    match img.encoding.to_ascii_lowercase().as_str() {
        "rgb8" => Ok((3, [0, 1, 2])),
        "bgr8" => Ok((3, [2, 1, 0])),
        "rgba8" => Ok((4, [0, 1, 2])),
        "bgra8" => Ok((4, [2, 1, 0])),
        _ => Err(MsgError::UnsupportedEncoding {
            what: "colour image encoding",
            encoding: img.encoding.clone(),
        }),
    }
}

/// `rgb8`, `bgr8`, `rgba8`, `bgra8` into packed RGB (alpha dropped).
pub fn decode_color(img: &Image<'_>) -> Result<RgbImage, MsgError> {
    let (bpp, [r, g, b]) = color_layout(img)?;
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

/// The pixels of a raw colour `Image`, read in place one at a time: ingest looks up only the
/// sampled points' colours instead of decoding the whole image (issue 13 item 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ColorRows<'a> {
    pub width: u32,
    pub height: u32,
    step: usize,
    bytes_per_pixel: usize,
    /// Where R, G and B are in a pixel.
    channels: [usize; 3],
    data: &'a [u8],
}

impl ColorRows<'_> {
    /// RGB of pixel `v * width + u`, as [`decode_color`] has it; `None` outside the image.
    pub fn rgb(&self, pixel: u32) -> Option<[u8; 3]> {
        let w = self.width as usize;
        if w == 0 {
            return None;
        }
        let (v, u) = (pixel as usize / w, pixel as usize % w);
        if v >= self.height as usize {
            return None;
        }
        let at = v * self.step + u * self.bytes_per_pixel;
        let px = self.data.get(at..at + self.bytes_per_pixel)?;
        let [r, g, b] = self.channels;
        Some([px[r], px[g], px[b]])
    }
}

/// Checks a raw colour image's encoding and layout (as [`decode_color`] does); the pixels stay
/// in place.
pub fn color_rows<'a>(img: &Image<'a>) -> Result<ColorRows<'a>, MsgError> {
    let (bytes_per_pixel, channels) = color_layout(img)?;
    let layout = Layout::of(img, bytes_per_pixel)?;
    Ok(ColorRows {
        width: img.width,
        height: img.height,
        step: layout.step,
        bytes_per_pixel,
        channels,
        data: img.data,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3x2 image in `encoding` with `pad` bytes after each row but the last.
    fn image<'a>(encoding: &str, bpp: usize, pad: usize, data: &'a mut Vec<u8>) -> Image<'a> {
        let (w, h) = (3usize, 2usize);
        data.clear();
        for v in 0..h {
            for i in 0..w * bpp {
                data.push((10 * v + i) as u8);
            }
            if v + 1 < h {
                data.extend(std::iter::repeat_n(0xee, pad));
            }
        }
        Image {
            header: Default::default(),
            height: h as u32,
            width: w as u32,
            encoding: encoding.into(),
            is_bigendian: 0,
            step: (w * bpp + pad) as u32,
            data,
        }
    }

    /// Reading one pixel in place gives what the whole-image decode gives, for every raw
    /// encoding, padded rows included; past the last pixel there is none.
    #[test]
    fn colour_pixels_in_place_equal_the_decoded_image() {
        let mut buf = Vec::new();
        for (enc, bpp) in [("rgb8", 3), ("BGR8", 3), ("rgba8", 4), ("bgra8", 4)] {
            for pad in [0, 5] {
                let img = image(enc, bpp, pad, &mut buf);
                let decoded = decode_color(&img).unwrap();
                let rows = color_rows(&img).unwrap();
                for p in 0..6u32 {
                    let i = 3 * p as usize;
                    assert_eq!(
                        rows.rgb(p),
                        Some([decoded.data[i], decoded.data[i + 1], decoded.data[i + 2]]),
                        "{enc}, pad {pad}, pixel {p}"
                    );
                }
                assert_eq!(rows.rgb(6), None);
            }
        }
        let mut img = image("rgb8", 3, 0, &mut buf);
        img.encoding = "mono8".into();
        assert!(color_rows(&img).is_err());
    }
}
