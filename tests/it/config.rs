//! Pipeline files: the committed ones parse; every kind of mistake is an error naming its key.

use canopy::action::ActionKind;
use canopy::cloud::PadPolicy;
use canopy::config::{Estimator, Extrinsics, Pipeline};
use std::path::Path;

const MINIMAL: &str = r#"
[ingest]
task = "t"
depth_topic = "/d"
camera_info_topic = "/ci"
ee_pose_topic = "/ee"
gripper_topic = "/g"
crop_min = [0.0, -0.5, 0.0]
crop_max = [1.0, 0.5, 0.7]
camera_to_base = { translation = [0.5, 0.0, 0.6], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }
"#;

fn parse(text: &str) -> Result<Pipeline, String> {
    Pipeline::from_toml(text, Path::new("test.toml")).map_err(|e| e.to_string())
}

#[test]
fn committed_pipelines_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Pipeline::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 1);
    let sample = Pipeline::load(&dir.join("sample.toml")).unwrap();
    assert_eq!(sample.ingest.n_points, 256);
    assert_eq!(sample.ingest.extrinsics, Extrinsics::Tf);
    assert_eq!(sample.ingest.base_frame, "panda_link0");
}

#[test]
fn defaults_are_the_documented_ones() {
    let p = parse(MINIMAL).unwrap();
    let i = &p.ingest;
    assert_eq!(i.control, ActionKind::Absolute);
    assert_eq!(i.rate_hz, 10.0);
    assert_eq!(i.depth_scale, 1000.0);
    assert_eq!(i.n_points, 1024);
    assert_eq!(i.fps_start, 0);
    assert_eq!(i.too_few_points, PadPolicy::Drop);
    assert_eq!(i.extrinsics, Extrinsics::Fixed);
    assert_eq!(p.canon.estimator, Estimator::Pca);
    assert_eq!(p.canon.knn, 10);
    let t = &p.train;
    assert_eq!(
        (t.horizon, t.n_obs_steps, t.n_action_steps),
        (16, 2, 8),
        "official defaults"
    );
    assert_eq!(t.down_dims, vec![128, 256, 384]);
    assert_eq!((t.kernel_size, t.n_groups, t.step_embed_dim), (5, 8, 128));
    assert_eq!((t.num_train_timesteps, t.num_inference_steps), (100, 10));
    assert_eq!(t.lr, 8e-5);
    assert_eq!(t.betas, [0.95, 0.999]);
    assert_eq!(t.weight_decay, 1e-6);
    assert_eq!(t.warmup_steps, 500);
    assert_eq!((t.ema_power, t.ema_max_decay), (0.75, 0.9999));
    assert_eq!(t.batch_size, 128);
    assert_eq!(p.run.output_dir, Path::new("out"));
}

#[test]
fn resolved_toml_round_trips() {
    let p = parse(MINIMAL).unwrap();
    let text = p.resolved_toml().unwrap();
    let back = parse(&text).unwrap();
    assert_eq!(p, back);
    assert!(text.contains("n_points = 1024"), "{text}");
}

/// Each broken file must fail, and the message must name the key.
#[test]
fn errors_name_the_key() {
    let cases: Vec<(String, &str)> = vec![
        (format!("{MINIMAL}\nbogus = 1\n"), "bogus"),
        (MINIMAL.replace("task = \"t\"", "task = 3"), "task"),
        (MINIMAL.replace("task = \"t\"", "task = \" \""), "ingest.task"),
        (
            MINIMAL.replace("crop_max = [1.0, 0.5, 0.7]", "crop_max = [1.0, 0.5, -0.1]"),
            "ingest.crop_min[2]",
        ),
        (format!("{MINIMAL}\nn_points = 0\n"), "ingest.n_points"),
        (format!("{MINIMAL}\nrate_hz = -10.0\n"), "ingest.rate_hz"),
        (
            format!("{MINIMAL}\ndepth_min_m = 2.0\ndepth_max_m = 1.0\n"),
            "ingest.depth_min_m",
        ),
        (format!("{MINIMAL}\ncontrol = \"sideways\"\n"), "control"),
        (
            MINIMAL.replace("rotation_xyzw = [0.0, 0.0, 0.0, 1.0]", "rotation_xyzw = [0.0, 0.0, 0.0, 2.0]"),
            "ingest.camera_to_base.rotation_xyzw",
        ),
        (
            MINIMAL.replace(
                "camera_to_base = { translation = [0.5, 0.0, 0.6], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }",
                "",
            ),
            "ingest.camera_to_base",
        ),
        (format!("{MINIMAL}\n[canon]\nknn = 0\n"), "canon.knn"),
        (format!("{MINIMAL}\n[canon]\nestimator = \"magic\"\n"), "estimator"),
        (format!("{MINIMAL}\n[train]\nkernel_size = 4\n"), "train.kernel_size"),
        (format!("{MINIMAL}\n[train]\ndown_dims = [100, 256]\n"), "train.down_dims"),
        (format!("{MINIMAL}\n[train]\nn_action_steps = 16\n"), "train.n_action_steps"),
        (format!("{MINIMAL}\n[train]\nval_fraction = 1.0\n"), "train.val_fraction"),
        (format!("{MINIMAL}\n[train]\nbatch_size = 0\n"), "train.batch_size"),
        (format!("{MINIMAL}\n[mystery]\nx = 1\n"), "mystery"),
    ];
    for (text, key) in cases {
        let err = parse(&text).expect_err(key);
        assert!(
            err.contains(key),
            "error for `{key}` does not name it: {err}"
        );
        assert!(
            err.contains("test.toml"),
            "error does not name the file: {err}"
        );
    }
}

#[test]
fn missing_file_names_the_path() {
    let err = Pipeline::load(Path::new("/nonexistent/p.toml")).unwrap_err();
    assert!(err.to_string().contains("/nonexistent/p.toml"));
}
