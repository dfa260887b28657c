//! Integration tests: cloud (deprojection, crop, exact FPS, pad policy, Open3D reference).

use std::path::PathBuf;

use canopy::cloud::{
    CameraPoints, CloudError, CropBox, CroppedCloud, Deprojector, Depth, DepthRange, Extrinsic,
    FpsConfig, FrameSampler, Intrinsics, PadPolicy, crop_and_sample, deproject,
    deproject_and_crop_into, fps, fps_reference, fps_reference_with_stats, fps_with_stats,
    pad_cyclic, sample_indices, transform_and_crop,
};
use canopy::geometry::dist2;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---------------------------------------------------------------------------------------------
// FPS: definition checks on hand-made clouds

/// An independent, slow statement of the definition: step k's pick is the unselected point with
/// the largest min distance to picks[..k], ties to the lowest index.
fn check_definition(points: &[[f32; 3]], picks: &[u32], start: usize) {
    assert_eq!(picks[0] as usize, start);
    let mut selected = vec![false; points.len()];
    selected[start] = true;
    for k in 1..picks.len() {
        let mut best = (-1.0f64, usize::MAX);
        for (j, &q) in points.iter().enumerate() {
            if selected[j] {
                continue;
            }
            let d = picks[..k]
                .iter()
                .map(|&s| dist2(&q, &points[s as usize]))
                .fold(f64::INFINITY, f64::min);
            if d > best.0 {
                best = (d, j);
            }
        }
        assert_eq!(picks[k] as usize, best.1, "step {k}");
        selected[best.1] = true;
    }
}

fn line(xs: &[f32]) -> Vec<[f32; 3]> {
    xs.iter().map(|&x| [x, 0.0, 0.0]).collect()
}

#[test]
fn fps_hand_example_ties_to_lowest_index() {
    // From 0: 10 is farthest (100); then 3 and 7 both have min distance 9: the lower index (2) wins.
    let pts = line(&[0.0, 2.0, 3.0, 7.0, 10.0]);
    assert_eq!(fps_reference(&pts, 3, 0).unwrap(), vec![0, 4, 2]);
    assert_eq!(fps(&pts, 3, 0).unwrap(), vec![0, 4, 2]);
    assert_eq!(fps(&pts, 5, 0).unwrap(), vec![0, 4, 2, 3, 1]);
    // Start index respected: from 10, 0 is farthest, then 3 (min 9 to 0? no: min(9, 49) = 9) vs
    // 7 (min(49, 9) = 9) tie -> index 2; then 2 (min(4, 1) = 1) vs 7 (min(16, 9) = 9) -> 3.
    assert_eq!(fps(&pts, 4, 4).unwrap(), vec![4, 0, 2, 3]);
    assert_eq!(fps_reference(&pts, 4, 4).unwrap(), vec![4, 0, 2, 3]);
}

#[test]
fn fps_distance_sums_x_then_y_then_z() {
    // A = (a, b, c) and B = (c, b, a) are equally far from the origin in reals; in f64 the sum
    // ((a^2 + b^2) + c^2) is one ulp below ((c^2 + b^2) + a^2), so the fixed x, y, z order makes B
    // the farther point, while the z, y, x order would make A farther.
    let (a, b, c) = (0.104632996f32, 1.7225251f32, 1.5416225f32);
    let (fa, fb, fc) = (f64::from(a), f64::from(b), f64::from(c));
    assert!((fa * fa + fb * fb) + fc * fc < (fc * fc + fb * fb) + fa * fa);
    let pts = [[0.0, 0.0, 0.0], [a, b, c], [c, b, a]];
    assert_eq!(dist2(&pts[1], &pts[0]), (fa * fa + fb * fb) + fc * fc);
    assert_eq!(fps_reference(&pts, 2, 0).unwrap(), vec![0, 2]);
    assert_eq!(fps(&pts, 2, 0).unwrap(), vec![0, 2]);
}

#[test]
fn fps_all_equal_points_pick_lowest_unselected() {
    let pts = vec![[0.25f32, -1.5, 2.0]; 7];
    for f in [fps, fps_reference] {
        assert_eq!(f(&pts, 7, 3).unwrap(), vec![3, 0, 1, 2, 4, 5, 6]);
        assert_eq!(f(&pts, 2, 0).unwrap(), vec![0, 1]);
    }
    // Large all-equal cloud: one unsplittable leaf in the fast version.
    let pts = vec![[1.0f32, 1.0, 1.0]; 1000];
    let want: Vec<u32> = std::iter::once(500)
        .chain((0..500).chain(501..1000))
        .collect();
    assert_eq!(fps(&pts, 1000, 500).unwrap(), want);
}

#[test]
fn fps_single_point_and_full_permutation() {
    assert_eq!(fps(&[[1.0, 2.0, 3.0]], 1, 0).unwrap(), vec![0]);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let pts: Vec<[f32; 3]> = (0..300).map(|_| random_point(&mut rng, 1.0)).collect();
    let picks = fps(&pts, 300, 17).unwrap();
    let mut sorted = picks.clone();
    sorted.sort_unstable();
    assert_eq!(
        sorted,
        (0..300).collect::<Vec<u32>>(),
        "n = N picks every point once"
    );
    assert_eq!(picks, fps_reference(&pts, 300, 17).unwrap());
    check_definition(&pts, &picks, 17);
}

#[test]
fn fps_errors() {
    let pts = line(&[0.0, 1.0, 2.0]);
    for f in [fps, fps_reference] {
        assert_eq!(f(&pts, 0, 0), Err(CloudError::ZeroSamples));
        assert_eq!(
            f(&pts, 2, 3),
            Err(CloudError::StartOutOfRange { start: 3, len: 3 })
        );
        assert_eq!(
            f(&pts, 4, 0),
            Err(CloudError::TooFewPoints {
                valid: 3,
                needed: 4
            })
        );
        assert_eq!(f(&[], 1, 0), Err(CloudError::EmptyCloud));
        let bad = [[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0]];
        assert_eq!(f(&bad, 1, 0), Err(CloudError::NonFinitePoint { index: 1 }));
        let bad = [[0.0, f32::INFINITY, 0.0]];
        assert_eq!(f(&bad, 1, 0), Err(CloudError::NonFinitePoint { index: 0 }));
    }
}

// ---------------------------------------------------------------------------------------------
// FPS: fast == reference on thousands of random clouds

fn random_point(rng: &mut ChaCha8Rng, scale: f32) -> [f32; 3] {
    [0, 1, 2].map(|_| rng.random_range(-scale..scale))
}

/// Cloud families that stress the exactness: duplicates, exact ties, near ties, all-equal,
/// depth-like surfaces, mixed magnitudes.
fn random_cloud(rng: &mut ChaCha8Rng, len: usize, family: u32) -> Vec<[f32; 3]> {
    match family {
        // Uniform in a box.
        0 => (0..len).map(|_| random_point(rng, 2.0)).collect(),
        // Few distinct points, many duplicates.
        1 => {
            let k = rng.random_range(1..=8usize.max(len / 20));
            let base: Vec<[f32; 3]> = (0..k).map(|_| random_point(rng, 1.0)).collect();
            (0..len).map(|_| base[rng.random_range(0..k)]).collect()
        }
        // Integer grid scaled by 1/4 (exact in binary): massive exact distance ties, shuffled,
        // with some duplicates.
        2 => {
            let side = rng.random_range(2..=12i32);
            (0..len)
                .map(|_| [0, 1, 2].map(|_| rng.random_range(0..side) as f32 * 0.25))
                .collect()
        }
        // Regular full grid in row-major order (the tie pattern of an image).
        3 => {
            let side = ((len as f64).cbrt().ceil() as usize).max(1);
            (0..len)
                .map(|i| {
                    [
                        (i % side) as f32,
                        ((i / side) % side) as f32,
                        (i / (side * side)) as f32,
                    ]
                    .map(|c| c * 0.01)
                })
                .collect()
        }
        // All equal.
        4 => vec![random_point(rng, 3.0); len],
        // Near ties: a few centres plus last-bit perturbations.
        5 => {
            let centres: Vec<[f32; 3]> = (0..4).map(|_| random_point(rng, 1.0)).collect();
            (0..len)
                .map(|_| {
                    let c = centres[rng.random_range(0..centres.len())];
                    c.map(|v| {
                        let bits = v.to_bits() as i64 + rng.random_range(-3i64..=3);
                        f32::from_bits(bits as u32)
                    })
                })
                .collect()
        }
        // Depth-like: a small random depth image deprojected (surfaces, row-major order).
        6 => {
            let w = rng.random_range(1..=80u32);
            let h = (len as u32).div_ceil(w).max(1);
            let k = Intrinsics::new(w, h, 50.0, 50.0, w as f64 / 2.0, h as f64 / 2.0).unwrap();
            let plane = rng.random_range(500..3000u16);
            let depth: Vec<u16> = (0..w * h)
                .map(|i| {
                    let r = rng.random_range(0..10u32);
                    if r == 0 {
                        0
                    } else if r < 3 {
                        plane + (i % w) as u16
                    } else {
                        plane.saturating_add(rng.random_range(0..400))
                    }
                })
                .collect();
            let pts = deproject(
                &k,
                Depth::U16 {
                    data: &depth,
                    depth_scale: 1000.0,
                },
                DepthRange::new(0.0, 10.0).unwrap(),
            )
            .unwrap()
            .xyz;
            if pts.is_empty() {
                vec![[0.0, 0.0, 1.0]]
            } else {
                pts
            }
        }
        // Mixed magnitudes (tiny and large coordinates, subnormal-range differences).
        _ => (0..len)
            .map(|_| {
                let e = rng.random_range(-40i32..20);
                let s = 2f32.powi(e);
                random_point(rng, 1.0).map(|v| v * s)
            })
            .collect(),
    }
}

#[test]
fn fps_fast_equals_reference_on_random_clouds() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x05ee_df95);
    let mut checked = 0;
    let mut pruned = 0u64;
    let mut total = 0u64;
    for case in 0..2400u32 {
        // Mostly small clouds, a tail up to 5000 points.
        let len = match case % 4 {
            0 | 1 => rng.random_range(1..=200usize),
            2 => rng.random_range(1..=1500usize),
            _ => rng.random_range(1..=5000usize),
        };
        let family = case % 8;
        let pts = random_cloud(&mut rng, len, family);
        let len = pts.len();
        let n = rng.random_range(1..=len.min(if len > 1000 { 80 } else { 300 }));
        let start = rng.random_range(0..len);
        let (want, ref_stats) = fps_reference_with_stats(&pts, n, start).unwrap();
        let (got, stats) = fps_with_stats(&pts, n, start).unwrap();
        assert_eq!(
            got, want,
            "case {case}: family {family}, {len} points, n {n}, start {start}"
        );
        assert_eq!(got.len(), n);
        assert_eq!(got[0] as usize, start);
        assert_eq!(ref_stats.point_updates, (n as u64 - 1) * len as u64);
        assert!(stats.point_updates <= ref_stats.point_updates);
        total += ref_stats.point_updates;
        pruned += stats.point_updates;
        checked += 1;
    }
    assert_eq!(checked, 2400);
    // The pruning does work on these clouds overall (a count, not a timing).
    assert!(
        pruned * 2 < total,
        "fast updates {pruned} of reference {total}"
    );
}

#[test]
fn fps_reference_meets_the_definition() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for case in 0..120u32 {
        let len = rng.random_range(1..=60usize);
        let pts = random_cloud(&mut rng, len, case % 8);
        let n = rng.random_range(1..=pts.len());
        let start = rng.random_range(0..pts.len());
        let picks = fps_reference(&pts, n, start).unwrap();
        check_definition(&pts, &picks, start);
        let mut distinct = picks.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!(distinct.len(), n, "picks are distinct");
    }
}

// ---------------------------------------------------------------------------------------------
// Pad policy

#[test]
fn pad_policy_drop_and_pad() {
    let pts = line(&[0.0, 1.0, 5.0]);
    assert_eq!(
        sample_indices(&pts, 5, 0, PadPolicy::Drop),
        Err(CloudError::TooFewPoints {
            valid: 3,
            needed: 5
        })
    );
    let s = sample_indices(&pts, 8, 1, PadPolicy::Pad).unwrap();
    let order = fps(&pts, 3, 1).unwrap();
    assert_eq!(order, vec![1, 2, 0]);
    assert_eq!(s.indices, vec![1, 2, 0, 1, 2, 0, 1, 2]);
    assert_eq!((s.valid, s.padded), (3, 5));
    // Enough points: both policies give plain FPS.
    for policy in [PadPolicy::Drop, PadPolicy::Pad] {
        let s = sample_indices(&pts, 2, 0, policy).unwrap();
        assert_eq!((s.indices, s.valid, s.padded), (vec![0, 2], 3, 0));
    }
    assert_eq!(
        sample_indices(&[], 4, 0, PadPolicy::Pad),
        Err(CloudError::EmptyCloud)
    );
    assert_eq!(
        sample_indices(&pts, 4, 3, PadPolicy::Pad),
        Err(CloudError::StartOutOfRange { start: 3, len: 3 })
    );
    assert_eq!(pad_cyclic(&[4, 9], 5), vec![4, 9, 4, 9, 4]);
    assert_eq!(pad_cyclic(&[], 5), Vec::<u32>::new());
    // The pipeline file's spelling.
    assert_eq!(
        serde_json::from_str::<PadPolicy>("\"pad\"").unwrap(),
        PadPolicy::Pad
    );
    assert_eq!(
        serde_json::from_str::<PadPolicy>("\"drop\"").unwrap(),
        PadPolicy::Drop
    );
    assert_eq!(PadPolicy::default(), PadPolicy::Drop);
}

// ---------------------------------------------------------------------------------------------
// Deprojection

#[test]
fn deproject_hand_computed_pixels() {
    // 4 x 2 image, fx 2, fy 4, cx 1.5, cy 0.5: xs = [-0.75, -0.25, 0.25, 0.75], ys = [-0.125, 0.125].
    let k = Intrinsics::new(4, 2, 2.0, 4.0, 1.5, 0.5).unwrap();
    let depth: [u16; 8] = [1000, 0, 2000, 500, 0, 4000, 1500, 11000];
    let pts = deproject(
        &k,
        Depth::U16 {
            data: &depth,
            depth_scale: 1000.0,
        },
        DepthRange::new(0.0, 10.0).unwrap(),
    )
    .unwrap();
    // raw 0 invalid, 11 m out of range; row-major order with pixel indices.
    assert_eq!(pts.pixel, vec![0, 2, 3, 5, 6]);
    assert_eq!(
        pts.xyz,
        vec![
            [-0.75, -0.125, 1.0],
            [0.5, -0.25, 2.0],
            [0.375, -0.0625, 0.5],
            [-1.0, 0.5, 4.0],
            [0.375, 0.1875, 1.5],
        ]
    );
}

#[test]
fn deproject_uses_the_fixed_f32_arithmetic() {
    // u = 3, raw = 5 with the Redwood intrinsics: z = 5 / 1000 (a division: differs from
    // 5 * (1 / 1000) in f32) and xs[3] = (3 - 319.5) / 525 (differs from (3 - 319.5) * (1 / 525)).
    let k = Intrinsics::new(4, 1, 525.0, 525.0, 319.5, 239.5).unwrap();
    let depth = [0u16, 0, 0, 5];
    let pts = deproject(
        &k,
        Depth::U16 {
            data: &depth,
            depth_scale: 1000.0,
        },
        DepthRange::new(0.0, 10.0).unwrap(),
    )
    .unwrap();
    let z = 5f32 / 1000f32;
    assert_ne!(z, 5f32 * (1f32 / 1000f32));
    let xs = (3f32 - 319.5f32) / 525f32;
    assert_ne!(xs, (3f32 - 319.5f32) * (1f32 / 525f32));
    let ys = (0f32 - 239.5f32) / 525f32;
    assert_eq!(pts.xyz, vec![[xs * z, ys * z, z]]);
    assert_eq!(pts.pixel, vec![3]);
    // The tables are the ones of the formula.
    let d = Deprojector::new(k, DepthRange::new(0.0, 10.0).unwrap()).unwrap();
    assert_eq!(d.tables().xs[3], xs);
    assert_eq!(d.tables().ys, vec![ys]);
}

#[test]
fn deproject_f32_depth_and_invalid_values() {
    let k = Intrinsics::new(3, 2, 1.0, 1.0, 1.0, 0.0).unwrap();
    let depth = [0.0f32, f32::NAN, f32::INFINITY, -1.0, 0.5, 2.5];
    let pts = deproject(&k, Depth::F32(&depth), DepthRange::new(0.25, 2.5).unwrap()).unwrap();
    // 0, NaN, inf, negative: invalid; 2.5 is inclusive.
    assert_eq!(pts.pixel, vec![4, 5]);
    assert_eq!(pts.xyz, vec![[0.0, 0.5, 0.5], [2.5, 2.5, 2.5]]);
    // Depth range min is inclusive too.
    let pts = deproject(&k, Depth::F32(&depth), DepthRange::new(0.5, 0.5).unwrap()).unwrap();
    assert_eq!(pts.pixel, vec![4]);
}

#[test]
fn deproject_errors() {
    let k = Intrinsics::new(3, 2, 1.0, 1.0, 1.0, 0.0).unwrap();
    let range = DepthRange::new(0.0, 10.0).unwrap();
    assert_eq!(
        deproject(
            &k,
            Depth::U16 {
                data: &[1; 5],
                depth_scale: 1000.0
            },
            range
        ),
        Err(CloudError::DepthSizeMismatch {
            width: 3,
            height: 2,
            len: 5,
            expected: 6
        })
    );
    for scale in [0.0, -1.0, f64::NAN, 1e300] {
        let got = deproject(
            &k,
            Depth::U16 {
                data: &[1; 6],
                depth_scale: scale,
            },
            range,
        );
        assert!(
            matches!(got, Err(CloudError::InvalidDepthScale(_))),
            "{scale}: {got:?}"
        );
    }
    assert!(matches!(
        DepthRange::new(2.0, 1.0),
        Err(CloudError::InvalidDepthRange { .. })
    ));
    assert!(matches!(
        DepthRange::new(f64::NAN, 1.0),
        Err(CloudError::InvalidDepthRange { .. })
    ));
    for (fx, cx) in [
        (0.0, 1.0),
        (-1.0, 1.0),
        (f64::NAN, 1.0),
        (1.0, f64::INFINITY),
        (1e300, 1.0),
    ] {
        let got = Intrinsics::new(3, 2, fx, 1.0, cx, 0.0);
        assert!(
            matches!(got, Err(CloudError::InvalidIntrinsics { .. })),
            "{fx} {cx}: {got:?}"
        );
    }
    assert!(matches!(
        Intrinsics::new(0, 2, 1.0, 1.0, 1.0, 1.0),
        Err(CloudError::InvalidIntrinsics { .. })
    ));
    assert!(matches!(
        Intrinsics::new(1 << 20, 1 << 20, 1.0, 1.0, 1.0, 1.0),
        Err(CloudError::ImageTooLarge { .. })
    ));
    // CameraInfo K, row-major.
    let k = Intrinsics::from_k(
        640,
        480,
        &[525.0, 0.0, 319.5, 0.0, 524.0, 239.5, 0.0, 0.0, 1.0],
    )
    .unwrap();
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (525.0, 524.0, 319.5, 239.5));
    let skew = Intrinsics::from_k(
        640,
        480,
        &[525.0, 0.1, 319.5, 0.0, 524.0, 239.5, 0.0, 0.0, 1.0],
    );
    assert!(matches!(
        skew,
        Err(CloudError::InvalidIntrinsics {
            field: "K[1] (skew)",
            ..
        })
    ));
}

// ---------------------------------------------------------------------------------------------
// Extrinsic + crop

#[test]
fn crop_is_inclusive_and_keeps_both_frames() {
    // 90 degrees about z, then a translation: base = (-y, x, z) + (1, 0, 0.5).
    let ext = Extrinsic::new(
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
        [1.0, 0.0, 0.5],
    )
    .unwrap();
    let cam = CameraPoints {
        xyz: vec![
            [0.0, 0.0, 0.5],
            [0.5, 1.0, 1.5],
            [0.5, 1.0, 1.0],
            [0.25, 0.5, 0.75],
            [0.0, 0.0, 0.0],
        ],
        pixel: vec![10, 11, 12, 13, 14],
    };
    // Bounds hit exactly by point 1 (x = 0, y = 0.5, z = 2) and point 0 (z = 1).
    let bbox = CropBox::new([0.0, -1.0, 1.0], [2.0, 0.5, 2.0]).unwrap();
    let out = transform_and_crop(&cam, &ext, &bbox).unwrap();
    assert_eq!(out.pixel, vec![10, 11, 12, 13]);
    assert_eq!(out.cam, cam.xyz[..4].to_vec());
    assert_eq!(
        out.base,
        vec![
            [1.0, 0.0, 1.0],
            [0.0, 0.5, 2.0],
            [0.0, 0.5, 1.5],
            [0.5, 0.25, 1.25]
        ]
    );
    // Just outside a bound (next f32 up) is cut.
    let above = f32::from_bits(0.5f32.to_bits() + 1);
    let cam = CameraPoints {
        xyz: vec![
            [0.0, 0.0, 1.0],
            [0.0, 0.0, 2.0],
            [0.0, 0.0, f32::from_bits(2f32.to_bits() + 1)],
        ],
        pixel: vec![0, 1, 2],
    };
    let out = transform_and_crop(
        &cam,
        &Extrinsic::IDENTITY,
        &CropBox::new([0.0; 3], [above as f64, 0.5, 2.0]).unwrap(),
    )
    .unwrap();
    assert_eq!(out.pixel, vec![0, 1]);
    let everything = transform_and_crop(&cam, &Extrinsic::IDENTITY, &CropBox::EVERYTHING).unwrap();
    assert_eq!(everything.len(), 3);
}

#[test]
fn extrinsic_is_computed_in_f64() {
    // A rotation by a generic angle: the base point is the f64 product rounded once.
    let (s, c) = 0.3f64.sin_cos();
    let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let t = [0.1, -0.2, 0.3];
    let ext = Extrinsic::new(r, t).unwrap();
    let p = [0.123f32, -0.456, 1.789];
    let [x, y, z] = p.map(f64::from);
    let want = [
        (c * x - s * y + 0.0 * z + 0.1) as f32,
        (s * x + c * y + 0.0 * z - 0.2) as f32,
        (0.0 * x + 0.0 * y + z + 0.3) as f32,
    ];
    assert_eq!(ext.apply(p), want);
}

#[test]
fn extrinsic_and_crop_errors() {
    assert_eq!(
        Extrinsic::new(
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, f64::NAN]],
            [0.0; 3]
        ),
        Err(CloudError::NonFiniteExtrinsic)
    );
    assert!(matches!(
        Extrinsic::new(
            [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0; 3]
        ),
        Err(CloudError::NotARotation { .. })
    ));
    // A reflection (det -1) is not a rotation either.
    assert!(matches!(
        Extrinsic::new(
            [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            [0.0; 3]
        ),
        Err(CloudError::NotARotation { .. })
    ));
    assert_eq!(
        CropBox::new([0.0, 1.0, 0.0], [1.0, 0.0, 1.0]),
        Err(CloudError::InvalidCropBox {
            axis: 1,
            min: 1.0,
            max: 0.0
        })
    );
    assert!(matches!(
        CropBox::new([0.0, 0.0, f64::NAN], [1.0; 3]),
        Err(CloudError::InvalidCropBox { axis: 2, .. })
    ));
    let cam = CameraPoints {
        xyz: vec![[0.0; 3]],
        pixel: vec![],
    };
    assert!(matches!(
        transform_and_crop(&cam, &Extrinsic::IDENTITY, &CropBox::EVERYTHING),
        Err(CloudError::LengthMismatch { .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Real frames vs the Open3D reference (tests/python/fps_reference.py)

struct Reference {
    name: String,
    json: serde_json::Value,
}

fn references() -> Vec<Reference> {
    let dir = crate::support::repo("tests/data/fps_reference");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    names
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .map(|p| Reference {
            name: p.file_stem().unwrap().to_string_lossy().into_owned(),
            json: serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap(),
        })
        .collect()
}

fn f(j: &serde_json::Value, key: &str) -> f64 {
    j[key].as_f64().unwrap_or_else(|| panic!("{key}"))
}

fn u32s(j: &serde_json::Value, key: &str) -> Vec<u32> {
    j[key]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect()
}

fn vec3(j: &serde_json::Value, key: &str) -> [f64; 3] {
    let a = j[key].as_array().unwrap();
    [0, 1, 2].map(|i| a[i].as_f64().unwrap())
}

/// The reference's `camera_to_base`: numpy's product of the `/tf_static` chain (base ->
/// camera_link -> optical frame) of a bag packed with the reference's `base_transform`.
fn extrinsic(j: &serde_json::Value) -> Extrinsic {
    let e = &j["camera_to_base"];
    let row = |i: usize| [0, 1, 2].map(|k| e["rotation"][i][k].as_f64().unwrap());
    let rotation = [row(0), row(1), row(2)];
    Extrinsic::new(rotation, vec3(e, "translation")).unwrap()
}

/// Loads a reference frame's depth and settings and deprojects + crops it with canopy.
fn canopy_cloud(
    r: &Reference,
) -> (
    Intrinsics,
    Vec<u16>,
    canopy::cloud::CroppedCloud,
    DepthRange,
    CropBox,
) {
    let j = &r.json;
    let path = crate::support::repo(j["depth_file"].as_str().unwrap());
    let (w, h, depth) = canopy::synth::rgbd::read_depth_file(&path).unwrap();
    assert_eq!(
        (u64::from(w), u64::from(h)),
        (j["width"].as_u64().unwrap(), j["height"].as_u64().unwrap())
    );
    let k = Intrinsics::new(w, h, f(j, "fx"), f(j, "fy"), f(j, "cx"), f(j, "cy")).unwrap();
    let range = DepthRange::new(f(j, "depth_min_m"), f(j, "depth_max_m")).unwrap();
    let points = deproject(
        &k,
        Depth::U16 {
            data: &depth,
            depth_scale: f(j, "depth_scale"),
        },
        range,
    )
    .unwrap();
    assert_eq!(
        points.len() as u64,
        j["deprojected_count"].as_u64().unwrap(),
        "{}",
        r.name
    );
    let bbox = CropBox::new(vec3(j, "crop_min"), vec3(j, "crop_max")).unwrap();
    let cropped = transform_and_crop(&points, &extrinsic(j), &bbox).unwrap();
    // The box cuts the scene: it is not the identity's keep-everything box of old.
    assert!(cropped.len() * 10 < points.len() * 9, "{}", r.name);
    (k, depth, cropped, range, bbox)
}

#[test]
fn real_frames_match_open3d_farthest_point_down_sample() {
    let refs = references();
    // 5 Redwood + 2 slambook + 1 TUM frames.
    assert_eq!(refs.len(), 8, "reference files in tests/data/fps_reference");
    for r in &refs {
        let j = &r.json;
        let (k, depth, cloud, range, bbox) = canopy_cloud(r);
        assert_eq!(
            cloud.len() as u64,
            j["valid_count"].as_u64().unwrap(),
            "{}: valid count",
            r.name
        );
        // Open3D's picks are the cropped points' base-frame coordinates, bit for bit.
        let want_xyz: Vec<[u32; 3]> = j["picks_xyz"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [0, 1, 2].map(|k| (p[k].as_f64().unwrap() as f32).to_bits()))
            .collect();
        let got_xyz: Vec<[u32; 3]> = u32s(j, "picks_sorted")
            .iter()
            .map(|&i| cloud.base[i as usize].map(f32::to_bits))
            .collect();
        assert_eq!(got_xyz, want_xyz, "{}: base-frame coordinates", r.name);
        let n = j["n_samples"].as_u64().unwrap() as usize;
        let start = j["start_index"].as_u64().unwrap() as usize;
        let want_set = u32s(j, "picks_sorted");
        let want_order = u32s(j, "picks_in_order");
        assert_eq!(want_set.len(), n);
        let (fast, fast_stats) = fps_with_stats(&cloud.cam, n, start).unwrap();
        let (slow, slow_stats) = fps_reference_with_stats(&cloud.cam, n, start).unwrap();
        for (which, picks) in [("fast", &fast), ("reference", &slow)] {
            let mut set = picks.clone();
            set.sort_unstable();
            assert_eq!(set, want_set, "{}: {which} fps set != Open3D's", r.name);
            assert_eq!(
                picks, &want_order,
                "{}: {which} fps order != numpy textbook's",
                r.name
            );
        }
        // Ingest's sampler (its crop in pixel tiles, FPS on them) makes Open3D's picks too.
        let cfg = FpsConfig {
            n_points: n,
            start,
            pad: PadPolicy::Drop,
        };
        let sampler = FrameSampler::new(k, range, extrinsic(j), bbox, cfg).unwrap();
        let s = sampler
            .sample(Depth::U16 {
                data: &depth,
                depth_scale: f(j, "depth_scale"),
            })
            .unwrap();
        let want_pixels: Vec<u32> = want_order
            .iter()
            .map(|&i| cloud.pixel[i as usize])
            .collect();
        assert_eq!(s.pixel, want_pixels, "{}: sampler picks", r.name);
        let base: Vec<[f32; 3]> = want_order.iter().map(|&i| cloud.base[i as usize]).collect();
        assert_eq!((s.base, s.valid), (base, cloud.len()), "{}", r.name);
        // The pruning skips most point updates on real frames (a count, not a timing).
        assert!(
            fast_stats.point_updates * 4 < slow_stats.point_updates,
            "{}: {fast_stats:?}",
            r.name
        );
    }
}

#[test]
fn real_frame_sampler_end_to_end() {
    let refs = references();
    let r = refs
        .iter()
        .find(|r| r.name == "tum_sample")
        .expect("tum_sample reference");
    let (k, depth, cloud, range, bbox) = canopy_cloud(r);
    let cfg = FpsConfig {
        n_points: 256,
        start: 0,
        pad: PadPolicy::Drop,
    };
    let sampler = FrameSampler::new(k, range, extrinsic(&r.json), bbox, cfg).unwrap();
    let scale = f(&r.json, "depth_scale");
    let s = sampler
        .sample(Depth::U16 {
            data: &depth,
            depth_scale: scale,
        })
        .unwrap();
    assert_eq!((s.valid, s.padded, s.base.len()), (cloud.len(), 0, 256));
    let order = u32s(&r.json, "picks_in_order");
    for (i, &pick) in order.iter().enumerate() {
        let p = pick as usize;
        assert_eq!(
            (s.cam[i], s.base[i], s.pixel[i]),
            (cloud.cam[p], cloud.base[p], cloud.pixel[p])
        );
        // The pixel index points back at the depth value the point came from.
        assert_eq!(
            s.cam[i][2],
            f32::from(depth[s.pixel[i] as usize]) / scale as f32
        );
    }
    // A translated extrinsic moves the base points but not the picks.
    let moved = Extrinsic::new(
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        [0.5, -0.25, 1.0],
    )
    .unwrap();
    let points = sampler
        .deprojector()
        .deproject(Depth::U16 {
            data: &depth,
            depth_scale: scale,
        })
        .unwrap();
    let open = CropBox::EVERYTHING;
    let t = crop_and_sample(&points, &moved, &open, &cfg).unwrap();
    let o = crop_and_sample(&points, &extrinsic(&r.json), &open, &cfg).unwrap();
    assert_eq!(t.pixel, o.pixel);
    assert_ne!(t.pixel, s.pixel, "the reference's box cuts the scene");
    assert_eq!(t.base[0], moved.apply(o.cam[0]));
    // Too few points for n: drop is an error naming the counts, pad repeats.
    let tiny = CropBox::new([-0.05, -0.05, 0.0], [0.05, 0.05, 10.0]).unwrap();
    let few = transform_and_crop(&points, &Extrinsic::IDENTITY, &tiny)
        .unwrap()
        .len();
    assert!(few > 0 && few < 100_000, "{few}");
    let many = FpsConfig {
        n_points: few + 10,
        start: 0,
        pad: PadPolicy::Drop,
    };
    assert_eq!(
        crop_and_sample(&points, &Extrinsic::IDENTITY, &tiny, &many),
        Err(CloudError::TooFewPoints {
            valid: few,
            needed: few + 10
        })
    );
    let padded = crop_and_sample(
        &points,
        &Extrinsic::IDENTITY,
        &tiny,
        &FpsConfig {
            pad: PadPolicy::Pad,
            ..many
        },
    )
    .unwrap();
    assert_eq!(
        (padded.valid, padded.padded, padded.pixel.len()),
        (few, 10, few + 10)
    );
    assert_eq!(padded.pixel[few..], padded.pixel[..10]);
}

/// An Image's byte rows: `w x h` samples of `bytes(i)` each, `pad` bytes after every row but the
/// last (as a driver that pads rows and omits the last row's padding writes them).
fn image_rows(w: usize, h: usize, pad: usize, bytes: impl Fn(usize) -> Vec<u8>) -> Vec<u8> {
    let mut out = Vec::new();
    for v in 0..h {
        for u in 0..w {
            out.extend(bytes(v * w + u));
        }
        if v + 1 < h {
            out.extend(std::iter::repeat_n(0xab, pad));
        }
    }
    out
}

/// Depth read in place from an Image's byte rows (padded or not, either byte order, 16UC1 and
/// 32FC1) deprojects to exactly the packed buffer's points, and the one-pass crop keeps exactly
/// what deproject + transform_and_crop keep, in the same order (issue 13 item 2).
#[test]
fn depth_rows_and_the_one_pass_crop_equal_the_two_step_chain() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (w, h) = (37usize, 23usize);
    let k = Intrinsics::new(w as u32, h as u32, 30.0, 31.0, 18.2, 11.7).unwrap();
    let d = Deprojector::new(k, DepthRange::new(0.3, 2.5).unwrap()).unwrap();
    let raw: Vec<u16> = (0..w * h)
        .map(|_| {
            if rng.random_range(0..8) == 0 {
                0
            } else {
                rng.random_range(100..3000)
            }
        })
        .collect();
    let metres: Vec<f32> = raw
        .iter()
        .map(|&r| {
            if r % 7 == 0 {
                f32::NAN
            } else if r % 11 == 0 {
                f32::INFINITY
            } else {
                f32::from(r) / 1000.0
            }
        })
        .collect();
    let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    let ext = Extrinsic::new(
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
        [0.1, -0.2, 0.3],
    )
    .unwrap();
    let bbox = CropBox::new([-0.5, -0.4, 0.4], [0.6, 0.5, 2.0]).unwrap();
    let check = |rows: Depth<'_>, packed: &CameraPoints| {
        assert_eq!(d.deproject(rows).unwrap(), *packed);
        let mut one = CroppedCloud::default();
        deproject_and_crop_into(&d, rows, &ext, &bbox, &mut one).unwrap();
        let two = transform_and_crop(packed, &ext, &bbox).unwrap();
        assert!(!two.is_empty() && two.len() < packed.len(), "{}", two.len());
        assert_eq!(one, two);
        // The sampler crops in pixel tiles (a partial band and tile here: 23 rows, 37 columns)
        // and samples them: the very picks of the two-step chain, from any start, padded too.
        let valid = two.len();
        for (n_points, start, pad) in [
            (1, 0, PadPolicy::Drop),
            (valid / 3, valid / 2, PadPolicy::Drop),
            (valid, valid - 1, PadPolicy::Drop),
            (valid + 5, 7, PadPolicy::Pad),
        ] {
            let cfg = FpsConfig {
                n_points,
                start,
                pad,
            };
            let sampler = FrameSampler::new(k, d.range(), ext, bbox, cfg).unwrap();
            let want = crop_and_sample(packed, &ext, &bbox, &cfg).unwrap();
            assert_eq!(sampler.sample(rows).unwrap(), want, "{cfg:?}");
        }
        let too_many = FpsConfig {
            n_points: valid + 1,
            start: 0,
            pad: PadPolicy::Drop,
        };
        let sampler = FrameSampler::new(k, d.range(), ext, bbox, too_many).unwrap();
        assert_eq!(
            sampler.sample(rows),
            Err(CloudError::TooFewPoints {
                valid,
                needed: valid + 1
            })
        );
    };
    let packed_u16 = d
        .deproject(Depth::U16 {
            data: &raw,
            depth_scale: 1000.0,
        })
        .unwrap();
    let packed_f32 = d.deproject(Depth::F32(&metres)).unwrap();
    for big_endian in [false, true] {
        for pad in [0, 3] {
            let bytes = image_rows(w, h, pad, |i| {
                let v = raw[i];
                (if big_endian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                })
                .to_vec()
            });
            let rows = Depth::U16Rows {
                rows: &bytes,
                step: 2 * w + pad,
                big_endian,
                depth_scale: 1000.0,
            };
            check(rows, &packed_u16);
            let bytes = image_rows(w, h, pad, |i| {
                let v = metres[i];
                (if big_endian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                })
                .to_vec()
            });
            let rows = Depth::F32Rows {
                rows: &bytes,
                step: 4 * w + pad,
                big_endian,
            };
            check(rows, &packed_f32);
        }
    }
    // Rows that cannot hold the image: an error, never a short cloud.
    let short = vec![0u8; 2 * w * h - 1];
    for step in [2 * w, 2 * w - 1] {
        let e = d.deproject(Depth::U16Rows {
            rows: &short,
            step,
            big_endian: false,
            depth_scale: 1000.0,
        });
        assert!(
            matches!(e, Err(CloudError::DepthRowsTooShort { .. })),
            "{e:?}"
        );
    }
}
