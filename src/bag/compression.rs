//! rosbag2's zstd compression: whole files (`compression_mode: FILE`) or each message's data
//! (`compression_mode: MESSAGE`).

use super::BagError;
use std::io::BufWriter;
use std::path::Path;

/// The four bytes every zstd frame starts with. A CDR message starts with 0x00, so the two
/// cannot be mistaken for each other.
pub const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];

pub fn is_zstd(data: &[u8]) -> bool {
    data.starts_with(&ZSTD_MAGIC)
}

/// Decompresses one message's data (one or more zstd frames).
pub fn decompress_message(data: &[u8]) -> std::io::Result<Vec<u8>> {
    zstd::stream::decode_all(data)
}

/// Compresses one message's data into one zstd frame (deterministic for a given level).
pub fn compress_message(data: &[u8], level: i32) -> std::io::Result<Vec<u8>> {
    zstd::bulk::compress(data, level)
}

/// Streams `src` (a zstd-compressed file) into `dst`, never holding the whole file in memory.
pub fn decompress_file(src: &Path, dst: &Path) -> Result<(), BagError> {
    let input = std::fs::File::open(src).map_err(|e| BagError::io(src, e))?;
    let output = std::fs::File::create(dst).map_err(|e| BagError::io(dst, e))?;
    let mut writer = BufWriter::new(output);
    zstd::stream::copy_decode(std::io::BufReader::new(input), &mut writer).map_err(|source| {
        BagError::DecompressFile {
            path: src.to_path_buf(),
            source,
        }
    })?;
    // Flushed, not synced: the copy is read once and deleted with the `Bag`, so it needs no
    // durability, and an fsync (plus the then-allocated blocks' discard on delete) cost ~7 ms
    // per file (measured by the fuzz harness, tests/it/fuzz.rs).
    writer
        .into_inner()
        .map(drop)
        .map_err(|e| BagError::io(dst, e.into_error()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_round_trip_and_magic() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i % 7) as u8).collect();
        let z = compress_message(&data, 3).unwrap();
        assert!(is_zstd(&z));
        assert!(!is_zstd(&data));
        assert_eq!(decompress_message(&z).unwrap(), data);
        assert!(decompress_message(&z[..z.len() / 2]).is_err());
    }
}
