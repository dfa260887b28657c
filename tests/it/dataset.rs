//! Integration tests of the dataset layer on realistic (random but plausible, seeded) episodes:
//! parts, finalize (files, chunks, meta, stats), read-back, the schema file, atomic writes, and
//! the cache beside the dataset (its parts, the move from the old `.parts`, prune).
//!
//! `CANOPY_KEEP_DATASET=DIR` makes `keep_datasets_for_python_checks` leave two datasets in
//! `DIR/colors` and `DIR/plain` for `tests/python/check_dataset.py`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow::datatypes::Schema;
use canopy::dataset::layout::{FileId, LEGACY_PARTS_DIR, PARTS_DIR};
use canopy::dataset::provenance::{KEY_CONFIG, KEY_INPUTS, KEY_STAGE, KEY_VERSION, find_key};
use canopy::dataset::schema::{COL_COLORS, SchemaDoc};
use canopy::dataset::{
    ActionKind, Cache, Dataset, DatasetError, EpisodeRecord, FinalizeOptions, FrameRecord, Info,
    IngestShape, PartKey, PartSelection, Provenance, SourceInfo, config_hash, finalize,
    ingest_batch, part_exists, plan_files, read_part_info, write_ingest_part,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const RATE_HZ: f64 = 10.0;

/// A dataset directory `ds` in a fresh scratch directory (its default cache `ds.cache` lands
/// beside it, inside the scratch directory); [`cleanup`] removes both.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("canopy-it-dataset-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir.join("ds")
}

fn cleanup(out: &Path) {
    std::fs::remove_dir_all(out.parent().unwrap()).unwrap();
}

/// The default cache of the dataset `out`.
fn cache_of(out: &Path) -> Cache {
    Cache::open(out, None).unwrap()
}

fn provenance(tag: &str) -> Provenance {
    Provenance::new(
        "ingest",
        format!("[ingest]\nrate_hz = 10\nn_points = 256\n# {tag}\n"),
    )
}

fn unit_quat(rng: &mut ChaCha8Rng) -> [f32; 4] {
    loop {
        let q: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if n > 0.1 && n <= 1.0 {
            let s = if q[3] < 0.0 { -1.0 } else { 1.0 };
            return q.map(|v| (s * v / n) as f32);
        }
    }
}

/// Rows of R of a unit quaternion (x, y, z, w).
fn rot6d(q: [f32; 4]) -> [f32; 6] {
    let [x, y, z, w] = q.map(f64::from);
    let r = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
    ];
    [r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2]].map(|v| v as f32)
}

/// A plausible episode: a tabletop cloud in the paper's 0.95 x 0.50 x 0.74 m box, an EE pose
/// random walk, absolute actions = next state (6D rotation) or relative small deltas, ticks
/// with occasional drops, stamps 100 ms apart with jitter.
pub(crate) fn episode(
    rng: &mut ChaCha8Rng,
    shape: &IngestShape,
    frames: usize,
    path: &str,
    task: &str,
) -> EpisodeRecord {
    let mut tick = rng.random_range(0..3u64);
    let t0: i64 = 1_700_000_000_000_000_000 + rng.random_range(0..1_000_000_000i64);
    let mut pos = [
        rng.random_range(0.3..0.7f32),
        rng.random_range(-0.2..0.2f32),
        rng.random_range(0.1..0.5f32),
    ];
    let mut out = Vec::with_capacity(frames);
    for _ in 0..frames {
        let points: Vec<[f32; 3]> = (0..shape.n_points)
            .map(|_| {
                [
                    rng.random_range(0.15..1.10f32),
                    rng.random_range(-0.25..0.25f32),
                    rng.random_range(0.0..0.74f32),
                ]
            })
            .collect();
        let colors = shape.colors.then(|| {
            (0..shape.n_points)
                .map(|_| std::array::from_fn(|_| rng.random::<u8>()))
                .collect()
        });
        let q = unit_quat(rng);
        let grip = rng.random_range(0.0..0.08f32);
        let state = [pos[0], pos[1], pos[2], q[0], q[1], q[2], q[3], grip];
        for p in &mut pos {
            *p += rng.random_range(-0.01..0.01f32);
        }
        let action = match shape.action {
            ActionKind::Absolute => {
                let qn = unit_quat(rng);
                let mut a = vec![pos[0], pos[1], pos[2]];
                a.extend(rot6d(qn));
                a.push(rng.random_range(0.0..0.08f32));
                a
            }
            ActionKind::Relative => (0..7)
                .map(|i| {
                    if i < 6 {
                        rng.random_range(-0.02..0.02f32)
                    } else {
                        rng.random_range(0.0..0.08f32)
                    }
                })
                .collect(),
        };
        out.push(FrameRecord {
            tick,
            timestamp_ns: t0
                + tick as i64 * 100_000_000
                + rng.random_range(-3_000_000..3_000_000i64),
            points,
            colors,
            state,
            action,
        });
        // One tick in ten is dropped.
        tick += if rng.random_bool(0.1) { 2 } else { 1 };
    }
    EpisodeRecord {
        task: task.to_string(),
        source: SourceInfo {
            path: path.to_string(),
            sha256: config_hash(&format!("content of {path}")),
            size_bytes: rng.random_range(1_000_000..50_000_000u64),
        },
        frames: out,
    }
}

/// Writes the parts of `episodes` (in `out`'s default cache) and finalizes them.
fn build(
    out: &Path,
    prov: &Provenance,
    shape: &IngestShape,
    episodes: &[EpisodeRecord],
    size_mb: u64,
    chunks_size: u64,
) -> FinalizeOptions {
    let mut opts = FinalizeOptions::new(prov.clone(), RATE_HZ);
    opts.data_files_size_in_mb = size_mb;
    opts.chunks_size = chunks_size;
    build_with(out, shape, episodes, opts)
}

/// [`build`] with finalize options of the caller's (robot type and names filled in).
pub(crate) fn build_with(
    out: &Path,
    shape: &IngestShape,
    episodes: &[EpisodeRecord],
    mut opts: FinalizeOptions,
) -> FinalizeOptions {
    let cache = cache_of(out);
    for e in episodes {
        write_ingest_part(&cache, &opts.provenance, shape, RATE_HZ, e).unwrap();
    }
    opts.robot_type = Some("franka".into());
    opts.names = shape.feature_names();
    finalize(out, &cache, &opts).unwrap();
    opts
}

/// Every file under `dir`, relative, sorted.
fn tree(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_string_lossy().into_owned());
            }
        }
    }
    let mut v = Vec::new();
    walk(dir, dir, &mut v);
    v.sort();
    v
}

fn sorted_by_path(episodes: &[EpisodeRecord]) -> Vec<EpisodeRecord> {
    let mut v = episodes.to_vec();
    v.sort_by(|a, b| a.source.path.cmp(&b.source.path));
    v
}

fn schema_doc() -> SchemaDoc {
    SchemaDoc::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/ingest.json")).unwrap()
}

fn parquet_schema(path: &Path) -> Schema {
    let f = std::fs::File::open(path).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap();
    Schema::new(b.schema().fields().clone())
}

#[test]
fn part_is_named_by_hashes_and_found_on_rerun() {
    let out = scratch("part");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let shape = IngestShape {
        n_points: 128,
        colors: true,
        action: ActionKind::Absolute,
    };
    let prov = provenance("part");
    let ep = episode(&mut rng, &shape, 20, "bags/a", "pick the cube");
    let key = PartKey::of(&ep.source, &prov).unwrap();
    let cache = cache_of(&out);
    assert_eq!(cache.root(), out.with_file_name("ds.cache"));
    assert!(!part_exists(&cache, &key).unwrap());
    let path = write_ingest_part(&cache, &prov, &shape, RATE_HZ, &ep).unwrap();
    assert_eq!(
        path.file_name().unwrap().to_string_lossy(),
        format!(
            "{}-{}.parquet",
            &ep.source.sha256[..16],
            &prov.config_hash()[..16]
        )
    );
    assert_eq!(path, cache.root().join(PARTS_DIR).join(key.file_name()));
    assert!(part_exists(&cache, &key).unwrap());
    // Another config does not find it; the same input and config does (the re-run skips).
    let other = PartKey::of(&ep.source, &provenance("other")).unwrap();
    assert!(!part_exists(&cache, &other).unwrap());
    let modified = SourceInfo {
        sha256: config_hash("changed bytes"),
        ..ep.source.clone()
    };
    assert!(!part_exists(&cache, &PartKey::of(&modified, &prov).unwrap()).unwrap());

    let info = read_part_info(&path).unwrap();
    assert_eq!(info.source, ep.source);
    assert_eq!(info.task, "pick the cube");
    assert_eq!(info.stage, "ingest");
    assert_eq!(info.config_hash, prov.config_hash());
    assert_eq!(info.num_rows, 20);
    // The part is in the cache, not in the dataset directory.
    assert_eq!(
        tree(cache.root()),
        vec![format!("{PARTS_DIR}/{}", key.file_name())]
    );
    assert!(tree(&out).is_empty(), "{:?}", tree(&out));
    cleanup(&out);
}

#[test]
fn finalize_splits_files_numbers_episodes_and_reads_back_exactly() {
    let out = scratch("finalize");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let shape = IngestShape {
        n_points: 512,
        colors: true,
        action: ActionKind::Absolute,
    };
    let prov = provenance("finalize");
    // Paths given out of order; two tasks interleaved.
    let names = [
        "bags/e", "bags/b", "bags/g", "bags/a", "bags/d", "bags/f", "bags/c",
    ];
    let episodes: Vec<EpisodeRecord> = names
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let task = if p.ends_with('b') || p.ends_with('e') {
                "stack"
            } else {
                "pour"
            };
            episode(&mut rng, &shape, 40 + 7 * i, p, task)
        })
        .collect();
    build(&out, &prov, &shape, &episodes, 1, 1000);
    let sorted = sorted_by_path(&episodes);

    let ds = Dataset::open(&out).unwrap();
    let info = ds.info();
    let total_frames: usize = episodes.iter().map(|e| e.frames.len()).sum();
    assert_eq!(info.total_episodes, 7);
    assert_eq!(info.total_frames, total_frames as u64);
    assert_eq!(info.total_tasks, 2);
    // First-seen order of the sorted episodes: a = pour, b = stack.
    assert_eq!(ds.tasks(), &["pour".to_string(), "stack".to_string()]);

    // Files follow the size plan of the parts (1 MiB), and there are several.
    let part_sizes: Vec<u64> = sorted
        .iter()
        .map(|e| {
            let k = PartKey::of(&e.source, &prov).unwrap();
            std::fs::metadata(k.path(&cache_of(&out))).unwrap().len()
        })
        .collect();
    let plan = plan_files(&part_sizes, 1024 * 1024, 1000).unwrap();
    let files: Vec<FileId> = ds.episodes().iter().map(|e| e.data_file).collect();
    assert_eq!(files, plan);
    assert!(
        plan.last().unwrap().file >= 2,
        "expected 3+ files, got {plan:?}"
    );
    let mut on_disk: Vec<String> = tree(&out.join("data"));
    on_disk.sort();
    let mut expected: Vec<String> = plan
        .iter()
        .map(|id| format!("chunk-{:03}/file-{:03}.parquet", id.chunk, id.file))
        .collect();
    expected.dedup();
    assert_eq!(on_disk, expected);
    // Each file stays within the limit unless it holds a single episode.
    for (i, f) in ds.data_files().unwrap().iter().enumerate() {
        let size = std::fs::metadata(f).unwrap().len();
        let eps = files.iter().filter(|id| id.file == i as u64).count();
        assert!(
            eps == 1 || size <= 1024 * 1024 + 64 * 1024,
            "{f:?}: {size} bytes, {eps} episodes"
        );
    }

    // Episodes table.
    let mut from = 0u64;
    for (i, (m, e)) in ds.episodes().iter().zip(&sorted).enumerate() {
        assert_eq!(m.episode_index, i as u64);
        assert_eq!(m.source, e.source);
        assert_eq!(m.tasks, vec![e.task.clone()]);
        assert_eq!(m.length, e.frames.len() as u64);
        assert_eq!(m.dataset_from_index, from);
        from += m.length;
        assert_eq!(m.dataset_to_index, from);
    }

    // Read back: values exact, numbering global.
    for (i, e) in sorted.iter().enumerate() {
        let back = ds.read_ingest_episode(i).unwrap();
        assert_eq!(&back, e, "episode {i}");
        let batch = ds.read_episode(i).unwrap();
        let col = |n: &str| {
            batch
                .column_by_name(n)
                .unwrap()
                .as_any()
                .downcast_ref::<arrow::array::Int64Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        let m = &ds.episodes()[i];
        let first = m.dataset_from_index as i64;
        assert_eq!(
            col("index"),
            (first..first + m.length as i64).collect::<Vec<_>>()
        );
        assert_eq!(col("episode_index"), vec![i as i64; e.frames.len()]);
        assert_eq!(
            col("frame_index"),
            (0..e.frames.len() as i64).collect::<Vec<_>>()
        );
        let t = ds.tasks().iter().position(|t| *t == e.task).unwrap() as i64;
        assert_eq!(col("task_index"), vec![t; e.frames.len()]);
        let ts = batch
            .column_by_name("timestamp")
            .unwrap()
            .as_any()
            .downcast_ref::<arrow::array::Float32Array>()
            .unwrap()
            .values()
            .to_vec();
        let want: Vec<f32> = e
            .frames
            .iter()
            .map(|f| (f.tick as f64 / RATE_HZ) as f32)
            .collect();
        assert_eq!(ts, want);
    }
    assert_eq!(ds.iter_episodes().count(), 7);

    // Key-value metadata of every data file.
    for (i, f) in ds.data_files().unwrap().iter().enumerate() {
        let r = parquet::file::reader::SerializedFileReader::new(std::fs::File::open(f).unwrap())
            .unwrap();
        use parquet::file::reader::FileReader;
        let kv = r.metadata().file_metadata().key_value_metadata();
        assert_eq!(find_key(kv, KEY_VERSION), Some(env!("CARGO_PKG_VERSION")));
        assert_eq!(find_key(kv, KEY_STAGE), Some("ingest"));
        assert_eq!(find_key(kv, KEY_CONFIG), Some(prov.config_text.as_str()));
        let inputs: Vec<SourceInfo> =
            serde_json::from_str(find_key(kv, KEY_INPUTS).unwrap()).unwrap();
        let want: Vec<SourceInfo> = ds
            .episodes()
            .iter()
            .filter(|m| m.data_file.file == i as u64)
            .map(|m| m.source.clone())
            .collect();
        assert_eq!(inputs, want);
        // zstd on every column chunk.
        for rg in r.metadata().row_groups() {
            for c in rg.columns() {
                assert!(matches!(
                    c.compression(),
                    parquet::basic::Compression::ZSTD(_)
                ));
            }
        }
        // One row group per episode.
        assert_eq!(r.metadata().num_row_groups(), want.len());
    }
    let canopy = ds.canopy().unwrap();
    assert_eq!(canopy.config_hash, prov.config_hash());
    assert_eq!(
        canopy.inputs,
        sorted.iter().map(|e| e.source.clone()).collect::<Vec<_>>()
    );

    // Nothing temporary left behind.
    assert!(
        tree(&out)
            .iter()
            .all(|p| !p.ends_with(".tmp") && !p.contains(".tmp/")),
        "{:?}",
        tree(&out)
    );
    assert!(!cache_of(&out).staging_dir().exists());
    assert_only_dataset_files(&out, total_frames as u64);
    cleanup(&out);
}

#[test]
fn info_json_has_every_lerobot_v3_key() {
    let out = scratch("info");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let shape = IngestShape {
        n_points: 64,
        colors: false,
        action: ActionKind::Relative,
    };
    let prov = provenance("info");
    let eps: Vec<_> = (0..3)
        .map(|i| episode(&mut rng, &shape, 12 + i, &format!("run/{i}.mcap"), "wipe"))
        .collect();
    build(&out, &prov, &shape, &eps, 100, 1000);
    let text = std::fs::read_to_string(out.join("meta/info.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    let mut want = vec![
        "codebase_version",
        "robot_type",
        "total_episodes",
        "total_frames",
        "total_tasks",
        "chunks_size",
        "data_files_size_in_mb",
        "video_files_size_in_mb",
        "fps",
        "splits",
        "data_path",
        "video_path",
        "features",
    ];
    let mut got = keys.clone();
    got.sort();
    want.sort();
    assert_eq!(got, want);
    assert_eq!(v["codebase_version"], "v3.0");
    assert_eq!(v["robot_type"], "franka");
    assert_eq!(v["total_episodes"], 3);
    assert_eq!(v["total_frames"], 12 + 13 + 14);
    assert_eq!(v["total_tasks"], 1);
    assert_eq!(v["chunks_size"], 1000);
    assert_eq!(v["data_files_size_in_mb"], 100);
    assert_eq!(v["video_files_size_in_mb"], 200);
    assert!(v["fps"].is_u64() && v["fps"] == 10);
    assert_eq!(v["splits"], serde_json::json!({"train": "0:3"}));
    assert_eq!(
        v["data_path"],
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    );
    assert!(v["video_path"].is_null());
    let f = &v["features"];
    let fkeys: Vec<&str> = f.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    assert_eq!(fkeys.len(), 9);
    assert_eq!(
        f["index"],
        serde_json::json!({"dtype": "int64", "shape": [1], "names": null})
    );
    assert_eq!(
        f["timestamp"],
        serde_json::json!({"dtype": "float32", "shape": [1], "names": null})
    );
    assert_eq!(
        f["observation.points"],
        serde_json::json!({"dtype": "float32", "shape": [64, 3], "names": ["points", "xyz"]})
    );
    assert_eq!(
        f["observation.state"],
        serde_json::json!({"dtype": "float32", "shape": [8], "names": ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]})
    );
    assert_eq!(
        f["action"],
        serde_json::json!({"dtype": "float32", "shape": [7], "names": ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"]})
    );
    // Features are listed in column order and agree with the schema file.
    let doc = schema_doc();
    let doc_cols: Vec<&str> = doc
        .columns
        .iter()
        .filter(|c| c.name != COL_COLORS)
        .map(|c| c.name.as_str())
        .collect();
    let info = Info::load(&out.join("meta/info.json")).unwrap();
    assert_eq!(info.features.keys().collect::<Vec<_>>(), doc_cols);
    let params = shape.params();
    for c in doc.columns.iter().filter(|c| c.name != COL_COLORS) {
        let shape_doc: Vec<usize> = c
            .shape
            .iter()
            .map(|s| {
                s.as_u64()
                    .map(|n| n as usize)
                    .unwrap_or_else(|| params[s.as_str().unwrap()])
            })
            .collect();
        assert_eq!(
            info.features.get(&c.name).unwrap().shape,
            shape_doc,
            "{}",
            c.name
        );
    }
    cleanup(&out);
}

#[test]
fn data_files_have_exactly_the_schema_of_schemas_ingest_json() {
    let doc = schema_doc();
    assert_eq!(doc.stage, "ingest");
    let cases = [
        IngestShape {
            n_points: 64,
            colors: false,
            action: ActionKind::Relative,
        },
        IngestShape {
            n_points: 300,
            colors: true,
            action: ActionKind::Absolute,
        },
        IngestShape {
            n_points: 1,
            colors: true,
            action: ActionKind::Relative,
        },
    ];
    for (c, shape) in cases.iter().enumerate() {
        let out = scratch(&format!("schema{c}"));
        let mut rng = ChaCha8Rng::seed_from_u64(10 + c as u64);
        let prov = provenance(&format!("schema{c}"));
        let eps: Vec<_> = (0..2)
            .map(|i| episode(&mut rng, shape, 5, &format!("b{i}"), "t"))
            .collect();
        build(&out, &prov, shape, &eps, 100, 1000);
        let present: Vec<&str> = if shape.colors {
            vec![COL_COLORS]
        } else {
            vec![]
        };
        let want = doc.arrow_schema(&shape.params(), &present).unwrap();
        let ds = Dataset::open(&out).unwrap();
        for f in ds.data_files().unwrap() {
            assert_eq!(parquet_schema(&f), want, "case {c}: {f:?}");
        }
        // Parts hold the same columns.
        let k = PartKey::of(&eps[0].source, &prov).unwrap();
        assert_eq!(parquet_schema(&k.path(&cache_of(&out))), want);
        // And the in-memory batch before any file.
        let b = ingest_batch(shape, RATE_HZ, &eps[0].frames).unwrap();
        assert_eq!(Schema::new(b.schema().fields().clone()), want);
        // Every type round-trips through the grammar.
        for (field, col) in want.fields().iter().zip(&doc.columns) {
            if let Some(t) = canopy::dataset::schema::render_type(field.data_type()) {
                let p = canopy::dataset::schema::parse_type(&t, &shape.params()).unwrap();
                assert_eq!(&p, field.data_type(), "{}", col.name);
            }
        }
        cleanup(&out);
    }
}

/// Independent per-dimension stats over all frames: (min, max, mean, population std).
fn stats_of(rows: &[Vec<f64>]) -> Vec<(f64, f64, f64, f64)> {
    let dims = rows[0].len();
    (0..dims)
        .map(|d| {
            let v: Vec<f64> = rows.iter().map(|r| r[d]).collect();
            let n = v.len() as f64;
            let mean = v.iter().sum::<f64>() / n;
            let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
            let min = v.iter().cloned().fold(f64::INFINITY, f64::min);
            let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            (min, max, mean, var.sqrt())
        })
        .collect()
}

fn assert_stats(v: &serde_json::Value, name: &str, want: &[(f64, f64, f64, f64)], count: usize) {
    let s = &v[name];
    let arr = |k: &str| -> Vec<f64> {
        s[k].as_array()
            .unwrap_or_else(|| panic!("{name}.{k}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (min, max, mean, std) = (arr("min"), arr("max"), arr("mean"), arr("std"));
    assert_eq!(min.len(), want.len(), "{name}");
    for (d, w) in want.iter().enumerate() {
        // serde_json parses floats to within 1 ulp (no `float_roundtrip`): the stored f32
        // extremes must come back as the same f32.
        assert_eq!(min[d] as f32, w.0 as f32, "{name}[{d}] min");
        assert_eq!(max[d] as f32, w.1 as f32, "{name}[{d}] max");
        assert!((min[d] - w.0).abs() <= 1e-15 * w.0.abs(), "{name}[{d}] min");
        let tol = |x: f64| 1e-9 * x.abs().max(1.0);
        assert!(
            (mean[d] - w.2).abs() <= tol(w.2),
            "{name}[{d}] mean {} vs {}",
            mean[d],
            w.2
        );
        assert!(
            (std[d] - w.3).abs() <= tol(w.3),
            "{name}[{d}] std {} vs {}",
            std[d],
            w.3
        );
    }
    assert_eq!(s["count"], serde_json::json!([count]), "{name}");
}

#[test]
fn stats_equal_an_independent_computation() {
    let out = scratch("stats");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let shape = IngestShape {
        n_points: 200,
        colors: true,
        action: ActionKind::Absolute,
    };
    let prov = provenance("stats");
    let eps: Vec<_> = (0..5)
        .map(|i| {
            episode(
                &mut rng,
                &shape,
                30 + 11 * i,
                &format!("s/{}", 9 - i),
                if i % 2 == 0 { "a" } else { "b" },
            )
        })
        .collect();
    // A small file limit so the stats cross files.
    build(&out, &prov, &shape, &eps, 1, 1000);
    let sorted = sorted_by_path(&eps);
    let ds = Dataset::open(&out).unwrap();
    let v = ds.stats_json().unwrap();
    let n: usize = sorted.iter().map(|e| e.frames.len()).sum();

    let mut tasks: Vec<&str> = Vec::new();
    let mut scalars: BTreeMap<&str, Vec<Vec<f64>>> = BTreeMap::new();
    let (mut state, mut action, mut points, mut colors) = (vec![], vec![], vec![], vec![]);
    let mut index = 0f64;
    for (e, ep) in sorted.iter().enumerate() {
        if !tasks.contains(&ep.task.as_str()) {
            tasks.push(&ep.task);
        }
        let t = tasks.iter().position(|t| *t == ep.task).unwrap() as f64;
        for (i, f) in ep.frames.iter().enumerate() {
            let mut push = |k, x: f64| scalars.entry(k).or_default().push(vec![x]);
            push("index", index);
            push("episode_index", e as f64);
            push("frame_index", i as f64);
            push("task_index", t);
            push("timestamp", f64::from((f.tick as f64 / RATE_HZ) as f32));
            push("timestamp_ns", f.timestamp_ns as f64);
            index += 1.0;
            state.push(f.state.iter().map(|x| f64::from(*x)).collect());
            action.push(f.action.iter().map(|x| f64::from(*x)).collect());
            points.extend(
                f.points
                    .iter()
                    .map(|p| p.iter().map(|x| f64::from(*x)).collect::<Vec<_>>()),
            );
            colors.extend(
                f.colors
                    .as_ref()
                    .unwrap()
                    .iter()
                    .map(|c| c.iter().map(|x| f64::from(*x)).collect::<Vec<_>>()),
            );
        }
    }
    for (k, rows) in &scalars {
        if *k == "timestamp_ns" {
            continue;
        }
        assert_stats(&v, k, &stats_of(rows), n);
    }
    assert_stats(&v, "observation.state", &stats_of(&state), n);
    assert_stats(&v, "action", &stats_of(&action), n);
    assert_stats(&v, "observation.points", &stats_of(&points), n);
    assert_stats(&v, "observation.colors", &stats_of(&colors), n);
    // Nanosecond stamps: min/max exact as integers; mean/std against an exact i128 computation.
    let ns: Vec<i64> = sorted
        .iter()
        .flat_map(|e| e.frames.iter().map(|f| f.timestamp_ns))
        .collect();
    let s = &v["timestamp_ns"];
    assert_eq!(s["min"], serde_json::json!([ns.iter().min().unwrap()]));
    assert_eq!(s["max"], serde_json::json!([ns.iter().max().unwrap()]));
    let sum: i128 = ns.iter().map(|x| *x as i128).sum();
    let mean_whole = sum / ns.len() as i128;
    let var = ns
        .iter()
        .map(|x| {
            let d = (*x as i128 - mean_whole) as f64
                - (sum % ns.len() as i128) as f64 / ns.len() as f64;
            d * d
        })
        .sum::<f64>()
        / ns.len() as f64;
    let got_std = s["std"][0].as_f64().unwrap();
    assert!(
        (got_std - var.sqrt()).abs() <= 1e-6 * var.sqrt(),
        "{got_std} vs {}",
        var.sqrt()
    );
    assert!((s["mean"][0].as_f64().unwrap() - sum as f64 / ns.len() as f64).abs() <= 512.0);
    // Per-episode stats in the episodes table (Parquet doubles: exact).
    let table = {
        let f = std::fs::File::open(out.join("meta/episodes/chunk-000/file-000.parquet")).unwrap();
        let r = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
            .unwrap()
            .build()
            .unwrap();
        let b: Vec<_> = r.map(|b| b.unwrap()).collect();
        arrow::compute::concat_batches(&b[0].schema(), &b).unwrap()
    };
    use arrow::array::AsArray;
    let list_f64 = |col: &str, row: usize| -> Vec<f64> {
        let l = table
            .column_by_name(col)
            .unwrap_or_else(|| panic!("{col}"))
            .as_list::<i32>()
            .value(row);
        l.as_primitive::<arrow::datatypes::Float64Type>()
            .values()
            .to_vec()
    };
    let list_i64 = |col: &str, row: usize| -> Vec<i64> {
        let l = table
            .column_by_name(col)
            .unwrap_or_else(|| panic!("{col}"))
            .as_list::<i32>()
            .value(row);
        l.as_primitive::<arrow::datatypes::Int64Type>()
            .values()
            .to_vec()
    };
    let mut first = 0i64;
    for (e, ep) in sorted.iter().enumerate() {
        let st: Vec<Vec<f64>> = ep
            .frames
            .iter()
            .map(|f| f.state.iter().map(|x| f64::from(*x)).collect())
            .collect();
        let want = stats_of(&st);
        assert_eq!(
            list_f64("stats/observation.state/min", e),
            want.iter().map(|w| w.0).collect::<Vec<_>>()
        );
        assert_eq!(
            list_f64("stats/observation.state/max", e),
            want.iter().map(|w| w.1).collect::<Vec<_>>()
        );
        for (got, w) in list_f64("stats/observation.state/mean", e)
            .iter()
            .zip(&want)
        {
            assert!((got - w.2).abs() <= 1e-12, "episode {e} state mean");
        }
        let len = ep.frames.len() as i64;
        assert_eq!(list_i64("stats/index/min", e), vec![first]);
        assert_eq!(list_i64("stats/index/max", e), vec![first + len - 1]);
        assert_eq!(list_i64("stats/episode_index/min", e), vec![e as i64]);
        assert_eq!(list_i64("stats/observation.points/count", e), vec![len]);
        first += len;
    }
    // Every numeric column has stats, nothing else does.
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    let mut want: Vec<&str> = ds.info().features.keys().collect();
    want.sort();
    assert_eq!(keys, want);
    cleanup(&out);
}

#[test]
fn small_chunks_size_numbers_chunks_on_disk() {
    let out = scratch("chunks");
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Each episode (1024 random points x 100 frames, ~1.2 MB) outgrows a 1 MiB file alone.
    let shape = IngestShape {
        n_points: 1024,
        colors: false,
        action: ActionKind::Relative,
    };
    let prov = provenance("chunks");
    let eps: Vec<_> = (0..5)
        .map(|i| episode(&mut rng, &shape, 100, &format!("c{i}"), "t"))
        .collect();
    build(&out, &prov, &shape, &eps, 1, 2);
    let ds = Dataset::open(&out).unwrap();
    let ids: Vec<(u64, u64)> = ds
        .episodes()
        .iter()
        .map(|e| (e.data_file.chunk, e.data_file.file))
        .collect();
    assert_eq!(ids, vec![(0, 0), (0, 1), (1, 0), (1, 1), (2, 0)]);
    assert_eq!(
        tree(&out.join("data")),
        vec![
            "chunk-000/file-000.parquet",
            "chunk-000/file-001.parquet",
            "chunk-001/file-000.parquet",
            "chunk-001/file-001.parquet",
            "chunk-002/file-000.parquet",
        ]
    );
    assert_eq!(ds.info().chunks_size, 2);
    for (i, e) in sorted_by_path(&eps).iter().enumerate() {
        assert_eq!(&ds.read_ingest_episode(i).unwrap(), e);
    }
    cleanup(&out);
}

#[test]
fn interrupted_writes_never_appear_in_the_dataset() {
    let out = scratch("interrupted");
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let shape = IngestShape {
        n_points: 1024,
        colors: false,
        action: ActionKind::Absolute,
    };
    let prov = provenance("interrupted");
    let eps: Vec<_> = (0..3)
        .map(|i| episode(&mut rng, &shape, 100, &format!("i{i}"), "t"))
        .collect();
    let opts = build(&out, &prov, &shape, &eps, 1, 1000);
    assert_eq!(Dataset::open(&out).unwrap().data_files().unwrap().len(), 3);

    // A crashed part write: a temporary file that was never renamed.
    let crashed = episode(&mut rng, &shape, 10, "i9", "t");
    let cache = cache_of(&out);
    let name = PartKey::of(&crashed.source, &prov).unwrap().file_name();
    let temp = cache.parts_dir().join(format!(".{name}.4242-0.tmp"));
    std::fs::write(&temp, b"PAR1 half a footer").unwrap();
    assert!(!part_exists(&cache, &PartKey::of(&crashed.source, &prov).unwrap()).unwrap());
    // A crashed finalize: a staging directory with a half data file.
    std::fs::create_dir_all(cache.staging_dir().join("data/chunk-000")).unwrap();
    std::fs::write(
        cache.staging_dir().join("data/chunk-000/file-007.parquet"),
        b"junk",
    )
    .unwrap();

    // Re-finalize with fewer episodes (a part removed) and one file: stale files must go.
    std::fs::remove_file(PartKey::of(&eps[2].source, &prov).unwrap().path(&cache)).unwrap();
    let mut opts = opts;
    opts.data_files_size_in_mb = 100;
    let summary = finalize(&out, &cache, &opts).unwrap();
    assert_eq!(summary.episodes, 2);
    assert_eq!(
        summary.data_files,
        vec![PathBuf::from("data/chunk-000/file-000.parquet")]
    );
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.info().total_episodes, 2);
    assert_eq!(tree(&out.join("data")), vec!["chunk-000/file-000.parquet"]);
    assert!(!cache.staging_dir().exists());
    for (i, e) in sorted_by_path(&eps[..2]).iter().enumerate() {
        assert_eq!(&ds.read_ingest_episode(i).unwrap(), e);
    }
    // The temporary part is left alone (a writer may still own it) and ignored.
    assert!(temp.exists());

    // A finalize killed between moving the old meta/ out and the new one in: the directory is
    // reported as incomplete, never read half-way; finalize again repairs it.
    std::fs::rename(out.join("meta"), out.join("meta-gone")).unwrap();
    match Dataset::open(&out) {
        Err(DatasetError::NotADataset { .. }) => {}
        other => panic!("expected NotADataset, got {other:?}"),
    }
    finalize(&out, &cache, &opts).unwrap();
    assert_eq!(Dataset::open(&out).unwrap().info().total_episodes, 2);
    cleanup(&out);
}

#[test]
fn changed_inputs_and_bad_frames_are_errors_not_guesses() {
    let out = scratch("errors");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let shape = IngestShape {
        n_points: 16,
        colors: true,
        action: ActionKind::Absolute,
    };
    let prov = provenance("errors");
    let a = episode(&mut rng, &shape, 6, "bag/x", "t");
    let mut a2 = episode(&mut rng, &shape, 8, "bag/x", "t");
    a2.source.sha256 = config_hash("bag/x, edited");
    let cache = cache_of(&out);
    write_ingest_part(&cache, &prov, &shape, RATE_HZ, &a).unwrap();
    write_ingest_part(&cache, &prov, &shape, RATE_HZ, &a2).unwrap();
    let mut opts = FinalizeOptions::new(prov.clone(), RATE_HZ);
    match finalize(&out, &cache, &opts) {
        Err(DatasetError::DuplicateSource { source_path, .. }) => assert_eq!(source_path, "bag/x"),
        other => panic!("expected DuplicateSource, got {other:?}"),
    }
    // The run's own inputs select the new part.
    opts.parts = PartSelection::Only(vec![PartKey::of(&a2.source, &prov).unwrap()]);
    finalize(&out, &cache, &opts).unwrap();
    let ds = Dataset::open(&out).unwrap();
    assert_eq!(ds.read_ingest_episode(0).unwrap(), a2);
    // A missing part is named.
    let ghost = SourceInfo {
        path: "ghost".into(),
        sha256: config_hash("ghost"),
        size_bytes: 1,
    };
    opts.parts = PartSelection::Only(vec![PartKey::of(&ghost, &prov).unwrap()]);
    assert!(matches!(
        finalize(&out, &cache, &opts),
        Err(DatasetError::MissingPart { .. })
    ));
    // No parts of another config.
    let other = FinalizeOptions::new(provenance("nothing"), RATE_HZ);
    assert!(matches!(
        finalize(&out, &cache, &other),
        Err(DatasetError::NoParts { .. })
    ));

    // Frames that do not fit the shape name the frame.
    let frame_err = |f: &dyn Fn(&mut Vec<FrameRecord>)| {
        let mut frames = a.frames.clone();
        f(&mut frames);
        match ingest_batch(&shape, RATE_HZ, &frames) {
            Err(DatasetError::Frame { frame, .. }) => frame,
            other => panic!("expected a frame error, got {other:?}"),
        }
    };
    assert_eq!(
        frame_err(&|v| {
            v[2].points.pop();
        }),
        2
    );
    assert_eq!(frame_err(&|v| v[3].colors = None), 3);
    assert_eq!(
        frame_err(&|v| {
            v[1].colors.as_mut().unwrap().push([0, 0, 0]);
        }),
        1
    );
    assert_eq!(
        frame_err(&|v| {
            v[4].action.pop();
        }),
        4
    );
    assert_eq!(frame_err(&|v| v[5].tick = v[4].tick), 5);
    assert!(ingest_batch(&shape, 0.0, &a.frames).is_err());
    assert!(ingest_batch(&shape, f64::NAN, &a.frames).is_err());
    // An empty episode is not a part.
    let empty = EpisodeRecord {
        frames: vec![],
        ..a.clone()
    };
    assert!(write_ingest_part(&cache, &provenance("empty"), &shape, RATE_HZ, &empty).is_err());
    cleanup(&out);
}

/// Writes two datasets for `tests/python/check_dataset.py` to `$CANOPY_KEEP_DATASET/{colors,plain}`
/// (kept), or to a temporary directory (removed); checks them either way. `colors` spans
/// several data files and several episodes files (a 6000-byte file limit: two episode rows a
/// file), so the Python readers are checked on a split episodes table too.
#[test]
fn keep_datasets_for_python_checks() {
    let keep = std::env::var_os("CANOPY_KEEP_DATASET").map(PathBuf::from);
    let root = keep.clone().unwrap_or_else(|| scratch("keep"));
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let cases = [
        (
            "colors",
            IngestShape {
                n_points: 256,
                colors: true,
                action: ActionKind::Absolute,
            },
            Some(6000u64),
        ),
        (
            "plain",
            IngestShape {
                n_points: 128,
                colors: false,
                action: ActionKind::Relative,
            },
            None,
        ),
    ];
    for (name, shape, limit) in cases {
        let out = root.join(name);
        let _ = std::fs::remove_dir_all(&out);
        let _ = std::fs::remove_dir_all(out.with_file_name(format!("{name}.cache")));
        let prov = provenance(name);
        let eps: Vec<_> = (0..6)
            .map(|i| {
                episode(
                    &mut rng,
                    &shape,
                    60 + 10 * i,
                    &format!("bags/{name}_{i:02}"),
                    ["pick", "place"][i % 2],
                )
            })
            .collect();
        let mut opts = FinalizeOptions::new(prov.clone(), RATE_HZ);
        opts.file_size_limit_bytes = limit;
        build_with(&out, &shape, &eps, opts);
        let ds = Dataset::open(&out).unwrap();
        assert_eq!(ds.info().total_episodes, 6);
        let frames = eps.iter().map(|e| e.frames.len() as u64).sum::<u64>();
        assert_eq!(ds.info().total_frames, frames);
        if limit.is_some() {
            assert_eq!(ds.data_files().unwrap().len(), 6);
            assert_eq!(ds.episodes_files().len(), 3);
        }
        assert_only_dataset_files(&out, frames);
    }
    if keep.is_none() {
        cleanup(&root);
    }
}

/// Every Parquet file under the dataset directory is in `data/` or `meta/`, nothing else is
/// there at all (the parts live in the cache), and the data files hold exactly `frames` rows:
/// a query over `DATASET/data/**/*.parquet` counts the frames once.
pub(crate) fn assert_only_dataset_files(out: &Path, frames: u64) {
    let files = tree(out);
    for f in &files {
        assert!(
            f.starts_with("data/") || f.starts_with("meta/"),
            "{}: {f} is neither data nor meta",
            out.display()
        );
    }
    let rows: u64 = files
        .iter()
        .filter(|f| f.starts_with("data/"))
        .map(|f| {
            let (meta, _) = canopy::dataset::pq::read_metadata(&out.join(f)).unwrap();
            meta.file_metadata().num_rows() as u64
        })
        .sum();
    assert_eq!(rows, frames, "rows under {}/data", out.display());
}

/// numpy's `np.quantile(x, q)` (`linear`) written out plainly: h = (n - 1) q, then
/// x[floor h] + (h - floor h) (x[floor h + 1] - x[floor h]).
fn numpy_quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let h = (v.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

/// Quantiles per episode (the episodes table) against a plain numpy-style computation, and
/// `stats.json`'s quantiles as LeRobot aggregates them: the minimum over episodes for q01 q10
/// q50, the maximum for q90 q99.
#[test]
fn quantiles_per_episode_and_their_dataset_envelope() {
    let out = scratch("quantiles");
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let shape = IngestShape {
        n_points: 32,
        colors: true,
        action: ActionKind::Absolute,
    };
    let prov = provenance("quantiles");
    let eps: Vec<_> = (0..4)
        .map(|i| episode(&mut rng, &shape, 9 + 13 * i, &format!("q/{i}"), "t"))
        .collect();
    let mut opts = FinalizeOptions::new(prov, RATE_HZ);
    // Two episodes files, so the rows are read back across files.
    opts.file_size_limit_bytes = Some(6000);
    build_with(&out, &shape, &eps, opts);
    let ds = Dataset::open(&out).unwrap();
    assert!(ds.episodes_files().len() >= 2, "{:?}", ds.episodes_files());
    let stats = ds.stats_json().unwrap();
    let qs = [
        ("q01", 0.01),
        ("q10", 0.10),
        ("q50", 0.50),
        ("q90", 0.90),
        ("q99", 0.99),
    ];
    // One column's per-episode rows (state 8 dims, points 3, colors 3, timestamp 1).
    type Getter = fn(&FrameRecord) -> Vec<Vec<f64>>;
    let columns: [(&str, Getter); 4] = [
        ("observation.state", |f| {
            vec![f.state.iter().map(|x| f64::from(*x)).collect()]
        }),
        ("observation.points", |f| {
            f.points
                .iter()
                .map(|p| p.iter().map(|x| f64::from(*x)).collect())
                .collect()
        }),
        ("observation.colors", |f| {
            f.colors
                .as_ref()
                .unwrap()
                .iter()
                .map(|c| c.iter().map(|x| f64::from(*x)).collect())
                .collect()
        }),
        ("timestamp", |f| {
            vec![vec![f64::from((f.tick as f64 / RATE_HZ) as f32)]]
        }),
    ];
    let mut rows = Vec::new();
    for f in ds.episodes_files() {
        rows.push(canopy::dataset::pq::read_batch(f, None).unwrap());
    }
    let table = arrow::compute::concat_batches(&rows[0].schema(), &rows).unwrap();
    use arrow::array::AsArray;
    let cell = |col: &str, row: usize| -> Vec<f64> {
        table
            .column_by_name(col)
            .unwrap_or_else(|| panic!("{col}"))
            .as_list::<i32>()
            .value(row)
            .as_primitive::<arrow::datatypes::Float64Type>()
            .values()
            .to_vec()
    };
    let sorted = sorted_by_path(&eps);
    let mut checked = 0;
    for (name, get) in columns {
        let dims = get(&sorted[0].frames[0])[0].len();
        let mut envelope: Vec<Vec<f64>> = Vec::new();
        for (e, ep) in sorted.iter().enumerate() {
            let values: Vec<Vec<f64>> = ep.frames.iter().flat_map(get).collect();
            let want: Vec<Vec<f64>> = qs
                .iter()
                .map(|(_, q)| {
                    (0..dims)
                        .map(|d| {
                            let v: Vec<f64> = values.iter().map(|r| r[d]).collect();
                            numpy_quantile(&v, *q)
                        })
                        .collect()
                })
                .collect();
            for ((key, _), w) in qs.iter().zip(&want) {
                let got = cell(&format!("stats/{name}/{key}"), e);
                for d in 0..dims {
                    let tol = 1e-12 * w[d].abs().max(1.0);
                    assert!(
                        (got[d] - w[d]).abs() <= tol,
                        "episode {e} {name} {key}[{d}]: {} vs {}",
                        got[d],
                        w[d]
                    );
                    checked += 1;
                }
            }
            if envelope.is_empty() {
                envelope = want;
            } else {
                for (k, w) in want.iter().enumerate() {
                    for d in 0..dims {
                        envelope[k][d] = if k < 3 {
                            envelope[k][d].min(w[d])
                        } else {
                            envelope[k][d].max(w[d])
                        };
                    }
                }
            }
        }
        for (k, (key, _)) in qs.iter().enumerate() {
            let got: Vec<f64> = stats[name][key]
                .as_array()
                .unwrap_or_else(|| panic!("stats.json {name}.{key}"))
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            for d in 0..dims {
                assert!(
                    (got[d] - envelope[k][d]).abs() <= 1e-12 * envelope[k][d].abs().max(1.0),
                    "stats.json {name}.{key}[{d}]"
                );
            }
        }
    }
    assert_eq!(checked, 4 * 5 * (8 + 3 + 3 + 1));
    cleanup(&out);
}

/// A dataset spanning several data files and several episodes files (a small canopy file
/// limit, as LeRobot splits both by `data_files_size_in_mb`): the reader sees every episode
/// and frame, each episodes row names the file it is in, and rows fill files as the plan of
/// their estimated sizes says (a file's Parquet footer, ~40 kB for ~250 stats columns, is not
/// in the estimate: it matters only at limits far below LeRobot's 100 MB).
#[test]
fn several_data_and_episodes_files_read_back_whole() {
    let out = scratch("split");
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let shape = IngestShape {
        n_points: 48,
        colors: false,
        action: ActionKind::Relative,
    };
    let prov = provenance("split");
    let eps: Vec<_> = (0..9)
        .map(|i| episode(&mut rng, &shape, 3 + i % 4, &format!("split/{i:02}"), "t"))
        .collect();
    // About two episodes rows (2 kB each before compression) per file.
    let limit = 5_000u64;
    let mut opts = FinalizeOptions::new(prov, RATE_HZ);
    opts.file_size_limit_bytes = Some(limit);
    opts.chunks_size = 2;
    let opts = build_with(&out, &shape, &eps, opts);
    let cache = cache_of(&out);
    let summary = finalize(&out, &cache, &opts).unwrap();
    let ds = Dataset::open(&out).unwrap();
    // info.json keeps LeRobot's MiB key; the byte limit is canopy's own.
    assert_eq!(ds.info().data_files_size_in_mb, 100);
    let data = ds.data_files().unwrap();
    assert!(data.len() >= 2, "{data:?}");
    assert!(
        summary.episodes_files.len() >= 3,
        "{:?}",
        summary.episodes_files
    );
    // Files on disk are exactly the summary's, numbered in chunks of 2.
    let listed: Vec<PathBuf> = ds
        .episodes_files()
        .iter()
        .map(|p| p.strip_prefix(&out).unwrap().to_path_buf())
        .collect();
    assert_eq!(listed, summary.episodes_files);
    let on_disk: Vec<String> = tree(&out.join("meta/episodes"));
    let want: Vec<String> = (0..summary.episodes_files.len() as u64)
        .map(|i| format!("chunk-{:03}/file-{:03}.parquet", i / 2, i % 2))
        .collect();
    assert_eq!(on_disk, want);
    // Rows go to files as plan_files puts rows of their estimated sizes.
    let row_bytes: Vec<u64> = ds
        .episodes()
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let b = ds.read_episode(i).unwrap();
            let st = canopy::dataset::DatasetStats::of_batch(&b, "test").unwrap();
            canopy::dataset::tables::episode_row_bytes(e, &st)
        })
        .collect();
    assert!(row_bytes.iter().all(|b| *b * 2 <= limit && *b * 3 > limit));
    let plan = plan_files(&row_bytes, limit, 2).unwrap();
    let mut planned: Vec<FileId> = plan.clone();
    planned.dedup();
    assert_eq!(planned.len(), summary.episodes_files.len());
    // Each file's rows name it.
    let mut rows_seen = 0;
    for (i, f) in ds.episodes_files().iter().enumerate() {
        let b = canopy::dataset::pq::read_batch(f, None).unwrap();
        let ints = |c: &str| -> Vec<i64> {
            b.column_by_name(c)
                .unwrap()
                .as_any()
                .downcast_ref::<arrow::array::Int64Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        let n = b.num_rows();
        assert_eq!(ints("meta/episodes/chunk_index"), vec![i as i64 / 2; n]);
        assert_eq!(ints("meta/episodes/file_index"), vec![i as i64 % 2; n]);
        assert_eq!(n, plan.iter().filter(|p| **p == planned[i]).count());
        rows_seen += n;
    }
    assert_eq!(rows_seen, 9);
    // Every episode and frame reads back.
    assert_eq!(ds.episodes().len(), 9);
    for (i, e) in sorted_by_path(&eps).iter().enumerate() {
        assert_eq!(&ds.read_ingest_episode(i).unwrap(), e, "episode {i}");
    }
    let frames: u64 = eps.iter().map(|e| e.frames.len() as u64).sum();
    assert_eq!(ds.info().total_frames, frames);
    assert_only_dataset_files(&out, frames);

    // A row that names another file is an error naming it, not a silent mix-up.
    let second = ds.episodes_files()[1].clone();
    std::fs::rename(&second, second.with_file_name("file-007.parquet")).unwrap();
    match Dataset::open(&out) {
        Err(DatasetError::Column { reason, .. }) => {
            assert!(reason.contains("is in chunk 0 file 7"), "{reason}")
        }
        other => panic!("expected a column error, got {other:?}"),
    }
    cleanup(&out);
}

/// A dataset written before the cache moved out kept its parts in `DATASET/.parts`: the next
/// `Cache::open` moves them into `DATASET.cache/parts` by rename (same inodes), removes the old
/// layout's scratch directories, and finalize finds every part there.
#[test]
fn old_parts_folder_moves_into_the_cache() {
    use std::os::unix::fs::MetadataExt;
    let out = scratch("legacy");
    let mut rng = ChaCha8Rng::seed_from_u64(43);
    let shape = IngestShape {
        n_points: 16,
        colors: false,
        action: ActionKind::Absolute,
    };
    let prov = provenance("legacy");
    let eps: Vec<_> = (0..3)
        .map(|i| episode(&mut rng, &shape, 5, &format!("l/{i}"), "t"))
        .collect();
    build(&out, &prov, &shape, &eps, 100, 1000);
    let cache_dir = out.with_file_name("ds.cache");
    let key = |e: &EpisodeRecord| PartKey::of(&e.source, &prov).unwrap().file_name();
    // The old layout: parts inside the dataset, no cache, scratch folders of a crashed finalize.
    std::fs::rename(cache_dir.join(PARTS_DIR), out.join(LEGACY_PARTS_DIR)).unwrap();
    std::fs::remove_dir_all(&cache_dir).unwrap();
    std::fs::create_dir_all(out.join(".finalize.tmp/data")).unwrap();
    std::fs::write(out.join(".finalize.tmp/data/x.parquet"), b"junk").unwrap();
    let inode = |p: &Path| std::fs::metadata(p).unwrap().ino();
    let before: Vec<u64> = eps
        .iter()
        .map(|e| inode(&out.join(LEGACY_PARTS_DIR).join(key(e))))
        .collect();

    let cache = cache_of(&out);
    assert_eq!(cache.root(), cache_dir);
    let after: Vec<u64> = eps
        .iter()
        .map(|e| inode(&cache.parts_dir().join(key(e))))
        .collect();
    assert_eq!(before, after, "moved by rename, not copied");
    assert!(!out.join(LEGACY_PARTS_DIR).exists());
    assert!(!out.join(".finalize.tmp").exists());
    let frames: u64 = eps.iter().map(|e| e.frames.len() as u64).sum();
    assert_only_dataset_files(&out, frames);
    let summary = finalize(&out, &cache, &FinalizeOptions::new(prov.clone(), RATE_HZ)).unwrap();
    assert_eq!(summary.episodes, 3);

    // Parts in both places (an old tool wrote one more): merged per part, the old folder goes.
    let extra = episode(&mut rng, &shape, 4, "l/9", "t");
    let moved = cache.parts_dir().join(key(&eps[0]));
    std::fs::create_dir_all(out.join(LEGACY_PARTS_DIR)).unwrap();
    let staging = Cache::open(&out.with_file_name("other"), None).unwrap();
    let written = write_ingest_part(&staging, &prov, &shape, RATE_HZ, &extra).unwrap();
    std::fs::rename(&written, out.join(LEGACY_PARTS_DIR).join(key(&extra))).unwrap();
    std::fs::copy(&moved, out.join(LEGACY_PARTS_DIR).join(key(&eps[0]))).unwrap();
    let extra_inode = inode(&out.join(LEGACY_PARTS_DIR).join(key(&extra)));
    let cache = cache_of(&out);
    assert_eq!(inode(&cache.parts_dir().join(key(&extra))), extra_inode);
    assert_eq!(inode(&moved), after[0], "the cache's own copy stays");
    assert!(!out.join(LEGACY_PARTS_DIR).exists());
    assert_eq!(
        finalize(&out, &cache, &FinalizeOptions::new(prov, RATE_HZ))
            .unwrap()
            .episodes,
        4
    );

    // A cache inside the dataset (or the dataset inside its cache) is refused.
    for bad in [
        out.join("cache"),
        out.clone(),
        out.parent().unwrap().to_path_buf(),
    ] {
        match Cache::open(&out, Some(&bad)) {
            Err(DatasetError::Option { key, .. }) => assert_eq!(key, "cache_dir"),
            other => panic!("{bad:?}: expected a cache_dir error, got {other:?}"),
        }
    }
    cleanup(&out);
}

/// The stages end to end on the sample bags: the dataset holds its rows once (the parts are in
/// `OUT.cache`), an old `.parts` folder is adopted on the next run (every bag still skipped),
/// and `prune` drops the part of a bag no longer in the inputs and a part of an old config
/// while keeping the current ones; a re-run after it still skips. The canon stage likewise.
#[test]
fn stage_runs_keep_parts_in_the_cache_and_prune_them() {
    use crate::support::{repo, temp_dir};
    use canopy::canon::stage::{CanonOptions, canonicalize_dataset};
    use canopy::ingest::{BagStatus, IngestOptions, NoProgress, discover_inputs, run_ingest};
    let root = temp_dir("dataset", "stage-cache");
    let mut pipeline = canopy::config::Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    pipeline.ingest.color_topic = None;
    let bags = discover_inputs(&[repo("data_samples/bags")]).unwrap();
    assert_eq!(bags.len(), 4);
    let clouds = root.join("clouds");
    let cache_dir = root.join("clouds.cache");
    let opts = IngestOptions {
        jobs: 2,
        ..IngestOptions::default()
    };
    let first = run_ingest(&bags, &pipeline, &clouds, &opts, &NoProgress).unwrap();
    assert_eq!((first.failed(), first.episodes), (0, 4));
    assert_eq!(first.cache_dir, cache_dir);
    assert_only_dataset_files(&clouds, first.frames);
    let parts = || -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(cache_dir.join(PARTS_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(parts().len(), 4);

    // The old layout, then a re-run: adopted, and every bag is still unchanged.
    std::fs::rename(cache_dir.join(PARTS_DIR), clouds.join(LEGACY_PARTS_DIR)).unwrap();
    std::fs::remove_dir_all(&cache_dir).unwrap();
    let again = run_ingest(&bags, &pipeline, &clouds, &opts, &NoProgress).unwrap();
    assert!(
        again
            .outcomes
            .iter()
            .all(|o| matches!(o.status, BagStatus::Skipped)),
        "{:?}",
        again.outcomes
    );
    assert!(!clouds.join(LEGACY_PARTS_DIR).exists());
    assert_eq!(parts().len(), 4);

    // The canonical dataset of all four episodes.
    let canonical = root.join("canonical");
    let canon = |prune: bool| {
        canonicalize_dataset(
            &clouds,
            &canonical,
            &pipeline.canon,
            &pipeline.resolved_toml().unwrap(),
            &CanonOptions {
                prune,
                ..CanonOptions::default()
            },
            &mut |_| {},
        )
        .unwrap()
    };
    let c1 = canon(false);
    assert_eq!((c1.computed, c1.skipped), (4, 0));
    assert_eq!(c1.cache_dir, root.join("canonical.cache"));
    assert_only_dataset_files(&canonical, c1.frames);

    // A part of an old ingest config (same bag, other config hash) and a bag dropped from the
    // inputs: prune removes both parts and keeps the three current ones.
    let current = parts();
    let old_config = format!("{}-{}.parquet", &current[0][..16], "0123456789abcdef");
    std::fs::copy(
        cache_dir.join(PARTS_DIR).join(&current[0]),
        cache_dir.join(PARTS_DIR).join(&old_config),
    )
    .unwrap();
    std::fs::write(
        cache_dir.join(PARTS_DIR).join(".x.parquet.1-0.tmp"),
        b"half",
    )
    .unwrap();
    let kept_bags = &bags[..3];
    let pruning = IngestOptions {
        prune: true,
        ..opts.clone()
    };
    let p = run_ingest(kept_bags, &pipeline, &clouds, &pruning, &NoProgress).unwrap();
    let pruned = p.pruned.unwrap();
    assert_eq!(
        (pruned.removed, pruned.kept, pruned.removed_temp),
        (2, 3, 1)
    );
    assert_eq!(p.episodes, 3);
    let left = parts();
    assert_eq!(left.len(), 3);
    assert!(!left.contains(&old_config));
    let dropped = SourceInfo::from_path(&bags[3]).unwrap();
    assert!(left.iter().all(|n| !n.starts_with(&dropped.sha256[..16])));
    // Current parts are still used: a re-run skips all three.
    let again = run_ingest(kept_bags, &pipeline, &clouds, &pruning, &NoProgress).unwrap();
    assert!(
        again
            .outcomes
            .iter()
            .all(|o| matches!(o.status, BagStatus::Skipped))
    );
    assert_eq!(again.pruned.unwrap().removed, 0);
    // prune with a shard would drop the other shards' parts: refused.
    let sharded = IngestOptions {
        shard: Some((0, 2)),
        ..pruning.clone()
    };
    assert!(run_ingest(kept_bags, &pipeline, &clouds, &sharded, &NoProgress).is_err());

    // Canon: the dropped episode's part goes, the three others are reused.
    let c2 = canon(true);
    assert_eq!((c2.computed, c2.skipped, c2.episodes), (0, 3, 3));
    let cp = c2.pruned.unwrap();
    assert_eq!((cp.removed, cp.kept), (1, 3));
    assert_only_dataset_files(&canonical, c2.frames);
    std::fs::remove_dir_all(&root).unwrap();
}
