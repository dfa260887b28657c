//! Ingest's pass 1 over an MCAP file whose chunks are all uncompressed: the records are walked
//! by their lengths and only what the caller keeps is read (a message's header and the first
//! [`HEAD_BYTES`] of an image, all of a small message); the rest is passed over by position. On
//! the 10 Hz 640x480 bag that is ~4 KiB of each 0.9 MB image message, where the linear reader
//! reads, zero-fills and CRC-checks all 246 MB (issue 13).
//!
//! No CRC is checked here, as the bytes passed over are not read: whoever skims a file reads it
//! again in full with its CRCs ([`super::mcap_checked`], ingest's pass 2, before a part is
//! written), so a damaged chunk still fails the bag. What is read is bounded by the
//! record it belongs to and by the file's size; a record that claims more ends the file with an
//! error. Records other than messages, channels and chunks are passed over unread (the linear
//! reader parses and drops them).

use super::compression;
use super::mcap_check::check_record;
use super::mcap_storage::{McapItem, McapItems, McapStreamError, RECORD_LENGTH_LIMIT};
use super::stream::{HEAD_BYTES, Keep};
use mcap::records::Record;
use std::collections::BTreeMap;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::sync::Arc;

/// Opcodes (MCAP specification, records section).
pub(super) const MESSAGE: u8 = 0x05;
pub(super) const CHANNEL: u8 = 0x04;
pub(super) const CHUNK: u8 = 0x06;
pub(super) const FOOTER: u8 = 0x02;
pub(super) const DATA_END: u8 = 0x0f;
/// Opcode and length before every record's content.
pub(super) const RECORD_HEAD: u64 = 1 + 8;
/// Channel id, sequence, log time, publish time.
pub(super) const MESSAGE_HEAD: u64 = 2 + 4 + 8 + 8;
/// A chunk's start and end times, uncompressed size, CRC and compression name's length.
pub(super) const CHUNK_FIXED: u64 = 8 + 8 + 8 + 4 + 4;

/// The records of one uncompressed chunk still to be walked.
struct ChunkSpan {
    next: u64,
    end: u64,
}

/// The file's messages in file order, read only as far as `keep` says.
pub struct McapSkim {
    file: File,
    size: u64,
    /// The next top-level record.
    pos: u64,
    chunk: Option<ChunkSpan>,
    /// Topic by channel id, from the Channel records read so far.
    topics: BTreeMap<u16, Arc<str>>,
    buf: Vec<u8>,
    done: bool,
}

pub(super) fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut v = [0u8; 8];
    v.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(v)
}

pub(super) fn le_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

pub(super) fn corrupt(reason: String) -> McapStreamError {
    McapStreamError::Record(reason)
}

/// A record head at `at` that does not fit before `limit` (the end of its chunk or file).
pub(super) fn no_room(at: u64, limit: u64, in_chunk: bool) -> McapStreamError {
    corrupt(format!(
        "the record at byte {at} has no room for its opcode and length (the {} ends at byte \
         {limit})",
        if in_chunk { "chunk" } else { "file" }
    ))
}

/// Where the content (from `body`) of the record at `at` ends, checked against `limit`.
pub(super) fn record_end(
    at: u64,
    op: u8,
    len: u64,
    body: u64,
    limit: u64,
) -> Result<u64, McapStreamError> {
    match body.checked_add(len) {
        Some(end) if end <= limit => Ok(end),
        _ => Err(corrupt(format!(
            "the record at byte {at} (opcode 0x{op:02x}) claims {len} bytes, {} are left",
            limit - body
        ))),
    }
}

/// A chunk whose compression name is not empty, in a file the summary says has none.
pub(super) fn compressed_chunk(at: u64, name: &[u8]) -> McapStreamError {
    corrupt(format!(
        "the chunk at byte {at} is compressed ({}) where the summary's chunk index says \
         uncompressed",
        String::from_utf8_lossy(name)
    ))
}

/// Channel id, log time and publish time of a message header (channel, sequence, times).
pub(super) fn message_head(b: &[u8]) -> (u16, u64, u64) {
    (
        u16::from_le_bytes([b[0], b[1]]),
        le_u64(b, 6),
        le_u64(b, 14),
    )
}

impl McapSkim {
    /// Starts after the magic of `file` (checked when the file was opened).
    pub fn new(file: File) -> std::io::Result<McapSkim> {
        let size = file.metadata()?.len();
        Ok(McapSkim {
            file,
            size,
            pos: mcap::MAGIC.len() as u64,
            chunk: None,
            topics: BTreeMap::new(),
            buf: Vec::new(),
            done: false,
        })
    }

    /// Reads `len` bytes at `at` into `self.buf`.
    fn read(&mut self, at: u64, len: u64) -> Result<(), McapStreamError> {
        let len = usize::try_from(len).map_err(|_| corrupt(format!("{len} bytes at byte {at}")))?;
        self.buf.resize(len, 0);
        self.file
            .read_exact_at(&mut self.buf, at)
            .map_err(|e| McapStreamError::Mcap(e.into()))
    }

    /// The opcode and content span of the record at `at`, which must end by `limit`.
    fn record(&mut self, at: u64, limit: u64) -> Result<(u8, u64, u64), McapStreamError> {
        if at.saturating_add(RECORD_HEAD) > limit {
            return Err(no_room(at, limit, self.chunk.is_some()));
        }
        self.read(at, RECORD_HEAD)?;
        let (op, len) = (self.buf[0], le_u64(&self.buf, 1));
        let body = at + RECORD_HEAD;
        Ok((op, body, record_end(at, op, len, body, limit)?))
    }

    /// Steps into the chunk whose content spans `body..end`.
    fn enter_chunk(&mut self, body: u64, end: u64) -> Result<(), McapStreamError> {
        let at = body - RECORD_HEAD;
        if end - body < CHUNK_FIXED + 8 {
            return Err(corrupt(format!(
                "the chunk at byte {at} is too short for its header"
            )));
        }
        self.read(body, CHUNK_FIXED)?;
        let name_len = u64::from(le_u32(&self.buf, 28));
        if CHUNK_FIXED + name_len + 8 > end - body {
            return Err(corrupt(format!(
                "the chunk at byte {at} claims a {name_len}-byte compression name"
            )));
        }
        if name_len > 0 {
            self.read(body + CHUNK_FIXED, name_len)?;
            return Err(compressed_chunk(at, &self.buf));
        }
        self.read(body + CHUNK_FIXED, 8)?;
        let records = body + CHUNK_FIXED + 8;
        match records.checked_add(le_u64(&self.buf, 0)) {
            Some(records_end) if records_end <= end => {
                self.chunk = Some(ChunkSpan {
                    next: records,
                    end: records_end,
                });
                Ok(())
            }
            _ => Err(corrupt(format!(
                "the chunk at byte {at} claims more records than it holds"
            ))),
        }
    }

    fn message(
        &mut self,
        body: u64,
        end: u64,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Result<McapItem, McapStreamError> {
        let len = end - body;
        if len < MESSAGE_HEAD {
            return Err(corrupt(format!(
                "the message at byte {} has {len} bytes, less than a message header",
                body - RECORD_HEAD
            )));
        }
        if len > RECORD_LENGTH_LIMIT as u64 {
            return Err(corrupt(format!(
                "the message at byte {} claims {len} bytes (at most {RECORD_LENGTH_LIMIT})",
                body - RECORD_HEAD
            )));
        }
        let data_len = len - MESSAGE_HEAD;
        let head = data_len.min(HEAD_BYTES as u64);
        self.read(body, MESSAGE_HEAD + head)?;
        let b = &self.buf;
        let (channel_id, log_time, publish_time) = message_head(b);
        let kept = keep(channel_id);
        let head_bytes = &b[MESSAGE_HEAD as usize..];
        let data = match kept {
            Keep::Nothing => Vec::new(),
            // Compressed data (sniffed, as the linear stream does) is read whole.
            Keep::Head if !compression::is_zstd(head_bytes) => head_bytes.to_vec(),
            _ if head == data_len => head_bytes.to_vec(),
            _ => {
                self.read(body + MESSAGE_HEAD, data_len)?;
                std::mem::take(&mut self.buf)
            }
        };
        Ok(McapItem {
            channel_id,
            topic: self.topics.get(&channel_id).cloned(),
            log_time,
            publish_time,
            data,
            len: data_len as usize,
            kept,
        })
    }

    fn channel(&mut self, body: u64, end: u64) -> Result<(), McapStreamError> {
        if end - body > RECORD_LENGTH_LIMIT as u64 {
            return Err(corrupt(format!(
                "the channel record at byte {} claims {} bytes",
                body - RECORD_HEAD,
                end - body
            )));
        }
        self.read(body, end - body)?;
        check_record(CHANNEL, &self.buf).map_err(corrupt)?;
        match mcap::parse_record(CHANNEL, &self.buf) {
            Ok(Record::Channel(ch)) => {
                self.topics.insert(ch.id, ch.topic.into());
                Ok(())
            }
            Ok(_) => Ok(()),
            Err(e) => Err(McapStreamError::Mcap(e)),
        }
    }

    fn next_inner(
        &mut self,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Option<Result<McapItem, McapStreamError>> {
        loop {
            let (at, limit) = match &self.chunk {
                Some(c) if c.next < c.end => (c.next, c.end),
                Some(_) => {
                    self.chunk = None;
                    continue;
                }
                None => (self.pos, self.size),
            };
            let (op, body, end) = match self.record(at, limit) {
                Ok(r) => r,
                Err(e) => return Some(Err(e)),
            };
            let in_chunk = match &mut self.chunk {
                Some(c) => {
                    c.next = end;
                    true
                }
                None => {
                    self.pos = end;
                    false
                }
            };
            let step = match op {
                MESSAGE => return Some(self.message(body, end, keep)),
                CHANNEL => self.channel(body, end),
                CHUNK if !in_chunk => self.enter_chunk(body, end),
                DATA_END | FOOTER if !in_chunk => return None,
                _ => Ok(()),
            };
            if let Err(e) = step {
                return Some(Err(e));
            }
        }
    }
}

impl McapItems for McapSkim {
    fn read_next(
        &mut self,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Option<Result<McapItem, McapStreamError>> {
        self.next_inner(keep)
    }

    fn done(&mut self) -> &mut bool {
        &mut self.done
    }
}

#[cfg(test)]
mod tests {
    use super::super::mcap_storage::McapFile;
    use super::super::write_mcap::{McapCompression, McapWriter, McapWriterOptions};
    use super::*;
    use std::path::{Path, PathBuf};

    /// Writes a file of two topics with messages of 10 B to 9 KB (around `HEAD_BYTES`), in
    /// chunks of `chunk_size`.
    fn write(path: &Path, compression: McapCompression, chunk_size: u64) {
        let mut w = McapWriter::create(
            path,
            McapWriterOptions {
                compression,
                chunk_size,
                overwrite: true,
            },
        )
        .unwrap();
        let a = w.add_topic("/image", "sensor_msgs/msg/Image", "").unwrap();
        let b = w.add_topic("/chatter", "std_msgs/msg/String", "").unwrap();
        for i in 0..40i64 {
            let len = [10, 4095, 4096, 4097, 9000][i as usize % 5];
            let mut d: Vec<u8> = (0..len).map(|k| (k * 7 + i as usize) as u8).collect();
            if i % 5 == 4 {
                // A head that sniffs as zstd is read whole, as the linear stream does.
                d[..4].copy_from_slice(&[0x28, 0xb5, 0x2f, 0xfd]);
            }
            let t = 1_700_000_000_000_000_000 + i * 1_000_000;
            w.write_with_publish_time(a, t, t - 5, &d).unwrap();
            w.write(b, t + 1, &d[..len.min(50)]).unwrap();
        }
        w.finish().unwrap();
    }

    fn keep_mix(channel: u16, n: &mut u32) -> Keep {
        *n += 1;
        match (u32::from(channel) + *n) % 3 {
            0 => Keep::Nothing,
            1 => Keep::Head,
            _ => Keep::Whole,
        }
    }

    type Seen = (u16, Option<String>, u64, u64, Vec<u8>, usize, Keep);

    /// The messages of a stream that must not fail.
    fn items(
        next: impl FnMut(&mut dyn FnMut(u16) -> Keep) -> Option<Result<McapItem, McapStreamError>>,
    ) -> Vec<Seen> {
        let (seen, error) = outcome(next);
        assert_eq!(error, None);
        seen
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("canopy-skim-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn skims_the_messages_the_linear_stream_reads() {
        let dir = scratch("same");
        for (name, compression, chunk) in [
            ("plain-chunks", McapCompression::None, 8192),
            ("one-chunk", McapCompression::None, 1 << 20),
            ("zstd", McapCompression::Zstd, 8192),
            ("lz4", McapCompression::Lz4, 8192),
        ] {
            let path = dir.join(format!("{name}.mcap"));
            write(&path, compression, chunk);
            let file = McapFile::open(&path, &path).unwrap();
            // Compressed chunks cannot be passed over: those files are read whole.
            assert_eq!(
                file.skimmable,
                compression == McapCompression::None,
                "{name}"
            );
            let Some(mut skim) = file.skim().unwrap() else {
                assert!(file.skim().unwrap().is_none());
                continue;
            };
            let mut linear = file.stream().unwrap();
            let want = items(|k| linear.next_item(k));
            let got = items(|k| skim.next_item(k));
            assert_eq!(got.len(), 80, "{name}");
            assert_eq!(got, want, "{name}");
            // Heads were cut, something was passed over, a zstd-looking head was read whole.
            assert!(
                got.iter()
                    .any(|m| m.6 == Keep::Head && m.4.len() == HEAD_BYTES && m.5 > HEAD_BYTES)
            );
            assert!(
                got.iter()
                    .any(|m| m.6 == Keep::Nothing && m.4.is_empty() && m.5 > 0)
            );
            assert!(
                got.iter()
                    .any(|m| m.6 == Keep::Head && m.4.len() == m.5 && m.5 > HEAD_BYTES)
            );
        }
        // The real rosbag2 (C++ writer) files of data_samples are chunked uncompressed.
        let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("data_samples/real/bags");
        for f in [
            "cdr_test_mcap_v7/cdr_test_0.mcap",
            "services_mcap_v8/bag_with_topics_and_service_events.mcap",
        ] {
            let path = real.join(f);
            let file = McapFile::open(&path, &path).unwrap();
            let mut skim = file.skim().unwrap().expect(f);
            let mut linear = file.stream().unwrap();
            let want = items(|k| linear.next_item(k));
            assert!(!want.is_empty(), "{f}");
            assert_eq!(items(|k| skim.next_item(k)), want, "{f}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn outcome(
        mut next: impl FnMut(&mut dyn FnMut(u16) -> Keep) -> Option<Result<McapItem, McapStreamError>>,
    ) -> (Vec<Seen>, Option<String>) {
        let mut n = 0;
        let mut seen = Vec::new();
        while let Some(item) = next(&mut |c| keep_mix(c, &mut n)) {
            match item {
                Ok(m) => seen.push((
                    m.channel_id,
                    m.topic.map(|t| t.to_string()),
                    m.log_time,
                    m.publish_time,
                    m.data,
                    m.len,
                    m.kept,
                )),
                Err(McapStreamError::Mcap(e)) => return (seen, Some(e.to_string())),
                Err(McapStreamError::Record(r)) => return (seen, Some(r)),
            }
        }
        (seen, None)
    }

    /// The checked reader (pass 2) yields what the linear stream yields and fails where it
    /// fails, with the same CRC errors: a flipped byte of image data or of a chunk's CRC (chunk
    /// CRC), of a message index between chunks (data section CRC), of the footer's summary CRC.
    #[test]
    fn checked_reads_and_fails_as_the_linear_stream() {
        use super::super::mcap_checked::McapChecked;
        let dir = scratch("checked");
        let path = dir.join("plain.mcap");
        write(&path, McapCompression::None, 8192);
        let good = std::fs::read(&path).unwrap();
        // Record starts at top level: the 2nd chunk, the message index after it, the footer.
        let mut tops = Vec::new();
        let mut at = 8;
        while at + 9 <= good.len() {
            tops.push((at, good[at]));
            if good[at] == FOOTER {
                break;
            }
            at += 9 + le_u64(&good, at + 1) as usize;
        }
        let chunk = tops.iter().filter(|t| t.1 == CHUNK).nth(1).unwrap().0;
        let index = tops.iter().find(|t| t.1 == 0x07 && t.0 > chunk).unwrap().0;
        let footer = tops.iter().find(|t| t.1 == FOOTER).unwrap().0;
        let chunk_len = le_u64(&good, chunk + 1) as usize;
        let flip = |at: usize| {
            let mut b = good.clone();
            b[at] ^= 0x5a;
            b
        };
        let cases = [
            ("intact", good.clone(), None),
            ("image byte", flip(chunk + chunk_len / 2), Some("Chunk CRC")),
            ("chunk crc", flip(chunk + 9 + 24), Some("Chunk CRC")),
            (
                "message index",
                flip(index + 9 + 6),
                Some("Data section CRC"),
            ),
            (
                "summary crc",
                flip(footer + 9 + 16),
                Some("Summary section CRC"),
            ),
        ];
        for (name, bytes, error) in cases {
            let p = dir.join(format!("{}.mcap", name.replace(' ', "_")));
            std::fs::write(&p, &bytes).unwrap();
            let file = McapFile::open(&p, &p).unwrap();
            assert!(file.skimmable, "{name}");
            let mut linear = file.stream().unwrap();
            let mut checked = McapChecked::new(File::open(&p).unwrap()).unwrap();
            let want = outcome(|k| linear.next_item(k));
            let got = outcome(|k| checked.next_item(k));
            assert_eq!(got, want, "{name}");
            match error {
                None => assert_eq!((got.0.len(), got.1), (80, None), "{name}"),
                Some(e) => assert!(
                    got.1.as_ref().is_some_and(|g| g.contains(e)),
                    "{name}: {got:?}"
                ),
            }
        }
        // The real rosbag2 files, and chunks of 1 MiB.
        let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("data_samples/real/bags");
        let one = dir.join("one-chunk.mcap");
        write(&one, McapCompression::None, 1 << 20);
        for path in [
            real.join("cdr_test_mcap_v7/cdr_test_0.mcap"),
            real.join("services_mcap_v8/bag_with_topics_and_service_events.mcap"),
            one,
        ] {
            let file = McapFile::open(&path, &path).unwrap();
            let mut linear = file.stream().unwrap();
            let mut checked = file.checked().unwrap().unwrap();
            let want = outcome(|k| linear.next_item(k));
            assert!(!want.0.is_empty() && want.1.is_none(), "{}", path.display());
            assert_eq!(
                outcome(|k| checked.next_item(k)),
                want,
                "{}",
                path.display()
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Every length field the skim follows, set to claim too much (or too little), and every
    /// cut: an error or a clean end, never a panic, and no read past the record it is in.
    #[test]
    fn bad_lengths_and_cuts_end_the_file_with_an_error() {
        let dir = scratch("bad");
        let path = dir.join("plain.mcap");
        write(&path, McapCompression::None, 8192);
        let good = std::fs::read(&path).unwrap();
        // Record starts, top level and inside chunks.
        let mut starts = Vec::new();
        let mut at = 8;
        let mut data_end = 0;
        while at + 9 <= good.len() {
            let op = good[at];
            starts.push(at);
            if op == CHUNK {
                let mut inner = at + 9 + CHUNK_FIXED as usize + 8;
                let end = inner + le_u64(&good, at + 9 + CHUNK_FIXED as usize) as usize;
                while inner < end {
                    starts.push(inner);
                    inner += 9 + le_u64(&good, inner + 1) as usize;
                }
            }
            if op == DATA_END {
                data_end = at;
                break;
            }
            at += 9 + le_u64(&good, at + 1) as usize;
        }
        assert!(starts.len() > 100);
        // The checked reader on every such file too: an error or the end, never a panic.
        let checked = |bytes: &[u8]| -> Result<usize, String> {
            let p = dir.join("case.mcap");
            std::fs::write(&p, bytes).unwrap();
            let text = |e: McapStreamError| match e {
                McapStreamError::Record(r) => r,
                McapStreamError::Mcap(e) => e.to_string(),
            };
            let mut r = super::super::mcap_checked::McapChecked::new(File::open(&p).unwrap())
                .map_err(text)?;
            let (mut n, mut seen) = (0, 0);
            while let Some(item) = r.next_item(&mut |c| keep_mix(c, &mut n)) {
                let m = item.map_err(text)?;
                assert!(m.data.len() <= bytes.len());
                seen += 1;
            }
            Ok(seen)
        };
        let run = |bytes: &[u8]| -> Result<usize, String> {
            let c = checked(bytes);
            let p = dir.join("case.mcap");
            std::fs::write(&p, bytes).unwrap();
            let mut skim = McapSkim::new(File::open(&p).unwrap()).unwrap();
            let mut n = 0;
            let mut seen = 0;
            while let Some(item) = skim.next_item(&mut |c| keep_mix(c, &mut n)) {
                let m = item.map_err(|e| match e {
                    McapStreamError::Record(r) => r,
                    McapStreamError::Mcap(e) => e.to_string(),
                })?;
                assert!(m.data.len() <= bytes.len());
                seen += 1;
            }
            // Where the skim reads to the end, the checked reader, which reads and checks more,
            // yields as many messages or fails.
            assert!(c.is_err() || c == Ok(seen), "{c:?} against {seen}");
            Ok(seen)
        };
        assert_eq!(checked(&good), Ok(80));
        assert_eq!(run(&good), Ok(80));
        let mut errors = 0;
        for &s in &starts {
            for claim in [0u64, 3, 21, u64::MAX, u64::MAX / 2, good.len() as u64] {
                let mut b = good.clone();
                b[s + 1..s + 9].copy_from_slice(&claim.to_le_bytes());
                errors += usize::from(run(&b).is_err());
            }
        }
        assert!(
            errors > starts.len() * 3,
            "{errors} errors of {}",
            starts.len() * 6
        );
        // Cut anywhere before the end of the data section.
        assert!(data_end > 0);
        for cut in (9..=data_end).step_by(97) {
            let r = run(&good[..cut]);
            assert!(r.is_err(), "cut at {cut}: {r:?}");
        }
        // A compressed chunk where the summary promised none is an error, not a misread.
        let z = dir.join("zstd.mcap");
        write(&z, McapCompression::Zstd, 8192);
        let err = run(&std::fs::read(&z).unwrap()).unwrap_err();
        assert!(err.contains("compressed (zstd)"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
