//! `sensor_msgs/msg/{Image, CompressedImage, CameraInfo, RegionOfInterest, JointState}`.
//!
//! Image payloads borrow the serialized bytes (`&'a [u8]`): decoding a 1280x720 depth frame
//! copies nothing but the header strings.

use super::cdr::{CdrReader, CdrWriter};
use super::error::MsgError;
use super::std_msgs::Header;
use super::{RosMessage, schema};

/// `sensor_msgs/msg/Image`: an uncompressed image, `data` holds `step * height` bytes.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    /// Pixel encoding, e.g. `16UC1`, `32FC1`, `rgb8`, `bgra8`.
    pub encoding: String,
    /// Non-zero when multi-byte samples are big-endian.
    pub is_bigendian: u8,
    /// Row length in bytes (at least `width * bytes per pixel`; rows may be padded).
    pub step: u32,
    pub data: &'a [u8],
}

impl<'a> RosMessage<'a> for Image<'a> {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/Image";
    const DEFINITION: &'static str = schema::IMAGE;

    fn size_hint(&self) -> usize {
        self.data.len() + self.encoding.len() + self.header.frame_id.len() + 48
    }

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(self.is_bigendian);
        w.u32(self.step);
        w.byte_seq(self.data);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(Image {
            header: Header::read(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.u8("is_bigendian")?,
            step: r.u32("step")?,
            data: r.byte_seq("data")?,
        })
    }
}

/// The header of an Image read from its first bytes `head` (the message being `len` bytes),
/// checked as [`Image::decode`] checks it up to `data`'s length, without its pixels: what
/// ingest's pass 1 needs ([`crate::bag::Keep::Head`]).
pub fn image_header_of_head(head: &[u8], len: usize) -> Result<Header, MsgError> {
    let mut r = CdrReader::of_head(head, len, Image::TYPE_NAME)?;
    let header = Header::read(&mut r)?;
    r.u32("height")?;
    r.u32("width")?;
    r.str("encoding")?;
    r.u8("is_bigendian")?;
    r.u32("step")?;
    r.seq_len(1, "data")?;
    Ok(header)
}

/// [`image_header_of_head`] for a CompressedImage.
pub fn compressed_header_of_head(head: &[u8], len: usize) -> Result<Header, MsgError> {
    let mut r = CdrReader::of_head(head, len, CompressedImage::TYPE_NAME)?;
    let header = Header::read(&mut r)?;
    r.str("format")?;
    r.seq_len(1, "data")?;
    Ok(header)
}

/// `sensor_msgs/msg/CompressedImage`: `format` is e.g. `jpeg`, `png`,
/// `rgb8; jpeg compressed bgr8` or `16UC1; compressedDepth png`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CompressedImage<'a> {
    pub header: Header,
    pub format: String,
    pub data: &'a [u8],
}

impl<'a> RosMessage<'a> for CompressedImage<'a> {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/CompressedImage";
    const DEFINITION: &'static str = schema::COMPRESSED_IMAGE;

    fn size_hint(&self) -> usize {
        self.data.len() + self.format.len() + self.header.frame_id.len() + 32
    }

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.format);
        w.byte_seq(self.data);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(CompressedImage {
            header: Header::read(r)?,
            format: r.string("format")?,
            data: r.byte_seq("data")?,
        })
    }
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

impl<'a> RosMessage<'a> for RegionOfInterest {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/RegionOfInterest";
    const DEFINITION: &'static str = schema::REGION_OF_INTEREST;

    fn write(&self, w: &mut CdrWriter) {
        w.u32(self.x_offset);
        w.u32(self.y_offset);
        w.u32(self.height);
        w.u32(self.width);
        w.bool(self.do_rectify);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(RegionOfInterest {
            x_offset: r.u32("roi.x_offset")?,
            y_offset: r.u32("roi.y_offset")?,
            height: r.u32("roi.height")?,
            width: r.u32("roi.width")?,
            do_rectify: r.bool("roi.do_rectify")?,
        })
    }
}

/// `sensor_msgs/msg/CameraInfo`: calibration of a pinhole camera (row-major matrices).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`, ...
    pub distortion_model: String,
    /// Distortion coefficients (5 for plumb_bob; may be empty).
    pub d: Vec<f64>,
    /// Intrinsics K = [fx 0 cx; 0 fy cy; 0 0 1].
    pub k: [f64; 9],
    /// Rectification rotation.
    pub r: [f64; 9],
    /// Projection matrix P (3x4).
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

impl<'a> RosMessage<'a> for CameraInfo {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/CameraInfo";
    const DEFINITION: &'static str = schema::CAMERA_INFO;

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.f64_seq(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        self.roi.write(w);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(CameraInfo {
            header: Header::read(r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            distortion_model: r.string("distortion_model")?,
            d: r.f64_seq("d")?,
            k: r.f64_array("k")?,
            r: r.f64_array("r")?,
            p: r.f64_array("p")?,
            binning_x: r.u32("binning_x")?,
            binning_y: r.u32("binning_y")?,
            roi: RegionOfInterest::read(r)?,
        })
    }
}

/// `sensor_msgs/msg/JointState`: parallel arrays by joint (`position` etc. may be empty).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl<'a> RosMessage<'a> for JointState {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
    const DEFINITION: &'static str = schema::JOINT_STATE;

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string_seq(&self.name);
        w.f64_seq(&self.position);
        w.f64_seq(&self.velocity);
        w.f64_seq(&self.effort);
    }

    fn read(r: &mut CdrReader<'a>) -> Result<Self, MsgError> {
        Ok(JointState {
            header: Header::read(r)?,
            name: r.string_seq("name")?,
            position: r.f64_seq("position")?,
            velocity: r.f64_seq("velocity")?,
            effort: r.f64_seq("effort")?,
        })
    }
}
