//! Integration tests: bag (containers -> raw messages), on the real rosbag2 bags in
//! `data_samples/real/bags/` (always copied to a scratch folder first) and on our own writers.

use canopy::bag::{
    self, Bag, BagError, BagWriter, HEAD_BYTES, Keep, Layout, McapCompression, McapWriter,
    McapWriterOptions, RawMessage, Rosbag2Sqlite3Writer, Sqlite3WriterOptions,
    metadata::Compression,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A scratch folder under the system temp dir, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Scratch {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("canopy-it-bag-{}-{tag}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn real_bags_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data_samples/real/bags")
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).unwrap();
    for entry in std::fs::read_dir(src).unwrap() {
        let entry = entry.unwrap();
        let to = dst.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &to);
        } else {
            std::fs::copy(entry.path(), &to).unwrap();
            // The repository's copies may be read-only; the scratch copy must not be.
            let mut perm = std::fs::metadata(&to).unwrap().permissions();
            #[allow(clippy::permissions_set_readonly_false)]
            perm.set_readonly(false);
            std::fs::set_permissions(&to, perm).unwrap();
        }
    }
}

/// Copies the real bag `name` into a fresh scratch folder; returns (scratch, bag dir).
fn real_bag(name: &str) -> (Scratch, PathBuf) {
    let s = Scratch::new(name);
    let dir = s.path().join(name);
    copy_dir(&real_bags_dir().join(name), &dir);
    (s, dir)
}

fn listing(dir: &Path) -> Vec<(String, u64)> {
    let mut v: Vec<(String, u64)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                e.metadata().unwrap().len(),
            )
        })
        .collect();
    v.sort();
    v
}

fn all_messages(bag: &Bag) -> Vec<RawMessage> {
    bag.messages()
        .map(|m| m.unwrap_or_else(|e| panic!("{}: {e}", bag.path().display())))
        .collect()
}

fn counts_by_topic(bag: &Bag, msgs: &[RawMessage]) -> BTreeMap<String, u64> {
    let mut c = BTreeMap::new();
    for m in msgs {
        *c.entry(bag.topics()[m.topic].name.clone()).or_insert(0) += 1;
    }
    c
}

/// std_msgs/msg/String in CDR: 4-byte encapsulation header (0x00 0x01 = little-endian CDR),
/// u32 length including the NUL, the bytes, the NUL.
fn decode_cdr_string(data: &[u8]) -> String {
    assert!(data.len() >= 9, "too short: {data:?}");
    assert_eq!(&data[0..2], &[0x00, 0x01], "CDR little-endian header");
    let len = u32::from_le_bytes(data[4..8].try_into().unwrap()) as usize;
    assert!(
        len >= 1 && 8 + len <= data.len(),
        "length {len} of {}",
        data.len()
    );
    assert_eq!(data[8 + len - 1], 0, "NUL terminator");
    String::from_utf8(data[8..8 + len - 1].to_vec()).unwrap()
}

fn encode_cdr_string(s: &str) -> Vec<u8> {
    let mut v = vec![0x00, 0x01, 0x00, 0x00];
    v.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
    v.extend_from_slice(s.as_bytes());
    v.push(0);
    v
}

#[test]
fn every_real_bag_opens_streams_and_matches_its_metadata() {
    let mut names: Vec<String> = std::fs::read_dir(real_bags_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 10, "real bags: {names:?}");
    for name in &names {
        let (_s, dir) = real_bag(name);
        let before = listing(&dir);
        let bag = bag::open(&dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(bag.layout(), Layout::Rosbag2, "{name}");
        let meta = bag.metadata().expect("has metadata.yaml");
        for t in bag.topics() {
            assert_eq!(
                t.metadata_count,
                Some(t.message_count),
                "{name}: topic {} counts",
                t.name
            );
        }
        assert_eq!(bag.message_count(), meta.message_count, "{name}");
        let msgs = all_messages(&bag);
        assert_eq!(msgs.len() as u64, meta.message_count, "{name}: streamed");
        let streamed = counts_by_topic(&bag, &msgs);
        for t in bag.topics() {
            assert_eq!(
                streamed.get(&t.name).copied().unwrap_or(0),
                t.message_count,
                "{name}: topic {} streamed",
                t.name
            );
        }
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.index, i as u64);
            assert!(m.file < bag.files().len());
            // Every real bag here is CDR: the little-endian encapsulation header.
            assert_eq!(&m.data[..2], &[0x00, 0x01], "{name}: message {i}");
        }
        // "message K of topic T": K counts T's messages in bag order, with or without a filter.
        let mut next = vec![0u64; bag.topics().len()];
        for m in &msgs {
            assert_eq!(m.topic_index, next[m.topic], "{name}");
            next[m.topic] += 1;
        }
        let last = bag.topics().len() - 1;
        let only: Vec<u64> = bag
            .messages_of(&[last])
            .map(|m| m.unwrap().topic_index)
            .collect();
        assert_eq!(
            only,
            (0..next[last]).collect::<Vec<_>>(),
            "{name}: filtered"
        );
        // Within each file, time never goes backwards (sqlite: ORDER BY timestamp; these mcap
        // files were written in order).
        for w in msgs.windows(2) {
            if w[0].file == w[1].file {
                assert!(w[0].log_time_ns <= w[1].log_time_ns, "{name}: order");
            }
        }
        let info = bag::info(&dir).unwrap();
        assert_eq!(info.message_count, meta.message_count);
        let text = info.to_string();
        assert!(text.contains("Topic information:"), "{text}");
        drop(bag);
        assert_eq!(
            listing(&dir),
            before,
            "{name}: nothing written beside the bag"
        );
    }
}

#[test]
fn empty_bag_has_no_messages() {
    let (_s, dir) = real_bag("empty_sqlite3_v4");
    let bag = bag::open(&dir).unwrap();
    assert_eq!(bag.message_count(), 0);
    assert_eq!(bag.messages().count(), 0);
    let names: Vec<&str> = bag.topics().iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, vec!["/parameter_events", "/rosout"]);
    let info = bag::info(&dir).unwrap();
    assert_eq!(info.start_ns, None);
    assert!(info.warnings.is_empty(), "{:?}", info.warnings);
}

#[test]
fn file_compressed_bag_gives_775_messages() {
    let (_s, dir) = real_bag("file_compression_zstd_v4");
    let bag = bag::open(&dir).unwrap();
    assert_eq!(bag.compression(), Compression::ZstdFile);
    assert_eq!(bag.files().len(), 4);
    assert!(bag.files().iter().all(|f| f.file_compressed));
    let msgs = all_messages(&bag);
    assert_eq!(msgs.len(), 775);
    let c = counts_by_topic(&bag, &msgs);
    assert_eq!(c.get("/topic"), Some(&383));
    assert_eq!(c.get("/rosout"), Some(&392));
    assert_eq!(c.get("/parameter_events"), None);
    // The Foxy directory prefix is repaired, and said so.
    assert!(
        bag.warnings()
            .iter()
            .any(|w| w.contains("base name") && w.contains("file_compression/")),
        "{:?}",
        bag.warnings()
    );
    let first = msgs.iter().find(|m| m.topic == 0).unwrap();
    assert!(decode_cdr_string(&first.data).starts_with("Hello, world! "));
    // metadata.yaml's start/duration cover only the last file: a warning gives both values.
    let info = bag::info(&dir).unwrap();
    assert!(
        info.warnings
            .iter()
            .any(|w| w.contains("1604357089919704830") && w.contains("1604356909418673946")),
        "{:?}",
        info.warnings
    );
}

#[test]
fn talker_bags_give_20_messages_and_the_right_bytes() {
    for name in ["talker_sqlite3_v4", "talker_mcap_v4"] {
        let (_s, dir) = real_bag(name);
        let bag = bag::open(&dir).unwrap();
        let msgs = all_messages(&bag);
        assert_eq!(msgs.len(), 20, "{name}");
        let topic = bag.topic_index("/topic").unwrap();
        assert_eq!(bag.topics()[topic].type_name, "std_msgs/msg/String");
        let texts: Vec<String> = msgs
            .iter()
            .filter(|m| m.topic == topic)
            .map(|m| decode_cdr_string(&m.data))
            .collect();
        let want: Vec<String> = (0..10).map(|i| format!("Hello, world! {i}")).collect();
        assert_eq!(texts, want, "{name}");
        let first = msgs.iter().find(|m| m.topic == topic).unwrap();
        assert_eq!(first.log_time_ns, 1_585_866_235_112_609_068, "{name}");
        // Only MCAP stores a publish time.
        assert_eq!(first.publish_time_ns.is_some(), name.contains("mcap"));
        // Filtering by topic yields exactly that topic.
        let only: Vec<RawMessage> = bag.messages_of(&[topic]).map(|m| m.unwrap()).collect();
        assert_eq!(only.len(), 10);
        assert!(only.iter().all(|m| m.topic == topic));
    }
}

#[test]
fn split_bags_give_6074_messages_in_file_order() {
    for name in ["wbag_split_sqlite3_v4", "wbag_split_mcap_v4"] {
        let (_s, dir) = real_bag(name);
        let bag = bag::open(&dir).unwrap();
        assert_eq!(bag.files().len(), 5, "{name}");
        let msgs = all_messages(&bag);
        assert_eq!(msgs.len(), 6074, "{name}");
        let files: Vec<usize> = msgs.iter().map(|m| m.file).collect();
        assert!(files.windows(2).all(|w| w[0] <= w[1]), "{name}: file order");
        let per_file: Vec<u64> = bag.files().iter().map(|f| f.message_count).collect();
        assert_eq!(per_file.iter().sum::<u64>(), 6074);
        let c = counts_by_topic(&bag, &msgs);
        assert_eq!(c.get("AAA"), Some(&804));
        assert_eq!(c.get("HHH"), Some(&726));
        assert_eq!(bag.files()[0].start_ns, Some(1000), "{name}");
        // metadata.yaml's times are not the messages' times: both values are reported.
        let info = bag::info(&dir).unwrap();
        assert!(
            info.warnings
                .iter()
                .any(|w| w.contains("2623") && w.contains("1000")),
            "{name}: {:?}",
            info.warnings
        );
    }
}

#[test]
fn seek_bag_type_is_normalized_and_services_bag_opens() {
    let (_s, dir) = real_bag("seek_mcap_v6");
    let bag = bag::open(&dir).unwrap();
    assert_eq!(bag.topics().len(), 1);
    assert_eq!(bag.topics()[0].type_name, "test_msgs/msg/BasicTypes");
    assert_eq!(bag.messages().count(), 5);

    let (_s2, dir) = real_bag("services_mcap_v8");
    let bag = bag::open(&dir).unwrap();
    assert_eq!(bag.message_count(), 10);
    let event = bag.topic_index("/test_service1/_service_event").unwrap();
    assert_eq!(
        bag.topics()[event].type_name,
        "test_msgs/srv/BasicTypes_Event"
    );
    assert_eq!(bag.topics()[event].message_count, 4);
    assert!(bag.topics()[event].definition.is_some());
    assert_eq!(bag.ros_distro(), None, "ros_distro: '' is no distro");
    assert_eq!(all_messages(&bag).len(), 10);
}

#[test]
fn single_files_open_without_metadata() {
    let (_s, dir) = real_bag("talker_sqlite3_v4");
    let bag = bag::open(dir.join("talker.db3")).unwrap();
    assert_eq!(bag.layout(), Layout::SingleDb3);
    assert_eq!(bag.storage_id(), "sqlite3");
    assert_eq!(bag.messages().count(), 20);
    assert!(bag.topics().iter().all(|t| t.metadata_count.is_none()));
    // A path to metadata.yaml opens the directory's bag.
    let bag = bag::open(dir.join("metadata.yaml")).unwrap();
    assert_eq!(bag.layout(), Layout::Rosbag2);
    assert_eq!(bag.message_count(), 20);

    let (_s, dir) = real_bag("talker_mcap_v4");
    let bag = bag::open(dir.join("talker.mcap")).unwrap();
    assert_eq!(bag.layout(), Layout::BareMcap);
    assert_eq!(bag.storage_id(), "mcap");
    assert_eq!(all_messages(&bag).len(), 20);

    let (_s, dir) = real_bag("file_compression_zstd_v4");
    let bag = bag::open(dir.join("file_compression_3.db3.zstd")).unwrap();
    assert_eq!(bag.layout(), Layout::SingleDb3);
    assert_eq!(bag.messages().count(), 44);
}

#[test]
fn garbled_or_missing_metadata_falls_back_to_the_storage_files() {
    for name in ["wbag_split_sqlite3_v4", "wbag_split_mcap_v4"] {
        let (_s, dir) = real_bag(name);
        std::fs::write(
            dir.join("metadata.yaml"),
            "rosbag2_bagfile_information: [ {{{",
        )
        .unwrap();
        let bag = bag::open(&dir).unwrap();
        assert_eq!(bag.layout(), Layout::Rosbag2WithoutMetadata);
        assert!(bag.metadata().is_none());
        assert!(
            bag.warnings().iter().any(|w| w.contains("garbled")),
            "{:?}",
            bag.warnings()
        );
        assert_eq!(all_messages(&bag).len(), 6074, "{name}");
        let names: Vec<String> = bag
            .files()
            .iter()
            .map(|f| f.path.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names[0].split('.').next(), Some("wbag_0"));
        assert_eq!(names[4].split('.').next(), Some("wbag_4"));

        std::fs::remove_file(dir.join("metadata.yaml")).unwrap();
        let bag = bag::open(&dir).unwrap();
        assert!(bag.warnings().iter().any(|w| w.contains("missing")));
        assert_eq!(bag.message_count(), 6074);
    }
    // No metadata and no storage files: a clear error, not a panic.
    let s = Scratch::new("nothing");
    std::fs::write(s.path().join("metadata.yaml"), ": : :").unwrap();
    match bag::open(s.path()) {
        Err(BagError::NotABag { reason, .. }) => assert!(reason.contains("garbled"), "{reason}"),
        other => panic!("{other:?}"),
    }
    // A listed file that does not exist is named.
    let (_s, dir) = real_bag("talker_sqlite3_v4");
    std::fs::remove_file(dir.join("talker.db3")).unwrap();
    match bag::open(&dir) {
        Err(BagError::MissingFile { listed, .. }) => assert_eq!(listed, "talker.db3"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn garbage_files_are_errors() {
    let s = Scratch::new("garbage");
    let p = s.path().join("x.db3");
    std::fs::write(&p, b"this is not a database at all").unwrap();
    assert!(matches!(bag::open(&p), Err(BagError::NotABag { .. })));
    let p = s.path().join("y.mcap");
    std::fs::write(&p, b"").unwrap();
    assert!(matches!(bag::open(&p), Err(BagError::NotABag { .. })));
    assert!(matches!(
        bag::open(s.path().join("absent.mcap")),
        Err(BagError::Io { .. })
    ));
}

/// A WAL-mode db whose messages are still in its `-wal` file: they must be read, and nothing
/// may appear beside the bag.
#[test]
fn wal_messages_are_read_from_a_private_copy() {
    let s = Scratch::new("wal");
    let src = s.path().join("src");
    std::fs::create_dir_all(&src).unwrap();
    let db = src.join("w_0.db3");
    let conn = rusqlite::Connection::open(&db).unwrap();
    conn.execute_batch(
        "PRAGMA journal_mode=WAL; PRAGMA wal_autocheckpoint=0;
         CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
             serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
         CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
             timestamp INTEGER NOT NULL, data BLOB NOT NULL);
         INSERT INTO topics VALUES (7, '/chatter', 'std_msgs/String', 'cdr', '');",
    )
    .unwrap();
    for i in 0..25i64 {
        conn.execute(
            "INSERT INTO messages (topic_id, timestamp, data) VALUES (7, ?1, ?2)",
            rusqlite::params![1000 - i, encode_cdr_string(&format!("m{i}"))],
        )
        .unwrap();
    }
    // Copy while the connection is open, so the WAL is not checkpointed into the db.
    let bag_dir = s.path().join("bag");
    std::fs::create_dir_all(&bag_dir).unwrap();
    std::fs::copy(&db, bag_dir.join("w_0.db3")).unwrap();
    let mut wal = db.as_os_str().to_os_string();
    wal.push("-wal");
    std::fs::copy(&wal, bag_dir.join("w_0.db3-wal")).unwrap();
    drop(conn);
    assert!(
        std::fs::metadata(bag_dir.join("w_0.db3-wal"))
            .unwrap()
            .len()
            > 0
    );
    let before = listing(&bag_dir);

    let bag = bag::open(&bag_dir).unwrap();
    assert!(bag.warnings().iter().any(|w| w.contains("-wal")));
    assert_eq!(bag.topics().len(), 1);
    assert_eq!(bag.topics()[0].type_name, "std_msgs/msg/String");
    let msgs = all_messages(&bag);
    assert_eq!(msgs.len(), 25);
    // Ordered by timestamp: the last inserted (smallest timestamp) comes first.
    assert_eq!(msgs[0].log_time_ns, 976);
    assert_eq!(decode_cdr_string(&msgs[0].data), "m24");
    drop(bag);
    assert_eq!(listing(&bag_dir), before, "nothing written beside the db");
}

fn write_sample_sqlite(dir: &Path, zstd: Option<i32>) -> Vec<(usize, i64, Vec<u8>)> {
    let mut w = Rosbag2Sqlite3Writer::create(
        dir,
        Sqlite3WriterOptions {
            zstd_message_level: zstd,
            ..Default::default()
        },
    )
    .unwrap();
    let written = write_sample(&mut w);
    w.finish().unwrap();
    written
}

/// Two topics, interleaved, one of them with an old-style type name; returns what was written.
fn write_sample(w: &mut dyn BagWriter) -> Vec<(usize, i64, Vec<u8>)> {
    let a = w
        .add_topic("/chatter", "std_msgs/msg/String", "string data\n")
        .unwrap();
    let b = w
        .add_topic("/blob", "std_msgs/UInt8MultiArray", "uint8[] data\n")
        .unwrap();
    let mut written = Vec::new();
    for i in 0..40i64 {
        let t = 1_700_000_000_000_000_000 + i * 50_000_000;
        let (topic, data) = if i % 3 == 0 {
            let mut d = vec![0x00, 0x01, 0x00, 0x00];
            d.extend((0..(i as usize * 97)).map(|k| (k * 31 % 251) as u8));
            (b, d)
        } else {
            (a, encode_cdr_string(&format!("msg {i}")))
        };
        w.write(topic, t, &data).unwrap();
        written.push((topic, t, data));
    }
    written
}

fn check_round_trip(bag: &Bag, written: &[(usize, i64, Vec<u8>)]) {
    let msgs = all_messages(bag);
    assert_eq!(msgs.len(), written.len());
    for (m, (topic, t, data)) in msgs.iter().zip(written) {
        assert_eq!(m.topic, *topic);
        assert_eq!(m.log_time_ns, *t);
        assert_eq!(&m.data, data);
    }
    let names: Vec<(&str, &str, u64)> = bag
        .topics()
        .iter()
        .map(|t| (t.name.as_str(), t.type_name.as_str(), t.message_count))
        .collect();
    assert_eq!(
        names,
        vec![
            ("/chatter", "std_msgs/msg/String", 26),
            ("/blob", "std_msgs/msg/UInt8MultiArray", 14)
        ]
    );
}

#[test]
fn sqlite_writer_round_trips_with_and_without_zstd_and_is_deterministic() {
    for zstd in [None, Some(3)] {
        let s = Scratch::new("wsql");
        let dir = s.path().join("demo");
        let written = write_sample_sqlite(&dir, zstd);
        let files = listing(&dir);
        let names: Vec<&str> = files.iter().map(|f| f.0.as_str()).collect();
        assert_eq!(names, vec!["demo_0.db3", "metadata.yaml"]);
        assert!(!s.path().join(".demo.partial").exists());

        let bag = bag::open(&dir).unwrap();
        let meta = bag.metadata().unwrap();
        assert_eq!(meta.version, 5);
        assert_eq!(meta.message_count, 40);
        assert_eq!(
            meta.starting_time.nanoseconds_since_epoch,
            1_700_000_000_000_000_000
        );
        assert_eq!(meta.duration.nanoseconds, 39 * 50_000_000);
        assert_eq!(
            bag.compression(),
            if zstd.is_some() {
                Compression::ZstdMessage
            } else {
                Compression::None
            }
        );
        assert_eq!(bag.ros_distro(), Some("humble"));
        check_round_trip(&bag, &written);
        let info = bag::info(&dir).unwrap();
        assert!(info.warnings.is_empty(), "{:?}", info.warnings);
        // The stored data really is compressed when asked (the db is smaller than the data).
        if zstd.is_some() {
            let c = rusqlite::Connection::open_with_flags(
                dir.join("demo_0.db3"),
                rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
            )
            .unwrap();
            let first: Vec<u8> = c
                .query_row("SELECT data FROM messages ORDER BY id LIMIT 1", [], |r| {
                    r.get(0)
                })
                .unwrap();
            assert_eq!(&first[..4], &[0x28, 0xB5, 0x2F, 0xFD]);
        }

        // Same calls, same bytes.
        let dir2 = s.path().join("again").join("demo");
        write_sample_sqlite(&dir2, zstd);
        for f in ["demo_0.db3", "metadata.yaml"] {
            assert_eq!(
                std::fs::read(dir.join(f)).unwrap(),
                std::fs::read(dir2.join(f)).unwrap(),
                "{f} differs between identical runs"
            );
        }
    }
}

#[test]
fn sqlite_writer_refuses_overwrite_and_cleans_up_when_dropped() {
    let s = Scratch::new("wsql2");
    let dir = s.path().join("b");
    write_sample_sqlite(&dir, None);
    assert!(matches!(
        Rosbag2Sqlite3Writer::create(&dir, Sqlite3WriterOptions::default()),
        Err(BagError::Write { .. })
    ));
    // Overwrite replaces the old bag only when the new one is finished.
    let mut w = Rosbag2Sqlite3Writer::create(
        &dir,
        Sqlite3WriterOptions {
            overwrite: true,
            ..Default::default()
        },
    )
    .unwrap();
    let t = w.add_topic("/x", "std_msgs/msg/String", "").unwrap();
    assert!(w.add_topic("/x", "std_msgs/msg/String", "").is_err());
    assert!(w.write(t + 5, 0, b"").is_err());
    w.write(t, 5, &encode_cdr_string("one")).unwrap();
    assert_eq!(
        bag::open(&dir).unwrap().message_count(),
        40,
        "old bag intact"
    );
    drop(w); // never finished
    assert_eq!(bag::open(&dir).unwrap().message_count(), 40);
    assert!(!s.path().join(".b.partial").exists());
    let entries = listing(s.path());
    assert_eq!(entries.len(), 1, "{entries:?}");

    let mut w = Rosbag2Sqlite3Writer::create(
        &dir,
        Sqlite3WriterOptions {
            overwrite: true,
            name: Some("other".into()),
            ..Default::default()
        },
    )
    .unwrap();
    let t = w.add_topic("/x", "std_msgs/msg/String", "").unwrap();
    w.write(t, 5, &encode_cdr_string("one")).unwrap();
    w.finish().unwrap();
    let bag = bag::open(&dir).unwrap();
    assert_eq!(bag.message_count(), 1);
    assert_eq!(
        bag.files()[0].path.file_name().unwrap().to_string_lossy(),
        "other_0.db3"
    );
}

fn write_sample_mcap(path: &Path, compression: McapCompression) -> Vec<(usize, i64, Vec<u8>)> {
    let mut w = McapWriter::create(
        path,
        McapWriterOptions {
            compression,
            chunk_size: 2048,
            ..Default::default()
        },
    )
    .unwrap();
    let written = write_sample(&mut w);
    w.finish().unwrap();
    written
}

#[test]
fn mcap_writer_round_trips_and_is_deterministic() {
    for compression in [
        McapCompression::Zstd,
        McapCompression::Lz4,
        McapCompression::None,
    ] {
        let s = Scratch::new("wmcap");
        let path = s.path().join("demo.mcap");
        let written = write_sample_mcap(&path, compression);
        assert!(!s.path().join(".demo.mcap.partial").exists());
        let bag = bag::open(&path).unwrap();
        assert_eq!(bag.layout(), Layout::BareMcap);
        check_round_trip(&bag, &written);
        assert!(bag.warnings().is_empty(), "{:?}", bag.warnings());
        let chatter = &bag.topics()[0];
        assert_eq!(chatter.serialization_format, "cdr");
        assert_eq!(chatter.definition.as_deref(), Some("string data\n"));
        for m in bag.messages() {
            let m = m.unwrap();
            assert_eq!(m.publish_time_ns, Some(m.log_time_ns));
        }
        // The summary is there: profile, schemas with ros2msg, statistics.
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let stats = summary.stats.unwrap();
        assert_eq!(stats.message_count, 40);
        assert!(stats.chunk_count > 1, "small chunks: several of them");
        assert!(summary.schemas.values().all(|s| s.encoding == "ros2msg"));
        assert!(
            summary
                .channels
                .values()
                .all(|c| c.message_encoding == "cdr")
        );

        let path2 = s.path().join("demo2.mcap");
        write_sample_mcap(&path2, compression);
        assert_eq!(bytes, std::fs::read(&path2).unwrap(), "{compression:?}");
    }
}

#[test]
fn mcap_writer_takes_a_publish_time() {
    let s = Scratch::new("wmcap-pub");
    let path = s.path().join("p.mcap");
    let mut w = McapWriter::create(&path, McapWriterOptions::default()).unwrap();
    let t = w
        .add_topic("/c", "std_msgs/msg/String", "string data")
        .unwrap();
    w.write_with_publish_time(t, 2_000, 1_500, &encode_cdr_string("x"))
        .unwrap();
    assert!(w.write(t, -1, b"").is_err(), "negative time");
    w.finish().unwrap();
    let bag = bag::open(&path).unwrap();
    let m: Vec<RawMessage> = bag.messages().map(|m| m.unwrap()).collect();
    assert_eq!(m.len(), 1);
    assert_eq!(
        (m[0].log_time_ns, m[0].publish_time_ns),
        (2_000, Some(1_500))
    );
}

/// Cuts an MCAP file at many lengths: every cut opens with an error or streams, never a panic,
/// never more messages than the whole file. Where the open-time scan stopped early (and warned,
/// naming how many messages are readable), the stream delivers exactly those and ends there, as
/// a recorder killed mid-write leaves a file to be read (issue 12); otherwise it ends with an
/// error item.
#[test]
fn truncated_mcap_is_an_error_not_a_panic() {
    let s = Scratch::new("trunc");
    let whole = s.path().join("whole.mcap");
    write_sample_mcap(&whole, McapCompression::Zstd);
    let bytes = std::fs::read(&whole).unwrap();
    let cut_path = s.path().join("cut.mcap");
    let mut saw_partial = false;
    for cut in (0..bytes.len()).step_by(61) {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let Ok(bag) = bag::open(&cut_path) else {
            continue;
        };
        let items: Vec<Result<RawMessage, BagError>> = bag.messages().collect();
        let ok = items.iter().filter(|r| r.is_ok()).count();
        assert!(ok <= 40);
        if bag.warnings().iter().any(|w| w.contains("stopped early")) {
            assert_eq!(
                ok,
                items.len(),
                "cut at {cut}: the readable messages, no error"
            );
            assert_eq!(ok as u64, bag.message_count(), "cut at {cut}");
        } else {
            assert!(
                items.last().is_some_and(|r| r.is_err()),
                "cut at {cut}: a truncated file ends with an error"
            );
        }
        if ok > 0 {
            saw_partial = true;
            assert!(bag.warnings().iter().any(|w| w.contains("stopped early")));
        }
    }
    assert!(saw_partial, "some cuts keep whole chunks");
}

/// One message whose zstd data is damaged: that message is an error naming file, topic and
/// index; the others still arrive.
#[test]
fn a_corrupt_message_is_one_error_item() {
    let s = Scratch::new("corrupt");
    let dir = s.path().join("z");
    write_sample_sqlite(&dir, Some(3));
    let c = rusqlite::Connection::open(dir.join("z_0.db3")).unwrap();
    c.execute(
        "UPDATE messages SET data = X'28B52FFD0000DEADBEEF' WHERE id = 5",
        [],
    )
    .unwrap();
    drop(c);
    let bag = bag::open(&dir).unwrap();
    let items: Vec<Result<RawMessage, BagError>> = bag.messages().collect();
    assert_eq!(items.len(), 40);
    let errs: Vec<String> = items
        .iter()
        .filter_map(|r| r.as_ref().err())
        .map(|e| e.to_string())
        .collect();
    assert_eq!(errs.len(), 1, "{errs:?}");
    assert!(errs[0].contains("z_0.db3"), "{}", errs[0]);
    // Row id 5 is stream message 4, the third /chatter message (i = 1, 2, 4): one wording of
    // "which message" everywhere, the index among the topic's messages.
    assert!(
        errs[0].contains("message 2 of topic /chatter (0-based, in bag order)"),
        "{}",
        errs[0]
    );
    // The next /chatter message keeps its own index: the failed one still counted.
    let after: Vec<&RawMessage> = items
        .iter()
        .filter_map(|r| r.as_ref().ok())
        .filter(|m| bag.topics()[m.topic].name == "/chatter")
        .collect();
    assert_eq!(
        after.iter().map(|m| m.topic_index).collect::<Vec<_>>(),
        (0..after.len() as u64 + 1)
            .filter(|&k| k != 2)
            .collect::<Vec<_>>()
    );
}

#[test]
fn canopy_inspect_prints_info_and_fails_cleanly() {
    let exe = env!("CARGO_BIN_EXE_canopy-inspect");
    let (_s, dir) = real_bag("talker_sqlite3_v4");
    let out = std::process::Command::new(exe).arg(&dir).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("Storage id:        sqlite3"), "{text}");
    assert!(text.contains("Messages:          20"), "{text}");
    assert!(
        text.contains(
            "Topic: /topic | Type: std_msgs/msg/String | Count: 10 | Serialization Format: cdr"
        ),
        "{text}"
    );
    assert!(text.contains("Duration:          4.531096768s"), "{text}");

    let out = std::process::Command::new(exe)
        .arg(&dir)
        .arg("--json")
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["message_count"], 20);
    assert_eq!(v["storage_id"], "sqlite3");
    assert_eq!(v["topics"][0]["name"], "/topic");

    let out = std::process::Command::new(exe)
        .arg(dir.join("nope"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope"));
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"junk").unwrap();
    let out = std::process::Command::new(exe).arg(&junk).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a bag"));
    let empty = Scratch::new("inspect-empty");
    let out = std::process::Command::new(exe)
        .arg(empty.path())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a bag"));
}

#[test]
fn bags_can_be_moved_between_threads() {
    fn send_sync<T: Send + Sync>() {}
    fn send<T: Send>() {}
    send_sync::<Bag>();
    send::<canopy::bag::Messages<'static>>();
    // And a bag opened here streams on another thread.
    let (_s, dir) = real_bag("talker_mcap_v4");
    let bag = bag::open(&dir).unwrap();
    let n = std::thread::scope(|sc| sc.spawn(|| bag.messages().count()).join().unwrap());
    assert_eq!(n, 20);
}

/// `messages_selected` against `messages_of` on the same bag: messages kept as `Nothing` are
/// gone, every other one has the same topic, index and times; `Whole` data is the message,
/// `Head` data its first `HEAD_BYTES` (all of it when it is shorter, or when zstd compresses
/// each message).
fn check_selected(bag: &Bag, heads_are_whole: bool, what: &str) {
    let topics: Vec<usize> = (0..bag.topics().len()).collect();
    let all: Vec<RawMessage> = bag.messages_of(&topics).map(|m| m.unwrap()).collect();
    let keep = |topic: usize, index: u64| match (topic + index as usize) % 3 {
        0 => Keep::Nothing,
        1 => Keep::Head,
        _ => Keep::Whole,
    };
    let picked: Vec<RawMessage> = bag
        .messages_selected(&topics, Arc::new(keep))
        .map(|m| m.unwrap())
        .collect();
    // Ingest's pass 1 skims (MCAP files of uncompressed chunks): the same messages.
    let skimmed: Vec<RawMessage> = bag
        .messages_skimmed(&topics, Arc::new(keep))
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(skimmed, picked, "{what}: skimmed");
    let expected: Vec<&RawMessage> = all
        .iter()
        .filter(|m| keep(m.topic, m.topic_index) != Keep::Nothing)
        .collect();
    assert_eq!(picked.len(), expected.len(), "{what}");
    assert!(picked.len() < all.len(), "{what}: something was skipped");
    let mut heads_cut = 0;
    for (got, want) in picked.iter().zip(expected) {
        let at = format!(
            "{what}: message {} of topic {}",
            want.topic_index, want.topic
        );
        assert_eq!(
            (got.topic, got.topic_index, got.file, got.log_time_ns),
            (want.topic, want.topic_index, want.file, want.log_time_ns),
            "{at}"
        );
        let data: &[u8] = match keep(want.topic, want.topic_index) {
            Keep::Head if !heads_are_whole => &want.data[..want.data.len().min(HEAD_BYTES)],
            _ => &want.data,
        };
        heads_cut += usize::from(data.len() < want.data.len());
        assert_eq!(got.data, data, "{at}");
    }
    if !heads_are_whole && all.iter().any(|m| m.data.len() > HEAD_BYTES) {
        assert!(heads_cut > 0, "{what}: no head was cut");
    }
}

#[test]
fn selected_reads_take_heads_skip_the_rest_and_keep_every_index() {
    // Real multi-file bags: indices run on across files.
    for name in ["wbag_split_sqlite3_v4", "wbag_split_mcap_v4"] {
        let (_s, dir) = real_bag(name);
        check_selected(&bag::open(&dir).unwrap(), false, name);
    }
    // Rows larger than a head, as images are: sqlite3 with and without per-message zstd, MCAP
    // with plain and zstd chunks.
    let big = |w: &mut dyn BagWriter| {
        let a = w.add_topic("/image", "sensor_msgs/msg/Image", "").unwrap();
        let b = w.add_topic("/chatter", "std_msgs/msg/String", "").unwrap();
        for i in 0..30i64 {
            let t = 1_700_000_000_000_000_000 + i * 10_000_000;
            let mut d = vec![0x00, 0x01, 0x00, 0x00];
            d.extend((0..(i as usize * 1500)).map(|k| (k * 7 % 253) as u8));
            w.write(a, t, &d).unwrap();
            w.write(b, t + 1, &encode_cdr_string(&format!("msg {i}")))
                .unwrap();
        }
    };
    for zstd in [None, Some(3)] {
        let s = Scratch::new("selsql");
        let dir = s.path().join("demo");
        let mut w = Rosbag2Sqlite3Writer::create(
            &dir,
            Sqlite3WriterOptions {
                zstd_message_level: zstd,
                ..Default::default()
            },
        )
        .unwrap();
        big(&mut w);
        w.finish().unwrap();
        check_selected(&bag::open(&dir).unwrap(), zstd.is_some(), "sqlite3");
    }
    for compression in [McapCompression::None, McapCompression::Zstd] {
        let s = Scratch::new("selmcap");
        let path = s.path().join("demo.mcap");
        let options = McapWriterOptions {
            compression,
            chunk_size: 16384,
            ..Default::default()
        };
        let mut w = McapWriter::create(&path, options).unwrap();
        big(&mut w);
        w.finish().unwrap();
        check_selected(&bag::open(&path).unwrap(), false, "mcap");
    }
}
