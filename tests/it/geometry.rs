//! Integration tests: the geometry core. Every property runs on at least `N` cases from a seeded
//! ChaCha8Rng, plus hand-computed values.

use canopy::geometry::sample::{
    log_uniform, random_quat, random_rotation, random_rotation_near_identity,
    random_rotation_near_pi, random_se3, random_unit_vector, uniform,
};
use canopy::geometry::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2, PI};

/// Cases per property.
const N: usize = 10_000;
/// Rounding-level agreement of f64 identities (about 45 ulps of 1; the worst case measured over
/// 100,000 cases is 2.5e-15).
const TIGHT: f64 = 1e-14;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// Largest component difference of two quaternions, up to the sign of `b`.
fn quat_diff(a: &Quat, b: &Quat) -> f64 {
    let d = |s: f64| {
        let (a, b) = (a.to_array_xyzw(), b.to_array_xyzw());
        (0..4).map(|i| (a[i] - s * b[i]).abs()).fold(0.0, f64::max)
    };
    d(1.0).min(d(-1.0))
}

/// `a - b` wrapped into (-pi, pi].
fn wrap_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(2.0 * PI);
    if d > PI { d - 2.0 * PI } else { d }
}

fn se3_diff(a: &Se3, b: &Se3) -> f64 {
    mat3_max_abs_diff(&a.rotation, &b.rotation)
        .max(vec3_max_abs_diff(&a.translation, &b.translation))
}

fn rx(theta: f64) -> Mat3 {
    matrix_from_axis_angle(&[theta, 0.0, 0.0])
}

// ---------------------------------------------------------------- hand-computed values

#[test]
fn ninety_degrees_about_z_by_hand() {
    let r = rz(FRAC_PI_2);
    let want = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    assert!(mat3_max_abs_diff(&r, &want) < 2e-16);

    let q = Quat::from_matrix(&want);
    assert!(quat_diff(&q, &Quat::new(0.0, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2)) < 2e-16);
    assert!(q.w > 0.0);
    assert!(mat3_max_abs_diff(&q.to_matrix(), &want) < TIGHT);
    assert!(quat_diff(&Quat::from_axis_angle(&[0.0, 0.0, FRAC_PI_2]), &q) < 2e-16);

    let aa = axis_angle_from_matrix(&want);
    assert_eq!(aa, [0.0, 0.0, FRAC_PI_2]);
    assert!(mat3_max_abs_diff(&matrix_from_axis_angle(&aa), &want) < 2e-16);

    assert_eq!(rot6d_from_matrix(&want), [0.0, -1.0, 0.0, 1.0, 0.0, 0.0]);
    assert_eq!(
        matrix_from_rot6d(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0]).unwrap(),
        want
    );
    assert_eq!(yaw_of(&want), FRAC_PI_2);
}

#[test]
fn other_rotations_by_hand() {
    // 180 degrees about x: w = 0 exactly, first non-zero (x) positive.
    let flip_x = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    assert_eq!(
        Quat::from_matrix(&flip_x).to_array_xyzw(),
        [1.0, 0.0, 0.0, 0.0]
    );
    // 180 degrees about y.
    let flip_y = [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]];
    assert_eq!(
        Quat::from_matrix(&flip_y).to_array_xyzw(),
        [0.0, 1.0, 0.0, 0.0]
    );
    let aa = axis_angle_from_matrix(&flip_y);
    assert_eq!([aa[0], aa[1].abs(), aa[2]], [0.0, PI, 0.0]);
    // 120 degrees about (1, 1, 1)/sqrt(3): x -> y -> z -> x.
    let cyc = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    assert_eq!(
        Quat::from_matrix(&cyc).to_array_xyzw(),
        [0.5, 0.5, 0.5, 0.5]
    );
    let a = 2.0 * PI / 3.0 / 3f64.sqrt();
    assert!(vec3_max_abs_diff(&axis_angle_from_matrix(&cyc), &[a, a, a]) < TIGHT);
    assert_eq!(rotation_angle(&cyc), 2.0 * PI / 3.0);
    // 90 degrees about x.
    let q = Quat::from_matrix(&[[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]);
    assert!(quat_diff(&q, &Quat::new(FRAC_1_SQRT_2, 0.0, 0.0, FRAC_1_SQRT_2)) < 2e-16);
    assert!(q.w > 0.0 && q.y == 0.0 && q.z == 0.0);
    assert!(mat3_max_abs_diff(&rx(FRAC_PI_2), &q.to_matrix()) < 2e-16);
    // i j = k, j i = -k.
    let (i, j) = (Quat::new(1.0, 0.0, 0.0, 0.0), Quat::new(0.0, 1.0, 0.0, 0.0));
    assert_eq!(i.mul(&j).to_array_xyzw(), [0.0, 0.0, 1.0, 0.0]);
    assert_eq!(j.mul(&i).to_array_xyzw(), [0.0, 0.0, -1.0, 0.0]);
    assert_eq!(
        Quat::new(0.1, -0.2, 0.3, -0.9).conjugate().to_array_xyzw(),
        [-0.1, 0.2, -0.3, -0.9]
    );
}

#[test]
fn se3_and_gram_schmidt_by_hand() {
    let t = Se3::new(
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        [1.0, 2.0, 3.0],
    );
    assert_eq!(t.apply_point(&[1.0, 0.0, 0.0]), [1.0, 3.0, 3.0]);
    assert_eq!(t.apply_vector(&[1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]);
    let inv = t.inverse();
    assert_eq!(inv.translation, [-2.0, 1.0, -3.0]);
    assert_eq!(inv.apply_point(&[1.0, 3.0, 3.0]), [1.0, 0.0, 0.0]);
    assert_eq!(
        t.to_matrix4(),
        [
            [0.0, -1.0, 0.0, 1.0],
            [1.0, 0.0, 0.0, 2.0],
            [0.0, 0.0, 1.0, 3.0],
            [0.0, 0.0, 0.0, 1.0]
        ]
    );
    let q = Quat::new(0.0, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2);
    assert!(se3_diff(&Se3::from_quat_translation(&q, [1.0, 2.0, 3.0]), &t) < TIGHT);

    assert_eq!(
        gram_schmidt_columns([2.0, 0.0, 0.0], [1.0, 3.0, 0.0]).unwrap(),
        identity()
    );
    assert_eq!(
        gram_schmidt_columns([0.0, 2.0, 0.0], [-5.0, 1.0, 0.0]).unwrap(),
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    );
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut m = Se3::identity().to_matrix4();
    m[0][0] = 1.01; // a scale, not a rotation
    assert!(matches!(
        Se3::from_matrix4(&m),
        Err(GeometryError::NotRotation { .. })
    ));
    let mut m = Se3::identity().to_matrix4();
    m[3][0] = 0.5;
    assert!(matches!(
        Se3::from_matrix4(&m),
        Err(GeometryError::NotHomogeneous { .. })
    ));
    let mut m = Se3::identity().to_matrix4();
    m[1][3] = f64::NAN;
    assert!(matches!(
        Se3::from_matrix4(&m),
        Err(GeometryError::NonFinite { .. })
    ));
    // A reflection has orthonormal rows but det -1.
    let refl = Se3::new(
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
        [0.0; 3],
    );
    assert!(Se3::from_matrix4(&refl.to_matrix4()).is_err());
    assert!(matrix_from_rot6d(&[0.0; 6]).is_err());
    assert!(matrix_from_rot6d(&[1.0, 2.0, 3.0, 2.0, 4.0, 6.0]).is_err());
    assert!(matrix_from_rot6d(&[1.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0]).is_err());
    assert!(gram_schmidt_columns([1.0, 2.0, 3.0], [0.0; 3]).is_err());
    assert!(Quat::new(0.0, 0.0, 0.0, 0.0).normalized().is_err());
}

// ---------------------------------------------------------------- quaternions

#[test]
fn quat_matrix_round_trip_uniform() {
    let mut rng = rng(1);
    for _ in 0..N {
        let q = random_quat(&mut rng);
        let r = q.to_matrix();
        assert!(is_rotation(&r, TIGHT), "{r:?}");
        let q2 = Quat::from_matrix(&r);
        assert!(quat_diff(&q, &q2) < TIGHT, "{q:?} {q2:?}");
        assert!(q2.w >= 0.0);
        assert!((q2.norm() - 1.0).abs() < TIGHT);
        assert!(mat3_max_abs_diff(&q2.to_matrix(), &r) < TIGHT);
    }
}

#[test]
fn quat_matrix_round_trip_near_identity_and_near_pi() {
    let mut rng = rng(2);
    for i in 0..N {
        let k = random_unit_vector(&mut rng);
        let d = log_uniform(&mut rng, 1e-12, 1e-2);
        // Alternate: angle d (near identity), pi - d, and exactly pi.
        let theta = match i % 3 {
            0 => d,
            1 => PI - d,
            _ => PI,
        };
        let v = vec3_scale(&k, theta);
        let truth = Quat::from_axis_angle(&v);
        let r = matrix_from_axis_angle(&v);
        assert!(is_rotation(&r, TIGHT));
        let q = Quat::from_matrix(&r);
        assert!(
            quat_diff(&q, &truth) < TIGHT,
            "theta {theta}: {q:?} vs {truth:?}"
        );
        assert!(mat3_max_abs_diff(&q.to_matrix(), &r) < TIGHT);
    }
}

/// The all-square-roots formula (|component| from the diagonal, sign from the antisymmetric part):
/// the reference Shepperd must beat on f32-rounded input.
fn naive_quat(m: &Mat3) -> Quat {
    let h = |v: f64| 0.5 * v.max(0.0).sqrt();
    let w = h(1.0 + m[0][0] + m[1][1] + m[2][2]);
    let x = h(1.0 + m[0][0] - m[1][1] - m[2][2]).copysign(m[2][1] - m[1][2]);
    let y = h(1.0 - m[0][0] + m[1][1] - m[2][2]).copysign(m[0][2] - m[2][0]);
    let z = h(1.0 - m[0][0] - m[1][1] + m[2][2]).copysign(m[1][0] - m[0][1]);
    Quat::new(x, y, z, w)
}

#[test]
fn shepperd_is_accurate_on_f32_rounded_rotations() {
    let mut rng = rng(3);
    let (mut worst_shepperd, mut worst_naive) = (0.0_f64, 0.0_f64);
    for i in 0..N {
        // Near-pi rotations (gripper-down poses) mostly, plus uniform ones.
        let r = if i % 4 == 3 {
            random_rotation(&mut rng)
        } else {
            random_rotation_near_pi(&mut rng, 1e-9, 1e-2)
        };
        let truth = Quat::from_matrix(&r);
        let r32 = mat3_from_f32(&mat3_to_f32(&r));
        let q = Quat::from_matrix(&r32);
        let e = quat_diff(&q, &truth);
        assert!(e < 2e-7, "Shepperd error {e:e} on {r32:?}");
        assert!(mat3_max_abs_diff(&q.to_matrix(), &r32) < 4e-7);
        worst_shepperd = worst_shepperd.max(e);
        worst_naive = worst_naive.max(quat_diff(&naive_quat(&r32), &truth));
    }
    // f32 entries carry up to 6e-8 of rounding: Shepperd keeps that order, the naive formula
    // amplifies it by orders of magnitude in the small components.
    assert!(worst_shepperd < 2e-7, "{worst_shepperd:e}");
    assert!(
        worst_naive > 1e-5,
        "naive formula unexpectedly accurate: {worst_naive:e}"
    );
    assert!(worst_naive > 100.0 * worst_shepperd);
}

#[test]
fn quat_canonical_sign_rule() {
    let mut rng = rng(4);
    let first_nonzero = |q: &Quat| {
        [q.w, q.x, q.y, q.z]
            .into_iter()
            .find(|v| *v != 0.0)
            .unwrap_or(0.0)
    };
    for i in 0..N {
        let mut q = random_quat(&mut rng);
        // Also exercise w = 0 with zeros among x, y, z (180-degree rotations about axes in a
        // coordinate plane or along an axis).
        if i % 2 == 1 {
            let k = random_unit_vector(&mut rng);
            let zero_mask = i / 2 % 4; // 0: none, 1: x = 0, 2: x = y = 0, 3: y = 0
            let mut a = [k[0], k[1], k[2], 0.0];
            if zero_mask == 1 || zero_mask == 2 {
                a[0] = 0.0;
            }
            if zero_mask == 2 || zero_mask == 3 {
                a[1] = 0.0;
            }
            q = Quat::from_array_xyzw(a).normalized().unwrap();
        }
        let signed = if uniform(&mut rng, 0.0, 1.0) < 0.5 {
            q.negated()
        } else {
            q
        };
        let c = signed.canonical();
        assert!(c == q || c == q.negated());
        assert!(first_nonzero(&c) > 0.0, "{c:?}");
        assert!(
            c.to_array_xyzw()
                .iter()
                .all(|v| v.is_sign_positive() || *v != 0.0)
        );
        assert_eq!(c, c.canonical());
        assert_eq!(
            signed.canonical().to_array_xyzw().map(f64::to_bits),
            signed
                .negated()
                .canonical()
                .to_array_xyzw()
                .map(f64::to_bits)
        );
        // from_matrix stores the canonical sign too.
        let qm = Quat::from_matrix(&c.to_matrix());
        assert!(qm.w >= 0.0 && quat_diff(&qm, &c) < TIGHT);
    }
}

#[test]
fn quat_product_conjugate_and_matrices_agree() {
    let mut rng = rng(5);
    for _ in 0..N {
        let (a, b) = (random_quat(&mut rng), random_quat(&mut rng));
        let (ra, rb) = (a.to_matrix(), b.to_matrix());
        assert!(mat3_max_abs_diff(&a.mul(&b).to_matrix(), &mat3_mul(&ra, &rb)) < TIGHT);
        assert!(mat3_max_abs_diff(&a.conjugate().to_matrix(), &mat3_transpose(&ra)) < TIGHT);
        assert!(quat_diff(&a.mul(&a.conjugate()), &Quat::IDENTITY) < TIGHT);
        // to_matrix ignores the scale of q.
        let scaled = Quat::from_array_xyzw(a.to_array_xyzw().map(|v| 3.5 * v));
        assert!(mat3_max_abs_diff(&scaled.to_matrix(), &ra) < TIGHT);
        assert!(quat_diff(&scaled.normalized().unwrap(), &a) < TIGHT);
    }
}

#[test]
fn slerp_and_angle_between() {
    let mut rng = rng(6);
    for _ in 0..N {
        let (a, b) = (random_quat(&mut rng), random_quat(&mut rng));
        let alpha = uniform(&mut rng, 0.0, 1.0);
        assert!(quat_diff(&Quat::slerp(&a, &b, 0.0), &a) < TIGHT);
        assert!(quat_diff(&Quat::slerp(&a, &b, 1.0), &b) < TIGHT);
        let s = Quat::slerp(&a, &b, alpha);
        assert!((s.norm() - 1.0).abs() < TIGHT);
        // Shortest path: the sign of b does not matter.
        assert!(quat_diff(&Quat::slerp(&a, &b.negated(), alpha), &s) < 1e-14);
        // Constant angular speed along the geodesic.
        let total = Quat::angle_between(&a, &b);
        assert!((Quat::angle_between(&a, &s) - alpha * total).abs() < 1e-12);
        assert!((Quat::angle_between(&s, &b) - (1.0 - alpha) * total).abs() < 1e-12);
        // The angle agrees with the matrix geodesic distance and ignores signs.
        assert!((total - rotation_distance(&a.to_matrix(), &b.to_matrix())).abs() < 1e-12);
        assert_eq!(total, Quat::angle_between(&a.negated(), &b));
        assert!((0.0..=PI).contains(&total));
    }
    // Tiny angles stay accurate (no acos): 1e-10 rad apart.
    let a = Quat::IDENTITY;
    let b = Quat::from_axis_angle(&[0.0, 1e-10, 0.0]);
    assert!((Quat::angle_between(&a, &b) - 1e-10).abs() < 1e-24);
    let mid = Quat::slerp(&a, &b, 0.5);
    assert!((Quat::angle_between(&a, &mid) - 5e-11).abs() < 1e-24);
}

// ---------------------------------------------------------------- 6D rotation

#[test]
fn rot6d_round_trip_is_the_first_two_rows() {
    let mut rng = rng(7);
    for _ in 0..N {
        let r = random_rotation(&mut rng);
        let six = rot6d_from_matrix(&r);
        assert_eq!(six, [r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2]]);
        let back = matrix_from_rot6d(&six).unwrap();
        assert!(mat3_max_abs_diff(&back, &r) < TIGHT, "{back:?} vs {r:?}");
    }
}

#[test]
fn rot6d_decodes_noisy_and_arbitrary_input_to_a_rotation() {
    let mut rng = rng(8);
    for i in 0..N {
        let six: [f64; 6] = if i % 2 == 0 {
            // A rotation's 6D plus noise of a random scale and a random overall scale.
            let r = random_rotation(&mut rng);
            let sigma = log_uniform(&mut rng, 1e-8, 1.0);
            let scale = log_uniform(&mut rng, 1e-3, 1e3);
            rot6d_from_matrix(&r).map(|v| scale * (v + sigma * uniform(&mut rng, -1.0, 1.0)))
        } else {
            [(); 6].map(|_| uniform(&mut rng, -5.0, 5.0))
        };
        let m = matrix_from_rot6d(&six).unwrap();
        assert!(is_rotation(&m, TIGHT), "{six:?} -> {m:?}");
        // Row 1 is the first half's direction, row 2 lies in the span of both halves.
        let a1 = [six[0], six[1], six[2]];
        let a2 = [six[3], six[4], six[5]];
        assert!(vec3_max_abs_diff(&m[0], &vec3_scale(&a1, 1.0 / norm(&a1))) < TIGHT);
        assert!(dot(&m[1], &a2) > 0.0);
        assert!(dot(&m[2], &a2).abs() < 1e-12 * norm(&a2));
        // Same frame as Gram-Schmidt on columns, transposed.
        let gs = gram_schmidt_columns(a1, a2).unwrap();
        assert!(mat3_max_abs_diff(&mat3_transpose(&gs), &m) < TIGHT);
    }
}

// ---------------------------------------------------------------- axis-angle

#[test]
fn axis_angle_round_trip_uniform() {
    let mut rng = rng(9);
    for _ in 0..N {
        let v = vec3_scale(&random_unit_vector(&mut rng), uniform(&mut rng, 0.0, PI));
        let r = matrix_from_axis_angle(&v);
        assert!(is_rotation(&r, TIGHT));
        let back = axis_angle_from_matrix(&r);
        assert!(vec3_max_abs_diff(&back, &v) < 1e-12, "{v:?} -> {back:?}");
        assert!(mat3_max_abs_diff(&Quat::from_axis_angle(&v).to_matrix(), &r) < TIGHT);
        assert!((rotation_angle(&r) - norm(&v)).abs() < 1e-14);

        // Matrix side: R -> v -> R for uniform rotations, |v| <= pi.
        let r = random_rotation(&mut rng);
        let v = axis_angle_from_matrix(&r);
        assert!(norm(&v) <= PI + 1e-15);
        assert!(mat3_max_abs_diff(&matrix_from_axis_angle(&v), &r) < 1e-14);
    }
}

#[test]
fn axis_angle_round_trip_near_zero_and_near_pi() {
    let mut rng = rng(10);
    for i in 0..N {
        let k = random_unit_vector(&mut rng);
        let d = log_uniform(&mut rng, 1e-9, 1e-3);
        let theta = if i % 2 == 0 { d } else { PI - d };
        let v = vec3_scale(&k, theta);
        let r = matrix_from_axis_angle(&v);
        assert!(is_rotation(&r, TIGHT));
        let back = axis_angle_from_matrix(&r);
        if i % 2 == 0 {
            // Near 0 the error is relative to the (tiny) angle.
            assert!(
                vec3_max_abs_diff(&back, &v) < TIGHT * theta.max(1e-9) * 10.0,
                "{v:?} -> {back:?}"
            );
        } else {
            assert!(vec3_max_abs_diff(&back, &v) < 1e-12, "{v:?} -> {back:?}");
        }
        assert!(mat3_max_abs_diff(&matrix_from_axis_angle(&back), &r) < TIGHT);
    }
    // Exactly pi: either sign of the axis is right.
    for _ in 0..N / 10 {
        let v = vec3_scale(&random_unit_vector(&mut rng), PI);
        let r = matrix_from_axis_angle(&v);
        let back = axis_angle_from_matrix(&r);
        let e = vec3_max_abs_diff(&back, &v).min(vec3_max_abs_diff(&back, &vec3_scale(&v, -1.0)));
        assert!(e < 1e-12, "{v:?} -> {back:?}");
    }
    // The zero rotation and sub-1e-9 angles.
    assert_eq!(
        axis_angle_from_matrix(&matrix_from_axis_angle(&[0.0; 3])),
        [0.0; 3]
    );
    let tiny = [3e-20, -1e-19, 2e-19];
    assert!(
        vec3_max_abs_diff(
            &axis_angle_from_matrix(&matrix_from_axis_angle(&tiny)),
            &tiny
        ) < 1e-34
    );
}

#[test]
fn near_identity_and_near_pi_samplers_hit_their_ranges() {
    let mut rng = rng(11);
    for _ in 0..N {
        let a = rotation_angle(&random_rotation_near_identity(&mut rng, 1e-9, 1e-3));
        assert!(
            (1e-9 * (1.0 - 1e-9)..=1e-3 * (1.0 + 1e-9)).contains(&a),
            "{a}"
        );
        let b = PI - rotation_angle(&random_rotation_near_pi(&mut rng, 1e-6, 1e-3));
        assert!(
            (1e-6 * (1.0 - 1e-6)..=1e-3 * (1.0 + 1e-6)).contains(&b),
            "{b}"
        );
    }
}

// ---------------------------------------------------------------- SE(3)

#[test]
fn se3_inverse_and_compose_identities() {
    let mut rng = rng(12);
    for _ in 0..N {
        let a = random_se3(&mut rng, 10.0);
        let b = random_se3(&mut rng, 10.0);
        let c = random_se3(&mut rng, 10.0);
        let p = [(); 3].map(|_| uniform(&mut rng, -5.0, 5.0));
        let id = Se3::identity();
        assert!(se3_diff(&a.compose(&a.inverse()), &id) < 1e-13);
        assert!(se3_diff(&a.inverse().compose(&a), &id) < 1e-13);
        assert!(se3_diff(&a.compose(&b).inverse(), &b.inverse().compose(&a.inverse())) < 1e-13);
        assert!(se3_diff(&a.compose(&b).compose(&c), &a.compose(&b.compose(&c))) < 1e-13);
        assert_eq!(a.compose(&id), a);
        // compose = apply other first, then self.
        let ab = a.compose(&b);
        assert!(vec3_max_abs_diff(&ab.apply_point(&p), &a.apply_point(&b.apply_point(&p))) < 1e-13);
        assert!(vec3_max_abs_diff(&a.inverse().apply_point(&a.apply_point(&p)), &p) < 1e-13);
        assert_eq!(a.apply_vector(&p), mat3_mul_vec(&a.rotation, &p));
        // 4x4 matrices multiply like compose.
        let (ma, mb) = (a.to_matrix4(), b.to_matrix4());
        let mut prod = [[0.0; 4]; 4];
        for (i, row) in prod.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..4).map(|k| ma[i][k] * mb[k][j]).sum();
            }
        }
        let from = Se3::from_matrix4(&prod).unwrap();
        assert!(se3_diff(&from, &ab) < 1e-13);
        assert_eq!(Se3::from_matrix4(&a.to_matrix4()).unwrap(), a);
        // Through f32 (files, tensors): accepted and within f32 rounding.
        let back = Se3::from_matrix4_f32(&a.to_matrix4_f32()).unwrap();
        assert!(mat3_max_abs_diff(&back.rotation, &a.rotation) < 6e-8);
        assert!(vec3_max_abs_diff(&back.translation, &a.translation) < 1e-6);
        assert!(quat_diff(&a.quat(), &Quat::from_matrix(&a.rotation)) == 0.0);
    }
}

#[test]
fn se3_interpolate_endpoints_and_midpoint() {
    let mut rng = rng(13);
    for _ in 0..N {
        let a = random_se3(&mut rng, 2.0);
        let b = random_se3(&mut rng, 2.0);
        assert!(se3_diff(&Se3::interpolate(&a, &b, 0.0), &a) < TIGHT);
        assert!(se3_diff(&Se3::interpolate(&a, &b, 1.0), &b) < TIGHT);
        let alpha = uniform(&mut rng, 0.0, 1.0);
        let m = Se3::interpolate(&a, &b, alpha);
        assert!(is_rotation(&m.rotation, TIGHT));
        let lerp = vec3_add(
            &vec3_scale(&a.translation, 1.0 - alpha),
            &vec3_scale(&b.translation, alpha),
        );
        assert!(vec3_max_abs_diff(&m.translation, &lerp) < TIGHT);
        let total = rotation_distance(&a.rotation, &b.rotation);
        assert!((rotation_distance(&a.rotation, &m.rotation) - alpha * total).abs() < 1e-12);
        assert!(
            (rotation_distance(&m.rotation, &b.rotation) - (1.0 - alpha) * total).abs() < 1e-12
        );
    }
}

// ---------------------------------------------------------------- Gram-Schmidt and SO(2)

#[test]
fn gram_schmidt_is_equivariant_and_orthonormal() {
    let mut rng = rng(14);
    for _ in 0..N {
        let a = [(); 3].map(|_| uniform(&mut rng, -1.0, 1.0));
        let b = [(); 3].map(|_| uniform(&mut rng, -1.0, 1.0));
        let q = random_rotation(&mut rng);
        let r = gram_schmidt_columns(a, b).unwrap();
        assert!(is_rotation(&r, TIGHT), "{a:?} {b:?} -> {r:?}");
        // First column along a, second in the a-b plane on b's side.
        let (u1, u2, u3) = (mat3_column(&r, 0), mat3_column(&r, 1), mat3_column(&r, 2));
        assert!(vec3_max_abs_diff(&u1, &vec3_scale(&a, 1.0 / norm(&a))) < TIGHT);
        assert!(dot(&u2, &b) > 0.0 && dot(&u3, &b).abs() < 1e-14);
        let rq = gram_schmidt_columns(mat3_mul_vec(&q, &a), mat3_mul_vec(&q, &b)).unwrap();
        let e = mat3_max_abs_diff(&rq, &mat3_mul(&q, &r));
        // Exact in theory; rounding grows as 1/sin(angle(a, b)).
        let sine = norm(&cross(&a, &b)) / (norm(&a) * norm(&b));
        assert!(e < 1e-14 / sine.min(1.0), "{e:e} at sine {sine:e}");
        // Scale-invariant.
        let rs = gram_schmidt_columns(vec3_scale(&a, 7.0), vec3_scale(&b, 0.01)).unwrap();
        assert!(mat3_max_abs_diff(&rs, &r) < 1e-14 / sine.min(1.0));
    }
}

#[test]
fn rz_yaw_round_trip_and_yaw_equivariance() {
    let mut rng = rng(15);
    for _ in 0..N {
        let theta = uniform(&mut rng, -PI, PI);
        let r = rz(theta);
        assert!(is_rotation(&r, TIGHT));
        assert!(wrap_diff(yaw_of(&r), theta).abs() < TIGHT);
        assert!((-PI..=PI).contains(&yaw_of(&r)));
        // Rz agrees with axis-angle about z.
        assert!(mat3_max_abs_diff(&r, &matrix_from_axis_angle(&[0.0, 0.0, theta])) < TIGHT);
        // Rotating any frame about z shifts its yaw by the same angle (the SO(2) mode's
        // equivariance), when its first column is not vertical.
        let g = random_rotation(&mut rng);
        if g[0][0].hypot(g[1][0]) > 1e-3 {
            let shifted = yaw_of(&mat3_mul(&r, &g));
            assert!(wrap_diff(shifted, yaw_of(&g) + theta).abs() < 1e-12);
        }
    }
}

// ---------------------------------------------------------------- samplers

#[test]
fn samplers_are_uniform_in_distribution() {
    let mut rng = rng(16);
    let mut mean = [[0.0; 3]; 3];
    let (mut angle_sum, mut z2_sum, mut v_sum) = (0.0, 0.0, [0.0; 3]);
    let m = 4 * N;
    for _ in 0..m {
        let r = random_rotation(&mut rng);
        assert!(is_rotation(&r, TIGHT));
        mean = mat3_add(&mean, &mat3_scale(&r, 1.0 / m as f64));
        angle_sum += rotation_angle(&r);
        let v = random_unit_vector(&mut rng);
        assert!((norm(&v) - 1.0).abs() < TIGHT);
        z2_sum += v[2] * v[2];
        v_sum = vec3_add(&v_sum, &v);
    }
    // Haar measure: E[R] = 0, E[angle] = pi/2 + 2/pi. Standard errors are ~0.004 and ~0.004 here.
    assert!(mat3_max_abs_diff(&mean, &[[0.0; 3]; 3]) < 0.02, "{mean:?}");
    let mean_angle = angle_sum / m as f64;
    assert!(
        (mean_angle - (FRAC_PI_2 + 2.0 / PI)).abs() < 0.02,
        "{mean_angle}"
    );
    // Unit sphere: E[v] = 0, E[z^2] = 1/3.
    assert!(norm(&v_sum) / (m as f64) < 0.02);
    assert!((z2_sum / m as f64 - 1.0 / 3.0).abs() < 0.01);
    // Seeded: the same seed gives the same draws.
    assert_eq!(
        random_rotation(&mut self::rng(99)),
        random_rotation(&mut self::rng(99))
    );
}
