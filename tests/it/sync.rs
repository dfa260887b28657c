//! Integration tests: the tick rule, as-of joins and pose interpolation (`canopy::sync`), the TF
//! buffer (`canopy::tf`) and state / action vectors (`canopy::action`). Random cases come from a
//! seeded ChaCha8Rng.

use canopy::action::*;
use canopy::geometry::sample::{random_se3, uniform};
use canopy::geometry::*;
use canopy::sync::*;
use canopy::tf::{TfBuffer, TfError};
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

const MS: i64 = 1_000_000;
/// A realistic ROS epoch stamp (2023-11), so offsets are tested away from 0.
const BASE: i64 = 1_700_000_000_123_456_789;

/// A checked tick rate.
fn hz(rate: f64) -> TickRate {
    TickRate::new(rate).unwrap()
}

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// (tick, frame index) pairs of a plan.
fn picks(plan: &TickPlan) -> Vec<(u64, usize)> {
    plan.frames.iter().map(|f| (f.tick, f.frame)).collect()
}

fn se3_diff(a: &Se3, b: &Se3) -> f64 {
    mat3_max_abs_diff(&a.rotation, &b.rotation)
        .max(vec3_max_abs_diff(&a.translation, &b.translation))
}

// ---------------------------------------------------------------------------------------------
// Tick rule

/// A 15 Hz camera on 10 Hz ticks: tick k takes frame floor(1.5 k), the newest with
/// i / 15 <= k / 10; frames 3, 6, ... sit exactly on a tick and belong to it.
#[test]
fn camera_15hz_into_10hz_ticks() {
    let stamps: Vec<i64> = (0..31)
        .map(|i| BASE + (i as f64 * 1e9 / 15.0).round() as i64)
        .collect();
    assert_eq!(stamps[3] - BASE, 200 * MS); // exactly on t_2
    let plan = assign_ticks(&stamps, hz(10.0));
    assert_eq!(plan.t0_ns, BASE);
    assert_eq!(
        picks(&plan)[..7],
        [(0, 0), (1, 1), (2, 3), (3, 4), (4, 6), (5, 7), (6, 9)]
    );
    // 31 frames span 2 s: ticks 0..=20, every one filled.
    assert_eq!(plan.frames.len(), 21);
    for f in &plan.frames {
        assert_eq!(f.frame as u64, f.tick * 3 / 2);
        assert_eq!(f.stamp_ns, stamps[f.frame]);
    }
    assert_eq!(plan.empty_ticks, 0);
    assert_eq!(plan.superseded_frames, 31 - 21);
    assert_eq!(tick_timestamp_s(7, 10.0), 0.7);
}

/// Jitter around the window edges: (t_k - 100 ms, t_k] is half-open on the left.
#[test]
fn window_edges_are_half_open() {
    let stamps = [
        BASE,                // 0: tick 0 (t_0 itself)
        BASE + 1,            // 1: tick 1 (just after t_0)
        BASE + 100 * MS - 1, // 2: tick 1, newest in (0, 100] ms -> supersedes 1
        BASE + 100 * MS,     // 3: exactly t_1 -> tick 1, supersedes 2
        BASE + 100 * MS + 1, // 4: tick 2
        BASE + 200 * MS - 1, // 5: tick 2, supersedes 4
        BASE + 200 * MS + 1, // 6: tick 3
    ];
    let plan = assign_ticks(&stamps, hz(10.0));
    assert_eq!(picks(&plan), [(0, 0), (1, 3), (2, 5), (3, 6)]);
    assert_eq!(plan.superseded_frames, 3);
    assert_eq!(plan.empty_ticks, 0);
}

#[test]
fn gaps_are_counted_not_filled() {
    let stamps = [BASE, BASE + 100 * MS, BASE + 400 * MS, BASE + 450 * MS];
    let plan = assign_ticks(&stamps, hz(10.0));
    // 450 ms lies in (400, 500]: tick 5. Ticks 2 and 3 are empty.
    assert_eq!(picks(&plan), [(0, 0), (1, 1), (4, 2), (5, 3)]);
    assert_eq!(plan.empty_ticks, 2);
    assert_eq!(plan.superseded_frames, 0);
}

#[test]
fn duplicates_go_to_the_later_message() {
    let stamps = [BASE, BASE + 50 * MS, BASE + 50 * MS, BASE, BASE + 150 * MS];
    let plan = assign_ticks(&stamps, hz(10.0));
    assert_eq!(picks(&plan), [(0, 3), (1, 2), (2, 4)]);
    assert_eq!(plan.superseded_frames, 2);
}

#[test]
fn unsorted_input_gives_the_same_picks() {
    let sorted: Vec<i64> = (0..200)
        .map(|i| BASE + (i as f64 * 1e9 / 30.0).round() as i64 + (i % 7) * MS / 3)
        .collect();
    let want = assign_ticks(&sorted, hz(10.0));
    let mut r = rng(1);
    for _ in 0..20 {
        let mut order: Vec<usize> = (0..sorted.len()).collect();
        order.shuffle(&mut r);
        let shuffled: Vec<i64> = order.iter().map(|&i| sorted[i]).collect();
        let got = assign_ticks(&shuffled, hz(10.0));
        assert_eq!(got.t0_ns, BASE); // the earliest stamp, not the first message
        assert_eq!(got.empty_ticks, want.empty_ticks);
        assert_eq!(got.superseded_frames, want.superseded_frames);
        assert_eq!(got.frames.len(), want.frames.len());
        for (g, w) in got.frames.iter().zip(&want.frames) {
            assert_eq!((g.tick, g.stamp_ns), (w.tick, w.stamp_ns));
            assert_eq!(order[g.frame], w.frame);
        }
    }
}

/// Brute force over the definition: tick k's window is (t_{k-1}, t_k] with
/// t_k - t_0 = k * 1e9 / rate rounded half up, in exact integer arithmetic for integer rates.
#[test]
fn tick_rule_matches_brute_force() {
    let mut r = rng(2);
    for case in 0..300 {
        let rate: i64 = [10, 15, 30, 7, 1024, 3][case % 6];
        let n = r.random_range(1..60usize);
        let span = r.random_range(1..3000i64) * MS;
        // Stamps clustered on tick edges half the time, so edge cases are common.
        let stamps: Vec<i64> = (0..n)
            .map(|_| {
                if r.random_range(0..2u8) == 0 {
                    BASE + r.random_range(0..=span)
                } else {
                    let k = r.random_range(0..(span * rate / 1_000_000_000 + 2));
                    BASE + (2 * k * 1_000_000_000 + rate) / (2 * rate) + r.random_range(-2..=2i64)
                }
            })
            .collect();
        let plan = assign_ticks(&stamps, hz(rate as f64));
        let t0 = *stamps.iter().min().unwrap();
        let edge = |k: i64| t0 + (2 * k * 1_000_000_000 + rate) / (2 * rate);
        let last_tick = (0..)
            .find(|&k| edge(k) >= *stamps.iter().max().unwrap())
            .unwrap();
        let mut want = Vec::new();
        for k in 0..=last_tick {
            let lo = if k == 0 { i64::MIN } else { edge(k - 1) };
            // Newest stamp in the window, ties to the later message.
            let best = (0..n)
                .filter(|&i| stamps[i] > lo && stamps[i] <= edge(k))
                .max_by_key(|&i| (stamps[i], i));
            if let Some(i) = best {
                want.push((k as u64, i));
            }
        }
        assert_eq!(picks(&plan), want, "rate {rate}, stamps {stamps:?}");
        assert_eq!(plan.empty_ticks, last_tick as u64 + 1 - want.len() as u64);
        assert_eq!(plan.superseded_frames, (n - want.len()) as u64);
        assert_eq!(
            tick_offset_ns(last_tick as u64, rate as f64),
            (edge(last_tick) - t0) as i128
        );
    }
}

/// A bad rate is an error where the rate is read, never a plan that keeps nothing.
#[test]
fn empty_input_and_bad_rates() {
    assert_eq!(assign_ticks(&[], hz(10.0)), TickPlan::default());
    for rate in [0.0, -10.0, f64::NAN, f64::INFINITY, 2e9] {
        let e = TickRate::new(rate).unwrap_err();
        assert!(matches!(e, SyncError::BadRate { .. }));
        assert!(e.to_string().contains("rate_hz"), "{e}");
    }
    assert_eq!(TickRate::new(1e9).unwrap().hz(), 1e9);
    // Extreme stamps neither overflow nor panic.
    let plan = assign_ticks(&[i64::MIN, 0, i64::MAX], hz(10.0));
    assert_eq!(plan.frames.len(), 3);
    assert_eq!(plan.frames[0].tick, 0);
    assert_eq!(plan.frames[1].tick, 92_233_720_369); // ceil(2^63 ns / 100 ms)
}

// ---------------------------------------------------------------------------------------------
// As-of

#[test]
fn as_of_takes_the_newest_sample_within_max_age() {
    // Unsorted, with a re-published stamp: the last value given for 200 ms wins.
    let track = Track::new(vec![
        (BASE + 200 * MS, 2.0),
        (BASE + 100 * MS, 1.0),
        (BASE + 200 * MS, 2.5),
        (BASE + 300 * MS, 3.0),
    ]);
    assert_eq!(track.len(), 3);
    let max = 50 * MS;
    assert_eq!(track.as_of(BASE + 200 * MS, max), Ok(2.5)); // exact stamp
    assert_eq!(track.as_of(BASE + 250 * MS, max), Ok(2.5)); // age == max: kept
    assert_eq!(
        track.as_of(BASE + 250 * MS + 1, max),
        Err(Miss::Stale { age_ns: max + 1 })
    );
    assert_eq!(track.as_of(BASE + 299 * MS, 100 * MS), Ok(2.5)); // never looks ahead
    assert_eq!(track.as_of(BASE + 100 * MS - 1, max), Err(Miss::NoSample));
    assert_eq!(
        Track::<f64>::new(vec![]).as_of(BASE, max),
        Err(Miss::NoSample)
    );
    assert_eq!(
        track.as_of(BASE + 10_300 * MS, max),
        Err(Miss::Stale {
            age_ns: 10_000 * MS
        })
    );
    // Extreme times saturate the age instead of overflowing.
    let far = Track::new(vec![(i64::MIN, 0u8)]);
    assert_eq!(
        far.as_of(i64::MAX, i64::MAX - 1),
        Err(Miss::Stale { age_ns: i64::MAX })
    );
}

#[test]
fn insert_keeps_order_and_replaces_equal_stamps() {
    let mut track = Track::new(vec![]);
    for (s, v) in [(30, 'c'), (10, 'a'), (20, 'b'), (40, 'd'), (20, 'B')] {
        track.insert(s, v);
    }
    assert_eq!(
        track.samples(),
        &[(10, 'a'), (20, 'B'), (30, 'c'), (40, 'd')]
    );
    let (before, after) = track.bracket(25);
    assert_eq!((before, after), (Some(&(20, 'B')), Some(&(30, 'c'))));
}

// ---------------------------------------------------------------------------------------------
// Pose interpolation

/// p(t) = p0 + v t, R(t) = rotation by w t about a fixed axis: lerp + slerp reproduce it exactly
/// between any two samples.
fn linear_pose(t_ns: i64) -> Se3 {
    let s = (t_ns - BASE) as f64 * 1e-9;
    let axis = [1.0 / 3.0, -2.0 / 3.0, 2.0 / 3.0];
    let w = 1.3; // rad/s: samples up to 0.2 s apart turn < pi
    Se3::new(
        matrix_from_axis_angle(&vec3_scale(&axis, 0.4 + w * s)),
        [0.1 + 0.5 * s, -0.2 + 0.25 * s, 0.3 - 1.5 * s],
    )
}

fn linear_track(stamps_ms: &[i64]) -> PoseTrack {
    Track::new(
        stamps_ms
            .iter()
            .map(|&m| (BASE + m * MS, linear_pose(BASE + m * MS)))
            .collect(),
    )
}

#[test]
fn interpolation_is_exact_for_linear_motion() {
    let track = linear_track(&[0, 100, 250, 300]);
    let params = SyncParams::from_ms(10.0, 150.0, true);
    assert_eq!(params.max_age_ns, 150 * MS);
    let mut worst = 0.0_f64;
    for t_ms in 1..300 {
        let t = BASE + t_ms * MS + 12_345;
        let got = pose_at(&track, t, &params).unwrap();
        worst = worst.max(se3_diff(&got, &linear_pose(t)));
        // As-of is the sample before, and differs.
        let held = pose_at(&track, t, &SyncParams::from_ms(10.0, 150.0, false)).unwrap();
        assert_eq!(held, track.as_of(t, 150 * MS).unwrap());
    }
    assert!(worst < 1e-14, "worst {worst:e}");
}

#[test]
fn interpolation_endpoints_and_fallbacks() {
    let track = linear_track(&[0, 100, 400]);
    let on = SyncParams::from_ms(10.0, 100.0, true);
    // A sample exactly at t is returned unchanged (bitwise).
    for m in [0, 100, 400] {
        let t = BASE + m * MS;
        assert_eq!(pose_at(&track, t, &on), Ok(linear_pose(t)));
    }
    // 1 ns after a sample: interpolated, next to it.
    let t = BASE + 1;
    let near = pose_at(&track, t, &on).unwrap();
    assert!(se3_diff(&near, &linear_pose(BASE)) < 1e-8);
    assert!(se3_diff(&near, &linear_pose(t)) < 1e-15);
    // 150 ms: s0 = 100 (age 50) but s1 = 400 is 250 ms ahead: as-of, the 100 ms sample.
    let t = BASE + 150 * MS;
    assert_eq!(pose_at(&track, t, &on), Ok(linear_pose(BASE + 100 * MS)));
    // 250 ms: s0 is 150 ms old: stale, even though s1 exists.
    let t = BASE + 250 * MS;
    assert_eq!(
        pose_at(&track, t, &on),
        Err(Miss::Stale { age_ns: 150 * MS })
    );
    // After the last sample: as-of (never extrapolated).
    let t = BASE + 450 * MS;
    assert_eq!(pose_at(&track, t, &on), Ok(linear_pose(BASE + 400 * MS)));
    // Before the first: nothing.
    assert_eq!(pose_at(&track, BASE - 1, &on), Err(Miss::NoSample));
    // Flag off: the as-of sample, even where both neighbours are close.
    let off = SyncParams::from_ms(10.0, 100.0, false);
    let t = BASE + 50 * MS;
    assert_eq!(pose_at(&track, t, &off), Ok(linear_pose(BASE)));
    assert!(se3_diff(&pose_at(&track, t, &on).unwrap(), &linear_pose(t)) < 1e-14);
}

// ---------------------------------------------------------------------------------------------
// Drop counts

#[test]
fn drop_counts_and_reason_names() {
    let max = 100 * MS;
    assert_eq!(miss_reason("ee pose", &Miss::NoSample, max), "no ee pose");
    assert_eq!(
        miss_reason("gripper", &Miss::Stale { age_ns: 1 }, max),
        "stale gripper (>100 ms)"
    );
    assert_eq!(
        miss_reason("tf", &Miss::Stale { age_ns: 1 }, 12_500_000),
        "stale tf (>12.5 ms)"
    );
    let mut a = DropCounts::new();
    a.add("no ee pose");
    a.add("no ee pose");
    a.add(REASON_LAST_FRAME);
    let mut b = DropCounts::new();
    b.add_n("no ee pose", 3);
    b.add("stale gripper (>100 ms)");
    a.merge(&b);
    assert_eq!(a.total(), 7);
    assert_eq!(a.get("no ee pose"), 5);
    assert_eq!(a.get("never"), 0);
    let listed: Vec<(&str, u64)> = a.iter().collect();
    assert_eq!(
        listed,
        [
            (REASON_LAST_FRAME, 1),
            ("no ee pose", 5),
            ("stale gripper (>100 ms)", 1)
        ]
    );
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        r#"{"last frame (no next state)":1,"no ee pose":5,"stale gripper (>100 ms)":1}"#
    );
}

// ---------------------------------------------------------------------------------------------
// TF buffer

/// 4x4 product by hand, independent of `Se3::compose`.
fn mul4(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            c[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn mat4_diff(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> f64 {
    (0..16)
        .map(|i| (a[i / 4][i % 4] - b[i / 4][i % 4]).abs())
        .fold(0.0, f64::max)
}

/// base --(dynamic, /tf)--> ee --(static)--> camera --(static)--> optical.
fn arm_buffer() -> (TfBuffer, Se3, Se3) {
    let mut r = rng(3);
    let ee_cam = random_se3(&mut r, 0.2);
    let cam_opt = Se3::new(
        // REP-103 camera_link -> optical: z forward, x right, y down.
        [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]],
        [0.0, 0.01, 0.0],
    );
    let mut tf = TfBuffer::new();
    tf.add("ee", "camera", 0, ee_cam, true);
    tf.add("/camera", "optical", 0, cam_opt, true); // leading '/' stripped
    for m in [0, 100, 200, 300] {
        tf.add(
            "base",
            "ee",
            BASE + m * MS,
            linear_pose(BASE + m * MS),
            false,
        );
    }
    (tf, ee_cam, cam_opt)
}

#[test]
fn tf_chain_is_the_product_of_its_edges() {
    let (tf, ee_cam, cam_opt) = arm_buffer();
    assert_eq!(tf.len(), 3);
    assert_eq!(tf.parent_of("optical"), Some("camera"));
    assert_eq!(tf.is_static("ee"), Some(false));
    assert_eq!(tf.is_static("camera"), Some(true));
    assert_eq!(tf.is_static("base"), None);
    let max = 100 * MS;
    for t in [BASE, BASE + 37 * MS, BASE + 150 * MS + 7, BASE + 300 * MS] {
        let want = mul4(
            &mul4(&linear_pose(t).to_matrix4(), &ee_cam.to_matrix4()),
            &cam_opt.to_matrix4(),
        );
        let got = tf.lookup("base", "/optical", t, max).unwrap();
        assert!(mat4_diff(&got.to_matrix4(), &want) < 1e-14);
        // Inverse lookup: the target below the source.
        let inv = tf.lookup("optical", "base", t, max).unwrap();
        assert!(se3_diff(&inv.compose(&got), &Se3::identity()) < 1e-14);
        // A middle pair: only the edges between them.
        let mid = tf.lookup("ee", "optical", t, max).unwrap();
        assert!(se3_diff(&mid, &ee_cam.compose(&cam_opt)) < 1e-15);
        let p = [0.3, -0.1, 1.2];
        let p_base = got.apply_point(&p);
        assert!(vec3_max_abs_diff(&inv.apply_point(&p_base), &p) < 1e-14);
    }
    assert_eq!(
        tf.lookup("camera", "/camera", BASE, max),
        Ok(Se3::identity())
    );
}

#[test]
fn tf_siblings_go_through_the_common_ancestor() {
    let mut r = rng(4);
    let (a, b, c) = (
        random_se3(&mut r, 1.0),
        random_se3(&mut r, 1.0),
        random_se3(&mut r, 1.0),
    );
    let mut tf = TfBuffer::new();
    tf.add("world", "base", 0, a, true);
    tf.add("base", "left", 0, b, true);
    tf.add("base", "right", BASE, c, false);
    let got = tf.lookup("left", "right", BASE, 0).unwrap();
    assert!(se3_diff(&got, &b.inverse().compose(&c)) < 1e-13);
    // Stale or missing edges above the common ancestor do not matter; on the path they do.
    let mut stale_above = tf.clone();
    stale_above.add("map", "world", BASE - 10_000 * MS, Se3::identity(), false);
    assert!(stale_above.lookup("left", "right", BASE, 0).is_ok());
    match tf.lookup("left", "right", BASE + 1, 0) {
        Err(TfError::Link {
            parent,
            child,
            miss: Miss::Stale { age_ns: 1 },
            ..
        }) => assert_eq!((parent.as_str(), child.as_str()), ("base", "right")),
        other => panic!("expected a stale link, got {other:?}"),
    }
    let err = tf.lookup("left", "right", BASE - 1, 0).unwrap_err();
    assert!(matches!(
        err,
        TfError::Link {
            miss: Miss::NoSample,
            ..
        }
    ));
    assert!(err.to_string().contains("base -> right"), "{err}");
}

#[test]
fn tf_errors_name_the_frames() {
    let (mut tf, _, _) = arm_buffer();
    let err = tf.lookup("base", "lidar", BASE, MS).unwrap_err();
    match &err {
        TfError::UnknownFrame { role, frame, .. } => {
            assert_eq!((*role, frame.as_str()), ("source", "lidar"))
        }
        other => panic!("{other:?}"),
    }
    assert!(
        err.to_string().contains("'lidar'")
            && err
                .to_string()
                .contains("known frames: base, camera, ee, optical")
    );
    assert!(matches!(
        tf.lookup("", "base", BASE, MS),
        Err(TfError::EmptyFrame { role: "target", .. })
    ));
    tf.add("odom", "wheel", 0, Se3::identity(), true);
    match tf.lookup("optical", "wheel", BASE, MS).unwrap_err() {
        TfError::NotConnected {
            target_root,
            source_root,
            ..
        } => assert_eq!(
            (target_root.as_str(), source_root.as_str()),
            ("base", "odom")
        ),
        other => panic!("{other:?}"),
    }
    // A cycle is an error, not a hang.
    let mut cyc = TfBuffer::new();
    cyc.add("a", "b", 0, Se3::identity(), true);
    cyc.add("b", "a", 0, Se3::identity(), true);
    cyc.add("a", "c", 0, Se3::identity(), true);
    assert!(matches!(
        cyc.lookup("c", "b", 0, 0),
        Err(TfError::Cycle { .. })
    ));
}

#[test]
fn tf_re_adds() {
    let mut tf = TfBuffer::new();
    let one = Se3::new(identity(), [1.0, 0.0, 0.0]);
    let two = Se3::new(identity(), [2.0, 0.0, 0.0]);
    tf.add("base", "cam", 0, one, true);
    tf.add("base", "cam", 5, two, true); // re-published static: newest wins
    assert_eq!(tf.lookup("base", "cam", -1000, 0), Ok(two));
    assert_eq!(tf.replaced_edges(), 0);
    tf.add("tool", "cam", 7, one, false); // re-parented: the old edge is forgotten
    assert_eq!(tf.replaced_edges(), 1);
    assert_eq!(tf.parent_of("cam"), Some("tool"));
    assert_eq!(tf.lookup("tool", "cam", 7, 0), Ok(one));
    assert!(matches!(
        tf.lookup("base", "cam", 7, 0),
        Err(TfError::NotConnected { .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Actions

fn random_state(r: &mut ChaCha8Rng) -> EeState {
    EeState {
        pose: random_se3(r, 1.5),
        gripper: uniform(r, 0.0, 0.08),
    }
}

#[test]
fn relative_action_round_trip() {
    let mut r = rng(5);
    let mut worst = 0.0_f64;
    for _ in 0..10_000 {
        let (cur, next) = (random_state(&mut r), random_state(&mut r));
        let a = relative_action_f64(&cur, &next);
        let back = apply_relative(&cur, &a);
        worst = worst.max(se3_diff(&back.pose, &next.pose));
        assert_eq!(back.gripper, next.gripper);
        assert!(norm(&[a[3], a[4], a[5]]) <= PI + 1e-12);
        // Left-multiplied world-frame delta: translation p' - dR p, rotation R' R^T.
        let dr = mat3_mul(&next.pose.rotation, &mat3_transpose(&cur.pose.rotation));
        assert!(mat3_max_abs_diff(&matrix_from_axis_angle(&[a[3], a[4], a[5]]), &dr) < 1e-9);
        let f = relative_action(&cur, &next);
        for (x, y) in f.iter().zip(&a) {
            assert_eq!(*x, *y as f32);
        }
    }
    assert!(worst < 1e-9, "worst {worst:e}");
}

#[test]
fn relative_action_by_hand() {
    // At (1, 0, 0) facing +x; next at (0, 1, 0) turned 90 deg about z: a rotation about the
    // world origin, so dA has no translation.
    let cur = EeState {
        pose: Se3::new(identity(), [1.0, 0.0, 0.0]),
        gripper: 0.08,
    };
    let next = EeState {
        pose: Se3::new(rz(FRAC_PI_2), [0.0, 1.0, 0.0]),
        gripper: 0.02,
    };
    let a = relative_action_f64(&cur, &next);
    let want = [0.0, 0.0, 0.0, 0.0, 0.0, FRAC_PI_2, 0.02];
    for (x, y) in a.iter().zip(&want) {
        assert!((x - y).abs() < 1e-15, "{a:?}");
    }
    // Chained: A_t = dA_t A_{t-1} over a trajectory recovers every state.
    let mut r = rng(6);
    let traj: Vec<EeState> = (0..50).map(|_| random_state(&mut r)).collect();
    let mut s = traj[0];
    for w in traj.windows(2) {
        s = apply_relative(&s, &relative_action_f64(&w[0], &w[1]));
        assert!(se3_diff(&s.pose, &w[1].pose) < 1e-9);
    }
}

#[test]
fn absolute_action_decodes_back() {
    let mut r = rng(7);
    for _ in 0..10_000 {
        let s = random_state(&mut r);
        let a = absolute_action_f64(&s);
        assert_eq!(&a[3..9], &rot6d_from_matrix(&s.pose.rotation));
        let back = state_from_absolute(&a).unwrap();
        assert!(se3_diff(&back.pose, &s.pose) < 1e-14);
        assert_eq!(back.gripper, s.gripper);
        // The f32 column decodes to a rotation within f32 rounding.
        let f = absolute_action(&s).map(f64::from);
        let back32 = state_from_absolute(&f).unwrap();
        assert!(is_rotation(&back32.pose.rotation, 1e-14));
        assert!(mat3_max_abs_diff(&back32.pose.rotation, &s.pose.rotation) < 1e-6);
    }
    assert!(state_from_absolute(&[0.0; 10]).is_err());
}

#[test]
fn state_quaternion_sign_is_canonical() {
    let mut r = rng(8);
    for _ in 0..10_000 {
        let s = random_state(&mut r);
        let v = state_vector_f64(&s);
        assert!(v[6] >= 0.0);
        let q = Quat::new(v[3], v[4], v[5], v[6]);
        assert!((q.norm() - 1.0).abs() < 1e-15);
        let back = state_from_vector(&v).unwrap();
        assert!(se3_diff(&back.pose, &s.pose) < 1e-14);
        assert_eq!(state_vector(&s), v.map(|x| x as f32));
    }
    // Exact half turn about x: w = 0, so the first non-zero (x) is made positive.
    let s = EeState {
        pose: Se3::new(
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            [1.0, 2.0, 3.0],
        ),
        gripper: 0.04,
    };
    let v = state_vector(&s);
    assert_eq!(v, [1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 0.04]);
    // A quaternion read with w < 0 is stored with w > 0.
    let neg = Quat::new(-0.5, -0.5, -0.5, -0.5);
    let s = EeState {
        pose: Se3::from_quat_translation(&neg, [0.0; 3]),
        gripper: 0.0,
    };
    assert_eq!(&state_vector_f64(&s)[3..7], &[0.5, 0.5, 0.5, 0.5]);
    assert!(state_from_vector(&[0.0; 8]).is_err());
    assert_eq!(STATE_NAMES.len(), STATE_DIM);
}
