//! `sensor_msgs/msg/CompressedImage` payloads: JPEG/PNG colour and image_transport's
//! `compressedDepth` (PNG), plus the PNG encoders the sample-bag generator uses.
//!
//! compressedDepth (compressed_depth_image_transport, ROS 1 and 2 alike): `format` is
//! `"<encoding>; compressedDepth png"` (older publishers: no `;` part at all), `data` is a
//! 12-byte `ConfigHeader` in the publisher's native byte order (little-endian in practice:
//! `int32 format` (0 = INV_DEPTH), `float32 depthQuantA`, `float32 depthQuantB`) followed by a
//! 16-bit single-channel PNG.
//! - `16UC1`: the PNG holds the raw depth values (the publisher zeroes values above
//!   `depth_max` x 1000, assuming millimetres); A and B are unused (0).
//! - `32FC1`: the PNG holds quantized inverse depth. With `z0` = `depth_quantization`
//!   (default 100) and `depth_max` (default 10 m): A = z0 (z0 + 1), B = 1 - A / depth_max;
//!   encoding q = u16(A / d + B) for d < depth_max, else 0 (NaN included); decoding
//!   d = A / (q - B) for q != 0, else NaN. All arithmetic in f32, as the plugin does.
//!
//! Decoded sizes are checked before allocating: at most `MAX_PIXELS` pixels, and (PNG) no more
//! output than deflate can expand the input to.

use std::io::Cursor;

use super::error::MsgError;
use super::image::{DepthData, DepthImage, RgbImage};
use super::sensor_msgs::CompressedImage;

/// Largest decoded image accepted (64 Mpx, e.g. 8192 x 8192): a guard against headers that
/// claim absurd sizes.
pub const MAX_PIXELS: usize = 1 << 26;

/// Size of compressed_depth_image_transport's `ConfigHeader`.
pub const COMPRESSED_DEPTH_HEADER_LEN: usize = 12;

/// Deflate expands at most ~1032:1; PNG transforms (palette / low bit depth expansion to 8-bit
/// RGBA) add at most 32x. A PNG claiming more output than this for its size is corrupt.
const PNG_MAX_EXPANSION: usize = 1032 * 32;

const PNG_MAGIC: &[u8] = &[0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
const JPEG_MAGIC: &[u8] = &[0xff, 0xd8, 0xff];

/// Quantization settings of compressedDepth for `32FC1` (and the max-depth cut for `16UC1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompressedDepthParams {
    /// Metres; deeper samples are stored as 0 (invalid). Plugin default 10.
    pub depth_max: f32,
    /// `z0` of the inverse-depth quantization. Plugin default 100.
    pub depth_quantization: f32,
}

impl Default for CompressedDepthParams {
    fn default() -> Self {
        CompressedDepthParams {
            depth_max: 10.0,
            depth_quantization: 100.0,
        }
    }
}

/// The inverse-depth quantization constants (A, B) for `32FC1`.
fn quant_params(p: &CompressedDepthParams) -> (f32, f32) {
    let z0 = p.depth_quantization;
    let a = z0 * (z0 + 1.0);
    (a, 1.0 - a / p.depth_max)
}

/// A decoded PNG at 8 or 16 bits per sample, before conversion.
struct Png {
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    /// Samples as the png crate writes them (16-bit big-endian).
    buf: Vec<u8>,
}

fn decode_png(data: &[u8], transform: png::Transformations) -> Result<Png, MsgError> {
    let mut decoder = png::Decoder::new(Cursor::new(data));
    decoder.set_transformations(transform);
    let mut reader = decoder.read_info().map_err(|e| MsgError::codec("png", e))?;
    let (w, h) = {
        let info = reader.info();
        (info.width, info.height)
    };
    check_pixels("png", w, h)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| MsgError::codec("png", "output size overflows"))?;
    if size > data.len().saturating_mul(PNG_MAX_EXPANSION) {
        return Err(MsgError::codec(
            "png",
            format!(
                "{w}x{h} image cannot come from {} compressed bytes",
                data.len()
            ),
        ));
    }
    let mut buf = vec![0; size];
    let out = reader
        .next_frame(&mut buf)
        .map_err(|e| MsgError::codec("png", e))?;
    buf.truncate(out.buffer_size());
    Ok(Png {
        width: out.width,
        height: out.height,
        color: out.color_type,
        depth: out.bit_depth,
        buf,
    })
}

fn check_pixels(codec: &'static str, w: u32, h: u32) -> Result<(), MsgError> {
    let n = (w as usize).saturating_mul(h as usize);
    if n > MAX_PIXELS {
        return Err(MsgError::codec(
            codec,
            format!("{w}x{h} exceeds the {MAX_PIXELS}-pixel limit"),
        ));
    }
    Ok(())
}

/// JPEG or PNG colour (any PNG colour type: grey and palette expand, alpha is dropped, 16-bit
/// samples keep their high byte) into RGB. The codec is chosen by the data's magic bytes, so
/// `format` strings such as `jpeg`, `png` or `bgr8; jpeg compressed bgr8` all work: the
/// compressed file itself is always true colour (image_transport encodes from BGR correctly).
pub fn decode_compressed_color(img: &CompressedImage<'_>) -> Result<RgbImage, MsgError> {
    if img.format.to_ascii_lowercase().contains("compresseddepth") {
        return Err(MsgError::UnsupportedEncoding {
            what: "colour compressed format (this is a depth image)",
            encoding: img.format.clone(),
        });
    }
    if img.data.starts_with(PNG_MAGIC) {
        png_to_rgb(decode_png(
            img.data,
            png::Transformations::normalize_to_color8(),
        )?)
    } else if img.data.starts_with(JPEG_MAGIC) {
        decode_jpeg(img.data)
    } else {
        Err(MsgError::UnsupportedEncoding {
            what: "compressed image format (data is neither PNG nor JPEG)",
            encoding: img.format.clone(),
        })
    }
}

fn png_to_rgb(png: Png) -> Result<RgbImage, MsgError> {
    use png::ColorType as C;
    if png.depth != png::BitDepth::Eight {
        return Err(MsgError::codec(
            "png",
            format!("unexpected {:?} output", png.depth),
        ));
    }
    let data = match png.color {
        C::Rgb => png.buf,
        C::Rgba => png
            .buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        C::Grayscale => png.buf.iter().flat_map(|&g| [g, g, g]).collect(),
        C::GrayscaleAlpha => png
            .buf
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        C::Indexed => {
            return Err(MsgError::codec("png", "palette was not expanded"));
        }
    };
    Ok(RgbImage {
        width: png.width,
        height: png.height,
        data,
    })
}

fn decode_jpeg(data: &[u8]) -> Result<RgbImage, MsgError> {
    use zune_jpeg::zune_core::{bytestream::ZCursor, colorspace::ColorSpace, options};
    let opts = options::DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(1 << 14)
        .set_max_height(1 << 14);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), opts);
    decoder
        .decode_headers()
        .map_err(|e| MsgError::codec("jpeg", format!("{e:?}")))?;
    let (w, h) = decoder
        .dimensions()
        .ok_or_else(|| MsgError::codec("jpeg", "no frame header"))?;
    check_pixels("jpeg", w as u32, h as u32)?;
    let pixels = decoder
        .decode()
        .map_err(|e| MsgError::codec("jpeg", format!("{e:?}")))?;
    if pixels.len() != w * h * 3 {
        return Err(MsgError::codec(
            "jpeg",
            format!("{} bytes decoded for {w}x{h} RGB", pixels.len()),
        ));
    }
    Ok(RgbImage {
        width: w as u32,
        height: h as u32,
        data: pixels,
    })
}

/// image_transport `compressedDepth` (PNG) into depth: `16UC1` raw values or `32FC1` metres.
///
/// Also accepted: a plain 16-bit grayscale PNG without the 12-byte header (what the ordinary
/// `compressed` transport publishes for `16UC1`, format `16UC1; png compressed ...`, or a bare
/// `png`), read as raw `16UC1` values. The two are told apart by the PNG signature at byte 0,
/// which a `ConfigHeader` (starting with int32 0) never has.
pub fn decode_compressed_depth(img: &CompressedImage<'_>) -> Result<DepthImage, MsgError> {
    const WHAT: &str = "compressedDepth";
    if img.data.starts_with(PNG_MAGIC) && !img.format.contains("compressedDepth") {
        let enc = img.format.split(';').next().unwrap_or("").trim();
        if !matches!(
            enc.to_ascii_lowercase().as_str(),
            "16uc1" | "mono16" | "png" | ""
        ) {
            return Err(MsgError::UnsupportedEncoding {
                what: "PNG depth encoding",
                encoding: img.format.clone(),
            });
        }
        let png = decode_png16(img.data, WHAT)?;
        return Ok(DepthImage {
            width: png.width,
            height: png.height,
            data: DepthData::U16(be_u16(&png.buf).collect()),
        });
    }
    let (encoding, codec) = match img.format.split_once(';') {
        None => (img.format.trim(), "png"),
        Some((enc, rest)) => {
            let rest = rest.trim();
            let codec = match rest.strip_prefix("compressedDepth") {
                Some("") => "png", // "compressedDepth" alone: png (plugin's rule)
                Some(c) => c.trim(),
                None => rest,
            };
            (enc.trim(), codec)
        }
    };
    if codec != "png" {
        return Err(MsgError::UnsupportedEncoding {
            what: "compressedDepth codec",
            encoding: img.format.clone(),
        });
    }
    let float = match encoding.to_ascii_lowercase().as_str() {
        "16uc1" | "mono16" => false,
        "32fc1" => true,
        _ => {
            return Err(MsgError::UnsupportedEncoding {
                what: "compressedDepth encoding",
                encoding: img.format.clone(),
            });
        }
    };
    // The plugin requires more than the header (an empty PNG is no image).
    let (Some(header), Some(png_bytes)) = (
        img.data.get(..COMPRESSED_DEPTH_HEADER_LEN),
        img.data.get(COMPRESSED_DEPTH_HEADER_LEN..),
    ) else {
        return Err(MsgError::bad_image(
            WHAT,
            format!(
                "{} bytes, shorter than the {COMPRESSED_DEPTH_HEADER_LEN}-byte header",
                img.data.len()
            ),
        ));
    };
    let le_f32 = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let (quant_a, quant_b) = (le_f32(&header[4..8]), le_f32(&header[8..12]));
    let png = decode_png16(png_bytes, WHAT)?;
    let raw = be_u16(&png.buf);
    let data = if float {
        DepthData::F32(
            raw.map(|q| {
                if q == 0 {
                    f32::NAN
                } else {
                    quant_a / (f32::from(q) - quant_b)
                }
            })
            .collect(),
        )
    } else {
        DepthData::U16(raw.collect())
    };
    Ok(DepthImage {
        width: png.width,
        height: png.height,
        data,
    })
}

/// A PNG that must be 16-bit single-channel (depth).
fn decode_png16(data: &[u8], what: &'static str) -> Result<Png, MsgError> {
    let png = decode_png(data, png::Transformations::IDENTITY)?;
    if png.color != png::ColorType::Grayscale || png.depth != png::BitDepth::Sixteen {
        return Err(MsgError::bad_image(
            what,
            format!(
                "PNG is {:?} {:?}, expected 16-bit grayscale",
                png.color, png.depth
            ),
        ));
    }
    Ok(png)
}

/// PNG samples are big-endian.
fn be_u16(buf: &[u8]) -> impl Iterator<Item = u16> + '_ {
    buf.chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]))
}

fn check_len(
    what: &'static str,
    width: u32,
    height: u32,
    per_px: usize,
    len: usize,
) -> Result<(), MsgError> {
    let need = (width as usize)
        .checked_mul(height as usize)
        .and_then(|n| n.checked_mul(per_px));
    if need != Some(len) {
        return Err(MsgError::bad_image(
            what,
            format!("{len} samples for a {width}x{height} image with {per_px} per pixel"),
        ));
    }
    Ok(())
}

fn encode_png(
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    bytes: &[u8],
) -> Result<Vec<u8>, MsgError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, width, height);
    enc.set_color(color);
    enc.set_depth(depth);
    // Fixed settings: the generator's files must be byte-identical on every run.
    enc.set_compression(png::Compression::Fast);
    let mut writer = enc.write_header().map_err(|e| MsgError::codec("png", e))?;
    writer
        .write_image_data(bytes)
        .map_err(|e| MsgError::codec("png", e))?;
    writer.finish().map_err(|e| MsgError::codec("png", e))?;
    Ok(out)
}

/// An 8-bit RGB PNG of `rgb` (`3 * width * height` bytes).
pub fn encode_png_rgb(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>, MsgError> {
    check_len("encode_png_rgb", width, height, 3, rgb.len())?;
    encode_png(
        width,
        height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        rgb,
    )
}

/// A 16-bit grayscale PNG of `depth` (`width * height` samples).
pub fn encode_png_depth16(width: u32, height: u32, depth: &[u16]) -> Result<Vec<u8>, MsgError> {
    check_len("encode_png_depth16", width, height, 1, depth.len())?;
    let be: Vec<u8> = depth.iter().flat_map(|v| v.to_be_bytes()).collect();
    encode_png(
        width,
        height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &be,
    )
}

/// A compressedDepth payload as compressed_depth_image_transport publishes it: returns the
/// `format` string (`"16UC1; compressedDepth png"` or `"32FC1; compressedDepth png"`) and the
/// `data` (12-byte header + PNG). `16UC1` samples above `depth_max * 1000` become 0, and
/// `32FC1` is quantized (see the module doc), exactly as the plugin does.
pub fn compressed_depth_png(
    depth: &DepthImage,
    params: &CompressedDepthParams,
) -> Result<(String, Vec<u8>), MsgError> {
    let (enc, a, b, q): (&str, f32, f32, Vec<u16>) = match &depth.data {
        DepthData::U16(v) => {
            // The plugin's cut: static_cast<unsigned short>(depth_max * 1000.0f).
            let max = (params.depth_max * 1000.0) as u16;
            let q = v.iter().map(|&d| if d > max { 0 } else { d }).collect();
            ("16UC1", 0.0, 0.0, q)
        }
        DepthData::F32(v) => {
            let (a, b) = quant_params(params);
            let q = v
                .iter()
                // `as` saturates (0 for negatives, 65535 for +inf): the plugin's C++ cast is
                // undefined there, which valid depth never reaches.
                .map(|&d| {
                    if d < params.depth_max {
                        (a / d + b) as u16
                    } else {
                        0
                    }
                })
                .collect();
            ("32FC1", a, b, q)
        }
    };
    let png = encode_png_depth16(depth.width, depth.height, &q)?;
    let mut data = Vec::with_capacity(COMPRESSED_DEPTH_HEADER_LEN + png.len());
    data.extend_from_slice(&0i32.to_le_bytes()); // INV_DEPTH
    data.extend_from_slice(&a.to_le_bytes());
    data.extend_from_slice(&b.to_le_bytes());
    data.extend_from_slice(&png);
    Ok((format!("{enc}; compressedDepth png"), data))
}
