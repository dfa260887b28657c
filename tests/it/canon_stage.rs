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

/// The part key is the computation (issue 9): every setting an estimator reads is in it, so
/// changing one recomputes the parts, while changing nothing, or a `[canon]` setting the chosen
/// estimator does not read, reuses them.
#[test]
fn changing_what_an_estimator_reads_recomputes_and_nothing_else_does() {
    use canopy::canon::FrameEstimator;
    use canopy::canon::none::NoneEstimator;
    use canopy::canon::pca::PcaEstimator;
    use canopy::canon::planar::{PlanarPcaEstimator, So2};
    use canopy::canon::stage::{CanonOptions, canonicalize_dataset, read_canon_meta};
    use canopy::canon::translation::TranslationEstimator;
    use canopy::canon::vn::{Precision, VnFrameEstimator};
    use canopy::config::{CanonConfig, Group};
    use canopy::model::VnEstimatorConfig;

    let root = temp_dir("canon", "key");
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.ingest.color_topic = None;
    let clouds = root.join("clouds");
    ingest(&[repo("data_samples/bags/episode_000")], &pipeline, &clouds);
    let canonical = root.join("canonical");
    let base = pipeline.canon.clone();
    // (computed, skipped) of one run with `cfg` and, if given, a caller-built estimator.
    let run = |cfg: &CanonConfig, est: Option<&dyn FrameEstimator>| {
        let opts = CanonOptions {
            estimator: est,
            ..CanonOptions::default()
        };
        let s = canonicalize_dataset(&clouds, &canonical, cfg, "", &opts, &mut |_| {}).unwrap();
        assert_eq!(s.episodes, 1);
        (s.computed, s.skipped)
    };
    const COMPUTED: (usize, usize) = (1, 0);
    const SKIPPED: (usize, usize) = (0, 1);

    // The pipeline's estimator (pca); then nothing changed.
    assert_eq!(run(&base, None), COMPUTED);
    assert_eq!(run(&base, None), SKIPPED);
    // `[canon]` keys pca does not read.
    let unread = CanonConfig {
        vn_seed: 7,
        vn_checkpoint: Some("no/such/checkpoint.bpk".into()),
        ..base.clone()
    };
    assert_eq!(run(&unread, None), SKIPPED);
    // The same estimator built by the caller is the same computation.
    assert_eq!(run(&base, Some(&PcaEstimator::default())), SKIPPED);

    // Every setting pca and the planar pca read, the SO(2) wrapper's and the wrapped one's.
    let gap = PcaEstimator {
        min_relative_gap: 2e-3,
        ..PcaEstimator::default()
    };
    let skew = PcaEstimator {
        min_skewness: 2e-3,
        ..PcaEstimator::default()
    };
    let planar_gap = PlanarPcaEstimator {
        min_relative_gap: 2e-3,
        ..PlanarPcaEstimator::default()
    };
    let planar_skew = PlanarPcaEstimator {
        min_skewness: 2e-3,
        ..PlanarPcaEstimator::default()
    };
    let wrapped = So2::new(Box::new(PcaEstimator::default()));
    let mut wrapped_steeper = So2::new(Box::new(PcaEstimator::default()));
    wrapped_steeper.min_horizontal = 0.1;
    let wrapped_gap = So2::new(Box::new(gap));
    let changed: [(&str, &dyn FrameEstimator); 7] = [
        ("pca min_relative_gap", &gap),
        ("pca min_skewness", &skew),
        ("pca-xy min_relative_gap", &planar_gap),
        ("pca-xy min_skewness", &planar_skew),
        ("pca+so2", &wrapped),
        ("pca+so2 min_horizontal", &wrapped_steeper),
        ("pca+so2 inner min_relative_gap", &wrapped_gap),
    ];
    for (what, est) in changed {
        assert_eq!(run(&base, Some(est)), COMPUTED, "{what}");
        assert_eq!(run(&base, Some(est)), SKIPPED, "{what} again");
    }
    // Config keys that change the computation: the group (pca -> pca-xy), q, the estimator.
    let so2 = CanonConfig {
        group: Group::So2,
        ..base.clone()
    };
    assert_eq!(run(&so2, None), COMPUTED);
    assert_eq!(run(&base, Some(&planar_gap)), SKIPPED, "pca-xy as before");
    let q8 = CanonConfig {
        knn: 8,
        ..base.clone()
    };
    assert_eq!(run(&q8, None), COMPUTED);
    assert_eq!(run(&base, Some(&NoneEstimator)), COMPUTED);
    assert_eq!(run(&base, Some(&TranslationEstimator)), COMPUTED);
    // Back to the first computation: its part is still there.
    assert_eq!(run(&base, None), SKIPPED);

    // vn: its weights (the seed only through them), architecture and precision.
    let vn = |cfg: VnEstimatorConfig, seed: u64, precision: Precision| {
        VnFrameEstimator::seeded(cfg, seed, precision).unwrap()
    };
    let arch = VnEstimatorConfig::default();
    let vn_cfg = CanonConfig {
        estimator: canopy::config::Estimator::Vn,
        ..base.clone()
    };
    let seeded = vn(arch, 1, Precision::F64);
    assert_eq!(run(&vn_cfg, Some(&seeded)), COMPUTED);
    assert_eq!(
        read_canon_meta(&canonical)
            .unwrap()
            .weights_sha256
            .as_deref(),
        Some(seeded.weights_sha256())
    );
    assert_eq!(run(&vn_cfg, Some(&vn(arch, 1, Precision::F64))), SKIPPED);
    // The batch size does not change outputs (`vn::outputs_do_not_depend_on_the_batch`).
    let batched = vn(arch, 1, Precision::F64).with_max_batch(1);
    assert_eq!(run(&vn_cfg, Some(&batched)), SKIPPED);
    // `vn_seed` is read by whoever builds the weights, not by the estimator: the same weights
    // under another `vn_seed` value are the same computation.
    let other_seed_key = CanonConfig {
        vn_seed: 99,
        ..vn_cfg.clone()
    };
    assert_eq!(run(&other_seed_key, Some(&seeded)), SKIPPED);
    let changed_vn = [
        ("weights (seed 2)", vn(arch, 2, Precision::F64)),
        (
            "hidden",
            vn(VnEstimatorConfig { hidden: 16, ..arch }, 1, Precision::F64),
        ),
        (
            "layers",
            vn(VnEstimatorConfig { layers: 2, ..arch }, 1, Precision::F64),
        ),
        (
            "k",
            vn(VnEstimatorConfig { k: 8, ..arch }, 1, Precision::F64),
        ),
        ("precision", vn(arch, 1, Precision::F32)),
    ];
    for (what, est) in &changed_vn {
        assert_eq!(run(&vn_cfg, Some(est)), COMPUTED, "vn {what}");
    }
    let vn_so2 = So2::new(Box::new(vn(arch, 1, Precision::F64)));
    assert_eq!(run(&vn_cfg, Some(&vn_so2)), COMPUTED, "vn+so2");
    assert_eq!(
        read_canon_meta(&canonical)
            .unwrap()
            .weights_sha256
            .as_deref(),
        Some(seeded.weights_sha256()),
        "the wrapper records the weights it runs"
    );
    std::fs::remove_dir_all(&root).unwrap();
}
