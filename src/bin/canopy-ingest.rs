//! `canopy-ingest --pipeline P.toml -o OUT [INPUT...]`: ROS 2 RGB-D bags -> clouds dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use canopy::cli::{self, Stage};
use clap::Parser;

#[derive(Parser)]
#[command(
    name = "canopy-ingest",
    version,
    about = "ROS 2 RGB-D bags -> cropped, FPS-sampled point-cloud dataset (LeRobot v3.0 Parquet)"
)]
struct Args {
    /// The pipeline file ([ingest] section).
    #[arg(long, short)]
    pipeline: PathBuf,
    /// Output dataset directory (default: <run.output_dir>/clouds).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Bag directories, .mcap / .db3 files, or folders to search (default: [run] inputs).
    inputs: Vec<PathBuf>,
    /// The output's cache of per-bag parts, on the output's filesystem (default:
    /// <[run] cache_dir>/clouds without -o when that key is set, else <OUT>.cache beside OUT).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Remove cached parts that are not of these inputs under this config (after finalizing).
    #[arg(long)]
    prune: bool,
    /// Threads (default: one per core): bags converted in parallel, and with fewer bags than
    /// jobs, each bag's frames sampled on jobs / bags threads.
    #[arg(long, short)]
    jobs: Option<usize>,
    /// Convert only shard i of n (inputs balanced by size) and leave its manifest in the cache;
    /// then finalize with --join.
    #[arg(long, conflicts_with = "join")]
    shard: Option<String>,
    /// Finalize a sharded run from the cached parts and the shards' manifests alone (no bag is
    /// read: no inputs are given); refused while another join holds the cache's lock.
    #[arg(long, conflicts_with_all = ["inputs", "input_root"])]
    join: bool,
    /// Record inputs by their path relative to this folder (provenance, episode order, shard
    /// plan), so every machine of a cluster names them alike; default inputs: this folder.
    #[arg(long)]
    input_root: Option<PathBuf>,
    /// No progress bars.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> ExitCode {
    match real_main() {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("canopy-ingest: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<bool> {
    let args = Args::parse();
    let pipeline = canopy::config::Pipeline::load(&args.pipeline)
        .with_context(|| format!("loading {}", args.pipeline.display()))?;
    let inputs = if !args.inputs.is_empty() {
        args.inputs
    } else if let Some(root) = &args.input_root {
        vec![root.clone()]
    } else {
        pipeline.run.inputs.clone()
    };
    // [run] cache_dir goes with the pipeline's own output; `-o` elsewhere defaults beside it.
    let cache_dir = args.cache_dir.or_else(|| {
        args.out
            .is_none()
            .then(|| Stage::Ingest.cache_dir(&pipeline))
            .flatten()
    });
    let out = args.out.unwrap_or_else(|| Stage::Ingest.dir(&pipeline));
    let shard = args
        .shard
        .as_deref()
        .map(cli::ingest::parse_shard)
        .transpose()?;
    let ingest = cli::ingest::IngestArgs {
        pipeline,
        inputs,
        out: out.clone(),
        cache_dir,
        prune: args.prune,
        jobs: args.jobs.unwrap_or_else(cli::stages::default_jobs),
        shard,
        input_root: args.input_root,
        quiet: args.quiet,
    };
    if args.join {
        let summary = cli::ingest::join(&ingest)?;
        print!("{}", cli::ingest::join_report(&summary, &out));
        return Ok(summary.failed.is_empty());
    }
    let summary = cli::ingest::run(&ingest)?;
    print!("{}", cli::ingest::report(&summary, &out));
    Ok(summary.failed() == 0)
}
