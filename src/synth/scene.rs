//! A tabletop scene of oriented boxes, ray-cast into depth and colour.
//!
//! Everything is in the robot base frame (metres, z up, table top at z = 0). Boxes are enough
//! for a table, clutter, a T-block (two boxes) and a parallel gripper; a ray-box test is exact,
//! so a rendered depth deprojects back onto the surfaces to the depth quantization.

use crate::geometry::{
    Mat3, Vec3, dot, mat3_mul_vec, mat3_transpose, norm, vec3_add, vec3_scale, vec3_sub,
};

/// An oriented box: centre, rotation (box -> base), half extents, colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub center: Vec3,
    pub rotation: Mat3,
    pub half: Vec3,
    pub rgb: [u8; 3],
    /// Checkerboard texture cell (m); 0 = plain colour. Gives JPEG/colour paths real edges.
    pub checker_m: f64,
}

/// A ray hit: distance along the ray's direction vector, surface normal, albedo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub normal: Vec3,
    pub rgb: [u8; 3],
}

impl SceneBox {
    /// Slab test in the box frame. `dir` need not be unit: `t` is in units of `dir`.
    pub fn intersect(&self, origin: Vec3, dir: Vec3) -> Option<Hit> {
        let rt = mat3_transpose(&self.rotation);
        let o = mat3_mul_vec(&rt, &vec3_sub(&origin, &self.center));
        let d = mat3_mul_vec(&rt, &dir);
        let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut axis = 0usize;
        let mut sign = 1.0;
        for i in 0..3 {
            if d[i].abs() < 1e-15 {
                if o[i].abs() > self.half[i] {
                    return None;
                }
                continue;
            }
            let t1 = (-self.half[i] - o[i]) / d[i];
            let t2 = (self.half[i] - o[i]) / d[i];
            let (lo, hi, s) = if t1 < t2 {
                (t1, t2, -1.0)
            } else {
                (t2, t1, 1.0)
            };
            if lo > t_near {
                t_near = lo;
                axis = i;
                sign = s;
            }
            t_far = t_far.min(hi);
        }
        if t_near > t_far || t_far <= 0.0 || t_near <= 0.0 {
            return None;
        }
        let mut n_local = [0.0; 3];
        n_local[axis] = sign;
        let normal = mat3_mul_vec(&self.rotation, &n_local);
        let mut rgb = self.rgb;
        if self.checker_m > 0.0 {
            let p = vec3_add(&o, &vec3_scale(&d, t_near));
            let cell = |v: f64| (v / self.checker_m).floor() as i64;
            let (a, b) = match axis {
                0 => (cell(p[1]), cell(p[2])),
                1 => (cell(p[0]), cell(p[2])),
                _ => (cell(p[0]), cell(p[1])),
            };
            if (a + b).rem_euclid(2) == 1 {
                rgb = rgb.map(|c| (c as f64 * 0.8) as u8);
            }
        }
        Some(Hit {
            t: t_near,
            normal,
            rgb,
        })
    }
}

/// A set of boxes.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    pub boxes: Vec<SceneBox>,
}

impl Scene {
    /// Nearest hit along the ray, if any.
    pub fn cast(&self, origin: Vec3, dir: Vec3) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for b in &self.boxes {
            if let Some(h) = b.intersect(origin, dir)
                && best.is_none_or(|bh| h.t < bh.t)
            {
                best = Some(h);
            }
        }
        best
    }
}

/// Lambert + ambient shading of an albedo under a fixed light from above-front.
pub fn shade(hit: &Hit, view_dir: Vec3) -> [u8; 3] {
    let light = normalize([0.3, -0.2, 1.0]);
    let mut n = hit.normal;
    // Camera-facing normal (boxes are closed, but be safe for grazing rays).
    if dot(&n, &view_dir) > 0.0 {
        n = vec3_scale(&n, -1.0);
    }
    let k = 0.35 + 0.65 * dot(&n, &light).max(0.0);
    hit.rgb
        .map(|c| (c as f64 * k).round().clamp(0.0, 255.0) as u8)
}

/// Unit vector along `a` (callers never pass a zero vector: rays and light directions).
pub(crate) fn normalize(a: Vec3) -> Vec3 {
    vec3_scale(&a, 1.0 / norm(&a))
}
