//! Checks an MCAP record's length-prefixed fields against the record before the `mcap` crate
//! parses it.
//!
//! The crate (0.26, through binrw) reserves a string's claimed length, up to 4 GiB, before it
//! reads the string; where memory is short (a small robot computer, `ulimit -v`, overcommit
//! off) that aborts the whole process, which no `catch_unwind` can turn into one bag's failure.
//! Found by the fuzz harness (tests/it/fuzz.rs, issue 12): the summary's Schema record of a
//! mutated real bag asked for 4,294,901,780 bytes. Layouts from the MCAP specification, records
//! section.

use std::io::{Read, Seek, SeekFrom};

/// A field of a record, as far as its length matters.
#[derive(Clone, Copy)]
enum Field {
    U16,
    U32,
    U64,
    /// `uint32` length + bytes (strings and the schema's data).
    Bytes32,
    /// `uint64` length + bytes (an attachment's data).
    Bytes64,
    /// `uint32` byte length + string / string pairs.
    StrMap,
    /// `uint32` byte length + fixed-size pairs (never reserved up front).
    FixedMap,
}

fn layout(op: u8) -> &'static [Field] {
    use Field::*;
    match op {
        0x01 => &[Bytes32, Bytes32],                   // Header
        0x03 => &[U16, Bytes32, Bytes32, Bytes32],     // Schema
        0x04 => &[U16, U16, Bytes32, Bytes32, StrMap], // Channel
        // A chunk is unpacked by the reader itself, which checks it; one found inside a chunk's
        // records is handed on as a record (the fuzz harness found its compression name
        // claiming 4 GB).
        0x06 => &[U64, U64, U64, U32, Bytes32, Bytes64], // Chunk
        0x08 => &[U64, U64, U64, U64, FixedMap, U64, Bytes32, U64, U64], // ChunkIndex
        0x09 => &[U64, U64, Bytes32, Bytes32, Bytes64, U32], // Attachment
        0x0a => &[U64, U64, U64, U64, U64, Bytes32, Bytes32], // AttachmentIndex
        0x0b => &[U64, U16, U32, U32, U32, U32, U64, U64, FixedMap], // Statistics
        0x0c => &[Bytes32, StrMap],                      // Metadata
        0x0d => &[U64, U64, Bytes32],                    // MetadataIndex
        _ => &[],
    }
}

/// The length of the `width`-byte little-endian prefix at `at`, if `b` holds it.
fn prefix(b: &[u8], at: usize, width: usize) -> Option<u64> {
    let bytes = b.get(at..at.checked_add(width)?)?;
    Some(
        bytes
            .iter()
            .rev()
            .fold(0u64, |v, &x| (v << 8) | u64::from(x)),
    )
}

/// The bytes a field at `at` takes (its prefix included), if `b` holds them all.
fn field_len(b: &[u8], at: usize, field: Field) -> Option<usize> {
    let len = match field {
        Field::U16 => 2,
        Field::U32 => 4,
        Field::U64 => 8,
        Field::Bytes32 | Field::StrMap | Field::FixedMap => {
            4usize.checked_add(usize::try_from(prefix(b, at, 4)?).ok()?)?
        }
        Field::Bytes64 => 8usize.checked_add(usize::try_from(prefix(b, at, 8)?).ok()?)?,
    };
    let end = at.checked_add(len)?;
    if end > b.len() {
        return None;
    }
    if let Field::StrMap = field {
        // Every key and value inside the map's own bytes.
        let map = &b[at + 4..end];
        let mut pos = 0;
        while pos < map.len() {
            pos += field_len(map, pos, Field::Bytes32)?;
        }
    }
    Some(len)
}

/// `Err(reason)` when a field of the record (opcode `op`, content `body`) claims more bytes than
/// the record has.
pub fn check_record(op: u8, body: &[u8]) -> Result<(), String> {
    let mut at = 0;
    for (i, &field) in layout(op).iter().enumerate() {
        match field_len(body, at, field) {
            Some(len) => at += len,
            None => {
                return Err(format!(
                    "field {i} of a record with opcode 0x{op:02x} claims more than the \
                     record's {} bytes",
                    body.len()
                ));
            }
        }
    }
    Ok(())
}

/// Records of the summary section longer than this are not believed (the summary holds
/// schemas, channels and indexes: small records).
const SUMMARY_RECORD_LIMIT: u64 = 16 << 20;

/// Checks every record of the summary section (found through the footer) with
/// [`check_record`]; `Err` also when the footer or a record length is implausible. Reads only
/// the summary's records, one at a time.
pub fn check_summary(f: &mut (impl Read + Seek), size: u64) -> Result<(), String> {
    // Footer record (opcode, length, 20 bytes of fields) then the 8-byte magic.
    const FOOTER: u64 = 1 + 8 + 20;
    let footer_at = size
        .checked_sub(FOOTER + 8)
        .ok_or("too short for a footer")?;
    let mut footer = [0u8; FOOTER as usize];
    f.seek(SeekFrom::Start(footer_at))
        .map_err(|e| e.to_string())?;
    f.read_exact(&mut footer).map_err(|e| e.to_string())?;
    let summary_start = prefix(&footer, 9, 8).unwrap_or(0);
    if summary_start == 0 {
        return Ok(()); // no summary section
    }
    if summary_start > footer_at {
        return Err(format!("summary start {summary_start} is past the footer"));
    }
    let mut at = summary_start;
    f.seek(SeekFrom::Start(at)).map_err(|e| e.to_string())?;
    while at < footer_at {
        let mut head = [0u8; 9];
        f.read_exact(&mut head).map_err(|e| e.to_string())?;
        let len = prefix(&head, 1, 8).unwrap_or(u64::MAX);
        let end = (at + 9).checked_add(len).filter(|&e| e <= footer_at);
        let Some(end) = end else {
            return Err(format!("summary record at {at} runs past the footer"));
        };
        if layout(head[0]).is_empty() {
            f.seek(SeekFrom::Start(end)).map_err(|e| e.to_string())?;
        } else {
            if len > SUMMARY_RECORD_LIMIT {
                return Err(format!("summary record at {at} claims {len} bytes"));
            }
            let mut body = vec![0u8; len as usize];
            f.read_exact(&mut body).map_err(|e| e.to_string())?;
            check_record(head[0], &body)?;
        }
        at = end;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn strings_must_fit_the_record() {
        let mut header = string(b"ros2");
        header.extend(string(b"canopy"));
        assert_eq!(check_record(0x01, &header), Ok(()));
        // The library string claims 0xffff0000 bytes.
        let mut bad = string(b"ros2");
        bad.extend_from_slice(&0xffff_0000u32.to_le_bytes());
        let err = check_record(0x01, &bad).unwrap_err();
        assert!(
            err.contains("field 1 of a record with opcode 0x01"),
            "{err}"
        );
        // A channel whose metadata map holds a string running past the map.
        let mut ch = vec![1, 0, 1, 0];
        ch.extend(string(b"/tf"));
        ch.extend(string(b"cdr"));
        let mut map = string(b"k");
        map.extend_from_slice(&9u32.to_le_bytes());
        ch.extend(string(&map));
        assert!(check_record(0x04, &ch).is_err());
        // A chunk whose compression name claims 4 GB.
        let mut chunk = vec![0u8; 28];
        chunk.extend_from_slice(&0xf5ab_0000u32.to_le_bytes());
        assert!(check_record(0x06, &chunk).is_err());
        // Records without strings are not checked.
        assert_eq!(check_record(0x05, &[]), Ok(()));
    }
}
