//! Fuzzing on stable Rust (issue 12, item 3): the CDR decoders (`canopy::msg`), the rosbag2
//! `metadata.yaml` parser and both storage readers (MCAP and sqlite3, `canopy::bag`).
//!
//! Each target starts from real inputs (messages of the sample bags, the real rosbag2 bags and
//! RGB-D frames in `data_samples/`, and tiny episodes of canopy's own writers) and runs a fixed
//! number of seeded mutations of them: bit flips, interesting bytes and length fields,
//! truncations, deletions, insertions and splices, plus mutations that know the format (CDR byte
//! order; MCAP record lengths, removed / repeated records and CRCs zeroed so that edited chunks
//! are parsed; SQLite pages and header fields; SQL edits that leave a valid database with odd
//! contents; YAML lines and values). An input that reaches a new outcome (an error of a new
//! kind) joins the corpus: a cheap stand-in for coverage feedback.
//!
//! Every execution must return, never panic (`catch_unwind` per execution, so one crash does
//! not end the run), with an error of the library's own types whose text says what failed: a
//! CDR error names the ROS type being decoded, a bag error names the file. Decoding what was
//! accepted must hold its invariants (re-encoding decodes to the same bytes; a decoded image
//! has width x height samples). A failing input is saved under `$TMPDIR/canopy-fuzz/` and named
//! in the failure; once fixed it becomes a test that builds it from a real input (see
//! `mcap_claimed_lengths_are_not_allocated`).
//!
//! Quick by default (the same inputs on every run); `CANOPY_FUZZ_SECONDS=N` runs each target
//! for N seconds instead and `CANOPY_FUZZ_SEED` changes the inputs (README, "Fuzzing").
//!
//! Why not cargo-fuzz: a nightly toolchain installs here, but a libFuzzer build instruments
//! canopy's whole dependency tree (polars, burn, arrow, bundled SQLite), a second cold build of
//! ~45 min on CI's 2 cores; this harness reuses the test build.

use std::collections::{BTreeMap, HashSet};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use canopy::bag::{
    self, BagWriter, McapCompression, McapWriter, McapWriterOptions, Rosbag2Sqlite3Writer,
    Sqlite3WriterOptions, metadata,
};
use canopy::error_text::chain;
use canopy::msg::{
    self, CameraInfo, CompressedDepthParams, CompressedImage, DepthData, DepthImage, Float32,
    Float64, Header, Image, JointState, MsgError, Pose, PoseStamped, RgbImage, RosMessage,
    TfMessage, Time, Transform, TransformStamped,
};
use canopy::synth::{SynthSettings, camera::Pinhole, random_layout, topics, write_episode};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::support::{repo, temp_dir};

// ---------------------------------------------------------------------------------------------
// The harness

/// What one execution gave: `Ok(outcome)` (a short text of what happened, digits removed, used
/// to grow the corpus) or `Err(what is wrong)`.
type Verdict = Result<String, String>;

/// A target's mutator: (rng, the input to mutate, the whole corpus) -> a new input.
type Mutate<'a> = dyn Fn(&mut ChaCha8Rng, &[u8], &[Vec<u8>]) -> Vec<u8> + 'a;

/// A target: runs one input.
type Run<'a> = dyn Fn(&[u8]) -> Verdict + 'a;

/// Runs `run` on the seeds, then on mutations of the corpus until the budget is spent (by
/// default `default_execs` executions; see the module docs). Panics (fails the test) naming
/// every failing input, after saving it.
fn fuzz(target: &str, seeds: Vec<Vec<u8>>, default_execs: u64, mutate: &Mutate<'_>, run: &Run<'_>) {
    assert!(!seeds.is_empty(), "{target}: no seeds");
    let seconds = std::env::var("CANOPY_FUZZ_SECONDS").ok().map(|s| {
        s.parse::<f64>()
            .unwrap_or_else(|_| panic!("CANOPY_FUZZ_SECONDS={s} is not a number"))
    });
    let seed = std::env::var("CANOPY_FUZZ_SEED").ok().map_or(0, |s| {
        s.parse::<u64>().expect("CANOPY_FUZZ_SEED must be a u64")
    });
    let target_tag = target
        .bytes()
        .fold(0u64, |h, b| h.rotate_left(8) ^ u64::from(b));
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ target_tag);

    let started = Instant::now();
    let (mut execs, mut slowest, mut slowest_input) = (0u64, Duration::ZERO, Vec::new());
    let mut seen = HashSet::new();
    let mut failures = Vec::new();
    let mut corpus = seeds;
    let n_seeds = corpus.len();
    let mut next_seed = 0;
    loop {
        let done = match seconds {
            Some(s) => started.elapsed().as_secs_f64() >= s,
            None => execs >= default_execs,
        };
        if (done && next_seed >= n_seeds) || failures.len() >= 5 {
            break;
        }
        // Every seed runs once as it is, then mutations of the corpus.
        let input = if next_seed < n_seeds {
            next_seed += 1;
            corpus[next_seed - 1].clone()
        } else {
            let base = &corpus[rng.random_range(0..corpus.len())];
            mutate(&mut rng, base, &corpus)
        };
        let t = Instant::now();
        let verdict = catch_unwind(AssertUnwindSafe(|| run(&input)));
        if t.elapsed() > slowest {
            slowest = t.elapsed();
            slowest_input.clone_from(&input);
        }
        execs += 1;
        let problem = match verdict {
            Ok(Ok(outcome)) => {
                if seen.insert(outcome) && corpus.len() < n_seeds + 256 && input.len() <= 1 << 20 {
                    corpus.push(input);
                }
                continue;
            }
            Ok(Err(problem)) => problem,
            Err(panic) => format!("panic: {}", panic_text(&*panic)),
        };
        let file = save(&format!("{target}-seed{seed}-exec{execs}.bin"), &input);
        failures.push(format!("{}: {problem}", file.display()));
    }
    let secs = started.elapsed().as_secs_f64();
    save(&format!("{target}-slowest.bin"), &slowest_input);
    eprintln!(
        "fuzz {target}: {execs} executions in {secs:.1} s ({:.0}/s), {} outcomes, corpus {}, \
         slowest {} ms",
        execs as f64 / secs,
        seen.len(),
        corpus.len(),
        slowest.as_millis()
    );
    assert!(
        failures.is_empty(),
        "fuzz {target} (seed {seed}): {} failing input(s):\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// Saves an input under `$TMPDIR/canopy-fuzz/`; returns its path.
fn save(name: &str, input: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join("canopy-fuzz");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(name);
    std::fs::write(&file, input).unwrap();
    file
}

fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "(no message)".into())
}

/// An error text as an outcome: numbers and scratch paths removed, so that only new kinds of
/// outcome count as new.
fn outcome_of(text: &str, scratch: &Path) -> String {
    let text = text.replace(&scratch.display().to_string(), "");
    text.chars()
        .filter(|c| !c.is_ascii_digit())
        .take(160)
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Mutations

const INTERESTING_U32: [u32; 16] = [
    0,
    1,
    2,
    3,
    4,
    8,
    0x7f,
    0x80,
    0xff,
    0x100,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_fffe,
    0xffff_ffff,
];

const INTERESTING_U64: [u64; 8] = [
    0,
    1,
    8,
    0xffff,
    0x7fff_ffff,
    0xffff_ffff,
    0x7fff_ffff_ffff_ffff,
    u64::MAX,
];

/// One to four stacked byte-level mutations, as a mutation fuzzer's "havoc" stage does.
fn havoc(rng: &mut ChaCha8Rng, data: &mut Vec<u8>, corpus: &[Vec<u8>]) {
    for _ in 0..rng.random_range(1..=4) {
        let len = data.len();
        let at = |rng: &mut ChaCha8Rng| rng.random_range(0..len.max(1));
        match rng.random_range(0..10) {
            // Flip one bit.
            0 if len > 0 => {
                let i = at(rng);
                data[i] ^= 1 << rng.random_range(0..8);
            }
            // An interesting or random byte.
            1 if len > 0 => {
                let i = at(rng);
                data[i] = [0, 1, 0x7f, 0x80, 0xff, rng.random()][rng.random_range(0..6)];
            }
            // A length field (u32 at a 4-aligned offset: CDR counts, SQLite and MCAP fields)
            // set to an interesting value or moved by a little, either byte order.
            2 if len >= 4 => {
                let i = rng.random_range(0..len / 4) * 4;
                let old = u32::from_le_bytes(data[i..i + 4].try_into().unwrap());
                let v = if rng.random_bool(0.5) {
                    INTERESTING_U32[rng.random_range(0..INTERESTING_U32.len())]
                } else {
                    old.wrapping_add_signed(rng.random_range(-16..=16))
                };
                let bytes = if rng.random_bool(0.8) {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                };
                data[i..i + 4].copy_from_slice(&bytes);
            }
            // A u64 anywhere (MCAP lengths, times and offsets).
            3 if len >= 8 => {
                let i = rng.random_range(0..=len - 8);
                let v = INTERESTING_U64[rng.random_range(0..INTERESTING_U64.len())];
                data[i..i + 8].copy_from_slice(&v.to_le_bytes());
            }
            // Truncate.
            4 => data.truncate(rng.random_range(0..=len)),
            // Delete a range.
            5 if len > 0 => {
                let i = at(rng);
                let n = rng.random_range(1..=(len - i).min(256));
                data.drain(i..i + n);
            }
            // Insert random bytes.
            6 => {
                let i = rng.random_range(0..=len);
                let n = rng.random_range(1..=16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                data.splice(i..i, bytes);
            }
            // Repeat a range.
            7 if len > 0 => {
                let i = at(rng);
                let n = rng.random_range(1..=(len - i).min(256));
                let copy = data[i..i + n].to_vec();
                data.splice(i..i, copy);
            }
            // Splice: this input's head, another's tail.
            8 => {
                let other = &corpus[rng.random_range(0..corpus.len())];
                let i = rng.random_range(0..=len);
                let j = rng.random_range(0..=other.len());
                data.truncate(i);
                data.extend_from_slice(&other[j..]);
            }
            // Overwrite a range with another input's bytes at the same offset.
            9 => {
                let other = &corpus[rng.random_range(0..corpus.len())];
                let end = len.min(other.len());
                if end > 0 {
                    let i = rng.random_range(0..end);
                    let n = rng.random_range(1..=(end - i).min(64));
                    data[i..i + n].copy_from_slice(&other[i..i + n]);
                }
            }
            _ => {}
        }
    }
}

fn mutate_bytes(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    let mut data = base.to_vec();
    havoc(rng, &mut data, corpus);
    data
}

// ---------------------------------------------------------------------------------------------
// Target: CDR decoders and image payload decoders

/// Decodes `$b` as `$ty`. Accepted bytes must re-encode (in their byte order) to bytes that
/// decode and re-encode to themselves; an error must be a CDR error naming `$ty`.
macro_rules! decode_as {
    ($ty:ty, $b:expr, $outcome:expr) => {{
        let b: &[u8] = $b;
        let name = <$ty as RosMessage>::TYPE_NAME;
        let be = b.get(1) == Some(&0);
        match <$ty>::decode(b) {
            Ok(m) => {
                let once = m.encode(be);
                match <$ty>::decode(&once) {
                    Ok(again) if again.encode(be) == once => {}
                    Ok(_) => return Err(format!("{name}: re-encoding is not stable")),
                    Err(e) => return Err(format!("{name}: its own encoding fails: {e}")),
                }
                $outcome.push_str("ok ");
                Some(m)
            }
            Err(e) => {
                $outcome.push_str(&cdr_error_outcome(&e, name)?);
                None
            }
        }
    }};
}

fn cdr_error_outcome(e: &MsgError, name: &str) -> Result<String, String> {
    let text = e.to_string();
    match e {
        MsgError::Cdr {
            type_name, field, ..
        } if *type_name == name && text.starts_with(name) && text.contains(field) => Ok(format!(
            "{} ",
            outcome_of(&text[name.len()..], Path::new("/"))
        )),
        other => Err(format!(
            "{name}: not a CDR error naming the type: {other:?}"
        )),
    }
}

/// A decoded depth image must hold width x height samples.
fn check_depth(what: &str, d: &DepthImage) -> Result<(), String> {
    let n = match &d.data {
        DepthData::U16(v) => v.len(),
        DepthData::F32(v) => v.len(),
    };
    if n as u64 != u64::from(d.width) * u64::from(d.height) {
        return Err(format!("{what}: {n} samples for {}x{}", d.width, d.height));
    }
    Ok(())
}

/// A decoded colour image must hold 3 x width x height bytes.
fn check_rgb(what: &str, c: &RgbImage) -> Result<(), String> {
    let need = 3 * u64::from(c.width) * u64::from(c.height);
    if c.data.len() as u64 != need {
        return Err(format!(
            "{what}: {} bytes for {}x{}",
            c.data.len(),
            c.width,
            c.height
        ));
    }
    Ok(())
}

/// A pixel-payload result: decoded images must be consistent, errors must say something.
fn image_outcome<T>(
    what: &str,
    r: Result<T, MsgError>,
    check: impl Fn(&T) -> Result<(), String>,
) -> Result<String, String> {
    match r {
        Ok(v) => check(&v).map(|()| format!("{what}:ok ")),
        Err(e) => {
            let text = e.to_string();
            if text.trim().is_empty() {
                return Err(format!("{what}: empty error text ({e:?})"));
            }
            Ok(format!("{what}:{} ", outcome_of(&text, Path::new("/"))))
        }
    }
}

/// The CDR target: the input decoded as every message type canopy reads, and image payloads
/// decoded as depth and colour.
fn cdr_run(b: &[u8]) -> Verdict {
    let mut o = String::new();
    decode_as!(Time, b, o);
    decode_as!(Header, b, o);
    decode_as!(Float32, b, o);
    decode_as!(Float64, b, o);
    decode_as!(Transform, b, o);
    decode_as!(TransformStamped, b, o);
    decode_as!(TfMessage, b, o);
    decode_as!(Pose, b, o);
    decode_as!(PoseStamped, b, o);
    decode_as!(JointState, b, o);
    decode_as!(CameraInfo, b, o);
    if let Some(img) = decode_as!(Image, b, o) {
        o += &image_outcome("depth", msg::decode_depth(&img), |d| {
            check_depth("decode_depth", d)
        })?;
        o += &image_outcome("colour", msg::decode_color(&img), |c| {
            check_rgb("decode_color", c)
        })?;
    }
    if let Some(img) = decode_as!(CompressedImage, b, o) {
        o += &image_outcome("cdepth", msg::decode_compressed_depth(&img), |d| {
            check_depth("decode_compressed_depth", d)
        })?;
        o += &image_outcome("ccolour", msg::decode_compressed_color(&img), |c| {
            check_rgb("decode_compressed_color", c)
        })?;
    }
    Ok(o)
}

/// CDR mutations: havoc, sometimes with the byte order flipped (the same bytes read the other
/// way round) or the payload cut at a 4-byte boundary.
fn cdr_mutate(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    let mut data = base.to_vec();
    match rng.random_range(0..8) {
        0 if data.len() > 1 => data[1] ^= 1,
        1 if data.len() > 4 => {
            let keep = 4 + rng.random_range(0..(data.len() - 4) / 4 + 1) * 4;
            data.truncate(keep);
        }
        _ => havoc(rng, &mut data, corpus),
    }
    data
}

/// One message of each topic of the sample bags (both containers), the real rosbag2 bags'
/// messages, and compressed images: a real JPEG and 16-bit PNG, canopy's PNG and
/// compressedDepth encodings of a sample frame.
fn cdr_seeds() -> Vec<Vec<u8>> {
    let mut seeds = Vec::new();
    for path in [
        "data_samples/bags/episode_000",
        "data_samples/bags/episode_001.mcap",
    ] {
        let b = bag::open(repo(path)).unwrap();
        let mut per_topic = BTreeMap::new();
        for m in b.messages() {
            let m = m.unwrap();
            let n = per_topic.entry(m.topic).or_insert(0);
            *n += 1;
            if *n <= 2 {
                seeds.push(m.data);
            }
        }
    }
    for path in [
        "data_samples/real/bags/cdr_test_mcap_v7",
        "data_samples/real/bags/talker_mcap_v4",
        "data_samples/real/bags/services_mcap_v8",
    ] {
        let b = bag::open(repo(path)).unwrap();
        seeds.extend(b.messages().take(8).map(|m| m.unwrap().data));
    }
    let h = Header {
        stamp: Time {
            sec: 1_765_000_000,
            nanosec: 5,
        },
        frame_id: topics::OPTICAL_FRAME.into(),
    };
    let compressed = |format: &str, data: &[u8], big: bool| {
        CompressedImage {
            header: h.clone(),
            format: format.into(),
            data,
        }
        .encode(big)
    };
    let jpeg = std::fs::read(repo(
        "data_samples/real/rgbd/redwood_livingroom1/color/00000.jpg",
    ));
    seeds.push(compressed("jpeg", &jpeg.unwrap(), false));
    let png16 = std::fs::read(repo("data_samples/real/rgbd/tum_sample/depth.png")).unwrap();
    seeds.push(compressed("16UC1; png compressed", &png16, false));
    // A 32x24 crop of a sample depth frame, as compressedDepth (both encodings) and PNG colour.
    let sample = bag::open(repo("data_samples/bags/episode_001.mcap")).unwrap();
    let depth_topic = sample.topic_index(topics::DEPTH).unwrap();
    let first = sample.messages_of(&[depth_topic]).next().unwrap().unwrap();
    let img = Image::decode(&first.data).unwrap();
    let DepthData::U16(full) = msg::decode_depth(&img).unwrap().data else {
        panic!("sample depth is 16UC1");
    };
    let (w, h_px) = (32usize, 24usize);
    let crop: Vec<u16> = (0..h_px)
        .flat_map(|y| full[y * img.width as usize..][..w].to_vec())
        .collect();
    let color_topic = sample.topic_index(topics::COLOR).unwrap();
    let first = sample.messages_of(&[color_topic]).next().unwrap().unwrap();
    let color = msg::decode_color(&Image::decode(&first.data).unwrap()).unwrap();
    let rgb: Vec<u8> = (0..h_px)
        .flat_map(|y| color.data[3 * y * color.width as usize..][..3 * w].to_vec())
        .collect();
    let params = CompressedDepthParams::default();
    for data in [
        DepthData::F32(crop.iter().map(|&d| f32::from(d) * 1e-3).collect()),
        DepthData::U16(crop.clone()),
    ] {
        let d = DepthImage {
            width: w as u32,
            height: h_px as u32,
            data,
        };
        let (format, payload) = msg::compressed_depth_png(&d, &params).unwrap();
        seeds.push(compressed(&format, &payload, false));
    }
    let png = msg::encode_png_rgb(w as u32, h_px as u32, &rgb).unwrap();
    seeds.push(compressed("rgb8; png compressed rgb8", &png, true));
    seeds
}

#[test]
fn cdr_decoders() {
    fuzz("cdr", cdr_seeds(), 100_000, &cdr_mutate, &cdr_run);
}

// ---------------------------------------------------------------------------------------------
// Target: metadata.yaml

/// YAML-aware mutations on lines: delete, repeat, swap, re-indent, or replace a value with one
/// of the shapes real bags disagree on (null, lists, maps, anchors, huge and negative numbers).
fn yaml_mutate(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    if rng.random_bool(0.3) {
        return mutate_bytes(rng, base, corpus);
    }
    const VALUES: [&str; 16] = [
        "~",
        "[]",
        "{}",
        "-1",
        "18446744073709551616",
        "4294967296",
        "\"\"",
        "[1, 2]",
        "{a: 1}",
        "&x 1",
        "*x",
        "!!binary AAAA",
        ".nan",
        "|\n  block",
        "\"../../etc/passwd\"",
        "\"/\"",
    ];
    let text = String::from_utf8_lossy(base);
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    for _ in 0..rng.random_range(1..=3) {
        if lines.is_empty() {
            lines.push("rosbag2_bagfile_information:".into());
        }
        let i = rng.random_range(0..lines.len());
        match rng.random_range(0..6) {
            0 => {
                lines.remove(i);
            }
            1 => {
                let l = lines[i].clone();
                lines.insert(i, l);
            }
            2 => {
                let j = rng.random_range(0..lines.len());
                lines.swap(i, j);
            }
            3 => {
                if rng.random_bool(0.5) {
                    lines[i].insert_str(0, "  ");
                } else if let Some(l) = lines[i].strip_prefix("  ") {
                    lines[i] = l.to_owned();
                }
            }
            4 => {
                // A line of another metadata file (a key from another version).
                let other = String::from_utf8_lossy(&corpus[rng.random_range(0..corpus.len())])
                    .into_owned();
                let others: Vec<&str> = other.lines().collect();
                if !others.is_empty() {
                    lines.insert(i, others[rng.random_range(0..others.len())].to_owned());
                }
            }
            _ => {
                let v = VALUES[rng.random_range(0..VALUES.len())];
                if let Some(colon) = lines[i].find(": ") {
                    lines[i].truncate(colon + 2);
                    lines[i].push_str(v);
                } else if let Some(dash) = lines[i].find("- ") {
                    lines[i].truncate(dash + 2);
                    lines[i].push_str(v);
                }
            }
        }
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out.into_bytes()
}

/// The parser alone (the text read as UTF-8, lossily): an error must say something.
fn parse_run(input: &[u8]) -> Verdict {
    match metadata::parse(&String::from_utf8_lossy(input)) {
        Ok(m) => {
            let _ = (m.compression(), m.file_paths());
            Ok("parsed ".into())
        }
        Err(reason) if reason.trim().is_empty() => Err("metadata::parse: empty error text".into()),
        Err(reason) => Ok(format!("parse:{} ", outcome_of(&reason, Path::new("/")))),
    }
}

/// The metadata target: `metadata::parse` on the text, then `bag::open` of a directory with the
/// text as its `metadata.yaml` beside the storage files of every real bag (so the listed files
/// exist until a mutation renames them), and its first messages read.
struct MetadataTarget {
    dir: PathBuf,
}

impl MetadataTarget {
    fn new(name: &str) -> Self {
        let dir = temp_dir("fuzz", name);
        for entry in std::fs::read_dir(repo("data_samples/real/bags")).unwrap() {
            let bag_dir = entry.unwrap().path();
            if !bag_dir.is_dir() {
                continue;
            }
            for f in std::fs::read_dir(&bag_dir).unwrap() {
                let f = f.unwrap().path();
                let name = f.file_name().unwrap().to_string_lossy().into_owned();
                // Only storage files: an empty `-wal` would be read as one of the db's.
                if [".db3", ".mcap", ".zstd"].iter().any(|e| name.ends_with(e)) {
                    std::fs::copy(&f, dir.join(&name)).unwrap();
                }
            }
        }
        MetadataTarget { dir }
    }

    fn seeds() -> Vec<Vec<u8>> {
        let mut seeds =
            vec![std::fs::read(repo("data_samples/bags/episode_000/metadata.yaml")).unwrap()];
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(repo("data_samples/real/bags"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.join("metadata.yaml").is_file())
            .collect();
        dirs.sort();
        seeds.extend(
            dirs.iter()
                .map(|d| std::fs::read(d.join("metadata.yaml")).unwrap()),
        );
        seeds
    }

    fn run(&self, input: &[u8]) -> Verdict {
        let mut o = parse_run(input)?;
        put(&self.dir.join("metadata.yaml"), input);
        o += &open_and_read(&self.dir, &self.dir, 64)?;
        Ok(o)
    }
}

#[test]
fn metadata_yaml() {
    fuzz(
        "metadata",
        MetadataTarget::seeds(),
        20_000,
        &yaml_mutate,
        &parse_run,
    );
}

/// The same inputs as the `metadata.yaml` of a bag directory: opening reads the listed files or
/// falls back to every storage file found (slower, so fewer executions).
#[test]
fn metadata_yaml_in_a_bag() {
    let t = MetadataTarget::new("metadata");
    fuzz(
        "rosbag2-dir",
        MetadataTarget::seeds(),
        300,
        &yaml_mutate,
        &|b| t.run(b),
    );
    let _ = std::fs::remove_dir_all(&t.dir);
}

// ---------------------------------------------------------------------------------------------
// Targets: the storage readers

/// Opens `path` and reads up to `limit` messages: every error must be a `BagError` whose text
/// names `names` (the file, or the bag's directory). Returns the outcome.
fn open_and_read(path: &Path, names: &Path, limit: usize) -> Verdict {
    let name = names.display().to_string();
    let named = |text: String| -> Result<String, String> {
        if text.contains(&name) {
            Ok(outcome_of(&text, names))
        } else {
            Err(format!("error does not name {name}: {text}"))
        }
    };
    let b = match bag::open(path) {
        Ok(b) => b,
        Err(e) => return named(chain(&e)).map(|o| format!("open:{o}")),
    };
    let mut o = String::from("opened ");
    for w in b.warnings() {
        o += &format!("warn:{} ", outcome_of(w, names));
    }
    for m in b.messages().take(limit) {
        match m {
            Ok(m) if m.topic >= b.topics().len() => {
                return Err(format!(
                    "message of topic {} of {}",
                    m.topic,
                    b.topics().len()
                ));
            }
            Ok(_) => {}
            Err(e) => o += &format!("read:{} ", named(chain(&e))?),
        }
    }
    // Ingest's pass 1: heads, whole messages and skipped ones, as it skims.
    let topics: Vec<usize> = (0..b.topics().len()).collect();
    let keep = |topic: usize, index: u64| match (topic as u64 + index) % 3 {
        0 => bag::Keep::Nothing,
        1 => bag::Keep::Head,
        _ => bag::Keep::Whole,
    };
    // And its pass 2 (MCAP of uncompressed chunks: every byte read, every CRC checked).
    let reads = [
        (
            "skim",
            b.messages_skimmed(&topics, std::sync::Arc::new(keep)),
        ),
        (
            "selected",
            b.messages_selected(&topics, std::sync::Arc::new(keep)),
        ),
    ];
    for (how, read) in reads {
        for m in read.take(limit) {
            match m {
                Ok(m) if m.topic >= b.topics().len() || m.data.len() > m.len => {
                    return Err(format!(
                        "{how}: message of topic {}: {} of {} bytes",
                        m.topic,
                        m.data.len(),
                        m.len
                    ));
                }
                Ok(_) => {}
                Err(e) => o += &format!("{how}:{} ", named(chain(&e))?),
            }
        }
    }
    Ok(o)
}

/// Writes a fresh file: rewriting one in place (truncating it) makes ext4 flush it to disk on
/// close, which cost ~10x the execution itself.
fn put(path: &Path, bytes: &[u8]) {
    let _ = std::fs::remove_file(path);
    std::fs::write(path, bytes).unwrap();
}

/// A storage target: the input is written to `<scratch>/fuzz.<ext>` and read as a bare file.
struct StorageTarget {
    dir: PathBuf,
    file: PathBuf,
}

impl StorageTarget {
    fn new(name: &str, ext: &str) -> Self {
        let dir = temp_dir("fuzz", name);
        let file = dir.join(format!("fuzz.{ext}"));
        StorageTarget { dir, file }
    }

    fn run(&self, input: &[u8]) -> Verdict {
        for side in ["-wal", "-shm", "-journal"] {
            let _ = std::fs::remove_file(self.dir.join(format!("fuzz.db3{side}")));
        }
        put(&self.file, input);
        open_and_read(&self.file, &self.file, usize::MAX)
    }
}

/// A tiny synthetic episode (16x12 camera, 0.4 s) written by `sink`'s writer.
fn tiny_episode(sink: &mut dyn BagWriter) {
    let mut settings = SynthSettings::sample();
    settings.camera = Pinhole::d415(16, 12);
    settings.duration_s = 0.4;
    let layout = random_layout(&mut ChaCha8Rng::seed_from_u64(3));
    write_episode(sink, &settings, &layout, 3).unwrap();
}

fn read_all(dir: &Path, ext: &str) -> Vec<Vec<u8>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(ext))
        .collect();
    files.sort();
    files.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

// MCAP -----------------------------------------------------------------------------------------

/// One MCAP record: offset of its opcode, the opcode, the content length.
struct Record {
    at: usize,
    op: u8,
    len: u64,
}

const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
const OP_DATA_END: u8 = 0x0f;

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn le_u64(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// The records of `b[start..end]`, and of every uncompressed chunk inside them.
fn mcap_records(b: &[u8], start: usize, end: usize, out: &mut Vec<Record>) {
    let mut at = start;
    while at + 9 <= end {
        let (op, Some(len)) = (b[at], le_u64(b, at + 1)) else {
            return;
        };
        let Some(next) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
            .filter(|&n| n <= end)
        else {
            return;
        };
        out.push(Record { at, op, len });
        if op == OP_CHUNK {
            // start, end time, uncompressed size (u64 x 3), crc (u32), compression (string),
            // records (u64 length + bytes).
            let c = at + 9;
            if let Some(clen) = le_u32(b, c + 28).map(|l| l as usize)
                && clen == 0
                && let Some(rlen) = le_u64(b, c + 32)
                && let Some(rend) = usize::try_from(rlen)
                    .ok()
                    .and_then(|r| (c + 40).checked_add(r))
                && rend <= next
            {
                mcap_records(b, c + 40, rend, out);
            }
        }
        at = next;
    }
}

/// Zeroes every CRC the reader checks (0 means "not computed" in MCAP), so that edited chunks
/// and summaries are parsed instead of rejected by their checksum.
fn zero_crcs(b: &mut [u8]) {
    let mut records = Vec::new();
    mcap_records(b, 8, b.len(), &mut records);
    for r in records {
        let c = r.at + 9;
        let crc_at = match r.op {
            OP_CHUNK => c + 24,
            OP_DATA_END => c,
            OP_FOOTER => c + 16,
            _ => continue,
        };
        if let Some(crc) = b.get_mut(crc_at..crc_at + 4) {
            crc.fill(0);
        }
    }
}

/// MCAP mutations: a record's length field edited, a record removed or repeated, bytes changed
/// inside one record; CRCs zeroed half the time.
fn mcap_mutate(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    let mut data = base.to_vec();
    let mut records = Vec::new();
    mcap_records(&data, 8, data.len(), &mut records);
    if records.is_empty() || rng.random_bool(0.3) {
        havoc(rng, &mut data, corpus);
    } else {
        let r = &records[rng.random_range(0..records.len())];
        let whole = r.at..r.at + 9 + r.len as usize;
        match rng.random_range(0..4) {
            0 => {
                let v = [
                    0,
                    r.len.saturating_sub(1),
                    r.len + 1,
                    r.len * 2,
                    1 << 31,
                    u64::MAX,
                ][rng.random_range(0..6)];
                data[r.at + 1..r.at + 9].copy_from_slice(&v.to_le_bytes());
            }
            1 => {
                data.drain(whole);
            }
            2 => {
                let copy = data[whole.clone()].to_vec();
                data.splice(whole.end..whole.end, copy);
            }
            _ => {
                let mut content = data[whole.start + 9..whole.end].to_vec();
                havoc(rng, &mut content, corpus);
                // Keep the length field true to the edited content half the time.
                if rng.random_bool(0.5) {
                    let len = content.len() as u64;
                    data[r.at + 1..r.at + 9].copy_from_slice(&len.to_le_bytes());
                }
                data.splice(whole.start + 9..whole.end, content);
            }
        }
    }
    if rng.random_bool(0.5) {
        zero_crcs(&mut data);
    }
    data
}

/// The real rosbag2 MCAP files, a sample bag, and a tiny episode from canopy's writer in each
/// chunk compression (small chunks, so there are several).
fn mcap_seeds() -> Vec<Vec<u8>> {
    let real = repo("data_samples/real/bags");
    let mut seeds = Vec::new();
    for d in [
        "talker_mcap_v4",
        "cdr_test_mcap_v7",
        "seek_mcap_v6",
        "services_mcap_v8",
        "wbag_split_mcap_v4",
    ] {
        seeds.extend(read_all(&real.join(d), ".mcap").into_iter().take(1));
    }
    seeds.push(std::fs::read(repo("data_samples/bags/episode_001.mcap")).unwrap());
    let dir = temp_dir("fuzz", "mcap-seeds");
    for (i, compression) in [
        McapCompression::None,
        McapCompression::Lz4,
        McapCompression::Zstd,
    ]
    .into_iter()
    .enumerate()
    {
        let path = dir.join(format!("tiny{i}.mcap"));
        let options = McapWriterOptions {
            compression,
            chunk_size: 2048,
            overwrite: false,
        };
        let mut w = McapWriter::create(&path, options).unwrap();
        tiny_episode(&mut w);
        w.finish().unwrap();
        seeds.push(std::fs::read(&path).unwrap());
    }
    let _ = std::fs::remove_dir_all(&dir);
    seeds
}

#[test]
fn mcap_reader() {
    let t = StorageTarget::new("mcap", "mcap");
    fuzz("mcap", mcap_seeds(), 1_500, &mcap_mutate, &|b| t.run(b));
    let _ = std::fs::remove_dir_all(&t.dir);
}

/// `canopy-inspect FILE` under a 192 MB address-space limit must succeed (it needs < 100 MB): what the mcap target
/// found was not a panic but an allocation of a length the file claims (an abort wherever
/// memory is short, which `catch_unwind` cannot catch).
fn inspect_in_192mb(file: &Path) {
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 196608 && exec \"$0\" \"$1\"")
        .arg(env!("CARGO_BIN_EXE_canopy-inspect"))
        .arg(file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}: {:?}: {}",
        file.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The first record with opcode `op` (outside compressed chunks).
fn first_record(b: &[u8], op: u8) -> (usize, usize) {
    let mut records = Vec::new();
    mcap_records(b, 8, b.len(), &mut records);
    let r = records.iter().find(|r| r.op == op).unwrap();
    (r.at, r.len as usize)
}

/// Found by the mcap target, four ways to make the reader allocate what a length claims: a
/// record header claiming 224 MB after the first records of a 13 KB file (the reader buffered
/// the claimed length before finding the end of the file); a Schema whose name claims 4 GiB, in
/// the summary or in a chunk (the mcap crate reserves a string's claimed length before reading
/// it); a record in a compressed chunk claiming 768 MB (the crate fills a buffer that long before
/// it finds the chunk too short). Each must cost a warning or an error naming the file, not the
/// memory.
#[test]
fn mcap_claimed_lengths_are_not_allocated() {
    let dir = temp_dir("fuzz", "mcap-lengths");
    let talker = std::fs::read(repo("data_samples/real/bags/talker_mcap_v4/talker.mcap")).unwrap();
    let named = |file: &Path, text: &str, what: &str| {
        assert!(
            text.contains(&file.display().to_string()) && text.contains(what),
            "{text}"
        );
    };

    // 1. Cut after three records, then a header claiming 224 MB.
    let mut b = talker.clone();
    let mut records = Vec::new();
    mcap_records(&b, 8, b.len(), &mut records);
    b.truncate(records[3].at);
    b.push(0x00);
    b.extend_from_slice(&0x0e00_0000u64.to_le_bytes());
    let file = dir.join("claims-224MB.mcap");
    std::fs::write(&file, &b).unwrap();
    let warnings = bag::open(&file).unwrap().warnings().join("\n");
    named(&file, &warnings, "ended in the middle of a record");
    inspect_in_192mb(&file);

    // 2. The summary's Schema name claims 0xffff0000 bytes: the summary is not believed and the
    //    scan stops at that record, past every message of the data section.
    let mut b = talker.clone();
    let (at, _) = first_record(&b, 0x03);
    b[at + 9 + 2..at + 9 + 6].copy_from_slice(&0xffff_0000u32.to_le_bytes());
    let file = dir.join("summary-schema-4GiB.mcap");
    std::fs::write(&file, &b).unwrap();
    let opened = bag::open(&file).unwrap();
    named(
        &file,
        &opened.warnings().join("\n"),
        "reading stopped early (field 1 of a record with opcode 0x03 claims more than",
    );
    let original = bag::open(repo("data_samples/real/bags/talker_mcap_v4/talker.mcap")).unwrap();
    assert_eq!(opened.message_count(), original.message_count());
    assert_eq!(
        opened.messages().filter(|m| m.is_ok()).count() as u64,
        original.message_count()
    );
    inspect_in_192mb(&file);

    // 3. The same in an uncompressed chunk of canopy's writer (CRCs zeroed, so it is parsed):
    //    reading stops there with an error naming the file and the record.
    let tiny = dir.join("tiny.mcap");
    let options = McapWriterOptions {
        compression: McapCompression::None,
        ..McapWriterOptions::default()
    };
    let mut w = McapWriter::create(&tiny, options).unwrap();
    tiny_episode(&mut w);
    w.finish().unwrap();
    let mut b = std::fs::read(&tiny).unwrap();
    let (at, _) = first_record(&b, 0x03);
    b[at + 9 + 2..at + 9 + 6].copy_from_slice(&0xffff_0000u32.to_le_bytes());
    zero_crcs(&mut b);
    let file = dir.join("chunk-schema-4GiB.mcap");
    std::fs::write(&file, &b).unwrap();
    let opened = bag::open(&file).unwrap();
    let errors: Vec<String> = opened
        .messages()
        .filter_map(|m| m.err().map(|e| chain(&e)))
        .collect();
    assert_eq!(errors.len(), 1, "{errors:?}");
    named(
        &file,
        &errors[0],
        "field 1 of a record with opcode 0x03 claims more than",
    );
    inspect_in_192mb(&file);

    // 4. The first record in a zstd chunk claims 768 MB; the summary cut off, so that opening
    //    scans the chunk.
    let tiny = dir.join("tiny-zstd.mcap");
    let mut w = McapWriter::create(&tiny, McapWriterOptions::default()).unwrap();
    tiny_episode(&mut w);
    w.finish().unwrap();
    let b = std::fs::read(&tiny).unwrap();
    let (at, len) = first_record(&b, OP_CHUNK);
    let c = at + 9;
    // Times, uncompressed size, crc, compression; then the records' length and bytes.
    let head_len = 32 + le_u32(&b, c + 28).unwrap() as usize;
    let mut inner = zstd::stream::decode_all(&b[c + head_len + 8..c + len]).unwrap();
    inner[1..9].copy_from_slice(&0x3000_0000u64.to_le_bytes());
    let packed = zstd::bulk::compress(&inner, 3).unwrap();
    let mut body = b[c..c + head_len].to_vec();
    body[24..28].fill(0);
    body.extend_from_slice(&(packed.len() as u64).to_le_bytes());
    body.extend_from_slice(&packed);
    let mut b = b[..c].to_vec();
    b[at + 1..at + 9].copy_from_slice(&(body.len() as u64).to_le_bytes());
    b.extend_from_slice(&body);
    let file = dir.join("chunk-record-768MB.mcap");
    std::fs::write(&file, &b).unwrap();
    let warnings = bag::open(&file).unwrap().warnings().join("\n");
    named(&file, &warnings, "reading stopped early");
    inspect_in_192mb(&file);
    let _ = std::fs::remove_dir_all(&dir);
}

// SQLite ---------------------------------------------------------------------------------------

/// SQL edits that leave a valid database with contents rosbag2 never writes: `?1` is bound to
/// one of [`SQL_VALUES`].
const SQL_EDITS: [&str; 16] = [
    "UPDATE messages SET timestamp = ?1 WHERE id % 3 = 1",
    "UPDATE messages SET topic_id = ?1 WHERE id % 2 = 0",
    "UPDATE messages SET data = ?1 WHERE id % 4 = 1",
    "UPDATE topics SET type = ?1",
    "UPDATE topics SET name = ?1 WHERE id = (SELECT max(id) FROM topics)",
    "UPDATE topics SET serialization_format = ?1",
    "UPDATE topics SET id = ?1 WHERE id = (SELECT min(id) FROM topics)",
    "DELETE FROM topics WHERE id = (SELECT min(id) FROM topics) OR ?1 IS NULL",
    "INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles) \
     SELECT id + 1000, name, ?1, serialization_format, '' FROM topics LIMIT 1",
    "INSERT INTO messages (topic_id, timestamp, data) \
     SELECT topic_id, ?1, data FROM messages LIMIT 1",
    "UPDATE schema SET ros_distro = ?1",
    "DELETE FROM schema WHERE ?1 IS NULL OR 1",
    "UPDATE message_definitions SET encoded_message_definition = ?1",
    "DROP TABLE topics",
    "ALTER TABLE messages RENAME COLUMN data TO payload",
    "ALTER TABLE messages RENAME TO messages_old",
];

fn sql_value(rng: &mut ChaCha8Rng) -> rusqlite::types::Value {
    use rusqlite::types::Value;
    match rng.random_range(0..8) {
        0 => Value::Null,
        1 => Value::Integer(i64::MAX),
        2 => Value::Integer(i64::MIN),
        3 => Value::Integer(-1),
        4 => Value::Real(1.5),
        5 => Value::Text("not/a/type".into()),
        6 => Value::Blob(vec![0xff, 0xfe, 0x00]),
        _ => Value::Blob((0..rng.random_range(0..64)).map(|_| rng.random()).collect()),
    }
}

/// Applies one SQL edit to a copy of `base` (the database as it is when the edit fails, e.g. on
/// a table the file does not have).
fn sql_edit(rng: &mut ChaCha8Rng, base: &[u8], scratch: &Path) -> Vec<u8> {
    let path = scratch.join("edit.db3");
    let _ = std::fs::remove_file(scratch.join("edit.db3-journal"));
    put(&path, base);
    let edit = SQL_EDITS[rng.random_range(0..SQL_EDITS.len())];
    let value = sql_value(rng);
    if let Ok(conn) = rusqlite::Connection::open(&path) {
        let _ = conn.execute_batch("PRAGMA journal_mode = DELETE");
        if let Ok(mut stmt) = conn.prepare(edit) {
            let _ = match stmt.parameter_count() {
                0 => stmt.execute([]),
                _ => stmt.execute([value]),
            };
        }
    }
    std::fs::read(&path).unwrap()
}

/// SQLite mutations: SQL edits; a page zeroed, replaced by another or cut; header fields and
/// b-tree page headers (type, cell count, cell pointers) set to interesting values; havoc.
fn db3_mutate(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>], scratch: &Path) -> Vec<u8> {
    let mut data = base.to_vec();
    let page = match data.get(16..18).map(|b| u16::from_be_bytes([b[0], b[1]])) {
        Some(1) => 65536,
        Some(p) if p >= 512 && p.is_power_of_two() => usize::from(p),
        _ => 4096,
    };
    let pages = data.len() / page;
    match rng.random_range(0..6) {
        0 if data.starts_with(b"SQLite format 3\0") => return sql_edit(rng, base, scratch),
        1 if pages > 1 => {
            let p = rng.random_range(0..pages);
            let q = rng.random_range(0..pages);
            if rng.random_bool(0.5) {
                data[p * page..(p + 1) * page].fill(0);
            } else {
                let copy = data[q * page..(q + 1) * page].to_vec();
                data[p * page..(p + 1) * page].copy_from_slice(&copy);
            }
        }
        2 if pages > 0 => {
            // Cut at a page boundary or inside a page.
            let p = rng.random_range(0..pages);
            data.truncate(p * page + [0, 1, page / 2][rng.random_range(0..3)]);
        }
        3 if pages > 0 => {
            // A b-tree page header byte (page 1's follows the 100-byte file header).
            let p = rng.random_range(0..pages);
            let at = p * page + if p == 0 { 100 } else { 0 } + rng.random_range(0..12);
            data[at] = [0, 2, 5, 10, 13, 0xff, rng.random()][rng.random_range(0..7)];
        }
        4 if data.len() >= 100 => {
            // A file header field: page size, versions, reserved space, page count, freelist,
            // schema cookie and format, text encoding.
            let at = [16, 18, 20, 28, 32, 36, 40, 44, 56][rng.random_range(0..9)];
            let v = INTERESTING_U32[rng.random_range(0..INTERESTING_U32.len())];
            let width = if at < 28 { 1 } else { 4 };
            let bytes = v.to_be_bytes();
            data[at..at + width].copy_from_slice(&bytes[4 - width..]);
        }
        _ => havoc(rng, &mut data, corpus),
    }
    data
}

/// The real rosbag2 db3 files (one of them file-compressed: the zstd frame is fuzzed too), a
/// sample bag, and a tiny episode from canopy's writer, plain and with zstd messages.
fn db3_seeds() -> Vec<Vec<u8>> {
    let real = repo("data_samples/real/bags");
    let mut seeds = Vec::new();
    for (d, ext) in [
        ("talker_sqlite3_v4", ".db3"),
        ("cdr_test_sqlite3_v7", ".db3"),
        ("empty_sqlite3_v4", ".db3"),
        ("wbag_split_sqlite3_v4", ".db3"),
        ("file_compression_zstd_v4", ".db3.zstd"),
    ] {
        seeds.extend(read_all(&real.join(d), ext).into_iter().take(1));
    }
    seeds.push(std::fs::read(repo("data_samples/bags/episode_000/episode_000_0.db3")).unwrap());
    let dir = temp_dir("fuzz", "db3-seeds");
    for (i, zstd) in [None, Some(3)].into_iter().enumerate() {
        let bag_dir = dir.join(format!("tiny{i}"));
        let options = Sqlite3WriterOptions {
            zstd_message_level: zstd,
            ..Sqlite3WriterOptions::default()
        };
        let mut w = Rosbag2Sqlite3Writer::create(&bag_dir, options).unwrap();
        tiny_episode(&mut w);
        w.finish().unwrap();
        seeds.extend(read_all(&bag_dir, ".db3"));
    }
    let _ = std::fs::remove_dir_all(&dir);
    seeds
}

#[test]
fn sqlite_reader() {
    let t = StorageTarget::new("db3", "db3");
    let edits = temp_dir("fuzz", "db3-edits");
    fuzz(
        "db3",
        db3_seeds(),
        1_000,
        &|rng, base, corpus| db3_mutate(rng, base, corpus, &edits),
        &|b| t.run(b),
    );
    let _ = std::fs::remove_dir_all(&t.dir);
    let _ = std::fs::remove_dir_all(&edits);
}
