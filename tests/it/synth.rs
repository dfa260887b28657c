//! The sample generator: regenerating the committed samples is byte-identical, rendered depth
//! deprojects onto the scene's surfaces, the demonstration does what it claims, and packed real
//! frames keep their depth values through big-endian 16UC1.

use crate::support::{repo, temp_dir};
use std::path::Path;

use canopy::bag;
use canopy::geometry::Se3;
use canopy::geometry::{mat3_mul_vec, mat3_transpose, norm, vec3_sub};
use canopy::msg::{DepthData, Image, RosMessage, decode_depth};
use canopy::synth::camera::{DepthNoise, pixel_to_base, render};
use canopy::synth::demo::{
    Demo, GRIPPER_CLOSED_M, GRIPPER_OPEN_M, layout_scene_at, marker_is_clear, scene_at,
    static_scene, target_marker,
};
use canopy::synth::rgbd::{PackSettings, RgbdFolder, read_depth_file, write_rgbd};
use canopy::synth::scene::SceneBox;
use canopy::synth::set::{AnyWriter, Container, SetFormat, SetOptions, write_set};
use canopy::synth::{LayoutRange, SynthSettings, random_layout, set_layouts, topics};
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

// ---- Layouts that move per episode and the place-target marker (issue 11, "Build" 4) ----

/// The sample crop box (pipelines/sample.toml `[ingest] crop_min`, `crop_max`).
fn sample_crop() -> ([f64; 3], [f64; 3]) {
    let p = canopy::config::Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    (p.ingest.crop_min, p.ingest.crop_max)
}

fn box_corners(b: &SceneBox) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let local = [sx * b.half[0], sy * b.half[1], sz * b.half[2]];
                let r = canopy::geometry::mat3_mul_vec(&b.rotation, &local);
                out.push(canopy::geometry::vec3_add(&b.center, &r));
            }
        }
    }
    out
}

#[test]
fn layout_draws_stay_in_their_ranges() {
    use canopy::synth::episode::{LAYOUT_PIVOT, NOVEL_SHIFT_M, NOVEL_YAW_DEG};
    use canopy::synth::episode::{SEEN_MAX_SHIFT_M, SEEN_MAX_YAW_DEG};
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    assert_eq!(LayoutRange::Fixed.draw(&mut rng), None);
    let (mut yaw_max, mut r_max) = (0.0f64, 0.0f64);
    let mut positive = 0;
    for _ in 0..500 {
        let s = LayoutRange::Seen.draw(&mut rng).unwrap();
        let (yaw, r) = (
            s.yaw.to_degrees().abs(),
            norm(&[s.shift_xy[0], s.shift_xy[1], 0.0]),
        );
        assert!(yaw <= SEEN_MAX_YAW_DEG && r <= SEEN_MAX_SHIFT_M, "{s:?}");
        (yaw_max, r_max) = (yaw_max.max(yaw), r_max.max(r));
        positive += usize::from(s.yaw > 0.0);
        // A rotation about the pivot, then the shift: the pivot goes to pivot + shift.
        let g = s.se3();
        let c = g.apply_point(&[LAYOUT_PIVOT[0], LAYOUT_PIVOT[1], 0.0]);
        assert!((c[0] - LAYOUT_PIVOT[0] - s.shift_xy[0]).abs() < 1e-15);
        assert!((c[1] - LAYOUT_PIVOT[1] - s.shift_xy[1]).abs() < 1e-15);
        assert_eq!(c[2], 0.0);
        assert!((canopy::geometry::yaw_of(&g.rotation) - s.yaw).abs() < 1e-15);
    }
    // The draws fill the range, both turning ways.
    assert!(yaw_max > 14.8 && r_max > 0.0299, "{yaw_max} {r_max}");
    assert!((200..300).contains(&positive), "{positive}");
    let mut positive = 0;
    for _ in 0..500 {
        let s = LayoutRange::Novel.draw(&mut rng).unwrap();
        let (yaw, r) = (
            s.yaw.to_degrees().abs(),
            norm(&[s.shift_xy[0], s.shift_xy[1], 0.0]),
        );
        assert!((NOVEL_YAW_DEG[0]..NOVEL_YAW_DEG[1]).contains(&yaw), "{s:?}");
        assert!((NOVEL_SHIFT_M[0]..NOVEL_SHIFT_M[1]).contains(&r), "{s:?}");
        // Outside the seen range in both yaw and position.
        assert!(yaw > SEEN_MAX_YAW_DEG + 9.9 && r > SEEN_MAX_SHIFT_M + 0.0199);
        positive += usize::from(s.yaw > 0.0);
    }
    assert!((200..300).contains(&positive), "{positive}");
}

/// Every layout of the seen and novel ranges keeps the block, the target marker and the placed
/// block above the crop floor inside the sample crop box, and the marker clear of the block, the
/// fingers and the clutter; without the redraws about a third of the layouts would put the
/// marker under the block or the fingers.
#[test]
fn moved_layouts_stay_inside_the_crop_box() {
    let (lo, hi) = sample_crop();
    for range in [LayoutRange::Fixed, LayoutRange::Seen, LayoutRange::Novel] {
        for (layout, _) in set_layouts(7, 300, range, true) {
            assert!(marker_is_clear(&layout), "{layout:?}");
            let demo = Demo::new(layout, 3.0);
            let mut boxes = target_marker(&layout);
            let start = layout_scene_at(&layout, &demo.state(0.0), false);
            let end = layout_scene_at(&layout, &demo.state(3.0), false);
            // The T-block's two boxes at rest and placed (after the 4 static boxes).
            boxes.extend_from_slice(&start.boxes[4..6]);
            boxes.extend_from_slice(&end.boxes[4..6]);
            for b in &boxes {
                for p in box_corners(b) {
                    let inside = (0..2).all(|i| lo[i] <= p[i] && p[i] <= hi[i]);
                    assert!(
                        inside,
                        "{range:?}: corner {p:?} outside the crop {lo:?} {hi:?}"
                    );
                }
                // Every box's top is above the crop floor: its points are kept.
                assert!(b.center[2] + b.half[2] > lo[2] + 0.005, "{b:?}");
            }
        }
    }
    let clear = set_layouts(7, 300, LayoutRange::Fixed, false)
        .iter()
        .filter(|(l, _)| marker_is_clear(l))
        .count();
    // Measured: 196 of 300 clear without the redraws.
    assert!((180..215).contains(&clear), "{clear}");
}

fn ee_poses(manifest: &canopy::synth::set::SetManifest, name: &str) -> Vec<(i64, Se3)> {
    manifest.episodes[name].values[topics::EE_POSE]
        .iter()
        .map(|v| {
            let stamp = v["stamp_ns"].as_i64().unwrap();
            let t: [f64; 3] = serde_json::from_value(v["position"].clone()).unwrap();
            let r: [[f64; 3]; 3] = serde_json::from_value(v["rotation"].clone()).unwrap();
            (stamp, Se3::new(r, t))
        })
        .collect()
}

fn small_set(out: &Path, range: LayoutRange, marker: bool) -> canopy::synth::set::SetManifest {
    let mut settings = SynthSettings::sample();
    settings.camera = canopy::synth::camera::Pinhole::d415(64, 48);
    settings.layout = range;
    settings.target_marker = marker;
    let options = SetOptions {
        episodes: 2,
        seed: 5,
        format: SetFormat::Alternate,
        compress: true,
        overwrite: false,
        settings,
    };
    write_set(out, &options, |_| {}).unwrap()
}

/// A seen (or novel) set's episodes are the fixed set's, moved by their drawn SE(2): the same
/// block and target draws, and from the first hover on (0.2 of the episode: before it the TCP
/// leaves the robot's home, which stays) every published EE pose is G times the fixed one.
#[test]
fn moved_layouts_move_the_scripted_poses_by_their_se2() {
    let fixed_out = temp_dir("synth", "layout-fixed");
    let fixed = small_set(&fixed_out, LayoutRange::Fixed, true);
    for range in [LayoutRange::Seen, LayoutRange::Novel] {
        let out = temp_dir("synth", &format!("layout-{range:?}"));
        let moved = small_set(&out, range, true);
        let layouts = set_layouts(5, 2, range, true);
        let base = set_layouts(5, 2, LayoutRange::Fixed, true);
        for (i, name) in ["episode_000", "episode_001.mcap"].into_iter().enumerate() {
            let shift = moved.episodes[name].layout_shift.unwrap();
            assert_eq!(Some(shift), layouts[i].1);
            assert_eq!(fixed.episodes[name].layout_shift, None);
            let g = shift.se3();
            assert_eq!(layouts[i].0, base[i].0.moved(&g));
            assert_eq!(layouts[i].0.clutter, g);
            let start_ns = SynthSettings::sample().start_ns + i as i64 * 60_000_000_000;
            let (a, b) = (ee_poses(&fixed, name), ee_poses(&moved, name));
            assert_eq!(a.len(), b.len());
            let mut checked = 0;
            for ((sa, pa), (sb, pb)) in a.iter().zip(&b) {
                assert_eq!(sa, sb);
                let t = (sa - start_ns) as f64 * 1e-9;
                if t < 0.2 * 3.0 + 1e-6 {
                    continue;
                }
                let want = g.compose(pa);
                let dp = canopy::geometry::vec3_max_abs_diff(&want.translation, &pb.translation);
                let dr = canopy::geometry::mat3_max_abs_diff(&want.rotation, &pb.rotation);
                assert!(
                    dp < 1e-12 && dr < 1e-12,
                    "{range:?} {name} t {t}: {dp} {dr}"
                );
                checked += 1;
            }
            assert!(checked > 110, "{checked}");
            // And the grasp is where the moved block is.
            let grasp = Demo::new(layouts[i].0, 3.0)
                .state(0.41 * 3.0)
                .tcp
                .translation;
            let block = layouts[i].0.block_xy;
            assert!((grasp[0] - block[0]).abs() < 1e-12 && (grasp[1] - block[1]).abs() < 1e-12);
        }
        std::fs::remove_dir_all(&out).unwrap();
    }
    std::fs::remove_dir_all(&fixed_out).unwrap();
}

/// The marker renders: the pixels it changes deproject onto its bars, which sit where the
/// layout's SE(2) moved them, inside the crop box.
#[test]
fn target_marker_renders_where_the_layout_puts_it() {
    let s = SynthSettings::sample();
    let (lo, hi) = sample_crop();
    let noise = DepthNoise {
        sigma_at_1m: 0.0,
        dropout: 0.0,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let base = set_layouts(9, 6, LayoutRange::Fixed, true);
    let mut fewest = usize::MAX;
    for range in [LayoutRange::Fixed, LayoutRange::Seen, LayoutRange::Novel] {
        for (i, (layout, shift)) in set_layouts(9, 6, range, true).into_iter().enumerate() {
            // The marker of the moved layout is the fixed layout's marker moved by G.
            let g = shift.map_or(Se3::identity(), |s| s.se3());
            for (m, f) in target_marker(&layout).iter().zip(target_marker(&base[i].0)) {
                let c = g.apply_point(&f.center);
                assert!(canopy::geometry::vec3_max_abs_diff(&m.center, &c) < 1e-12);
                let r = canopy::geometry::mat3_mul(&g.rotation, &f.rotation);
                assert!(canopy::geometry::mat3_max_abs_diff(&m.rotation, &r) < 1e-12);
            }
            let state = Demo::new(layout, s.duration_s).state(0.0);
            let cam = (&s.camera, &s.camera_to_base);
            let with = layout_scene_at(&layout, &state, true);
            let without = layout_scene_at(&layout, &state, false);
            let fa = render(&with, cam.0, cam.1, 1000.0, &noise, &mut rng);
            let fb = render(&without, cam.0, cam.1, 1000.0, &noise, &mut rng);
            let marker = target_marker(&layout);
            let w = s.camera.width as usize;
            let mut in_crop = 0;
            for (k, (&da, &db)) in fa.depth.iter().zip(&fb.depth).enumerate() {
                if da == db {
                    continue;
                }
                let (u, v) = ((k % w) as f64, (k / w) as f64);
                let p = pixel_to_base(cam.0, cam.1, u, v, f64::from(da) / 1000.0);
                let d = marker
                    .iter()
                    .map(|b| box_surface_distance(b, p))
                    .fold(f64::INFINITY, f64::min);
                assert!(d < 1e-3, "{range:?} {i}: pixel {k} {d} m off the marker");
                in_crop += usize::from((0..3).all(|j| lo[j] <= p[j] && p[j] <= hi[j]));
                let rgb = &fa.rgb[3 * k..3 * k + 3];
                // Yellow in light and shade (shading scales the channels together).
                let [r, g, b] = [rgb[0], rgb[1], rgb[2]].map(u32::from);
                assert!(r >= g && g > 3 * b && r > 60, "yellow: {rgb:?}");
            }
            fewest = fewest.min(in_crop);
        }
    }
    // Measured: at least 772 marker points inside the crop in each of the 18 layouts.
    assert!(fewest >= 700, "{fewest} marker points in the crop");
}

/// The new options keep a set reproducible and say what they did in `manifest.json`.
#[test]
fn moved_layout_sets_are_byte_identical_per_seed() {
    let a = temp_dir("synth", "seen-a");
    let b = temp_dir("synth", "seen-b");
    let f = temp_dir("synth", "seen-fixed");
    small_set(&a, LayoutRange::Seen, true);
    small_set(&b, LayoutRange::Seen, true);
    small_set(&f, LayoutRange::Fixed, false);
    let (ha, hb, hf) = (tree_hashes(&a), tree_hashes(&b), tree_hashes(&f));
    assert_eq!(ha, hb);
    assert_eq!(ha.len(), hf.len());
    // Same files; the messages (and so the .db3, the .mcap and the manifest) differ.
    for (x, y) in ha.iter().zip(&hf) {
        assert_eq!(x.0, y.0);
        assert!(x.0.ends_with("metadata.yaml") || x.1 != y.1, "{}", x.0);
    }
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["layout"], "seen");
    assert_eq!(m["target_marker"], true);
    assert!(m["episodes"]["episode_000"]["layout_shift"]["yaw"].is_f64());
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.join("manifest.json")).unwrap()).unwrap();
    assert!(m.get("layout").is_none() && m.get("target_marker").is_none());
    assert!(m["episodes"]["episode_000"].get("layout_shift").is_none());
    for d in [a, b, f] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
