//! Packs a folder of real RGB-D frames (`intrinsics.json` + colour and depth images, the layout
//! of `data_samples/real/rgbd/*`) into a bag with scripted robot streams.
//!
//! Depth is published as `16UC1` with `is_bigendian = 1` (big-endian samples), so readers'
//! byte-order path is exercised on real data; colour as the original JPEG/PNG file in a
//! `CompressedImage` (or, with [`ColorPacking::Raw`], decoded into an `Image` of a raw
//! encoding). The camera extrinsic is `camera_to_base` (identity by default).

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::camera::Pinhole;
use super::messages::{camera_info, ee_pose, gripper, header, tf_static};
use super::record::{Manifest, Recorder};
use super::{SynthError, topics};
use crate::bag::BagWriter;
use crate::geometry::{Se3, rz};
use crate::msg::{
    CameraInfo, CompressedImage, Image, JointState, PoseStamped, TfMessage,
    decode_compressed_color, image::pack_u16,
};

/// `intrinsics.json` of an RGB-D folder (unknown keys are ignored: they are documentation).
#[derive(Debug, Clone, Deserialize)]
pub struct FolderIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Depth units per metre.
    pub depth_scale: f64,
    /// Frame names: the stems of the files in `depth/` and `color/`.
    pub frames: Vec<String>,
}

/// One frame's files.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePaths {
    pub depth: PathBuf,
    pub color: PathBuf,
}

/// A loaded folder.
#[derive(Debug, Clone)]
pub struct RgbdFolder {
    pub dir: PathBuf,
    pub intrinsics: FolderIntrinsics,
    pub frames: Vec<FramePaths>,
}

fn input_err(path: &Path, message: impl Into<String>) -> SynthError {
    SynthError::Input {
        path: path.display().to_string(),
        message: message.into(),
    }
}

/// The file in `dir` whose stem is `stem` (any extension).
fn find_stem(dir: &Path, stem: &str) -> Result<PathBuf, SynthError> {
    let entries = std::fs::read_dir(dir).map_err(|e| input_err(dir, e.to_string()))?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_stem().is_some_and(|s| s == stem))
        .collect();
    found.sort();
    found
        .into_iter()
        .next()
        .ok_or_else(|| input_err(dir, format!("no file named {stem}.* for frame {stem}")))
}

impl RgbdFolder {
    /// Reads `intrinsics.json` and resolves each frame's files: `depth/<frame>.*` and
    /// `color/<frame>.*`, or, for a single-frame folder without those subfolders,
    /// `depth.*` and `color.*` beside `intrinsics.json`.
    pub fn load(dir: &Path) -> Result<RgbdFolder, SynthError> {
        let path = dir.join("intrinsics.json");
        let text = std::fs::read_to_string(&path).map_err(|e| input_err(&path, e.to_string()))?;
        let intrinsics: FolderIntrinsics =
            serde_json::from_str(&text).map_err(|e| input_err(&path, e.to_string()))?;
        let frames = if dir.join("depth").is_dir() {
            intrinsics
                .frames
                .iter()
                .map(|f| {
                    Ok(FramePaths {
                        depth: find_stem(&dir.join("depth"), f)?,
                        color: find_stem(&dir.join("color"), f)?,
                    })
                })
                .collect::<Result<Vec<_>, SynthError>>()?
        } else {
            vec![FramePaths {
                depth: find_stem(dir, "depth")?,
                color: find_stem(dir, "color")?,
            }]
        };
        if frames.is_empty() {
            return Err(input_err(&path, "no frames listed"));
        }
        Ok(RgbdFolder {
            dir: dir.to_path_buf(),
            intrinsics,
            frames,
        })
    }

    pub fn pinhole(&self) -> Pinhole {
        let i = &self.intrinsics;
        Pinhole {
            width: i.width,
            height: i.height,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
        }
    }
}

/// Reads a 16-bit depth image: PNG (16-bit grey) or binary PGM (`P5`, maxval > 255, samples
/// big-endian as the format defines). Returns row-major raw values.
pub fn read_depth_file(path: &Path) -> Result<(u32, u32, Vec<u16>), SynthError> {
    let bytes = std::fs::read(path).map_err(|e| input_err(path, e.to_string()))?;
    if bytes.starts_with(b"P5") {
        return parse_pgm16(&bytes).map_err(|m| input_err(path, m));
    }
    let mut decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .map_err(|e| input_err(path, e.to_string()))?;
    let info = reader.info();
    if info.bit_depth != png::BitDepth::Sixteen || info.color_type != png::ColorType::Grayscale {
        return Err(input_err(
            path,
            format!(
                "depth PNG must be 16-bit greyscale, is {:?} {:?}",
                info.bit_depth, info.color_type
            ),
        ));
    }
    let (w, h) = (info.width, info.height);
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| input_err(path, "PNG too large"))?;
    let mut buf = vec![0; size];
    reader
        .next_frame(&mut buf)
        .map_err(|e| input_err(path, e.to_string()))?;
    // PNG stores 16-bit samples big-endian.
    let values = buf
        .chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]))
        .collect();
    Ok((w, h, values))
}

/// Binary PGM with 16-bit samples: `P5 <w> <h> <maxval>` + one whitespace + big-endian data.
fn parse_pgm16(bytes: &[u8]) -> Result<(u32, u32, Vec<u16>), String> {
    let mut fields = Vec::new();
    let mut i = 2;
    while fields.len() < 3 {
        while i < bytes.len() && bytes[i].is_ascii_whitespace() {
            i += 1;
        }
        if i < bytes.len() && bytes[i] == b'#' {
            while i < bytes.len() && bytes[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        while i < bytes.len() && bytes[i].is_ascii_digit() {
            i += 1;
        }
        let text = std::str::from_utf8(&bytes[start..i]).map_err(|e| e.to_string())?;
        fields.push(
            text.parse::<u32>()
                .map_err(|_| format!("bad PGM header field at byte {start}"))?,
        );
    }
    let (w, h, maxval) = (fields[0], fields[1], fields[2]);
    if maxval < 256 {
        return Err(format!("PGM maxval {maxval}: not a 16-bit depth image"));
    }
    let data = bytes.get(i + 1..).ok_or("PGM has no pixel data")?;
    let n = (w as usize)
        .checked_mul(h as usize)
        .ok_or("PGM size overflows")?;
    if data.len() < 2 * n {
        return Err(format!(
            "PGM {w}x{h} needs {} bytes of data, has {}",
            2 * n,
            data.len()
        ));
    }
    let values = data[..2 * n]
        .chunks_exact(2)
        .map(|c| u16::from_be_bytes([c[0], c[1]]))
        .collect();
    Ok((w, h, values))
}

/// Raw `sensor_msgs/Image` colour encodings a packed folder can use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RawColor {
    Rgb8,
    Bgr8,
    Rgba8,
    Bgra8,
}

impl RawColor {
    pub fn encoding(self) -> &'static str {
        match self {
            RawColor::Rgb8 => "rgb8",
            RawColor::Bgr8 => "bgr8",
            RawColor::Rgba8 => "rgba8",
            RawColor::Bgra8 => "bgra8",
        }
    }

    /// One pixel's bytes in this encoding (alpha 255).
    fn pixel(self, [r, g, b]: [u8; 3]) -> Vec<u8> {
        match self {
            RawColor::Rgb8 => vec![r, g, b],
            RawColor::Bgr8 => vec![b, g, r],
            RawColor::Rgba8 => vec![r, g, b, 255],
            RawColor::Bgra8 => vec![b, g, r, 255],
        }
    }
}

/// How a folder's colour files are published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorPacking {
    /// The file's bytes as a `CompressedImage` on `topics::COLOR_COMPRESSED`.
    Compressed,
    /// Decoded (canopy's PNG / JPEG decoder) into an `Image` on `topics::COLOR`.
    Raw(RawColor),
}

/// How a folder is packed.
#[derive(Debug, Clone, PartialEq)]
pub struct PackSettings {
    /// Camera frame rate (one frame per tick at the dataset's rate by default).
    pub camera_hz: f64,
    pub camera_to_base: Se3,
    pub start_ns: i64,
    pub color: ColorPacking,
}

impl Default for PackSettings {
    fn default() -> Self {
        PackSettings {
            camera_hz: 10.0,
            camera_to_base: Se3::identity(),
            start_ns: 1_765_000_000_000_000_000,
            color: ColorPacking::Compressed,
        }
    }
}

/// A colour file decoded and re-encoded as a raw `Image` payload: (width, height, step, bytes).
fn raw_color(
    path: &Path,
    bytes: &[u8],
    raw: RawColor,
) -> Result<(u32, u32, u32, Vec<u8>), SynthError> {
    let msg = CompressedImage {
        header: header(0, topics::OPTICAL_FRAME)?,
        format: String::new(),
        data: bytes,
    };
    let img = decode_compressed_color(&msg).map_err(|e| input_err(path, e.to_string()))?;
    let data: Vec<u8> = img
        .data
        .chunks_exact(3)
        .flat_map(|c| raw.pixel([c[0], c[1], c[2]]))
        .collect();
    let bpp = raw.pixel([0, 0, 0]).len() as u32;
    Ok((img.width, img.height, img.width * bpp, data))
}

/// The scripted robot of a packed folder: the TCP circles slowly (radius 5 cm, yaw turning)
/// while the gripper closes and opens, so state and action are not constant.
fn scripted_tcp(t: f64) -> (Se3, f64) {
    let a = 0.6 * t;
    let pose = Se3 {
        rotation: crate::geometry::mat3_mul(
            &rz(0.3 * a),
            &[[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        ),
        translation: [0.5 + 0.05 * a.cos(), 0.05 * a.sin(), 0.3],
    };
    let width = 0.04 + 0.035 * (0.8 * t).cos();
    (pose, width)
}

/// Writes every frame of `folder` (in order) plus `/tf_static`, CameraInfo, EE pose and
/// commanded target pose (50 Hz) and gripper (20 Hz) streams covering the frames.
pub fn write_rgbd(
    sink: &mut dyn BagWriter,
    folder: &RgbdFolder,
    settings: &PackSettings,
) -> Result<Manifest, SynthError> {
    let cam = folder.pinhole();
    let mut rec = Recorder::new(sink);
    rec.add_topic::<TfMessage>(topics::TF_STATIC, false)?;
    rec.add_topic::<CameraInfo>(topics::CAMERA_INFO, false)?;
    rec.add_topic::<Image>(topics::DEPTH, true)?;
    match settings.color {
        ColorPacking::Compressed => {
            rec.add_topic::<CompressedImage>(topics::COLOR_COMPRESSED, true)?
        }
        ColorPacking::Raw(_) => rec.add_topic::<Image>(topics::COLOR, true)?,
    }
    rec.add_topic::<PoseStamped>(topics::EE_POSE, false)?;
    rec.add_topic::<PoseStamped>(topics::TARGET_POSE, false)?;
    rec.add_topic::<JointState>(topics::GRIPPER, false)?;

    let t0 = settings.start_ns;
    let ns = |s: f64| t0 + (s * 1e9).round() as i64;
    let frame_dt = 1.0 / settings.camera_hz;
    let duration = folder.frames.len() as f64 * frame_dt;

    // Robot streams first in each 20 ms slot, frames when their stamp comes (all stamps are
    // exact: log time = stamp + a fixed 2 ms, so order is by stamp).
    enum Ev {
        Pose,
        Gripper,
        Frame(usize),
    }
    let mut events: Vec<(i64, u8, Ev)> = Vec::new();
    let mut k = 0;
    while k as f64 * 0.02 <= duration + 0.2 {
        events.push((ns(k as f64 * 0.02), 1, Ev::Pose));
        k += 1;
    }
    let mut k = 0;
    while k as f64 * 0.05 <= duration + 0.2 {
        events.push((ns(k as f64 * 0.05), 2, Ev::Gripper));
        k += 1;
    }
    for i in 0..folder.frames.len() {
        events.push((ns(0.001 + i as f64 * frame_dt), 0, Ev::Frame(i)));
    }
    events.sort_by_key(|(t, order, _)| (*t, *order));

    rec.write(
        topics::TF_STATIC,
        t0,
        &tf_static(t0, &settings.camera_to_base)?,
        None,
    )?;
    for (stamp, _, ev) in events {
        let log = stamp + 2_000_000;
        match ev {
            Ev::Pose => {
                let t = (stamp - t0) as f64 * 1e-9;
                rec.write(
                    topics::EE_POSE,
                    log,
                    &ee_pose(stamp, &scripted_tcp(t).0)?,
                    None,
                )?;
                let target = ee_pose(stamp, &scripted_tcp(t + 0.1).0)?;
                rec.write(topics::TARGET_POSE, log, &target, None)?;
            }
            Ev::Gripper => {
                let (_, w) = scripted_tcp((stamp - t0) as f64 * 1e-9);
                rec.write(topics::GRIPPER, log, &gripper(stamp, w)?, None)?;
            }
            Ev::Frame(i) => {
                let paths = &folder.frames[i];
                let (w, h, depth) = read_depth_file(&paths.depth)?;
                if (w, h) != (cam.width, cam.height) {
                    return Err(input_err(
                        &paths.depth,
                        format!(
                            "is {w}x{h}, intrinsics.json says {}x{}",
                            cam.width, cam.height
                        ),
                    ));
                }
                rec.write(topics::CAMERA_INFO, log, &camera_info(stamp, &cam)?, None)?;
                let pixels = pack_u16(&depth, true);
                let msg = Image {
                    header: header(stamp, topics::OPTICAL_FRAME)?,
                    height: h,
                    width: w,
                    encoding: "16UC1".into(),
                    is_bigendian: 1,
                    step: w * 2,
                    data: &pixels,
                };
                rec.write(topics::DEPTH, log, &msg, Some(&pixels))?;
                let bytes = std::fs::read(&paths.color)
                    .map_err(|e| input_err(&paths.color, e.to_string()))?;
                let color_log = log + 1_000_000;
                match settings.color {
                    ColorPacking::Compressed => {
                        let is_png = bytes.starts_with(b"\x89PNG");
                        let msg = CompressedImage {
                            header: header(stamp, topics::OPTICAL_FRAME)?,
                            format: if is_png {
                                "rgb8; png compressed rgb8"
                            } else {
                                "rgb8; jpeg compressed bgr8"
                            }
                            .into(),
                            data: &bytes,
                        };
                        rec.write(topics::COLOR_COMPRESSED, color_log, &msg, Some(&bytes))?;
                    }
                    ColorPacking::Raw(raw) => {
                        let (cw, ch, step, pixels) = raw_color(&paths.color, &bytes, raw)?;
                        let msg = Image {
                            header: header(stamp, topics::OPTICAL_FRAME)?,
                            height: ch,
                            width: cw,
                            encoding: raw.encoding().into(),
                            is_bigendian: 0,
                            step,
                            data: &pixels,
                        };
                        rec.write(topics::COLOR, color_log, &msg, Some(&pixels))?;
                    }
                }
            }
        }
    }
    Ok(rec.finish())
}
