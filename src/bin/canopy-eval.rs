//! `canopy-eval RUN [DATASET...] [--episodes val|all|LIST] [--transform so2|se3] [--seed S]
//! [--repeats K] [--pipeline P.toml] [-o FILE] [--checkpoint best|last|PATH] [--quiet]`: a trained
//! run's offline action error, plain and under random rigid motions of whole episodes
//! (README "Evaluation", ARCHITECTURE.md "Evaluation").

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use canopy::cli::eval::{
    EVAL_FILE, EvalArgs, parse_checkpoint, parse_episodes, parse_transform, report, run,
};
use canopy::config::{EvalConfig, Pipeline};
use canopy::eval::run::{EvalOptions, TransformSpec};
use canopy::model::device::DeviceChoice;
use canopy::train::run_info::RunInfo;
use clap::Parser;

// Freed tensor buffers are reused instead of returned to the kernel (src/block_cache.rs).
#[global_allocator]
static ALLOC: canopy::block_cache::BlockCache = canopy::block_cache::BlockCache;

#[derive(Parser)]
#[command(
    name = "canopy-eval",
    version,
    about = "A trained run's action error on episodes of canonical datasets, plain and under random SE(3) / SO(2) motions"
)]
struct Args {
    /// The run directory (canopy-train -o RUN).
    run: PathBuf,
    /// Canonical datasets (default: the run's own, from RUN/run.json).
    datasets: Vec<PathBuf>,
    /// `val` (the run's validation episodes; only on the datasets it was split on), `all`, or a
    /// list `0,3,1:2` (episode E of every dataset, or D:E of the D-th dataset given).
    #[arg(long, default_value = "val")]
    episodes: String,
    /// Also evaluate every episode under random rigid motions: `se3` (uniform rotation) or `so2`
    /// (about base z), plus a translation up to [eval] max_translation_m; `identity` checks the
    /// transformed path (it must give the plain numbers).
    #[arg(long)]
    transform: Option<String>,
    /// Seed of the sampler's noise and of the motions (default: [eval] seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Motions per episode (default: [eval] n_transforms).
    #[arg(long, requires = "transform")]
    repeats: Option<usize>,
    /// The pipeline file whose [eval] section gives the defaults (else the built-in ones).
    #[arg(long, short)]
    pipeline: Option<PathBuf>,
    /// Where eval.json goes (default: RUN/eval.json).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// The weights: `best`, `last`, or a step directory.
    #[arg(long, default_value = "best")]
    checkpoint: String,
    /// Where the policy runs: `cpu` (default), or `cuda[:N]` / `wgpu` in a build with the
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
            eprintln!("canopy-eval: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    let eval = match &args.pipeline {
        Some(p) => {
            Pipeline::load(p)
                .with_context(|| format!("loading {}", p.display()))?
                .eval
        }
        None => EvalConfig::default(),
    };
    let datasets = if args.datasets.is_empty() {
        RunInfo::load(&args.run)?
            .datasets
            .into_iter()
            .map(|d| d.path)
            .collect()
    } else {
        args.datasets.clone()
    };
    let transform = args
        .transform
        .as_deref()
        .map(parse_transform)
        .transpose()?
        .map(|group| TransformSpec {
            group,
            repeats: args.repeats.unwrap_or(eval.n_transforms),
            max_translation_m: eval.max_translation_m,
        });
    let out = args.out.unwrap_or_else(|| args.run.join(EVAL_FILE));
    let result = run(&EvalArgs {
        run: args.run.clone(),
        datasets,
        episodes: parse_episodes(&args.episodes)?,
        checkpoint: parse_checkpoint(&args.checkpoint),
        options: EvalOptions {
            seed: args.seed.unwrap_or(eval.seed),
            transform,
        },
        out: out.clone(),
        device: args.device,
        quiet: args.quiet,
    })?;
    print!("{}", report(&result, &out));
    Ok(())
}
