//! The ingest stage end to end: real RGB-D frames against Open3D, the synthetic samples against
//! their known ground truth, re-runs, and broken bags in a batch.

use crate::support::{repo, temp_dir};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use canopy::action::ActionKind;
use canopy::config::Pipeline;
use canopy::dataset::Dataset;
use canopy::geometry::{Quat, Se3, matrix_from_rot6d};
use canopy::ingest::{
    BagStatus, IngestOptions, NoProgress, discover_inputs, ingest_bag, run_ingest,
};
use canopy::synth::demo::Demo;
use canopy::synth::rgbd::{ColorPacking, PackSettings, RawColor, RgbdFolder, write_rgbd};
use canopy::synth::set::{AnyWriter, Container};
use canopy::synth::{SynthSettings, random_layout, topics};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A pipeline for packed real frames: the depth scale of the folder, the colour topic (if any),
/// the extrinsic keys (`camera_to_base = ...` or `extrinsics = "tf"`) and the crop box.
fn rgbd_pipeline(
    depth_scale: f64,
    color_topic: Option<&str>,
    extrinsic: &str,
    crop: ([f64; 3], [f64; 3]),
) -> Pipeline {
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
{extrinsic}
crop_min = {min:?}
crop_max = {max:?}
n_points = 256
"#,
        depth = topics::DEPTH,
        color = color_topic
            .map(|t| format!("color_topic = \"{t}\""))
            .unwrap_or_default(),
        info = topics::CAMERA_INFO,
        ee = topics::EE_POSE,
        grip = topics::GRIPPER,
        target = topics::TARGET_POSE,
        min = crop.0,
        max = crop.1,
    );
    Pipeline::from_toml(&text, Path::new("rgbd.toml")).unwrap()
}

const IDENTITY_EXTRINSIC: &str =
    "camera_to_base = { translation = [0.0, 0.0, 0.0], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }";
const KEEP_ALL: ([f64; 3], [f64; 3]) = ([-20.0, -20.0, 0.0], [20.0, 20.0, 10.0]);

#[derive(serde::Deserialize)]
struct Reference {
    frame: String,
    crop_min: [f64; 3],
    crop_max: [f64; 3],
    /// `tx ty tz qx qy qz qw` of `camera_to_base`, as given to `canopy-synth --base-transform`.
    base_transform: [f64; 7],
    /// Open3D's picks in the base frame (f64 copies of the f32 values).
    picks_xyz: Vec<[f64; 3]>,
}

fn reference(name: &str) -> Reference {
    let p = repo(&format!("tests/data/fps_reference/{name}.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

fn bits(p: [f32; 3]) -> [u32; 3] {
    p.map(f32::to_bits)
}

/// `camera_to_base` from the 7 numbers, as `canopy-synth --base-transform` reads them.
fn se3_of(v: &[f64; 7]) -> Se3 {
    let q = Quat::from_array_xyzw([v[3], v[4], v[5], v[6]])
        .normalized()
        .unwrap();
    Se3::from_quat_translation(&q, [v[0], v[1], v[2]])
}

fn frame_name(folder_name: &str, folder: &RgbdFolder, i: usize) -> String {
    if folder.frames.len() == 1 {
        folder_name.to_string()
    } else {
        let stem = folder.frames[i]
            .depth
            .file_stem()
            .unwrap()
            .to_string_lossy();
        format!("{folder_name}_{stem}")
    }
}

const REAL_FOLDERS: [(&str, Container); 3] = [
    ("redwood_livingroom1", Container::Sqlite3),
    ("slambook_joinmap_kinect", Container::Mcap),
    ("tum_sample", Container::Sqlite3),
];

fn pack(dir: &Path, folder_name: &str, container: Container, settings: &PackSettings) -> PathBuf {
    let folder = RgbdFolder::load(&repo(&format!("data_samples/real/rgbd/{folder_name}"))).unwrap();
    let bag = dir.join(match container {
        Container::Sqlite3 => folder_name.to_string(),
        Container::Mcap => format!("{folder_name}.mcap"),
    });
    let mut w = AnyWriter::create(&bag, container, true, false).unwrap();
    write_rgbd(w.sink(), &folder, settings).unwrap();
    w.finish().unwrap()
}

/// Real frames packed into bags (big-endian 16UC1 depth, JPEG/PNG colour, a tilted camera whose
/// extrinsic comes from `/tf_static`, a crop box that cuts the scene) give, frame by frame,
/// exactly Open3D's farthest_point_down_sample picks on numpy's deprojection, transform and crop
/// (tests/python/fps_reference.py, same box and `/tf_static`): same frame count, same set of 256
/// base-frame points.
#[test]
fn real_frames_equal_the_open3d_reference() {
    let dir = temp_dir("ingest", "real");
    let mut compared = 0;
    let mut base_transform = None;
    for (folder_name, container) in REAL_FOLDERS {
        let folder =
            RgbdFolder::load(&repo(&format!("data_samples/real/rgbd/{folder_name}"))).unwrap();
        let first = reference(&frame_name(folder_name, &folder, 0));
        // One extrinsic for every reference, and not the identity.
        assert_eq!(
            *base_transform.get_or_insert(first.base_transform),
            first.base_transform
        );
        let camera_to_base = se3_of(&first.base_transform);
        assert!(
            canopy::geometry::rotation_distance(
                &camera_to_base.rotation,
                &Se3::identity().rotation
            ) > 0.5
        );
        let settings = PackSettings {
            camera_to_base,
            ..PackSettings::default()
        };
        let bag = pack(&dir, folder_name, container, &settings);
        let pipeline = rgbd_pipeline(
            folder.intrinsics.depth_scale,
            Some(topics::COLOR_COMPRESSED),
            &format!(
                "extrinsics = \"tf\"\nbase_frame = \"{}\"",
                topics::BASE_FRAME
            ),
            (first.crop_min, first.crop_max),
        );
        let ep = ingest_bag(&bag, &pipeline.ingest, || {}).unwrap();
        assert_eq!(
            ep.frames.len(),
            folder.frames.len(),
            "{folder_name}: frame count"
        );
        assert_eq!(ep.summary.drops.total(), 0);
        for (i, frame) in ep.frames.iter().enumerate() {
            let name = frame_name(folder_name, &folder, i);
            let r = reference(&name);
            assert_eq!(r.frame, name);
            assert_eq!((r.crop_min, r.crop_max), (first.crop_min, first.crop_max));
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

/// One frame's stored points with their colours.
type ColoredPoints = Vec<([f32; 3], [u8; 3])>;

/// The colour encodings of the packed real frames: the JPEG/PNG files as `CompressedImage`, and
/// decoded into raw `Image`s of every raw encoding.
const COLOR_CASES: [(&str, ColorPacking); 5] = [
    ("compressed", ColorPacking::Compressed),
    ("rgb8", ColorPacking::Raw(RawColor::Rgb8)),
    ("bgr8", ColorPacking::Raw(RawColor::Bgr8)),
    ("rgba8", ColorPacking::Raw(RawColor::Rgba8)),
    ("bgra8", ColorPacking::Raw(RawColor::Bgra8)),
];

/// Ingests the real frames with colour, once per colour encoding and folder (identity
/// extrinsic, a box that keeps everything), into datasets under `$CANOPY_KEEP_COLORS` (kept,
/// with `cases.json` naming each dataset's frame files, for `tests/python/check_colors.py`, which
/// reads the frames with PIL and compares every stored colour with the pixel the point came from)
/// or a temporary directory (removed). Checked here: every encoding stores the same points and
/// the same colours as the compressed file (so `bgr8`/`bgra8` are swapped back and alpha dropped).
#[test]
fn keep_color_datasets_for_python_checks() {
    let keep = std::env::var_os("CANOPY_KEEP_COLORS").map(PathBuf::from);
    let root = keep.clone().unwrap_or_else(|| temp_dir("ingest", "colors"));
    let mut cases = Vec::new();
    for (folder_name, container) in REAL_FOLDERS {
        let folder_dir = repo(&format!("data_samples/real/rgbd/{folder_name}"));
        let folder = RgbdFolder::load(&folder_dir).unwrap();
        let mut first: Option<Vec<ColoredPoints>> = None;
        for (case, color) in COLOR_CASES {
            let bags = root.join("bags").join(case);
            let _ = std::fs::remove_dir_all(bags.join(folder_name));
            let _ = std::fs::remove_file(bags.join(format!("{folder_name}.mcap")));
            std::fs::create_dir_all(&bags).unwrap();
            let settings = PackSettings {
                color,
                ..PackSettings::default()
            };
            let bag = pack(&bags, folder_name, container, &settings);
            let topic = match color {
                ColorPacking::Compressed => topics::COLOR_COMPRESSED,
                ColorPacking::Raw(_) => topics::COLOR,
            };
            let pipeline = rgbd_pipeline(
                folder.intrinsics.depth_scale,
                Some(topic),
                IDENTITY_EXTRINSIC,
                KEEP_ALL,
            );
            let out = root.join(case).join(folder_name);
            let _ = std::fs::remove_dir_all(&out);
            crate::support::ingest(std::slice::from_ref(&bag), &pipeline, &out);
            let ds = Dataset::open(&out).unwrap();
            assert_eq!(ds.episodes().len(), 1);
            let ep = ds.read_ingest_episode(0).unwrap();
            assert_eq!(ep.frames.len(), folder.frames.len(), "{case} {folder_name}");
            let got: Vec<ColoredPoints> = ep
                .frames
                .iter()
                .map(|f| {
                    let colors = f.colors.as_ref().expect("colours stored");
                    assert_eq!((f.points.len(), colors.len()), (256, 256));
                    f.points
                        .iter()
                        .copied()
                        .zip(colors.iter().copied())
                        .collect()
                })
                .collect();
            match &first {
                None => first = Some(got),
                Some(want) => assert!(
                    *want == got,
                    "{case} {folder_name}: points or colours differ from the compressed file's"
                ),
            }
            cases.push(serde_json::json!({
                "case": case,
                "encoding": match color {
                    ColorPacking::Compressed => "compressed".to_string(),
                    ColorPacking::Raw(r) => r.encoding().to_string(),
                },
                "folder": folder_dir,
                "dataset": out,
                "frames": folder.frames.iter().map(|f| serde_json::json!({
                    "depth": f.depth, "color": f.color,
                })).collect::<Vec<_>>(),
            }));
        }
    }
    assert_eq!(cases.len(), 15);
    std::fs::write(
        root.join("cases.json"),
        serde_json::to_string_pretty(&serde_json::json!({ "cases": cases })).unwrap(),
    )
    .unwrap();
    if keep.is_none() {
        std::fs::remove_dir_all(&root).unwrap();
    }
}

/// A colour image whose size differs from the depth image is an error naming the topic and both
/// sizes (canopy does not rescale: a colour camera of another resolution is another camera,
/// whose pixels do not line up with depth's without its own calibration).
#[test]
fn a_colour_image_of_another_size_is_an_error() {
    let dir = temp_dir("ingest", "color_size");
    let src = repo("data_samples/real/rgbd/tum_sample");
    let folder_dir = dir.join("tum_half_color");
    std::fs::create_dir_all(&folder_dir).unwrap();
    for f in ["intrinsics.json", "depth.png"] {
        std::fs::copy(src.join(f), folder_dir.join(f)).unwrap();
    }
    // The colour image at half resolution (every other pixel of every other row).
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(src.join("color.png")).unwrap(),
    ));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(
        (info.width, info.height, info.color_type, info.bit_depth),
        (640, 480, png::ColorType::Rgb, png::BitDepth::Eight)
    );
    let half: Vec<u8> = (0..240)
        .flat_map(|v| (0..320).map(move |u| (2 * v * 640 + 2 * u) * 3))
        .flat_map(|i| [buf[i], buf[i + 1], buf[i + 2]])
        .collect();
    let mut encoder = png::Encoder::new(
        std::io::BufWriter::new(std::fs::File::create(folder_dir.join("color.png")).unwrap()),
        320,
        240,
    );
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().unwrap();
    writer.write_image_data(&half).unwrap();
    writer.finish().unwrap();
    for (name, color) in [
        ("compressed", ColorPacking::Compressed),
        ("bgr8", ColorPacking::Raw(RawColor::Bgr8)),
    ] {
        let settings = PackSettings {
            color,
            ..PackSettings::default()
        };
        let bags = dir.join(name);
        std::fs::create_dir_all(&bags).unwrap();
        let folder = RgbdFolder::load(&folder_dir).unwrap();
        let bag = bags.join("tum_half_color");
        let mut w = AnyWriter::create(&bag, Container::Sqlite3, true, false).unwrap();
        write_rgbd(w.sink(), &folder, &settings).unwrap();
        let bag = w.finish().unwrap();
        let topic = match color {
            ColorPacking::Compressed => topics::COLOR_COMPRESSED,
            ColorPacking::Raw(_) => topics::COLOR,
        };
        let pipeline = rgbd_pipeline(5000.0, Some(topic), IDENTITY_EXTRINSIC, KEEP_ALL);
        let e = ingest_bag(&bag, &pipeline.ingest, || {})
            .unwrap_err()
            .to_string();
        for want in [topic, "320x240", "640x480"] {
            assert!(e.contains(want), "{name}: {e}");
        }
    }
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
        ..IngestOptions::default()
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

/// One broken bag does not stop the batch: it is reported with its file, the others convert. A
/// truncated MCAP converts the whole chunks before the cut, with a warning naming the file.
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
            ..IngestOptions::default()
        },
        &NoProgress,
    )
    .unwrap();
    assert_eq!(summary.failed(), 1, "{:?}", summary.outcomes);
    assert_eq!(summary.episodes, 2);
    let cut = summary
        .outcomes
        .iter()
        .find(|o| o.path.ends_with("b_truncated.mcap"))
        .unwrap();
    let BagStatus::Converted {
        warnings, frames, ..
    } = &cut.status
    else {
        panic!("{:?}", cut.status)
    };
    assert!((1..30).contains(frames), "{frames}");
    assert!(
        warnings
            .iter()
            .any(|w| w.starts_with(&cut.path.display().to_string()) && w.contains("stopped early")),
        "{warnings:?}"
    );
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
        ep.summary.ticks_with_frame - 1,
        "{:?}",
        ep.summary.drops
    );
    assert_eq!(ep.summary.drops.total(), 1, "only the last frame");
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
