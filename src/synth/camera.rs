//! A pinhole RGB-D camera (REP-103 optical frame: z forward, x right, y down) and its renderer.

use super::scene::{Scene, normalize, shade};
use crate::geometry::{Mat3, Se3, Vec3, cross, mat3_mul_vec, vec3_add, vec3_sub};
use rand::RngExt;

/// Pinhole intrinsics of a registered depth + colour pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// RealSense D415 colour-aligned intrinsics, scaled from its 640x480 mode (fx = fy ≈ 615,
    /// principal point off-centre as real units are).
    pub fn d415(width: u32, height: u32) -> Pinhole {
        let s = width as f64 / 640.0;
        Pinhole {
            width,
            height,
            fx: 615.3 * s,
            fy: 615.1 * s,
            cx: 318.6 * s,
            cy: 242.2 * (height as f64 / 480.0),
        }
    }

    /// K, row-major, as CameraInfo stores it.
    pub fn k(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }
}

/// camera -> base pose of an optical frame at `eye` looking at `target`, with base z up.
pub fn look_at(eye: Vec3, target: Vec3) -> Se3 {
    let z = normalize(vec3_sub(&target, &eye));
    let x = normalize(cross(&z, &[0.0, 0.0, 1.0]));
    let y = cross(&z, &x);
    let rotation: Mat3 = [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]];
    Se3 {
        rotation,
        translation: eye,
    }
}

/// Depth sensor noise model: zero-mean Gaussian with sigma growing with z² (stereo), plus a
/// small fraction of dropped pixels (raw 0), as a D415 shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthNoise {
    /// Sigma at 1 m (m).
    pub sigma_at_1m: f64,
    /// Probability a pixel has no depth.
    pub dropout: f64,
}

/// One rendered frame: 16UC1 depth (row-major, `depth_scale` units per metre) and rgb8 colour.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub depth: Vec<u16>,
    pub rgb: Vec<u8>,
}

/// Ray-casts `scene` through every pixel centre. The ray of pixel (u, v) has camera direction
/// ((u - cx) / fx, (v - cy) / fy, 1), so the hit distance along it *is* the depth z, and the
/// deprojection x = (u - cx) / fx * z lands back on the surface.
pub fn render<R: rand::Rng + ?Sized>(
    scene: &Scene,
    cam: &Pinhole,
    camera_to_base: &Se3,
    depth_scale: f64,
    noise: &DepthNoise,
    rng: &mut R,
) -> Frame {
    let n = (cam.width * cam.height) as usize;
    let mut depth = Vec::with_capacity(n);
    let mut rgb = Vec::with_capacity(n * 3);
    let origin = camera_to_base.translation;
    for v in 0..cam.height {
        for u in 0..cam.width {
            let d_cam = [
                (u as f64 - cam.cx) / cam.fx,
                (v as f64 - cam.cy) / cam.fy,
                1.0,
            ];
            let d = mat3_mul_vec(&camera_to_base.rotation, &d_cam);
            match scene.cast(origin, d) {
                Some(hit) => {
                    let z = hit.t + noise.sigma_at_1m * hit.t * hit.t * gaussian(rng);
                    let raw = (z * depth_scale).round();
                    let dropped = rng.random::<f64>() < noise.dropout;
                    depth.push(if dropped || !(1.0..65535.0).contains(&raw) {
                        0
                    } else {
                        raw as u16
                    });
                    rgb.extend_from_slice(&shade(&hit, normalize(d)));
                }
                None => {
                    depth.push(0);
                    rgb.extend_from_slice(&[0, 0, 0]);
                }
            }
        }
    }
    Frame { depth, rgb }
}

/// Standard normal by Box-Muller (rand_distr is not worth a dependency for this).
fn gaussian<R: rand::Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Deprojects pixel (u, v) at depth z (m) and maps it to the base frame (for tests and the
/// scene's own consistency checks).
pub fn pixel_to_base(cam: &Pinhole, camera_to_base: &Se3, u: f64, v: f64, z: f64) -> Vec3 {
    let p_cam = [(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z];
    vec3_add(
        &mat3_mul_vec(&camera_to_base.rotation, &p_cam),
        &camera_to_base.translation,
    )
}
