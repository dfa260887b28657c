//! Faults in the input are errors (or, where canopy recovers, warnings) that name the file,
//! topic, key and message index, never silent defaults: sample bags and datasets are modified
//! in a temporary folder the way real recordings go wrong.

use crate::support::{repo, temp_dir};
use std::path::{Path, PathBuf};
use std::process::Command;

use canopy::bag::{self, McapWriter, McapWriterOptions};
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
