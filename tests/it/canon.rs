//! Integration tests: canonical frames, canonical clouds / states / actions, kNN, and the canon
//! stage on a dataset written with the dataset module (issue 4).
//!
//! Clouds are realistic and f32 like the datasets: mixtures of anisotropic Gaussian clusters,
//! and tabletop-like scenes (a table top, boxes on it, a gripper), N = 256 unless stated. A
//! rigidly moved copy is computed in f64 and rounded to f32, as a recording in a moved base
//! frame would be. Every property runs on >= 1,000 seeded cases (ChaCha8).

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use arrow::datatypes::{Float32Type, Schema, UInt8Type, UInt16Type};
use canopy::canon::canonicalize::{
    action_to_base, canonical_action, canonical_points, canonical_state, points_to_base,
    relative_to_base, relative_to_canonical, state_to_base, to_canonical_point,
};
use canopy::canon::knn::{CHUNKS_MAX_POINTS, knn, knn_chunks, knn_exact, knn_tree, knn_with_stats};
use canopy::canon::none::NoneEstimator;
use canopy::canon::pca::PcaEstimator;
use canopy::canon::planar::{PlanarPcaEstimator, So2};
use canopy::canon::stage::{
    CanonEvent, CanonOptions, canonicalize_dataset, canonicalize_datasets, read_canon_meta,
};
use canopy::canon::translation::TranslationEstimator;
use canopy::canon::vn::{Precision, VnFrameEstimator};
use canopy::canon::{
    CanonError, CanonicalFrame, EstimateError, FrameEstimator, estimator_for, flags,
};
use canopy::config::{CanonConfig, Estimator, Group};
use canopy::dataset::frames::{column, flat_values};
use canopy::dataset::schema::{COL_COLORS, SchemaDoc};
use canopy::dataset::{
    ActionKind, Cache, Dataset, EpisodeRecord, FinalizeOptions, FrameRecord, IngestShape, PartKey,
    Provenance, SourceInfo, config_hash, finalize, write_ingest_part,
};
use canopy::geometry::sample::{random_planar_se3, random_rotation, random_se3, uniform};
use canopy::geometry::{
    Mat3, Quat, Se3, Vec3, axis_angle_from_matrix, mat3_max_abs_diff, mat3_mul, mat3_mul_vec,
    mat3_transpose, matrix_from_axis_angle, rot6d_from_matrix, rz, vec3_add, vec3_max_abs_diff,
    vec3_sub,
};
use canopy::model::VnEstimatorConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Cases per property.
const CASES: usize = 1000;
const N: usize = 256;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller.
    let u = 1.0 - rng.random::<f64>();
    let v = rng.random::<f64>();
    (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
}

/// A mixture of 2-4 anisotropic Gaussian clusters of random weights, shapes and orientations.
fn blob_cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    let k = rng.random_range(2..=4usize);
    let clusters: Vec<(Vec3, Mat3, Vec3, f64)> = (0..k)
        .map(|_| {
            let c = [
                uniform(rng, 0.3, 0.8),
                uniform(rng, -0.25, 0.25),
                uniform(rng, 0.0, 0.3),
            ];
            let s = [0; 3].map(|_| uniform(rng, 0.01, 0.15));
            (c, random_rotation(rng), s, uniform(rng, 0.2, 1.0))
        })
        .collect();
    let total: f64 = clusters.iter().map(|c| c.3).sum();
    (0..n)
        .map(|_| {
            let mut u = rng.random::<f64>() * total;
            let mut pick = &clusters[0];
            for c in &clusters {
                pick = c;
                if u < c.3 {
                    break;
                }
                u -= c.3;
            }
            let (c, r, s, _) = pick;
            let g = [gauss(rng) * s[0], gauss(rng) * s[1], gauss(rng) * s[2]];
            vec3_add(c, &mat3_mul_vec(r, &g)).map(|v| v as f32)
        })
        .collect()
}

/// A tabletop scene: points on a table top (0.9 x 0.5 m), on the visible faces of 1-3 boxes
/// standing on it (random sizes and yaws) and a small gripper cluster above.
fn tabletop_cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    let h = uniform(rng, -0.02, 0.02);
    let boxes: Vec<(Vec3, Vec3, f64)> = (0..rng.random_range(1..=3usize))
        .map(|_| {
            let size = [
                uniform(rng, 0.04, 0.2),
                uniform(rng, 0.04, 0.15),
                uniform(rng, 0.03, 0.25),
            ];
            let c = [uniform(rng, 0.3, 0.9), uniform(rng, -0.2, 0.2), h];
            (c, size, uniform(rng, -PI, PI))
        })
        .collect();
    let grip = [
        uniform(rng, 0.3, 0.8),
        uniform(rng, -0.2, 0.2),
        uniform(rng, 0.2, 0.4),
    ];
    (0..n)
        .map(|_| {
            let u = rng.random::<f64>();
            let p = if u < 0.5 {
                [
                    uniform(rng, 0.15, 1.05),
                    uniform(rng, -0.25, 0.25),
                    h + 0.002 * gauss(rng),
                ]
            } else if u < 0.9 {
                let (c, s, yaw) = &boxes[rng.random_range(0..boxes.len())];
                // Top face or one of four sides, uniform on it.
                let (a, b) = (uniform(rng, -0.5, 0.5), uniform(rng, -0.5, 0.5));
                let local = match rng.random_range(0..5u32) {
                    0 => [a * s[0], b * s[1], s[2]],
                    1 => [0.5 * s[0], a * s[1], (b + 0.5) * s[2]],
                    2 => [-0.5 * s[0], a * s[1], (b + 0.5) * s[2]],
                    3 => [a * s[0], 0.5 * s[1], (b + 0.5) * s[2]],
                    _ => [a * s[0], -0.5 * s[1], (b + 0.5) * s[2]],
                };
                vec3_add(c, &mat3_mul_vec(&rz(*yaw), &local))
            } else {
                [
                    grip[0] + 0.02 * gauss(rng),
                    grip[1] + 0.01 * gauss(rng),
                    grip[2] + 0.04 * gauss(rng),
                ]
            };
            p.map(|v| v as f32)
        })
        .collect()
}

fn cloud(rng: &mut ChaCha8Rng, case: usize, n: usize) -> Vec<[f32; 3]> {
    if case.is_multiple_of(2) {
        blob_cloud(rng, n)
    } else {
        tabletop_cloud(rng, n)
    }
}

/// `g x` in f64, rounded to f32.
fn moved(g: &Se3, c: &[[f32; 3]]) -> Vec<[f32; 3]> {
    c.iter()
        .map(|p| g.apply_point(&p.map(f64::from)).map(|v| v as f32))
        .collect()
}

fn pose_of_state(s: &[f32]) -> Se3 {
    let q = Quat::from_array_xyzw([s[3], s[4], s[5], s[6]].map(f64::from))
        .normalized()
        .unwrap();
    Se3::from_quat_translation(&q, [s[0], s[1], s[2]].map(f64::from))
}

fn state_of_pose(p: &Se3, gripper: f32) -> [f32; 8] {
    let q = p.quat().to_array_xyzw();
    let t = p.translation;
    let v = [t[0], t[1], t[2], q[0], q[1], q[2], q[3]].map(|v| v as f32);
    [v[0], v[1], v[2], v[3], v[4], v[5], v[6], gripper]
}

fn random_pose(rng: &mut ChaCha8Rng) -> Se3 {
    Se3::new(
        random_rotation(rng),
        [
            uniform(rng, 0.2, 0.8),
            uniform(rng, -0.3, 0.3),
            uniform(rng, 0.0, 0.5),
        ],
    )
}

/// The next EE pose: a small motion (<= 3 cm, <= 0.2 rad), or a large one when `large`.
fn next_pose(rng: &mut ChaCha8Rng, p: &Se3, large: bool) -> Se3 {
    let (dt, da) = if large { (0.3, 3.0) } else { (0.03, 0.2) };
    let axis = canopy::geometry::sample::random_unit_vector(rng);
    let w = axis.map(|v| v * uniform(rng, 0.0, da));
    Se3::new(
        mat3_mul(&matrix_from_axis_angle(&w), &p.rotation),
        vec3_add(&p.translation, &[0; 3].map(|_| uniform(rng, -dt, dt))),
    )
}

fn absolute_action(p: &Se3, gripper: f32) -> Vec<f32> {
    let mut a: Vec<f32> = p.translation.iter().map(|v| *v as f32).collect();
    a.extend(rot6d_from_matrix(&p.rotation).iter().map(|v| *v as f32));
    a.push(gripper);
    a
}

/// The relative action as ingest stores it (ARCHITECTURE.md "Input contract"), from the f32 states:
/// dA = S1 S0^-1: translation p1 - dR p0, axis-angle of dR = R1 R0^T, gripper = target width.
fn relative_action(s0: &[f32], s1: &[f32], gripper: f32) -> Vec<f32> {
    let (a, b) = (pose_of_state(s0), pose_of_state(s1));
    let dr = mat3_mul(&b.rotation, &mat3_transpose(&a.rotation));
    let t = vec3_sub(&b.translation, &mat3_mul_vec(&dr, &a.translation));
    let w = axis_angle_from_matrix(&dr);
    t.iter()
        .chain(&w)
        .map(|v| *v as f32)
        .chain([gripper])
        .collect()
}

fn max_diff(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).abs())
        .fold(0.0, f64::max)
}

fn cloud_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    max_diff(a.as_flattened(), b.as_flattened())
}

/// Largest difference of two states: position, quaternion up to sign, gripper.
fn state_diff(a: &[f32], b: &[f32]) -> f64 {
    let q = |s: &[f32], sign: f32| [s[3] * sign, s[4] * sign, s[5] * sign, s[6] * sign];
    let dq = max_diff(&q(a, 1.0), &q(b, 1.0)).min(max_diff(&q(a, 1.0), &q(b, -1.0)));
    max_diff(&a[..3], &b[..3])
        .max(dq)
        .max(max_diff(&a[7..], &b[7..]))
}

fn frame_diff(a: &CanonicalFrame, b: &CanonicalFrame) -> f64 {
    mat3_max_abs_diff(&a.rotation, &b.rotation)
        .max(vec3_max_abs_diff(&a.translation, &b.translation))
}

/// The frame expected for the moved cloud: G T.
fn moved_frame(g: &Se3, f: &CanonicalFrame) -> CanonicalFrame {
    let t = g.compose(&f.se3());
    CanonicalFrame {
        rotation: t.rotation,
        translation: t.translation,
        flags: f.flags,
    }
}

struct EquivarianceReport {
    checked: usize,
    flagged: usize,
    worst: [f64; 5],
}

/// For clouds x and G x (G from `motion`, the moved cloud rounded to f32 as the canon stage
/// stores clouds), with a state, an absolute and a relative action moved with them: canonical
/// outputs agree, and the frame of G x is G T.
fn equivariance(
    est: &dyn FrameEstimator,
    seed: u64,
    motion: fn(&mut ChaCha8Rng) -> Se3,
) -> EquivarianceReport {
    equivariance_with(seed, motion, |x, g| {
        let y = moved(g, x);
        let (fx, fy) = (est.estimate_one(x).unwrap(), est.estimate_one(&y).unwrap());
        let diff = cloud_diff(&canonical_points(&fx, x), &canonical_points(&fy, &y));
        (fx, fy, diff)
    })
}

/// The harness of [`equivariance`]: `frames(x, G)` gives the frames of x and G x and the
/// largest difference of their canonical points.
fn equivariance_with(
    seed: u64,
    motion: fn(&mut ChaCha8Rng) -> Se3,
    frames: impl Fn(&[[f32; 3]], &Se3) -> (CanonicalFrame, CanonicalFrame, f64),
) -> EquivarianceReport {
    let mut rng = rng(seed);
    let mut rep = EquivarianceReport {
        checked: 0,
        flagged: 0,
        worst: [0.0; 5],
    };
    for case in 0..CASES {
        let x = cloud(&mut rng, case, N);
        let g = motion(&mut rng);
        let (fx, fy, points) = frames(&x, &g);
        if (fx.flags | fy.flags) & flags::DEGENERATE != 0 {
            rep.flagged += 1;
            continue;
        }
        rep.checked += 1;
        let w = &mut rep.worst;
        w[0] = w[0].max(points);
        w[1] = w[1].max(frame_diff(&moved_frame(&g, &fx), &fy));

        let p0 = random_pose(&mut rng);
        let p1 = next_pose(&mut rng, &p0, case % 10 == 0);
        let grip = uniform(&mut rng, 0.0, 0.08) as f32;
        let (s0, s1) = (state_of_pose(&p0, grip), state_of_pose(&p1, grip));
        let (s0g, s1g) = (
            state_of_pose(&g.compose(&pose_of_state(&s0)), grip),
            state_of_pose(&g.compose(&pose_of_state(&s1)), grip),
        );
        let (cs, csg) = (
            canonical_state(&fx, &s0).unwrap(),
            canonical_state(&fy, &s0g).unwrap(),
        );
        w[2] = w[2].max(state_diff(&cs, &csg));

        let target = uniform(&mut rng, 0.0, 0.08) as f32;
        let a = absolute_action(&p1, target);
        let ag = absolute_action(&g.compose(&p1), target);
        let ca = canonical_action(&fx, ActionKind::Absolute, &a).unwrap();
        let cag = canonical_action(&fy, ActionKind::Absolute, &ag).unwrap();
        w[3] = w[3].max(max_diff(&ca, &cag));

        let r = relative_action(&s0, &s1, target);
        let rg = relative_action(&s0g, &s1g, target);
        let cr = canonical_action(&fx, ActionKind::Relative, &r).unwrap();
        let crg = canonical_action(&fy, ActionKind::Relative, &rg).unwrap();
        w[4] = w[4].max(max_diff(&cr, &crg));
    }
    rep
}

fn assert_equivariant(name: &str, rep: &EquivarianceReport, max_flagged: usize) {
    eprintln!(
        "{name}: {} checked, {} flagged, worst points {:.2e} frame {:.2e} state {:.2e} \
         absolute {:.2e} relative {:.2e}",
        rep.checked,
        rep.flagged,
        rep.worst[0],
        rep.worst[1],
        rep.worst[2],
        rep.worst[3],
        rep.worst[4]
    );
    assert!(
        rep.flagged <= max_flagged,
        "{name}: {} flagged",
        rep.flagged
    );
    let what = [
        "canonical points",
        "frame G T",
        "canonical state",
        "absolute action",
        "relative action",
    ];
    for (w, what) in rep.worst.iter().zip(what) {
        assert!(*w <= 1e-5, "{name}: {what} differ by {w:e}");
    }
}

fn random_motion(rng: &mut ChaCha8Rng) -> Se3 {
    random_se3(rng, 1.0)
}

fn planar_motion(rng: &mut ChaCha8Rng) -> Se3 {
    random_planar_se3(rng, 1.0)
}

/// The `vn` estimator (seeded frozen network, the default hyper-parameters) on the same
/// harness, with the moved cloud kept in f64 (`estimate_f64`): the network is equivariant as a
/// function, so canonical outputs agree to rounding. (On f32-rounded clouds they agree to
/// ~1e-5 only: the seeded network's output vectors are ~1e-4 of the cloud's size and amplify
/// the input's rounding; `tests/it/vn.rs` measures that and prints its distribution.)
#[test]
fn vn_so3_is_equivariant_on_unrounded_clouds() {
    let est = VnFrameEstimator::seeded(VnEstimatorConfig::default(), 11, Precision::F64).unwrap();
    let widen = |c: &[[f32; 3]]| -> Vec<[f64; 3]> { c.iter().map(|p| p.map(f64::from)).collect() };
    let rep = equivariance_with(12, random_motion, |x, g| {
        let xd = widen(x);
        let yd: Vec<[f64; 3]> = xd.iter().map(|p| g.apply_point(p)).collect();
        let f = est.estimate_f64(&[&xd, &yd]).unwrap();
        let canon = |f: &CanonicalFrame, c: &[[f64; 3]]| -> Vec<Vec3> {
            c.iter().map(|p| to_canonical_point(f, p)).collect()
        };
        let (cx, cy) = (canon(&f[0], &xd), canon(&f[1], &yd));
        let diff = cx
            .iter()
            .zip(&cy)
            .map(|(a, b)| vec3_max_abs_diff(a, b))
            .fold(0.0, f64::max);
        (f[0], f[1], diff)
    });
    assert_equivariant("vn so3 (unrounded clouds)", &rep, CASES / 10);
    // README: points agree to 1.3e-12 and frames to 2.6e-12 on this path.
    assert!(
        rep.worst[0] <= 1e-11,
        "vn f64: points differ by {:e}",
        rep.worst[0]
    );
    assert!(
        rep.worst[1] <= 3e-11,
        "vn f64: frames differ by {:e}",
        rep.worst[1]
    );
}

#[test]
fn pca_so3_is_equivariant() {
    let rep = equivariance(&PcaEstimator::default(), 1, random_motion);
    assert_equivariant("pca so3", &rep, CASES / 20);
}

#[test]
fn pca_so2_is_equivariant_under_yaw_and_translation() {
    let est = estimator_for(&CanonConfig {
        group: Group::So2,
        ..CanonConfig::default()
    })
    .unwrap();
    assert_eq!(est.name(), "pca-xy");
    let rep = equivariance(est.as_ref(), 2, planar_motion);
    assert_equivariant("pca so2 (planar)", &rep, CASES / 20);
    // Frames are rotations about z only.
    let mut r = rng(3);
    for case in 0..100 {
        let f = est.estimate_one(&cloud(&mut r, case, N)).unwrap();
        assert_eq!(f.rotation[2], [0.0, 0.0, 1.0]);
        assert_eq!([f.rotation[0][2], f.rotation[1][2]], [0.0, 0.0]);
    }
}

#[test]
fn so2_wrapper_of_pca_is_equivariant_under_yaw() {
    let est = So2::new(Box::new(PcaEstimator::default()));
    let rep = equivariance(&est, 4, planar_motion);
    assert_equivariant("pca+so2 wrapper", &rep, CASES / 10);
}

#[test]
fn translation_and_none_are_what_they_say() {
    let mut r = rng(5);
    let (t, none) = (TranslationEstimator, NoneEstimator);
    for case in 0..CASES {
        let x = cloud(&mut r, case, N);
        let g = Se3::new(
            canopy::geometry::identity(),
            [0; 3].map(|_| uniform(&mut r, -1.0, 1.0)),
        );
        let y = moved(&g, &x);
        let (fx, fy) = (t.estimate_one(&x).unwrap(), t.estimate_one(&y).unwrap());
        assert!(cloud_diff(&canonical_points(&fx, &x), &canonical_points(&fy, &y)) <= 1e-5);
        assert_eq!(fx.rotation, canopy::geometry::identity());
        let f = none.estimate_one(&x).unwrap();
        assert_eq!(canonical_points(&f, &x), x);
        assert_eq!(f.flags | fx.flags, 0);
    }
}

#[test]
fn frames_map_canonical_outputs_back_to_the_inputs() {
    let mut r = rng(6);
    let ests: Vec<Box<dyn FrameEstimator>> = vec![
        Box::new(PcaEstimator::default()),
        Box::new(PlanarPcaEstimator::default()),
        Box::new(So2::new(Box::new(PcaEstimator::default()))),
        Box::new(TranslationEstimator),
        Box::new(NoneEstimator),
    ];
    let mut worst = [0f64; 5];
    for case in 0..CASES {
        let est = &ests[case % ests.len()];
        let x = cloud(&mut r, case, N);
        let f = est.estimate_one(&x).unwrap();
        // Also the frame as stored (f32) and read back.
        let (r9, t3) = f.to_stored();
        let stored = CanonicalFrame::from_stored(&r9, &t3, f.flags).unwrap();
        for fr in [f, stored] {
            let back = points_to_base(&fr, &canonical_points(&fr, &x));
            worst[0] = worst[0].max(cloud_diff(&back, &x));
        }
        let p0 = random_pose(&mut r);
        let p1 = next_pose(&mut r, &p0, case % 3 == 0);
        let grip = uniform(&mut r, 0.0, 0.08) as f32;
        let (s0, s1) = (state_of_pose(&p0, grip), state_of_pose(&p1, grip));
        let back = state_to_base(&f, &canonical_state(&f, &s0).unwrap()).unwrap();
        worst[1] = worst[1].max(state_diff(&back, &s0));
        let a = absolute_action(&p1, grip);
        let back = action_to_base(
            &f,
            ActionKind::Absolute,
            &canonical_action(&f, ActionKind::Absolute, &a).unwrap(),
        )
        .unwrap();
        worst[2] = worst[2].max(max_diff(&back, &a));
        let ra = relative_action(&s0, &s1, grip);
        let back = action_to_base(
            &f,
            ActionKind::Relative,
            &canonical_action(&f, ActionKind::Relative, &ra).unwrap(),
        )
        .unwrap();
        worst[3] = worst[3].max(max_diff(&back, &ra));
        // The stored frame is a rotation within f32 rounding of the computed one.
        worst[4] = worst[4].max(frame_diff(&f, &stored));
    }
    eprintln!(
        "round trip worst: points {:.2e} state {:.2e} absolute {:.2e} relative {:.2e} stored frame {:.2e}",
        worst[0], worst[1], worst[2], worst[3], worst[4]
    );
    for w in worst {
        assert!(w <= 1e-6, "{worst:?}");
    }
}

#[test]
fn relative_action_canonicalization_is_the_delta_of_canonical_states() {
    let mut r = rng(7);
    let mut worst = [0f64; 4];
    for case in 0..CASES {
        let f = CanonicalFrame {
            rotation: random_rotation(&mut r),
            translation: [0; 3].map(|_| uniform(&mut r, -1.0, 1.0)),
            flags: 0,
        };
        let t = f.se3();
        let s0 = random_pose(&mut r);
        let s1 = next_pose(&mut r, &s0, case % 2 == 0);
        // dA = S1 S0^-1 as ingest stores it.
        let da = s1.compose(&s0.inverse());
        let w = axis_angle_from_matrix(&da.rotation);
        // A_t = dA A_{t-1}: dA applied to S0 gives S1.
        let s1_again = da.compose(&s0);
        worst[0] = worst[0].max(mat3_max_abs_diff(&s1_again.rotation, &s1.rotation));
        worst[0] = worst[0].max(vec3_max_abs_diff(&s1_again.translation, &s1.translation));
        // The closed form against the delta of the canonical states.
        let (tc, wc) = relative_to_canonical(&f, &da.translation, &w);
        let (c0, c1) = (t.inverse().compose(&s0), t.inverse().compose(&s1));
        let dc = c1.compose(&c0.inverse());
        worst[1] = worst[1].max(vec3_max_abs_diff(&tc, &dc.translation));
        worst[1] = worst[1].max(mat3_max_abs_diff(
            &matrix_from_axis_angle(&wc),
            &dc.rotation,
        ));
        // T^-1 dA T, literally.
        let conj = t.inverse().compose(&da).compose(&t);
        worst[2] = worst[2].max(vec3_max_abs_diff(&tc, &conj.translation));
        // And back.
        let (tb, wb) = relative_to_base(&f, &tc, &wc);
        worst[3] = worst[3]
            .max(vec3_max_abs_diff(&tb, &da.translation))
            .max(vec3_max_abs_diff(&wb, &w));
        // The f32 API agrees with the f64 closed form.
        let stored: Vec<f32> = da
            .translation
            .iter()
            .chain(&w)
            .map(|v| *v as f32)
            .chain([0.05])
            .collect();
        let got = canonical_action(&f, ActionKind::Relative, &stored).unwrap();
        let (tc32, wc32) = relative_to_canonical(
            &f,
            &[0, 1, 2].map(|k| f64::from(stored[k])),
            &[3, 4, 5].map(|k| f64::from(stored[k])),
        );
        let want: Vec<f32> = tc32
            .iter()
            .chain(&wc32)
            .map(|v| *v as f32)
            .chain([0.05])
            .collect();
        assert_eq!(got, want);
    }
    eprintln!("relative closed form worst: {worst:?}");
    assert!(
        worst[0] <= 1e-12 && worst[1] <= 1e-12 && worst[2] <= 1e-12 && worst[3] <= 1e-12,
        "{worst:?}"
    );
}

/// Tied and duplicated clouds: a grid with repeated points.
fn tie_cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    let s = uniform(rng, 0.005, 0.05) as f32;
    let mut v: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            [
                (i % 7) as f32 * s,
                ((i / 7) % 5) as f32 * s,
                (i / 35) as f32 * s,
            ]
        })
        .collect();
    for _ in 0..n / 10 {
        let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
        v[a] = v[b];
    }
    v
}

#[test]
fn knn_is_the_definition_on_every_path() {
    let mut r = rng(8);
    for case in 0..CASES {
        // Mostly small clouds (chunks), some past CHUNKS_MAX_POINTS (the tree).
        let n = if case % 50 == 0 {
            r.random_range(CHUNKS_MAX_POINTS + 1..CHUNKS_MAX_POINTS + 600)
        } else {
            r.random_range(1..400)
        };
        let q = r.random_range(1..=n.min(16));
        let c = match case % 3 {
            0 => blob_cloud(&mut r, n),
            1 => tabletop_cloud(&mut r, n),
            _ => tie_cloud(&mut r, n),
        };
        let want = knn_exact(&c, q).unwrap();
        let (got, stats) = knn_with_stats(&c, q).unwrap();
        assert_eq!(got, want, "case {case}: n {n} q {q}");
        let (chunks, tree) = if n <= CHUNKS_MAX_POINTS {
            (n, 0)
        } else {
            (0, n)
        };
        assert_eq!(stats.chunks, chunks, "case {case}");
        assert_eq!(stats.from_tree + stats.exact_scans, tree, "case {case}");
        if n <= 400 || case % 100 == 0 {
            assert_eq!(knn_chunks(&c, q).unwrap(), want, "chunks, case {case}");
            assert_eq!(knn_tree(&c, q).unwrap().0, want, "tree, case {case}");
        }
        // Each row: the point itself or a duplicate at distance 0 first, distances non-decreasing.
        for i in 0..n {
            let row = &want[i * q..(i + 1) * q];
            let d = |j: u16| canopy::geometry::dist2(&c[i], &c[usize::from(j)]);
            assert_eq!(d(row[0]), 0.0);
            assert!(row.windows(2).all(|w| (d(w[0]), w[0]) < (d(w[1]), w[1])));
        }
    }
}

#[test]
fn knn_of_canonical_clouds_is_invariant() {
    let mut r = rng(9);
    let pca = PcaEstimator::default();
    let q = 10;
    let (mut checked, mut swaps) = (0, 0);
    for case in 0..CASES {
        let x = cloud(&mut r, case, N);
        let g = random_se3(&mut r, 1.0);
        let y = moved(&g, &x);
        let (fx, fy) = (pca.estimate_one(&x).unwrap(), pca.estimate_one(&y).unwrap());
        if (fx.flags | fy.flags) != 0 {
            continue;
        }
        checked += 1;
        let (cx, cy) = (canonical_points(&fx, &x), canonical_points(&fy, &y));
        let (a, b) = (knn(&cx, q).unwrap(), knn(&cy, q).unwrap());
        for i in 0..N {
            for k in 0..q {
                let (ja, jb) = (a[i * q + k], b[i * q + k]);
                if ja != jb {
                    let d = |j: u16| canopy::geometry::dist2(&cx[i], &cx[usize::from(j)]).sqrt();
                    assert!(
                        (d(ja) - d(jb)).abs() < 1e-6,
                        "case {case} point {i}: {ja} vs {jb}"
                    );
                    swaps += 1;
                }
            }
        }
    }
    eprintln!("knn invariance: {checked} clouds, {swaps} tie swaps");
    assert!(checked >= CASES * 9 / 10);
}

/// The 24 rotations of the cube and their negatives (the full octahedral group).
fn octahedral() -> Vec<Mat3> {
    let mut out = Vec::new();
    let perms = [
        [0, 1, 2],
        [1, 2, 0],
        [2, 0, 1],
        [1, 0, 2],
        [0, 2, 1],
        [2, 1, 0],
    ];
    for p in perms {
        for signs in 0..8 {
            let mut m = [[0.0; 3]; 3];
            for (row, &col) in p.iter().enumerate() {
                m[row][col] = if signs & (1 << row) != 0 { -1.0 } else { 1.0 };
            }
            out.push(m);
        }
    }
    out
}

#[test]
fn symmetric_clouds_are_flagged() {
    let mut r = rng(10);
    let pca = PcaEstimator::default();
    let planar = PlanarPcaEstimator::default();
    let group = octahedral();
    assert_eq!(group.len(), 48);
    for case in 0..CASES {
        let g = random_se3(&mut r, 1.0);
        let pts: Vec<Vec3> = match case % 4 {
            // Sphere-like: an orbit of the octahedral group (isotropic scatter, odd moments 0).
            0 => {
                let seeds: Vec<Vec3> = (0..5)
                    .map(|_| [0; 3].map(|_| uniform(&mut r, -0.2, 0.2)))
                    .collect();
                seeds
                    .iter()
                    .flat_map(|s| group.iter().map(|m| mat3_mul_vec(m, s)))
                    .collect()
            }
            // Mirror-symmetric about a plane normal to the first or second principal axis:
            // skewed along every axis, then mirrored along one.
            k @ (1 | 2) => {
                let axis = k - 1;
                (0..N / 2)
                    .flat_map(|_| {
                        let p = [
                            gauss(&mut r) * 0.2 + 0.1 * uniform(&mut r, 0.0, 1.0).powi(3),
                            gauss(&mut r) * 0.08 + 0.05 * uniform(&mut r, 0.0, 1.0).powi(3),
                            gauss(&mut r) * 0.02 + 0.03 * uniform(&mut r, 0.0, 1.0).powi(3),
                        ];
                        let mut m = p;
                        m[axis] = -m[axis];
                        [p, m]
                    })
                    .collect()
            }
            // A flat ring, 64-fold symmetric about z (l1 = l2).
            _ => (0..N)
                .map(|i| {
                    let a = 2.0 * PI * (i % 64) as f64 / 64.0;
                    let rad = 0.1 + 0.05 * (i / 64) as f64;
                    [rad * a.cos(), rad * a.sin(), 0.02 * (i / 64) as f64]
                })
                .collect(),
        };
        let pts: Vec<[f32; 3]> = pts.iter().map(|p| p.map(|v| v as f32)).collect();
        let c = moved(&g, &pts);
        let f = pca.estimate_one(&c).unwrap();
        assert_eq!(
            f.flags,
            flags::DEGENERATE,
            "case {case}: {:?}",
            pca.analyse(&c).unwrap()
        );
        assert!(canopy::geometry::is_rotation(&f.rotation, 1e-12));
        // The ring moved in the plane is degenerate for the planar PCA too.
        if case % 4 == 3 {
            let flat = moved(&random_planar_se3(&mut r, 1.0), &pts);
            assert_eq!(
                planar.estimate_one(&flat).unwrap().flags,
                flags::DEGENERATE,
                "case {case}"
            );
        }
    }
    // Generic clouds are not.
    let mut flagged = 0;
    for case in 0..CASES {
        flagged += usize::from(pca.estimate_one(&cloud(&mut r, case, N)).unwrap().flags != 0);
    }
    assert!(flagged <= CASES / 50, "{flagged} generic clouds flagged");
}

#[test]
fn planar_pca_handles_a_vertical_principal_axis() {
    // A tall scene (a column much taller than wide): the 3D principal axis is vertical, so the
    // wrapped yaw is flagged, while the planar PCA still finds the footprint's direction.
    let mut r = rng(11);
    let (wrapped, planar) = (
        So2::new(Box::new(PcaEstimator::default())),
        PlanarPcaEstimator::default(),
    );
    let mut ok = 0;
    for _ in 0..CASES {
        let c: Vec<[f32; 3]> = (0..N)
            .map(|_| {
                let x = 0.06 * gauss(&mut r) + 0.05 * uniform(&mut r, 0.0, 1.0).powi(4);
                [
                    (0.5 + x) as f32,
                    (0.02 * gauss(&mut r)) as f32,
                    uniform(&mut r, 0.0, 1.2) as f32,
                ]
            })
            .collect();
        assert_eq!(wrapped.estimate_one(&c).unwrap().flags, flags::DEGENERATE);
        let g = random_planar_se3(&mut r, 1.0);
        let y = moved(&g, &c);
        let (fx, fy) = (
            planar.estimate_one(&c).unwrap(),
            planar.estimate_one(&y).unwrap(),
        );
        if (fx.flags | fy.flags) == 0 {
            ok += 1;
            assert!(cloud_diff(&canonical_points(&fx, &c), &canonical_points(&fy, &y)) <= 1e-5);
        }
    }
    assert!(ok >= CASES * 95 / 100, "{ok}");
}

#[test]
fn bad_clouds_and_configs_are_errors() {
    let pca = PcaEstimator::default();
    assert!(matches!(pca.estimate_one(&[]), Err(EstimateError::Empty)));
    assert!(matches!(
        pca.estimate_one(&[[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0]]),
        Err(EstimateError::NonFinite(1))
    ));
    for e in [Estimator::None, Estimator::Translation, Estimator::Pca] {
        for g in [Group::So3, Group::So2] {
            let est = estimator_for(&CanonConfig {
                estimator: e,
                group: g,
                ..CanonConfig::default()
            })
            .unwrap();
            let want = match (e, g) {
                (Estimator::None, _) => "none",
                (Estimator::Translation, _) => "translation",
                (Estimator::Pca, Group::So3) => "pca",
                _ => "pca-xy",
            };
            assert_eq!(est.name(), want);
        }
    }
    let vn = estimator_for(&CanonConfig {
        estimator: Estimator::Vn,
        ..CanonConfig::default()
    });
    match vn {
        Err(CanonError::Estimator { message, .. }) => {
            assert_eq!(message, canopy::canon::select::VN_NEEDS_WEIGHTS)
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("vn built"),
    }
}

// ---- The canon stage on a dataset written with the dataset module. ----

const RATE_HZ: f64 = 10.0;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("canopy-it-canon-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A plausible episode: a tabletop cloud that moves a little, an EE pose walk, actions as ingest
/// stores them (absolute: the next state's pose; relative: dA from the next state).
fn episode(rng: &mut ChaCha8Rng, shape: &IngestShape, frames: usize, path: &str) -> EpisodeRecord {
    let base = tabletop_cloud(rng, shape.n_points);
    let mut pose = random_pose(rng);
    let mut states = Vec::with_capacity(frames + 1);
    for _ in 0..=frames {
        states.push(state_of_pose(&pose, uniform(rng, 0.0, 0.08) as f32));
        pose = next_pose(rng, &pose, false);
    }
    let frames: Vec<FrameRecord> = (0..frames)
        .map(|k| {
            let drift = Se3::new(rz(0.01 * k as f64), [0.002 * k as f64, 0.0, 0.0]);
            let action = match shape.action {
                ActionKind::Absolute => {
                    absolute_action(&pose_of_state(&states[k + 1]), states[k + 1][7])
                }
                ActionKind::Relative => {
                    relative_action(&states[k], &states[k + 1], states[k + 1][7])
                }
            };
            FrameRecord {
                tick: k as u64,
                timestamp_ns: 1_700_000_000_000_000_000 + k as i64 * 100_000_000,
                points: moved(&drift, &base),
                colors: shape
                    .colors
                    .then(|| (0..shape.n_points).map(|i| [i as u8, 7, 200]).collect()),
                state: states[k],
                action,
            }
        })
        .collect();
    EpisodeRecord {
        task: "stack the blocks".into(),
        source: SourceInfo {
            path: path.to_string(),
            sha256: config_hash(&format!("bag {path}")),
            size_bytes: 1234,
        },
        frames,
    }
}

/// A clouds dataset (stage `ingest`) of `episodes`.
fn clouds_dataset(out: &Path, shape: &IngestShape, episodes: &[EpisodeRecord]) {
    let prov = Provenance::new(
        "ingest",
        format!("[ingest]\nn_points = {}\n", shape.n_points),
    );
    let cache = Cache::open(out, None).unwrap();
    for e in episodes {
        write_ingest_part(&cache, &prov, shape, RATE_HZ, e).unwrap();
    }
    let mut opts = FinalizeOptions::new(prov, RATE_HZ);
    opts.names = shape.feature_names();
    finalize(out, &cache, &opts).unwrap();
}

fn canonical_doc() -> SchemaDoc {
    SchemaDoc::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/canonical.json")).unwrap()
}

fn parquet_schema(path: &Path) -> Schema {
    let f = std::fs::File::open(path).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
    Schema::new(b.schema().fields().clone())
}

#[test]
fn canonical_json_extends_ingest_json() {
    let ingest =
        SchemaDoc::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/ingest.json"))
            .unwrap();
    let canon = canonical_doc();
    assert_eq!(canon.stage, "canon");
    let names = |d: &SchemaDoc| {
        d.columns
            .iter()
            .map(|c| (c.name.clone(), c.type_.clone(), c.optional))
            .collect::<Vec<_>>()
    };
    let (i, c) = (names(&ingest), names(&canon));
    assert_eq!(&c[..i.len()], &i[..]);
    let extra: Vec<&str> = c[i.len()..].iter().map(|x| x.0.as_str()).collect();
    assert_eq!(extra, canopy::canon::columns::CANON_COLUMNS);
}

#[test]
fn canon_stage_writes_exactly_the_schema_and_the_values() {
    let doc = canonical_doc();
    let cases = [
        (
            IngestShape {
                n_points: 64,
                colors: true,
                action: ActionKind::Absolute,
            },
            8usize,
            Group::So3,
        ),
        (
            IngestShape {
                n_points: 40,
                colors: false,
                action: ActionKind::Relative,
            },
            5,
            Group::So2,
        ),
    ];
    for (c, (shape, q, group)) in cases.iter().enumerate() {
        let root = scratch(&format!("stage{c}"));
        let (input, out) = (root.join("clouds"), root.join("canonical"));
        let mut r = rng(20 + c as u64);
        let eps: Vec<EpisodeRecord> = ["b/ep2", "a/ep0", "a/ep1"]
            .iter()
            .map(|p| episode(&mut r, shape, 12, p))
            .collect();
        clouds_dataset(&input, shape, &eps);
        let cfg = CanonConfig {
            knn: *q,
            group: *group,
            ..CanonConfig::default()
        };
        let opts = CanonOptions {
            threads: 2,
            batch_frames: 5,
            ..CanonOptions::default()
        };
        let mut events = Vec::new();
        let s = canonicalize_dataset(&input, &out, &cfg, "pipeline text\n", &opts, &mut |e| {
            events.push(match e {
                CanonEvent::Planned { episodes, frames } => format!("planned {episodes} {frames}"),
                CanonEvent::Episode {
                    source,
                    frames,
                    skipped,
                    ..
                } => format!("{} {frames} {skipped}", source.path),
                CanonEvent::Finalizing => "finalizing".into(),
            })
        })
        .unwrap();
        assert_eq!((s.episodes, s.computed, s.skipped, s.frames), (3, 3, 0, 36));
        assert_eq!(events.first().unwrap(), "planned 3 36");
        assert_eq!(events.last().unwrap(), "finalizing");
        assert_eq!(events.len(), 5);

        // Exactly the schema of schemas/canonical.json, in every data file and part.
        let mut params = shape.params();
        params.insert("Q".into(), *q);
        let present: Vec<&str> = if shape.colors {
            vec![COL_COLORS]
        } else {
            vec![]
        };
        let want = doc.arrow_schema(&params, &present).unwrap();
        let ds = Dataset::open(&out).unwrap();
        for f in ds.data_files().unwrap() {
            assert_eq!(parquet_schema(&f), want, "{f:?}");
        }
        let prov_hash = s.config_hash.clone();
        let part = PartKey::new(&eps[0].source.sha256, &prov_hash).unwrap();
        assert_eq!(
            parquet_schema(&part.path(&Cache::open(&out, None).unwrap())),
            want
        );
        let info = ds.info();
        let feat = info.features.get("neighbors").unwrap();
        assert_eq!(
            (feat.dtype.as_str(), feat.shape.clone()),
            ("uint16", vec![shape.n_points, *q])
        );
        assert_eq!(
            info.features.get("canonical.rotation").unwrap().shape,
            vec![9]
        );

        // Values: the ingest columns unchanged, the canon columns equal to a recomputation.
        let est = estimator_for(&cfg).unwrap();
        let src = Dataset::open(&input).unwrap();
        let (n, a) = (shape.n_points, shape.action.dim());
        let mut degenerate = 0u64;
        for e in 0..3 {
            let (bi, bo) = (src.read_episode(e).unwrap(), ds.read_episode(e).unwrap());
            assert_eq!(ds.episodes()[e].source, src.episodes()[e].source);
            for (k, field) in bi.schema().fields().iter().enumerate() {
                assert_eq!(bi.column(k), bo.column(k), "episode {e}: {}", field.name());
            }
            let f32s = |name: &str, dims: &[usize]| {
                flat_values::<Float32Type>(column(&bo, name, "t").unwrap(), name, dims, "t")
                    .unwrap()
                    .to_vec()
            };
            let pts = flat_values::<Float32Type>(
                column(&bi, "observation.points", "t").unwrap(),
                "p",
                &[n, 3],
                "t",
            )
            .unwrap();
            let st = flat_values::<Float32Type>(
                column(&bi, "observation.state", "t").unwrap(),
                "s",
                &[8],
                "t",
            )
            .unwrap();
            let ac =
                flat_values::<Float32Type>(column(&bi, "action", "t").unwrap(), "a", &[a], "t")
                    .unwrap();
            let (rot, tr, cp, cs, ca) = (
                f32s("canonical.rotation", &[9]),
                f32s("canonical.translation", &[3]),
                f32s("canonical.points", &[n, 3]),
                f32s("canonical.state", &[8]),
                f32s("canonical.action", &[a]),
            );
            let nb = flat_values::<UInt16Type>(
                column(&bo, "neighbors", "t").unwrap(),
                "n",
                &[n, *q],
                "t",
            )
            .unwrap();
            let fl = flat_values::<UInt8Type>(
                column(&bo, "canonical.flags", "t").unwrap(),
                "f",
                &[],
                "t",
            )
            .unwrap();
            for row in 0..bo.num_rows() {
                let cloud: Vec<[f32; 3]> = pts[row * n * 3..(row + 1) * n * 3]
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect();
                let f = est.estimate_one(&cloud).unwrap();
                let (r9, t3) = f.to_stored();
                assert_eq!(&rot[row * 9..row * 9 + 9], &r9);
                assert_eq!(&tr[row * 3..row * 3 + 3], &t3);
                let canon = canonical_points(&f, &cloud);
                assert_eq!(&cp[row * n * 3..(row + 1) * n * 3], canon.as_flattened());
                assert_eq!(
                    &cs[row * 8..row * 8 + 8],
                    &canonical_state(&f, &st[row * 8..row * 8 + 8]).unwrap()
                );
                assert_eq!(
                    ca[row * a..(row + 1) * a].to_vec(),
                    canonical_action(&f, shape.action, &ac[row * a..(row + 1) * a]).unwrap()
                );
                assert_eq!(
                    &nb[row * n * q..(row + 1) * n * q],
                    &knn(&canon, *q).unwrap()[..]
                );
                assert_eq!(fl[row], f.flags);
                degenerate += u64::from(f.flags & flags::DEGENERATE != 0);
            }
        }
        assert_eq!(s.degenerate_frames, degenerate);

        // meta/canon.json and the provenance text.
        let meta = read_canon_meta(&out).unwrap();
        assert_eq!(meta.estimator, est.name());
        assert_eq!((meta.group, meta.knn, meta.frames), (*group, *q, 36));
        assert_eq!(meta.pipeline, "pipeline text\n");
        assert_eq!(meta.config_hash, prov_hash);
        assert_eq!(
            meta.inputs[0].config_hash,
            src.canopy().unwrap().config_hash
        );
        let canopy_meta = ds.canopy().unwrap();
        assert_eq!(canopy_meta.stage, "canon");
        assert_eq!(canopy_meta.config_hash, prov_hash);
        // The key text holds the estimator as it describes itself.
        let key: toml::Value = toml::from_str(&canopy_meta.config).unwrap();
        assert_eq!(key["estimator"]["name"].as_str(), Some(est.name()));
        assert!(
            canopy_meta
                .config
                .contains(&src.canopy().unwrap().config_hash)
        );

        // A re-run skips every episode and gives the same rows.
        let before: Vec<_> = (0..3).map(|e| ds.read_episode(e).unwrap()).collect();
        let s2 = canonicalize_dataset(&input, &out, &cfg, "pipeline text\n", &opts, &mut |_| {})
            .unwrap();
        assert_eq!(
            (s2.computed, s2.skipped, s2.degenerate_frames),
            (0, 3, degenerate)
        );
        assert_eq!(s2.config_hash, prov_hash);
        let ds2 = Dataset::open(&out).unwrap();
        for (e, b) in before.iter().enumerate() {
            assert_eq!(&ds2.read_episode(e).unwrap(), b);
        }
        // Another knn is another config: recomputed, with the new shape.
        let cfg3 = CanonConfig {
            knn: 3,
            ..cfg.clone()
        };
        let s3 = canonicalize_datasets(&[&input], &out, &cfg3, "x", &opts, &mut |_| {}).unwrap();
        assert_eq!((s3.computed, s3.skipped), (3, 0));
        assert_ne!(s3.config_hash, prov_hash);
        let f = Dataset::open(&out).unwrap().data_files().unwrap();
        params.insert("Q".into(), 3);
        assert_eq!(
            parquet_schema(&f[0]),
            doc.arrow_schema(&params, &present).unwrap()
        );

        // A canonical dataset is not an input; nor is a config the stage cannot build.
        assert!(matches!(
            canonicalize_dataset(&out, &root.join("again"), &cfg, "", &opts, &mut |_| {}),
            Err(CanonError::Input { .. })
        ));
        let too_many = CanonConfig {
            knn: n + 1,
            ..cfg.clone()
        };
        assert!(matches!(
            canonicalize_dataset(&input, &root.join("bad"), &too_many, "", &opts, &mut |_| {}),
            Err(CanonError::Estimator {
                key: "canon.knn",
                ..
            })
        ));
        let vn = CanonConfig {
            estimator: Estimator::Vn,
            ..cfg.clone()
        };
        assert!(matches!(
            canonicalize_dataset(&input, &root.join("vn"), &vn, "", &opts, &mut |_| {}),
            Err(CanonError::Estimator { .. })
        ));
        std::fs::remove_dir_all(&root).unwrap();
    }
}

#[test]
fn thread_count_and_batch_size_do_not_change_the_rows() {
    let root = scratch("threads");
    let shape = IngestShape {
        n_points: 48,
        colors: false,
        action: ActionKind::Absolute,
    };
    let mut r = rng(30);
    let eps: Vec<EpisodeRecord> = (0..2)
        .map(|i| episode(&mut r, &shape, 17, &format!("ep{i}")))
        .collect();
    let input = root.join("clouds");
    clouds_dataset(&input, &shape, &eps);
    let cfg = CanonConfig::default();
    let rows = |threads: usize, batch: usize, dir: &str| {
        let out = root.join(dir);
        let opts = CanonOptions {
            threads,
            batch_frames: batch,
            ..CanonOptions::default()
        };
        canonicalize_dataset(&input, &out, &cfg, "", &opts, &mut |_| {}).unwrap();
        let ds = Dataset::open(&out).unwrap();
        (0..2)
            .map(|e| ds.read_episode(e).unwrap())
            .collect::<Vec<_>>()
    };
    let one = rows(1, 1, "one");
    assert_eq!(rows(3, 4, "three"), one);
    assert_eq!(rows(8, 100, "eight"), one);
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn episode_errors_name_the_frame() {
    use canopy::canon::episode::{EpisodeInput, EpisodeOptions, canonicalize_episode};
    let mut r = rng(31);
    let n = 16;
    let mut points: Vec<f32> = (0..5)
        .flat_map(|_| blob_cloud(&mut r, n))
        .flatten()
        .collect();
    let state: Vec<f32> = (0..5)
        .flat_map(|_| state_of_pose(&random_pose(&mut r), 0.01))
        .collect();
    let actions: Vec<f32> = (0..5)
        .flat_map(|_| absolute_action(&random_pose(&mut r), 0.02))
        .collect();
    points[3 * n * 3 + 4] = f32::NAN;
    let pca = PcaEstimator::default();
    let opts = EpisodeOptions {
        knn: 4,
        batch_frames: 2,
        threads: 1,
    };
    let input = EpisodeInput {
        name: "bag.mcap",
        n_points: n,
        action: ActionKind::Absolute,
        points: &points,
        state: &state,
        actions: &actions,
    };
    match canonicalize_episode(&pca, &input, &opts) {
        Err(CanonError::Estimate {
            episode,
            frame,
            source,
        }) => {
            assert_eq!((episode.as_str(), frame), ("bag.mcap", 3));
            assert!(matches!(source, EstimateError::NonFinite(1)), "{source}");
        }
        other => panic!("{other:?}"),
    }
    // A zero quaternion in frame 2's state.
    let mut fixed = points.clone();
    fixed[3 * n * 3 + 4] = 0.5;
    let mut bad_state = state.clone();
    bad_state[2 * 8 + 3..2 * 8 + 7].fill(0.0);
    let input = EpisodeInput {
        points: &fixed,
        state: &bad_state,
        ..input
    };
    assert!(matches!(
        canonicalize_episode(&pca, &input, &opts),
        Err(CanonError::Pose {
            frame: 2,
            column: "observation.state",
            ..
        })
    ));
    // Columns that disagree on the number of frames.
    let input = EpisodeInput {
        state: &state[..32],
        ..input
    };
    assert!(matches!(
        canonicalize_episode(&pca, &input, &opts),
        Err(CanonError::Input { .. })
    ));
}
