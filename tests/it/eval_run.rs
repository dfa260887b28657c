//! `canopy-eval` end to end on tiny runs trained here from the sample (issue 11, "Done when"): a
//! precomputed-rotation run's metrics do not move under the motions of its group (same noise,
//! exact canonicalization), the identity motion gives exactly the plain numbers, a motion outside
//! the group does move them, `--episodes val` refuses a dataset the run was not split on, and
//! `eval.json` holds the documented keys and reads back.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::{canonicalize, ingest, repo, temp_dir};
use crate::train_loop::tiny;
use canopy::action::ActionKind;
use canopy::cli::CliError;
use canopy::cli::eval::{Episodes, EvalArgs, run};
use canopy::config::{Group, Pipeline, RotationSource, TrainConfig};
use canopy::eval::metrics::Ratio;
use canopy::eval::run::{EvalOptions, EvalResult, TransformSpec};
use canopy::eval::transform::{Rigid, TransformGroup};
use canopy::geometry::{mat3_mul, matrix_from_rot6d, rotation_angle, vec3_add};
use canopy::train::checkpoint::Which;
use canopy::train::run::{TrainOptions, train};

/// The sample's clouds (all four bags) and their canonical dataset under each of `groups`, in
/// `root`.
fn sample_data(root: &Path, groups: &[Group]) -> Vec<PathBuf> {
    sample_data_with(root, groups, ActionKind::Absolute)
}

fn sample_data_with(root: &Path, groups: &[Group], control: ActionKind) -> Vec<PathBuf> {
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.ingest.control = control;
    let clouds = root.join("clouds");
    ingest(&[repo("data_samples/bags")], &pipeline, &clouds);
    groups
        .iter()
        .map(|g| {
            pipeline.canon.group = *g;
            let out = root.join(format!("canonical-{g:?}").to_lowercase());
            canonicalize(&clouds, &out, &pipeline);
            out
        })
        .collect()
}

/// A tiny run of `steps` steps on `canonical`.
fn tiny_run(canonical: &Path, run: &Path, cfg: &TrainConfig) {
    train(
        &[canonical.to_path_buf()],
        run,
        cfg,
        &TrainOptions::default(),
        &mut |_| {},
    )
    .unwrap();
}

fn eval(
    run_dir: &Path,
    datasets: &[PathBuf],
    episodes: Episodes,
    transform: Option<(TransformGroup, usize)>,
    out: &Path,
) -> Result<EvalResult, CliError> {
    run(&EvalArgs {
        run: run_dir.to_path_buf(),
        datasets: datasets.to_vec(),
        episodes,
        checkpoint: Which::Last,
        options: EvalOptions {
            seed: 5,
            transform: transform.map(|(group, repeats)| TransformSpec {
                group,
                repeats,
                max_translation_m: 0.5,
            }),
        },
        out: out.to_path_buf(),
        device: canopy::model::device::DeviceChoice::Cpu,
        quiet: true,
    })
}

/// max over the metrics of |ratio − 1| (every ratio must be defined).
/// `a` equals `b` with every number within one ulp (both read by serde_json's parser, `b` from
/// the written value); `at` names the place for the message.
fn assert_json_within_an_ulp(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                x == y || (x - y).abs() <= f64::EPSILON * x.abs().max(y.abs()),
                "{at}: {x} against {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            for (k, (x, y)) in x.iter().zip(y).enumerate() {
                assert_json_within_an_ulp(x, y, &format!("{at}[{k}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{at}"
            );
            for (k, x) in x {
                assert_json_within_an_ulp(x, &y[k], &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

fn ratio_deviation(r: &Ratio) -> f64 {
    [
        r.position_error_mm,
        r.rotation_error_deg,
        r.gripper_error_mm,
    ]
    .iter()
    .map(|v| (v.expect("ratio defined") - 1.0).abs())
    .fold(0.0, f64::max)
}

/// The motions are what they claim: G of (seed, dataset, episode, repeat) reproducible, a real
/// rotation and translation, and its action on a state and an absolute action is G S and G A.
#[test]
fn drawn_motions_move_states_and_actions_rigidly() {
    let g = Rigid::draw(TransformGroup::Se3, 0.5, 5, 0, 2, 1);
    assert_eq!(g, Rigid::draw(TransformGroup::Se3, 0.5, 5, 0, 2, 1));
    assert_ne!(g, Rigid::draw(TransformGroup::Se3, 0.5, 5, 0, 2, 2));
    let se3 = g.se3();
    assert!(rotation_angle(&se3.rotation) > 1e-3);
    assert!(se3.translation.iter().all(|t| t.abs() <= 0.5));
    let yaw = Rigid::draw(TransformGroup::So2, 0.5, 5, 0, 2, 1).se3();
    assert!(
        (yaw.rotation[2][2] - 1.0).abs() < 1e-12,
        "so2 turns about z only"
    );

    // A pose with a 90° turn about x at (0.4, 0.1, 0.3).
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let state = [0.4, 0.1, 0.3, s, 0.0, 0.0, s, 0.04];
    let action = [0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.04];
    let moved = g.action(ActionKind::Absolute, &action).unwrap();
    let r_a = matrix_from_rot6d(&[1.0, 0.0, 0.0, 0.0, 0.0, -1.0]).unwrap();
    let want_r = mat3_mul(&se3.rotation, &r_a);
    let got_r = matrix_from_rot6d(&[3, 4, 5, 6, 7, 8].map(|i| f64::from(moved[i]))).unwrap();
    let want_p = vec3_add(
        &canopy::geometry::mat3_mul_vec(&se3.rotation, &[0.4, 0.1, 0.3]),
        &se3.translation,
    );
    for i in 0..3 {
        assert!((f64::from(moved[i]) - want_p[i]).abs() < 1e-6);
        for j in 0..3 {
            assert!((got_r[i][j] - want_r[i][j]).abs() < 1e-6, "{got_r:?}");
        }
    }
    assert_eq!(moved[9], 0.04);
    let st = g.state(&state).unwrap();
    let q = canopy::geometry::Quat::new(
        f64::from(st[3]),
        f64::from(st[4]),
        f64::from(st[5]),
        f64::from(st[6]),
    );
    let rq = q.to_matrix();
    for i in 0..3 {
        assert!((f64::from(st[i]) - want_p[i]).abs() < 1e-6);
        for j in 0..3 {
            assert!((rq[i][j] - want_r[i][j]).abs() < 1e-6);
        }
    }
    // The identity returns its inputs bit for bit.
    let id = Rigid::draw(TransformGroup::Identity, 0.5, 5, 0, 0, 0);
    assert_eq!(id.state(&state).unwrap(), state);
    assert_eq!(
        id.action(ActionKind::Absolute, &action).unwrap(),
        action.to_vec()
    );
    let rel = [0.01, -0.02, 0.005, 0.1, -0.2, 0.05, 0.03];
    assert_eq!(id.action(ActionKind::Relative, &rel).unwrap(), rel.to_vec());
}

/// pca so3: |ratio − 1| ≤ 1e-4 under random SE(3) motions; the identity gives the plain numbers
/// exactly; `eval.json` reads back and has the documented keys; `--episodes val` refuses the same
/// clouds canonicalized otherwise (another content hash); the binary prints the tables.
#[test]
fn a_pca_so3_run_is_invariant_under_se3_and_the_identity_is_exact() {
    let root = temp_dir("eval", "so3");
    let data = sample_data(&root, &[Group::So3, Group::So2]);
    let (so3, so2) = (vec![data[0].clone()], vec![data[1].clone()]);
    let run_dir = root.join("run");
    tiny_run(&data[0], &run_dir, &tiny(20, 10));

    let out = root.join("eval.json");
    let t0 = std::time::Instant::now();
    let r = eval(
        &run_dir,
        &so3,
        Episodes::Val,
        Some((TransformGroup::Se3, 2)),
        &out,
    )
    .unwrap();
    let seconds = t0.elapsed().as_secs_f64();
    let plain = r.overall;
    assert_eq!(r.episodes.len(), 1, "one validation episode");
    assert!(plain.windows > 20, "{plain:?}");
    assert!(plain.position_error_mm.unwrap() > 1.0, "{plain:?}");
    let moved = r.transformed.as_ref().unwrap();
    assert_eq!(
        moved.overall.windows + moved.overall.flagged,
        2 * (plain.windows + plain.flagged)
    );
    let dev = ratio_deviation(r.ratio.as_ref().unwrap());
    eprintln!(
        "pca so3 under se3: ratio {:?}, max |ratio - 1| = {dev:e}; plain {plain:?}; {seconds:.1} s",
        r.ratio
    );
    assert!(dev <= 1e-4, "max |ratio - 1| = {dev}");

    // eval.json: the result itself, with the keys.
    let text = std::fs::read_to_string(&out).unwrap();
    let back: EvalResult = serde_json::from_str(&text).unwrap();
    // serde_json (without its `float_roundtrip` feature, which would rebuild polars' whole
    // dependency tree) parses floats to within one ulp, not always to the same bits: every
    // number is compared to 1 ulp, everything else exactly. (Python's json reads them exactly.)
    assert_json_within_an_ulp(
        &serde_json::to_value(&back).unwrap(),
        &serde_json::to_value(&r).unwrap(),
        "eval.json",
    );
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let keys = [
        "position_error_mm",
        "rotation_error_deg",
        "gripper_error_mm",
        "windows",
        "flagged",
    ];
    for part in [
        &v["overall"],
        &v["episodes"][0],
        &v["transformed"]["overall"],
    ] {
        for k in keys {
            assert!(part.get(k).is_some(), "{k} missing in {part}");
        }
    }
    assert!(v["episodes"][0]["dataset"].is_string());
    assert!(v["episodes"][0]["episode"].is_u64());
    for k in &keys[..3] {
        assert!(v["ratio"][k].is_f64(), "ratio {k}");
    }
    assert_eq!(v["transform"]["group"], "se3");

    // The identity motion through the same transformed path: exactly the plain numbers.
    let id = eval(
        &run_dir,
        &so3,
        Episodes::Val,
        Some((TransformGroup::Identity, 1)),
        &root.join("identity.json"),
    )
    .unwrap();
    assert_eq!(id.overall, plain);
    let t = id.transformed.unwrap();
    assert_eq!(t.overall, plain);
    assert_eq!(t.episodes, r.episodes);

    // The same clouds, canonicalized with so2, are not the run's split.
    let refused = eval(&run_dir, &so2, Episodes::Val, None, &root.join("x.json"));
    match refused {
        Err(CliError::Usage(m)) => assert!(m.contains("--episodes all"), "{m}"),
        other => panic!("{other:?}"),
    }
    assert!(!root.join("x.json").exists());

    // The binary: tables on stdout, eval.json at -o; and the refusal with status 1.
    let exe = env!("CARGO_BIN_EXE_canopy-eval");
    let file = root.join("cli.json");
    let o = Command::new(exe)
        .arg(&run_dir)
        .args(&so2)
        .args(["--episodes", "all", "--transform", "so2", "--repeats", "1"])
        .args(["--checkpoint", "last", "--quiet", "-o"])
        .arg(&file)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout} {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(stdout.matches("  overall ").count(), 2, "{stdout}");
    assert!(
        stdout.contains("eval: ratio transformed / plain: position "),
        "{stdout}"
    );
    let cli: EvalResult = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(cli.episodes.len(), 4);
    let o = Command::new(exe)
        .arg(&run_dir)
        .args(&so2)
        .arg("--quiet")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("--episodes all"), "{stderr}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// pca so2: invariant under SO(2) motions about z (|ratio − 1| ≤ 1e-4), and *not* under full
/// SE(3) ones (the frame no longer follows the cloud), which shows the check can fail.
#[test]
fn a_pca_so2_run_is_invariant_under_so2_only() {
    let root = temp_dir("eval", "so2");
    let data = sample_data(&root, &[Group::So2]);
    let run_dir = root.join("run");
    tiny_run(&data[0], &run_dir, &tiny(20, 10));
    let so2 = eval(
        &run_dir,
        &data,
        Episodes::Val,
        Some((TransformGroup::So2, 2)),
        &root.join("so2.json"),
    )
    .unwrap();
    let dev = ratio_deviation(so2.ratio.as_ref().unwrap());
    let se3 = eval(
        &run_dir,
        &data,
        Episodes::Val,
        Some((TransformGroup::Se3, 2)),
        &root.join("se3.json"),
    )
    .unwrap();
    let off = ratio_deviation(se3.ratio.as_ref().unwrap());
    eprintln!(
        "pca so2: under so2 ratio {:?} (max |ratio - 1| = {dev:e}); under se3 ratio {:?}",
        so2.ratio, se3.ratio
    );
    assert!(dev <= 1e-4, "max |ratio - 1| = {dev}");
    assert!(off > 0.05, "so2 frames under full rotations: {off}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// Relative actions: the motion conjugates ΔA (G·ΔA·G⁻¹) and the errors are of the poses they
/// chain to from S_t, so a pca so3 run is as invariant as with absolute actions.
#[test]
fn a_relative_action_pca_run_is_invariant_under_se3() {
    let root = temp_dir("eval", "relative");
    let data = sample_data_with(&root, &[Group::So3], ActionKind::Relative);
    let run_dir = root.join("run");
    tiny_run(&data[0], &run_dir, &tiny(20, 10));
    let r = eval(
        &run_dir,
        &data,
        Episodes::Val,
        Some((TransformGroup::Se3, 2)),
        &root.join("eval.json"),
    )
    .unwrap();
    let dev = ratio_deviation(r.ratio.as_ref().unwrap());
    eprintln!(
        "relative pca so3 under se3: ratio {:?}, max |ratio - 1| = {dev:e}; plain {:?}",
        r.ratio, r.overall
    );
    assert!(r.overall.position_error_mm.unwrap() > 1.0);
    assert!(dev <= 1e-4, "max |ratio - 1| = {dev}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// `rotation = "learned"`: the VN's frames follow the cloud up to its f32 rounding, so the
/// metrics stay within 5 % under SE(3) (issue 11: ratio ≤ 1.05).
#[test]
fn a_learned_rotation_run_stays_within_five_percent_under_se3() {
    let root = temp_dir("eval", "learned");
    let data = sample_data(&root, &[Group::So3]);
    let run_dir = root.join("run");
    let cfg = TrainConfig {
        rotation: RotationSource::Learned,
        group: Group::So3,
        vn_hidden: 8,
        vn_layers: 1,
        ..tiny(20, 10)
    };
    tiny_run(&data[0], &run_dir, &cfg);
    let r = eval(
        &run_dir,
        &data,
        Episodes::Val,
        Some((TransformGroup::Se3, 2)),
        &root.join("eval.json"),
    )
    .unwrap();
    let q = r.ratio.unwrap();
    let worst = [
        q.position_error_mm,
        q.rotation_error_deg,
        q.gripper_error_mm,
    ]
    .iter()
    .map(|v| v.unwrap())
    .fold(0.0, f64::max);
    eprintln!(
        "learned so3 under se3: ratio {q:?} (worst {worst}); max |ratio - 1| = {:e}",
        ratio_deviation(&q)
    );
    assert!(worst <= 1.05, "{q:?}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// `--episodes`, `--transform` and `--checkpoint` as the binary parses them; a bad value is an
/// error that quotes it and says what is expected.
#[test]
fn episode_lists_and_transforms_parse_and_bad_ones_are_named() {
    use canopy::cli::eval::{parse_checkpoint, parse_episodes, parse_transform};
    assert_eq!(parse_episodes("val").unwrap(), Episodes::Val);
    assert_eq!(parse_episodes("all").unwrap(), Episodes::All);
    assert_eq!(
        parse_episodes("0, 3,1:2").unwrap(),
        Episodes::List(vec![(None, 0), (None, 3), (Some(1), 2)])
    );
    for bad in ["", "x", "1:", "-1", "1:2:3", "0,,1"] {
        match parse_episodes(bad) {
            Err(CliError::Usage(m)) => {
                assert!(
                    m.contains(&format!("{bad:?}")) && m.contains("val, all"),
                    "{m}"
                )
            }
            other => panic!("{bad:?}: {other:?}"),
        }
    }
    assert_eq!(parse_transform("se3").unwrap(), TransformGroup::Se3);
    assert_eq!(parse_transform("so2").unwrap(), TransformGroup::So2);
    assert!(matches!(parse_transform("so3"), Err(CliError::Usage(m)) if m.contains("so2, se3")));
    assert_eq!(parse_checkpoint("best"), Which::Best);
    assert_eq!(parse_checkpoint("last"), Which::Last);
    assert_eq!(
        parse_checkpoint("r/checkpoints/step-0000010"),
        Which::Path(PathBuf::from("r/checkpoints/step-0000010"))
    );
}
