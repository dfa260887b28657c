//! `canopy run PIPELINE.toml`: runs ingest -> canon -> train -> eval in order.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use canopy::cli::stages::run_stage;
use canopy::cli::{Outcome, Stage};
use clap::{Parser, Subcommand};

// Freed tensor buffers are reused instead of returned to the kernel (src/block_cache.rs).
#[global_allocator]
static ALLOC: canopy::block_cache::BlockCache = canopy::block_cache::BlockCache;

#[derive(Parser)]
#[command(
    name = "canopy",
    version,
    about = "Robot-learning data and training: bags -> canonical point clouds -> Canonical Policy"
)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run every stage of a pipeline file in order.
    Run {
        /// The pipeline file (pipelines/<task>.toml).
        pipeline: PathBuf,
        /// No progress bars; only the summary.
        #[arg(long)]
        quiet: bool,
    },
}

fn main() -> ExitCode {
    match real_main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("canopy: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<ExitCode> {
    let args = Args::parse();
    match args.command {
        Command::Run { pipeline, quiet } => {
            let config = canopy::config::Pipeline::load(&pipeline)
                .with_context(|| format!("loading {}", pipeline.display()))?;
            let mut failed: Vec<&str> = Vec::new();
            for stage in Stage::ORDER {
                match run_stage(stage, &config, quiet) {
                    Ok(Outcome { report, complete }) => {
                        print!("{report}");
                        if !complete {
                            eprintln!("{stage}: error: some inputs failed to convert");
                            failed.push(stage.name());
                        }
                    }
                    Err(e) => {
                        eprintln!("{stage}: error: {:#}", anyhow::Error::from(e));
                        failed.push(stage.name());
                    }
                }
            }
            if failed.is_empty() {
                Ok(ExitCode::SUCCESS)
            } else {
                eprintln!("canopy run: failed stages: {}", failed.join(", "));
                Ok(ExitCode::FAILURE)
            }
        }
    }
}
