//! Pass 1 over a bag: stamps of the image streams and the values of the small streams.

use std::path::Path;
use std::sync::Arc;

use super::IngestError;
use super::roles::{At, Kind, Role, Roles};
use crate::bag::{Bag, Keep, RawMessage, Selector};
use crate::config::{IngestConfig, TimeSource};
use crate::geometry::{Quat, Se3};
use crate::msg::{
    CameraInfo, Float32, Float64, Header, JointState, PoseStamped, RosMessage, TfMessage,
    TransformStamped, compressed_header_of_head, image_header_of_head,
};
use crate::tf::TfBuffer;

/// What pass 1 learned.
pub struct Scan {
    /// Stamp of every depth message, in stream order.
    pub depth: Vec<i64>,
    /// Stamp of every colour message, in stream order.
    pub color: Vec<i64>,
    pub camera_info: Option<CameraInfo>,
    pub poses: Vec<(i64, Se3)>,
    pub gripper: Vec<(i64, f64)>,
    pub actions: Vec<(i64, Se3)>,
    pub tf: TfBuffer,
}

fn stamp(header: &Header, m: &RawMessage, source: TimeSource) -> i64 {
    match source {
        TimeSource::Header => header.stamp.to_nanos(),
        TimeSource::Receive => m.log_time_ns,
    }
}

fn pose_of(position: [f64; 3], orientation: [f64; 4], at: &At) -> Result<Se3, IngestError> {
    if position.iter().any(|v| !v.is_finite()) {
        return Err(at.value(format!("non-finite position {position:?}")));
    }
    let n = Quat::from_array_xyzw(orientation).norm();
    if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
        return Err(at.value(format!(
            "orientation {orientation:?} is not a unit quaternion (|q| = {n})"
        )));
    }
    let q = Quat::from_array_xyzw(orientation)
        .normalized()
        .map_err(|e| at.value(format!("orientation {orientation:?}: {e}")))?;
    Ok(Se3::from_quat_translation(&q, position))
}

/// A stamped pose from PoseStamped or TransformStamped.
fn read_pose(
    role: &Role,
    m: &RawMessage,
    src: TimeSource,
    at: &At,
) -> Result<(i64, Se3), IngestError> {
    match role.kind {
        Kind::PoseStamped => {
            let p = PoseStamped::decode(&m.data).map_err(|e| at.msg(e))?;
            let pose = pose_of(p.pose.position, p.pose.orientation, at)?;
            Ok((stamp(&p.header, m, src), pose))
        }
        _ => {
            let t = TransformStamped::decode(&m.data).map_err(|e| at.msg(e))?;
            let pose = pose_of(t.transform.translation, t.transform.rotation, at)?;
            Ok((stamp(&t.header, m, src), pose))
        }
    }
}

fn read_gripper(
    role: &Role,
    m: &RawMessage,
    cfg: &IngestConfig,
    at: &At,
) -> Result<(i64, f64), IngestError> {
    let (t, width) = match role.kind {
        Kind::JointState => {
            let js = JointState::decode(&m.data).map_err(|e| at.msg(e))?;
            let width = match &cfg.gripper_joint {
                Some(joint) => {
                    let i = js.name.iter().position(|n| n == joint).ok_or_else(|| {
                        at.value(format!("joint `{joint}` not in names {:?}", js.name))
                    })?;
                    *js.position
                        .get(i)
                        .ok_or_else(|| at.value(format!("joint `{joint}` has no position")))?
                }
                None if js.position.is_empty() => return Err(at.value("no joint positions")),
                None => js.position.iter().sum(),
            };
            (stamp(&js.header, m, cfg.time_source), width)
        }
        // std_msgs/Float* carry no header: their time is the receive time.
        Kind::Float32 => {
            let f = Float32::decode(&m.data).map_err(|e| at.msg(e))?;
            (m.log_time_ns, f.data as f64)
        }
        _ => {
            let f = Float64::decode(&m.data).map_err(|e| at.msg(e))?;
            (m.log_time_ns, f.data)
        }
    };
    if !width.is_finite() {
        return Err(at.value(format!("non-finite gripper width {width}")));
    }
    Ok((t, width))
}

/// The header of an Image or CompressedImage from the message's first bytes: pass 1 reads no
/// more of an image ([`Keep::Head`]), yet checks it as a full decode would up to its pixels (a
/// message cut short is an error here, whether or not a tick takes it); pass 2 decodes the
/// frames the ticks keep.
fn image_header(role: &Role, m: &RawMessage, at: &At) -> Result<Header, IngestError> {
    match role.kind {
        Kind::Image => image_header_of_head(&m.data, m.len),
        _ => compressed_header_of_head(&m.data, m.len),
    }
    .map_err(|e| at.msg(e))
}

/// Reads every message of the roles' topics once.
pub fn scan(
    bag: &Bag,
    path: &Path,
    roles: &Roles,
    cfg: &IngestConfig,
) -> Result<Scan, IngestError> {
    let mut scan = Scan {
        depth: Vec::new(),
        color: Vec::new(),
        camera_info: None,
        poses: Vec::new(),
        gripper: Vec::new(),
        actions: Vec::new(),
        tf: TfBuffer::new(),
    };
    let all = roles.all();
    let topics: Vec<usize> = all.iter().map(|r| r.topic).collect();
    let src = cfg.time_source;
    // Image messages are 99% of a bag's bytes, and pass 1 needs only their stamps.
    let images: Vec<usize> = std::iter::once(roles.depth.topic)
        .chain(roles.color.as_ref().map(|c| c.topic))
        .collect();
    let select: Selector = Arc::new(move |topic, _| {
        if images.contains(&topic) {
            Keep::Head
        } else {
            Keep::Whole
        }
    });
    for m in bag.messages_skimmed(&topics, select) {
        let m = m?;
        let Some(role) = all.iter().copied().find(|r| r.topic == m.topic) else {
            continue;
        };
        let at = At {
            path,
            role,
            index: m.topic_index,
        };
        if role.topic == roles.depth.topic {
            scan.depth
                .push(stamp(&image_header(role, &m, &at)?, &m, src));
        } else if roles.color.as_ref().is_some_and(|c| c.topic == m.topic) {
            scan.color
                .push(stamp(&image_header(role, &m, &at)?, &m, src));
        } else if role.topic == roles.camera_info.topic {
            let info = CameraInfo::decode(&m.data).map_err(|e| at.msg(e))?;
            match &scan.camera_info {
                None => scan.camera_info = Some(info),
                Some(first) => {
                    if (first.width, first.height, first.k, &first.d)
                        != (info.width, info.height, info.k, &info.d)
                    {
                        return Err(at.value(
                            "CameraInfo changes during the recording (K, D or size differs from \
                             the first one); canopy assumes one calibration per bag",
                        ));
                    }
                }
            }
        } else if role.topic == roles.ee_pose.topic {
            scan.poses.push(read_pose(role, &m, src, &at)?);
        } else if role.topic == roles.gripper.topic {
            scan.gripper.push(read_gripper(role, &m, cfg, &at)?);
        } else if roles.action.as_ref().is_some_and(|a| a.topic == m.topic) {
            scan.actions.push(read_pose(role, &m, src, &at)?);
        } else {
            let is_static = roles.tf_static.as_ref().is_some_and(|r| r.topic == m.topic);
            let tf = TfMessage::decode(&m.data).map_err(|e| at.msg(e))?;
            for t in &tf.transforms {
                let pose = pose_of(t.transform.translation, t.transform.rotation, &at)?;
                scan.tf.add(
                    &t.header.frame_id,
                    &t.child_frame_id,
                    stamp(&t.header, &m, src),
                    pose,
                    is_static,
                );
            }
        }
    }
    Ok(scan)
}
