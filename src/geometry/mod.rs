//! The geometry core: rotations and rigid transforms in f64, shared by every stage. Depends on
//! nothing else in the crate (std, and `rand` for [`sample`]).
//!
//! Conventions (ARCHITECTURE.md, "Geometry conventions"):
//! - [`Vec3`] / [`Mat3`] are plain arrays, matrices row-major (`m[row][col]`).
//! - A pose [`Se3`] maps `p' = R p + t`; as a 4x4 matrix `[[R, t], [0, 0, 0, 1]]`.
//! - Quaternions [`Quat`] are (x, y, z, w) as ROS stores them, Hamilton product, stored with
//!   `w >= 0` (at `w = 0` the first non-zero of x, y, z positive): [`Quat::canonical`].
//! - 6D rotation = the first two ROWS of R (pytorch3d `matrix_to_rotation_6d`), decoded by
//!   Gram–Schmidt into rows `b1, b2, b1 x b2`: [`rot6d_from_matrix`], [`matrix_from_rot6d`].
//! - Canonical frames come from two vectors as COLUMNS `[u1, u2, u1 x u2]`: [`gram_schmidt_columns`].
//! - Axis-angle `theta * k`, theta in [0, pi]: [`axis_angle_from_matrix`], [`matrix_from_axis_angle`].
//! - SO(2): [`rz`], and [`yaw_of`] = atan2(R[1][0], R[0][0]).

mod axis_angle;
mod convert;
mod distance;
mod error;
mod gram_schmidt;
mod mat;
pub(crate) mod morton;
mod planar;
mod quat;
mod rot6d;
pub mod sample;
mod se3;

pub use axis_angle::{
    axis_angle_from_matrix, matrix_from_axis_angle, rotation_angle, rotation_distance,
};
pub use convert::{mat3_from_f32, mat3_to_f32, vec3_from_f32, vec3_to_f32};
pub use distance::dist2;
pub use error::GeometryError;
pub use gram_schmidt::gram_schmidt_columns;
pub use mat::{
    Mat3, Vec3, cross, det3, dot, identity, is_rotation, mat3_add, mat3_column, mat3_from_columns,
    mat3_max_abs_diff, mat3_mul, mat3_mul_vec, mat3_scale, mat3_transpose, norm,
    orthogonality_error, skew, vec3_add, vec3_max_abs_diff, vec3_scale, vec3_sub,
};
pub use planar::{rz, yaw_of};
pub use quat::Quat;
pub use rot6d::{matrix_from_rot6d, rot6d_from_matrix};
pub use se3::{SE3_ROTATION_TOL, Se3};
