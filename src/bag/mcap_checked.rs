//! Ingest's pass 2 over an MCAP file whose chunks are all uncompressed (as [`super::mcap_skim`]
//! decides): every byte read in order and every CRC the linear reader checks checked (chunks',
//! the data section's, the summary section's, then the end magic), each kept message read
//! straight into its own buffer. The linear reader zero-fills its buffer, CRC-checks an
//! uncompressed chunk's bytes twice (chunk and data section) and hands a kept message out as a
//! slice to be copied; here the chunk's CRC is combined into the data section's and a message
//! is read once (issue 13). Same messages, kept bytes and CRC errors as the linear stream
//! (tests); a record that claims more than its chunk or file is an error naming its byte.

use super::compression;
use super::mcap_check::check_record;
use super::mcap_skim::{
    CHUNK, CHUNK_FIXED, DATA_END, FOOTER, MESSAGE, MESSAGE_HEAD, RECORD_HEAD, compressed_chunk,
    corrupt, le_u32, le_u64, message_head, no_room, record_end,
};
use super::mcap_storage::{McapItem, McapItems, McapStreamError, RECORD_LENGTH_LIMIT};
use super::stream::{HEAD_BYTES, Keep};
use crc32fast::Hasher;
use mcap::McapError;
use mcap::records::Record;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::sync::Arc;

/// The uncompressed chunk being read.
struct Chunk {
    /// End of its records, and of the whole chunk record (padding between them).
    records_end: u64,
    end: u64,
    /// Its saved CRC (0: none) and the CRC of its records so far.
    crc: u32,
    hasher: Hasher,
}

enum Section {
    /// Records until Data End; the CRC of every byte so far.
    Data(Hasher),
    /// Records after Data End until the footer; the summary section's CRC so far.
    Summary(Hasher),
    Done,
}

pub struct McapChecked {
    file: BufReader<File>,
    size: u64,
    /// Bytes read so far: the position in the file.
    pos: u64,
    section: Section,
    chunk: Option<Chunk>,
    topics: BTreeMap<u16, Arc<str>>,
    scratch: Vec<u8>,
    /// The file has ended or failed ([`McapItems::next_item`]).
    done: bool,
}

fn io(e: std::io::Error) -> McapStreamError {
    McapStreamError::Mcap(e.into())
}

impl McapChecked {
    /// Reads and checks the magic at the start of `file`.
    pub fn new(file: File) -> Result<McapChecked, McapStreamError> {
        let size = file.metadata().map_err(io)?.len();
        let mut r = McapChecked {
            file: BufReader::with_capacity(1 << 16, file),
            size,
            pos: 0,
            section: Section::Data(Hasher::new()),
            chunk: None,
            topics: BTreeMap::new(),
            scratch: Vec::new(),
            done: false,
        };
        let mut magic = [0u8; 8];
        r.read(&mut magic)?;
        if magic != *mcap::MAGIC {
            return Err(McapStreamError::Mcap(McapError::BadMagic));
        }
        r.hash(&magic);
        Ok(r)
    }

    fn read(&mut self, buf: &mut [u8]) -> Result<(), McapStreamError> {
        self.file.read_exact(buf).map_err(io)?;
        self.pos += buf.len() as u64;
        Ok(())
    }

    /// Reads `len` bytes into a buffer of their own (not zero-filled first).
    fn read_vec(&mut self, len: u64) -> Result<Vec<u8>, McapStreamError> {
        let mut v = Vec::with_capacity(len as usize);
        (&mut self.file).take(len).read_to_end(&mut v).map_err(io)?;
        if v.len() as u64 != len {
            return Err(io(std::io::ErrorKind::UnexpectedEof.into()));
        }
        self.pos += len;
        Ok(v)
    }

    /// Reads `len` bytes into `self.scratch`.
    fn read_scratch(&mut self, len: u64) -> Result<(), McapStreamError> {
        let mut s = std::mem::take(&mut self.scratch);
        s.resize(len as usize, 0);
        let r = self.read(&mut s);
        self.scratch = s;
        r
    }

    /// Adds bytes just read to the CRC they belong to: the chunk's, or the section's.
    fn hash(&mut self, bytes: &[u8]) {
        match (&mut self.chunk, &mut self.section) {
            (Some(c), _) => c.hasher.update(bytes),
            (None, Section::Data(h) | Section::Summary(h)) => h.update(bytes),
            (None, Section::Done) => {}
        }
    }

    fn hash_scratch(&mut self) {
        let s = std::mem::take(&mut self.scratch);
        self.hash(&s);
        self.scratch = s;
    }

    /// Ends the chunk whose records have all been read: its padding, its CRC, and its bytes
    /// into the data section's CRC.
    fn end_chunk(&mut self) -> Result<(), McapStreamError> {
        let Some(c) = self.chunk.take() else {
            return Ok(());
        };
        if let Section::Data(h) = &mut self.section {
            h.combine(&c.hasher);
        }
        self.read_scratch(c.end - c.records_end)?;
        self.hash_scratch();
        let calculated = c.hasher.finalize();
        if c.crc != 0 && calculated != c.crc {
            return Err(McapStreamError::Mcap(McapError::BadChunkCrc {
                saved: c.crc,
                calculated,
            }));
        }
        Ok(())
    }

    fn enter_chunk(&mut self, at: u64, end: u64) -> Result<(), McapStreamError> {
        if end - self.pos < CHUNK_FIXED + 8 {
            return Err(corrupt(format!(
                "the chunk at byte {at} is too short for its header"
            )));
        }
        let mut fixed = [0u8; CHUNK_FIXED as usize];
        self.read(&mut fixed)?;
        self.hash(&fixed);
        let (crc, name_len) = (le_u32(&fixed, 24), u64::from(le_u32(&fixed, 28)));
        if name_len + 8 > end - self.pos {
            return Err(corrupt(format!(
                "the chunk at byte {at} claims a {name_len}-byte compression name"
            )));
        }
        self.read_scratch(name_len)?;
        self.hash_scratch();
        if name_len > 0 {
            return Err(compressed_chunk(at, &self.scratch));
        }
        let mut size = [0u8; 8];
        self.read(&mut size)?;
        self.hash(&size);
        match self.pos.checked_add(u64::from_le_bytes(size)) {
            Some(records_end) if records_end <= end => {
                self.chunk = Some(Chunk {
                    records_end,
                    end,
                    crc,
                    hasher: Hasher::new(),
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
        at: u64,
        len: u64,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Result<McapItem, McapStreamError> {
        if len < MESSAGE_HEAD {
            return Err(corrupt(format!(
                "the message at byte {at} has {len} bytes, less than a message header"
            )));
        }
        let mut head = [0u8; MESSAGE_HEAD as usize];
        self.read(&mut head)?;
        self.hash(&head);
        let (channel_id, log_time, publish_time) = message_head(&head);
        let kept = keep(channel_id);
        let data_len = len - MESSAGE_HEAD;
        let data = if kept == Keep::Whole {
            let v = self.read_vec(data_len)?;
            self.hash(&v);
            v
        } else {
            self.read_scratch(data_len)?;
            self.hash_scratch();
            match kept {
                Keep::Nothing => Vec::new(),
                // Compressed data (sniffed, as the linear stream does) is kept whole.
                _ if compression::is_zstd(&self.scratch) => self.scratch.clone(),
                _ => self.scratch[..self.scratch.len().min(HEAD_BYTES)].to_vec(),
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

    /// Any other record: read, checked and parsed as the linear stream does (a channel names
    /// its topic).
    fn other(&mut self, op: u8, len: u64) -> Result<(), McapStreamError> {
        self.read_scratch(len)?;
        self.hash_scratch();
        check_record(op, &self.scratch).map_err(corrupt)?;
        match mcap::parse_record(op, &self.scratch) {
            Ok(Record::Channel(ch)) => {
                self.topics.insert(ch.id, ch.topic.into());
                Ok(())
            }
            Ok(_) => Ok(()),
            Err(e) => Err(McapStreamError::Mcap(e)),
        }
    }

    /// Data End: the data section's CRC, then the summary section.
    fn data_end(&mut self, len: u64) -> Result<(), McapStreamError> {
        let Section::Data(h) = std::mem::replace(&mut self.section, Section::Done) else {
            return Ok(());
        };
        // The CRC covers every byte before this record's opcode.
        let calculated = h.finalize();
        self.read_scratch(len)?;
        if self.scratch.len() < 4 {
            return Err(corrupt(format!("a {len}-byte data end record")));
        }
        let saved = le_u32(&self.scratch, 0);
        if saved != 0 && saved != calculated {
            return Err(McapStreamError::Mcap(McapError::BadDataCrc {
                saved,
                calculated,
            }));
        }
        self.section = Section::Summary(Hasher::new());
        Ok(())
    }

    /// The footer's summary CRC (over the summary section and the footer up to the CRC), then
    /// the end magic.
    fn footer(&mut self, head: &[u8], len: u64) -> Result<(), McapStreamError> {
        let Section::Summary(mut h) = std::mem::replace(&mut self.section, Section::Done) else {
            return Ok(());
        };
        h.update(head);
        self.read_scratch(len)?;
        if self.scratch.len() < 20 {
            return Err(corrupt(format!("a {len}-byte footer")));
        }
        h.update(&self.scratch[..16]);
        let saved = le_u32(&self.scratch, 16);
        let calculated = h.finalize();
        if saved != 0 && saved != calculated {
            return Err(McapStreamError::Mcap(McapError::BadSummaryCrc {
                saved,
                calculated,
            }));
        }
        let mut magic = [0u8; 8];
        self.read(&mut magic)?;
        if magic != *mcap::MAGIC {
            return Err(McapStreamError::Mcap(McapError::BadMagic));
        }
        Ok(())
    }

    fn next_inner(
        &mut self,
        keep: &mut dyn FnMut(u16) -> Keep,
    ) -> Option<Result<McapItem, McapStreamError>> {
        loop {
            if self
                .chunk
                .as_ref()
                .is_some_and(|c| self.pos >= c.records_end)
            {
                if let Err(e) = self.end_chunk() {
                    return Some(Err(e));
                }
                continue;
            }
            if matches!(self.section, Section::Done) {
                return None;
            }
            let in_chunk = self.chunk.is_some();
            let limit = self.chunk.as_ref().map_or(self.size, |c| c.records_end);
            let at = self.pos;
            if at.saturating_add(RECORD_HEAD) > limit {
                return Some(Err(no_room(at, limit, in_chunk)));
            }
            let mut head = [0u8; RECORD_HEAD as usize];
            if let Err(e) = self.read(&mut head) {
                return Some(Err(e));
            }
            let (op, len) = (head[0], le_u64(&head, 1));
            let end = match record_end(at, op, len, self.pos, limit) {
                Ok(end) => end,
                Err(e) => return Some(Err(e)),
            };
            let step = match (op, in_chunk) {
                (DATA_END, false) if matches!(self.section, Section::Data(_)) => self.data_end(len),
                (FOOTER, false) => self.footer(&head, len),
                _ => {
                    self.hash(&head);
                    match op {
                        _ if (op != CHUNK || in_chunk) && len > RECORD_LENGTH_LIMIT as u64 => {
                            Err(corrupt(format!(
                                "the record at byte {at} (opcode 0x{op:02x}) claims {len} bytes (at \
                             most {RECORD_LENGTH_LIMIT})"
                            )))
                        }
                        MESSAGE => return Some(self.message(at, len, keep)),
                        CHUNK if !in_chunk => self.enter_chunk(at, end),
                        _ => self.other(op, len),
                    }
                }
            };
            if let Err(e) = step {
                self.section = Section::Done;
                return Some(Err(e));
            }
        }
    }
}

impl McapItems for McapChecked {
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
