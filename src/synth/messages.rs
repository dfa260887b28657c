//! The ROS 2 messages a synthetic or packed recording publishes, built from our own types.

use super::SynthError;
use super::camera::Pinhole;
use super::topics;
use crate::geometry::{Quat, Se3};
use crate::msg::{
    CameraInfo, Header, JointState, Pose, PoseStamped, RegionOfInterest, TfMessage, Time,
    Transform, TransformStamped,
};

pub fn header(stamp_ns: i64, frame_id: &str) -> Result<Header, SynthError> {
    let stamp = Time::from_nanos(stamp_ns).ok_or(SynthError::Time(stamp_ns))?;
    Ok(Header {
        stamp,
        frame_id: frame_id.to_string(),
    })
}

fn transform_of(p: &Se3) -> Transform {
    Transform {
        translation: p.translation,
        rotation: p.quat().canonical().to_array_xyzw(),
    }
}

/// The optical frame in `camera_link` (x forward, y left, z up): the standard REP-103 rotation.
pub fn optical_in_camera_link() -> Se3 {
    Se3::from_quat_translation(&Quat::from_array_xyzw([-0.5, 0.5, -0.5, 0.5]), [0.0; 3])
}

/// `/tf_static` as a RealSense driver + a calibration publish it: base -> camera_link ->
/// optical frame, whose product is `camera_to_base`.
pub fn tf_static(stamp_ns: i64, camera_to_base: &Se3) -> Result<TfMessage, SynthError> {
    let optical = optical_in_camera_link();
    let base_to_link = camera_to_base.compose(&optical.inverse());
    Ok(TfMessage {
        transforms: vec![
            TransformStamped {
                header: header(stamp_ns, topics::BASE_FRAME)?,
                child_frame_id: topics::CAMERA_LINK.into(),
                transform: transform_of(&base_to_link),
            },
            TransformStamped {
                header: header(stamp_ns, topics::CAMERA_LINK)?,
                child_frame_id: topics::OPTICAL_FRAME.into(),
                transform: transform_of(&optical),
            },
        ],
    })
}

/// A rectified pinhole CameraInfo (plumb_bob, zero distortion).
pub fn camera_info(stamp_ns: i64, cam: &Pinhole) -> Result<CameraInfo, SynthError> {
    Ok(CameraInfo {
        header: header(stamp_ns, topics::OPTICAL_FRAME)?,
        height: cam.height,
        width: cam.width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: cam.k(),
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    })
}

/// The EE (TCP) pose in the base frame.
pub fn ee_pose(stamp_ns: i64, tcp: &Se3) -> Result<PoseStamped, SynthError> {
    Ok(PoseStamped {
        header: header(stamp_ns, topics::BASE_FRAME)?,
        pose: Pose {
            position: tcp.translation,
            orientation: tcp.quat().canonical().to_array_xyzw(),
        },
    })
}

/// Franka-style gripper joint states: two fingers, each at half the width.
pub fn gripper(stamp_ns: i64, width: f64) -> Result<JointState, SynthError> {
    Ok(JointState {
        header: header(stamp_ns, "")?,
        name: vec!["panda_finger_joint1".into(), "panda_finger_joint2".into()],
        position: vec![width / 2.0, width / 2.0],
        velocity: vec![],
        effort: vec![],
    })
}
