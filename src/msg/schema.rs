//! `ros2msg` schema texts (ROS 2 Humble field lists) for MCAP schema records and rosbag2
//! `message_definitions`, so third-party readers (Python `rosbags`, `mcap-ros2-support`) can
//! decode what canopy writes.
//!
//! Format (MCAP spec appendix, "ros2msg", the same as `ros1msg`): the type's `.msg` text first,
//! then for every type it depends on (directly or not, each once, depth-first in field order) a
//! line of exactly 80 `=`, a line `MSG: pkg/Type` (package resource name, no `/msg/`), and that
//! type's text. Comments of the upstream files are left out; nested types are written fully
//! qualified (`geometry_msgs/Vector3 translation` where the upstream file says `Vector3`), which
//! every parser resolves the same way. Field names, types, order and constants/defaults match
//! the Humble `.msg` files.
//!
//! The texts are built at compile time with `concat!` so `RosMessage::DEFINITION` is a constant.

/// One dependency section: the 80-`=` separator line and the `MSG:` line.
macro_rules! section {
    ($name:literal) => {
        concat!(
            "================================================================================\n",
            "MSG: ",
            $name,
            "\n"
        )
    };
}

macro_rules! time_msg {
    () => {
        "int32 sec\nuint32 nanosec\n"
    };
}

macro_rules! header_msg {
    () => {
        "builtin_interfaces/Time stamp\nstring frame_id\n"
    };
}

/// Sections of `std_msgs/Header` and what it needs.
macro_rules! header_deps {
    () => {
        concat!(
            section!("std_msgs/Header"),
            header_msg!(),
            section!("builtin_interfaces/Time"),
            time_msg!()
        )
    };
}

macro_rules! image_msg {
    () => {
        concat!(
            "std_msgs/Header header\n",
            "uint32 height\n",
            "uint32 width\n",
            "string encoding\n",
            "uint8 is_bigendian\n",
            "uint32 step\n",
            "uint8[] data\n"
        )
    };
}

macro_rules! compressed_image_msg {
    () => {
        "std_msgs/Header header\nstring format\nuint8[] data\n"
    };
}

macro_rules! roi_msg {
    () => {
        concat!(
            "uint32 x_offset\n",
            "uint32 y_offset\n",
            "uint32 height\n",
            "uint32 width\n",
            "bool do_rectify\n"
        )
    };
}

macro_rules! camera_info_msg {
    () => {
        concat!(
            "std_msgs/Header header\n",
            "uint32 height\n",
            "uint32 width\n",
            "string distortion_model\n",
            "float64[] d\n",
            "float64[9] k\n",
            "float64[9] r\n",
            "float64[12] p\n",
            "uint32 binning_x\n",
            "uint32 binning_y\n",
            "sensor_msgs/RegionOfInterest roi\n"
        )
    };
}

macro_rules! vector3_msg {
    () => {
        "float64 x\nfloat64 y\nfloat64 z\n"
    };
}

macro_rules! point_msg {
    () => {
        "float64 x\nfloat64 y\nfloat64 z\n"
    };
}

macro_rules! quaternion_msg {
    () => {
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    };
}

macro_rules! transform_msg {
    () => {
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
    };
}

macro_rules! transform_deps {
    () => {
        concat!(
            section!("geometry_msgs/Vector3"),
            vector3_msg!(),
            section!("geometry_msgs/Quaternion"),
            quaternion_msg!()
        )
    };
}

macro_rules! transform_stamped_msg {
    () => {
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
    };
}

macro_rules! transform_stamped_deps {
    () => {
        concat!(
            header_deps!(),
            section!("geometry_msgs/Transform"),
            transform_msg!(),
            transform_deps!()
        )
    };
}

macro_rules! pose_msg {
    () => {
        "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
    };
}

macro_rules! pose_deps {
    () => {
        concat!(
            section!("geometry_msgs/Point"),
            point_msg!(),
            section!("geometry_msgs/Quaternion"),
            quaternion_msg!()
        )
    };
}

pub const TIME: &str = time_msg!();
pub const HEADER: &str = concat!(
    header_msg!(),
    section!("builtin_interfaces/Time"),
    time_msg!()
);
pub const IMAGE: &str = concat!(image_msg!(), header_deps!());
pub const COMPRESSED_IMAGE: &str = concat!(compressed_image_msg!(), header_deps!());
pub const REGION_OF_INTEREST: &str = roi_msg!();
pub const CAMERA_INFO: &str = concat!(
    camera_info_msg!(),
    header_deps!(),
    section!("sensor_msgs/RegionOfInterest"),
    roi_msg!()
);
pub const TRANSFORM: &str = concat!(transform_msg!(), transform_deps!());
pub const TRANSFORM_STAMPED: &str = concat!(transform_stamped_msg!(), transform_stamped_deps!());
pub const TF_MESSAGE: &str = concat!(
    "geometry_msgs/TransformStamped[] transforms\n",
    section!("geometry_msgs/TransformStamped"),
    transform_stamped_msg!(),
    transform_stamped_deps!()
);
pub const POSE: &str = concat!(pose_msg!(), pose_deps!());
pub const POSE_STAMPED: &str = concat!(
    "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
    header_deps!(),
    section!("geometry_msgs/Pose"),
    pose_msg!(),
    pose_deps!()
);
pub const JOINT_STATE: &str = concat!(
    "std_msgs/Header header\n",
    "string[] name\n",
    "float64[] position\n",
    "float64[] velocity\n",
    "float64[] effort\n",
    header_deps!()
);
pub const FLOAT32: &str = "float32 data\n";
pub const FLOAT64: &str = "float64 data\n";

/// The `ros2msg` text of a supported type by name (`pkg/msg/Type`; old-style `pkg/Type` too).
pub fn definition(type_name: &str) -> Option<&'static str> {
    Some(match super::normalize_type_name(type_name).as_str() {
        "builtin_interfaces/msg/Time" => TIME,
        "std_msgs/msg/Header" => HEADER,
        "std_msgs/msg/Float32" => FLOAT32,
        "std_msgs/msg/Float64" => FLOAT64,
        "sensor_msgs/msg/Image" => IMAGE,
        "sensor_msgs/msg/CompressedImage" => COMPRESSED_IMAGE,
        "sensor_msgs/msg/CameraInfo" => CAMERA_INFO,
        "sensor_msgs/msg/RegionOfInterest" => REGION_OF_INTEREST,
        "sensor_msgs/msg/JointState" => JOINT_STATE,
        "geometry_msgs/msg/Transform" => TRANSFORM,
        "geometry_msgs/msg/TransformStamped" => TRANSFORM_STAMPED,
        "geometry_msgs/msg/Pose" => POSE,
        "geometry_msgs/msg/PoseStamped" => POSE_STAMPED,
        "tf2_msgs/msg/TFMessage" => TF_MESSAGE,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separator_is_80_equals_and_names_have_no_msg_infix() {
        for text in [IMAGE, CAMERA_INFO, TF_MESSAGE, POSE_STAMPED, JOINT_STATE] {
            for line in text.lines() {
                if line.starts_with('=') {
                    assert_eq!(line.len(), 80);
                    assert!(line.bytes().all(|b| b == b'='));
                }
                if let Some(name) = line.strip_prefix("MSG: ") {
                    assert_eq!(name.split('/').count(), 2, "{name}");
                }
            }
        }
        assert!(IMAGE.starts_with("std_msgs/Header header\nuint32 height\n"));
    }

    #[test]
    fn lookup_by_name() {
        assert_eq!(definition("sensor_msgs/msg/Image"), Some(IMAGE));
        assert_eq!(definition("tf2_msgs/TFMessage"), Some(TF_MESSAGE));
        assert_eq!(definition("std_msgs/msg/String"), None);
    }
}
