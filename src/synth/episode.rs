//! One synthetic demonstration written as ROS 2 messages into a bag: depth (16UC1 mm), colour
//! (rgb8), CameraInfo, `/tf_static`, EE pose (PoseStamped) and gripper (JointState).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::json;
use sha2::{Digest, Sha256};

use super::camera::{DepthNoise, Frame, Pinhole, look_at, render};
use super::demo::{Demo, EpisodeLayout, layout_scene_at, marker_is_clear};
use super::messages::{camera_info, ee_pose, gripper, header, tf_static};
use super::record::{Manifest, Recorder};
use super::streams::{Publish, Rates, timeline};
use super::{SynthError, topics};
use crate::bag::BagWriter;
use crate::geometry::{Se3, mat3_mul_vec, rz};
use crate::hex;
use crate::msg::{CameraInfo, Image, JointState, PoseStamped, TfMessage, image::pack_u16};

/// Everything about a synthetic recording except the episode's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSettings {
    pub camera: Pinhole,
    pub duration_s: f64,
    pub rates: Rates,
    /// 16UC1 units per metre.
    pub depth_scale: f64,
    pub noise: DepthNoise,
    /// The camera's optical frame in the robot base frame.
    pub camera_to_base: Se3,
    /// Re-expresses every published pose and the camera extrinsic in another base frame
    /// (p -> G p), leaving the images untouched: the same recording seen from a moved base.
    pub base_transform: Se3,
    pub with_color: bool,
    /// Episode start, ns since the epoch (no wall clock: files are byte-identical per seed).
    pub start_ns: i64,
    /// How a set moves each episode's task layout (`canopy-synth --layout`).
    pub layout: LayoutRange,
    /// Draw the place target on the table (`canopy-synth --target-marker`).
    pub target_marker: bool,
}

/// Which SE(2) of the table moves an episode's task layout (block, target, clutter) about
/// [`LAYOUT_PIVOT`]: the paper's seen and novel scenes (issue 11, "Build" 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LayoutRange {
    /// Not moved: the committed samples.
    #[default]
    Fixed,
    /// The training range: |yaw| <= [`SEEN_MAX_YAW_DEG`], |shift| <= [`SEEN_MAX_SHIFT_M`].
    Seen,
    /// Outside it: |yaw| in [`NOVEL_YAW_DEG`], |shift| in [`NOVEL_SHIFT_M`].
    Novel,
}

/// The point of the table the layout turns about: the middle of the block and target areas.
pub const LAYOUT_PIVOT: [f64; 2] = [0.55, 0.0];
pub const SEEN_MAX_YAW_DEG: f64 = 15.0;
pub const SEEN_MAX_SHIFT_M: f64 = 0.03;
/// Novel layouts keep the marker and the block inside the sample crop box (x 0.10…1.00,
/// y ±0.45) at their extremes.
pub const NOVEL_YAW_DEG: [f64; 2] = [25.0, 40.0];
pub const NOVEL_SHIFT_M: [f64; 2] = [0.05, 0.07];

/// An SE(2) of the table: yaw (rad) about [`LAYOUT_PIVOT`], then a shift (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LayoutShift {
    pub yaw: f64,
    pub shift_xy: [f64; 2],
}

impl LayoutShift {
    /// p -> Rz(yaw) (p - c) + c + shift, c = [`LAYOUT_PIVOT`] on the table.
    pub fn se3(&self) -> Se3 {
        let r = rz(self.yaw);
        let c = [LAYOUT_PIVOT[0], LAYOUT_PIVOT[1], 0.0];
        let rc = mat3_mul_vec(&r, &c);
        Se3::new(
            r,
            [
                c[0] - rc[0] + self.shift_xy[0],
                c[1] - rc[1] + self.shift_xy[1],
                0.0,
            ],
        )
    }
}

impl LayoutRange {
    /// One draw: `None` for [`LayoutRange::Fixed`] (which draws nothing). Seen: yaw uniform,
    /// shift uniform on the disc; novel: |yaw| and |shift| uniform in their bands, signs and
    /// direction uniform.
    pub fn draw<R: rand::Rng + ?Sized>(self, rng: &mut R) -> Option<LayoutShift> {
        use std::f64::consts::TAU;
        let (yaw_band, shift_band) = match self {
            LayoutRange::Fixed => return None,
            LayoutRange::Seen => ([0.0, SEEN_MAX_YAW_DEG], [0.0, SEEN_MAX_SHIFT_M]),
            LayoutRange::Novel => (NOVEL_YAW_DEG, NOVEL_SHIFT_M),
        };
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let yaw = sign * rng.random_range(yaw_band[0]..yaw_band[1]).to_radians();
        // Uniform on the annulus (the disc for seen): r^2 uniform.
        let (a2, b2) = (shift_band[0].powi(2), shift_band[1].powi(2));
        let r = rng.random_range(a2..b2).sqrt();
        let phi = rng.random_range(0.0..TAU);
        Some(LayoutShift {
            yaw,
            shift_xy: [r * phi.cos(), r * phi.sin()],
        })
    }
}

/// Redraws of a layout whose target marker is not clear (about 31% of [`random_layout`]'s
/// draws put the marker under the block's start or the fingers grasping it) before one is kept
/// anyway.
const MARKER_REDRAWS: usize = 1000;

/// The layouts of a set of `episodes` from `seed`: [`random_layout`] per episode (the same draws
/// for every range), each moved by a `range` draw from a stream of its own, and the draw. With
/// `target_marker`, a layout whose marker is not clear ([`marker_is_clear`]) is drawn again from
/// the same stream; without, the draws are the committed samples'.
pub fn set_layouts(
    seed: u64,
    episodes: usize,
    range: LayoutRange,
    target_marker: bool,
) -> Vec<(EpisodeLayout, Option<LayoutShift>)> {
    let mut layout_rng = ChaCha8Rng::seed_from_u64(seed);
    let mut shift_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7133_0003);
    (0..episodes)
        .map(|_| {
            let mut layout = random_layout(&mut layout_rng);
            for _ in 0..MARKER_REDRAWS {
                if !target_marker || marker_is_clear(&layout) {
                    break;
                }
                layout = random_layout(&mut layout_rng);
            }
            match range.draw(&mut shift_rng) {
                Some(shift) => (layout.moved(&shift.se3()), Some(shift)),
                None => (layout, None),
            }
        })
        .collect()
}

impl SynthSettings {
    /// The committed samples: 320x240 D415-like camera at 15 Hz looking at the table from the
    /// front-right, poses at 50 Hz, gripper at 20 Hz, 3 s episodes.
    pub fn sample() -> SynthSettings {
        SynthSettings {
            camera: Pinhole::d415(320, 240),
            duration_s: 3.0,
            rates: Rates {
                camera_hz: 15.0,
                pose_hz: 50.0,
                gripper_hz: 20.0,
            },
            depth_scale: 1000.0,
            noise: DepthNoise {
                sigma_at_1m: 0.001,
                dropout: 0.002,
            },
            camera_to_base: look_at([1.15, 0.30, 0.62], [0.52, 0.0, 0.02]),
            base_transform: Se3::identity(),
            with_color: true,
            start_ns: 1_765_000_000_000_000_000,
            layout: LayoutRange::Fixed,
            target_marker: false,
        }
    }
}

/// A random block layout on the table (position and yaw of block and target).
pub fn random_layout<R: rand::Rng + ?Sized>(rng: &mut R) -> EpisodeLayout {
    use std::f64::consts::PI;
    EpisodeLayout {
        block_xy: [rng.random_range(0.45..0.65), rng.random_range(-0.18..0.02)],
        block_yaw: rng.random_range(-PI..PI),
        target_xy: [rng.random_range(0.45..0.65), rng.random_range(0.06..0.2)],
        target_yaw: rng.random_range(-PI / 2.0..PI / 2.0),
        clutter: Se3::identity(),
    }
}

/// Writes one episode into `sink`. `seed` fixes sensor noise and timing jitter.
pub fn write_episode(
    sink: &mut dyn BagWriter,
    settings: &SynthSettings,
    layout: &EpisodeLayout,
    seed: u64,
) -> Result<Manifest, SynthError> {
    let demo = Demo::new(*layout, settings.duration_s);
    let mut timing_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7133_0001);
    let mut noise_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7133_0002);
    let events = timeline(
        settings.start_ns,
        settings.duration_s,
        &settings.rates,
        settings.with_color,
        &mut timing_rng,
    );

    let mut rec = Recorder::new(sink);
    rec.add_topic::<TfMessage>(topics::TF_STATIC, false)?;
    rec.add_topic::<CameraInfo>(topics::CAMERA_INFO, false)?;
    rec.add_topic::<Image>(topics::DEPTH, true)?;
    if settings.with_color {
        rec.add_topic::<Image>(topics::COLOR, true)?;
    }
    rec.add_topic::<PoseStamped>(topics::EE_POSE, false)?;
    rec.add_topic::<JointState>(topics::GRIPPER, false)?;

    let g = &settings.base_transform;
    let cam = &settings.camera;
    let at = |stamp_ns: i64| (stamp_ns - settings.start_ns) as f64 * 1e-9;
    // Depth and colour of one frame are rendered once, when the first of them is written.
    let mut rendered: Option<(usize, Frame)> = None;
    for ev in &events {
        let (log, stamp) = (ev.log_ns, ev.stamp_ns);
        match ev.what {
            Publish::TfStatic => {
                let camera_to_base = g.compose(&settings.camera_to_base);
                let msg = tf_static(stamp, &camera_to_base)?;
                rec.write(topics::TF_STATIC, log, &msg, None)?;
                rec.note(
                    topics::TF_STATIC,
                    json!({
                        "log_ns": log, "stamp_ns": stamp,
                        "base_frame": topics::BASE_FRAME, "link_frame": topics::CAMERA_LINK,
                        "optical_frame": topics::OPTICAL_FRAME,
                        "camera_to_base": {
                            "rotation": camera_to_base.rotation,
                            "translation": camera_to_base.translation,
                        },
                    }),
                );
            }
            Publish::CameraInfo(_) => {
                rec.write(topics::CAMERA_INFO, log, &camera_info(stamp, cam)?, None)?;
                rec.note(
                    topics::CAMERA_INFO,
                    json!({
                        "log_ns": log, "stamp_ns": stamp, "frame_id": topics::OPTICAL_FRAME,
                        "width": cam.width, "height": cam.height,
                        "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
                    }),
                );
            }
            Publish::Depth(i) | Publish::Color(i) => {
                let frame = match &rendered {
                    Some((j, frame)) if *j == i => frame,
                    _ => {
                        let scene =
                            layout_scene_at(layout, &demo.state(at(stamp)), settings.target_marker);
                        let frame = render(
                            &scene,
                            cam,
                            &settings.camera_to_base,
                            settings.depth_scale,
                            &settings.noise,
                            &mut noise_rng,
                        );
                        &rendered.insert((i, frame)).1
                    }
                };
                // The rendered values (u16 depth as little-endian bytes, rgb8 bytes), hashed
                // before they are packed into the message.
                let (topic, encoding, step, pixels, rendered_sha256, sum) =
                    if matches!(ev.what, Publish::Depth(_)) {
                        let mut h = Sha256::new();
                        for v in &frame.depth {
                            h.update(v.to_le_bytes());
                        }
                        (
                            topics::DEPTH,
                            "16UC1",
                            cam.width * 2,
                            pack_u16(&frame.depth, false),
                            hex::encode(&h.finalize()),
                            frame.depth.iter().map(|&v| u64::from(v)).sum::<u64>(),
                        )
                    } else {
                        (
                            topics::COLOR,
                            "rgb8",
                            cam.width * 3,
                            frame.rgb.clone(),
                            hex::encode(&Sha256::digest(&frame.rgb)),
                            frame.rgb.iter().map(|&v| u64::from(v)).sum::<u64>(),
                        )
                    };
                let msg = Image {
                    header: header(stamp, topics::OPTICAL_FRAME)?,
                    height: cam.height,
                    width: cam.width,
                    encoding: encoding.into(),
                    is_bigendian: 0,
                    step,
                    data: &pixels,
                };
                rec.write(topic, log, &msg, Some(&pixels))?;
                rec.note(
                    topic,
                    json!({
                        "log_ns": log, "stamp_ns": stamp, "frame_id": topics::OPTICAL_FRAME,
                        "width": cam.width, "height": cam.height, "encoding": encoding,
                        "values_sha256": rendered_sha256, "values_sum": sum,
                    }),
                );
            }
            Publish::Pose(_) => {
                let tcp = g.compose(&demo.state(at(stamp)).tcp);
                rec.write(topics::EE_POSE, log, &ee_pose(stamp, &tcp)?, None)?;
                rec.note(
                    topics::EE_POSE,
                    json!({
                        "log_ns": log, "stamp_ns": stamp, "frame_id": topics::BASE_FRAME,
                        "position": tcp.translation, "rotation": tcp.rotation,
                    }),
                );
            }
            Publish::Gripper(_) => {
                let width = demo.state(at(stamp)).gripper_width;
                let msg = gripper(stamp, width)?;
                rec.write(topics::GRIPPER, log, &msg, None)?;
                rec.note(
                    topics::GRIPPER,
                    json!({"log_ns": log, "stamp_ns": stamp, "width": width}),
                );
            }
        }
    }
    Ok(rec.finish())
}
