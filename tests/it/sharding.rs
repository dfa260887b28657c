//! Scale-out (issue 12 item 4): `--shard i/n` balanced by bag size, inputs named relative to an
//! input root, and `--join` finalizing from the parts and manifests alone. For every n the
//! shards, run one after another into one cache on a copy of the bags at another path (another
//! "machine"), then the join (with the bags moved away), give the single-machine run's `data/`
//! and `meta/` byte for byte; the same for canon.

use std::path::{Path, PathBuf};

use canopy::canon::stage::{CanonMode, CanonOptions, canonicalize_dataset};
use canopy::config::Pipeline;
use canopy::dataset::Cache;
use canopy::dataset::lock::lock_join;
use canopy::dataset::shards::{manifest_dir, read_complete_run};
use canopy::ingest::{
    IngestOptions, NoProgress, discover_inputs, ingest_provenance, input_name, join_ingest,
    run_ingest,
};

use crate::support::{copy_dir, repo, temp_dir, tree};

fn pipeline() -> Pipeline {
    Pipeline::load(&repo("pipelines/sample.toml")).unwrap()
}

fn options(root: &Path, shard: Option<(usize, usize)>) -> IngestOptions {
    IngestOptions {
        jobs: 2,
        shard,
        input_root: Some(root.to_path_buf()),
        ..IngestOptions::default()
    }
}

/// The unsharded run over the repository's sample bags, named relative to their folder.
fn reference(dir: &Path) -> PathBuf {
    let root = repo("data_samples/bags");
    let bags = discover_inputs(std::slice::from_ref(&root)).unwrap();
    assert_eq!(bags.len(), 4);
    let out = dir.join("reference");
    let s = run_ingest(&bags, &pipeline(), &out, &options(&root, None), &NoProgress).unwrap();
    assert_eq!((s.failed(), s.episodes), (0, 4), "{:?}", s.outcomes);
    out
}

#[test]
fn ingest_shards_then_join_equal_one_unsharded_run_for_every_n() {
    let dir = temp_dir("sharding", "ingest");
    let want = tree(&reference(&dir));
    // Provenance names the inputs relative to the root: the same on every machine.
    let canopy_json = String::from_utf8(want[Path::new("meta/canopy.json")].clone()).unwrap();
    for name in [
        "episode_000",
        "episode_001.mcap",
        "episode_002",
        "episode_003.mcap",
    ] {
        assert!(
            canopy_json.contains(&format!("\"path\": \"{name}\"")),
            "{canopy_json}"
        );
    }
    assert!(!canopy_json.contains("data_samples"), "{canopy_json}");

    // "Another machine": the same bags at another path.
    let root = dir.join("elsewhere/bags");
    copy_dir(&repo("data_samples/bags"), &root);
    let gone = dir.join("bags-moved-away");
    let pipeline = pipeline();
    let prov = ingest_provenance(&pipeline).unwrap();
    for n in 1..=4usize {
        let out = dir.join(format!("sharded-{n}"));
        let bags = discover_inputs(std::slice::from_ref(&root)).unwrap();
        let mut converted = 0;
        for i in 0..n {
            let s = run_ingest(
                &bags,
                &pipeline,
                &out,
                &options(&root, Some((i, n))),
                &NoProgress,
            )
            .unwrap();
            assert_eq!(s.failed(), 0, "{:?}", s.outcomes);
            // A shard only converts (its parts are disjoint from the others': each bag once).
            assert_eq!(s.episodes, 0);
            // Balanced: the 4 bags are all 2.8-2.9 MB, so shards differ by at most one bag.
            let (lo, hi) = (4 / n, 4_usize.div_ceil(n));
            assert!(
                (lo..=hi).contains(&s.outcomes.len()),
                "n={n} shard {i}: {}",
                s.outcomes.len()
            );
            converted += s.outcomes.len();
        }
        assert_eq!(converted, 4, "n={n}");
        assert!(
            !out.join("meta/info.json").exists(),
            "a shard must not finalize"
        );

        // The join never touches the bags: they are not there.
        std::fs::rename(&root, &gone).unwrap();
        let j = join_ingest(&pipeline, &out, None, false).unwrap();
        std::fs::rename(&gone, &root).unwrap();
        assert_eq!((j.shards, j.episodes, j.failed.len()), (n, 4, 0));
        let got = tree(&out);
        assert_eq!(
            got.keys().collect::<Vec<_>>(),
            want.keys().collect::<Vec<_>>(),
            "n={n}"
        );
        for (k, v) in &want {
            assert!(got[k] == *v, "n={n}: {} differs", k.display());
        }
        let cache = Cache::open(&out, None).unwrap();
        let manifests = read_complete_run(&cache, "ingest", &prov.config_hash()).unwrap();
        assert_eq!(manifests.len(), n);
    }
}

#[test]
fn join_refuses_a_missing_shard_a_stale_plan_and_a_held_lock() {
    let dir = temp_dir("sharding", "join");
    let root = repo("data_samples/bags");
    let pipeline = pipeline();
    let prov = ingest_provenance(&pipeline).unwrap();
    let out = dir.join("clouds");
    // One bag only: quick.
    let bags = discover_inputs(&[root.join("episode_001.mcap")]).unwrap();
    let run = |shard| {
        let s = run_ingest(
            &bags,
            &pipeline,
            &out,
            &options(&root, Some(shard)),
            &NoProgress,
        );
        assert_eq!(s.unwrap().failed(), 0);
    };
    run((1, 2));
    let err = join_ingest(&pipeline, &out, None, false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("shards 0 of 2 have not finished"), "{err}");

    // A run with another n replaces the manifests of the old plan.
    run((0, 1));
    let cache = Cache::open(&out, None).unwrap();
    let mdir = manifest_dir(&cache, "ingest", &prov.config_hash()).unwrap();
    let names: Vec<String> = std::fs::read_dir(&mdir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["shard-0-of-1.json"]);

    // A second join while one holds the lock is refused, naming the lock and its holder.
    let held = lock_join(&cache).unwrap();
    let err = join_ingest(&pipeline, &out, None, false)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("join.lock") && err.contains("held by another join") && err.contains("pid"),
        "{err}"
    );
    assert!(!out.join("meta/info.json").exists());
    drop(held);
    let j = join_ingest(&pipeline, &out, None, false).unwrap();
    assert_eq!(j.episodes, 1);
}

#[test]
fn canon_shards_then_join_equal_one_unsharded_run() {
    let dir = temp_dir("sharding", "canon");
    let clouds = reference(&dir);
    let pipeline = pipeline();
    let text = pipeline.resolved_toml().unwrap();
    let canon = |out: &Path, mode| {
        let opts = CanonOptions {
            mode,
            threads: 2,
            ..CanonOptions::default()
        };
        canonicalize_dataset(&clouds, out, &pipeline.canon, &text, &opts, &mut |_| {}).unwrap()
    };
    let want_dir = dir.join("canonical");
    canon(&want_dir, CanonMode::All);
    let want = tree(&want_dir);
    for n in 1..=4usize {
        let out = dir.join(format!("canonical-{n}"));
        let mut computed = 0;
        for index in 0..n {
            let s = canon(&out, CanonMode::Shard { index, n });
            assert_eq!(s.skipped, 0);
            computed += s.computed;
        }
        assert_eq!(computed, 4, "n={n}");
        assert!(!out.join("meta/info.json").exists());
        let j = canon(&out, CanonMode::Join);
        assert_eq!((j.computed, j.skipped, j.episodes), (0, 4, 4));
        assert!(
            tree(&out) == want,
            "n={n}: the joined canonical dataset differs"
        );
    }
    // A join with a part missing computes nothing: it is an error.
    let out = dir.join("canonical-partial");
    canon(&out, CanonMode::Shard { index: 0, n: 2 });
    let opts = CanonOptions {
        mode: CanonMode::Join,
        ..CanonOptions::default()
    };
    let err = canonicalize_dataset(&clouds, &out, &pipeline.canon, &text, &opts, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("part missing"), "{err}");
}

#[test]
fn inputs_are_named_relative_to_the_root_or_refused() {
    let root = Path::new("/data/bags");
    let name = |p: &str| input_name(Path::new(p), Some(root)).map_err(|e| e.to_string());
    assert_eq!(
        name("/data/bags/lab1/episode_000").unwrap(),
        "lab1/episode_000"
    );
    assert_eq!(name("/data/bags/./x.mcap").unwrap(), "x.mcap");
    for outside in ["/data/other/x.mcap", "/data/bags", "/data/bags/../x.mcap"] {
        let err = name(outside).unwrap_err();
        assert!(
            err.contains(outside) && err.contains("not inside the input root /data/bags"),
            "{err}"
        );
    }
    // Without a root: as given.
    assert_eq!(input_name(Path::new("a/b.mcap"), None).unwrap(), "a/b.mcap");
}
