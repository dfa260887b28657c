//! One synthetic demonstration written as ROS 2 messages into a bag: depth (16UC1 mm), colour
//! (rgb8), CameraInfo, `/tf_static`, EE pose (PoseStamped) and gripper (JointState).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use sha2::{Digest, Sha256};

use super::camera::{DepthNoise, Frame, Pinhole, look_at, render};
use super::demo::{Demo, EpisodeLayout, scene_at};
use super::messages::{camera_info, ee_pose, gripper, header, tf_static};
use super::record::{Manifest, Recorder};
use super::streams::{Publish, Rates, timeline};
use super::{SynthError, topics};
use crate::bag::BagWriter;
use crate::geometry::Se3;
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
                        let scene = scene_at(&demo.state(at(stamp)));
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
