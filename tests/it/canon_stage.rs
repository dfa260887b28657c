//! The canon stage end to end (issue 4): a recording and the same recording with its base frame
//! moved by a random rigid G (camera extrinsic in /tf_static and every pose) give the same
//! canonical points, states, actions and kNN, while the frames T_t become G T_t.

use crate::support::{canonicalize, ingest, repo, temp_dir};
use std::path::{Path, PathBuf};

use arrow::array::{ArrayRef, RecordBatch};
use arrow::datatypes::{Float32Type, UInt8Type, UInt16Type};
use canopy::config::Pipeline;
use canopy::dataset::Dataset;
use canopy::dataset::frames::{column, flat_values};
use canopy::geometry::{Mat3, Quat, Se3, mat3_mul, mat3_mul_vec, sample::random_se3, vec3_add};
use canopy::synth::SynthSettings;
use canopy::synth::set::{Container, SetFormat, SetOptions, write_set};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn f32s<'a>(b: &'a RecordBatch, name: &str, dims: &[usize]) -> &'a [f32] {
    flat_values::<Float32Type>(column(b, name, "test").unwrap(), name, dims, "test").unwrap()
}

/// Ingest + canon of one synthetic episode recorded in a base frame moved by `g`.
fn canonical_of(root: &Path, name: &str, g: &Se3) -> RecordBatch {
    let bags = root.join(format!("{name}-bags"));
    let mut settings = SynthSettings::sample();
    settings.base_transform = *g;
    settings.with_color = false;
    let opts = SetOptions {
        episodes: 1,
        seed: 11,
        format: SetFormat::All(Container::Sqlite3),
        compress: false,
        overwrite: false,
        settings,
    };
    write_set(&bags, &opts, |_| {}).unwrap();
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.ingest.color_topic = None;
    // An axis-aligned box does not rotate with the scene: one that holds everything in both
    // frames keeps the same cropped points, so the same FPS picks (they run on camera coordinates).
    pipeline.ingest.crop_min = [-50.0; 3];
    pipeline.ingest.crop_max = [50.0; 3];
    let clouds = root.join(format!("{name}-clouds"));
    ingest(&[bags], &pipeline, &clouds);
    let canonical = root.join(format!("{name}-canonical"));
    canonicalize(&clouds, &canonical, &pipeline);
    let ds = Dataset::open(&canonical).unwrap();
    ds.read_episode(0).unwrap()
}

fn mat_at(v: &[f32], row: usize) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| v[row * 9 + i * 3 + j] as f64))
}

#[test]
fn moving_the_base_frame_moves_only_the_canonical_frames() {
    let root = temp_dir("canon", "equivariance");
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let g = random_se3(&mut rng, 0.5);
    let a = canonical_of(&root, "plain", &Se3::identity());
    let b = canonical_of(&root, "moved", &g);
    assert_eq!(a.num_rows(), b.num_rows());
    let rows = a.num_rows();
    assert!(rows >= 30);
    let n = 256;
    let q = 10;

    let flags_a =
        flat_values::<UInt8Type>(column(&a, "canonical.flags", "t").unwrap(), "f", &[], "t")
            .unwrap();
    let flags_b =
        flat_values::<UInt8Type>(column(&b, "canonical.flags", "t").unwrap(), "f", &[], "t")
            .unwrap();
    let exempt: Vec<bool> = (0..rows)
        .map(|r| flags_a[r] != 0 || flags_b[r] != 0)
        .collect();
    let checked = exempt.iter().filter(|e| !**e).count();
    assert!(
        checked * 10 >= rows * 9,
        "too many degenerate frames: {} of {rows}",
        rows - checked
    );

    let (pa, pb) = (
        f32s(&a, "canonical.points", &[n, 3]),
        f32s(&b, "canonical.points", &[n, 3]),
    );
    let (sa, sb) = (
        f32s(&a, "canonical.state", &[8]),
        f32s(&b, "canonical.state", &[8]),
    );
    let (aa, ab) = (
        f32s(&a, "canonical.action", &[10]),
        f32s(&b, "canonical.action", &[10]),
    );
    let (ra, rb) = (
        f32s(&a, "canonical.rotation", &[9]),
        f32s(&b, "canonical.rotation", &[9]),
    );
    let (ta, tb) = (
        f32s(&a, "canonical.translation", &[3]),
        f32s(&b, "canonical.translation", &[3]),
    );
    let na: &ArrayRef = column(&a, "neighbors", "t").unwrap();
    let nb: &ArrayRef = column(&b, "neighbors", "t").unwrap();
    let na = flat_values::<UInt16Type>(na, "neighbors", &[n, q], "t").unwrap();
    let nb = flat_values::<UInt16Type>(nb, "neighbors", &[n, q], "t").unwrap();
    let mut worst = [0f64; 4];
    let mut swaps = 0;
    for r in (0..rows).filter(|r| !exempt[*r]) {
        for k in 0..n * 3 {
            worst[0] = worst[0].max((pa[r * n * 3 + k] - pb[r * n * 3 + k]).abs() as f64);
        }
        for k in 0..3 {
            worst[1] = worst[1].max((sa[r * 8 + k] - sb[r * 8 + k]).abs() as f64);
        }
        let qa = Quat::from_array_xyzw(std::array::from_fn(|k| sa[r * 8 + 3 + k] as f64));
        let qb = Quat::from_array_xyzw(std::array::from_fn(|k| sb[r * 8 + 3 + k] as f64));
        worst[1] = worst[1].max(Quat::angle_between(&qa, &qb));
        assert_eq!(sa[r * 8 + 7], sb[r * 8 + 7], "gripper is invariant");
        for k in 0..10 {
            worst[2] = worst[2].max((aa[r * 10 + k] - ab[r * 10 + k]).abs() as f64);
        }
        // T_t becomes G T_t.
        let (rot_a, rot_b) = (mat_at(ra, r), mat_at(rb, r));
        let want = mat3_mul(&g.rotation, &rot_a);
        let t_a = std::array::from_fn(|k| ta[r * 3 + k] as f64);
        let want_t = vec3_add(&mat3_mul_vec(&g.rotation, &t_a), &g.translation);
        for i in 0..3 {
            for j in 0..3 {
                worst[3] = worst[3].max((want[i][j] - rot_b[i][j]).abs());
            }
            worst[3] = worst[3].max((want_t[i] - tb[r * 3 + i] as f64).abs());
        }
        // kNN: identical, except swaps of neighbours whose distances tie to 1e-6 m.
        for p in 0..n {
            for k in 0..q {
                let (ia, ib) = (
                    na[(r * n + p) * q + k] as usize,
                    nb[(r * n + p) * q + k] as usize,
                );
                if ia != ib {
                    let d = |idx: usize| {
                        let c = |x: usize| {
                            pa[r * n * 3 + idx * 3 + x] as f64 - pa[r * n * 3 + p * 3 + x] as f64
                        };
                        (c(0) * c(0) + c(1) * c(1) + c(2) * c(2)).sqrt()
                    };
                    assert!(
                        (d(ia) - d(ib)).abs() < 1e-6,
                        "row {r} point {p}: neighbours {ia} vs {ib}"
                    );
                    swaps += 1;
                }
            }
        }
    }
    // README: "worst 1.1e-7"; f32 storage rounds each value to ~6e-8.
    assert!(worst[0] <= 1e-6, "canonical points differ by {}", worst[0]);
    assert!(worst[1] <= 1e-6, "canonical state differs by {}", worst[1]);
    assert!(worst[2] <= 1e-6, "canonical action differs by {}", worst[2]);
    assert!(worst[3] <= 1e-6, "T_t is not G T_t: {}", worst[3]);
    eprintln!(
        "equivariance: {checked} of {rows} frames checked, worst {worst:?}, {swaps} tie swaps"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A canon part that does not read back (truncated, or from an older format under the same hash)
/// is recomputed on the next run instead of being trusted; intact parts are reused.
#[test]
fn a_damaged_part_is_recomputed_not_trusted() {
    let root = temp_dir("canon", "damaged");
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.ingest.color_topic = None;
    let clouds = root.join("clouds");
    ingest(&[repo("data_samples/bags")], &pipeline, &clouds);
    let canonical = root.join("canonical");
    let run = || canonicalize(&clouds, &canonical, &pipeline);
    let first = run();
    assert_eq!((first.computed, first.skipped), (4, 0));
    let mut parts: Vec<PathBuf> = std::fs::read_dir(root.join("canonical.cache/parts"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
        .collect();
    parts.sort();
    assert_eq!(parts.len(), 4);
    let bytes = std::fs::read(&parts[1]).unwrap();
    std::fs::write(&parts[1], &bytes[..bytes.len() / 2]).unwrap();
    let second = run();
    assert_eq!((second.computed, second.skipped), (1, 3));
    let ds = Dataset::open(&canonical).unwrap();
    assert_eq!(ds.episodes().len(), 4);
    for e in 0..4 {
        assert!(ds.read_episode(e).unwrap().num_rows() >= 30);
    }
    std::fs::remove_dir_all(&root).unwrap();
}
