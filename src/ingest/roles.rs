//! Which bag topic plays which role, with its message type checked against what the role
//! accepts (ARCHITECTURE.md "Input contract").

use std::path::Path;

use super::IngestError;
use crate::bag::Bag;
use crate::config::{Extrinsics, IngestConfig};

/// Message types a role accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Image,
    CompressedImage,
    CameraInfo,
    PoseStamped,
    TransformStamped,
    JointState,
    Float32,
    Float64,
    TfMessage,
}

impl Kind {
    fn of(type_name: &str) -> Option<Kind> {
        Some(match type_name {
            "sensor_msgs/msg/Image" => Kind::Image,
            "sensor_msgs/msg/CompressedImage" => Kind::CompressedImage,
            "sensor_msgs/msg/CameraInfo" => Kind::CameraInfo,
            "geometry_msgs/msg/PoseStamped" => Kind::PoseStamped,
            "geometry_msgs/msg/TransformStamped" => Kind::TransformStamped,
            "sensor_msgs/msg/JointState" => Kind::JointState,
            "std_msgs/msg/Float32" => Kind::Float32,
            "std_msgs/msg/Float64" => Kind::Float64,
            "tf2_msgs/msg/TFMessage" => Kind::TfMessage,
            _ => return None,
        })
    }
}

/// One resolved topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Role {
    pub topic: usize,
    pub name: String,
    pub kind: Kind,
}

/// The topics of one bag by role.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Roles {
    pub depth: Role,
    pub color: Option<Role>,
    pub camera_info: Role,
    pub ee_pose: Role,
    pub gripper: Role,
    pub action: Option<Role>,
    /// `/tf` and `/tf_static` when `extrinsics = "tf"` (either may be absent from a bag).
    pub tf: Option<Role>,
    pub tf_static: Option<Role>,
}

fn resolve(
    bag: &Bag,
    path: &Path,
    name: &str,
    accepts: &[Kind],
    required: bool,
) -> Result<Option<Role>, IngestError> {
    let Some(topic) = bag.topic_index(name) else {
        if required {
            let have: Vec<&str> = bag.topics().iter().map(|t| t.name.as_str()).collect();
            return Err(IngestError::Topic {
                path: path.to_path_buf(),
                topic: name.to_string(),
                message: format!("not in the bag (it has: {})", have.join(", ")),
            });
        }
        return Ok(None);
    };
    let info = &bag.topics()[topic];
    if info.serialization_format != "cdr" {
        return Err(IngestError::Topic {
            path: path.to_path_buf(),
            topic: name.to_string(),
            message: format!(
                "serialization format `{}` (only cdr is supported)",
                info.serialization_format
            ),
        });
    }
    match Kind::of(&info.type_name) {
        Some(kind) if accepts.contains(&kind) => Ok(Some(Role {
            topic,
            name: name.to_string(),
            kind,
        })),
        _ => Err(IngestError::Topic {
            path: path.to_path_buf(),
            topic: name.to_string(),
            message: format!(
                "type {} is not one this role accepts ({:?})",
                info.type_name, accepts
            ),
        }),
    }
}

impl Roles {
    pub fn resolve(bag: &Bag, path: &Path, cfg: &IngestConfig) -> Result<Roles, IngestError> {
        use Kind::*;
        let need = |name: &str, accepts: &[Kind]| -> Result<Role, IngestError> {
            resolve(bag, path, name, accepts, true)?.ok_or_else(|| IngestError::Topic {
                path: path.to_path_buf(),
                topic: name.to_string(),
                message: "missing".into(),
            })
        };
        let images = [Image, CompressedImage];
        let poses = [PoseStamped, TransformStamped];
        let (tf, tf_static) = if cfg.extrinsics == Extrinsics::Tf {
            let tf = resolve(bag, path, "/tf", &[TfMessage], false)?;
            let tf_static = resolve(bag, path, "/tf_static", &[TfMessage], false)?;
            if tf.is_none() && tf_static.is_none() {
                return Err(IngestError::Topic {
                    path: path.to_path_buf(),
                    topic: "/tf_static".into(),
                    message: "extrinsics = \"tf\" but the bag has neither /tf_static nor /tf"
                        .into(),
                });
            }
            (tf, tf_static)
        } else {
            (None, None)
        };
        Ok(Roles {
            depth: need(&cfg.depth_topic, &images)?,
            color: match &cfg.color_topic {
                Some(name) => Some(need(name, &images)?),
                None => None,
            },
            camera_info: need(&cfg.camera_info_topic, &[CameraInfo])?,
            ee_pose: need(&cfg.ee_pose_topic, &poses)?,
            gripper: need(&cfg.gripper_topic, &[JointState, Float32, Float64])?,
            action: match &cfg.action_topic {
                Some(name) => Some(need(name, &poses)?),
                None => None,
            },
            tf,
            tf_static,
        })
    }

    /// Every topic pass 1 reads.
    pub fn all(&self) -> Vec<&Role> {
        let mut v = vec![&self.depth, &self.camera_info, &self.ee_pose, &self.gripper];
        v.extend(self.color.iter());
        v.extend(self.action.iter());
        v.extend(self.tf.iter());
        v.extend(self.tf_static.iter());
        v
    }
}

/// One message's place (bag, topic, index within the topic), for the errors about it.
pub(super) struct At<'a> {
    pub(super) path: &'a Path,
    pub(super) role: &'a Role,
    pub(super) index: u64,
}

impl At<'_> {
    /// The message could not be decoded.
    pub(super) fn msg(&self, source: crate::msg::MsgError) -> IngestError {
        IngestError::Message {
            path: self.path.to_path_buf(),
            topic: self.role.name.clone(),
            index: self.index,
            source: Box::new(source),
        }
    }

    /// The message decoded, but a value in it is unusable.
    pub(super) fn value(&self, message: impl Into<String>) -> IngestError {
        IngestError::Value {
            path: self.path.to_path_buf(),
            topic: self.role.name.clone(),
            index: self.index,
            message: message.into(),
        }
    }
}
