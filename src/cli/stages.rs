//! The stages in pipeline order. Each stage binary and `canopy run` call the same function, so
//! the two paths cannot drift apart.

use std::fmt;
use std::path::PathBuf;

use super::CliError;
use crate::config::Pipeline;
use crate::eval::run::EvalOptions;
use crate::model::device::DeviceChoice;
use crate::train::checkpoint::Which;
use crate::train::run::TrainOptions;
use crate::train::run_info::RunInfo;

/// One stage of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    Ingest,
    Canon,
    Train,
    Eval,
}

impl Stage {
    /// Pipeline order.
    pub const ORDER: [Stage; 4] = [Stage::Ingest, Stage::Canon, Stage::Train, Stage::Eval];

    /// The stage's name (its section in the pipeline file, its binary `canopy-<name>`).
    pub fn name(self) -> &'static str {
        match self {
            Stage::Ingest => "ingest",
            Stage::Canon => "canon",
            Stage::Train => "train",
            Stage::Eval => "eval",
        }
    }

    /// Where the stage writes under `[run] output_dir`: `clouds`, `canonical`, `train`, `eval`.
    pub fn dir(self, pipeline: &Pipeline) -> PathBuf {
        let sub = match self {
            Stage::Ingest => "clouds",
            Stage::Canon => "canonical",
            Stage::Train => "train",
            Stage::Eval => "eval",
        };
        pipeline.run.output_dir.join(sub)
    }

    /// The stage's cache directory from `[run] cache_dir` (`<cache_dir>/clouds`, ...); `None`
    /// when the key is unset (the library's default: the output's sibling `<output>.cache`).
    pub fn cache_dir(self, pipeline: &Pipeline) -> Option<PathBuf> {
        let root = pipeline.run.cache_dir.as_ref()?;
        Some(root.join(self.dir(pipeline).file_name()?))
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a stage did: its summary for the terminal, and whether every input went through
/// (ingest converts the other bags when one fails, and says so).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    pub report: String,
    pub complete: bool,
}

/// Default parallelism: one bag per core.
pub fn default_jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs one stage of `pipeline` as `canopy run` does: inputs and outputs from `[run]`.
pub fn run_stage(stage: Stage, pipeline: &Pipeline, quiet: bool) -> Result<Outcome, CliError> {
    match stage {
        Stage::Ingest => {
            let args = super::ingest::IngestArgs {
                pipeline: pipeline.clone(),
                inputs: pipeline.run.inputs.clone(),
                out: Stage::Ingest.dir(pipeline),
                cache_dir: Stage::Ingest.cache_dir(pipeline),
                prune: false,
                jobs: default_jobs(),
                shard: None,
                input_root: None,
                quiet,
            };
            let summary = super::ingest::run(&args)?;
            Ok(Outcome {
                report: super::ingest::report(&summary, &args.out),
                complete: summary.failed() == 0,
            })
        }
        Stage::Canon => {
            let args = super::canon::CanonArgs {
                pipeline: pipeline.clone(),
                pipeline_text: pipeline.resolved_toml()?,
                inputs: vec![Stage::Ingest.dir(pipeline)],
                out: Stage::Canon.dir(pipeline),
                cache_dir: Stage::Canon.cache_dir(pipeline),
                prune: false,
                mode: crate::canon::stage::CanonMode::All,
                quiet,
            };
            let summary = super::canon::run(&args)?;
            Ok(Outcome {
                report: super::canon::report(&summary, &args.out),
                complete: true,
            })
        }
        Stage::Train => {
            let run = Stage::Train.dir(pipeline);
            // A finished or interrupted run of the same [train] config is continued (a no-op
            // when it is complete); another config must not overwrite it.
            let resume = RunInfo::path(&run).exists();
            if resume {
                let info = RunInfo::load(&run)?;
                if info.train != pipeline.train {
                    return Err(CliError::Usage(format!(
                        "{} holds a run of another [train] config: remove it, or set another [run] output_dir",
                        run.display()
                    )));
                }
            }
            let args = super::train::TrainArgs {
                train: pipeline.train.clone(),
                datasets: vec![Stage::Canon.dir(pipeline)],
                run: run.clone(),
                options: TrainOptions {
                    resume,
                    ..TrainOptions::default()
                },
                quiet,
            };
            let summary = super::train::run(&args)?;
            Ok(Outcome {
                report: super::train::report(&summary, &run),
                complete: true,
            })
        }
        Stage::Eval => {
            // The trained run on the canonical dataset's validation episodes, plain and under
            // the [eval] group's motions (issue 11, "Build" 5).
            let out = Stage::Eval.dir(pipeline).join(super::eval::EVAL_FILE);
            let args = super::eval::EvalArgs {
                run: Stage::Train.dir(pipeline),
                datasets: vec![Stage::Canon.dir(pipeline)],
                episodes: super::eval::Episodes::Val,
                checkpoint: Which::Best,
                options: EvalOptions {
                    seed: pipeline.eval.seed,
                    transform: Some(super::eval::transform_of(&pipeline.eval)),
                },
                out: out.clone(),
                device: DeviceChoice::Cpu,
                quiet,
            };
            let result = super::eval::run(&args)?;
            Ok(Outcome {
                report: super::eval::report(&result, &out),
                complete: true,
            })
        }
    }
}
