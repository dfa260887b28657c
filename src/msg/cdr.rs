//! A small plain-CDR (XCDR1) reader and writer, as ROS 2 serializes messages.
//!
//! Layout: a 4-byte encapsulation header `[0x00, 0x00 (CDR_BE) | 0x01 (CDR_LE), options, options]`,
//! then the payload, in which every primitive is aligned to its own size counted from the first
//! payload byte (the header does not count). Strings are a `u32` length that includes the
//! terminating NUL, the bytes, then the NUL; sequences are a `u32` element count and the
//! elements; fixed-size arrays have no count.
//!
//! The reader never trusts a length: every count is checked against the bytes left before
//! anything is allocated, and nothing indexes past the buffer. Trailing bytes after the last
//! field are allowed (DDS pads payloads to a multiple of 4).

use super::error::{CdrFault, MsgError};

/// Size of the encapsulation header in front of every serialized message.
pub const ENCAPSULATION_LEN: usize = 4;

/// Reads one CDR message, borrowing from the serialized bytes.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    /// The payload: the bytes after the encapsulation header.
    payload: &'a [u8],
    /// The whole payload's length: more than `payload.len()` when only the message's first
    /// bytes were read ([`CdrReader::of_head`]); lengths are checked against it.
    payload_len: usize,
    /// Position in `payload` (alignment is relative to it).
    pos: usize,
    big_endian: bool,
    type_name: &'static str,
}

impl<'a> CdrReader<'a> {
    /// Parses the encapsulation header of `bytes`, a message of type `type_name` (used in errors).
    pub fn new(bytes: &'a [u8], type_name: &'static str) -> Result<Self, MsgError> {
        let fault = |fault| MsgError::Cdr {
            type_name,
            field: "encapsulation header",
            offset: 0,
            fault,
        };
        let (Some(header), Some(payload)) = (
            bytes.get(..ENCAPSULATION_LEN),
            bytes.get(ENCAPSULATION_LEN..),
        ) else {
            return Err(fault(CdrFault::Truncated {
                need: ENCAPSULATION_LEN,
                have: bytes.len(),
            }));
        };
        // Options (bytes 2..4) carry padding hints only; they do not change the layout.
        let big_endian = match (header[0], header[1]) {
            (0x00, 0x00) => true,
            (0x00, 0x01) => false,
            (a, b) => return Err(fault(CdrFault::BadEncapsulation { id: [a, b] })),
        };
        Ok(CdrReader {
            payload,
            payload_len: payload.len(),
            pos: 0,
            big_endian,
            type_name,
        })
    }

    /// A reader of a message's first bytes `head`, the whole message being `len` bytes: sequence
    /// lengths are checked against the whole message, as a full decode would, so a message cut
    /// short is still an error; reading past `head` is a truncation.
    pub fn of_head(head: &'a [u8], len: usize, type_name: &'static str) -> Result<Self, MsgError> {
        let mut r = CdrReader::new(head, type_name)?;
        r.payload_len = len.saturating_sub(ENCAPSULATION_LEN).max(r.payload.len());
        Ok(r)
    }

    /// Whether the message is big-endian (CDR_BE).
    pub fn is_big_endian(&self) -> bool {
        self.big_endian
    }

    /// Current position as a byte offset in the whole message (header included).
    pub fn offset(&self) -> usize {
        self.pos + ENCAPSULATION_LEN
    }

    /// Bytes left after the current position.
    pub fn remaining(&self) -> usize {
        self.payload_len.saturating_sub(self.pos)
    }

    fn error(&self, field: &'static str, fault: CdrFault) -> MsgError {
        MsgError::Cdr {
            type_name: self.type_name,
            field,
            offset: self.offset(),
            fault,
        }
    }

    /// Skips the padding that aligns the position to `n` bytes (a power of two).
    pub fn align(&mut self, n: usize, field: &'static str) -> Result<(), MsgError> {
        let pad = (n - self.pos % n) % n;
        if pad > self.remaining() {
            return Err(self.error(
                field,
                CdrFault::Truncated {
                    need: pad,
                    have: self.remaining(),
                },
            ));
        }
        self.pos += pad;
        Ok(())
    }

    /// Takes the next `n` bytes (no alignment).
    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], MsgError> {
        let end = self.pos.checked_add(n);
        match end.and_then(|end| self.payload.get(self.pos..end)) {
            Some(bytes) => {
                self.pos += n;
                Ok(bytes)
            }
            None => Err(self.error(
                field,
                CdrFault::Truncated {
                    need: n,
                    have: self.payload.len().saturating_sub(self.pos),
                },
            )),
        }
    }

    /// Aligns to `N` and reads `N` bytes.
    fn primitive<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], MsgError> {
        self.align(N, field)?;
        let bytes = self.take(N, field)?;
        let mut out = [0u8; N];
        out.copy_from_slice(bytes);
        Ok(out)
    }

    pub fn u8(&mut self, field: &'static str) -> Result<u8, MsgError> {
        Ok(self.primitive::<1>(field)?[0])
    }

    /// A ROS `bool` (one byte; any non-zero value reads as true, as rclcpp/rosbags do).
    pub fn bool(&mut self, field: &'static str) -> Result<bool, MsgError> {
        Ok(self.u8(field)? != 0)
    }

    pub fn u32(&mut self, field: &'static str) -> Result<u32, MsgError> {
        let b = self.primitive::<4>(field)?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    pub fn i32(&mut self, field: &'static str) -> Result<i32, MsgError> {
        let b = self.primitive::<4>(field)?;
        Ok(if self.big_endian {
            i32::from_be_bytes(b)
        } else {
            i32::from_le_bytes(b)
        })
    }

    pub fn f32(&mut self, field: &'static str) -> Result<f32, MsgError> {
        let b = self.primitive::<4>(field)?;
        Ok(if self.big_endian {
            f32::from_be_bytes(b)
        } else {
            f32::from_le_bytes(b)
        })
    }

    pub fn f64(&mut self, field: &'static str) -> Result<f64, MsgError> {
        let b = self.primitive::<8>(field)?;
        Ok(if self.big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        })
    }

    /// Reads a sequence count and checks that `count` elements of at least `min_elem_size`
    /// bytes each can fit in what is left, so the caller may allocate `count` elements.
    pub fn seq_len(
        &mut self,
        min_elem_size: usize,
        field: &'static str,
    ) -> Result<usize, MsgError> {
        let at = self.pos;
        let count = self.u32(field)?;
        let fits = usize::try_from(count)
            .ok()
            .and_then(|c| c.checked_mul(min_elem_size))
            .is_some_and(|need| need <= self.remaining());
        if !fits {
            let have = self.remaining();
            self.pos = at; // report the offset of the count itself
            return Err(self.error(
                field,
                CdrFault::LengthTooLarge {
                    count: u64::from(count),
                    elem_size: min_elem_size,
                    have,
                },
            ));
        }
        // `fits` implies the conversion succeeded.
        Ok(count as usize)
    }

    /// A `uint8[]` / `byte[]` sequence, borrowed (zero-copy).
    pub fn byte_seq(&mut self, field: &'static str) -> Result<&'a [u8], MsgError> {
        let n = self.seq_len(1, field)?;
        self.take(n, field)
    }

    /// A string, borrowed. A length of 0 (some non-ROS writers use it for "") reads as "".
    pub fn str(&mut self, field: &'static str) -> Result<&'a str, MsgError> {
        let at = self.pos;
        let n = self.seq_len(1, field)?;
        if n == 0 {
            return Ok("");
        }
        let bytes = self.take(n, field)?;
        let (text, nul) = bytes.split_at(n - 1);
        if nul != [0] {
            self.pos = at;
            return Err(self.error(field, CdrFault::StringNoNul { len: n }));
        }
        std::str::from_utf8(text).map_err(|e| {
            self.pos = at;
            self.error(
                field,
                CdrFault::InvalidUtf8 {
                    valid_up_to: e.valid_up_to(),
                },
            )
        })
    }

    /// A string, owned.
    pub fn string(&mut self, field: &'static str) -> Result<String, MsgError> {
        self.str(field).map(str::to_owned)
    }

    /// A `float64[]` sequence.
    pub fn f64_seq(&mut self, field: &'static str) -> Result<Vec<f64>, MsgError> {
        let n = self.seq_len(8, field)?;
        // `seq_len` bounded n by the bytes left, so the allocation is bounded by the input;
        // alignment padding before the first element is checked by the reads themselves.
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(self.f64(field)?);
        }
        Ok(out)
    }

    /// A `float64[N]` fixed-size array (no count).
    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], MsgError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }

    /// A `string[]` sequence (each element needs at least its 4-byte length).
    pub fn string_seq(&mut self, field: &'static str) -> Result<Vec<String>, MsgError> {
        let n = self.seq_len(4, field)?;
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(self.string(field)?);
        }
        Ok(out)
    }
}

/// Writes one CDR message: header first, then fields in order.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    big_endian: bool,
}

impl CdrWriter {
    /// Starts a message; options bytes are 0.
    pub fn new(big_endian: bool) -> Self {
        let mut buf = Vec::with_capacity(64);
        buf.extend_from_slice(&[0x00, if big_endian { 0x00 } else { 0x01 }, 0x00, 0x00]);
        CdrWriter { buf, big_endian }
    }

    /// Starts a message with room for `payload` bytes reserved (large images).
    pub fn with_capacity(big_endian: bool, payload: usize) -> Self {
        let mut w = CdrWriter::new(big_endian);
        w.buf.reserve(payload);
        w
    }

    pub fn is_big_endian(&self) -> bool {
        self.big_endian
    }

    /// Zero padding up to a multiple of `n` counted from the end of the header.
    pub fn align(&mut self, n: usize) {
        let pos = self.buf.len() - ENCAPSULATION_LEN;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    fn put(&mut self, be: &[u8], le: &[u8]) {
        self.align(be.len());
        self.buf
            .extend_from_slice(if self.big_endian { be } else { le });
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    pub fn u32(&mut self, v: u32) {
        self.put(&v.to_be_bytes(), &v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.put(&v.to_be_bytes(), &v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.put(&v.to_be_bytes(), &v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.put(&v.to_be_bytes(), &v.to_le_bytes());
    }

    /// A sequence count. Panics only if a sequence has more than `u32::MAX` elements, which
    /// CDR cannot express (a programming error of the caller, never input data).
    pub fn seq_len(&mut self, n: usize) {
        let n = u32::try_from(n).expect("CDR sequences hold at most u32::MAX elements");
        self.u32(n);
    }

    pub fn byte_seq(&mut self, data: &[u8]) {
        self.seq_len(data.len());
        self.buf.extend_from_slice(data);
    }

    pub fn string(&mut self, s: &str) {
        self.seq_len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    pub fn f64_seq(&mut self, v: &[f64]) {
        self.seq_len(v.len());
        for &x in v {
            self.f64(x);
        }
    }

    pub fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    pub fn string_seq<S: AsRef<str>>(&mut self, v: &[S]) {
        self.seq_len(v.len());
        for s in v {
            self.string(s.as_ref());
        }
    }

    /// The serialized message, header included.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut w = CdrWriter::new(false);
        w.u8(7);
        w.f64(1.5);
        let b = w.into_bytes();
        // header 4 + u8 1 + pad 7 + f64 8
        assert_eq!(b.len(), 20);
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(b[4], 7);
        assert_eq!(&b[5..12], &[0; 7]);
        assert_eq!(&b[12..], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&b, "t").unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn big_endian_header_and_values() {
        let mut w = CdrWriter::new(true);
        w.u32(0x0102_0304);
        let b = w.into_bytes();
        assert_eq!(b, vec![0, 0, 0, 0, 1, 2, 3, 4]);
        let mut r = CdrReader::new(&b, "t").unwrap();
        assert!(r.is_big_endian());
        assert_eq!(r.u32("x").unwrap(), 0x0102_0304);
    }

    #[test]
    fn rejects_unknown_encapsulation() {
        let err = CdrReader::new(&[0, 7, 0, 0], "t").unwrap_err();
        assert_eq!(
            err,
            MsgError::Cdr {
                type_name: "t",
                field: "encapsulation header",
                offset: 0,
                fault: CdrFault::BadEncapsulation { id: [0, 7] },
            }
        );
    }

    #[test]
    fn huge_count_is_an_error_not_an_allocation() {
        let mut w = CdrWriter::new(false);
        w.u32(u32::MAX);
        let b = w.into_bytes();
        let mut r = CdrReader::new(&b, "t").unwrap();
        let err = r.f64_seq("d").unwrap_err();
        match err {
            MsgError::Cdr {
                offset,
                fault: CdrFault::LengthTooLarge { count, .. },
                ..
            } => {
                assert_eq!(offset, 4);
                assert_eq!(count, u64::from(u32::MAX));
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn string_checks() {
        // length 3 but last byte not NUL
        let b = [0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', b'c'];
        let err = CdrReader::new(&b, "t").unwrap().str("s").unwrap_err();
        assert!(matches!(
            err,
            MsgError::Cdr {
                offset: 4,
                fault: CdrFault::StringNoNul { len: 3 },
                ..
            }
        ));
        let b = [0, 1, 0, 0, 3, 0, 0, 0, 0xff, b'b', 0];
        let err = CdrReader::new(&b, "t").unwrap().str("s").unwrap_err();
        assert!(matches!(
            err,
            MsgError::Cdr {
                fault: CdrFault::InvalidUtf8 { valid_up_to: 0 },
                ..
            }
        ));
        let b = [0, 1, 0, 0, 0, 0, 0, 0];
        assert_eq!(CdrReader::new(&b, "t").unwrap().str("s").unwrap(), "");
    }
}
