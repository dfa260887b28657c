//! Synthetic and packed recordings for samples, tests and benchmarks (`canopy-synth`).
//!
//! A seeded tabletop scene (table, clutter, a T-block, a parallel gripper) is ray-cast into
//! 16UC1 depth and rgb8 colour from a D415-like pinhole camera while a scripted demonstration
//! (reach, grasp, carry, place) publishes the EE pose and gripper width; everything is written
//! as real ROS 2 CDR messages into rosbag2 sqlite3 bags or bare MCAP files. Same seed, same
//! bytes: no wall clock, seeded ChaCha8 streams, deterministic writers.

pub mod camera;
pub mod demo;
pub mod episode;
pub mod messages;
pub mod record;
pub mod rgbd;
pub mod scene;
pub mod set;
pub mod streams;

pub use episode::{
    LayoutRange, LayoutShift, SynthSettings, random_layout, set_layouts, write_episode,
};
pub use record::{Manifest, TopicManifest};

/// Topic and frame names of the synthetic recordings (RealSense and franka_ros2 style).
pub mod topics {
    pub const DEPTH: &str = "/camera/aligned_depth_to_color/image_raw";
    pub const COLOR: &str = "/camera/color/image_raw";
    pub const COLOR_COMPRESSED: &str = "/camera/color/image_raw/compressed";
    pub const CAMERA_INFO: &str = "/camera/aligned_depth_to_color/camera_info";
    pub const EE_POSE: &str = "/franka/ee_pose";
    /// Commanded TCP pose (packed RGB-D folders publish one: the pose 0.1 s ahead).
    pub const TARGET_POSE: &str = "/franka/target_pose";
    pub const GRIPPER: &str = "/franka/gripper/joint_states";
    pub const TF_STATIC: &str = "/tf_static";
    pub const BASE_FRAME: &str = "panda_link0";
    pub const CAMERA_LINK: &str = "camera_link";
    pub const OPTICAL_FRAME: &str = "camera_color_optical_frame";
}

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("stamp {0} ns is outside builtin_interfaces/Time")]
    Time(i64),
    #[error(transparent)]
    Bag(#[from] crate::bag::BagError),
    #[error("{0}")]
    Recorder(String),
    #[error("{path}: {message}")]
    Input { path: String, message: String },
    #[error(transparent)]
    Io(#[from] std::io::Error),
}
