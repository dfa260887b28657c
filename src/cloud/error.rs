//! The one error type of the cloud stage. Every variant names the value that is wrong; the caller
//! (ingest) adds the file / topic / frame it was working on.

/// What can go wrong while turning a depth image into sampled points.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CloudError {
    #[error("intrinsics: {field} = {value} is not valid ({why})")]
    InvalidIntrinsics {
        field: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("image {width}x{height} is too large (more than u32::MAX pixels or 2^24 columns/rows)")]
    ImageTooLarge { width: u32, height: u32 },
    #[error("depth buffer holds {len} values, but a {width}x{height} image needs {expected}")]
    DepthSizeMismatch {
        width: u32,
        height: u32,
        len: usize,
        expected: usize,
    },
    #[error(
        "depth rows of {len} bytes with step {step} cannot hold a {width}x{height} image (step \
         below the row length, or fewer bytes than the rows need)"
    )]
    DepthRowsTooShort {
        width: u32,
        height: u32,
        step: usize,
        len: usize,
    },
    #[error("depth_scale = {0} is not valid (must be finite and > 0, and stay so as f32)")]
    InvalidDepthScale(f64),
    #[error("depth range [{min_m}, {max_m}] m is not valid (finite, min <= max)")]
    InvalidDepthRange { min_m: f64, max_m: f64 },
    #[error("extrinsic camera_to_base has a non-finite entry")]
    NonFiniteExtrinsic,
    #[error("extrinsic rotation is not a rotation (max |R R^T - I|, |det R - 1| = {max_error})")]
    NotARotation { max_error: f64 },
    #[error("crop box axis {axis}: [{min}, {max}] is not valid (no NaN, min <= max)")]
    InvalidCropBox { axis: usize, min: f64, max: f64 },
    #[error("number of points to sample must be > 0")]
    ZeroSamples,
    #[error("fps start index {start} is out of range for {len} points")]
    StartOutOfRange { start: usize, len: usize },
    #[error("only {valid} valid points, {needed} requested (pad policy: drop)")]
    TooFewPoints { valid: usize, needed: usize },
    #[error("the cloud is empty: nothing to sample (even with padding)")]
    EmptyCloud,
    #[error("{len} points: more than u32::MAX cannot be indexed")]
    TooManyPoints { len: usize },
    #[error("point {index} has a non-finite coordinate")]
    NonFinitePoint { index: usize },
    #[error("{what}: {a} and {b} lengths differ")]
    LengthMismatch {
        what: &'static str,
        a: usize,
        b: usize,
    },
}
