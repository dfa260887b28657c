//! Rotations about z: the SO(2) canonicalization mode.

use super::mat::Mat3;

/// Rotation by `theta` radians about +z.
pub fn rz(theta: f64) -> Mat3 {
    let (s, c) = theta.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// The in-plane angle `atan2(R[1][0], R[0][0])`, in (-pi, pi]: where `R` sends +x, seen from above.
pub fn yaw_of(m: &Mat3) -> f64 {
    m[1][0].atan2(m[0][0])
}
