//! Integration tests: msg (CDR messages, ros2msg schemas, pixel payloads).
//!
//! - `bytes`: hand-built CDR byte vectors, checked byte by byte against the CDR rules.
//! - `roundtrip`: every type, LE and BE, seeded random values; every strict prefix is an error.
//! - `schema`: an independent, schema-driven CDR decoder reads our bytes from `DEFINITION`
//!   alone (what rosbags / mcap-ros2-support do), so the schema text matches the encoder.
//! - `pixels`: raw depth/colour decoding, PNG/JPEG, compressedDepth, real RGB-D frames.

use canopy::msg::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn header(sec: i32, nanosec: u32, frame_id: &str) -> Header {
    Header {
        stamp: Time { sec, nanosec },
        frame_id: frame_id.to_owned(),
    }
}

mod bytes {
    use super::*;
    use std::f64::consts::FRAC_1_SQRT_2;

    /// Header { stamp: (sec, nanosec), frame_id } as CDR_LE, written out by hand.
    fn header_le(sec: i32, nanosec: u32, frame: &str) -> Vec<u8> {
        let mut b = vec![0x00, 0x01, 0x00, 0x00];
        b.extend_from_slice(&sec.to_le_bytes());
        b.extend_from_slice(&nanosec.to_le_bytes());
        b.extend_from_slice(&(frame.len() as u32 + 1).to_le_bytes());
        b.extend_from_slice(frame.as_bytes());
        b.push(0);
        b
    }

    #[test]
    fn header_le_exact_bytes() {
        let h = header(1_700_000_000, 123_456_789, "cam");
        let got = h.encode(false);
        let want = vec![
            0x00, 0x01, 0x00, 0x00, // CDR_LE, options
            0x00, 0xf1, 0x53, 0x65, // sec 1_700_000_000 = 0x6553f100
            0x15, 0xcd, 0x5b, 0x07, // nanosec 123_456_789 = 0x075bcd15
            0x04, 0x00, 0x00, 0x00, // frame_id length incl. NUL
            b'c', b'a', b'm', 0x00,
        ];
        assert_eq!(got, want);
        assert_eq!(got, header_le(1_700_000_000, 123_456_789, "cam"));
        assert_eq!(Header::decode(&want).unwrap(), h);
    }

    #[test]
    fn header_be_exact_bytes() {
        let h = header(-2, 5, "");
        let got = h.encode(true);
        let want = vec![
            0x00, 0x00, 0x00, 0x00, // CDR_BE
            0xff, 0xff, 0xff, 0xfe, // sec -2
            0x00, 0x00, 0x00, 0x05, // nanosec 5
            0x00, 0x00, 0x00, 0x01, // "" is length 1 (just the NUL)
            0x00,
        ];
        assert_eq!(got, want);
        assert_eq!(Header::decode(&want).unwrap(), h);
    }

    /// PoseStamped with an odd-length frame_id: after the string the payload position is odd,
    /// and the first float64 must start at the next multiple of 8 counted from the first byte
    /// after the 4-byte encapsulation header.
    fn pose_stamped_bytes(big: bool) -> Vec<u8> {
        let put_u32 = |b: &mut Vec<u8>, v: u32| {
            b.extend_from_slice(&if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            })
        };
        let mut b = vec![0x00, if big { 0x00 } else { 0x01 }, 0x00, 0x00];
        put_u32(&mut b, 42); // sec          payload 0..4
        put_u32(&mut b, 7); // nanosec       payload 4..8
        put_u32(&mut b, 6); // len("world")+1 payload 8..12
        b.extend_from_slice(b"world\0"); //  payload 12..18
        assert_eq!(b.len() - 4, 18);
        b.extend_from_slice(&[0; 6]); // pad to payload 24 (multiple of 8)
        for v in [1.5f64, -2.25, 3.0, 0.0, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2] {
            b.extend_from_slice(&if big {
                v.to_be_bytes()
            } else {
                v.to_le_bytes()
            });
        }
        assert_eq!(b.len(), 4 + 24 + 56);
        b
    }

    fn pose_stamped() -> PoseStamped {
        PoseStamped {
            header: header(42, 7, "world"),
            pose: Pose {
                position: [1.5, -2.25, 3.0],
                orientation: [0.0, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2],
            },
        }
    }

    #[test]
    fn pose_stamped_float64_alignment_after_odd_string() {
        for big in [false, true] {
            let want = pose_stamped_bytes(big);
            assert_eq!(pose_stamped().encode(big), want, "big_endian={big}");
            assert_eq!(PoseStamped::decode(&want).unwrap(), pose_stamped());
            // Padding bytes are zero and sit exactly at payload 18..24 (message 22..28).
            assert_eq!(&want[22..28], &[0; 6]);
        }
    }

    #[test]
    fn trailing_bytes_are_ignored() {
        let mut b = pose_stamped_bytes(false);
        b.extend_from_slice(&[0xaa; 7]);
        assert_eq!(PoseStamped::decode(&b).unwrap(), pose_stamped());
    }

    #[test]
    fn float32_and_float64_layout() {
        assert_eq!(
            Float32 { data: 1.0 }.encode(false),
            vec![0, 1, 0, 0, 0x00, 0x00, 0x80, 0x3f]
        );
        assert_eq!(
            Float32 { data: 1.0 }.encode(true),
            vec![0, 0, 0, 0, 0x3f, 0x80, 0x00, 0x00]
        );
        // float64 at payload 0 needs no padding.
        let b = Float64 { data: -0.5 }.encode(false);
        assert_eq!(b.len(), 12);
        assert_eq!(&b[4..], &(-0.5f64).to_le_bytes());
    }

    #[test]
    fn image_layout_and_zero_copy() {
        let pixels: Vec<u8> = (0..12).collect();
        let img = Image {
            header: header(1, 2, "ab"), // payload: 4+4+4+3 = 15
            height: 2,
            width: 3,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 6,
            data: &pixels,
        };
        let b = img.encode(false);
        // height at payload 16 (pad 1), width 20, encoding len 24, "mono8\0" 28..34,
        // is_bigendian 34, step at 36 (pad 1), data count 40, data 44..56.
        assert_eq!(b[4 + 15], 0);
        assert_eq!(&b[4 + 16..4 + 20], &2u32.to_le_bytes());
        assert_eq!(&b[4 + 20..4 + 24], &3u32.to_le_bytes());
        assert_eq!(&b[4 + 24..4 + 28], &6u32.to_le_bytes());
        assert_eq!(&b[4 + 28..4 + 34], b"mono8\0");
        assert_eq!(b[4 + 34], 0);
        assert_eq!(&b[4 + 36..4 + 40], &6u32.to_le_bytes());
        assert_eq!(&b[4 + 40..4 + 44], &12u32.to_le_bytes());
        assert_eq!(&b[4 + 44..], &pixels[..]);
        let back = Image::decode(&b).unwrap();
        assert_eq!(back, img);
        // The payload is borrowed from the message buffer, not copied.
        assert_eq!(back.data.as_ptr(), b[4 + 44..].as_ptr());
    }

    #[test]
    fn errors_name_field_and_offset() {
        let mut b = pose_stamped_bytes(false);
        b.truncate(4 + 24 + 8 * 3 + 5); // inside orientation.x
        match PoseStamped::decode(&b).unwrap_err() {
            MsgError::Cdr {
                type_name,
                field,
                offset,
                fault: CdrFault::Truncated { need: 8, have: 5 },
            } => {
                assert_eq!(type_name, "geometry_msgs/msg/PoseStamped");
                assert_eq!(field, "pose.orientation");
                assert_eq!(offset, 4 + 24 + 24);
            }
            e => panic!("unexpected {e:?}"),
        }
        // A frame_id length far beyond the buffer.
        let mut b = header_le(1, 2, "x");
        b[12..16].copy_from_slice(&0x7fff_ffffu32.to_le_bytes());
        let e = Header::decode(&b).unwrap_err();
        assert!(
            matches!(
                e,
                MsgError::Cdr {
                    field: "header.frame_id",
                    offset: 12,
                    fault: CdrFault::LengthTooLarge {
                        count: 0x7fff_ffff,
                        ..
                    },
                    ..
                }
            ),
            "{e:?}"
        );
        let text = e.to_string();
        assert!(
            text.contains("std_msgs/msg/Header") && text.contains("byte 12"),
            "{text}"
        );
        // Bad encapsulation (XCDR2 little-endian id 0x0007).
        let e = Header::decode(&[0, 7, 0, 0, 1, 2, 3]).unwrap_err();
        assert!(matches!(
            e,
            MsgError::Cdr {
                fault: CdrFault::BadEncapsulation { id: [0, 7] },
                ..
            }
        ));
        assert!(Header::decode(&[0, 1]).is_err());
        // A string whose last byte is not NUL.
        let mut b = header_le(1, 2, "abc");
        let last = b.len() - 1;
        b[last] = b'!';
        assert!(matches!(
            Header::decode(&b).unwrap_err(),
            MsgError::Cdr {
                fault: CdrFault::StringNoNul { len: 4 },
                ..
            }
        ));
        // Invalid UTF-8.
        let mut b = header_le(1, 2, "abc");
        b[17] = 0xc3; // 'b' -> a lone lead byte
        assert!(matches!(
            Header::decode(&b).unwrap_err(),
            MsgError::Cdr {
                fault: CdrFault::InvalidUtf8 { valid_up_to: 1 },
                ..
            }
        ));
    }

    #[test]
    fn huge_sequence_counts_do_not_allocate() {
        // TFMessage claiming 2^32-1 transforms in an 8-byte message.
        let b = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff];
        assert!(matches!(
            TfMessage::decode(&b).unwrap_err(),
            MsgError::Cdr {
                field: "transforms",
                fault: CdrFault::LengthTooLarge { .. },
                ..
            }
        ));
        let mut js = JointState::default().encode(false);
        let n = js.len();
        js[n - 4..].copy_from_slice(&u32::MAX.to_le_bytes()); // effort count
        assert!(JointState::decode(&js).is_err());
    }
}

/// Seeded random values of every type.
mod sample {
    use super::*;

    pub fn string(rng: &mut ChaCha8Rng) -> String {
        // Odd and even lengths, non-ASCII included, so alignment after strings varies.
        let n = rng.random_range(0..12usize);
        (0..n)
            .map(|_| match rng.random_range(0..10u32) {
                0 => 'é',
                1 => '_',
                _ => char::from(b'a' + rng.random_range(0..26u8)),
            })
            .collect()
    }

    pub fn header(rng: &mut ChaCha8Rng) -> Header {
        Header {
            stamp: Time {
                sec: rng.random(),
                nanosec: rng.random_range(0..1_000_000_000),
            },
            frame_id: string(rng),
        }
    }

    pub fn f64s(rng: &mut ChaCha8Rng, max: usize) -> Vec<f64> {
        let n = rng.random_range(0..=max);
        (0..n).map(|_| rng.random_range(-1e3..1e3)).collect()
    }

    pub fn arr<const N: usize>(rng: &mut ChaCha8Rng) -> [f64; N] {
        std::array::from_fn(|_| rng.random_range(-10.0..10.0))
    }

    pub fn camera_info(rng: &mut ChaCha8Rng) -> CameraInfo {
        CameraInfo {
            header: header(rng),
            height: rng.random_range(1..2000),
            width: rng.random_range(2000..4000),
            distortion_model: string(rng),
            d: f64s(rng, 8),
            k: arr(rng),
            r: arr(rng),
            p: arr(rng),
            binning_x: rng.random_range(0..4),
            binning_y: rng.random_range(4..8),
            roi: RegionOfInterest {
                x_offset: rng.random(),
                y_offset: rng.random(),
                height: rng.random(),
                width: rng.random(),
                do_rectify: rng.random(),
            },
        }
    }

    pub fn transform_stamped(rng: &mut ChaCha8Rng) -> TransformStamped {
        TransformStamped {
            header: header(rng),
            child_frame_id: string(rng),
            transform: Transform {
                translation: arr(rng),
                rotation: arr(rng),
            },
        }
    }

    pub fn tf(rng: &mut ChaCha8Rng) -> TfMessage {
        let n = rng.random_range(0..4);
        TfMessage {
            transforms: (0..n).map(|_| transform_stamped(rng)).collect(),
        }
    }

    pub fn pose_stamped(rng: &mut ChaCha8Rng) -> PoseStamped {
        PoseStamped {
            header: header(rng),
            pose: Pose {
                position: arr(rng),
                orientation: arr(rng),
            },
        }
    }

    pub fn joint_state(rng: &mut ChaCha8Rng) -> JointState {
        let n = rng.random_range(0..4);
        JointState {
            header: header(rng),
            name: (0..n).map(|_| string(rng)).collect(),
            position: f64s(rng, 3),
            velocity: f64s(rng, 3),
            effort: f64s(rng, 3),
        }
    }

    pub fn bytes(rng: &mut ChaCha8Rng) -> Vec<u8> {
        let n = rng.random_range(0..40);
        (0..n).map(|_| rng.random()).collect()
    }

    pub fn image<'a>(rng: &mut ChaCha8Rng, data: &'a [u8]) -> Image<'a> {
        Image {
            header: header(rng),
            height: rng.random_range(0..100),
            width: rng.random_range(100..200),
            encoding: string(rng),
            is_bigendian: rng.random_range(0..2),
            step: rng.random(),
            data,
        }
    }

    pub fn compressed<'a>(rng: &mut ChaCha8Rng, data: &'a [u8]) -> CompressedImage<'a> {
        CompressedImage {
            header: header(rng),
            format: string(rng),
            data,
        }
    }
}

/// Asserts encode/decode round trips in both byte orders, that the two orders differ only
/// where multi-byte values are, and that every strict prefix fails to decode (never panics).
fn check_round_trip<'a, M>(msg: &M, le: &'a [u8], be: &'a [u8])
where
    M: RosMessage<'a> + PartialEq + std::fmt::Debug,
{
    assert_eq!(le[..2], [0, 1]);
    assert_eq!(be[..2], [0, 0]);
    assert_eq!(le.len(), be.len(), "same layout in both orders");
    assert_eq!(&M::decode(le).unwrap(), msg);
    assert_eq!(&M::decode(be).unwrap(), msg);
    for cut in 0..le.len() {
        assert!(
            M::decode(&le[..cut]).is_err(),
            "LE prefix {cut} of {}",
            le.len()
        );
        assert!(
            M::decode(&be[..cut]).is_err(),
            "BE prefix {cut} of {}",
            be.len()
        );
    }
}

mod roundtrip {
    use super::*;

    const CASES: usize = 300;

    macro_rules! owned_case {
        ($name:ident, $make:expr) => {
            #[test]
            fn $name() {
                let mut rng = ChaCha8Rng::seed_from_u64(0xC0FFEE ^ stringify!($name).len() as u64);
                #[allow(clippy::redundant_closure_call)]
                for _ in 0..CASES {
                    let msg = ($make)(&mut rng);
                    let (le, be) = (msg.encode(false), msg.encode(true));
                    check_round_trip(&msg, &le, &be);
                }
            }
        };
    }

    owned_case!(time, |r: &mut ChaCha8Rng| sample::header(r).stamp);
    owned_case!(header, sample::header);
    owned_case!(camera_info, sample::camera_info);
    owned_case!(transform_stamped, sample::transform_stamped);
    owned_case!(tf_message, sample::tf);
    owned_case!(pose_stamped, sample::pose_stamped);
    owned_case!(joint_state, sample::joint_state);
    owned_case!(float32, |r: &mut ChaCha8Rng| Float32 {
        data: r.random_range(-1e6f32..1e6)
    });
    owned_case!(float64, |r: &mut ChaCha8Rng| Float64 {
        data: r.random_range(-1e9..1e9)
    });

    #[test]
    fn image_and_compressed_image() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..CASES {
            let data = sample::bytes(&mut rng);
            let img = sample::image(&mut rng, &data);
            let (le, be) = (img.encode(false), img.encode(true));
            check_round_trip(&img, &le, &be);
            let c = sample::compressed(&mut rng, &data);
            let (le, be) = (c.encode(false), c.encode(true));
            check_round_trip(&c, &le, &be);
        }
    }

    #[test]
    fn empty_sequences_and_strings() {
        let js = JointState::default();
        let b = js.encode(false);
        // header (4+4+4+1 = 13) pad to 16, four empty counts.
        assert_eq!(b.len(), 4 + 16 + 16);
        check_round_trip(&js, &b, &js.encode(true));
        let tf = TfMessage::default();
        assert_eq!(tf.encode(false), vec![0, 1, 0, 0, 0, 0, 0, 0]);
        check_round_trip(&tf, &tf.encode(false), &tf.encode(true));
        let ci = CameraInfo::default();
        check_round_trip(&ci, &ci.encode(false), &ci.encode(true));
        let img = Image::default();
        check_round_trip(&img, &img.encode(false), &img.encode(true));
    }

    #[test]
    fn random_garbage_never_panics() {
        // Bit flips and random bytes on valid messages: decoding returns, Ok or Err.
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        for _ in 0..2000 {
            let mut b = sample::camera_info(&mut rng).encode(rng.random());
            let i = rng.random_range(0..b.len());
            b[i] = rng.random();
            let _ = CameraInfo::decode(&b);
            let mut t = sample::tf(&mut rng).encode(rng.random());
            let i = rng.random_range(0..t.len());
            t[i] = rng.random();
            let _ = TfMessage::decode(&t);
            let _ = JointState::decode(&t);
            let _ = Image::decode(&t);
        }
    }
}

/// An independent reader driven only by the `ros2msg` text: parses `DEFINITION` the way
/// third-party tools do and walks the CDR bytes with its own alignment logic.
mod schema {
    use super::*;
    use std::collections::HashMap;

    #[derive(Debug, Clone, PartialEq)]
    enum V {
        U(u64),
        I(i64),
        F(f64),
        S(String),
        List(Vec<V>),
        Struct(Vec<(String, V)>),
    }

    #[derive(Debug, Clone)]
    struct Field {
        ty: String,
        /// None: scalar; Some(None): sequence; Some(Some(n)): fixed array.
        array: Option<Option<usize>>,
        name: String,
    }

    const SEP: &str =
        "================================================================================";

    /// Type name -> fields, for the root (named `root`) and every `MSG:` section.
    fn parse(def: &str, root: &str) -> HashMap<String, Vec<Field>> {
        let mut types = HashMap::new();
        let mut name = root.replace("/msg/", "/");
        let mut fields = Vec::new();
        let mut lines = def.lines();
        while let Some(line) = lines.next() {
            if line == SEP {
                let msg = lines.next().expect("MSG: line after separator");
                let next = msg.strip_prefix("MSG: ").expect("MSG: prefix");
                let prev = std::mem::replace(&mut name, next.to_owned());
                assert!(
                    types.insert(prev, std::mem::take(&mut fields)).is_none(),
                    "duplicate section"
                );
                continue;
            }
            let line = line.split('#').next().unwrap().trim();
            if line.is_empty() {
                continue;
            }
            let mut parts = line.split_whitespace();
            let ty = parts.next().unwrap();
            let fname = parts.next().expect("field name");
            assert!(!fname.contains('='), "constants are not expected: {line}");
            let (base, array) = match ty.split_once('[') {
                None => (ty, None),
                Some((b, rest)) => {
                    let n = rest.strip_suffix(']').unwrap();
                    (
                        b,
                        Some(if n.is_empty() {
                            None
                        } else {
                            Some(n.parse().unwrap())
                        }),
                    )
                }
            };
            let pkg = name.split('/').next().unwrap();
            let base = if is_primitive(base) || base.contains('/') {
                base.to_owned()
            } else {
                format!("{pkg}/{base}")
            };
            fields.push(Field {
                ty: base,
                array,
                name: fname.to_owned(),
            });
        }
        assert!(types.insert(name, fields).is_none(), "duplicate section");
        types
    }

    fn is_primitive(t: &str) -> bool {
        matches!(
            t,
            "bool"
                | "byte"
                | "char"
                | "int8"
                | "uint8"
                | "int16"
                | "uint16"
                | "int32"
                | "uint32"
                | "int64"
                | "uint64"
                | "float32"
                | "float64"
                | "string"
        )
    }

    struct Walk<'b> {
        b: &'b [u8],
        pos: usize,
        big: bool,
        types: &'b HashMap<String, Vec<Field>>,
    }

    impl Walk<'_> {
        fn raw<const N: usize>(&mut self) -> [u8; N] {
            self.pos = self.pos.div_ceil(N) * N;
            let mut a = [0u8; N];
            a.copy_from_slice(&self.b[4 + self.pos..4 + self.pos + N]);
            self.pos += N;
            if self.big == cfg!(target_endian = "little") {
                a.reverse();
            }
            a
        }

        fn prim(&mut self, t: &str) -> V {
            match t {
                "bool" | "byte" | "char" | "uint8" => V::U(u64::from(self.raw::<1>()[0])),
                "int8" => V::I(i64::from(self.raw::<1>()[0] as i8)),
                "uint16" => V::U(u64::from(u16::from_ne_bytes(self.raw()))),
                "int16" => V::I(i64::from(i16::from_ne_bytes(self.raw()))),
                "uint32" => V::U(u64::from(u32::from_ne_bytes(self.raw()))),
                "int32" => V::I(i64::from(i32::from_ne_bytes(self.raw()))),
                "uint64" => V::U(u64::from_ne_bytes(self.raw())),
                "int64" => V::I(i64::from_ne_bytes(self.raw())),
                "float32" => V::F(f64::from(f32::from_ne_bytes(self.raw()))),
                "float64" => V::F(f64::from_ne_bytes(self.raw())),
                "string" => {
                    let n = u32::from_ne_bytes(self.raw()) as usize;
                    let s = &self.b[4 + self.pos..4 + self.pos + n];
                    self.pos += n;
                    assert_eq!(s.last(), Some(&0), "NUL");
                    V::S(String::from_utf8(s[..n - 1].to_vec()).unwrap())
                }
                _ => self.value(t),
            }
        }

        fn value(&mut self, t: &str) -> V {
            if is_primitive(t) {
                return self.prim(t);
            }
            let fields = self
                .types
                .get(t)
                .unwrap_or_else(|| panic!("no MSG: section for {t}"))
                .clone();
            let mut out = Vec::new();
            for f in &fields {
                let v = match f.array {
                    None => self.value(&f.ty),
                    Some(n) => {
                        let n = n.unwrap_or_else(|| u32::from_ne_bytes(self.raw()) as usize);
                        V::List((0..n).map(|_| self.value(&f.ty)).collect())
                    }
                };
                out.push((f.name.clone(), v));
            }
            V::Struct(out)
        }
    }

    /// Decodes `bytes` with the schema only; checks every section is used and every byte read.
    fn decode_by_schema<'a, M: RosMessage<'a>>(bytes: &[u8]) -> V {
        let types = parse(M::DEFINITION, M::TYPE_NAME);
        let root = M::TYPE_NAME.replace("/msg/", "/");
        let mut w = Walk {
            b: bytes,
            pos: 0,
            big: bytes[1] == 0,
            types: &types,
        };
        let v = w.value(&root);
        assert_eq!(
            w.pos + 4,
            bytes.len(),
            "{root}: schema must consume every byte"
        );
        // Every section is referenced by some field (no stray definitions).
        for name in types.keys().filter(|n| **n != root) {
            assert!(
                types.values().flatten().any(|f| &f.ty == name),
                "{root}: unused section {name}"
            );
        }
        v
    }

    fn get<'v>(v: &'v V, path: &str) -> &'v V {
        path.split('.').fold(v, |v, key| match v {
            V::Struct(fs) => {
                &fs.iter()
                    .find(|(n, _)| n == key)
                    .unwrap_or_else(|| panic!("{key}"))
                    .1
            }
            V::List(items) => &items[key.parse::<usize>().unwrap()],
            _ => panic!("{key} of a primitive"),
        })
    }

    fn f64s(v: &V) -> Vec<f64> {
        match v {
            V::List(items) => items
                .iter()
                .map(|x| match x {
                    V::F(f) => *f,
                    o => panic!("{o:?}"),
                })
                .collect(),
            o => panic!("{o:?}"),
        }
    }

    fn check_header(v: &V, h: &Header) {
        assert_eq!(get(v, "header.stamp.sec"), &V::I(i64::from(h.stamp.sec)));
        assert_eq!(
            get(v, "header.stamp.nanosec"),
            &V::U(u64::from(h.stamp.nanosec))
        );
        assert_eq!(get(v, "header.frame_id"), &V::S(h.frame_id.clone()));
    }

    #[test]
    fn definitions_decode_our_bytes() {
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        for i in 0..100 {
            let big = i % 2 == 1;

            let m = sample::camera_info(&mut rng);
            let v = decode_by_schema::<CameraInfo>(&m.encode(big));
            check_header(&v, &m.header);
            assert_eq!(get(&v, "height"), &V::U(u64::from(m.height)));
            assert_eq!(get(&v, "width"), &V::U(u64::from(m.width)));
            assert_eq!(
                get(&v, "distortion_model"),
                &V::S(m.distortion_model.clone())
            );
            assert_eq!(f64s(get(&v, "d")), m.d);
            assert_eq!(f64s(get(&v, "k")), m.k);
            assert_eq!(f64s(get(&v, "r")), m.r);
            assert_eq!(f64s(get(&v, "p")), m.p);
            assert_eq!(get(&v, "binning_x"), &V::U(u64::from(m.binning_x)));
            assert_eq!(get(&v, "binning_y"), &V::U(u64::from(m.binning_y)));
            assert_eq!(get(&v, "roi.x_offset"), &V::U(u64::from(m.roi.x_offset)));
            assert_eq!(get(&v, "roi.y_offset"), &V::U(u64::from(m.roi.y_offset)));
            assert_eq!(get(&v, "roi.height"), &V::U(u64::from(m.roi.height)));
            assert_eq!(get(&v, "roi.width"), &V::U(u64::from(m.roi.width)));
            assert_eq!(
                get(&v, "roi.do_rectify"),
                &V::U(u64::from(m.roi.do_rectify))
            );

            let m = sample::tf(&mut rng);
            let v = decode_by_schema::<TfMessage>(&m.encode(big));
            for (k, t) in m.transforms.iter().enumerate() {
                let e = get(&v, &format!("transforms.{k}"));
                check_header(e, &t.header);
                assert_eq!(get(e, "child_frame_id"), &V::S(t.child_frame_id.clone()));
                let tr = t.transform.translation;
                let q = t.transform.rotation;
                for (axis, val) in ["x", "y", "z"].iter().zip(tr) {
                    assert_eq!(get(e, &format!("transform.translation.{axis}")), &V::F(val));
                }
                for (axis, val) in ["x", "y", "z", "w"].iter().zip(q) {
                    assert_eq!(get(e, &format!("transform.rotation.{axis}")), &V::F(val));
                }
            }
            let m = sample::transform_stamped(&mut rng);
            let v = decode_by_schema::<TransformStamped>(&m.encode(big));
            check_header(&v, &m.header);
            assert_eq!(
                get(&v, "transform.rotation.w"),
                &V::F(m.transform.rotation[3])
            );

            let m = sample::pose_stamped(&mut rng);
            let v = decode_by_schema::<PoseStamped>(&m.encode(big));
            check_header(&v, &m.header);
            for (axis, val) in ["x", "y", "z"].iter().zip(m.pose.position) {
                assert_eq!(get(&v, &format!("pose.position.{axis}")), &V::F(val));
            }
            for (axis, val) in ["x", "y", "z", "w"].iter().zip(m.pose.orientation) {
                assert_eq!(get(&v, &format!("pose.orientation.{axis}")), &V::F(val));
            }

            let m = sample::joint_state(&mut rng);
            let v = decode_by_schema::<JointState>(&m.encode(big));
            check_header(&v, &m.header);
            let names: Vec<V> = m.name.iter().map(|s| V::S(s.clone())).collect();
            assert_eq!(get(&v, "name"), &V::List(names));
            assert_eq!(f64s(get(&v, "position")), m.position);
            assert_eq!(f64s(get(&v, "velocity")), m.velocity);
            assert_eq!(f64s(get(&v, "effort")), m.effort);

            let data = sample::bytes(&mut rng);
            let m = sample::image(&mut rng, &data);
            let v = decode_by_schema::<Image>(&m.encode(big));
            check_header(&v, &m.header);
            assert_eq!(get(&v, "height"), &V::U(u64::from(m.height)));
            assert_eq!(get(&v, "width"), &V::U(u64::from(m.width)));
            assert_eq!(get(&v, "encoding"), &V::S(m.encoding.clone()));
            assert_eq!(get(&v, "is_bigendian"), &V::U(u64::from(m.is_bigendian)));
            assert_eq!(get(&v, "step"), &V::U(u64::from(m.step)));
            let bytes: Vec<V> = data.iter().map(|&b| V::U(u64::from(b))).collect();
            assert_eq!(get(&v, "data"), &V::List(bytes.clone()));

            let m = sample::compressed(&mut rng, &data);
            let v = decode_by_schema::<CompressedImage>(&m.encode(big));
            check_header(&v, &m.header);
            assert_eq!(get(&v, "format"), &V::S(m.format.clone()));
            assert_eq!(get(&v, "data"), &V::List(bytes));

            let v = decode_by_schema::<Float32>(&Float32 { data: 0.25 }.encode(big));
            assert_eq!(get(&v, "data"), &V::F(0.25));
            let v = decode_by_schema::<Float64>(&Float64 { data: -8.5 }.encode(big));
            assert_eq!(get(&v, "data"), &V::F(-8.5));
        }
    }

    #[test]
    fn definition_lookup_matches_types() {
        use canopy::msg::schema::definition;
        let all = [
            (Image::TYPE_NAME, Image::DEFINITION),
            (CompressedImage::TYPE_NAME, CompressedImage::DEFINITION),
            (CameraInfo::TYPE_NAME, CameraInfo::DEFINITION),
            (TransformStamped::TYPE_NAME, TransformStamped::DEFINITION),
            (TfMessage::TYPE_NAME, TfMessage::DEFINITION),
            (PoseStamped::TYPE_NAME, PoseStamped::DEFINITION),
            (JointState::TYPE_NAME, JointState::DEFINITION),
            (Float32::TYPE_NAME, Float32::DEFINITION),
            (Float64::TYPE_NAME, Float64::DEFINITION),
            (Header::TYPE_NAME, Header::DEFINITION),
        ];
        for (name, def) in all {
            assert_eq!(definition(name), Some(def), "{name}");
            assert_eq!(definition(&name.replace("/msg/", "/")), Some(def), "{name}");
        }
    }

    #[test]
    fn definition_texts() {
        // The root text comes first, without a separator; dependencies follow, each once.
        assert!(
            PoseStamped::DEFINITION
                .starts_with("std_msgs/Header header\ngeometry_msgs/Pose pose\n")
        );
        let sections: Vec<&str> = TfMessage::DEFINITION
            .lines()
            .filter_map(|l| l.strip_prefix("MSG: "))
            .collect();
        assert_eq!(
            sections,
            [
                "geometry_msgs/TransformStamped",
                "std_msgs/Header",
                "builtin_interfaces/Time",
                "geometry_msgs/Transform",
                "geometry_msgs/Vector3",
                "geometry_msgs/Quaternion"
            ]
        );
        assert!(CameraInfo::DEFINITION.contains("\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n"));
        assert!(CameraInfo::DEFINITION.contains("MSG: sensor_msgs/RegionOfInterest\n"));
        assert_eq!(Float64::DEFINITION, "float64 data\n");
    }
}

mod pixels {
    use super::*;
    use canopy::msg::image::{pack_f32, pack_u16};
    use std::path::PathBuf;

    fn image<'a>(
        encoding: &str,
        w: u32,
        h: u32,
        big: bool,
        step: u32,
        data: &'a [u8],
    ) -> Image<'a> {
        Image {
            header: Header::default(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: u8::from(big),
            step,
            data,
        }
    }

    /// Lays `rows` out at `step` bytes per row, filling padding with 0xEE.
    fn padded(rows: &[Vec<u8>], step: usize) -> Vec<u8> {
        let mut out = Vec::new();
        for r in rows {
            out.extend_from_slice(r);
            out.resize(out.len() + step - r.len(), 0xee);
        }
        out
    }

    #[test]
    fn depth_16uc1_big_endian_with_padded_step() {
        let vals: [[u16; 3]; 2] = [[1, 0x0102, 65535], [1000, 0, 4242]];
        for big in [false, true] {
            let rows: Vec<Vec<u8>> = vals.iter().map(|r| pack_u16(r, big)).collect();
            let data = padded(&rows, 8); // 6 bytes of pixels + 2 padding per row
            for enc in ["16UC1", "mono16"] {
                let d = decode_depth(&image(enc, 3, 2, big, 8, &data)).unwrap();
                assert_eq!((d.width, d.height), (3, 2));
                assert_eq!(
                    d.data,
                    DepthData::U16(vec![1, 0x0102, 65535, 1000, 0, 4242])
                );
            }
            // Last row without its padding is accepted.
            let d = decode_depth(&image("16UC1", 3, 2, big, 8, &data[..14])).unwrap();
            assert_eq!(
                d.data,
                DepthData::U16(vec![1, 0x0102, 65535, 1000, 0, 4242])
            );
        }
        // The same bytes read with the wrong byte order give swapped values.
        let data = pack_u16(&[0x0102], true);
        let d = decode_depth(&image("16UC1", 1, 1, false, 2, &data)).unwrap();
        assert_eq!(d.data, DepthData::U16(vec![0x0201]));
    }

    #[test]
    fn depth_32fc1() {
        let vals = [0.5f32, f32::NAN, 2.25, 0.0];
        for big in [false, true] {
            let rows = vec![pack_f32(&vals[..2], big), pack_f32(&vals[2..], big)];
            let data = padded(&rows, 12);
            let d = decode_depth(&image("32FC1", 2, 2, big, 12, &data)).unwrap();
            let DepthData::F32(v) = d.data else {
                panic!("f32 expected")
            };
            assert_eq!(v.len(), 4);
            assert_eq!((v[0], v[2], v[3]), (0.5, 2.25, 0.0));
            assert!(v[1].is_nan());
        }
    }

    #[test]
    fn depth_errors() {
        let data = vec![0u8; 11];
        let e = decode_depth(&image("16UC1", 3, 2, false, 6, &data)).unwrap_err();
        assert!(matches!(e, MsgError::BadImage { .. }), "{e:?}");
        assert!(e.to_string().contains("needs 12"), "{e}");
        let e = decode_depth(&image("16UC1", 3, 2, false, 5, &data)).unwrap_err();
        assert!(e.to_string().contains("step 5"), "{e}");
        let e = decode_depth(&image("8UC1", 1, 1, false, 1, &data)).unwrap_err();
        assert_eq!(
            e,
            MsgError::UnsupportedEncoding {
                what: "depth image encoding",
                encoding: "8UC1".into()
            }
        );
        assert!(e.to_string().contains("8UC1"));
        // Absurd sizes are rejected before any allocation.
        let e = decode_depth(&image("32FC1", u32::MAX, u32::MAX, false, u32::MAX, &data));
        assert!(e.is_err());
        // Empty images are fine.
        let d = decode_depth(&image("16UC1", 0, 5, false, 0, &[])).unwrap();
        assert_eq!(d.data, DepthData::U16(vec![]));
    }

    #[test]
    fn colour_encodings_with_padding() {
        // Two rows of two pixels: (R,G,B) = (10,20,30), (40,50,60) / (70,80,90), (1,2,3).
        let px = [[10u8, 20, 30], [40, 50, 60], [70, 80, 90], [1, 2, 3]];
        let want: Vec<u8> = px.iter().flatten().copied().collect();
        type Pack = fn([u8; 3]) -> Vec<u8>;
        let cases: [(&str, Pack); 4] = [
            ("rgb8", |[r, g, b]| vec![r, g, b]),
            ("bgr8", |[r, g, b]| vec![b, g, r]),
            ("rgba8", |[r, g, b]| vec![r, g, b, 255]),
            ("bgra8", |[r, g, b]| vec![b, g, r, 7]),
        ];
        for (enc, pack) in cases {
            let rows: Vec<Vec<u8>> = px
                .chunks(2)
                .map(|row| row.iter().flat_map(|&p| pack(p)).collect())
                .collect();
            let step = rows[0].len() + 3;
            let data = padded(&rows, step);
            let img = decode_color(&image(enc, 2, 2, false, step as u32, &data)).unwrap();
            assert_eq!((img.width, img.height), (2, 2), "{enc}");
            assert_eq!(img.data, want, "{enc}");
        }
        let e = decode_color(&image("yuv422", 2, 2, false, 4, &[0; 8])).unwrap_err();
        assert!(e.to_string().contains("yuv422"), "{e}");
        assert!(decode_color(&image("rgb8", 2, 2, false, 6, &[0; 11])).is_err());
    }

    fn compressed<'a>(format: &str, data: &'a [u8]) -> CompressedImage<'a> {
        CompressedImage {
            header: Header::default(),
            format: format.into(),
            data,
        }
    }

    #[test]
    fn compressed_depth_16uc1_round_trip() {
        let (w, h) = (7u32, 5u32);
        let vals: Vec<u16> = (0..w * h).map(|i| (i * 283 % 9000) as u16).collect();
        let depth = DepthImage {
            width: w,
            height: h,
            data: DepthData::U16(vals.clone()),
        };
        let (format, data) =
            compressed_depth_png(&depth, &CompressedDepthParams::default()).unwrap();
        assert_eq!(format, "16UC1; compressedDepth png");
        assert_eq!(&data[..12], &[0; 12], "INV_DEPTH = 0, unused A and B = 0");
        assert_eq!(&data[12..20], b"\x89PNG\r\n\x1a\n");
        let back = decode_compressed_depth(&compressed(&format, &data)).unwrap();
        assert_eq!(back, depth);
        // Older publishers: no "; compressedDepth" suffix means png.
        assert_eq!(
            decode_compressed_depth(&compressed("16UC1", &data)).unwrap(),
            depth
        );
        assert_eq!(
            decode_compressed_depth(&compressed("16UC1; compressedDepth", &data)).unwrap(),
            depth
        );
        // A plain 16-bit PNG (the `compressed` transport's 16UC1 output) has no ConfigHeader.
        let plain = encode_png_depth16(w, h, &vals).unwrap();
        for format in ["png", "16UC1; png compressed ", "mono16"] {
            let got = decode_compressed_depth(&compressed(format, &plain)).unwrap();
            assert_eq!(got, depth, "{format}");
        }
        let e = decode_compressed_depth(&compressed("bgr8; png compressed bgr8", &plain));
        assert!(e.unwrap_err().to_string().contains("bgr8"));
        // The publisher's max-depth cut: > depth_max * 1000 becomes 0.
        let params = CompressedDepthParams {
            depth_max: 4.0,
            ..Default::default()
        };
        let (_, data) = compressed_depth_png(&depth, &params).unwrap();
        let back = decode_compressed_depth(&compressed(&format, &data)).unwrap();
        let cut: Vec<u16> = vals.iter().map(|&v| if v > 4000 { 0 } else { v }).collect();
        assert_eq!(back.data, DepthData::U16(cut));
    }

    #[test]
    fn compressed_depth_32fc1_quantization() {
        let p = CompressedDepthParams::default();
        let (a, b) = (100.0f32 * 101.0, 1.0 - 100.0f32 * 101.0 / 10.0);
        let mut vals: Vec<f32> = (0..200).map(|i| 0.2 + i as f32 * 0.049).collect();
        vals.extend([1.0, f32::NAN, 10.0, 12.0]);
        let depth = DepthImage {
            width: 51,
            height: 4,
            data: DepthData::F32(vals.clone()),
        };
        let (format, data) = compressed_depth_png(&depth, &p).unwrap();
        assert_eq!(format, "32FC1; compressedDepth png");
        assert_eq!(&data[..4], &0i32.to_le_bytes());
        assert_eq!(&data[4..8], &a.to_le_bytes());
        assert_eq!(&data[8..12], &b.to_le_bytes());
        let back = decode_compressed_depth(&compressed(&format, &data)).unwrap();
        let DepthData::F32(got) = back.data else {
            panic!("f32 expected")
        };
        assert_eq!(got.len(), vals.len());
        for (&d, &g) in vals.iter().zip(&got).take(200) {
            // q = floor(A/d + B) gives d <= d' < d + d^2 / (A - d) (plus f32 rounding).
            let slack = d * 1e-5;
            assert!(
                g >= d - slack && g < d + d * d / (a - d) + slack,
                "d {d} -> {g}"
            );
        }
        // Hand-computed: d = 1 -> q = A + B = 9091 -> A / (9091 - B) = 1 exactly.
        assert_eq!(got[200], 1.0);
        // NaN and d >= depth_max are stored as 0 and come back as NaN.
        assert!(got[201].is_nan() && got[202].is_nan() && got[203].is_nan());
    }

    #[test]
    fn compressed_depth_errors() {
        let depth = DepthImage {
            width: 2,
            height: 1,
            data: DepthData::U16(vec![1, 2]),
        };
        let (_, data) = compressed_depth_png(&depth, &CompressedDepthParams::default()).unwrap();
        let e =
            decode_compressed_depth(&compressed("16UC1; compressedDepth rvl", &data)).unwrap_err();
        assert!(e.to_string().contains("rvl"), "{e}");
        let e =
            decode_compressed_depth(&compressed("8UC3; compressedDepth png", &data)).unwrap_err();
        assert!(e.to_string().contains("8UC3"), "{e}");
        assert!(
            decode_compressed_depth(&compressed("16UC1; compressedDepth png", &data[..11]))
                .is_err()
        );
        assert!(
            decode_compressed_depth(&compressed("16UC1; compressedDepth png", &data[..12]))
                .is_err()
        );
        // An 8-bit PNG behind the header is not depth.
        let mut bad = vec![0u8; 12];
        bad.extend(encode_png_rgb(1, 1, &[1, 2, 3]).unwrap());
        assert!(decode_compressed_depth(&compressed("16UC1; compressedDepth png", &bad)).is_err());
        // Every truncation before the end of the pixel data fails cleanly; once the image data
        // is complete (only IEND cut) the decoder may accept it, but then with the right pixels.
        let iend = data.len() - 12;
        assert_eq!(&data[iend + 4..iend + 8], b"IEND");
        for cut in 12..data.len() {
            let r =
                decode_compressed_depth(&compressed("16UC1; compressedDepth png", &data[..cut]));
            match r {
                Ok(d) => {
                    assert!(cut >= iend, "cut {cut} of {} decoded", data.len());
                    assert_eq!(d, depth);
                }
                Err(e) => assert!(matches!(
                    e,
                    MsgError::Codec { .. } | MsgError::BadImage { .. }
                )),
            }
        }
    }

    /// A PNG whose header claims a huge image, with a valid CRC: rejected before allocating.
    #[test]
    fn png_claiming_absurd_size_is_rejected() {
        let small = encode_png_depth16(1, 1, &[5]).unwrap();
        let mut png = small.clone();
        // IHDR data is at 16..29 (width 16..20, height 20..24); CRC at 29..33.
        png[16..20].copy_from_slice(&60_000u32.to_be_bytes());
        png[20..24].copy_from_slice(&60_000u32.to_be_bytes());
        let crc = crc32(&png[12..29]);
        png[29..33].copy_from_slice(&crc.to_be_bytes());
        let mut data = vec![0u8; 12];
        data.extend(&png);
        let e =
            decode_compressed_depth(&compressed("16UC1; compressedDepth png", &data)).unwrap_err();
        assert!(matches!(e, MsgError::Codec { codec: "png", .. }), "{e:?}");
        let e = decode_compressed_color(&compressed("png", &png)).unwrap_err();
        assert!(matches!(e, MsgError::Codec { codec: "png", .. }), "{e:?}");
    }

    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in data {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    fn png_with(color: png::ColorType, w: u32, h: u32, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(bytes).unwrap();
        wr.finish().unwrap();
        out
    }

    #[test]
    fn compressed_colour_png_variants() {
        let rgb: Vec<u8> = (0..4 * 3 * 3).map(|i| (i * 7) as u8).collect();
        let png = encode_png_rgb(4, 3, &rgb).unwrap();
        for format in ["png", "rgb8; png compressed bgr8", ""] {
            let img = decode_compressed_color(&compressed(format, &png)).unwrap();
            assert_eq!((img.width, img.height), (4, 3));
            assert_eq!(img.data, rgb);
        }
        let gray = [0u8, 100, 200, 255];
        let img = decode_compressed_color(&compressed(
            "png",
            &png_with(png::ColorType::Grayscale, 2, 2, &gray),
        ))
        .unwrap();
        assert_eq!(
            img.data,
            vec![0, 0, 0, 100, 100, 100, 200, 200, 200, 255, 255, 255]
        );
        let rgba = [1u8, 2, 3, 4, 5, 6, 7, 8];
        let img = decode_compressed_color(&compressed(
            "png",
            &png_with(png::ColorType::Rgba, 2, 1, &rgba),
        ))
        .unwrap();
        assert_eq!(img.data, vec![1, 2, 3, 5, 6, 7]);
        let e = decode_compressed_color(&compressed("tiff", b"II*\0....")).unwrap_err();
        assert!(e.to_string().contains("tiff"), "{e}");
        let e =
            decode_compressed_color(&compressed("16UC1; compressedDepth png", &png)).unwrap_err();
        assert!(matches!(e, MsgError::UnsupportedEncoding { .. }));
        assert!(encode_png_rgb(4, 3, &rgb[1..]).is_err());
        assert!(encode_png_depth16(2, 2, &[1, 2, 3]).is_err());
    }

    /// `../shared/real/...` (the developers' copy) or `data_samples/real/...` in the repo.
    fn real(rel: &str) -> PathBuf {
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let candidates = [
            root.join("data_samples/real").join(rel),
            root.join("../shared/real").join(rel),
        ];
        candidates
            .iter()
            .find(|p| p.exists())
            .unwrap_or_else(|| panic!("real test data {rel} not found in {candidates:?}"))
            .clone()
    }

    fn png_crate_read(bytes: &[u8]) -> (png::OutputInfo, Vec<u8>) {
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info, buf)
    }

    #[test]
    fn real_tum_depth_png_via_compressed_depth() {
        let file = std::fs::read(real("rgbd/tum_sample/depth.png")).unwrap();
        let (info, raw) = png_crate_read(&file);
        assert_eq!((info.width, info.height), (640, 480));
        assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
        let want: Vec<u16> = raw
            .chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect();
        let mut data = vec![0u8; 12];
        data.extend_from_slice(&file);
        let d = decode_compressed_depth(&compressed("16UC1; compressedDepth png", &data)).unwrap();
        assert_eq!((d.width, d.height), (640, 480));
        let DepthData::U16(got) = &d.data else {
            panic!("u16 expected")
        };
        assert_eq!(got, &want);
        // A real Kinect frame: some invalid (0) pixels, most valid, depths in 0.3..10 m at 1/5000.
        let valid = got.iter().filter(|&&v| v != 0).count();
        assert!(valid > got.len() / 2 && valid < got.len(), "valid {valid}");
        assert!(got.iter().all(|&v| v == 0 || (1500..=50_000).contains(&v)));
        // Re-encoding through our PNG writer and decoding again is lossless.
        let (format, again) = compressed_depth_png(
            &d,
            &CompressedDepthParams {
                depth_max: 100.0,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(
            decode_compressed_depth(&compressed(&format, &again)).unwrap(),
            d
        );
        // As a raw big-endian 16UC1 Image with a padded step, the same values.
        let step = 640 * 2 + 6;
        let rows: Vec<Vec<u8>> = got.chunks(640).map(|r| pack_u16(r, true)).collect();
        let payload = padded(&rows, step);
        let img = image("16UC1", 640, 480, true, step as u32, &payload);
        let bytes = img.encode(false);
        let back = Image::decode(&bytes).unwrap();
        assert_eq!(decode_depth(&back).unwrap(), d);
    }

    #[test]
    fn real_tum_colour_png_and_redwood_jpeg() {
        let file = std::fs::read(real("rgbd/tum_sample/color.png")).unwrap();
        let (info, raw) = png_crate_read(&file);
        assert_eq!(info.color_type, png::ColorType::Rgb);
        let img = decode_compressed_color(&compressed("png", &file)).unwrap();
        assert_eq!((img.width, img.height), (640, 480));
        assert_eq!(img.data, raw);

        let jpg = std::fs::read(real("rgbd/redwood_livingroom1/color/00000.jpg")).unwrap();
        let mut zune =
            zune_jpeg::JpegDecoder::new(zune_jpeg::zune_core::bytestream::ZCursor::new(&jpg));
        let want = zune.decode().unwrap();
        let (w, h) = zune.dimensions().unwrap();
        let img = decode_compressed_color(&compressed("rgb8; jpeg compressed bgr8", &jpg)).unwrap();
        assert_eq!((img.width as usize, img.height as usize), (w, h));
        assert_eq!(img.data.len(), w * h * 3);
        assert_eq!(img.data, want);
        // A real indoor photo is not flat: the channels vary.
        let mean = img.data.iter().map(|&v| f64::from(v)).sum::<f64>() / img.data.len() as f64;
        assert!(mean > 20.0 && mean < 235.0, "mean {mean}");
        // Truncated JPEG: an error or a partial image, never a panic; cut in the header: error.
        assert!(decode_compressed_color(&compressed("jpeg", &jpg[..20])).is_err());
        for cut in (0..jpg.len()).step_by(997) {
            let _ = decode_compressed_color(&compressed("jpeg", &jpg[..cut]));
        }
    }
}
