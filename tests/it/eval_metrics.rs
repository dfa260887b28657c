//! The evaluation metrics (issue 11, "Build" 1): hand-made poses with known errors (10 mm, 5°,
//! 2 mm gripper) for absolute and relative actions, invariance under a rigid motion of the whole
//! window, rows without truth dropped, the window / episode / overall means and the ratio.

use canopy::action::{
    ActionKind, EeState, absolute_action, relative_action, state_from_absolute, state_vector,
};
use canopy::eval::EvalError;
use canopy::eval::metrics::{Accumulator, ChunkErrors, chunk_errors, ratio, ratio_of};
use canopy::geometry::sample::{random_rotation, random_rotation_near_identity, random_se3};
use canopy::geometry::{
    Se3, Vec3, axis_angle_from_matrix, mat3_mul, matrix_from_axis_angle, norm, vec3_add, vec3_scale,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// f32 inputs (positions ~0.5 m, ulp 6e-8 m; 6D and axis-angle ulp ~6e-8) bound how exactly a
/// known error comes back. Measured over 200 random chunks (absolute, relative, each also under
/// a random SE(3)): position within 9.1e-5 mm, rotation within 4.2e-6 deg, gripper within
/// 4.1e-6 mm.
const TOL_MM: f64 = 2e-4;
const TOL_DEG: f64 = 1e-5;
const TOL_GRIP_MM: f64 = 1e-5;

fn unit(v: Vec3) -> Vec3 {
    vec3_scale(&v, 1.0 / norm(&v))
}

/// The observed state S_t and the true poses of the next 8 frames: a smooth random motion.
fn true_chunk(rng: &mut ChaCha8Rng) -> (EeState, Vec<EeState>) {
    let start = EeState {
        pose: Se3::new(random_rotation(rng), [0.52, -0.08, 0.21]),
        gripper: 0.08,
    };
    let mut poses = Vec::new();
    let mut cur = start;
    for k in 0..8 {
        let step = random_rotation_near_identity(rng, 0.02, 0.08);
        cur = EeState {
            pose: Se3::new(
                mat3_mul(&step, &cur.pose.rotation),
                vec3_add(&cur.pose.translation, &[0.011, 0.004 * k as f64, -0.007]),
            ),
            gripper: 0.08 - 0.006 * k as f64,
        };
        poses.push(cur);
    }
    (start, poses)
}

/// `s` moved by `mm` along a random direction, rotated by `deg` about a random axis (in its own
/// frame: the geodesic distance is exactly `deg`), gripper wider by `grip_mm`.
fn perturb(rng: &mut ChaCha8Rng, s: &EeState, mm: f64, deg: f64, grip_mm: f64) -> EeState {
    let dir = unit(random_rotation(rng)[0]);
    let axis = unit(random_rotation(rng)[1]);
    let r = matrix_from_axis_angle(&vec3_scale(&axis, deg.to_radians()));
    EeState {
        pose: Se3::new(
            mat3_mul(&s.pose.rotation, &r),
            vec3_add(&s.pose.translation, &vec3_scale(&dir, mm * 1e-3)),
        ),
        gripper: s.gripper + grip_mm * 1e-3,
    }
}

fn absolute_rows(poses: &[EeState]) -> Vec<Vec<f32>> {
    poses.iter().map(|p| absolute_action(p).to_vec()).collect()
}

/// ΔA_k = P_k · P_{k-1}^-1 with P_{-1} = S_t (`action::relative_action`).
fn relative_rows(start: &EeState, poses: &[EeState]) -> Vec<Vec<f32>> {
    let mut prev = *start;
    poses
        .iter()
        .map(|p| {
            let row = relative_action(&prev, p).to_vec();
            prev = *p;
            row
        })
        .collect()
}

fn assert_errors(e: &ChunkErrors, rows: usize, mm: f64, deg: f64, grip_mm: f64) {
    assert_eq!(e.rows(), rows);
    assert_eq!(e.rotation_deg.len(), rows);
    assert_eq!(e.gripper_mm.len(), rows);
    for k in 0..rows {
        let (p, r, g) = (e.position_mm[k], e.rotation_deg[k], e.gripper_mm[k]);
        assert!(
            (p - mm).abs() < TOL_MM,
            "row {k}: position {p} mm, want {mm}"
        );
        assert!(
            (r - deg).abs() < TOL_DEG,
            "row {k}: rotation {r} deg, want {deg}"
        );
        assert!(
            (g - grip_mm).abs() < TOL_GRIP_MM,
            "row {k}: gripper {g} mm, want {grip_mm}"
        );
    }
}

fn max_diff(a: &ChunkErrors, b: &ChunkErrors) -> [f64; 3] {
    let d = |x: &[f64], y: &[f64]| {
        assert_eq!(x.len(), y.len());
        x.iter()
            .zip(y)
            .map(|(u, v)| (u - v).abs())
            .fold(0.0, f64::max)
    };
    [
        d(&a.position_mm, &b.position_mm),
        d(&a.rotation_deg, &b.rotation_deg),
        d(&a.gripper_mm, &b.gripper_mm),
    ]
}

#[test]
fn absolute_actions_with_known_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..10 {
        let (start, truth) = true_chunk(&mut rng);
        let pred: Vec<EeState> = truth
            .iter()
            .map(|p| perturb(&mut rng, p, 10.0, 5.0, 2.0))
            .collect();
        let s = state_vector(&start);
        let mut pred_rows = absolute_rows(&pred);
        let e = chunk_errors(ActionKind::Absolute, &s, &pred_rows, &absolute_rows(&truth)).unwrap();
        assert_errors(&e, 8, 10.0, 5.0, 2.0);
        // A network's 6D is not orthonormal: scaled halves and a skewed second half decode (by
        // Gram–Schmidt) to the same rotation, so the errors stay.
        for row in &mut pred_rows {
            for j in 0..3 {
                let first = row[3 + j];
                row[3 + j] = 1.7 * first;
                row[6 + j] = 0.6 * row[6 + j] + 0.3 * first;
            }
        }
        let skewed =
            chunk_errors(ActionKind::Absolute, &s, &pred_rows, &absolute_rows(&truth)).unwrap();
        assert_errors(&skewed, 8, 10.0, 5.0, 2.0);
        // Errors of zero on the truth itself.
        let zero = chunk_errors(
            ActionKind::Absolute,
            &s,
            &absolute_rows(&truth),
            &absolute_rows(&truth),
        )
        .unwrap();
        assert_errors(&zero, 8, 0.0, 0.0, 0.0);
    }
}

#[test]
fn relative_actions_score_the_poses_they_compose_to() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for _ in 0..10 {
        let (start, truth) = true_chunk(&mut rng);
        // Each predicted pose off its true pose by 10 mm, 5°, 2 mm; the predicted deltas chain
        // from S_t through the predicted poses, so their errors do not accumulate.
        let pred: Vec<EeState> = truth
            .iter()
            .map(|p| perturb(&mut rng, p, 10.0, 5.0, 2.0))
            .collect();
        let s = state_vector(&start);
        let rel = chunk_errors(
            ActionKind::Relative,
            &s,
            &relative_rows(&start, &pred),
            &relative_rows(&start, &truth),
        )
        .unwrap();
        assert_errors(&rel, 8, 10.0, 5.0, 2.0);
        // The same numbers as the absolute actions of the same poses.
        let abs = chunk_errors(
            ActionKind::Absolute,
            &s,
            &absolute_rows(&pred),
            &absolute_rows(&truth),
        )
        .unwrap();
        let [dp, dr, dg] = max_diff(&rel, &abs);
        assert!(
            dp < TOL_MM && dr < TOL_DEG && dg < TOL_GRIP_MM,
            "{dp} {dr} {dg}"
        );
    }
    // A delta's error carries to every later pose (the chain), where an absolute row's stays
    // in its row: the first delta 10 mm off along x, every later delta true.
    let (start, truth) = true_chunk(&mut rng);
    let s = state_vector(&start);
    let t_rows = relative_rows(&start, &truth);
    let mut p_rows = t_rows.clone();
    p_rows[0][0] += 0.010;
    let e = chunk_errors(ActionKind::Relative, &s, &p_rows, &t_rows).unwrap();
    assert_errors(&e, 8, 10.0, 0.0, 0.0);
    let mut a_rows = absolute_rows(&truth);
    a_rows[0][0] += 0.010;
    let e = chunk_errors(ActionKind::Absolute, &s, &a_rows, &absolute_rows(&truth)).unwrap();
    assert!((e.position_mm[0] - 10.0).abs() < TOL_MM);
    assert!(e.position_mm[1..].iter().all(|&p| p < TOL_MM), "{e:?}");
}

/// G · A for an absolute row.
fn move_absolute(g: &Se3, row: &[f32]) -> Vec<f32> {
    let a: [f64; 10] = std::array::from_fn(|i| f64::from(row[i]));
    let s = state_from_absolute(&a).unwrap();
    absolute_action(&EeState {
        pose: g.compose(&s.pose),
        gripper: s.gripper,
    })
    .to_vec()
}

/// G · ΔA · G⁻¹ for a relative row.
fn move_relative(g: &Se3, row: &[f32]) -> Vec<f32> {
    let v: [f64; 7] = std::array::from_fn(|i| f64::from(row[i]));
    let d = Se3::new(
        matrix_from_axis_angle(&[v[3], v[4], v[5]]),
        [v[0], v[1], v[2]],
    );
    let m = g.compose(&d).compose(&g.inverse());
    let w = axis_angle_from_matrix(&m.rotation);
    let t = m.translation;
    [t[0], t[1], t[2], w[0], w[1], w[2], v[6]]
        .map(|x| x as f32)
        .to_vec()
}

#[test]
fn metrics_do_not_move_under_a_rigid_transform() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for _ in 0..10 {
        let (start, truth) = true_chunk(&mut rng);
        let pred: Vec<EeState> = truth
            .iter()
            .map(|p| perturb(&mut rng, p, 10.0, 5.0, 2.0))
            .collect();
        let g = random_se3(&mut rng, 0.5);
        let s = state_vector(&start);
        let moved_start = EeState {
            pose: g.compose(&start.pose),
            gripper: start.gripper,
        };
        let gs = state_vector(&moved_start);
        for kind in [ActionKind::Absolute, ActionKind::Relative] {
            let (p_rows, t_rows) = match kind {
                ActionKind::Absolute => (absolute_rows(&pred), absolute_rows(&truth)),
                ActionKind::Relative => {
                    (relative_rows(&start, &pred), relative_rows(&start, &truth))
                }
            };
            let mv = |rows: &[Vec<f32>]| -> Vec<Vec<f32>> {
                rows.iter()
                    .map(|r| match kind {
                        ActionKind::Absolute => move_absolute(&g, r),
                        ActionKind::Relative => move_relative(&g, r),
                    })
                    .collect()
            };
            let plain = chunk_errors(kind, &s, &p_rows, &t_rows).unwrap();
            let moved = chunk_errors(kind, &gs, &mv(&p_rows), &mv(&t_rows)).unwrap();
            assert_errors(&moved, 8, 10.0, 5.0, 2.0);
            let [dp, dr, dg] = max_diff(&plain, &moved);
            assert!(
                dp < TOL_MM && dr < TOL_DEG && dg < TOL_GRIP_MM,
                "{kind:?}: {dp} {dr} {dg}"
            );
        }
    }
}

#[test]
fn rows_without_truth_are_dropped() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (start, truth) = true_chunk(&mut rng);
    let pred: Vec<EeState> = truth
        .iter()
        .enumerate()
        .map(|(k, p)| perturb(&mut rng, p, 1.0 + k as f64, 0.5 * k as f64, 0.25 * k as f64))
        .collect();
    let s = state_vector(&start);
    for (kind, p_rows, t_rows) in [
        (
            ActionKind::Absolute,
            absolute_rows(&pred),
            absolute_rows(&truth),
        ),
        (
            ActionKind::Relative,
            relative_rows(&start, &pred),
            relative_rows(&start, &truth),
        ),
    ] {
        let full = chunk_errors(kind, &s, &p_rows, &t_rows).unwrap();
        let cut = chunk_errors(kind, &s, &p_rows, &t_rows[..5]).unwrap();
        assert_eq!(cut.rows(), 5);
        assert_eq!(cut.position_mm, full.position_mm[..5]);
        assert_eq!(cut.rotation_deg, full.rotation_deg[..5]);
        assert_eq!(cut.gripper_mm, full.gripper_mm[..5]);
        for k in 0..5 {
            assert!((cut.position_mm[k] - (1.0 + k as f64)).abs() < TOL_MM);
            assert!((cut.rotation_deg[k] - 0.5 * k as f64).abs() < TOL_DEG);
            assert!((cut.gripper_mm[k] - 0.25 * k as f64).abs() < TOL_GRIP_MM);
        }
        // The window's mean is over its 5 scored rows: position (1 + ... + 5) / 5 = 3 mm.
        let [mp, mr, mg] = cut.means().unwrap();
        assert!((mp - 3.0).abs() < TOL_MM && (mr - 1.0).abs() < TOL_DEG);
        assert!((mg - 0.5).abs() < TOL_GRIP_MM);
        let none = chunk_errors(kind, &s, &p_rows, &[]).unwrap();
        assert_eq!(none.rows(), 0);
        assert_eq!(none.means(), None);
    }
}

fn window(position: f64, rotation: f64, gripper: f64) -> ChunkErrors {
    // Two rows around the wanted mean.
    ChunkErrors {
        position_mm: vec![position - 1.0, position + 1.0],
        rotation_deg: vec![rotation * 0.5, rotation * 1.5],
        gripper_mm: vec![gripper, gripper],
    }
}

#[test]
fn summaries_average_windows_per_episode_and_overall() {
    let mut a = Accumulator::default();
    a.add(&window(10.0, 5.0, 2.0));
    a.add(&window(20.0, 7.0, 4.0));
    a.add_flagged();
    a.add(&ChunkErrors::default()); // no rows: not a window
    let mut b = Accumulator::default();
    b.add(&window(40.0, 12.0, 0.0));
    let sa = a.summary();
    assert_eq!((sa.windows, sa.flagged), (2, 1));
    assert_eq!(sa.position_error_mm, Some(15.0));
    assert_eq!(sa.rotation_error_deg, Some(6.0));
    assert_eq!(sa.gripper_error_mm, Some(3.0));
    // Overall = mean over all windows (not over episodes): (10 + 20 + 40) / 3.
    let mut overall = Accumulator::default();
    overall.merge(&a);
    overall.merge(&b);
    let so = overall.summary();
    assert_eq!((so.windows, so.flagged), (3, 1));
    assert!((so.position_error_mm.unwrap() - 70.0 / 3.0).abs() < 1e-12);
    assert!((so.rotation_error_deg.unwrap() - 8.0).abs() < 1e-12);
    assert!((so.gripper_error_mm.unwrap() - 2.0).abs() < 1e-12);

    let empty = Accumulator::default().summary();
    assert_eq!(empty.windows, 0);
    assert_eq!(empty.position_error_mm, None);
    let json = serde_json::to_value(sa).unwrap();
    assert_eq!(
        json,
        serde_json::json!({
            "position_error_mm": 15.0, "rotation_error_deg": 6.0, "gripper_error_mm": 3.0,
            "windows": 2, "flagged": 1,
        })
    );
    let back: canopy::eval::metrics::Summary = serde_json::from_value(json).unwrap();
    assert_eq!(back, sa);

    // Ratio: transformed / untransformed per metric; undefined below 1e-9 or without windows.
    let r = ratio(&so, &sa);
    assert!((r.position_error_mm.unwrap() - 70.0 / 45.0).abs() < 1e-12);
    assert!((r.rotation_error_deg.unwrap() - 8.0 / 6.0).abs() < 1e-12);
    assert!((r.gripper_error_mm.unwrap() - 2.0 / 3.0).abs() < 1e-12);
    assert_eq!(ratio(&sa, &b.summary()).gripper_error_mm, None); // denominator 0
    assert_eq!(ratio(&sa, &empty).position_error_mm, None);
    assert_eq!(ratio_of(Some(1.0), Some(1e-10)), None);
    assert_eq!(ratio_of(Some(2e-9), Some(1e-9)), Some(2.0));
    assert_eq!(
        serde_json::to_value(ratio(&sa, &empty)).unwrap(),
        serde_json::json!({"position_error_mm": null, "rotation_error_deg": null, "gripper_error_mm": null})
    );
}

#[test]
fn bad_rows_are_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let (start, truth) = true_chunk(&mut rng);
    let s = state_vector(&start);
    let rows = absolute_rows(&truth);
    let short = vec![vec![0.0f32; 7]];
    assert!(matches!(
        chunk_errors(ActionKind::Absolute, &s, &short, &rows),
        Err(EvalError::RowLength {
            what: "predicted action",
            row: 0,
            got: 7,
            expected: 10,
            ..
        })
    ));
    let mut nan = rows.clone();
    nan[3][1] = f32::NAN;
    assert!(matches!(
        chunk_errors(ActionKind::Absolute, &s, &rows, &nan),
        Err(EvalError::NonFinite {
            what: "true action",
            row: 3
        })
    ));
    let mut degenerate = rows.clone();
    degenerate[2][3..9].copy_from_slice(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]);
    assert!(matches!(
        chunk_errors(ActionKind::Absolute, &s, &degenerate, &rows),
        Err(EvalError::Pose {
            what: "predicted action",
            row: 2,
            ..
        })
    ));
    let mut zero_q = s;
    zero_q[3..7].copy_from_slice(&[0.0; 4]);
    assert!(matches!(
        chunk_errors(ActionKind::Relative, &zero_q, &[], &[]),
        Err(EvalError::Pose {
            what: "observed state",
            ..
        })
    ));
}
