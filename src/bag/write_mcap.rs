//! A bare `.mcap` writer in the `ros2` profile: one `ros2msg` schema per type (the message
//! definition text), channels with message encoding `cdr`, compressed chunks (zstd by
//! default), message indexes and a summary with statistics, so that third-party readers
//! (`mcap` CLI, Foxglove, `mcap-ros2-support`, `rosbags`) decode it.
//!
//! Output is a pure function of the calls (single-threaded compression, no clock): written
//! to `.<name>.partial` beside the destination and renamed when complete.

use super::write_common::{self, offered_qos};
use super::{BagError, BagWriter, normalize_type_name};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum McapCompression {
    None,
    Zstd,
    Lz4,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapWriterOptions {
    pub compression: McapCompression,
    /// Target uncompressed chunk size, bytes.
    pub chunk_size: u64,
    /// Replace an existing file at the destination (only once the new one is complete).
    pub overwrite: bool,
}

impl Default for McapWriterOptions {
    fn default() -> Self {
        McapWriterOptions {
            compression: McapCompression::Zstd,
            chunk_size: 4 << 20,
            overwrite: false,
        }
    }
}

struct Channel {
    id: u16,
    sequence: u32,
}

pub struct McapWriter {
    final_path: PathBuf,
    partial_path: PathBuf,
    overwrite: bool,
    // Boxed: the mcap writer is large, and this struct gets moved around (enums, Vecs).
    writer: Option<Box<mcap::Writer<BufWriter<std::fs::File>>>>,
    channels: Vec<Channel>,
    names: Vec<String>,
    done: bool,
}

impl McapWriter {
    /// Starts an MCAP file that will appear at `path` when [`McapWriter::finish`] succeeds.
    pub fn create(path: impl AsRef<Path>, options: McapWriterOptions) -> Result<Self, BagError> {
        let final_path = path.as_ref().to_path_buf();
        let partial_path = write_common::partial_path(&final_path)?;
        write_common::prepare(&final_path, &partial_path, options.overwrite)?;
        let file =
            std::fs::File::create(&partial_path).map_err(|e| BagError::io(&partial_path, e))?;
        let compression = match options.compression {
            McapCompression::None => None,
            McapCompression::Zstd => Some(mcap::Compression::Zstd),
            McapCompression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(format!(
                "canopy {} (mcap-rust {})",
                env!("CARGO_PKG_VERSION"),
                mcap::VERSION
            ))
            .compression(compression)
            // Multi-threaded zstd output may depend on the machine's core count.
            .compression_threads(0)
            .chunk_size(Some(options.chunk_size.max(1)))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| BagError::Mcap {
                path: final_path.clone(),
                at: None,
                source,
            })?;
        Ok(McapWriter {
            final_path,
            partial_path,
            overwrite: options.overwrite,
            writer: Some(Box::new(writer)),
            channels: Vec::new(),
            names: Vec::new(),
            done: false,
        })
    }

    fn mcap_err(&self, source: mcap::McapError) -> BagError {
        BagError::Mcap {
            path: self.final_path.clone(),
            at: None,
            source,
        }
    }

    fn writer(&mut self) -> Result<&mut mcap::Writer<BufWriter<std::fs::File>>, BagError> {
        let path = self.final_path.clone();
        self.writer
            .as_deref_mut()
            .ok_or_else(|| BagError::write(path, "the writer is closed"))
    }

    /// Declares a topic: a `ros2msg` schema named by the (normalized) type with the definition
    /// text, and a `cdr` channel. Returns its handle for [`McapWriter::write`].
    pub fn add_topic(
        &mut self,
        name: &str,
        type_name: &str,
        definition: &str,
    ) -> Result<usize, BagError> {
        if name.is_empty() {
            return Err(BagError::write(&self.final_path, "empty topic name"));
        }
        if self.names.iter().any(|n| n == name) {
            return Err(BagError::write(
                &self.final_path,
                format!("topic '{name}' added twice"),
            ));
        }
        let type_name = normalize_type_name(type_name);
        let metadata = BTreeMap::from([("offered_qos_profiles".to_string(), offered_qos(name))]);
        let writer = self.writer()?;
        let ids = writer
            .add_schema(&type_name, "ros2msg", definition.as_bytes())
            .and_then(|schema| writer.add_channel(schema, name, "cdr", &metadata));
        let id = ids.map_err(|e| self.mcap_err(e))?;
        self.channels.push(Channel { id, sequence: 0 });
        self.names.push(name.to_string());
        Ok(self.channels.len() - 1)
    }

    /// Appends one message; its publish time is its log time.
    pub fn write(&mut self, topic: usize, log_time_ns: i64, data: &[u8]) -> Result<(), BagError> {
        self.write_with_publish_time(topic, log_time_ns, log_time_ns, data)
    }

    /// Appends one message with a separate publish time (ns, both non-negative).
    pub fn write_with_publish_time(
        &mut self,
        topic: usize,
        log_time_ns: i64,
        publish_time_ns: i64,
        data: &[u8],
    ) -> Result<(), BagError> {
        let (Ok(log_time), Ok(publish_time)) =
            (u64::try_from(log_time_ns), u64::try_from(publish_time_ns))
        else {
            return Err(BagError::write(
                &self.final_path,
                format!("negative time ({log_time_ns}, {publish_time_ns}) cannot go into MCAP"),
            ));
        };
        let Some(ch) = self.channels.get(topic) else {
            return Err(BagError::write(
                &self.final_path,
                format!("unknown topic handle {topic}"),
            ));
        };
        let (channel_id, sequence) = (ch.id, ch.sequence);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time,
        };
        let result = self.writer()?.write_to_known_channel(&header, data);
        result.map_err(|e| self.mcap_err(e))?;
        if let Some(ch) = self.channels.get_mut(topic) {
            ch.sequence = ch.sequence.wrapping_add(1);
        }
        Ok(())
    }

    /// Writes the summary and footer, syncs and renames the file into place; returns its path.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        let mut writer = *self
            .writer
            .take()
            .ok_or_else(|| BagError::write(&self.final_path, "the writer is closed"))?;
        writer.finish().map_err(|e| self.mcap_err(e))?;
        let file = writer
            .into_inner()
            .into_inner()
            .map_err(|e| BagError::io(&self.partial_path, e.into_error()))?;
        file.sync_all()
            .map_err(|e| BagError::io(&self.partial_path, e))?;
        drop(file);
        write_common::commit(&self.partial_path, &self.final_path, self.overwrite)?;
        self.done = true;
        Ok(self.final_path.clone())
    }
}

impl Drop for McapWriter {
    fn drop(&mut self) {
        if !self.done {
            drop(self.writer.take());
            let _ = write_common::remove_any(&self.partial_path);
        }
    }
}

impl BagWriter for McapWriter {
    fn add_topic(
        &mut self,
        name: &str,
        type_name: &str,
        definition: &str,
    ) -> Result<usize, BagError> {
        McapWriter::add_topic(self, name, type_name, definition)
    }

    fn write(&mut self, topic: usize, log_time_ns: i64, data: &[u8]) -> Result<(), BagError> {
        McapWriter::write(self, topic, log_time_ns, data)
    }
}
