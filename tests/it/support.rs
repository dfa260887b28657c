//! Helpers shared by the test modules.

use std::path::{Path, PathBuf};

/// A path inside the repository (tests use only what the repository ships).
pub fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A fresh, empty scratch directory unique to this test process, area and name.
pub fn temp_dir(area: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("canopy-it-{area}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the ingest stage on `inputs` (bags or folders) into `out`; every bag must convert.
pub fn ingest(
    inputs: &[PathBuf],
    pipeline: &canopy::config::Pipeline,
    out: &Path,
) -> canopy::ingest::IngestSummary {
    use canopy::ingest::{IngestOptions, NoProgress, discover_inputs, run_ingest};
    let bags = discover_inputs(inputs).unwrap();
    let opts = IngestOptions {
        jobs: 2,
        ..IngestOptions::default()
    };
    let s = run_ingest(&bags, pipeline, out, &opts, &NoProgress).unwrap();
    assert_eq!(s.failed(), 0, "{:?}", s.outcomes);
    s
}

/// Runs the canon stage (estimator from the pipeline) on the clouds dataset `clouds`.
pub fn canonicalize(
    clouds: &Path,
    canonical: &Path,
    pipeline: &canopy::config::Pipeline,
) -> canopy::canon::stage::CanonSummary {
    use canopy::canon::stage::{CanonOptions, canonicalize_dataset};
    canonicalize_dataset(
        clouds,
        canonical,
        &pipeline.canon,
        &pipeline.resolved_toml().unwrap(),
        &CanonOptions::default(),
        &mut |_| {},
    )
    .unwrap()
}
