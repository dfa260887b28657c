//! The stages in pipeline order. Each stage binary and `canopy run` call the same function, so
//! the two paths cannot drift apart.

use canopy::config::Pipeline;

/// What a stage did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Done,
    /// The stage is not built yet: it says so and produces nothing (never a fake result).
    NotImplemented,
}

/// Pipeline order.
pub const ORDER: [&str; 4] = ["ingest", "canon", "train", "eval"];

/// Line printed (and exit status 2) by a stage that is not built yet.
pub fn not_implemented_line(stage: &str) -> String {
    format!("{stage}: not implemented yet")
}

/// Where a stage writes under `[run] output_dir`.
pub fn stage_dir(pipeline: &Pipeline, stage: &str) -> std::path::PathBuf {
    let sub = match stage {
        "ingest" => "clouds",
        "canon" => "canonical",
        other => other,
    };
    pipeline.run.output_dir.join(sub)
}

/// A stage's cache directory from `[run] cache_dir` (`<cache_dir>/clouds`, ...); `None` when the
/// key is unset (the library's default: the output's sibling `<output>.cache`).
pub fn stage_cache_dir(pipeline: &Pipeline, stage: &str) -> Option<std::path::PathBuf> {
    let root = pipeline.run.cache_dir.as_ref()?;
    let out = stage_dir(pipeline, stage);
    Some(root.join(out.file_name()?))
}

/// Default parallelism: one bag per core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs one stage of `pipeline` as `canopy run` does.
pub fn run_stage(stage: &str, pipeline: &Pipeline, quiet: bool) -> anyhow::Result<Outcome> {
    match stage {
        "ingest" => {
            let args = super::ingest::IngestArgs {
                pipeline: pipeline.clone(),
                inputs: pipeline.run.inputs.clone(),
                out: stage_dir(pipeline, "ingest"),
                cache_dir: stage_cache_dir(pipeline, "ingest"),
                prune: false,
                jobs: default_jobs(),
                shard: None,
                quiet,
            };
            anyhow::ensure!(super::ingest::run(&args)?, "some inputs failed to convert");
            Ok(Outcome::Done)
        }
        "canon" => {
            super::canon::run(&super::canon::CanonArgs {
                pipeline: pipeline.clone(),
                pipeline_text: pipeline.resolved_toml()?,
                inputs: vec![stage_dir(pipeline, "ingest")],
                out: stage_dir(pipeline, "canon"),
                cache_dir: stage_cache_dir(pipeline, "canon"),
                prune: false,
                quiet,
            })?;
            Ok(Outcome::Done)
        }
        "train" | "eval" => Ok(Outcome::NotImplemented),
        other => anyhow::bail!("unknown stage `{other}`"),
    }
}

/// `main` of a stage binary that is not built yet: exit status 2 with the standard line.
pub fn not_implemented_main(stage: &str) -> std::process::ExitCode {
    eprintln!("{}", not_implemented_line(stage));
    std::process::ExitCode::from(2)
}
