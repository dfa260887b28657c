//! The training loop end to end on the real sample dataset (ingest + canon of data_samples/bags):
//! the validation loss falls, an interrupted run resumes to the same losses, the trained policy
//! loads and predicts equivariantly, `--summary` counts the official parameters, and a run is
//! never overwritten or resumed on changed data.

use std::path::{Path, PathBuf};

use crate::support::{canonicalize, ingest, repo, temp_dir};
use canopy::action::ActionKind;
use canopy::canon::FrameEstimator;
use canopy::canon::vn::{Precision, VnFrameEstimator};
use canopy::config::{Pipeline, RotationSource, TrainConfig};
use canopy::geometry::sample::random_se3;
use canopy::geometry::{Quat, Se3, mat3_mul_vec, vec3_add};
use canopy::policy::{Policy, RawObservation};
use canopy::train::TrainError;
use canopy::train::checkpoint::Which;
use canopy::train::net::parameter_counts;
use canopy::train::run::{TrainOptions, TrainSummary, train};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The sample's canonical dataset (pca so3), made fresh in `root`.
fn sample_canonical(root: &Path) -> (Pipeline, PathBuf) {
    let pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    let clouds = root.join("clouds");
    let canonical = root.join("canonical");
    ingest(&[repo("data_samples/bags")], &pipeline, &clouds);
    canonicalize(&clouds, &canonical, &pipeline);
    (pipeline, canonical)
}

/// A tiny network that trains in seconds on 2 cores.
pub fn tiny(steps: usize, checkpoint_every: usize) -> TrainConfig {
    TrainConfig {
        encoder_hidden: 8,
        down_dims: vec![16, 32],
        step_embed_dim: 16,
        batch_size: 8,
        steps,
        warmup_steps: 5,
        checkpoint_every,
        lr: 2e-3,
        val_fraction: 0.25,
        ..TrainConfig::default()
    }
}

fn run_train(
    canonical: &Path,
    run: &Path,
    cfg: &TrainConfig,
    options: &TrainOptions,
) -> Result<TrainSummary, TrainError> {
    train(&[canonical.to_path_buf()], run, cfg, options, &mut |_| {})
}

/// The losses of metrics.csv (train_loss and val_loss columns as written) by step.
fn loss_columns(run: &Path) -> Vec<(String, String, String)> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (s, t, v) = (col("step"), col("train_loss"), col("val_loss"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[s].to_string(), f[t].to_string(), f[v].to_string())
        })
        .collect()
}

#[test]
fn validation_loss_halves_and_the_policy_predicts_equivariantly() {
    let root = temp_dir("train", "halves");
    let (_, canonical) = sample_canonical(&root);
    let run = root.join("run");
    let cfg = tiny(400, 100);
    let s = run_train(&canonical, &run, &cfg, &TrainOptions::default()).unwrap();
    assert_eq!(s.steps, 400);
    assert_eq!((s.train_episodes, s.val_episodes), (3, 1));
    let steps: Vec<u64> = s.val_losses.iter().map(|(k, _)| *k).collect();
    assert_eq!(steps, vec![0, 100, 200, 300, 400]);
    let (first, last) = (s.val_losses[0].1, s.val_losses[4].1);
    eprintln!("val losses {:?}", s.val_losses);
    assert!(last <= 0.5 * first, "val loss {first} -> {last}");
    // One CSV row per step plus the untrained validation; the run's files.
    let rows = loss_columns(&run);
    assert_eq!(rows.len(), 401);
    for f in ["run.json", "split.json", "stats.json"] {
        assert!(run.join(f).is_file(), "{f}");
    }
    check_loss_plot(&run.join("loss.png"), &s);

    // The policy: the executed rows of a held-out window, and the same after a random rigid
    // motion of the raw observations (pca so3 frames move with the cloud, so the actions must
    // move with it: exactness up to float rounding).
    let policy = Policy::load(&run, Which::Best).unwrap();
    assert_eq!(policy.action_kind(), ActionKind::Absolute);
    let ds = canopy::dataset::Dataset::open(&canonical).unwrap();
    let ep = ds.read_ingest_episode(0).unwrap();
    let obs: Vec<RawObservation> = ep.frames[4..6]
        .iter()
        .map(|f| RawObservation {
            points: f.points.clone(),
            state: f.state,
        })
        .collect();
    let a = policy.predict(&obs, 7, 0).unwrap();
    assert_eq!(a.len(), 8);
    let mut rng = ChaCha8Rng::seed_from_u64(0x7e57_0010);
    for _ in 0..3 {
        let g: Se3 = random_se3(&mut rng, 0.5);
        let moved: Vec<RawObservation> = obs.iter().map(|o| transform_obs(&g, o)).collect();
        let b = policy.predict(&moved, 7, 0).unwrap();
        for (ra, rb) in a.iter().zip(&b) {
            let want = transform_absolute(&g, ra);
            let dp = (0..3)
                .map(|i| (want[i] - f64::from(rb[i])).abs())
                .fold(0.0, f64::max);
            let dr = (3..9)
                .map(|i| (want[i] - f64::from(rb[i])).abs())
                .fold(0.0, f64::max);
            assert!(dp <= 1e-4 && dr <= 1e-4, "position {dp} m, 6D {dr}");
            assert!((want[9] - f64::from(rb[9])).abs() <= 1e-6);
        }
    }
    std::fs::remove_dir_all(&root).unwrap();
}

/// `loss.png`: a 960 x 600 RGB PNG with the training curve (blue), the validation points (red,
/// one filled circle per validation) and text; the validation curve falls, so its last point is
/// drawn lower than its first (rows counted from the top).
fn check_loss_plot(path: &Path, s: &TrainSummary) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (960, 600));
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let px = |c: [u8; 3]| {
        buf.chunks_exact(3)
            .enumerate()
            .filter(move |(_, p)| *p == c)
            .map(|(i, _)| (i % 960, i / 960))
    };
    let blue = px([31, 119, 180]).count();
    let red: Vec<(usize, usize)> = px([214, 39, 40]).collect();
    let dark = px([0, 0, 0]).count();
    assert!(blue > 400, "{blue} training-curve pixels");
    assert!(red.len() > 5 * 40, "{} validation pixels", red.len());
    assert!(dark > 1000, "{dark} black pixels (axes, text)");
    // The leftmost and rightmost red pixels are the first and last validation points (the
    // legend's red sample sits at the upper right, so take the plot's lower-left part only).
    let first = red.iter().filter(|p| p.0 < 200).map(|p| p.1).min().unwrap();
    let last_x = red.iter().map(|p| p.0).filter(|&x| x < 900).max().unwrap();
    let last = red
        .iter()
        .filter(|p| p.0 + 6 >= last_x)
        .map(|p| p.1)
        .max()
        .unwrap();
    assert!(s.val_losses[4].1 < s.val_losses[0].1);
    assert!(
        last > first,
        "the last validation point (row {last}) below the first (row {first})"
    );
}

fn transform_point(g: &Se3, p: &[f32; 3]) -> [f32; 3] {
    let v = vec3_add(
        &mat3_mul_vec(&g.rotation, &p.map(f64::from)),
        &g.translation,
    );
    v.map(|x| x as f32)
}

fn transform_obs(g: &Se3, o: &RawObservation) -> RawObservation {
    let s = o.state;
    let q = Quat::from_array_xyzw([s[3], s[4], s[5], s[6]].map(f64::from));
    let qg = Quat::from_matrix(&g.rotation)
        .mul(&q)
        .canonical()
        .to_array_xyzw();
    let p = transform_point(g, &[s[0], s[1], s[2]]);
    RawObservation {
        points: o.points.iter().map(|p| transform_point(g, p)).collect(),
        state: [
            p[0],
            p[1],
            p[2],
            qg[0] as f32,
            qg[1] as f32,
            qg[2] as f32,
            qg[3] as f32,
            s[7],
        ],
    }
}

/// G·A of an absolute action (position, 6D rows of R, gripper) in f64.
fn transform_absolute(g: &Se3, a: &[f32]) -> Vec<f64> {
    let r =
        canopy::geometry::matrix_from_rot6d(&[a[3], a[4], a[5], a[6], a[7], a[8]].map(f64::from))
            .unwrap();
    let rg = canopy::geometry::mat3_mul(&g.rotation, &r);
    let p = vec3_add(
        &mat3_mul_vec(&g.rotation, &[a[0], a[1], a[2]].map(f64::from)),
        &g.translation,
    );
    let six = canopy::geometry::rot6d_from_matrix(&rg);
    let mut out = p.to_vec();
    out.extend(six);
    out.push(f64::from(a[9]));
    out
}

/// Killed after step 6 of 12 (a checkpoint at 6), then resumed: the CSV's losses equal an
/// uninterrupted run's, row for row, to the last printed digit.
#[test]
fn an_interrupted_run_resumes_to_the_same_losses() {
    let root = temp_dir("train", "resume");
    let (_, canonical) = sample_canonical(&root);
    let cfg = tiny(12, 3);
    let whole = root.join("whole");
    run_train(&canonical, &whole, &cfg, &TrainOptions::default()).unwrap();
    let parts = root.join("parts");
    let first = run_train(
        &canonical,
        &parts,
        &cfg,
        &TrainOptions {
            stop_after: Some(6),
            ..TrainOptions::default()
        },
    )
    .unwrap();
    assert_eq!(first.steps, 6);
    let second = run_train(
        &canonical,
        &parts,
        &cfg,
        &TrainOptions {
            resume: true,
            ..TrainOptions::default()
        },
    )
    .unwrap();
    assert_eq!((second.first_step, second.steps), (6, 12));
    let (a, b) = (loss_columns(&whole), loss_columns(&parts));
    assert_eq!(a.len(), 13);
    assert_eq!(a, b);
    // A run killed before its first checkpoint (run files written, no last.json) resumes from
    // step 0 to the same losses.
    let early = root.join("early");
    let stop_at_zero = TrainOptions {
        stop_after: Some(0),
        ..TrainOptions::default()
    };
    run_train(&canonical, &early, &cfg, &stop_at_zero).unwrap();
    assert!(!early.join("last.json").exists());
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    run_train(&canonical, &early, &cfg, &resume).unwrap();
    assert_eq!(loss_columns(&early), a);
    // Training into an existing run is refused.
    let again = run_train(&canonical, &parts, &cfg, &TrainOptions::default());
    assert!(
        matches!(&again, Err(TrainError::Refused(m)) if m.contains("--resume")),
        "{again:?}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// A batch cut into shards (one thread each, `train::shards`) trains the same function as the
/// whole batch on one thread: 3 shards of 3, 3 and 2 windows, each weighted by its valid rows,
/// give the one-thread run's training and validation losses to float rounding, and run.json
/// keeps the shard count for `--resume` (0, the default, is stored resolved to the cores).
#[test]
fn sharded_steps_train_the_whole_batch() {
    let root = temp_dir("train", "shards");
    let (_, canonical) = sample_canonical(&root);
    let losses = |threads: usize| {
        let run = root.join(format!("threads{threads}"));
        let cfg = TrainConfig {
            threads,
            ..tiny(8, 4)
        };
        let s = run_train(&canonical, &run, &cfg, &TrainOptions::default()).unwrap();
        let info: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
        (s, info["train"]["threads"].as_u64().unwrap())
    };
    let (one, stored_one) = losses(1);
    let (three, stored_three) = losses(3);
    let (_, stored_auto) = losses(0);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    assert_eq!(
        (stored_one, stored_three, stored_auto),
        (1, 3, cores.min(8) as u64)
    );
    let worst = |a: &[(u64, f64)], b: &[(u64, f64)]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|((sa, x), (sb, y))| {
                assert_eq!(sa, sb);
                (x - y).abs() / x.abs()
            })
            .fold(0.0f64, f64::max)
    };
    let train = worst(&one.train_losses, &three.train_losses);
    let val = worst(&one.val_losses, &three.val_losses);
    println!("3 shards against 1: relative |d loss| train {train:.2e}, validation {val:.2e}");
    assert_eq!(one.train_losses.len(), 8);
    assert!(train <= 1e-5 && val <= 1e-5, "train {train:e} val {val:e}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// `--summary`'s counts at the official sizes (the and the official modules' numbers).
#[test]
fn parameter_counts_are_the_official_ones() {
    let counts =
        |cfg: &TrainConfig, a| -> Vec<(String, usize)> { parameter_counts(cfg, a).unwrap() };
    let named = |v: &[(&str, usize)]| -> Vec<(String, usize)> {
        v.iter().map(|(k, n)| (k.to_string(), *n)).collect()
    };
    let d = TrainConfig::default();
    assert_eq!(
        counts(&d, ActionKind::Absolute),
        named(&[
            ("encoder", 645_824),
            ("state_mlp", 4_736),
            ("unet", 13_160_074)
        ])
    );
    assert_eq!(
        counts(&d, ActionKind::Relative)[2],
        ("unet".into(), 13_157_383)
    );
    let learned = TrainConfig {
        rotation: RotationSource::Learned,
        ..TrainConfig::default()
    };
    let c = counts(&learned, ActionKind::Absolute);
    assert_eq!(
        c[3..],
        named(&[("vn_encoder", 57_744), ("vn_regressor", 483_840)])[..]
    );
    assert_eq!(c.iter().map(|(_, n)| n).sum::<usize>(), 14_352_218);
    let text = canopy::cli::train::parameter_report(&c);
    assert!(text.contains("unet          13,160,074"), "{text}");
    assert!(text.ends_with("total         14,352,218\n"), "{text}");
}

/// `rotation = "learned"` end to end: the VN trains inside the model, the run resumes exactly,
/// the policy predicts from raw observations, and a rigid motion of them moves the actions
/// with it up to the f32 VN's rounding (measured 4.0e-6 m here; README "Learned rotation").
#[test]
fn a_learned_rotation_run_trains_resumes_and_predicts() {
    let root = temp_dir("train", "learned");
    let (_, canonical) = sample_canonical(&root);
    let cfg = TrainConfig {
        rotation: RotationSource::Learned,
        group: canopy::config::Group::So3,
        vn_hidden: 8,
        vn_layers: 1,
        ..tiny(8, 4)
    };
    let whole = root.join("whole");
    let s = run_train(&canonical, &whole, &cfg, &TrainOptions::default()).unwrap();
    let names: Vec<&str> = s.param_counts.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        names,
        ["encoder", "state_mlp", "unet", "vn_encoder", "vn_regressor"]
    );
    let parts = root.join("parts");
    let stop = TrainOptions {
        stop_after: Some(4),
        ..TrainOptions::default()
    };
    run_train(&canonical, &parts, &cfg, &stop).unwrap();
    let resume = TrainOptions {
        resume: true,
        ..TrainOptions::default()
    };
    run_train(&canonical, &parts, &cfg, &resume).unwrap();
    assert_eq!(loss_columns(&whole), loss_columns(&parts));

    let policy = Policy::load(&whole, Which::Last).unwrap();
    let ds = canopy::dataset::Dataset::open(&canonical).unwrap();
    let ep = ds.read_ingest_episode(1).unwrap();
    let obs: Vec<RawObservation> = ep.frames[10..12]
        .iter()
        .map(|f| RawObservation {
            points: f.points.clone(),
            state: f.state,
        })
        .collect();
    let a = policy.predict(&obs, 3, 1).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x7e57_0011);
    let g: Se3 = random_se3(&mut rng, 0.5);
    let moved: Vec<RawObservation> = obs.iter().map(|o| transform_obs(&g, o)).collect();
    let b = policy.predict(&moved, 3, 1).unwrap();
    let mut worst = 0.0f64;
    for (ra, rb) in a.iter().zip(&b) {
        let want = transform_absolute(&g, ra);
        worst = (0..3)
            .map(|i| (want[i] - f64::from(rb[i])).abs())
            .fold(worst, f64::max);
    }
    eprintln!("learned: worst position change under a rigid motion {worst:e} m");
    assert!(worst <= 4e-5, "{worst}");

    // The trained VN, exported (`canopy-train --export-vn`), is what canopy-canon loads as
    // `[canon] vn_checkpoint`; the export measures its equivariance on the run's f32 clouds.
    let file = root.join("vn.bpk");
    let export = canopy::cli::train::export_vn(&whole, &file).unwrap();
    print!("{}", canopy::cli::train::export_report(&export));
    let q = &export.equivariance;
    assert_eq!(
        q.checked + q.flagged,
        export.clouds * canopy::cli::train::VN_CHECK_MOTIONS
    );
    // Every frame of the sample's 122-frame dataset (fewer than VN_CHECK_CLOUDS).
    assert_eq!(export.clouds, 122);
    assert!(q.checked >= 3 * export.clouds, "{q:?}");
    // Measured (8 steps, hidden 8): median 9.6e-7, p99 1.6e-5, max 3.1e-5, 65 of 488 flagged.
    assert!(q.median <= 2e-6 && q.p99 <= 3e-5 && q.max <= 1e-4, "{q:?}");
    let est = VnFrameEstimator::from_file(export.config, &file, Precision::F64).unwrap();
    let frame = est.estimate_one(&obs[1].points).unwrap();
    assert!(canopy::geometry::is_rotation(&frame.rotation, 1e-9));
    std::fs::remove_dir_all(&root).unwrap();
}
