//! One MCAP file, as a rosbag2 storage file or a bare `.mcap`: chunked or not, zstd / lz4 /
//! uncompressed chunks, with or without a summary section.
//!
//! Opening reads only the summary (footer -> summary section) when it has channels and
//! statistics; otherwise it scans the file once, record by record, to learn channels and
//! counts. Streaming reads the file front to back through the mcap crate's incremental
//! reader: memory follows the largest chunk, never the file size (no memory map).

use super::mcap_check::{check_record, check_summary};
use super::mcap_checked::McapChecked;
use super::mcap_skim::McapSkim;
use super::stream::{HEAD_BYTES, Keep};
use super::{BagError, compression};
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use std::collections::BTreeMap;
use std::io::{BufReader, Read, Seek};
use std::path::{Path, PathBuf};

/// No record, chunk or message may claim more than this: a corrupt length then fails cleanly
/// instead of asking for an absurd allocation. The mcap crate fills a buffer of a compressed
/// chunk's claimed record length before it finds the chunk too short, so this is also the memory
/// a corrupt file can cost: at 1 GiB, a 1.9 KB file took 1 GB (found by tests/it/fuzz.rs). 256 MiB
/// is still 8x a 4K float depth frame.
pub(super) const RECORD_LENGTH_LIMIT: usize = 256 << 20;

/// Bytes handed to a reader per read request, at most. The readers ask for a whole record at
/// once and the buffer is allocated before the read, so a corrupt length (anything below
/// `RECORD_LENGTH_LIMIT`) would cost that much memory before the read finds the file's end:
/// the fuzz harness (tests/it/fuzz.rs) found a 31 KB file that took 436 MB. Read in pieces,
/// the buffer grows only with the bytes the file really has.
const READ_SIZE: usize = 1 << 20;

/// Reads into `buf` (retrying when interrupted: 0 bytes would mean the end of the file).
fn read_some(f: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    loop {
        match f.read(buf) {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            r => return r,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapChannel {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    /// Schema name (the ROS type), empty for schemaless channels.
    pub schema_name: String,
    pub schema_encoding: String,
    /// Schema text (for `ros2msg`, the message definition).
    pub schema_text: Option<String>,
}

/// An opened (and summarized) MCAP file.
#[derive(Debug)]
pub struct McapFile {
    /// The user's file (what errors name).
    pub path: PathBuf,
    /// The file actually read (a decompressed copy for `*.mcap.zstd`).
    read_path: PathBuf,
    pub channels: BTreeMap<u16, McapChannel>,
    /// Messages per channel id.
    pub counts: BTreeMap<u16, u64>,
    /// (min, max) log time, `None` when the file holds no message.
    pub time_range: Option<(u64, u64)>,
    /// The file has a summary section with statistics (counts come from it).
    pub has_summary: bool,
    /// What stopped the scan of a summary-less file early (truncation, corruption).
    pub scan_error: Option<String>,
    /// Why a summary section that is there could not be used (the file was scanned instead).
    pub summary_error: Option<String>,
    pub profile: Option<String>,
    pub library: Option<String>,
    /// The summary counts the file's chunks and indexes every one as uncompressed (or the file
    /// has none): [`McapFile::skim`] can pass over what it does not keep.
    pub skimmable: bool,
}

/// Every CRC the file has is checked: chunks', and the data and summary sections' (a flipped
/// bit in a summary the stream reads past fails the file rather than passing unnoticed).
fn reader_options() -> LinearReaderOptions {
    LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_record_length_limit(RECORD_LENGTH_LIMIT)
}

fn channel_from(ch: &mcap::Channel<'_>) -> McapChannel {
    let (schema_name, schema_encoding, schema_text) = match &ch.schema {
        Some(s) => (
            s.name.clone(),
            s.encoding.clone(),
            Some(String::from_utf8_lossy(&s.data).into_owned()),
        ),
        None => (String::new(), String::new(), None),
    };
    McapChannel {
        id: ch.id,
        topic: ch.topic.clone(),
        message_encoding: ch.message_encoding.clone(),
        schema_name,
        schema_encoding,
        schema_text,
    }
}

/// Reads the summary section, `Ok(None)` when the file has none.
fn read_summary(path: &Path) -> Result<Option<mcap::Summary>, BagError> {
    let mut file = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let size = file.metadata().map_err(|e| BagError::io(path, e))?.len();
    let mcap_err = |source| BagError::Mcap {
        path: path.to_path_buf(),
        at: None,
        source,
    };
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_err)? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = read_some(&mut file, reader.insert(need.min(READ_SIZE)))
                    .map_err(|e| BagError::io(path, e))?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(|e| BagError::io(path, e))?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

impl McapFile {
    /// Opens `read_path` (an uncompressed MCAP file); `label` is the path errors name.
    pub fn open(read_path: &Path, label: &Path) -> Result<McapFile, BagError> {
        let mut file = McapFile {
            path: label.to_path_buf(),
            read_path: read_path.to_path_buf(),
            channels: BTreeMap::new(),
            counts: BTreeMap::new(),
            time_range: None,
            has_summary: false,
            scan_error: None,
            summary_error: None,
            profile: None,
            library: None,
            skimmable: false,
        };
        check_magic(read_path, label)?;
        // A truncated or damaged end is no reason to give up: the scan below reads what is there
        // (and the bag's warnings say why).
        // A summary the mcap crate could not parse safely (see `mcap_check`) is not read at all.
        let checked = std::fs::File::open(read_path)
            .and_then(|f| Ok((f.metadata()?.len(), f)))
            .map_err(|e| e.to_string())
            .and_then(|(size, mut f)| check_summary(&mut f, size));
        let summary = match checked
            .and_then(|()| read_summary(read_path).map_err(|e| crate::error_text::chain(&e)))
        {
            Ok(s) => s,
            Err(e) => {
                file.summary_error = Some(e);
                None
            }
        };
        match summary {
            Some(summary) if summary.stats.is_some() && !summary.channels.is_empty() => {
                file.has_summary = true;
                for ch in summary.channels.values() {
                    file.channels.insert(ch.id, channel_from(ch));
                }
                if let Some(stats) = &summary.stats {
                    file.skimmable = summary.chunk_indexes.len() == stats.chunk_count as usize
                        && summary
                            .chunk_indexes
                            .iter()
                            .all(|c| c.compression.is_empty());
                    file.counts = stats.channel_message_counts.clone();
                    if stats.message_count > 0 {
                        file.time_range = Some((stats.message_start_time, stats.message_end_time));
                    }
                }
                file.read_header()?;
            }
            _ => file.scan()?,
        }
        Ok(file)
    }

    /// Reads the header record (profile, library): the first record after the magic.
    fn read_header(&mut self) -> Result<(), BagError> {
        let mut f =
            std::fs::File::open(&self.read_path).map_err(|e| BagError::io(&self.path, e))?;
        let mut reader = LinearReader::new_with_options(reader_options());
        while let Some(event) = reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = read_some(&mut f, reader.insert(need.min(READ_SIZE)))
                        .map_err(|e| BagError::io(&self.path, e))?;
                    reader.notify_read(n);
                }
                Ok(LinearReadEvent::Record { opcode, data }) => {
                    if check_record(opcode, data).is_ok()
                        && let Ok(Record::Header(h)) = mcap::parse_record(opcode, data)
                    {
                        self.profile = Some(h.profile);
                        self.library = Some(h.library);
                    }
                    return Ok(());
                }
                Err(_) => return Ok(()),
            }
        }
        Ok(())
    }

    /// One pass over every record: channels, schemas, message counts and times.
    fn scan(&mut self) -> Result<(), BagError> {
        let f = std::fs::File::open(&self.read_path).map_err(|e| BagError::io(&self.path, e))?;
        let mut f = BufReader::new(f);
        let mut reader = LinearReader::new_with_options(reader_options());
        let mut schemas: BTreeMap<u16, (String, String, String)> = BTreeMap::new();
        while let Some(event) = reader.next_event() {
            let record = match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = read_some(&mut f, reader.insert(need.min(READ_SIZE)))
                        .map_err(|e| BagError::io(&self.path, e))?;
                    reader.notify_read(n);
                    continue;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => check_record(opcode, data)
                    .and_then(|()| mcap::parse_record(opcode, data).map_err(|e| e.to_string())),
                Err(e) => Err(e.to_string()),
            };
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    self.scan_error = Some(e);
                    break;
                }
            };
            match record {
                Record::Header(h) => {
                    self.profile = Some(h.profile);
                    self.library = Some(h.library);
                }
                Record::Schema { header, data } => {
                    let text = String::from_utf8_lossy(&data).into_owned();
                    schemas.insert(header.id, (header.name, header.encoding, text));
                }
                Record::Channel(ch) => {
                    let (schema_name, schema_encoding, schema_text) =
                        match schemas.get(&ch.schema_id) {
                            Some((n, e, t)) => (n.clone(), e.clone(), Some(t.clone())),
                            None => (String::new(), String::new(), None),
                        };
                    self.channels.insert(
                        ch.id,
                        McapChannel {
                            id: ch.id,
                            topic: ch.topic,
                            message_encoding: ch.message_encoding,
                            schema_name,
                            schema_encoding,
                            schema_text,
                        },
                    );
                }
                Record::Message { header, .. } => {
                    let count = self.counts.entry(header.channel_id).or_insert(0);
                    *count = count.saturating_add(1);
                    let t = header.log_time;
                    self.time_range = Some(match self.time_range {
                        None => (t, t),
                        Some((lo, hi)) => (lo.min(t), hi.max(t)),
                    });
                }
                _ => {}
            }
        }
        Ok(())
    }

    pub fn message_count(&self) -> u64 {
        self.counts.values().fold(0u64, |a, &c| a.saturating_add(c))
    }

    /// The file's messages in file order, read only as far as each is kept and with no CRC
    /// checked ([`super::mcap_skim`]); `None` when the file is not [`McapFile::skimmable`].
    pub fn skim(&self) -> Result<Option<McapSkim>, BagError> {
        if !self.skimmable {
            return Ok(None);
        }
        let f = std::fs::File::open(&self.read_path).map_err(|e| BagError::io(&self.path, e))?;
        McapSkim::new(f)
            .map(Some)
            .map_err(|e| BagError::io(&self.path, e))
    }

    /// The file's messages in file order, every byte read and every CRC checked, each kept
    /// message read into its own buffer ([`super::mcap_checked`]); `None` when the file is not
    /// [`McapFile::skimmable`] (its chunks are not all uncompressed).
    pub fn checked(&self) -> Result<Option<McapChecked>, BagError> {
        if !self.skimmable {
            return Ok(None);
        }
        let f = std::fs::File::open(&self.read_path).map_err(|e| BagError::io(&self.path, e))?;
        McapChecked::new(f).map(Some).map_err(|e| match e {
            McapStreamError::Mcap(source) => BagError::Mcap {
                path: self.path.clone(),
                at: None,
                source,
            },
            McapStreamError::Record(reason) => BagError::NotABag {
                path: self.path.clone(),
                reason,
            },
        })
    }

    /// Streams the file's messages in file order.
    pub fn stream(&self) -> Result<McapStream, BagError> {
        let f = std::fs::File::open(&self.read_path).map_err(|e| BagError::io(&self.path, e))?;
        Ok(McapStream {
            file: BufReader::with_capacity(1 << 16, f),
            reader: LinearReader::new_with_options(reader_options()),
            topics: BTreeMap::new(),
            done: false,
        })
    }
}

fn check_magic(read_path: &Path, label: &Path) -> Result<(), BagError> {
    let mut f = std::fs::File::open(read_path).map_err(|e| BagError::io(label, e))?;
    let mut magic = [0u8; 8];
    let mut got = 0;
    while got < magic.len() {
        match f.read(&mut magic[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) => return Err(BagError::io(label, e)),
        }
    }
    if got < magic.len() || magic[..] != *mcap::MAGIC {
        return Err(BagError::NotABag {
            path: label.to_path_buf(),
            reason: "no MCAP magic at the start of the file".into(),
        });
    }
    Ok(())
}

/// A message as the MCAP file has it.
pub struct McapItem {
    pub channel_id: u16,
    /// The channel's topic, when its Channel record came before the message.
    pub topic: Option<std::sync::Arc<str>>,
    pub log_time: u64,
    pub publish_time: u64,
    /// What `keep` asked for: empty for [`Keep::Nothing`], the first [`HEAD_BYTES`] for
    /// [`Keep::Head`].
    pub data: Vec<u8>,
    /// The message's whole length.
    pub len: usize,
    pub kept: Keep,
}

/// A file's messages one at a time: [`McapStream`] and [`McapChecked`] read every byte,
/// [`McapSkim`] what it keeps.
pub trait McapItems {
    /// The next message, an error (after which the file yields nothing more), or the end.
    /// `keep` says, from a message's channel id, how much of its data to copy out.
    fn next_item(
        &mut self,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Option<Result<McapItem, McapStreamError>> {
        if *self.done() {
            return None;
        }
        let item = self.read_next(keep);
        if !matches!(item, Some(Ok(_))) {
            *self.done() = true;
        }
        item
    }

    /// The next item as the file has it ([`McapItems::next_item`] stops after an error).
    fn read_next(
        &mut self,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Option<Result<McapItem, McapStreamError>>;

    /// Whether the file has ended or failed.
    fn done(&mut self) -> &mut bool;
}

/// Why the stream of a file ended early.
#[derive(Debug)]
pub enum McapStreamError {
    Mcap(mcap::McapError),
    /// A record whose fields claim more bytes than it has (see `mcap_check`).
    Record(String),
}

/// The file's messages in file order, every record checked before it is parsed. Reads hand the
/// reader at most `READ_SIZE` bytes.
pub struct McapStream {
    file: BufReader<std::fs::File>,
    reader: LinearReader,
    /// Topic by channel id, from the Channel records read so far.
    topics: BTreeMap<u16, std::sync::Arc<str>>,
    done: bool,
}

impl McapItems for McapStream {
    fn done(&mut self) -> &mut bool {
        &mut self.done
    }

    fn read_next(
        &mut self,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Option<Result<McapItem, McapStreamError>> {
        while let Some(event) = self.reader.next_event() {
            let (opcode, data) = match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    match read_some(&mut self.file, self.reader.insert(need.min(READ_SIZE))) {
                        Ok(n) => self.reader.notify_read(n),
                        Err(e) => return Some(Err(McapStreamError::Mcap(e.into()))),
                    }
                    continue;
                }
                Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
                Err(e) => return Some(Err(McapStreamError::Mcap(e))),
            };
            if let Err(reason) = check_record(opcode, data) {
                return Some(Err(McapStreamError::Record(reason)));
            }
            match mcap::parse_record(opcode, data) {
                Ok(Record::Channel(ch)) => {
                    self.topics.insert(ch.id, ch.topic.into());
                }
                Ok(Record::Message { header, data }) => {
                    let kept = keep(header.channel_id);
                    let len = data.len();
                    let data = match kept {
                        // Compressed data (sniffed, as the stream does) is kept whole.
                        Keep::Whole => data.into_owned(),
                        Keep::Head if compression::is_zstd(&data) => data.into_owned(),
                        Keep::Head => data[..len.min(HEAD_BYTES)].to_vec(),
                        Keep::Nothing => Vec::new(),
                    };
                    return Some(Ok(McapItem {
                        channel_id: header.channel_id,
                        topic: self.topics.get(&header.channel_id).cloned(),
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                        len,
                        kept,
                    }));
                }
                Ok(_) => {}
                Err(e) => return Some(Err(McapStreamError::Mcap(e))),
            }
        }
        None
    }
}
