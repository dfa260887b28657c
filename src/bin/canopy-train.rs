//! `canopy-train --pipeline P.toml -o RUN [DATASET...]`, `--resume RUN`, `--summary`,
//! `--export-vn RUN [-o FILE]`: the Canonical Policy trained from canonical datasets
//! (ARCHITECTURE.md "Trainer").

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use canopy::cli::{self, Stage};
use canopy::model::device::DeviceChoice;
use canopy::train::run::TrainOptions;
use clap::Parser;

// Freed tensor buffers are reused instead of returned to the kernel (src/block_cache.rs).
#[global_allocator]
static ALLOC: canopy::block_cache::BlockCache = canopy::block_cache::BlockCache;

#[derive(Parser)]
#[command(
    name = "canopy-train",
    version,
    about = "Canonical datasets -> a trained Canonical Policy run (checkpoints, metrics, plot)"
)]
struct Args {
    /// The pipeline file ([train] section; [ingest] control for --summary).
    #[arg(long, short)]
    pipeline: Option<PathBuf>,
    /// The run directory to create (default: <run.output_dir>/train); with --export-vn, the
    /// file to write.
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// Canonical datasets made by canopy-canon (default: <run.output_dir>/canonical). Globs are
    /// expanded by the shell.
    datasets: Vec<PathBuf>,
    /// Continue this run from its last checkpoint, with its own config and datasets.
    #[arg(long, value_name = "RUN", conflicts_with = "out")]
    resume: Option<PathBuf>,
    /// Stop after this many minutes of wall time (with a checkpoint); the step budget is
    /// [train] steps.
    #[arg(long)]
    minutes: Option<f64>,
    /// Write the learned VN of this run's best checkpoint for `[canon] vn_checkpoint` (to -o,
    /// default RUN/vn.bpk) and print its SO(3) equivariance on the run's clouds.
    #[arg(long, value_name = "RUN", conflicts_with_all = ["resume", "pipeline", "summary"])]
    export_vn: Option<PathBuf>,
    /// Print the parameter count per module of the pipeline's model and exit.
    #[arg(long)]
    summary: bool,
    /// Where the networks run: `cpu` (default), or `cuda[:N]` / `wgpu` in a build with the
    /// `cuda` / `wgpu` feature.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("canopy-train: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    let device = args.device;
    if let Some(run) = &args.export_vn {
        let file = args.out.clone().unwrap_or_else(|| run.join("vn.bpk"));
        let export = cli::train::export_vn(run, &file)?;
        print!("{}", cli::train::export_report(&export));
        return Ok(());
    }
    if let Some(run) = &args.resume {
        let info = canopy::train::run_info::RunInfo::load(run)?;
        let summary = cli::train::run(&cli::train::TrainArgs {
            train: info.train.clone(),
            datasets: args.datasets.clone(),
            run: run.clone(),
            options: TrainOptions {
                resume: true,
                minutes: args.minutes,
                stop_after: None,
                device,
            },
            quiet: args.quiet,
        })?;
        print!("{}", cli::train::report(&summary, run));
        return Ok(());
    }
    let Some(pipeline_path) = &args.pipeline else {
        bail!("--pipeline P.toml is needed (or --resume RUN)");
    };
    let pipeline = canopy::config::Pipeline::load(pipeline_path)
        .with_context(|| format!("loading {}", pipeline_path.display()))?;
    if args.summary {
        let counts =
            canopy::train::net::parameter_counts(&pipeline.train, pipeline.ingest.control)?;
        print!("{}", cli::train::parameter_report(&counts));
        return Ok(());
    }
    let datasets = if args.datasets.is_empty() {
        vec![Stage::Canon.dir(&pipeline)]
    } else {
        args.datasets
    };
    let run = args.out.unwrap_or_else(|| Stage::Train.dir(&pipeline));
    let summary = cli::train::run(&cli::train::TrainArgs {
        train: pipeline.train.clone(),
        datasets,
        run: run.clone(),
        options: TrainOptions {
            resume: false,
            minutes: args.minutes,
            stop_after: None,
            device,
        },
        quiet: args.quiet,
    })?;
    print!("{}", cli::train::report(&summary, &run));
    Ok(())
}
