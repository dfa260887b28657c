//! `bag::info`: what `ros2 bag info` prints, from the storage itself, plus warnings wherever
//! `metadata.yaml`'s counts or times disagree with the messages (both values given).

use super::{Bag, BagError, BagFile, Layout, TopicInfo, metadata::Compression};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct BagInfo {
    pub path: PathBuf,
    pub layout: Layout,
    pub storage_id: String,
    pub metadata_version: Option<u32>,
    pub ros_distro: Option<String>,
    pub files: Vec<BagFile>,
    /// Storage files plus metadata.yaml, bytes.
    pub size_bytes: u64,
    /// `zstd` or empty.
    pub compression_format: String,
    /// `FILE`, `MESSAGE` or empty.
    pub compression_mode: String,
    /// Messages stored (counted in the storage).
    pub message_count: u64,
    /// Earliest / latest log time of the stored messages, ns (`None` for an empty bag).
    pub start_ns: Option<i64>,
    pub end_ns: Option<i64>,
    pub duration_ns: Option<i64>,
    /// What metadata.yaml claims.
    pub metadata_message_count: Option<u64>,
    pub metadata_start_ns: Option<i64>,
    pub metadata_duration_ns: Option<i64>,
    pub topics: Vec<TopicInfo>,
    pub warnings: Vec<String>,
}

/// Opens the bag at `path` and describes it.
pub fn info(path: impl AsRef<Path>) -> Result<BagInfo, BagError> {
    let bag = super::open(path)?;
    Ok(BagInfo::from_bag(&bag))
}

fn base_name(p: &str) -> &str {
    p.rsplit('/').next().unwrap_or(p)
}

impl BagInfo {
    pub fn from_bag(bag: &Bag) -> BagInfo {
        let files = bag.files().to_vec();
        let start_ns = files.iter().filter_map(|f| f.start_ns).min();
        let end_ns = files.iter().filter_map(|f| f.end_ns).max();
        let duration_ns = match (start_ns, end_ns) {
            (Some(s), Some(e)) => Some(e.saturating_sub(s)),
            _ => None,
        };
        let message_count = bag.message_count();
        let mut warnings = bag.warnings().to_vec();
        let meta = bag.metadata();
        let (compression_format, compression_mode) = match (meta, bag.compression()) {
            (Some(m), _) => (m.compression_format.clone(), m.compression_mode.clone()),
            (None, Compression::ZstdFile) => ("zstd".to_string(), "FILE".to_string()),
            (None, _) => (String::new(), String::new()),
        };
        if let Some(m) = meta {
            for t in bag.topics() {
                if let Some(mc) = t.metadata_count
                    && mc != t.message_count
                {
                    warnings.push(format!(
                        "topic '{}': metadata.yaml says {mc} messages, the storage has {}",
                        t.name, t.message_count
                    ));
                }
            }
            if m.message_count != message_count {
                warnings.push(format!(
                    "message count: metadata.yaml says {}, the storage has {message_count}",
                    m.message_count
                ));
            }
            if let (Some(s), Some(d)) = (start_ns, duration_ns) {
                let ms = m.starting_time.nanoseconds_since_epoch;
                let md = m.duration.nanoseconds;
                if ms != s {
                    warnings.push(format!(
                        "start time: metadata.yaml says {ms} ns, the first message is at {s} ns"
                    ));
                }
                if md != d {
                    warnings.push(format!(
                        "duration: metadata.yaml says {md} ns, the messages span {d} ns"
                    ));
                }
            }
            for mf in &m.files {
                let found = files.iter().find(|f| {
                    f.path
                        .file_name()
                        .is_some_and(|n| n.to_string_lossy() == base_name(&mf.path))
                });
                if let Some(f) = found
                    && f.message_count != mf.message_count
                {
                    warnings.push(format!(
                        "file '{}': metadata.yaml says {} messages, the file has {}",
                        mf.path, mf.message_count, f.message_count
                    ));
                }
            }
        }
        let metadata_size = bag
            .metadata_path()
            .and_then(|p| std::fs::metadata(p).ok())
            .map_or(0, |m| m.len());
        let size_bytes = files
            .iter()
            .fold(metadata_size, |a, f| a.saturating_add(f.size_bytes));
        BagInfo {
            path: bag.path().to_path_buf(),
            layout: bag.layout(),
            storage_id: bag.storage_id().to_string(),
            metadata_version: meta.map(|m| m.version),
            ros_distro: bag.ros_distro().map(str::to_string),
            files,
            size_bytes,
            compression_format,
            compression_mode,
            message_count,
            start_ns,
            end_ns,
            duration_ns,
            metadata_message_count: meta.map(|m| m.message_count),
            metadata_start_ns: meta.map(|m| m.starting_time.nanoseconds_since_epoch),
            metadata_duration_ns: meta.map(|m| m.duration.nanoseconds),
            topics: bag.topics().to_vec(),
            warnings,
        }
    }
}

/// `1.5 KiB` style, as `ros2 bag info` prints sizes.
pub fn human_size(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}

/// Days since 1970-01-01 -> (year, month 1-12, day 1-31), proleptic Gregorian.
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// `Apr  2 2020 22:23:55.112411371 (1585866235.112411371)`, in UTC.
pub fn format_time(ns: i64) -> String {
    const MONTHS: [&str; 12] = [
        "Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec",
    ];
    let secs = ns.div_euclid(1_000_000_000);
    let frac = ns.rem_euclid(1_000_000_000);
    let days = secs.div_euclid(86_400);
    let tod = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(days);
    let month = MONTHS
        .get((m as usize).saturating_sub(1))
        .copied()
        .unwrap_or("???");
    format!(
        "{month} {d:>2} {y} {:02}:{:02}:{:02}.{frac:09} ({secs}.{frac:09})",
        tod / 3600,
        (tod / 60) % 60,
        tod % 60
    )
}

/// `4.531096768s`.
pub fn format_duration(ns: i64) -> String {
    let sign = if ns < 0 { "-" } else { "" };
    let a = ns.unsigned_abs();
    format!("{sign}{}.{:09}s", a / 1_000_000_000, a % 1_000_000_000)
}

impl std::fmt::Display for BagInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        const W: usize = 19;
        let pad = " ".repeat(W);
        let mut names = self.files.iter().map(|file| {
            file.path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
        write!(f, "{:<W$}", "Files:")?;
        match names.next() {
            Some(first) => writeln!(f, "{first}")?,
            None => writeln!(f, "(none)")?,
        }
        for n in names {
            writeln!(f, "{pad}{n}")?;
        }
        writeln!(f, "{:<W$}{}", "Bag size:", human_size(self.size_bytes))?;
        writeln!(f, "{:<W$}{}", "Storage id:", self.storage_id)?;
        if let Some(v) = self.metadata_version {
            writeln!(f, "{:<W$}{v}", "Metadata version:")?;
        } else {
            writeln!(f, "{:<W$}(no metadata.yaml)", "Metadata version:")?;
        }
        if let Some(d) = &self.ros_distro {
            writeln!(f, "{:<W$}{d}", "ROS Distro:")?;
        }
        let compression = if self.compression_mode.trim().is_empty()
            || self.compression_mode.eq_ignore_ascii_case("none")
        {
            "none".to_string()
        } else {
            format!("{} ({})", self.compression_format, self.compression_mode)
        };
        writeln!(f, "{:<W$}{compression}", "Compression:")?;
        let dash = || "-".to_string();
        writeln!(
            f,
            "{:<W$}{}",
            "Duration:",
            self.duration_ns.map(format_duration).unwrap_or_else(dash)
        )?;
        writeln!(
            f,
            "{:<W$}{}",
            "Start:",
            self.start_ns.map(format_time).unwrap_or_else(dash)
        )?;
        writeln!(
            f,
            "{:<W$}{}",
            "End:",
            self.end_ns.map(format_time).unwrap_or_else(dash)
        )?;
        writeln!(f, "{:<W$}{}", "Messages:", self.message_count)?;
        write!(f, "{:<W$}", "Topic information:")?;
        if self.topics.is_empty() {
            writeln!(f, "(none)")?;
        }
        for (i, t) in self.topics.iter().enumerate() {
            if i > 0 {
                write!(f, "{pad}")?;
            }
            write!(
                f,
                "Topic: {} | Type: {} | Count: {} | Serialization Format: {}",
                t.name, t.type_name, t.message_count, t.serialization_format
            )?;
            match t.metadata_count {
                Some(mc) if mc != t.message_count => writeln!(f, " | metadata.yaml: {mc}")?,
                _ => writeln!(f)?,
            }
        }
        for (i, w) in self.warnings.iter().enumerate() {
            let label = if i == 0 { "Warnings:" } else { "" };
            writeln!(f, "{label:<W$}{w}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_formats() {
        assert_eq!(
            format_time(1_585_866_235_112_411_371),
            "Apr  2 2020 22:23:55.112411371 (1585866235.112411371)"
        );
        assert_eq!(
            format_time(0),
            "Jan  1 1970 00:00:00.000000000 (0.000000000)"
        );
        assert_eq!(
            format_time(951_782_400_000_000_000),
            "Feb 29 2000 00:00:00.000000000 (951782400.000000000)"
        );
        assert_eq!(format_duration(4_531_096_768), "4.531096768s");
        assert_eq!(format_duration(-5), "-0.000000005s");
        assert_eq!(human_size(28_672), "28.0 KiB");
        assert_eq!(human_size(12), "12 B");
    }
}
