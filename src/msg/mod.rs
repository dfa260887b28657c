//! ROS 2 messages: CDR (XCDR1) decoding for ingest, encoding for the sample-bag generator,
//! `ros2msg` schema texts, and decoding of image pixel payloads (raw, PNG/JPEG, compressedDepth).
//!
//! Knows nothing of bags or clouds: bytes in, typed messages out (and back).

pub mod cdr;
pub mod compressed;
pub mod error;
pub mod geometry_msgs;
pub mod image;
pub mod schema;
pub mod sensor_msgs;
pub mod std_msgs;

pub use cdr::{CdrReader, CdrWriter};
pub use compressed::{
    CompressedDepthParams, compressed_depth_png, decode_compressed_color, decode_compressed_depth,
    encode_png_depth16, encode_png_rgb,
};
pub use error::{CdrFault, MsgError};
pub use geometry_msgs::{Pose, PoseStamped, TfMessage, Transform, TransformStamped};
pub use image::{
    ColorRows, DepthData, DepthImage, DepthRows, RgbImage, color_rows, decode_color, decode_depth,
    depth_rows,
};
pub use sensor_msgs::{
    CameraInfo, CompressedImage, Image, JointState, RegionOfInterest, compressed_header_of_head,
    image_header_of_head,
};
pub use std_msgs::{Float32, Float64, Header, Time};

/// A ROS 2 message type that canopy can decode from and encode to CDR.
///
/// `'a` is the lifetime of the serialized bytes a decoded value may borrow (only image
/// payloads do; the other types own their data and implement it for every `'a`).
pub trait RosMessage<'a>: Sized {
    /// Full type name, `pkg/msg/Type`.
    const TYPE_NAME: &'static str;
    /// `ros2msg` schema text: this type's `.msg` fields, then its dependencies (see `schema`).
    const DEFINITION: &'static str;

    /// Writes the fields (no encapsulation header) in `.msg` order.
    fn write(&self, w: &mut CdrWriter);

    /// Reads the fields (after the encapsulation header) in `.msg` order.
    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError>;

    /// Bytes to reserve when encoding (a hint, not a limit).
    fn size_hint(&self) -> usize {
        64
    }

    /// Serializes with the 4-byte encapsulation header; little-endian unless `big_endian`.
    fn encode(&self, big_endian: bool) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(big_endian, self.size_hint());
        self.write(&mut w);
        w.into_bytes()
    }

    /// Deserializes one message (either endianness). Bytes after the last field are ignored.
    fn decode(bytes: &'a [u8]) -> Result<Self, MsgError> {
        let mut r = CdrReader::new(bytes, Self::TYPE_NAME)?;
        Self::read(&mut r)
    }
}

/// Canonical ROS 2 type name: `pkg/Type` (ROS 1 style, as some bags store it) becomes
/// `pkg/msg/Type`; names that already have an interface kind (`pkg/msg/T`, `pkg/srv/T`) or no
/// package are returned unchanged (surrounding whitespace removed).
pub fn normalize_type_name(name: &str) -> String {
    let name = name.trim();
    match name.split_once('/') {
        Some((pkg, ty)) if !pkg.is_empty() && !ty.is_empty() && !ty.contains('/') => {
            format!("{pkg}/msg/{ty}")
        }
        _ => name.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalizes_old_style_names() {
        assert_eq!(
            normalize_type_name("sensor_msgs/Image"),
            "sensor_msgs/msg/Image"
        );
        assert_eq!(
            normalize_type_name("sensor_msgs/msg/Image"),
            "sensor_msgs/msg/Image"
        );
        assert_eq!(
            normalize_type_name(" tf2_msgs/TFMessage\n"),
            "tf2_msgs/msg/TFMessage"
        );
        assert_eq!(
            normalize_type_name("test_msgs/srv/BasicTypes_Event"),
            "test_msgs/srv/BasicTypes_Event"
        );
        assert_eq!(normalize_type_name("Image"), "Image");
        assert_eq!(normalize_type_name("/Image"), "/Image");
    }

    #[test]
    fn type_names_are_full() {
        assert_eq!(Image::TYPE_NAME, "sensor_msgs/msg/Image");
        assert_eq!(TfMessage::TYPE_NAME, "tf2_msgs/msg/TFMessage");
        assert_eq!(<Float32 as RosMessage>::TYPE_NAME, "std_msgs/msg/Float32");
    }
}
