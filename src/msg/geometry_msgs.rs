//! `geometry_msgs/msg/{Transform, TransformStamped, Pose, PoseStamped}` and
//! `tf2_msgs/msg/TFMessage`.
//!
//! Vectors are `[x, y, z]` and quaternions `[x, y, z, w]`, the ROS field order, so the wire
//! layout (`Vector3`/`Point` = 3 float64, `Quaternion` = 4 float64) maps one to one.

use super::cdr::{CdrReader, CdrWriter};
use super::error::MsgError;
use super::std_msgs::Header;
use super::{RosMessage, schema};

/// `geometry_msgs/msg/Transform`: the pose of the child frame in the parent frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub translation: [f64; 3],
    /// Unit quaternion (x, y, z, w).
    pub rotation: [f64; 4],
}

impl Default for Transform {
    fn default() -> Self {
        Transform {
            translation: [0.0; 3],
            rotation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl<'a> RosMessage<'a> for Transform {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/Transform";
    const DEFINITION: &'static str = schema::TRANSFORM;

    fn write(&self, w: &mut CdrWriter) {
        w.f64_array(&self.translation);
        w.f64_array(&self.rotation);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Transform {
            translation: r.f64_array("transform.translation")?,
            rotation: r.f64_array("transform.rotation")?,
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` is the parent frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

impl TransformStamped {
    /// Lower bound of one serialized element (used to bound sequence counts): two 4-byte
    /// stamp fields, two string lengths, seven float64.
    pub(crate) const MIN_CDR_SIZE: usize = 4 + 4 + 4 + 4 + 7 * 8;
}

impl<'a> RosMessage<'a> for TransformStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/TransformStamped";
    const DEFINITION: &'static str = schema::TRANSFORM_STAMPED;

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        self.transform.write(w);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(TransformStamped {
            header: Header::read(r)?,
            child_frame_id: r.string("child_frame_id")?,
            transform: Transform::read(r)?,
        })
    }
}

/// `tf2_msgs/msg/TFMessage` (`/tf`, `/tf_static`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

impl<'a> RosMessage<'a> for TfMessage {
    const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";
    const DEFINITION: &'static str = schema::TF_MESSAGE;

    fn write(&self, w: &mut CdrWriter) {
        w.seq_len(self.transforms.len());
        for t in &self.transforms {
            t.write(w);
        }
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        let n = r.seq_len(TransformStamped::MIN_CDR_SIZE, "transforms")?;
        let mut transforms = Vec::with_capacity(n);
        for _ in 0..n {
            transforms.push(TransformStamped::read(r)?);
        }
        Ok(TfMessage { transforms })
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: [f64; 3],
    /// Unit quaternion (x, y, z, w).
    pub orientation: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Pose {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl<'a> RosMessage<'a> for Pose {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/Pose";
    const DEFINITION: &'static str = schema::POSE;

    fn write(&self, w: &mut CdrWriter) {
        w.f64_array(&self.position);
        w.f64_array(&self.orientation);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Pose {
            position: r.f64_array("pose.position")?,
            orientation: r.f64_array("pose.orientation")?,
        })
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

impl<'a> RosMessage<'a> for PoseStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
    const DEFINITION: &'static str = schema::POSE_STAMPED;

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.pose.write(w);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(PoseStamped {
            header: Header::read(r)?,
            pose: Pose::read(r)?,
        })
    }
}
