//! `canopy run PIPELINE.toml`: runs ingest -> canon -> train -> eval in order.

#[path = "../cli/mod.rs"]
mod cli;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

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
            let mut failed = Vec::new();
            for stage in cli::stages::ORDER {
                match cli::stages::run_stage(stage, &config, quiet) {
                    Ok(cli::stages::Outcome::Done) => {}
                    Ok(cli::stages::Outcome::NotImplemented) => {
                        println!("{}", cli::stages::not_implemented_line(stage));
                    }
                    Err(e) => {
                        eprintln!("{stage}: error: {e:#}");
                        failed.push(stage);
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
