//! Moments of a cloud in f64: the mean (the frame's translation), the scatter matrix of the
//! decentred points, and third moments of projections (the PCA sign rule).

use super::estimator::EstimateError;
use crate::geometry::{Mat3, Vec3};

/// The mean of the f32 points, summed in f64. Errors on an empty or non-finite cloud.
pub fn mean(cloud: &[[f32; 3]]) -> Result<Vec3, EstimateError> {
    if cloud.is_empty() {
        return Err(EstimateError::Empty);
    }
    let mut s = [0f64; 3];
    for (i, p) in cloud.iter().enumerate() {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(EstimateError::NonFinite(i));
        }
        for k in 0..3 {
            s[k] += f64::from(p[k]);
        }
    }
    let n = cloud.len() as f64;
    Ok(s.map(|v| v / n))
}

/// `x - mean` in f64.
#[inline]
pub fn decentred(p: &[f32; 3], mean: &Vec3) -> Vec3 {
    [
        f64::from(p[0]) - mean[0],
        f64::from(p[1]) - mean[1],
        f64::from(p[2]) - mean[2],
    ]
}

/// `sum (x - mean)(x - mean)^T` (symmetric; not divided by N).
pub fn scatter(cloud: &[[f32; 3]], mean: &Vec3) -> Mat3 {
    let (mut xx, mut xy, mut xz, mut yy, mut yz, mut zz) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    for p in cloud {
        let [x, y, z] = decentred(p, mean);
        xx += x * x;
        xy += x * y;
        xz += x * z;
        yy += y * y;
        yz += y * z;
        zz += z * z;
    }
    [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]
}

/// `sum ((x - mean) . v)^3` for each of the vectors `vs`, in one pass.
pub fn third_moments<const K: usize>(cloud: &[[f32; 3]], mean: &Vec3, vs: &[Vec3; K]) -> [f64; K] {
    let mut m = [0f64; K];
    for p in cloud {
        let d = decentred(p, mean);
        for (acc, v) in m.iter_mut().zip(vs) {
            let t = d[0] * v[0] + d[1] * v[1] + d[2] * v[2];
            *acc += t * t * t;
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_by_hand() {
        let c = [
            [1.0f32, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 2.0, 0.0],
            [0.0, -2.0, 4.0],
        ];
        let m = mean(&c).unwrap();
        assert_eq!(m, [0.0, 0.0, 1.0]);
        let s = scatter(&c, &m);
        assert_eq!(s, [[2.0, 0.0, 0.0], [0.0, 8.0, -8.0], [0.0, -8.0, 12.0]]);
        // z - 1 = -1, -1, -1, 3: cubes sum to 24; along x: 1 - 1 = 0.
        let t = third_moments(&c, &m, &[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]);
        assert_eq!(t, [24.0, 0.0]);
        assert!(matches!(mean(&[]), Err(EstimateError::Empty)));
        assert!(matches!(
            mean(&[[0.0, 0.0, 0.0], [0.0, f32::INFINITY, 0.0]]),
            Err(EstimateError::NonFinite(1))
        ));
    }
}
