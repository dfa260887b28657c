//! f32 <-> f64: the geometry computes in f64; files and tensors hold f32.

use super::error::GeometryError;
use super::mat::{Mat3, Vec3};
use super::se3::Se3;

/// Round to f32 (nearest).
pub fn vec3_to_f32(v: &Vec3) -> [f32; 3] {
    v.map(|x| x as f32)
}

/// Widen to f64 (exact).
pub fn vec3_from_f32(v: &[f32; 3]) -> Vec3 {
    v.map(f64::from)
}

/// Round to f32 (nearest).
pub fn mat3_to_f32(m: &Mat3) -> [[f32; 3]; 3] {
    m.map(|r| vec3_to_f32(&r))
}

/// Widen to f64 (exact).
pub fn mat3_from_f32(m: &[[f32; 3]; 3]) -> Mat3 {
    m.map(|r| vec3_from_f32(&r))
}

impl Se3 {
    /// The homogeneous matrix rounded to f32.
    pub fn to_matrix4_f32(&self) -> [[f32; 4]; 4] {
        self.to_matrix4().map(|r| r.map(|x| x as f32))
    }

    /// From an f32 homogeneous matrix, checked as [`Se3::from_matrix4`] does (its tolerance
    /// admits f32 rounding).
    pub fn from_matrix4_f32(m: &[[f32; 4]; 4]) -> Result<Se3, GeometryError> {
        Se3::from_matrix4(&m.map(|r| r.map(f64::from)))
    }
}
