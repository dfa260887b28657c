//! Crash points, not lucky kills (issue 12 item 2): the stage binaries are stopped at every
//! occurrence of every crash point (`CANOPY_FAULT=after:<point>:<n>`, `canopy::dataset::fault`)
//! and by seeded random SIGKILLs. After each stop the output is a complete dataset (the old
//! one or the new one, byte for byte) or has no `meta/info.json`; a re-run without the fault
//! gives an uninterrupted run's `data/` and `meta/` byte for byte and leaves no temporary file
//! behind (the killed process's are removed by pid).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use canopy::dataset::fault::{FAULT_ENV, FAULT_EXIT_CODE, POINTS};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::support::{Tree, copy_dir, repo, temp_dir, tree};

/// Random kills per stage.
const KILLS: usize = 20;

/// Every file whose name ends in `.tmp` or that is a leftover scratch folder, under `dir`.
fn leftovers(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd {
            let p = e.unwrap().path();
            if p.file_name().unwrap().to_string_lossy().ends_with(".tmp") {
                found.push(p.clone());
            }
            if p.is_dir() {
                stack.push(p);
            }
        }
    }
    found
}

/// One stage binary with its arguments, writing `case/out` (its cache `case/out.cache`).
struct Stage {
    bin: &'static str,
    /// Arguments after `-o OUT`.
    args: Vec<PathBuf>,
    /// Copied into each case before it runs (an earlier dataset and its cache), if any.
    template: Option<PathBuf>,
}

impl Stage {
    fn command(&self, case: &Path) -> Command {
        let mut c = Command::new(self.bin);
        c.arg("--pipeline")
            .arg(repo("pipelines/sample.toml"))
            .arg("-o")
            .arg(case.join("out"))
            .arg("--quiet")
            .args(&self.args)
            .env_remove(FAULT_ENV)
            // Private: the bag copies a kill leaves are this case's alone.
            .env("TMPDIR", case.join("tmp"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        c
    }

    /// A fresh case directory (the template copied in).
    fn prepare(&self, case: &Path) {
        let _ = std::fs::remove_dir_all(case);
        std::fs::create_dir_all(case.join("tmp")).unwrap();
        if let Some(t) = &self.template {
            copy_dir(t, case);
        }
    }

    fn run(&self, case: &Path, fault: Option<&str>) -> (ExitStatus, String) {
        let mut c = self.command(case);
        if let Some(f) = fault {
            c.env(FAULT_ENV, f);
        }
        let o = c.output().unwrap();
        (o.status, String::from_utf8_lossy(&o.stderr).into_owned())
    }

    /// An uninterrupted run's tree, and its wall time.
    fn reference(&self, case: &Path) -> (Tree, Duration) {
        self.prepare(case);
        let t = Instant::now();
        let (status, err) = self.run(case, None);
        let took = t.elapsed();
        assert!(status.success(), "{err}");
        let tree = tree(&case.join("out"));
        assert!(tree.contains_key(Path::new("meta/info.json")));
        (tree, took)
    }
}

/// What the stage left after a stop: nothing claiming to be a dataset, or a whole one.
fn check_stopped(case: &Path, old: Option<&Tree>, new: &Tree, what: &str) {
    let out = case.join("out");
    if !out.join("meta/info.json").exists() {
        return;
    }
    let t = tree(&out);
    assert!(
        &t == new || old == Some(&t),
        "{what}: info.json with a dataset that is neither the old nor the new one: {:?}",
        t.keys().collect::<Vec<_>>()
    );
}

/// A re-run after a stop restores the uninterrupted run's tree and leaves nothing behind.
fn check_rerun(stage: &Stage, case: &Path, new: &Tree, what: &str) {
    let (status, err) = stage.run(case, None);
    assert!(status.success(), "{what}: re-run failed: {err}");
    assert!(tree(&case.join("out")) == *new, "{what}: re-run differs");
    let left = leftovers(case);
    assert!(left.is_empty(), "{what}: left behind {left:?}");
    let mut cache: Vec<String> = std::fs::read_dir(case.join("out.cache"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    cache.sort();
    // `hashes`: ingest's input hash index (canon's inputs are datasets: it has none).
    cache.retain(|name| name != "hashes");
    assert_eq!(cache, vec!["parts".to_string()], "{what}");
    let tmp = std::fs::read_dir(case.join("tmp")).unwrap().count();
    assert_eq!(tmp, 0, "{what}: temp folder not cleaned");
}

/// Runs `stage` stopped at every occurrence of every crash point (two workers); returns
/// (points, stops).
fn every_crash_point(stage: &Stage, dir: &Path, old: Option<&Tree>, new: &Tree) -> (usize, usize) {
    let work: Vec<&str> = POINTS.to_vec();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let stops = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|s| {
        for w in 0..2 {
            let (work, next, stops) = (&work, &next, &stops);
            s.spawn(move || {
                let case = dir.join(format!("case-{w}"));
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(point) = work.get(i) else { break };
                    for n in 1.. {
                        let fault = format!("after:{point}:{n}");
                        stage.prepare(&case);
                        let (status, err) = stage.run(&case, Some(&fault));
                        if status.success() {
                            // Past the last occurrence: an uninterrupted run.
                            assert!(n > 1, "{} never passes {point}", stage.bin);
                            assert!(tree(&case.join("out")) == *new, "{fault}");
                            break;
                        }
                        assert_eq!(status.code(), Some(FAULT_EXIT_CODE), "{fault}: {err}");
                        stops.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        check_stopped(&case, old, new, &fault);
                        check_rerun(stage, &case, new, &fault);
                    }
                }
            });
        }
    });
    (POINTS.len(), stops.into_inner())
}

/// `KILLS` SIGKILLs after seeded random delays in [0, 1.2 x an uninterrupted run's time] (Unix).
fn random_kills(
    stage: &Stage,
    dir: &Path,
    old: Option<&Tree>,
    new: &Tree,
    took: Duration,
    seed: u64,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let case = dir.join("kill");
    let (mut killed, mut incomplete) = (0, 0);
    for k in 0..KILLS {
        let delay = took.mul_f64(rng.random_range(0.0..1.2));
        stage.prepare(&case);
        let mut child = stage.command(&case).spawn().unwrap();
        std::thread::sleep(delay);
        // Fails only once reaped; a run that ended before the delay is not killed.
        let _ = child.kill();
        let status = child.wait().unwrap();
        if std::os::unix::process::ExitStatusExt::signal(&status) == Some(9) {
            killed += 1;
        }
        if !case.join("out/meta/info.json").exists() {
            incomplete += 1;
        }
        let what = format!("kill {k} after {delay:?}");
        check_stopped(&case, old, new, &what);
        check_rerun(stage, &case, new, &what);
    }
    // Most delays fall inside the run.
    eprintln!(
        "{}: {killed} of {KILLS} kills landed, {incomplete} left no info.json",
        stage.bin
    );
    assert!(killed >= KILLS / 2, "{killed} of {KILLS} kills landed");
}

fn sample_bags() -> Vec<PathBuf> {
    vec![
        repo("data_samples/bags/episode_000"),
        repo("data_samples/bags/episode_001.mcap"),
    ]
}

/// Ingest of two bags (rosbag2 sqlite3 and MCAP) over the dataset of one of them: the old
/// dataset is swapped out, one part written, the new one finalized.
fn ingest_stage(dir: &Path) -> (Stage, Tree, Tree, Duration) {
    let bin = env!("CARGO_BIN_EXE_canopy-ingest");
    let first = Stage {
        bin,
        args: vec![
            repo("data_samples/bags/episode_001.mcap"),
            "--jobs=1".into(),
        ],
        template: None,
    };
    let template = dir.join("template");
    let (old, _) = first.reference(&template);
    std::fs::remove_dir_all(template.join("tmp")).unwrap();
    let mut args = sample_bags();
    args.push("--jobs=1".into());
    let stage = Stage {
        bin,
        args,
        template: Some(template),
    };
    let (new, took) = stage.reference(&dir.join("reference"));
    assert!(old != new);
    (stage, old, new, took)
}

/// Canon of a two-episode clouds dataset into an empty directory.
fn canon_stage(dir: &Path) -> (Stage, Tree, Duration) {
    let clouds = dir.join("clouds");
    crate::support::ingest(
        &sample_bags(),
        &canopy::config::Pipeline::load(&repo("pipelines/sample.toml")).unwrap(),
        &clouds,
    );
    let stage = Stage {
        bin: env!("CARGO_BIN_EXE_canopy-canon"),
        args: vec![clouds],
        template: None,
    };
    let (new, took) = stage.reference(&dir.join("reference"));
    assert!(new.contains_key(Path::new("meta/canon.json")));
    (stage, new, took)
}

#[test]
fn ingest_stopped_at_every_crash_point_restores_on_rerun() {
    let dir = temp_dir("crash", "ingest-points");
    let (stage, old, new, _) = ingest_stage(&dir);
    let (points, stops) = every_crash_point(&stage, &dir, Some(&old), &new);
    eprintln!("ingest: {points} crash points, {stops} stops");
    assert!(stops >= 25, "{stops}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn canon_stopped_at_every_crash_point_restores_on_rerun() {
    let dir = temp_dir("crash", "canon-points");
    let (stage, new, _) = canon_stage(&dir);
    let (points, stops) = every_crash_point(&stage, &dir, None, &new);
    eprintln!("canon: {points} crash points, {stops} stops");
    assert!(stops >= 25, "{stops}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn ingest_killed_at_random_restores_on_rerun() {
    let dir = temp_dir("crash", "ingest-kills");
    let (stage, old, new, took) = ingest_stage(&dir);
    random_kills(&stage, &dir, Some(&old), &new, took, 12);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn canon_killed_at_random_restores_on_rerun() {
    let dir = temp_dir("crash", "canon-kills");
    let (stage, new, took) = canon_stage(&dir);
    random_kills(&stage, &dir, None, &new, took, 13);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// What killed runs leave is removed by the next run on this host when their process is gone,
/// and only then: a live process's temporary part file and bag copy, and another host's, stay.
#[test]
fn leftovers_of_dead_processes_are_removed_by_the_next_run() {
    let dir = temp_dir("crash", "stale");
    let host = canopy::stale::host();
    let mut child = Command::new("true").spawn().unwrap();
    let dead = child.id();
    child.wait().unwrap();
    let live = std::process::id();
    let stage = Stage {
        bin: env!("CARGO_BIN_EXE_canopy-ingest"),
        args: vec![repo("data_samples/bags/episode_001.mcap")],
        template: None,
    };
    let case = dir.join("case");
    stage.prepare(&case);
    let parts = case.join("out.cache/parts");
    std::fs::create_dir_all(&parts).unwrap();
    let part = |owner: String| {
        parts.join(format!(
            ".0123456789abcdef-0123456789abcdef.parquet.{owner}-0.tmp"
        ))
    };
    let bag = |owner: String| case.join("tmp").join(format!("canopy-bag-{owner}-0"));
    let (stale_part, stale_bag) = (
        part(format!("{host}-{dead}")),
        bag(format!("{host}-{dead}")),
    );
    let kept = [
        part(format!("{host}-{live}")),
        part(format!("other{host}-{dead}")),
        bag(format!("{host}-{live}")),
        bag(format!("other-host-{dead}")),
    ];
    for p in kept.iter().chain([&stale_part, &stale_bag]) {
        if p.starts_with(&parts) {
            std::fs::write(p, b"half a part").unwrap();
        } else {
            std::fs::create_dir_all(p).unwrap();
            std::fs::write(p.join("episode_0.db3"), b"a bag copy").unwrap();
        }
    }
    let (status, err) = stage.run(&case, None);
    assert!(status.success(), "{err}");
    assert!(!stale_part.exists() && !stale_bag.exists());
    for p in &kept {
        assert!(p.exists(), "{}", p.display());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A misspelled crash point is refused, not ignored.
#[test]
fn a_misspelled_crash_point_is_an_error() {
    let dir = temp_dir("crash", "misspelled");
    let o = Command::new(env!("CARGO_BIN_EXE_canopy-ingest"))
        .arg("--pipeline")
        .arg(repo("pipelines/sample.toml"))
        .arg("-o")
        .arg(dir.join("out"))
        .arg("--quiet")
        .arg(repo("data_samples/bags/episode_001.mcap"))
        .env(FAULT_ENV, "after:file-sunced")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("CANOPY_FAULT=`after:file-sunced`: unknown point"),
        "{err}"
    );
    assert!(!dir.join("out/meta/info.json").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
