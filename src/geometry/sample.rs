//! Random rotations and transforms for property tests, augmentation and the equivariance test.
//! Deterministic for a seeded generator (e.g. `rand_chacha::ChaCha8Rng`).

use super::axis_angle::matrix_from_axis_angle;
use super::mat::{Mat3, Vec3, vec3_scale};
use super::planar::rz;
use super::quat::Quat;
use super::se3::Se3;
use rand::{Rng, RngExt};
use std::f64::consts::{PI, TAU};

/// Uniform in [0, 1).
fn unit<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    rng.random::<f64>()
}

/// Uniform in [lo, hi).
pub fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * unit(rng)
}

/// Log-uniform in [lo, hi) for `0 < lo <= hi` (every decade equally likely); uniform otherwise.
pub fn log_uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    if lo > 0.0 && hi >= lo {
        (uniform(rng, lo.ln(), hi.ln())).exp().clamp(lo, hi)
    } else {
        uniform(rng, lo, hi)
    }
}

/// Uniform on the unit sphere (Archimedes: z uniform in [-1, 1], azimuth uniform).
pub fn random_unit_vector<R: Rng + ?Sized>(rng: &mut R) -> Vec3 {
    let z = uniform(rng, -1.0, 1.0);
    let phi = uniform(rng, 0.0, TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    [r * phi.cos(), r * phi.sin(), z]
}

/// A uniformly random unit quaternion (Shoemake, from 3 uniforms), canonical sign.
pub fn random_quat<R: Rng + ?Sized>(rng: &mut R) -> Quat {
    let (u1, u2, u3) = (unit(rng), unit(rng), unit(rng));
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (s2, c2) = (TAU * u2).sin_cos();
    let (s3, c3) = (TAU * u3).sin_cos();
    Quat::new(a * s2, a * c2, b * s3, b * c3).canonical()
}

/// A uniformly random (Haar) rotation.
pub fn random_rotation<R: Rng + ?Sized>(rng: &mut R) -> Mat3 {
    random_quat(rng).to_matrix()
}

/// A rotation about a uniformly random axis by an angle log-uniform in [min_angle, max_angle].
pub fn random_rotation_near_identity<R: Rng + ?Sized>(
    rng: &mut R,
    min_angle: f64,
    max_angle: f64,
) -> Mat3 {
    let k = random_unit_vector(rng);
    matrix_from_axis_angle(&vec3_scale(&k, log_uniform(rng, min_angle, max_angle)))
}

/// A rotation about a uniformly random axis by `pi - d`, `d` log-uniform in [min_offset, max_offset]
/// (`min_offset = max_offset = 0` gives exactly pi).
pub fn random_rotation_near_pi<R: Rng + ?Sized>(
    rng: &mut R,
    min_offset: f64,
    max_offset: f64,
) -> Mat3 {
    let k = random_unit_vector(rng);
    matrix_from_axis_angle(&vec3_scale(
        &k,
        PI - log_uniform(rng, min_offset, max_offset),
    ))
}

/// A rotation about z by a uniform angle in [-pi, pi).
pub fn random_yaw_rotation<R: Rng + ?Sized>(rng: &mut R) -> Mat3 {
    rz(uniform(rng, -PI, PI))
}

/// A uniform rotation with a translation uniform in the cube [-max_translation, max_translation]^3.
pub fn random_se3<R: Rng + ?Sized>(rng: &mut R, max_translation: f64) -> Se3 {
    let rotation = random_rotation(rng);
    let m = max_translation;
    let translation = [
        uniform(rng, -m, m),
        uniform(rng, -m, m),
        uniform(rng, -m, m),
    ];
    Se3::new(rotation, translation)
}

/// A yaw-only rotation (SO(2) about z) with a translation uniform in the cube, as the SO(2)
/// equivariance test applies.
pub fn random_planar_se3<R: Rng + ?Sized>(rng: &mut R, max_translation: f64) -> Se3 {
    let rotation = random_yaw_rotation(rng);
    let m = max_translation;
    let translation = [
        uniform(rng, -m, m),
        uniform(rng, -m, m),
        uniform(rng, -m, m),
    ];
    Se3::new(rotation, translation)
}
