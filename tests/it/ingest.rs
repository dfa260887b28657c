//! The ingest stage end to end: real RGB-D frames against Open3D, the synthetic samples against
//! their known ground truth, re-runs, and broken bags in a batch.

use crate::support::{repo, temp_dir};
use std::collections::BTreeSet;
use std::path::Path;

use canopy::action::ActionKind;
use canopy::config::Pipeline;
use canopy::dataset::Dataset;
use canopy::geometry::{Quat, matrix_from_rot6d};
use canopy::ingest::{
    BagStatus, IngestOptions, NoProgress, discover_inputs, ingest_bag, run_ingest,
};
use canopy::synth::demo::Demo;
use canopy::synth::rgbd::{PackSettings, RgbdFolder, write_rgbd};
use canopy::synth::set::{AnyWriter, Container};
use canopy::synth::{SynthSettings, random_layout, topics};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn rgbd_pipeline(depth_scale: f64, color: bool) -> Pipeline {
    let text = format!(
        r#"
[ingest]
task = "real frames"
depth_topic = "{depth}"
{color}
camera_info_topic = "{info}"
ee_pose_topic = "{ee}"
gripper_topic = "{grip}"
action_topic = "{target}"
depth_scale = {depth_scale}
depth_min_m = 0.0
depth_max_m = 10.0
camera_to_base = {{ translation = [0.0, 0.0, 0.0], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }}
crop_min = [-20.0, -20.0, 0.0]
crop_max = [20.0, 20.0, 10.0]
n_points = 256
"#,
        depth = topics::DEPTH,
        color = if color {
            format!("color_topic = \"{}\"", topics::COLOR_COMPRESSED)
        } else {
            String::new()
        },
        info = topics::CAMERA_INFO,
        ee = topics::EE_POSE,
        grip = topics::GRIPPER,
        target = topics::TARGET_POSE,
    );
    Pipeline::from_toml(&text, Path::new("rgbd.toml")).unwrap()
}

#[derive(serde::Deserialize)]
struct Reference {
    frame: String,
    picks_xyz: Vec<[f64; 3]>,
}

fn reference(name: &str) -> Reference {
    let p = repo(&format!("tests/data/fps_reference/{name}.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

fn bits(p: [f32; 3]) -> [u32; 3] {
    p.map(f32::to_bits)
}

/// Real frames packed into bags (big-endian 16UC1 depth, JPEG/PNG colour, identity extrinsic)
/// give, frame by frame, exactly Open3D's farthest_point_down_sample picks on numpy's
/// deprojection (tests/python/fps_reference.py): same frame count, same set of 256 points.
#[test]
fn real_frames_equal_the_open3d_reference() {
    let dir = temp_dir("ingest", "real");
    let cases = [
        ("redwood_livingroom1", Container::Sqlite3),
        ("slambook_joinmap_kinect", Container::Mcap),
        ("tum_sample", Container::Sqlite3),
    ];
    let mut compared = 0;
    for (folder_name, container) in cases {
        let folder =
            RgbdFolder::load(&repo(&format!("data_samples/real/rgbd/{folder_name}"))).unwrap();
        let bag = dir.join(match container {
            Container::Sqlite3 => folder_name.to_string(),
            Container::Mcap => format!("{folder_name}.mcap"),
        });
        let mut w = AnyWriter::create(&bag, container, true, false).unwrap();
        write_rgbd(w.sink(), &folder, &PackSettings::default()).unwrap();
        w.finish().unwrap();

        let pipeline = rgbd_pipeline(folder.intrinsics.depth_scale, true);
        let ep = ingest_bag(&bag, &pipeline.ingest, || {}).unwrap();
        assert_eq!(
            ep.frames.len(),
            folder.frames.len(),
            "{folder_name}: frame count"
        );
        assert_eq!(ep.drops.total(), 0);
        for (i, frame) in ep.frames.iter().enumerate() {
            let name = if folder.frames.len() == 1 {
                folder_name.to_string()
            } else {
                let stem = folder.frames[i]
                    .depth
                    .file_stem()
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                format!("{folder_name}_{stem}")
            };
            let r = reference(&name);
            assert_eq!(r.frame, name);
            let want: BTreeSet<[u32; 3]> = r
                .picks_xyz
                .iter()
                .map(|p| bits(p.map(|v| v as f32)))
                .collect();
            let got: BTreeSet<[u32; 3]> = frame.points.iter().map(|p| bits(*p)).collect();
            assert_eq!(frame.points.len(), 256);
            assert_eq!(got, want, "{name}: canopy's FPS picks differ from Open3D's");
            assert_eq!(frame.colors.as_ref().map(|c| c.len()), Some(256));
            compared += 1;
        }
    }
    assert_eq!(compared, 8);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The committed samples through `pipelines/sample.toml`: every bag converts, states are the
/// scripted TCP at the depth stamps, absolute actions are the next frame's state, points lie
/// in the crop box, and a re-run skips every bag.
#[test]
fn sample_bags_convert_and_match_the_script() {
    let out = temp_dir("ingest", "samples");
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    assert_eq!(pipeline.ingest.control, ActionKind::Absolute);
    pipeline.run.inputs = vec![repo("data_samples/bags")];
    let bags = discover_inputs(&pipeline.run.inputs).unwrap();
    assert_eq!(bags.len(), 4, "{bags:?}");
    let opts = IngestOptions {
        jobs: 2,
        shard: None,
    };
    let summary = run_ingest(&bags, &pipeline, &out, &opts, &NoProgress).unwrap();
    assert_eq!(summary.failed(), 0, "{:?}", summary.outcomes);
    assert_eq!(summary.episodes, 4);

    // Layouts in the order canopy-synth drew them (seed 0).
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let layouts: Vec<_> = (0..4).map(|_| random_layout(&mut rng)).collect();
    let settings = SynthSettings::sample();
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.episodes().len(), 4);
    let mut total = 0;
    for (e, layout) in layouts.iter().enumerate() {
        let ep = ds.read_ingest_episode(e).unwrap();
        let demo = Demo::new(*layout, settings.duration_s);
        let start_ns = settings.start_ns + e as i64 * 60_000_000_000;
        // 3 s of 15 Hz frames into 10 Hz ticks: 31 or 32 ticks (the last frame's jitter decides),
        // no gaps, and the last tick has no next state.
        assert!(
            (30..=31).contains(&ep.frames.len()),
            "episode {e}: {}",
            ep.frames.len()
        );
        for (i, f) in ep.frames.iter().enumerate() {
            assert_eq!(f.tick, i as u64);
            // Poses are published at exactly start + j/50 s: the state must be the lerp + slerp
            // of the two samples around the depth stamp.
            let t = (f.timestamp_ns - start_ns) as f64 * 1e-9;
            let j = (t * 50.0).floor();
            let (t0, t1) = (j / 50.0, (j + 1.0) / 50.0);
            let truth = canopy::geometry::Se3::interpolate(
                &demo.state(t0).tcp,
                &demo.state(t1).tcp,
                (t - t0) / (t1 - t0),
            );
            for k in 0..3 {
                assert!(
                    (f.state[k] as f64 - truth.translation[k]).abs() < 1e-6,
                    "ep {e} frame {i}"
                );
            }
            let q = Quat::from_array_xyzw(
                [f.state[3], f.state[4], f.state[5], f.state[6]].map(f64::from),
            );
            assert!(Quat::angle_between(&q, &truth.quat()) < 1e-6);
            assert!(f.state[6] >= 0.0, "w >= 0");
            // The gripper is taken as-of (no interpolation): the newest 20 Hz sample.
            let t = (f.timestamp_ns - start_ns) as f64 * 1e-9;
            let as_of = demo.state((t * 20.0).floor() / 20.0).gripper_width;
            assert!(
                (f.state[7] as f64 - as_of).abs() < 1e-6,
                "{} vs {as_of}",
                f.state[7]
            );
            // A_t = S_{t+1}: position, 6D rows of R, gripper.
            if let Some(next) = ep.frames.get(i + 1) {
                assert_eq!(&f.action[0..3], &next.state[0..3]);
                assert_eq!(f.action[9], next.state[7]);
                let r6: [f64; 6] = std::array::from_fn(|k| f.action[3 + k] as f64);
                let r = matrix_from_rot6d(&r6).unwrap();
                let qn = Quat::from_array_xyzw(
                    [next.state[3], next.state[4], next.state[5], next.state[6]].map(f64::from),
                );
                assert!(Quat::angle_between(&Quat::from_matrix(&r), &qn) < 1e-5);
            }
            let (lo, hi) = (pipeline.ingest.crop_min, pipeline.ingest.crop_max);
            for p in &f.points {
                for k in 0..3 {
                    assert!(p[k] as f64 >= lo[k] - 1e-6 && p[k] as f64 <= hi[k] + 1e-6);
                }
            }
            // The block and the gripper are in the crop: some points rise above the table.
            assert!(f.points.iter().any(|p| p[2] > 0.02));
            total += 1;
        }
    }
    assert_eq!(summary.frames, total);

    let again = run_ingest(&bags, &pipeline, &out, &opts, &NoProgress).unwrap();
    assert!(
        again
            .outcomes
            .iter()
            .all(|o| matches!(o.status, BagStatus::Skipped))
    );
    assert_eq!(again.frames, total);
    std::fs::remove_dir_all(&out).unwrap();
}

/// One broken bag does not stop the batch: it is reported with its file, the others convert.
#[test]
fn a_broken_bag_fails_alone() {
    let dir = temp_dir("ingest", "broken");
    let good = repo("data_samples/bags/episode_001.mcap");
    std::fs::copy(&good, dir.join("a_good.mcap")).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(dir.join("b_truncated.mcap"), &bytes[..bytes.len() / 3]).unwrap();
    std::fs::write(dir.join("c_garbage.db3"), b"this is not sqlite").unwrap();
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.run.inputs = vec![dir.clone()];
    let bags = discover_inputs(&pipeline.run.inputs).unwrap();
    assert_eq!(bags.len(), 3);
    let out = dir.join("out");
    let summary = run_ingest(
        &bags,
        &pipeline,
        &out,
        &IngestOptions {
            jobs: 2,
            shard: None,
        },
        &NoProgress,
    )
    .unwrap();
    assert_eq!(summary.failed(), 2, "{:?}", summary.outcomes);
    assert_eq!(summary.episodes, 1);
    for o in &summary.outcomes {
        if let BagStatus::Failed(e) = &o.status {
            let name = o.path.file_name().unwrap().to_string_lossy().into_owned();
            assert!(e.contains(&name), "error does not name the file: {e}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Relative control: S_{t+1} = ΔA_t · S_t holds for the stored (f32) values.
#[test]
fn relative_actions_compose_to_the_next_state() {
    let mut pipeline = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.ingest.control = ActionKind::Relative;
    let ep = ingest_bag(
        &repo("data_samples/bags/episode_000"),
        &pipeline.ingest,
        || {},
    )
    .unwrap();
    assert_eq!(
        ep.frames.len() as u64,
        ep.ticks_with_frame - 1,
        "{:?}",
        ep.drops
    );
    assert_eq!(ep.drops.total(), 1, "only the last frame");
    for w in ep.frames.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert_eq!(a.action.len(), 7);
        let pose = |s: &[f32; 8]| {
            canopy::geometry::Se3::from_quat_translation(
                &Quat::from_array_xyzw([s[3], s[4], s[5], s[6]].map(f64::from)),
                [s[0], s[1], s[2]].map(f64::from),
            )
        };
        let delta = canopy::geometry::Se3 {
            rotation: canopy::geometry::matrix_from_axis_angle(
                &[a.action[3], a.action[4], a.action[5]].map(f64::from),
            ),
            translation: [a.action[0], a.action[1], a.action[2]].map(f64::from),
        };
        let next = delta.compose(&pose(&a.state));
        let want = pose(&b.state);
        for k in 0..3 {
            assert!((next.translation[k] - want.translation[k]).abs() < 1e-5);
        }
        assert!(canopy::geometry::rotation_distance(&next.rotation, &want.rotation) < 1e-5);
        assert_eq!(a.action[6], b.state[7]);
    }
}
