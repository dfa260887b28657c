//! `canopy-canon --pipeline P.toml [-o OUT] [DATASET...]`: clouds dataset(s) -> canonical dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use canopy::cli::{self, Stage};
use clap::Parser;

#[derive(Parser)]
#[command(
    name = "canopy-canon",
    version,
    about = "Clouds dataset -> canonical frames, canonical clouds / states / actions, kNN"
)]
struct Args {
    /// The pipeline file ([canon] section).
    #[arg(long, short)]
    pipeline: PathBuf,
    /// Output dataset directory (default: <run.output_dir>/canonical).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Clouds datasets made by canopy-ingest (default: <run.output_dir>/clouds).
    inputs: Vec<PathBuf>,
    /// The output's cache of per-episode parts, on the output's filesystem (default:
    /// <[run] cache_dir>/canonical without -o when that key is set, else <OUT>.cache beside OUT).
    #[arg(long)]
    cache_dir: Option<PathBuf>,
    /// Remove cached parts that are not of these inputs under this config (after finalizing).
    #[arg(long)]
    prune: bool,
    /// Compute only shard i of n of the input episodes (balanced by frame count) into the
    /// cache; then finalize with --join.
    #[arg(long, conflicts_with = "join")]
    shard: Option<String>,
    /// Finalize from the cached parts alone (every episode's part must be there; nothing is
    /// computed); refused while another join holds the cache's lock.
    #[arg(long)]
    join: bool,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("canopy-canon: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    let pipeline = canopy::config::Pipeline::load(&args.pipeline)
        .with_context(|| format!("loading {}", args.pipeline.display()))?;
    let inputs = if args.inputs.is_empty() {
        vec![Stage::Ingest.dir(&pipeline)]
    } else {
        args.inputs
    };
    // [run] cache_dir goes with the pipeline's own output; `-o` elsewhere defaults beside it.
    let cache_dir = args.cache_dir.or_else(|| {
        args.out
            .is_none()
            .then(|| Stage::Canon.cache_dir(&pipeline))
            .flatten()
    });
    let out = args.out.unwrap_or_else(|| Stage::Canon.dir(&pipeline));
    let mode = match (args.shard.as_deref(), args.join) {
        (Some(s), _) => {
            let (index, n) = cli::ingest::parse_shard(s)?;
            canopy::canon::stage::CanonMode::Shard { index, n }
        }
        (None, true) => canopy::canon::stage::CanonMode::Join,
        (None, false) => canopy::canon::stage::CanonMode::All,
    };
    let summary = cli::canon::run(&cli::canon::CanonArgs {
        mode,
        pipeline_text: pipeline.resolved_toml()?,
        pipeline,
        inputs,
        out: out.clone(),
        cache_dir,
        prune: args.prune,
        quiet: args.quiet,
    })?;
    print!("{}", cli::canon::report(&summary, &out));
    Ok(())
}
