//! Faults in the input are errors (or, where canopy recovers, warnings) that name the file,
//! topic, key and message index, never silent defaults: sample bags and datasets are modified
//! in a temporary folder the way real recordings go wrong.

use crate::support::{copy_dir, repo, temp_dir};
use std::path::{Path, PathBuf};
use std::process::Command;

use canopy::bag::{self, McapCompression, McapWriter, McapWriterOptions};
use canopy::config::Pipeline;
use canopy::ingest::{
    BagOutcome, BagStatus, IngestOptions, IngestPlan, IngestProgress, IngestSummary, NoProgress,
    discover_inputs, ingest_bag, run_ingest,
};
use canopy::msg::{Image, RosMessage, TfMessage};
use canopy::sync::{TickRate, assign_ticks};
use canopy::synth::messages::header;
use canopy::synth::topics;

const DEPTH: &str = topics::DEPTH;

fn sample_pipeline() -> Pipeline {
    Pipeline::load(&repo("pipelines/sample.toml")).unwrap()
}

fn run(inputs: &[PathBuf], out: &Path, progress: &dyn IngestProgress) -> IngestSummary {
    let bags = discover_inputs(inputs).unwrap();
    let opts = IngestOptions {
        jobs: 2,
        ..IngestOptions::default()
    };
    run_ingest(&bags, &sample_pipeline(), out, &opts, progress).unwrap()
}

fn outcome<'a>(s: &'a IngestSummary, name: &str) -> &'a BagOutcome {
    s.outcomes
        .iter()
        .find(|o| o.path.file_name().is_some_and(|n| n == name))
        .unwrap_or_else(|| panic!("no outcome for {name}: {:?}", s.outcomes))
}

/// `canopy-ingest --quiet` on `inputs` with the sample pipeline: (success, stdout).
fn cli_ingest(inputs: &[PathBuf], out: &Path) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_canopy-ingest"))
        .arg("--pipeline")
        .arg(repo("pipelines/sample.toml"))
        .arg("-o")
        .arg(out)
        .arg("--quiet")
        .args(inputs)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
    )
}

/// What to write for one message of the source bag.
enum Edit {
    Keep,
    Drop,
    Replace(Vec<u8>),
}

/// Copies `src` into a new MCAP `dst` message by message through `edit(topic, index in topic,
/// bytes)`, then appends `extra` messages `(topic, type, definition, log time, bytes)`.
fn rewrite(
    src: &Path,
    dst: &Path,
    mut edit: impl FnMut(&str, u64, &[u8]) -> Edit,
    extra: &[(&str, &str, &str, i64, Vec<u8>)],
) {
    let bag = bag::open(src).unwrap();
    let mut w = McapWriter::create(dst, McapWriterOptions::default()).unwrap();
    let mut ids = std::collections::HashMap::new();
    let mut id_of = |w: &mut McapWriter, name: &str, ty: &str, def: &str| -> usize {
        *ids.entry(name.to_string())
            .or_insert_with(|| w.add_topic(name, ty, def).unwrap())
    };
    for m in bag.messages() {
        let m = m.unwrap();
        let t = &bag.topics()[m.topic];
        let data = match edit(&t.name, m.topic_index, &m.data) {
            Edit::Keep => m.data.clone(),
            Edit::Drop => continue,
            Edit::Replace(d) => d,
        };
        let def = t.definition.clone().unwrap_or_default();
        let id = id_of(&mut w, &t.name, &t.type_name, &def);
        w.write(id, m.log_time_ns, &data).unwrap();
    }
    for (name, ty, def, log, data) in extra {
        let id = id_of(&mut w, name, ty, def);
        w.write(id, *log, data).unwrap();
    }
    w.finish().unwrap();
}

/// A rosbag2 folder whose metadata.yaml does not parse still converts (its storage files are
/// read directly), but not silently: the outcome carries a warning naming the file and the
/// parse error, the summary counts the bag as recovered, and `canopy-ingest` prints both.
#[test]
fn a_garbled_metadata_yaml_is_recovered_with_a_warning() {
    let dir = temp_dir("faults", "garbled-yaml");
    let bag_dir = dir.join("episode_000");
    std::fs::create_dir_all(&bag_dir).unwrap();
    let src = repo("data_samples/bags/episode_000");
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, bag_dir.join(p.file_name().unwrap())).unwrap();
    }
    // A copy cut off in the middle of a mapping (as an interrupted `ros2 bag record` leaves it).
    let yaml = std::fs::read_to_string(src.join("metadata.yaml")).unwrap();
    let garbled = format!("{}\n  relative_file_paths: [ep", &yaml[..yaml.len() / 2]);
    std::fs::write(bag_dir.join("metadata.yaml"), garbled).unwrap();

    let out = dir.join("out");
    let s = run(std::slice::from_ref(&bag_dir), &out, &NoProgress);
    assert_eq!(s.failed(), 0, "{:?}", s.outcomes);
    assert_eq!(s.recovered(), 1);
    let BagStatus::Converted {
        warnings,
        recovered,
        frames,
        ..
    } = &outcome(&s, "episode_000").status
    else {
        panic!("{:?}", s.outcomes)
    };
    assert!(*recovered);
    assert!((30..=31).contains(frames), "{frames}");
    let yaml_path = bag_dir.join("metadata.yaml").display().to_string();
    let w = warnings
        .iter()
        .find(|w| w.contains("garbled"))
        .unwrap_or_else(|| panic!("{warnings:?}"));
    assert!(w.starts_with(&yaml_path), "names the file: {w}");
    // serde_yaml's parse error, with its place in the file.
    assert!(w.contains("line"), "carries the parse error: {w}");

    let (ok, stdout) = cli_ingest(std::slice::from_ref(&bag_dir), &dir.join("cli"));
    assert!(ok, "{stdout}");
    assert!(
        stdout.contains(&format!("ingest: warning: {w}")),
        "{stdout}"
    );
    assert!(stdout.contains("ingest: 1 bags recovered"), "{stdout}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The depth header stamps of a bag, in stream order.
fn depth_stamps(path: &Path) -> Vec<i64> {
    let bag = bag::open(path).unwrap();
    let t = bag.topic_index(DEPTH).unwrap();
    bag.messages_of(&[t])
        .map(|m| {
            Image::decode(&m.unwrap().data)
                .unwrap()
                .header
                .stamp
                .to_nanos()
        })
        .collect()
}

/// The camera's TF published on `/tf` (dynamic) for the first half of the episode only, then
/// no more (a TF publisher that died): the ticks after it are dropped, counted by what failed,
/// with one full lookup message as the example, in the library's summary and in the one
/// `canopy-ingest` prints.
#[test]
fn tf_drops_are_counted_by_category_with_an_example() {
    let dir = temp_dir("faults", "tf");
    let src = repo("data_samples/bags/episode_001.mcap");
    let stamps = depth_stamps(&src);
    let (first, last) = (stamps[0], *stamps.last().unwrap());
    let half = first + (last - first) / 2;
    let bag_path = dir.join("tf_dies.mcap");
    // The static transforms, republished on /tf every 50 ms until half-time.
    let tf = {
        let bag = bag::open(&src).unwrap();
        let t = bag.topic_index(topics::TF_STATIC).unwrap();
        let m = bag.messages_of(&[t]).next().unwrap().unwrap();
        TfMessage::decode(&m.data).unwrap()
    };
    let mut extra = Vec::new();
    let mut t = first - 200_000_000;
    let mut t_last = t;
    while t <= half {
        let mut msg = tf.clone();
        for x in &mut msg.transforms {
            x.header = header(t, &x.header.frame_id).unwrap();
        }
        extra.push((
            "/tf",
            TfMessage::TYPE_NAME,
            TfMessage::DEFINITION,
            t,
            msg.encode(false),
        ));
        t_last = t;
        t += 50_000_000;
    }
    rewrite(
        &src,
        &bag_path,
        |topic, _, _| {
            if topic == topics::TF_STATIC {
                Edit::Drop
            } else {
                Edit::Keep
            }
        },
        &extra,
    );

    let out = dir.join("out");
    let s = run(std::slice::from_ref(&bag_path), &out, &NoProgress);
    assert_eq!(s.failed(), 0, "{:?}", s.outcomes);
    let reasons: Vec<(String, u64)> = s.drops.iter().map(|(r, n)| (r.to_string(), n)).collect();
    let prefix = format!(
        "no tf {} <- {}: link ",
        topics::BASE_FRAME,
        topics::OPTICAL_FRAME
    );
    let (reason, n) = reasons
        .iter()
        .find(|(r, _)| r.starts_with(&prefix))
        .unwrap_or_else(|| panic!("{reasons:?}"));
    assert!(reason.ends_with("stale (>100 ms)"), "{reason}");
    // Exactly the ticks whose depth stamp is more than 100 ms after the last /tf sample.
    let plan = assign_ticks(&stamps, TickRate::new(10.0).unwrap());
    let expected = plan
        .frames
        .iter()
        .filter(|f| f.stamp_ns - t_last > 100_000_000)
        .count() as u64;
    assert!(expected >= 10, "{expected}");
    assert_eq!(*n, expected, "{reasons:?}");
    let example = s.drops.example(reason).unwrap();
    assert!(example.starts_with("tick "), "{example}");
    assert!(example.contains("ms older than the frame"), "{example}");
    assert!(
        example.contains(&format!(
            "tf lookup {} <- {}",
            topics::BASE_FRAME,
            topics::OPTICAL_FRAME
        )),
        "{example}"
    );

    let (ok, stdout) = cli_ingest(std::slice::from_ref(&bag_path), &dir.join("cli"));
    assert!(ok, "{stdout}");
    assert!(
        stdout.contains(&format!("{reason}: {n} (e.g. {example})")),
        "{stdout}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A truncated depth message fails its bag; the stored outcome keeps the whole cause chain
/// (file, "message K of topic T", the CDR field and offset), each part once.
#[test]
fn a_failed_bag_keeps_its_cause_and_names_the_message() {
    let dir = temp_dir("faults", "truncated-depth");
    let src = repo("data_samples/bags/episode_001.mcap");
    let good = dir.join("a_good.mcap");
    std::fs::copy(&src, &good).unwrap();
    let broken = dir.join("b_cut_depth.mcap");
    rewrite(
        &src,
        &broken,
        |topic, k, data| {
            if topic == DEPTH && k == 17 {
                Edit::Replace(data[..data.len() / 2].to_vec())
            } else {
                Edit::Keep
            }
        },
        &[],
    );
    let s = run(&[good, broken.clone()], &dir.join("out"), &NoProgress);
    assert_eq!(s.failed(), 1, "{:?}", s.outcomes);
    assert_eq!(s.episodes, 1);
    let BagStatus::Failed(e) = &outcome(&s, "b_cut_depth.mcap").status else {
        panic!("{:?}", s.outcomes)
    };
    assert!(e.contains(&broken.display().to_string()), "{e}");
    assert!(
        e.contains(&format!(
            "message 17 of topic {DEPTH} (0-based, in bag order)"
        )),
        "{e}"
    );
    // The cause: the Image decoder's field, offset and fault, once.
    assert!(e.contains("sensor_msgs/msg/Image: field `data`"), "{e}");
    assert!(e.contains("exceeds the"), "{e}");
    assert_eq!(e.matches("sensor_msgs/msg/Image").count(), 1, "{e}");
    assert_eq!(e.matches("exceeds").count(), 1, "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bad tick rate is an error naming the key, in the pipeline file and in a config built in
/// code: never a run in which every frame is "superseded".
#[test]
fn a_bad_tick_rate_is_an_error_naming_the_key() {
    let text = std::fs::read_to_string(repo("pipelines/sample.toml")).unwrap();
    for bad in ["2e9", "0.0", "nan"] {
        let t = text.replace("rate_hz = 10.0", &format!("rate_hz = {bad}"));
        let e = Pipeline::from_toml(&t, Path::new("bad_rate.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad_rate.toml") && e.contains("`ingest.rate_hz`"),
            "{e}"
        );
    }
    let mut cfg = sample_pipeline().ingest;
    cfg.rate_hz = f64::INFINITY;
    let e = IngestPlan::new(&cfg).unwrap_err().to_string();
    assert!(e.contains("`ingest.rate_hz`"), "{e}");
    let e = ingest_bag(&repo("data_samples/bags/episode_001.mcap"), &cfg, || {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("`ingest.rate_hz`"), "{e}");
}

/// A resolved config that cannot be written as TOML (a non-UTF-8 output path, as a shell can
/// pass one) is an error, not an empty text that would hash like every other such config.
#[cfg(unix)]
#[test]
fn a_config_that_cannot_be_written_is_an_error() {
    use std::os::unix::ffi::OsStrExt;
    let mut p = sample_pipeline();
    assert!(p.resolved_toml().unwrap().contains("[ingest]"));
    p.run.output_dir = PathBuf::from(std::ffi::OsStr::from_bytes(b"out/\xff\xfe"));
    let e = p.resolved_toml().unwrap_err();
    let text = canopy::error_text::chain(&e);
    assert!(text.contains("cannot be written as TOML"), "{text}");
    assert!(text.contains("UTF-8"), "{text}");
}

/// A progress callback (or any code) that panics while one bag converts fails that bag alone,
/// naming it; the other bag's outcome is kept and the dataset is written.
#[test]
fn a_panic_while_converting_fails_that_bag_only() {
    struct PanicsOn(&'static str);
    impl IngestProgress for PanicsOn {
        fn frame_done(&self, path: &Path) {
            if path.file_name().is_some_and(|n| n == self.0) {
                panic!("progress bar exploded");
            }
        }
    }
    let dir = temp_dir("faults", "panic");
    let a = dir.join("a.mcap");
    let b = dir.join("b.mcap");
    std::fs::copy(repo("data_samples/bags/episode_001.mcap"), &a).unwrap();
    std::fs::copy(repo("data_samples/bags/episode_003.mcap"), &b).unwrap();
    let s = run(&[a, b.clone()], &dir.join("out"), &PanicsOn("b.mcap"));
    assert_eq!(s.outcomes.len(), 2);
    assert!(matches!(
        outcome(&s, "a.mcap").status,
        BagStatus::Converted { .. }
    ));
    let BagStatus::Failed(e) = &outcome(&s, "b.mcap").status else {
        panic!("{:?}", s.outcomes)
    };
    assert!(e.contains(&b.display().to_string()), "{e}");
    assert!(
        e.contains("panicked") && e.contains("progress bar exploded"),
        "{e}"
    );
    assert_eq!(s.episodes, 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `meta/info.json` feature names that are not a flat list (LeRobot v2's `{"motors": [...]}`)
/// cannot be carried into the canonical dataset: an error naming the file and the key.
#[test]
fn feature_names_that_are_not_a_flat_list_are_an_error() {
    use canopy::canon::stage::{CanonOptions, canonicalize_dataset};
    let dir = temp_dir("faults", "names");
    let clouds = dir.join("clouds");
    run(
        &[repo("data_samples/bags/episode_001.mcap")],
        &clouds,
        &NoProgress,
    );
    let info_path = clouds.join("meta/info.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&info_path).unwrap()).unwrap();
    let names = info["features"]["observation.state"]["names"].take();
    assert!(names.is_array(), "{names}");
    info["features"]["observation.state"]["names"] = serde_json::json!({ "motors": names });
    std::fs::write(&info_path, serde_json::to_string_pretty(&info).unwrap()).unwrap();

    let p = sample_pipeline();
    let e = canonicalize_dataset(
        &clouds,
        &dir.join("canonical"),
        &p.canon,
        &p.resolved_toml().unwrap(),
        &CanonOptions::default(),
        &mut |_| {},
    )
    .unwrap_err();
    let text = canopy::error_text::chain(&e);
    assert!(text.contains(&info_path.display().to_string()), "{text}");
    assert!(
        text.contains("`features.observation.state.names`"),
        "{text}"
    );
    assert!(text.contains("motors"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------------------
// The fault suite (issue 12 item 1): every case is made from the sample bags by code, and all
// of them are converted in one batch beside an intact bag. The table (also in the README,
// "Errors, drops and warnings"):
//
// | case                         | made by                                              | expected  |
// |------------------------------|------------------------------------------------------|-----------|
// | mcap_cut_in_chunk            | MCAP cut in the middle of its 2nd chunk               | warning   |
// | mcap_cut_in_summary          | MCAP cut in the middle of its summary section         | warning   |
// | mcap_cut_mid_record          | MCAP cut inside a message-index record after a chunk  | warning   |
// | mcap_cut_random_{0,1,2}      | MCAP cut at seeded random offsets                     | no panic  |
// | mcap_flip_chunk_data         | one byte flipped in a chunk's compressed records      | error     |
// | mcap_flip_chunk_crc          | one byte flipped in a chunk's CRC                     | error     |
// | mcap_flip_summary            | one byte flipped in the summary (CRC'd by the footer) | error     |
// | mcap_raw_flip_chunk_crc      | uncompressed chunks (skimmed): a chunk's CRC flipped  | error     |
// | mcap_raw_flip_image_data     | uncompressed chunks: a byte of image data flipped     | error     |
// | mcap_raw_long_record         | uncompressed chunks: a record claims its whole chunk  | error     |
// | db3_cut                      | the .db3 cut at 60 %                                  | error     |
// | db3_bad_page                 | one page of the .db3 overwritten with garbage         | error     |
// | yaml_missing                 | metadata.yaml removed                                 | warning   |
// | yaml_garbled                 | metadata.yaml cut in the middle of a mapping          | warning   |
// | yaml_lists_absent_file       | metadata.yaml lists a .db3 that is not there          | error     |
// | yaml_unknown_storage         | storage_identifier "rosbag_v2"                        | warning   |
// | yaml_unknown_serialization   | the depth topic's serialization_format "ros1"         | error     |
// | no_camera_info               | the camera_info topic dropped                         | error     |
// | no_depth                     | the depth topic dropped                               | error     |
// | unknown_encoding             | tick 5's depth message with encoding "yuv422_odd"     | error     |
// | short_image                  | tick 5's depth message shorter than height x step     | error     |
// | depth_nan / depth_inf        | every depth image 32FC1, all NaN / all +inf           | drop      |
// | depth_zero                   | every depth image 16UC1, all 0                        | drop      |
// | unsorted_stamps              | depth messages 10 and 11 with their stamps swapped    | warning   |
// | duplicate_stamps             | depth message 11 with message 10's stamp              | warning   |
// | zero_quaternion              | ee_pose message 7 with orientation (0, 0, 0, 0)       | error     |
// | far_quaternion               | ee_pose message 7 with its orientation doubled        | error     |
//
// (crop box that keeps nothing, and canonical inputs with a missing or damaged part: the
// tests after this one.) error: the bag fails alone, its line names the file and, where the
// fault is in a message, the topic and message index; warning: it converts, a warning names
// the file; drop: the ticks are dropped and counted by reason (a bag left with no frame fails,
// naming the file and the counts); no panic: any of these, but never a panic, never another
// bag's loss.
// ---------------------------------------------------------------------------------------------

/// What a fault case must come to.
#[derive(Debug, Clone, Copy)]
enum Expect {
    /// Fails alone; the failure line names the file and contains each text.
    Error(&'static [&'static str]),
    /// Converts; a warning names the file and contains the text.
    Warning(&'static str),
    /// Ticks dropped for this reason, counted in the summary (the bag converts or fails with no
    /// frame, naming the file and the count).
    Dropped(&'static str),
    /// Anything but a panic.
    NoPanic,
}

struct Case {
    name: &'static str,
    input: PathBuf,
    expect: Expect,
}

/// (offset, opcode, length with the 9-byte opcode and length prefix) of every record of an MCAP
/// file between its magics.
fn mcap_records(b: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= b.len() - 8 {
        let len = u64::from_le_bytes(b[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, b[pos], 9 + len));
        pos += 9 + len;
    }
    out
}

const MCAP_CHUNK: u8 = 0x06;
const MCAP_MESSAGE_INDEX: u8 = 0x07;
const MCAP_FOOTER: u8 = 0x02;

fn write_bytes(dst: &Path, bytes: &[u8]) -> PathBuf {
    std::fs::write(dst, bytes).unwrap();
    dst.to_path_buf()
}

/// `src` rewritten by canopy's writer with uncompressed chunks of 1 MiB; returns its bytes.
fn uncompressed_copy(src: &Path, dst: &Path) -> Vec<u8> {
    let b = bag::open(src).unwrap();
    let options = McapWriterOptions {
        compression: McapCompression::None,
        chunk_size: 1 << 20,
        overwrite: true,
    };
    let mut w = McapWriter::create(dst, options).unwrap();
    let ids: Vec<usize> = b
        .topics()
        .iter()
        .map(|t| {
            let def = t.definition.as_deref().unwrap_or("");
            w.add_topic(&t.name, &t.type_name, def).unwrap()
        })
        .collect();
    for m in b.messages() {
        let m = m.unwrap();
        let publish = m.publish_time_ns.unwrap_or(m.log_time_ns);
        w.write_with_publish_time(ids[m.topic], m.log_time_ns, publish, &m.data)
            .unwrap();
    }
    w.finish().unwrap();
    std::fs::read(dst).unwrap()
}

/// Copies a rosbag2 folder of the samples.
fn copy_bag_dir(name: &str, dst: &Path) -> PathBuf {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(repo(&format!("data_samples/bags/{name}"))).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, dst.join(p.file_name().unwrap())).unwrap();
    }
    dst.to_path_buf()
}

fn edit_yaml(dir: &Path, f: impl FnOnce(&str) -> String) {
    let p = dir.join("metadata.yaml");
    let text = std::fs::read_to_string(&p).unwrap();
    let new = f(&text);
    assert_ne!(new, text);
    std::fs::write(&p, new).unwrap();
}

/// A copy of the MCAP sample with every message of `topic` through `edit(index, bytes)`.
fn edit_topic(
    dir: &Path,
    name: &str,
    topic: &'static str,
    mut edit: impl FnMut(u64, &[u8]) -> Edit,
) -> PathBuf {
    let dst = dir.join(format!("{name}.mcap"));
    rewrite(
        &repo("data_samples/bags/episode_001.mcap"),
        &dst,
        |t, k, data| {
            if t == topic {
                edit(k, data)
            } else {
                Edit::Keep
            }
        },
        &[],
    );
    dst
}

/// A depth image with its pixels replaced: `encoding`, every pixel `pixel` (little-endian).
fn flat_depth(data: &[u8], encoding: &str, pixel: &[u8]) -> Vec<u8> {
    let mut im = Image::decode(data).unwrap();
    let bytes: Vec<u8> = pixel
        .iter()
        .copied()
        .cycle()
        .take(im.width as usize * im.height as usize * pixel.len())
        .collect();
    im.encoding = encoding.to_string();
    im.is_bigendian = 0;
    im.step = im.width * pixel.len() as u32;
    Image { data: &bytes, ..im }.encode(false)
}

fn fault_cases(dir: &Path) -> Vec<Case> {
    use canopy::msg::PoseStamped;
    let mcap = std::fs::read(repo("data_samples/bags/episode_001.mcap")).unwrap();
    let recs = mcap_records(&mcap);
    let chunks: Vec<&(usize, u8, usize)> = recs.iter().filter(|r| r.1 == MCAP_CHUNK).collect();
    assert!(chunks.len() >= 3, "the sample is chunked: {recs:?}");
    let footer = recs.iter().find(|r| r.1 == MCAP_FOOTER).unwrap().0;
    let summary_start =
        u64::from_le_bytes(mcap[footer + 9..footer + 17].try_into().unwrap()) as usize;
    assert!(summary_start > chunks[chunks.len() - 1].0 && summary_start < footer);
    let second = chunks[1];
    // A chunk's body: start, end, uncompressed size, uncompressed CRC (u32), compression
    // (string), records size (u64), records.
    let crc_at = second.0 + 9 + 24;
    let index_after_second = recs
        .iter()
        .find(|r| r.1 == MCAP_MESSAGE_INDEX && r.0 > second.0)
        .unwrap();
    let flip = |at: usize| {
        let mut b = mcap.clone();
        b[at] ^= 0x5a;
        b
    };
    let mut rng = {
        use rand::SeedableRng;
        rand_chacha::ChaCha8Rng::seed_from_u64(12)
    };
    let mut cases = vec![
        Case {
            name: "mcap_cut_in_chunk",
            input: write_bytes(
                &dir.join("mcap_cut_in_chunk.mcap"),
                &mcap[..second.0 + second.2 / 2],
            ),
            expect: Expect::Warning("reading stopped early"),
        },
        Case {
            name: "mcap_cut_in_summary",
            input: write_bytes(
                &dir.join("mcap_cut_in_summary.mcap"),
                &mcap[..summary_start + (footer - summary_start) / 2],
            ),
            expect: Expect::Warning("reading stopped early"),
        },
        Case {
            name: "mcap_cut_mid_record",
            input: write_bytes(
                &dir.join("mcap_cut_mid_record.mcap"),
                &mcap[..index_after_second.0 + index_after_second.2 / 2],
            ),
            expect: Expect::Warning("reading stopped early"),
        },
        Case {
            name: "mcap_flip_chunk_data",
            input: write_bytes(
                &dir.join("mcap_flip_chunk_data.mcap"),
                &flip(second.0 + second.2 / 2),
            ),
            expect: Expect::Error(&[]),
        },
        Case {
            name: "mcap_flip_chunk_crc",
            input: write_bytes(&dir.join("mcap_flip_chunk_crc.mcap"), &flip(crc_at)),
            expect: Expect::Error(&["Chunk CRC failed"]),
        },
        Case {
            name: "mcap_flip_summary",
            input: write_bytes(
                &dir.join("mcap_flip_summary.mcap"),
                &flip(summary_start + (footer - summary_start) / 2),
            ),
            expect: Expect::Error(&["Summary section CRC failed"]),
        },
    ];
    // The same bag with uncompressed chunks (as rosbags and the ROS 2 recorder write by
    // default): ingest's pass 1 skims it, passing over the image data unread, so a damaged
    // chunk is found by pass 2's CRC check, and a record claiming more than its chunk by pass 1.
    let raw = uncompressed_copy(
        &repo("data_samples/bags/episode_001.mcap"),
        &dir.join("mcap_raw.mcap"),
    );
    std::fs::remove_file(dir.join("mcap_raw.mcap")).unwrap();
    let raw_recs = mcap_records(&raw);
    let raw_chunks: Vec<&(usize, u8, usize)> =
        raw_recs.iter().filter(|r| r.1 == MCAP_CHUNK).collect();
    assert!(raw_chunks.len() >= 3, "chunked: {raw_recs:?}");
    let raw_second = raw_chunks[1];
    let raw_edit = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = raw.clone();
        f(&mut b);
        b
    };
    // The records of an uncompressed chunk start after its 32 fixed bytes, an empty
    // compression name (its u32 length is in them) and the u64 records size.
    let first_inner = raw_second.0 + 9 + 32 + 8;
    cases.push(Case {
        name: "mcap_raw_flip_chunk_crc",
        input: write_bytes(
            &dir.join("mcap_raw_flip_chunk_crc.mcap"),
            &raw_edit(&|b| b[raw_second.0 + 9 + 24] ^= 0x5a),
        ),
        expect: Expect::Error(&["Chunk CRC failed"]),
    });
    cases.push(Case {
        name: "mcap_raw_flip_image_data",
        input: write_bytes(
            &dir.join("mcap_raw_flip_image_data.mcap"),
            &raw_edit(&|b| b[raw_second.0 + raw_second.2 / 2] ^= 0x5a),
        ),
        expect: Expect::Error(&["Chunk CRC failed"]),
    });
    cases.push(Case {
        name: "mcap_raw_long_record",
        input: write_bytes(
            &dir.join("mcap_raw_long_record.mcap"),
            &raw_edit(&|b| {
                let claim = (raw_second.2 as u64).to_le_bytes();
                b[first_inner + 1..first_inner + 9].copy_from_slice(&claim);
            }),
        ),
        expect: Expect::Error(&["claims"]),
    });
    for name in [
        "mcap_cut_random_0",
        "mcap_cut_random_1",
        "mcap_cut_random_2",
    ] {
        use rand::RngExt;
        let at = rng.random_range(8..mcap.len());
        cases.push(Case {
            name,
            input: write_bytes(&dir.join(format!("{name}.mcap")), &mcap[..at]),
            expect: Expect::NoPanic,
        });
    }

    // db3: cut, and a page overwritten.
    let db3_case = |name: &'static str, f: &dyn Fn(&mut Vec<u8>)| {
        let d = copy_bag_dir("episode_000", &dir.join(name));
        let p = d.join("episode_000_0.db3");
        let mut b = std::fs::read(&p).unwrap();
        f(&mut b);
        std::fs::write(&p, b).unwrap();
        d
    };
    cases.push(Case {
        name: "db3_cut",
        input: db3_case("db3_cut", &|b| b.truncate(b.len() * 6 / 10)),
        expect: Expect::Error(&["episode_000_0.db3"]),
    });
    cases.push(Case {
        name: "db3_bad_page",
        input: db3_case("db3_bad_page", &|b| {
            let page = usize::from(u16::from_be_bytes([b[16], b[17]]));
            let n = b.len() / page;
            for (i, x) in b[page * (n / 2)..page * (n / 2 + 1)].iter_mut().enumerate() {
                *x = (i as u8).wrapping_mul(151).wrapping_add(7);
            }
        }),
        expect: Expect::Error(&["episode_000_0.db3"]),
    });

    // metadata.yaml.
    let yaml_case = |name: &'static str, f: &dyn Fn(&Path)| {
        let d = copy_bag_dir("episode_000", &dir.join(name));
        f(&d);
        d
    };
    cases.push(Case {
        name: "yaml_missing",
        input: yaml_case("yaml_missing", &|d| {
            std::fs::remove_file(d.join("metadata.yaml")).unwrap()
        }),
        expect: Expect::Warning("metadata.yaml is missing"),
    });
    cases.push(Case {
        name: "yaml_garbled",
        input: yaml_case("yaml_garbled", &|d| {
            edit_yaml(d, |t| {
                format!("{}\n  relative_file_paths: [ep", &t[..t.len() / 2])
            })
        }),
        expect: Expect::Warning("metadata.yaml is garbled"),
    });
    cases.push(Case {
        name: "yaml_lists_absent_file",
        input: yaml_case("yaml_lists_absent_file", &|d| {
            edit_yaml(d, |t| {
                t.replace(
                    "    - \"episode_000_0.db3\"\n",
                    "    - \"episode_000_0.db3\"\n    - \"episode_000_1.db3\"\n",
                )
            })
        }),
        expect: Expect::Error(&["episode_000_1.db3"]),
    });
    cases.push(Case {
        name: "yaml_unknown_storage",
        input: yaml_case("yaml_unknown_storage", &|d| {
            edit_yaml(d, |t| {
                t.replace(
                    "storage_identifier: \"sqlite3\"",
                    "storage_identifier: \"rosbag_v2\"",
                )
            })
        }),
        expect: Expect::Warning("rosbag_v2"),
    });
    cases.push(Case {
        name: "yaml_unknown_serialization",
        input: yaml_case("yaml_unknown_serialization", &|d| {
            edit_yaml(d, |t| {
                let at = t.find(&format!("name: \"{DEPTH}\"")).unwrap();
                let (head, tail) = t.split_at(at);
                format!(
                    "{head}{}",
                    tail.replacen("serialization_format: cdr", "serialization_format: ros1", 1)
                )
            })
        }),
        expect: Expect::Error(&[DEPTH, "ros1"]),
    });

    // Streams and message contents. A faulty image must be one a tick uses (pass 2 decodes only
    // those): the frame of tick 5.
    let stamps = depth_stamps(&repo("data_samples/bags/episode_001.mcap"));
    let used = assign_ticks(&stamps, TickRate::new(10.0).unwrap()).frames[5].frame as u64;
    let at_used: &'static str = Box::leak(format!("message {used} of topic").into_boxed_str());
    let bad_image: &'static [&'static str] = Box::leak(Box::new([DEPTH, at_used, "yuv422_odd"]));
    let short_image: &'static [&'static str] = Box::leak(Box::new([DEPTH, at_used]));
    cases.push(Case {
        name: "no_camera_info",
        input: edit_topic(dir, "no_camera_info", topics::CAMERA_INFO, |_, _| {
            Edit::Drop
        }),
        expect: Expect::Error(&[topics::CAMERA_INFO]),
    });
    cases.push(Case {
        name: "no_depth",
        input: edit_topic(dir, "no_depth", DEPTH, |_, _| Edit::Drop),
        expect: Expect::Error(&[DEPTH]),
    });
    cases.push(Case {
        name: "unknown_encoding",
        input: edit_topic(dir, "unknown_encoding", DEPTH, |k, d| {
            if k != used {
                return Edit::Keep;
            }
            let mut im = Image::decode(d).unwrap();
            im.encoding = "yuv422_odd".into();
            Edit::Replace(im.encode(false))
        }),
        expect: Expect::Error(bad_image),
    });
    cases.push(Case {
        name: "short_image",
        input: edit_topic(dir, "short_image", DEPTH, |k, d| {
            if k != used {
                return Edit::Keep;
            }
            let im = Image::decode(d).unwrap();
            let half = &im.data[..im.data.len() / 2];
            Edit::Replace(
                Image {
                    data: half,
                    ..im.clone()
                }
                .encode(false),
            )
        }),
        expect: Expect::Error(short_image),
    });
    let nan = f32::NAN.to_le_bytes();
    let inf = f32::INFINITY.to_le_bytes();
    cases.push(Case {
        name: "depth_nan",
        input: edit_topic(dir, "depth_nan", DEPTH, |_, d| {
            Edit::Replace(flat_depth(d, "32FC1", &nan))
        }),
        expect: Expect::Dropped("too few points"),
    });
    cases.push(Case {
        name: "depth_inf",
        input: edit_topic(dir, "depth_inf", DEPTH, |_, d| {
            Edit::Replace(flat_depth(d, "32FC1", &inf))
        }),
        expect: Expect::Dropped("too few points"),
    });
    cases.push(Case {
        name: "depth_zero",
        input: edit_topic(dir, "depth_zero", DEPTH, |_, d| {
            Edit::Replace(flat_depth(d, "16UC1", &[0, 0]))
        }),
        expect: Expect::Dropped("too few points"),
    });
    let restamp = |d: &[u8], t: i64| {
        let mut im = Image::decode(d).unwrap();
        im.header = header(t, &im.header.frame_id).unwrap();
        im.encode(false)
    };
    cases.push(Case {
        name: "unsorted_stamps",
        input: edit_topic(dir, "unsorted_stamps", DEPTH, |k, d| match k {
            10 => Edit::Replace(restamp(d, stamps[11])),
            11 => Edit::Replace(restamp(d, stamps[10])),
            _ => Edit::Keep,
        }),
        expect: Expect::Warning(
            "1 message(s) stamped earlier than the one before (e.g. message 11",
        ),
    });
    cases.push(Case {
        name: "duplicate_stamps",
        input: edit_topic(dir, "duplicate_stamps", DEPTH, |k, d| match k {
            11 => Edit::Replace(restamp(d, stamps[10])),
            _ => Edit::Keep,
        }),
        expect: Expect::Warning(
            "1 message(s) share the stamp of an earlier one (e.g. messages 10 and 11",
        ),
    });
    let orient = |k: u64, d: &[u8], f: fn([f64; 4]) -> [f64; 4]| {
        if k != 7 {
            return Edit::Keep;
        }
        let mut p = PoseStamped::decode(d).unwrap();
        p.pose.orientation = f(p.pose.orientation);
        Edit::Replace(p.encode(false))
    };
    cases.push(Case {
        name: "zero_quaternion",
        input: edit_topic(dir, "zero_quaternion", topics::EE_POSE, |k, d| {
            orient(k, d, |_| [0.0; 4])
        }),
        expect: Expect::Error(&[
            topics::EE_POSE,
            "message 7 of topic",
            "not a unit quaternion",
        ]),
    });
    cases.push(Case {
        name: "far_quaternion",
        input: edit_topic(dir, "far_quaternion", topics::EE_POSE, |k, d| {
            orient(k, d, |q| q.map(|v| 2.0 * v))
        }),
        expect: Expect::Error(&[
            topics::EE_POSE,
            "message 7 of topic",
            "not a unit quaternion",
        ]),
    });
    cases
}

/// Files under `dir` whose name ends in `.tmp` (a partial write).
fn partial_files(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        // A directory never created has nothing partial in it.
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd {
            let p = e.unwrap().path();
            if p.to_string_lossy().ends_with(".tmp") {
                found.push(p.clone());
            }
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
    found
}

/// Every fault case of the table, in one batch with an intact bag: each comes to its expected
/// outcome, nothing panics, the intact bag and the recovered ones are in the dataset, and no
/// partial file is left.
#[test]
fn the_fault_suite_comes_to_the_outcomes_of_its_table() {
    let dir = temp_dir("faults", "suite");
    let inputs = dir.join("inputs");
    std::fs::create_dir_all(&inputs).unwrap();
    let cases = fault_cases(&inputs);
    let good = inputs.join("intact.mcap");
    std::fs::copy(repo("data_samples/bags/episode_003.mcap"), &good).unwrap();
    let mut bags: Vec<PathBuf> = cases.iter().map(|c| c.input.clone()).collect();
    bags.push(good.clone());
    let out = dir.join("out");
    let s = run_ingest(
        &bags,
        &sample_pipeline(),
        &out,
        &IngestOptions {
            jobs: 2,
            ..IngestOptions::default()
        },
        &NoProgress,
    )
    .unwrap();
    let find = |p: &Path| s.outcomes.iter().find(|o| o.path == p).unwrap();
    assert!(matches!(find(&good).status, BagStatus::Converted { .. }));
    let mut converted = 1;
    let mut seen = Vec::new();
    let mut wrong: Vec<String> = Vec::new();
    let mut check = |ok: bool, why: String| {
        if !ok {
            wrong.push(why);
        }
    };
    for c in &cases {
        let o = find(&c.input);
        let shown = c.input.display().to_string();
        let what = format!("{}: {:?}", c.name, o.status);
        seen.push(format!(
            "{} -> {}",
            c.name,
            match &o.status {
                BagStatus::Converted { frames, .. } => format!("converted {frames} frames"),
                BagStatus::Skipped => "skipped".into(),
                BagStatus::Failed(e) => format!("failed: {e}"),
            }
        ));
        if let BagStatus::Failed(e) = &o.status {
            check(!e.contains("panicked"), format!("{what}: a panic"));
            check(
                e.contains(&shown),
                format!("{what}: does not name the file"),
            );
        }
        match (c.expect, &o.status) {
            (Expect::Error(texts), BagStatus::Failed(e)) => {
                for t in texts {
                    check(e.contains(t), format!("{what}: no `{t}`"));
                }
            }
            (Expect::Warning(text), BagStatus::Converted { warnings, .. }) => {
                converted += 1;
                assert!(
                    warnings
                        .iter()
                        .any(|w| w.contains(text) && w.contains(&shown)),
                    "{what}: no warning naming the file with `{text}`"
                );
            }
            (Expect::Dropped(reason), status) => {
                let counted = match status {
                    BagStatus::Converted { drops, .. } => {
                        converted += 1;
                        drops.iter().any(|(r, n)| r.contains(reason) && n > 0)
                    }
                    BagStatus::Failed(e) => e.contains(reason),
                    BagStatus::Skipped => false,
                };
                check(counted, format!("{what}: `{reason}` not counted"));
            }
            (Expect::NoPanic, status) => {
                if matches!(status, BagStatus::Converted { .. }) {
                    converted += 1;
                }
            }
            _ => check(false, format!("{what}: expected {:?}", c.expect)),
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    eprintln!("{} fault cases:\n{}", cases.len(), seen.join("\n"));
    assert_eq!(s.episodes, converted, "{}", seen.join("\n"));
    assert!(partial_files(&out).is_empty());
    let cache = Path::new(&format!("{}.cache", out.display())).to_path_buf();
    assert!(partial_files(&cache).is_empty());
    let parts = std::fs::read_dir(cache.join("parts")).unwrap().count() as u64;
    assert_eq!(parts, converted);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A crop box that keeps nothing: every tick of every bag is dropped as `too few points`,
/// counted; every bag fails naming its file and the count; no dataset and no partial file.
#[test]
fn a_crop_box_that_keeps_nothing_is_a_counted_drop_and_no_dataset() {
    let dir = temp_dir("faults", "crop");
    let mut p = sample_pipeline();
    p.ingest.crop_min = [5.0, 5.0, 5.0];
    p.ingest.crop_max = [6.0, 6.0, 6.0];
    let bags = vec![
        repo("data_samples/bags/episode_000"),
        repo("data_samples/bags/episode_001.mcap"),
    ];
    let out = dir.join("out");
    let s = run_ingest(
        &bags,
        &p,
        &out,
        &IngestOptions {
            jobs: 2,
            ..IngestOptions::default()
        },
        &NoProgress,
    )
    .unwrap();
    assert_eq!(s.failed(), 2, "{:?}", s.outcomes);
    for o in &s.outcomes {
        let BagStatus::Failed(e) = &o.status else {
            panic!("{:?}", o)
        };
        assert!(e.contains(&o.path.display().to_string()), "{e}");
        assert!(e.contains("too few points"), "{e}");
    }
    assert_eq!(s.episodes, 0);
    assert!(!out.join("meta/info.json").exists());
    assert!(partial_files(&dir).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Canon's input, a clouds dataset, with a missing or damaged file: an error naming that file
/// (never a dataset with episodes silently missing); and a damaged
/// part in canon's own cache is recomputed rather than trusted, giving the same dataset.
#[test]
fn a_clouds_dataset_with_a_missing_or_damaged_part_is_an_error_naming_it() {
    use canopy::canon::stage::{CanonOptions, canonicalize_dataset};
    let dir = temp_dir("faults", "canon-input");
    let p = sample_pipeline();
    let clouds = dir.join("clouds");
    crate::support::ingest(
        &[
            repo("data_samples/bags/episode_000"),
            repo("data_samples/bags/episode_001.mcap"),
        ],
        &p,
        &clouds,
    );
    let canon = |input: &Path, out: &Path| {
        canonicalize_dataset(
            input,
            out,
            &p.canon,
            &p.resolved_toml().unwrap(),
            &CanonOptions::default(),
            &mut |_| {},
        )
    };
    let reference = dir.join("reference");
    canon(&clouds, &reference).unwrap();

    let data = "data/chunk-000/file-000.parquet";
    let episodes = "meta/episodes/chunk-000/file-000.parquet";
    type Damage = fn(&Path);
    // (case, file, damage, must fail): Parquet pages carry no checksum (parquet-rs writes
    // none), so bytes flipped inside zstd page data may decode to other values unnoticed;
    // there only "no panic" is promised. A flip in the footer's metadata is always caught.
    let damages: [(&str, &str, Damage, bool); 5] = [
        (
            "data_missing",
            data,
            |f| std::fs::remove_file(f).unwrap(),
            true,
        ),
        (
            "data_cut",
            data,
            |f| {
                let b = std::fs::read(f).unwrap();
                std::fs::write(f, &b[..b.len() / 2]).unwrap();
            },
            true,
        ),
        (
            "data_footer_flipped",
            data,
            |f| flip_64(f, |n| n - 8 - 200),
            true,
        ),
        ("data_page_flipped", data, |f| flip_64(f, |n| n / 3), false),
        (
            "episodes_missing",
            episodes,
            |f| std::fs::remove_file(f).unwrap(),
            true,
        ),
    ];
    for (name, rel, damage, must_fail) in damages {
        let input = dir.join(name);
        copy_dir(&clouds, &input);
        let file = input.join(rel);
        damage(&file);
        let out = dir.join(format!("{name}-out"));
        match canon(&input, &out) {
            Err(e) => {
                let text = canopy::error_text::chain(&e);
                // A missing episodes table is named by the pattern of its files.
                let shown = match name {
                    "episodes_missing" => format!(
                        "{}: not a complete dataset: no meta/episodes/",
                        input.display()
                    ),
                    _ => file.display().to_string(),
                };
                assert!(text.contains(&shown), "{name}: names the file: {text}");
                assert!(!out.join("meta/info.json").exists(), "{name}");
            }
            Ok(s) => assert!(!must_fail, "{name}: {s:?}"),
        }
        assert!(partial_files(&out).is_empty(), "{name}");
    }

    // canon's own cached part, cut: recomputed, the same dataset.
    let parts = dir.join("reference.cache/parts");
    let part = std::fs::read_dir(&parts)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let before = std::fs::read(reference.join(data)).unwrap();
    let b = std::fs::read(&part).unwrap();
    std::fs::write(&part, &b[..b.len() / 2]).unwrap();
    let s = canon(&clouds, &reference).unwrap();
    assert_eq!((s.computed, s.skipped), (1, 1));
    assert_eq!(std::fs::read(reference.join(data)).unwrap(), before);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Flips 64 bytes of `f` from `at(file length)`.
fn flip_64(f: &Path, at: fn(usize) -> usize) {
    let mut b = std::fs::read(f).unwrap();
    let at = at(b.len());
    for x in &mut b[at..at + 64] {
        *x ^= 0xa5;
    }
    std::fs::write(f, b).unwrap();
}

/// A damaged input episode costs only that episode in canon: the other inputs' parts are
/// computed and cached, the error names the file and counts the failures, no dataset is
/// written; once the input is mended, a re-run computes only the failed episode.
#[test]
fn a_damaged_canon_input_costs_only_its_episode() {
    use canopy::canon::stage::{CanonOptions, canonicalize_datasets};
    let dir = temp_dir("faults", "canon-batch");
    let p = sample_pipeline();
    let (a, b) = (dir.join("clouds_a"), dir.join("clouds_b"));
    crate::support::ingest(&[repo("data_samples/bags/episode_000")], &p, &a);
    crate::support::ingest(&[repo("data_samples/bags/episode_001.mcap")], &p, &b);
    let data = b.join("data/chunk-000/file-000.parquet");
    let intact = std::fs::read(&data).unwrap();
    // The first page header garbled, the footer intact: the dataset opens, its episode fails.
    flip_64(&data, |_| 4);
    let out = dir.join("canonical");
    let canon = || {
        canonicalize_datasets(
            &[a.as_path(), b.as_path()],
            &out,
            &p.canon,
            &p.resolved_toml().unwrap(),
            &CanonOptions::default(),
            &mut |_| {},
        )
    };
    let text = canopy::error_text::chain(&canon().unwrap_err());
    assert!(
        text.starts_with("1 of 2 episodes failed (the others' parts are cached); the first: "),
        "{text}"
    );
    assert!(text.contains(&data.display().to_string()), "{text}");
    assert!(!out.join("meta/info.json").exists());
    let parts = dir.join("canonical.cache/parts");
    assert_eq!(std::fs::read_dir(&parts).unwrap().count(), 1);
    assert!(partial_files(&dir).is_empty());

    std::fs::write(&data, &intact).unwrap();
    let s = canon().unwrap();
    assert_eq!((s.computed, s.skipped, s.episodes), (1, 1, 2));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// One bag's frames sampled on 1, 2 and 3 threads (`--jobs` with one bag: jobs / bags frame
/// workers, issue 13 item 2) give the same dataset byte for byte, and on a bag with nine bad
/// depth frames the same error: the first bad frame's, although a worker may finish a later one
/// first.
#[test]
fn frame_workers_change_no_byte_and_no_error() {
    let dir = temp_dir("faults", "frame-workers");
    let good = dir.join("good.mcap");
    std::fs::copy(repo("data_samples/bags/episode_001.mcap"), &good).unwrap();
    let broken = dir.join("bad_frames.mcap");
    rewrite(
        &good,
        &broken,
        |topic, k, data| match (topic == DEPTH, k) {
            (true, 17) => Edit::Replace(data[..data.len() / 2].to_vec()),
            (true, 18..=25) => Edit::Replace(flat_depth(data, "mono8", &[0])),
            _ => Edit::Keep,
        },
        &[],
    );
    let mut first: Option<(crate::support::Tree, String)> = None;
    for jobs in [1, 2, 3] {
        let opts = IngestOptions {
            jobs,
            ..IngestOptions::default()
        };
        let out = dir.join(format!("out-{jobs}"));
        let s = run_ingest(
            std::slice::from_ref(&good),
            &sample_pipeline(),
            &out,
            &opts,
            &NoProgress,
        )
        .unwrap();
        assert_eq!((s.failed(), s.episodes), (0, 1), "{:?}", s.outcomes);
        let bad = run_ingest(
            std::slice::from_ref(&broken),
            &sample_pipeline(),
            &dir.join(format!("bad-{jobs}")),
            &opts,
            &NoProgress,
        )
        .unwrap();
        let BagStatus::Failed(e) = &outcome(&bad, "bad_frames.mcap").status else {
            panic!("{:?}", bad.outcomes)
        };
        assert!(
            e.contains(&format!("message 17 of topic {DEPTH}")) && e.contains("exceeds the"),
            "{jobs} jobs: {e}"
        );
        let got = (crate::support::tree(&out), e.clone());
        assert!(
            got.0.keys().any(|p| p.starts_with("data")),
            "{:?}",
            got.0.keys()
        );
        match &first {
            None => first = Some(got),
            Some(want) => {
                assert!(want.0 == got.0, "{jobs} jobs: the dataset differs");
                assert_eq!(want.1, got.1, "{jobs} jobs");
            }
        }
    }
    // A re-run skips the bag whether the hash index knows it or, touched, it is hashed again
    // beside passes 1 and 2 (frame workers to spare; pass 2 stops once the hash is in): its
    // part exists either way.
    let opts = IngestOptions {
        jobs: 3,
        ..IngestOptions::default()
    };
    for touch in [false, true] {
        if touch {
            let later = std::time::SystemTime::now() + std::time::Duration::from_secs(5);
            let f = std::fs::File::options().append(true).open(&good).unwrap();
            f.set_modified(later).unwrap();
        }
        let s = run_ingest(
            std::slice::from_ref(&good),
            &sample_pipeline(),
            &dir.join("out-3"),
            &opts,
            &NoProgress,
        )
        .unwrap();
        assert!(
            matches!(s.outcomes[0].status, BagStatus::Skipped),
            "touched {touch}: {:?}",
            s.outcomes
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
