//! A folder of synthetic episodes (the committed samples, training sets, benchmark bags) and the
//! choice of container per episode.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::episode::{LayoutRange, set_layouts};
use super::record::Manifest;
use super::{SynthError, SynthSettings, write_episode};
use crate::bag::{
    BagWriter, McapCompression, McapWriter, McapWriterOptions, Rosbag2Sqlite3Writer,
    Sqlite3WriterOptions,
};

/// Container of a written bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Container {
    /// rosbag2 directory, sqlite3 storage (metadata.yaml + .db3).
    Sqlite3,
    /// Bare `.mcap` file (zstd chunks, ros2msg schemas).
    Mcap,
}

/// A bag writer of either container; `finish` renames the bag into place.
pub enum AnyWriter {
    Sqlite3(Rosbag2Sqlite3Writer),
    Mcap(McapWriter),
}

impl AnyWriter {
    /// `compress`: message-level zstd (sqlite3) or zstd chunks (MCAP).
    pub fn create(
        path: &Path,
        container: Container,
        compress: bool,
        overwrite: bool,
    ) -> Result<AnyWriter, SynthError> {
        Ok(match container {
            Container::Sqlite3 => AnyWriter::Sqlite3(Rosbag2Sqlite3Writer::create(
                path,
                Sqlite3WriterOptions {
                    zstd_message_level: compress.then_some(9),
                    overwrite,
                    ..Default::default()
                },
            )?),
            Container::Mcap => AnyWriter::Mcap(McapWriter::create(
                path,
                McapWriterOptions {
                    compression: if compress {
                        McapCompression::Zstd
                    } else {
                        McapCompression::None
                    },
                    overwrite,
                    ..Default::default()
                },
            )?),
        })
    }

    pub fn sink(&mut self) -> &mut dyn BagWriter {
        match self {
            AnyWriter::Sqlite3(w) => w,
            AnyWriter::Mcap(w) => w,
        }
    }

    pub fn finish(self) -> Result<PathBuf, SynthError> {
        Ok(match self {
            AnyWriter::Sqlite3(w) => w.finish()?,
            AnyWriter::Mcap(w) => w.finish()?,
        })
    }
}

/// Which container each episode of a set gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetFormat {
    All(Container),
    /// Even episodes sqlite3, odd ones MCAP.
    Alternate,
}

/// How a set is made.
#[derive(Debug, Clone, PartialEq)]
pub struct SetOptions {
    pub episodes: usize,
    pub seed: u64,
    pub format: SetFormat,
    pub compress: bool,
    pub overwrite: bool,
    pub settings: SynthSettings,
}

/// `manifest.json` of a set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SetManifest {
    pub generator: String,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub duration_s: f64,
    pub camera_hz: f64,
    /// Written only when the layouts move (`--layout seen|novel`).
    #[serde(skip_serializing_if = "is_fixed")]
    pub layout: LayoutRange,
    /// Written only when the target is drawn (`--target-marker`).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub target_marker: bool,
    pub episodes: BTreeMap<String, Manifest>,
}

fn is_fixed(range: &LayoutRange) -> bool {
    *range == LayoutRange::Fixed
}

/// Writes episodes `episode_000`, `episode_001.mcap`, ... and `manifest.json` into `out`;
/// `progress` is called after each episode with the bag's path.
pub fn write_set(
    out: &Path,
    options: &SetOptions,
    mut progress: impl FnMut(&Path),
) -> Result<SetManifest, SynthError> {
    std::fs::create_dir_all(out)?;
    let s = &options.settings;
    let layouts = set_layouts(options.seed, options.episodes, s.layout, s.target_marker);
    let mut episodes = BTreeMap::new();
    for (i, (layout, shift)) in layouts.into_iter().enumerate() {
        let container = match options.format {
            SetFormat::All(c) => c,
            SetFormat::Alternate if i % 2 == 0 => Container::Sqlite3,
            SetFormat::Alternate => Container::Mcap,
        };
        let name = match container {
            Container::Sqlite3 => format!("episode_{i:03}"),
            Container::Mcap => format!("episode_{i:03}.mcap"),
        };
        let mut settings = options.settings.clone();
        settings.start_ns += i as i64 * 60_000_000_000;
        let mut writer = AnyWriter::create(
            &out.join(&name),
            container,
            options.compress,
            options.overwrite,
        )?;
        let seed = options.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
        let mut manifest = write_episode(writer.sink(), &settings, &layout, seed)?;
        manifest.layout_shift = shift;
        let path = writer.finish()?;
        progress(&path);
        episodes.insert(name, manifest);
    }
    let s = &options.settings;
    let manifest = SetManifest {
        generator: "canopy-synth".into(),
        seed: options.seed,
        width: s.camera.width,
        height: s.camera.height,
        duration_s: s.duration_s,
        camera_hz: s.rates.camera_hz,
        layout: s.layout,
        target_marker: s.target_marker,
        episodes,
    };
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| SynthError::Recorder(e.to_string()))?
        + "\n";
    let path = out.join("manifest.json");
    let tmp = out.join("manifest.json.tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, &path)?;
    Ok(manifest)
}
