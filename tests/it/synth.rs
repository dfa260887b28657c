//! The sample generator: regenerating the committed samples is byte-identical, rendered depth
//! deprojects onto the scene's surfaces, the demonstration does what it claims, and packed real
//! frames keep their depth values through big-endian 16UC1.

use crate::support::{repo, temp_dir};
use std::path::Path;

use canopy::bag;
use canopy::geometry::{mat3_mul_vec, mat3_transpose, norm, vec3_sub};
use canopy::msg::{DepthData, Image, RosMessage, decode_depth};
use canopy::synth::camera::{DepthNoise, pixel_to_base, render};
use canopy::synth::demo::{Demo, GRIPPER_CLOSED_M, GRIPPER_OPEN_M, scene_at, static_scene};
use canopy::synth::rgbd::{PackSettings, RgbdFolder, read_depth_file, write_rgbd};
use canopy::synth::scene::SceneBox;
use canopy::synth::set::{AnyWriter, Container, SetFormat, SetOptions, write_set};
use canopy::synth::{SynthSettings, random_layout, topics};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

fn tree_hashes(root: &Path) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n != "README.md") {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.push((
                    rel,
                    Sha256::digest(std::fs::read(&p).unwrap())
                        .iter()
                        .map(|b| format!("{b:02x}"))
                        .collect::<String>(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// The committed samples are exactly what the generator makes from seed 0 (README command).
#[test]
fn committed_samples_regenerate_byte_identical() {
    let out = temp_dir("synth", "regen");
    let options = SetOptions {
        episodes: 4,
        seed: 0,
        format: SetFormat::Alternate,
        compress: true,
        overwrite: false,
        settings: SynthSettings::sample(),
    };
    let mut n = 0;
    let manifest = write_set(&out, &options, |_| n += 1).unwrap();
    assert_eq!(n, 4);
    // The generator noted its values (`canopy-synth --values-out`) for every message it wrote.
    for (name, ep) in &manifest.episodes {
        assert_eq!(ep.values.len(), ep.topics.len(), "{name}");
        for (topic, t) in &ep.topics {
            assert_eq!(ep.values[topic].len() as u64, t.count, "{name} {topic}");
        }
    }
    let committed = tree_hashes(&repo("data_samples/bags"));
    let fresh = tree_hashes(&out);
    assert_eq!(committed.len(), 7, "{committed:?}");
    assert_eq!(committed, fresh);
    std::fs::remove_dir_all(&out).unwrap();
}

/// Distance from `p` to the surface of an oriented box.
fn box_surface_distance(b: &SceneBox, p: [f64; 3]) -> f64 {
    let local = mat3_mul_vec(&mat3_transpose(&b.rotation), &vec3_sub(&p, &b.center));
    let outside: [f64; 3] = std::array::from_fn(|i| (local[i].abs() - b.half[i]).max(0.0));
    let o = norm(&outside);
    if o > 0.0 {
        o
    } else {
        (0..3)
            .map(|i| b.half[i] - local[i].abs())
            .fold(f64::INFINITY, f64::min)
    }
}

/// Noise-free depth, deprojected with the pinhole convention x = (u - cx) / fx * z, lands on
/// a box surface to the millimetre quantization (checks camera pose, rays and units together).
#[test]
fn rendered_depth_deprojects_onto_the_scene() {
    let s = SynthSettings::sample();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let layout = random_layout(&mut rng);
    let demo = Demo::new(layout, s.duration_s);
    let scene = scene_at(&demo.state(1.3));
    let noise = DepthNoise {
        sigma_at_1m: 0.0,
        dropout: 0.0,
    };
    let frame = render(
        &scene,
        &s.camera,
        &s.camera_to_base,
        1000.0,
        &noise,
        &mut rng,
    );
    let (w, h) = (s.camera.width as usize, s.camera.height as usize);
    assert_eq!(frame.depth.len(), w * h);
    assert_eq!(frame.rgb.len(), w * h * 3);
    let mut valid = 0;
    let mut worst: f64 = 0.0;
    for v in 0..h {
        for u in 0..w {
            let raw = frame.depth[v * w + u];
            if raw == 0 {
                continue;
            }
            valid += 1;
            let p = pixel_to_base(
                &s.camera,
                &s.camera_to_base,
                u as f64,
                v as f64,
                raw as f64 / 1000.0,
            );
            let d = scene
                .boxes
                .iter()
                .map(|b| box_surface_distance(b, p))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
        }
    }
    assert!(valid > w * h * 9 / 10, "only {valid} valid pixels");
    // 0.5 mm quantization along a ray at up to ~2.3 m: below 1 mm off the surface.
    assert!(worst < 1e-3, "worst distance to a surface {worst} m");
    // The red T-block and the grey gripper are in view.
    let red = frame
        .rgb
        .chunks(3)
        .filter(|c| c[0] > 120 && c[1] < 60 && c[2] < 60)
        .count();
    assert!(red > 100, "T-block pixels: {red}");
}

/// The scripted demo grasps the block where it lies, carries it, and leaves it at the target.
#[test]
fn demonstration_moves_the_block_to_the_target() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..20 {
        let layout = random_layout(&mut rng);
        let demo = Demo::new(layout, 3.0);
        let start = demo.state(0.0);
        assert_eq!(start.gripper_width, GRIPPER_OPEN_M);
        let grasp = demo.state(0.41 * 3.0);
        assert!((grasp.gripper_width - GRIPPER_CLOSED_M).abs() < 1e-12);
        let d_xy = ((grasp.tcp.translation[0] - layout.block_xy[0]).powi(2)
            + (grasp.tcp.translation[1] - layout.block_xy[1]).powi(2))
        .sqrt();
        assert!(d_xy < 1e-9, "TCP over the block at the grasp: {d_xy}");
        let end = demo.state(3.0);
        let b = end.block.translation;
        let placed =
            ((b[0] - layout.target_xy[0]).powi(2) + (b[1] - layout.target_xy[1]).powi(2)).sqrt();
        assert!(placed < 1e-9, "block at the target: {placed}");
        assert!(
            (b[2] - 0.017).abs() < 1e-9,
            "block released 2 mm above the table: {}",
            b[2]
        );
        // Gripper-down: the TCP z axis points at the table the whole time.
        for k in 0..=30 {
            let r = demo.state(k as f64 * 0.1).tcp.rotation;
            assert!((r[2][2] + 1.0).abs() < 1e-12);
        }
        assert!(end.gripper_width == GRIPPER_OPEN_M);
        assert_eq!(static_scene().len(), 4);
    }
}

/// Real frames (slambook, big-endian PGM depth) packed into a bag come back with the same raw
/// depth through `is_bigendian = 1` 16UC1, one frame per 0.1 s, and the scripted streams.
#[test]
fn packed_real_frames_keep_their_depth() {
    let folder = RgbdFolder::load(&repo("data_samples/real/rgbd/slambook_joinmap_kinect")).unwrap();
    let dir = temp_dir("synth", "rgbd");
    let path = dir.join("slambook");
    let mut writer = AnyWriter::create(&path, Container::Sqlite3, true, false).unwrap();
    let manifest = write_rgbd(writer.sink(), &folder, &PackSettings::default()).unwrap();
    writer.finish().unwrap();
    assert_eq!(
        manifest.topics[topics::DEPTH].count,
        folder.frames.len() as u64
    );

    let b = bag::open(&path).unwrap();
    let depth_topic = b.topic_index(topics::DEPTH).unwrap();
    let mut frames = 0;
    for m in b.messages() {
        let m = m.unwrap();
        if m.topic != depth_topic {
            continue;
        }
        let img = Image::decode(&m.data).unwrap();
        assert_eq!(img.is_bigendian, 1);
        assert_eq!(img.encoding, "16UC1");
        let (_, _, want) = read_depth_file(&folder.frames[frames].depth).unwrap();
        let DepthData::U16(got) = decode_depth(&img).unwrap().data else {
            panic!("16UC1 decodes to u16")
        };
        assert_eq!(got, want);
        assert!(want.iter().any(|&d| d > 5000), "slambook has far depth");
        let stamp = img.header.stamp.to_nanos();
        assert_eq!(
            stamp - 1_765_000_000_000_000_000,
            1_000_000 + frames as i64 * 100_000_000
        );
        frames += 1;
    }
    assert_eq!(frames, folder.frames.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A missing or malformed folder is an error naming the file, not a panic.
#[test]
fn bad_rgbd_folder_is_a_clear_error() {
    let dir = temp_dir("synth", "badrgbd");
    let err = RgbdFolder::load(&dir).unwrap_err().to_string();
    assert!(err.contains("intrinsics.json"), "{err}");
    std::fs::write(dir.join("intrinsics.json"), "{\"width\": 3}").unwrap();
    let err = RgbdFolder::load(&dir).unwrap_err().to_string();
    assert!(err.contains("intrinsics.json"), "{err}");
    std::fs::write(dir.join("depth.pgm"), b"P5 4 4 65535\n\x00").unwrap();
    let err = read_depth_file(&dir.join("depth.pgm"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("depth.pgm") && err.contains("needs"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
