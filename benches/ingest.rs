//! Ingest throughput (frames/s) on synthetic bags at 640x480 and 1280x720, N = 256, beside the
//! Python peer (rosbags + numpy + Open3D exact FPS, tests/python/ingest_peer.py) on the same bag.
//!
//!   CANOPY_BENCH_PYTHON=/path/to/venv/bin/python cargo bench --bench ingest
//!
//! (without CANOPY_BENCH_PYTHON only canopy is timed). Bags: `canopy-synth` scenes, camera at
//! 10 Hz so every depth frame is a tick, 3 s (31 frames), sqlite3 without compression.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use canopy::config::Pipeline;
use canopy::ingest::ingest_bag;
use canopy::synth::SynthSettings;
use canopy::synth::camera::Pinhole;
use canopy::synth::set::{Container, SetFormat, SetOptions, write_set};

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = std::env::temp_dir().join(format!("canopy-bench-ingest-{}", std::process::id()));
    let pipeline_path = root.join("pipelines/sample.toml");
    let mut pipeline = Pipeline::load(&pipeline_path).expect("sample pipeline");
    pipeline.ingest.color_topic = None;
    let python = std::env::var("CANOPY_BENCH_PYTHON").ok();
    println!("| size | frames | canopy frames/s | python peer frames/s | ratio |");
    println!("|---|---|---|---|---|");
    for (w, h) in [(640u32, 480u32), (1280, 720)] {
        let dir = tmp.join(format!("{w}x{h}"));
        let mut settings = SynthSettings::sample();
        settings.camera = Pinhole::d415(w, h);
        settings.rates.camera_hz = 10.0;
        settings.with_color = false;
        let options = SetOptions {
            episodes: 1,
            seed: 7,
            format: SetFormat::All(Container::Sqlite3),
            compress: false,
            overwrite: true,
            settings,
        };
        write_set(&dir, &options, |_| {}).expect("bench bag");
        let bag = dir.join("episode_000");
        // Warm the page cache, then time the best of 3.
        let _ = ingest_bag(&bag, &pipeline.ingest, || {}).expect("ingest");
        let mut best = f64::INFINITY;
        let mut frames = 0;
        for _ in 0..3 {
            let t = Instant::now();
            let mut n = 0;
            ingest_bag(&bag, &pipeline.ingest, || n += 1).expect("ingest");
            best = best.min(t.elapsed().as_secs_f64());
            frames = n;
        }
        let ours = frames as f64 / best;
        let peer = python.as_ref().map(|py| {
            let mut best = f64::INFINITY;
            let mut n = 0.0;
            for _ in 0..2 {
                let out = Command::new(py)
                    .arg(root.join("tests/python/ingest_peer.py"))
                    .arg(&bag)
                    // The peer reads n_points, depth range and crop from the same file.
                    .arg(&pipeline_path)
                    .output()
                    .expect("python peer");
                assert!(
                    out.status.success(),
                    "{}",
                    String::from_utf8_lossy(&out.stderr)
                );
                let text = String::from_utf8_lossy(&out.stdout);
                let v: Vec<f64> = text
                    .split_whitespace()
                    .filter_map(|s| s.parse().ok())
                    .collect();
                n = v[0];
                best = best.min(v[1]);
            }
            n / best
        });
        match peer {
            Some(p) => println!(
                "| {w}x{h} | {frames} | {ours:.1} | {p:.1} | {:.1}x |",
                ours / p
            ),
            None => println!("| {w}x{h} | {frames} | {ours:.1} | (set CANOPY_BENCH_PYTHON) | |"),
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
