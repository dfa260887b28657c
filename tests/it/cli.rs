//! The command line's library side (`canopy::cli`): the typed stages, where each writes, and
//! `canopy run`'s stage runs with the reports the binaries print.

use std::path::PathBuf;

use crate::support::{repo, temp_dir};
use canopy::canon::stage::read_canon_meta;
use canopy::cli::ingest::parse_shard;
use canopy::cli::stages::run_stage;
use canopy::cli::{CliError, Outcome, Stage};
use canopy::config::Pipeline;
use canopy::dataset::Dataset;

fn sample() -> Pipeline {
    Pipeline::load(&repo("pipelines/sample.toml")).unwrap()
}

#[test]
fn stages_in_order_and_their_directories() {
    let mut p = sample();
    p.run.output_dir = PathBuf::from("/data/out");
    let got: Vec<(String, PathBuf)> = Stage::ORDER
        .iter()
        .map(|s| (s.to_string(), s.dir(&p)))
        .collect();
    let want: Vec<(String, PathBuf)> = [
        ("ingest", "/data/out/clouds"),
        ("canon", "/data/out/canonical"),
        ("train", "/data/out/train"),
        ("eval", "/data/out/eval"),
    ]
    .iter()
    .map(|(s, d)| (s.to_string(), PathBuf::from(d)))
    .collect();
    assert_eq!(got, want);
    // Eval is built: without a trained run it says which run is missing.
    match run_stage(Stage::Eval, &p, true) {
        Err(CliError::Train(e)) => assert!(e.to_string().contains("/data/out/train"), "{e}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn shard_is_i_of_n_with_i_below_n() {
    assert_eq!(parse_shard("0/8").unwrap(), (0, 8));
    assert_eq!(parse_shard("3 / 4").unwrap(), (3, 4));
    for bad in ["8/8", "1/0", "x/2", "3", "-1/2", "1/2/3"] {
        match parse_shard(bad) {
            Err(CliError::Usage(m)) => assert!(m.contains(bad), "{m}"),
            other => panic!("{bad}: {other:?}"),
        }
    }
}

/// Ingest then canon as `canopy run` runs them, on two real sample bags and a broken one, twice:
/// the reports count what was converted, skipped and failed, with the datasets' own numbers.
#[test]
fn run_stage_reports_what_it_did() {
    let root = temp_dir("cli", "run");
    let broken = root.join("broken.mcap");
    std::fs::write(&broken, b"not an mcap file").unwrap();
    let mut p = sample();
    p.ingest.color_topic = None;
    p.run.inputs = vec![
        repo("data_samples/bags/episode_000"),
        repo("data_samples/bags/episode_001.mcap"),
        broken,
    ];
    p.run.output_dir = root.join("out");
    let (clouds, canonical) = (Stage::Ingest.dir(&p), Stage::Canon.dir(&p));
    let done = |stage: Stage| {
        let Outcome { report, complete } = run_stage(stage, &p, true).unwrap();
        (report, complete)
    };

    for (converted, unchanged) in [(2, 0), (0, 2)] {
        let (report, complete) = done(Stage::Ingest);
        assert!(!complete, "a bag failed");
        let frames = Dataset::open(&clouds).unwrap().info().total_frames;
        assert!(frames >= 60, "{frames}");
        let lines: Vec<&str> = report.lines().collect();
        let head = format!(
            "ingest: 3 bags ({converted} converted, {unchanged} unchanged, 1 failed) -> {}: 2 \
             episodes, {frames} frames, 1 data files, ",
            clouds.display()
        );
        assert!(lines[0].starts_with(&head), "{report}");
        let last = lines.last().copied().unwrap_or_default();
        assert!(
            last.starts_with("ingest: FAILED ") && last.contains("broken.mcap"),
            "{report}"
        );
        assert!(report.ends_with('\n'));

        let (report, complete) = done(Stage::Canon);
        assert!(complete);
        let meta = read_canon_meta(&canonical).unwrap();
        assert_eq!(meta.frames, frames);
        assert_eq!(
            report,
            format!(
                "canon: 2 episodes ({converted} computed, {unchanged} unchanged), {frames} frames, \
                 estimator pca (so3), {} degenerate frames flagged -> {}\n",
                meta.degenerate_frames,
                canonical.display()
            )
        );
    }
    std::fs::remove_dir_all(&root).unwrap();
}
