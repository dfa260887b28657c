//! `canopy-synth`: seeded synthetic demonstrations (or packed real RGB-D frames) as ROS 2 bags.
//!
//!   canopy-synth --out DIR [--episodes N] [--seed S] [--format sqlite3|mcap|alternate]
//!                [--layout fixed|seen|novel] [--target-marker] ...
//!   canopy-synth --rgbd FOLDER --out BAG [--format sqlite3|mcap]

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use canopy::geometry::{Quat, Se3};
use canopy::synth::camera::Pinhole;
use canopy::synth::rgbd::{PackSettings, RgbdFolder, write_rgbd};
use canopy::synth::set::{AnyWriter, Container, SetFormat, SetOptions, write_set};
use canopy::synth::{LayoutRange, SynthSettings};

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Format {
    /// rosbag2 directory with sqlite3 storage (metadata.yaml + .db3).
    Sqlite3,
    /// Bare .mcap file (zstd chunks, ros2msg schemas).
    Mcap,
    /// Even episodes sqlite3, odd ones MCAP (--rgbd: by the output's extension).
    Alternate,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Layout {
    /// Every episode's block and target drawn on the table as in the samples; clutter fixed.
    Fixed,
    /// The task layout (block, target, clutter) moved by an SE(2) of the table from the training
    /// range: |yaw| <= 15 deg about (0.55, 0), shift <= 3 cm.
    Seen,
    /// Moved by an SE(2) outside the training range: |yaw| 25-40 deg, shift 5-7 cm.
    Novel,
}

#[derive(Parser)]
#[command(
    name = "canopy-synth",
    version,
    about = "Write seeded synthetic demonstrations (or packed real RGB-D frames) as ROS 2 bags"
)]
struct Args {
    /// Output folder (scene mode) or output bag path (with --rgbd).
    #[arg(long, short = 'o')]
    out: PathBuf,
    /// Pack this folder of real RGB-D frames (intrinsics.json + depth/ + color/) instead.
    #[arg(long)]
    rgbd: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "alternate")]
    format: Format,
    #[arg(long, default_value_t = 4)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 320)]
    width: u32,
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Episode length (s).
    #[arg(long, default_value_t = 3.0)]
    duration_s: f64,
    /// Camera rate (Hz); default 15 (scene) or 10 (--rgbd: one frame per tick).
    #[arg(long)]
    camera_hz: Option<f64>,
    /// No colour stream (scene mode).
    #[arg(long)]
    no_color: bool,
    /// Per-episode SE(2) of the task layout (scene mode): the paper's seen / novel scenes.
    #[arg(long, value_enum, default_value = "fixed")]
    layout: Layout,
    /// Draw the place target (scene mode): a yellow frame on the table around the spot where
    /// the block is placed, 2 cm high.
    #[arg(long)]
    target_marker: bool,
    /// Store messages uncompressed (default: sqlite3 message-level zstd, MCAP zstd chunks).
    #[arg(long)]
    no_compression: bool,
    /// Re-express every pose and the camera extrinsic in a moved base frame G:
    /// "tx ty tz qx qy qz qw" (the images stay the same). With --rgbd: the camera extrinsic.
    #[arg(long, allow_hyphen_values = true)]
    base_transform: Option<String>,
    /// Also write the generator's values of every message (scene mode): per episode and topic,
    /// in write order, what the generator put into each message (scripted poses, widths,
    /// intrinsics, the camera extrinsic, hashes of the rendered pixels), for
    /// `tests/python/check_samples.py --values`.
    #[arg(long)]
    values_out: Option<PathBuf>,
    /// Replace existing outputs.
    #[arg(long)]
    overwrite: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("canopy-synth: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn parse_transform(text: &str) -> anyhow::Result<Se3> {
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|s| s.parse::<f64>())
        .collect::<Result<_, _>>()
        .context("--base-transform: expected 7 numbers \"tx ty tz qx qy qz qw\"")?;
    let [tx, ty, tz, qx, qy, qz, qw] = v[..] else {
        bail!("--base-transform: expected 7 numbers, got {}", v.len());
    };
    let q = Quat::from_array_xyzw([qx, qy, qz, qw])
        .normalized()
        .context("--base-transform: quaternion")?;
    Ok(Se3::from_quat_translation(&q, [tx, ty, tz]))
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    let started = Instant::now();
    let base_transform = match &args.base_transform {
        Some(t) => parse_transform(t)?,
        None => Se3::identity(),
    };
    let compress = !args.no_compression;

    if let Some(folder) = &args.rgbd {
        if args.values_out.is_some() {
            bail!(
                "--values-out is for scene mode: a packed folder's values are its own files \
                 (tests/python/check_samples.py --rgbd compares with them)"
            );
        }
        if args.layout != Layout::Fixed || args.target_marker {
            bail!("--layout and --target-marker are for scene mode: a packed folder is recorded");
        }
        let folder = RgbdFolder::load(folder)?;
        let container = match args.format {
            Format::Sqlite3 => Container::Sqlite3,
            Format::Mcap => Container::Mcap,
            Format::Alternate if args.out.extension().is_some_and(|e| e == "mcap") => {
                Container::Mcap
            }
            Format::Alternate => Container::Sqlite3,
        };
        let settings = PackSettings {
            camera_hz: args.camera_hz.unwrap_or(10.0),
            camera_to_base: base_transform,
            ..Default::default()
        };
        let mut writer = AnyWriter::create(&args.out, container, compress, args.overwrite)?;
        write_rgbd(writer.sink(), &folder, &settings)?;
        let path = writer.finish()?;
        if !args.quiet {
            println!(
                "canopy-synth: packed {} frames of {} into {} ({:.1} s)",
                folder.frames.len(),
                folder.dir.display(),
                path.display(),
                started.elapsed().as_secs_f64()
            );
        }
        return Ok(());
    }

    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut settings = SynthSettings::sample();
    settings.camera = Pinhole::d415(args.width, args.height);
    settings.duration_s = args.duration_s;
    if let Some(hz) = args.camera_hz {
        settings.rates.camera_hz = hz;
    }
    settings.with_color = !args.no_color;
    settings.base_transform = base_transform;
    settings.layout = match args.layout {
        Layout::Fixed => LayoutRange::Fixed,
        Layout::Seen => LayoutRange::Seen,
        Layout::Novel => LayoutRange::Novel,
    };
    settings.target_marker = args.target_marker;
    let options = SetOptions {
        episodes: args.episodes,
        seed: args.seed,
        format: match args.format {
            Format::Sqlite3 => SetFormat::All(Container::Sqlite3),
            Format::Mcap => SetFormat::All(Container::Mcap),
            Format::Alternate => SetFormat::Alternate,
        },
        compress,
        overwrite: args.overwrite,
        settings,
    };

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.episodes as u64).with_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} episodes {elapsed}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    };
    bar.set_prefix("canopy-synth");
    let mut bytes = 0u64;
    let manifest = write_set(&args.out, &options, |path| {
        bytes += size_of(path);
        bar.inc(1);
    })
    .with_context(|| format!("writing {}", args.out.display()))?;
    bar.finish_and_clear();
    if let Some(path) = &args.values_out {
        let episodes: serde_json::Map<String, serde_json::Value> = manifest
            .episodes
            .iter()
            .map(|(name, m)| (name.clone(), serde_json::json!(m.values)))
            .collect();
        let values = serde_json::json!({
            "generator": "canopy-synth",
            "seed": args.seed,
            "episodes": episodes,
        });
        let text = serde_json::to_string(&values).context("serializing the values")?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    if !args.quiet {
        println!(
            "canopy-synth: {} episodes ({}x{}, {:.1} s each) in {}: {:.1} MiB, {:.1} s",
            args.episodes,
            args.width,
            args.height,
            args.duration_s,
            args.out.display(),
            bytes as f64 / (1 << 20) as f64,
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn size_of(path: &Path) -> u64 {
    if path.is_dir() {
        std::fs::read_dir(path)
            .map(|rd| rd.filter_map(|e| e.ok()).map(|e| size_of(&e.path())).sum())
            .unwrap_or(0)
    } else {
        std::fs::metadata(path).map(|m| m.len()).unwrap_or(0)
    }
}
