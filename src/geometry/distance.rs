//! The squared distance of f32 points that farthest point sampling (`cloud::fps`) and the kNN
//! (`canon::knn`) are both defined with.

/// `((ax - bx)^2 + (ay - by)^2) + (az - bz)^2` in f64 of the f32 values, summed x, y, z in that
/// order (no fused multiply-add: Rust never contracts), the arithmetic of Open3D's
/// `FarthestPointDownSample` on the same points. Exact differences (an f32 difference is exact in
/// f64), so the only roundings are the three squares and two sums, in a fixed order.
#[inline(always)]
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f64 {
    let dx = f64::from(a[0]) - f64::from(b[0]);
    let dy = f64::from(a[1]) - f64::from(b[1]);
    let dz = f64::from(a[2]) - f64::from(b[2]);
    dx * dx + dy * dy + dz * dz
}
