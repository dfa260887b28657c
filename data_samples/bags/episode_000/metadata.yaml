rosbag2_bagfile_information:
  version: 5
  storage_identifier: "sqlite3"
  duration:
    nanoseconds: 3032004141
  starting_time:
    nanoseconds_since_epoch: 1765000000000000000
  message_count: 351
  topics_with_message_count:
    - topic_metadata:
        name: "/tf_static"
        type: "tf2_msgs/msg/TFMessage"
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 1
    - topic_metadata:
        name: "/camera/aligned_depth_to_color/camera_info"
        type: "sensor_msgs/msg/CameraInfo"
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 46
    - topic_metadata:
        name: "/camera/aligned_depth_to_color/image_raw"
        type: "sensor_msgs/msg/Image"
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 46
    - topic_metadata:
        name: "/camera/color/image_raw"
        type: "sensor_msgs/msg/Image"
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 46
    - topic_metadata:
        name: "/franka/ee_pose"
        type: "geometry_msgs/msg/PoseStamped"
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 151
    - topic_metadata:
        name: "/franka/gripper/joint_states"
        type: "sensor_msgs/msg/JointState"
        serialization_format: cdr
        offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      message_count: 61
  compression_format: "zstd"
  compression_mode: "MESSAGE"
  relative_file_paths:
    - "episode_000_0.db3"
  files:
    - path: "episode_000_0.db3"
      starting_time:
        nanoseconds_since_epoch: 1765000000000000000
      duration:
        nanoseconds: 3032004141
      message_count: 351
