//! Errors of the message layer: CDR decoding and pixel-payload decoding.
//!
//! Every CDR error names the ROS type, the field being read and the byte offset in the whole
//! serialized message (the 4-byte encapsulation header included, so it matches a hex dump).
//! The caller (ingest) adds file, topic and message index.

use thiserror::Error;

/// What went wrong at one place of a CDR stream.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrFault {
    /// The buffer ends before the value (or its alignment padding) is complete.
    #[error("truncated: needs {need} bytes, {have} left")]
    Truncated { need: usize, have: usize },
    /// The encapsulation id is not plain CDR (XCDR1) big- or little-endian.
    #[error("unsupported encapsulation id {id:02x?} (expected [00, 00] CDR_BE or [00, 01] CDR_LE)")]
    BadEncapsulation { id: [u8; 2] },
    /// A sequence or string length that cannot fit in the bytes that are left.
    #[error("length {count} (x {elem_size} bytes each) exceeds the {have} bytes left")]
    LengthTooLarge {
        count: u64,
        elem_size: usize,
        have: usize,
    },
    /// A string whose last byte (per its length) is not the terminating NUL.
    #[error("string of length {len} is not NUL-terminated")]
    StringNoNul { len: usize },
    /// A string whose bytes are not UTF-8.
    #[error("string is not valid UTF-8 (valid up to byte {valid_up_to} of it)")]
    InvalidUtf8 { valid_up_to: usize },
}

/// Errors of `crate::msg`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MsgError {
    /// CDR bytes that do not decode as `type_name`.
    #[error("{type_name}: field `{field}` at byte {offset}: {fault}")]
    Cdr {
        type_name: &'static str,
        field: &'static str,
        offset: usize,
        fault: CdrFault,
    },
    /// An image (or compressed image) encoding / format this decoder does not handle.
    #[error("unsupported {what} `{encoding}`")]
    UnsupportedEncoding {
        what: &'static str,
        encoding: String,
    },
    /// Pixel payload inconsistent with its own description (sizes, step, header).
    #[error("{what}: {reason}")]
    BadImage { what: &'static str, reason: String },
    /// The PNG or JPEG codec rejected the data.
    #[error("{codec}: {reason}")]
    Codec { codec: &'static str, reason: String },
}

impl MsgError {
    pub(crate) fn bad_image(what: &'static str, reason: impl Into<String>) -> Self {
        MsgError::BadImage {
            what,
            reason: reason.into(),
        }
    }

    pub(crate) fn codec(codec: &'static str, reason: impl std::fmt::Display) -> Self {
        MsgError::Codec {
            codec,
            reason: reason.to_string(),
        }
    }
}
