//! The training loop (ARCHITECTURE.md "Trainer"): datasets -> split -> windows -> normalizer ->
//! batches from a loader thread -> loss and gradients over the batch's shards, one thread each
//! (`train::shards`) -> AdamW -> EMA; validation, checkpoints, metrics and the
//! plot every `checkpoint_every` steps. Every draw is a function of (seed, step) or (seed,
//! window) (`train::seeds`), so `--resume` repeats an uninterrupted run's losses exactly (the
//! run's stored shard count: the gradient sums are ordered by it).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;
use sha2::{Digest, Sha256};

use super::adamw::{AdamW, AdamWConfig};
use super::batches::{Batch, BatchLoader, LoaderInput, make_batch, make_learned_batch};
use super::checkpoint::{self, CheckpointState, Parts, Retention, Which};
use super::data::{self, TrainData};
use super::ema::Ema;
use super::metrics::{self, Metrics, MetricsRow};
use super::net::StepDraw;
use super::normalize::Normalizer;
use super::plot::{self, PlotLabels};
use super::run_info::{PLOT_FILE, RUN_FORMAT, RunDataset, RunInfo, SPLIT_FILE, STATS_FILE};
use super::seeds::{TAG_INIT, TAG_NOISE, TAG_TIMESTEP, TAG_VAL, stream};
use super::shards::{ShardedGrads, sharded_grads};
use super::split::{Split, split_episodes};
use super::windows::{Window, WindowSpec, windows};
use super::{TrainError, net};
use crate::action::STATE_DIM;
use crate::canon::stage::read_canon_meta;
use crate::config::{Group, Pipeline, RotationSource, TrainConfig};
use crate::dataset::atomic::create_dir_all;
use crate::dataset::layout::CANON_META_PATH;
use crate::error_text::chain;
use crate::model::ddim::DdimScheduler;
use crate::model::device::DeviceChoice;
use crate::model::learned::IsotropicScales;
use crate::model::policy_net::{HeadSpec, LossInputs, LossKind, ObsShape, Observation, PolicyNet};
use crate::model::schedule::{EmaConfig, lr_factor};

/// How a run is started.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Continue the run in `RUN` from its last checkpoint (its own config and datasets).
    pub resume: bool,
    /// Stop (after a checkpoint) once this much wall time has passed; the step budget is
    /// `[train] steps` either way.
    pub minutes: Option<f64>,
    /// Stop after this step (tests: an interrupted run); a checkpoint is written there.
    pub stop_after: Option<u64>,
    /// Where the networks run (`cpu` by default). Resume is exact on the same device (the
    /// shard count is the run's own, `[train] threads` in run.json).
    pub device: DeviceChoice,
}

/// What the loop reports while it runs (the CLI draws its bar from these).
#[derive(Debug, Clone, PartialEq)]
pub enum TrainEvent {
    Started { first_step: u64, steps: u64 },
    Step { step: u64, loss: f64, lr: f64 },
    Validated { step: u64, val_loss: f64 },
    Checkpoint { step: u64, best: bool },
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSummary {
    pub run: PathBuf,
    pub first_step: u64,
    /// Steps completed in all (the checkpointed step).
    pub steps: u64,
    pub train_windows: usize,
    pub val_windows: usize,
    pub train_episodes: usize,
    pub val_episodes: usize,
    /// (step, loss) of every validation of this and earlier sessions of the run.
    pub val_losses: Vec<(u64, f64)>,
    /// The training loss of every step this session ran.
    pub train_losses: Vec<(u64, f64)>,
    pub best_val: Option<f64>,
    pub seconds: f64,
    pub steps_per_s: f64,
    pub param_counts: Vec<(String, usize)>,
}

/// Trains a new run into `run` from `datasets` with `canon` / `train` (the pipeline's
/// sections), or resumes it (`options.resume`: `datasets` may be empty; if given they must be
/// the run's).
pub fn train(
    datasets: &[PathBuf],
    run: &Path,
    train: &TrainConfig,
    options: &TrainOptions,
    on_event: &mut dyn FnMut(&TrainEvent),
) -> Result<TrainSummary, TrainError> {
    let started = Instant::now();
    let setup = if options.resume {
        Setup::resume(run, datasets)?
    } else {
        Setup::create(run, datasets, train)?
    };
    let Setup {
        info,
        data,
        split,
        normalizer,
    } = setup;
    let cfg = &info.train;
    let spec = WindowSpec::of(cfg);
    let train_windows = windows(&data, &split.train, &spec);
    let val_all = windows(&data, &split.val, &spec);
    let val_windows = evenly_spaced(&val_all, cfg.max_val_windows);
    if train_windows.is_empty() {
        return Err(TrainError::Refused(format!(
            "{}: the training split has no windows (episodes {:?})",
            run.display(),
            split.train
        )));
    }

    let device = options.device.device()?;
    let ad = device.clone().autodiff();
    let head = net::head_spec(&info)?;
    let scheduler = net::scheduler(cfg)?;
    let mode = FrameMode::of(&info, &normalizer)?;
    // A run killed before its first checkpoint resumes from step 0 (what it would have drawn
    // then is a function of the seed, so that is exact too).
    let mut learner = if options.resume && run.join(checkpoint::LAST).exists() {
        Learner::resumed(run, &info, &ad)?
    } else {
        Learner::fresh(&info, &ad)?
    };
    let first_step = learner.step;
    let total = cfg.steps as u64;
    let last_step = options.stop_after.map_or(total, |s| s.min(total));
    let mut metrics = if first_step == 0 {
        Metrics::create(run)?
    } else {
        Metrics::resume(run, first_step)?
    };
    let mut val_losses: Vec<(u64, f64)> = metrics::read(run)?
        .iter()
        .filter_map(|r| r.val_loss.map(|v| (r.step, v)))
        .collect();
    on_event(&TrainEvent::Started {
        first_step,
        steps: total,
    });

    let (head_name, action_name) = (format!("{:?}", cfg.head), format!("{:?}", info.action));
    let plot_labels = PlotLabels {
        title: format!(
            "canopy-train {} ({} head, {} actions)",
            run.display(),
            head_name.to_lowercase(),
            action_name.to_lowercase()
        ),
        loss: match head.loss {
            LossKind::L1 => "L1 loss (normalized actions)",
            LossKind::Mse => "MSE loss (normalized actions)",
        }
        .to_string(),
    };
    let shared = Arc::new(data);
    let validation = Validation {
        mode: &mode,
        data: &shared,
        windows: &val_windows,
        spec: &spec,
        normalizer: &normalizer,
        head: &head,
        scheduler: &scheduler,
        cfg,
        device: &device,
    };
    if first_step == 0 {
        // The untrained network's validation loss: the curve's first point.
        if let Some(v) = validation.loss(&learner.ema)? {
            val_losses.push((0, v));
            metrics.append(&MetricsRow {
                step: 0,
                lr: 0.0,
                train_loss: None,
                val_loss: Some(v),
                steps_per_s: 0.0,
                elapsed_s: 0.0,
            })?;
            on_event(&TrainEvent::Validated {
                step: 0,
                val_loss: v,
            });
        }
    }
    let input = LoaderInput {
        data: Arc::clone(&shared),
        windows: train_windows.clone(),
        spec,
        normalizer: normalizer.clone(),
        q: cfg.encoder_knn,
        seed: cfg.seed,
        batch: cfg.batch_size,
        shards: cfg.threads,
    };
    let loader = match mode {
        FrameMode::Precomputed => BatchLoader::spawn(input, first_step, last_step, cfg.prefetch)?,
        FrameMode::Learned { .. } => {
            BatchLoader::spawn_learned(input, first_step, last_step, cfg.prefetch)?
        }
    };
    let mut train_losses = Vec::new();
    let session = Instant::now();
    for item in loader {
        let (step, shards) = item?;
        let lr = cfg.lr * lr_factor(step, cfg.warmup_steps as u64, total);
        let step_inputs = StepInputs {
            cfg,
            mode: &mode,
            head: &head,
            scheduler: &scheduler,
            device: &ad,
        };
        let sharded = step_inputs.grads(&learner.model, step, &shards)?;
        let loss_value = sharded.loss;
        if !loss_value.is_finite() {
            return Err(TrainError::Refused(format!(
                "step {step}: the training loss is {loss_value} (lr {lr:e}); the run keeps its last checkpoint"
            )));
        }
        learner.update(lr, &sharded.grads)?;
        train_losses.push((step, loss_value));
        on_event(&TrainEvent::Step {
            step,
            loss: loss_value,
            lr,
        });
        let elapsed = session.elapsed().as_secs_f64();
        let done = learner.step;
        let out_of_time = options
            .minutes
            .is_some_and(|m| started.elapsed().as_secs_f64() >= m * 60.0);
        let at_checkpoint =
            done.is_multiple_of(cfg.checkpoint_every as u64) || done == last_step || out_of_time;
        let val_loss = if at_checkpoint {
            validation.loss(&learner.ema)?
        } else {
            None
        };
        metrics.append(&MetricsRow {
            step: done,
            lr,
            train_loss: Some(loss_value),
            val_loss,
            steps_per_s: (done - first_step) as f64 / elapsed.max(1e-9),
            elapsed_s: elapsed,
        })?;
        if at_checkpoint {
            if let Some(v) = val_loss {
                val_losses.push((done, v));
                on_event(&TrainEvent::Validated {
                    step: done,
                    val_loss: v,
                });
            }
            let best = learner.save(run, cfg, val_loss)?;
            plot::write_loss_plot(&run.join(PLOT_FILE), &plot_labels, &metrics::read(run)?)?;
            on_event(&TrainEvent::Checkpoint { step: done, best });
            if out_of_time {
                break;
            }
        }
    }
    let seconds = session.elapsed().as_secs_f64();
    let steps = learner.step;
    Ok(TrainSummary {
        run: run.to_path_buf(),
        first_step,
        steps,
        train_windows: train_windows.len(),
        val_windows: val_windows.len(),
        train_episodes: split.train.len(),
        val_episodes: split.val.len(),
        val_losses,
        train_losses,
        best_val: learner.best_val,
        seconds,
        steps_per_s: (steps - first_step) as f64 / seconds.max(1e-9),
        param_counts: learner
            .model
            .param_counts()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    })
}

/// The trained state: model, optimizer, EMA average, steps done, best validation loss.
struct Learner {
    model: PolicyNet,
    adam: AdamW<PolicyNet>,
    ema: Ema<PolicyNet>,
    step: u64,
    best_val: Option<f64>,
    config_hash: String,
}

impl Learner {
    /// A new network, every weight a function of the seed.
    fn fresh(info: &RunInfo, ad: &Device) -> Result<Learner, TrainError> {
        let cfg = &info.train;
        let model = net::net_config(info)?.init(ad, stream(cfg.seed, TAG_INIT, 0).random())?;
        Ok(Learner {
            adam: AdamW::new(adam_config(cfg), &model),
            ema: Ema::new(ema_config(cfg), &model),
            model,
            step: 0,
            best_val: None,
            config_hash: config_hash(cfg)?,
        })
    }

    /// The run's last checkpoint, refused if it was written under another config.
    fn resumed(run: &Path, info: &RunInfo, ad: &Device) -> Result<Learner, TrainError> {
        let cfg = &info.train;
        let template = net::net_config(info)?.init(ad, 0)?;
        let ck = checkpoint::load(run, &Which::Last, &template)?;
        let hash = config_hash(cfg)?;
        if ck.state.config_hash != hash {
            return Err(TrainError::Refused(format!(
                "{}: written under another [train] config than run.json's",
                ck.dir.display()
            )));
        }
        Ok(Learner {
            adam: AdamW::from_state(
                adam_config(cfg),
                &ck.model,
                ck.adam_m,
                ck.adam_v,
                ck.state.adam_steps,
            )?,
            ema: Ema::from_state(ema_config(cfg), &ck.model, ck.ema, ck.state.ema_updates)?,
            model: ck.model,
            step: ck.state.step,
            best_val: ck.state.best_val_loss,
            config_hash: hash,
        })
    }

    /// One AdamW step at `lr` with a step's summed gradients, one EMA update.
    fn update(&mut self, lr: f64, grads: &HashMap<String, Tensor<1>>) -> Result<(), TrainError> {
        let model = self.model.clone();
        self.model = self.adam.step_flat(lr, model, grads)?;
        self.ema.update(&self.model)?;
        self.step += 1;
        Ok(())
    }

    /// A checkpoint of the current step (`best` when its validation loss is the lowest so
    /// far, or when there is no validation split); returns whether it is the best.
    fn save(
        &mut self,
        run: &Path,
        cfg: &TrainConfig,
        val: Option<f64>,
    ) -> Result<bool, TrainError> {
        let best = match (val, self.best_val) {
            (Some(v), Some(b)) => v < b,
            (Some(_), None) | (None, _) => true,
        };
        if best {
            self.best_val = val.or(self.best_val);
        }
        let state = CheckpointState {
            step: self.step,
            adam_steps: self.adam.steps,
            ema_updates: self.ema.updates,
            val_loss: val,
            best_val_loss: self.best_val,
            config_hash: self.config_hash.clone(),
        };
        checkpoint::save(
            run,
            Parts {
                model: &self.model,
                ema: &self.ema.model,
                adam_m: &self.adam.m,
                adam_v: &self.adam.v,
            },
            &state,
            &[],
            best,
            Retention {
                checkpoint_every: cfg.checkpoint_every as u64,
                keep_every: cfg.keep_every as u64,
            },
        )?;
        Ok(best)
    }
}

fn ema_config(cfg: &TrainConfig) -> EmaConfig {
    EmaConfig {
        power: cfg.ema_power,
        max_value: cfg.ema_max_decay,
        ..EmaConfig::default()
    }
}

/// SHA-256 of the `[train]` section as JSON (the checkpoints' `config_hash`).
fn config_hash(cfg: &TrainConfig) -> Result<String, TrainError> {
    let text = serde_json::to_vec(cfg).map_err(|source| TrainError::Json {
        path: PathBuf::from("[train]"),
        source,
    })?;
    Ok(crate::hex::encode(&Sha256::digest(&text)))
}

/// A run's inputs, made or read back.
struct Setup {
    info: RunInfo,
    data: TrainData,
    split: Split,
    normalizer: Normalizer,
}

impl Setup {
    fn create(run: &Path, datasets: &[PathBuf], train: &TrainConfig) -> Result<Setup, TrainError> {
        if RunInfo::path(run).exists() {
            return Err(TrainError::Refused(format!(
                "{} is a run already: continue it with --resume, or train into a new directory",
                run.display()
            )));
        }
        if datasets.is_empty() {
            return Err(TrainError::Refused(
                "no canonical datasets given to train on".into(),
            ));
        }
        let data = data::load(datasets)?;
        let train = &with_threads_resolved(train);
        let info = run_info(&data, train)?;
        let spec = WindowSpec::of(train);
        let split = split_episodes(&data, train.val_fraction, train.seed);
        let train_windows = windows(&data, &split.train, &spec);
        let normalizer = match train.rotation {
            RotationSource::Precomputed => Normalizer::fit(&data, &train_windows, &spec)?,
            RotationSource::Learned => Normalizer::fit_isotropic(&data, &train_windows, &spec)?,
        };
        create_dir_all(run).map_err(|source| TrainError::Dataset {
            path: run.to_path_buf(),
            source,
        })?;
        split.save(&run.join(SPLIT_FILE))?;
        normalizer.save(&run.join(STATS_FILE))?;
        // run.json last: a directory without it is not a run (a crash before this line
        // leaves nothing `--resume` or `Policy::load` would trust).
        info.save(run)?;
        Ok(Setup {
            info,
            data,
            split,
            normalizer,
        })
    }

    fn resume(run: &Path, datasets: &[PathBuf]) -> Result<Setup, TrainError> {
        let info = RunInfo::load(run)?;
        let paths: Vec<PathBuf> = info.datasets.iter().map(|d| d.path.clone()).collect();
        if !datasets.is_empty() && datasets != paths.as_slice() {
            return Err(TrainError::Refused(format!(
                "{}: --resume trains on the run's own datasets {:?}, not {:?}",
                run.display(),
                paths,
                datasets
            )));
        }
        let data = data::load(&paths)?;
        for (d, r) in data.datasets.iter().zip(&info.datasets) {
            if d.hash != r.sha256 {
                return Err(TrainError::Refused(format!(
                    "{}: dataset {} changed since the run started (sha256 {} now, {} then)",
                    run.display(),
                    r.path.display(),
                    d.hash,
                    r.sha256
                )));
            }
        }
        let split = Split::load(&run.join(SPLIT_FILE))?;
        split.check(&data)?;
        let normalizer = Normalizer::load(&run.join(STATS_FILE))?;
        Ok(Setup {
            info,
            data,
            split,
            normalizer,
        })
    }
}

/// `train` with `threads = 0` replaced by the shards a new run uses: one per core, at most the
/// batch size (run.json stores the number, so `--resume` elsewhere keeps the losses exact).
fn with_threads_resolved(train: &TrainConfig) -> TrainConfig {
    let mut t = train.clone();
    if t.threads == 0 {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        t.threads = cores.min(t.batch_size).max(1);
    }
    t
}

/// `run.json` of a new run: the datasets (all canonicalized alike, `data::load` checked), the
/// `[canon]` section and pipeline text the first one records.
fn run_info(data: &TrainData, train: &TrainConfig) -> Result<RunInfo, TrainError> {
    let first = data
        .datasets
        .first()
        .ok_or_else(|| TrainError::Refused("no datasets".into()))?;
    let meta = read_canon_meta(&first.path)
        .map_err(|e| TrainError::Refused(format!("{}: {}", first.path.display(), chain(&e))))?;
    let recorded = Pipeline::from_toml(&meta.pipeline, &first.path.join(CANON_META_PATH))
        .map_err(|e| TrainError::Refused(format!("{}: {}", first.path.display(), chain(&e))))?;
    Ok(RunInfo {
        format: RUN_FORMAT,
        canopy_version: env!("CARGO_PKG_VERSION").to_string(),
        train: train.clone(),
        canon: recorded.canon,
        canon_pipeline: meta.pipeline,
        canon_weights_sha256: meta.weights_sha256,
        action: data.action,
        state_dim: STATE_DIM,
        n_points: data.n_points,
        q_stored: data.q_stored,
        fps: first.fps,
        task: first.task.clone(),
        datasets: data
            .datasets
            .iter()
            .map(|d| RunDataset {
                path: d.path.clone(),
                sha256: d.hash.clone(),
            })
            .collect(),
    })
}

fn adam_config(cfg: &TrainConfig) -> AdamWConfig {
    AdamWConfig {
        beta1: cfg.betas[0],
        beta2: cfg.betas[1],
        eps: cfg.adam_eps,
        weight_decay: cfg.weight_decay,
    }
}

/// Where the frames come from: the dataset's stored canonical columns, or the VN in the model
/// (with the isotropic scales of the run's normalizer and the group it reduces to).
#[derive(Debug, Clone, Copy)]
pub enum FrameMode {
    Precomputed,
    Learned { scales: IsotropicScales, so2: bool },
}

impl FrameMode {
    pub fn of(info: &RunInfo, normalizer: &Normalizer) -> Result<FrameMode, TrainError> {
        Ok(match info.train.rotation {
            RotationSource::Precomputed => FrameMode::Precomputed,
            RotationSource::Learned => FrameMode::Learned {
                scales: normalizer.isotropic_scales(info.action)?,
                so2: info.train.group == Group::So2,
            },
        })
    }

    /// The batch builder of this mode.
    fn make_batch(
        &self,
        data: &TrainData,
        windows: &[Window],
        spec: &WindowSpec,
        normalizer: &Normalizer,
        q: usize,
    ) -> Result<Batch, TrainError> {
        match self {
            FrameMode::Precomputed => make_batch(data, windows, spec, normalizer, q),
            FrameMode::Learned { .. } => make_learned_batch(data, windows, spec, normalizer, q),
        }
    }

    /// The network's observation, target `[B, H, A]` and mask `[B, H]` of a batch: the stored
    /// canonical rows as they are, or the raw rows expressed in the model's own frame.
    fn model_inputs(
        &self,
        model: &PolicyNet,
        b: &Batch,
        device: &Device,
    ) -> Result<(Observation, Tensor<3>, Tensor<2>), TrainError> {
        let mask = Tensor::from_data(TensorData::new(b.mask.clone(), [b.size, b.horizon]), device);
        match self {
            FrameMode::Precomputed => {
                let shape = ObsShape {
                    batch: b.size,
                    n_obs: b.n_obs,
                    n_points: b.n_points,
                    q: b.q,
                    state_dim: STATE_DIM,
                };
                let obs = Observation::from_host(shape, &b.points, &b.neighbors, &b.state, device)?;
                let target = Tensor::from_data(
                    TensorData::new(b.action.clone(), [b.size, b.horizon, b.action_dim]),
                    device,
                );
                Ok((obs, target, mask))
            }
            FrameMode::Learned { scales, so2 } => {
                let rows = b.learned.as_ref().ok_or_else(|| {
                    TrainError::Refused("a learned-rotation step got a precomputed batch".into())
                })?;
                let raw = rows.obs.tensors(device)?;
                let targets = rows.targets.tensors(b.size, device)?;
                let (obs, target, _) = model.learned_inputs(&raw, Some(&targets), scales, *so2)?;
                let target = target.ok_or_else(|| {
                    TrainError::Refused("the learned inputs returned no target".into())
                })?;
                Ok((obs, target, mask))
            }
        }
    }
}

/// At most `max` windows, evenly spaced (all of them when there are fewer).
fn evenly_spaced(all: &[Window], max: usize) -> Vec<Window> {
    if all.len() <= max {
        return all.to_vec();
    }
    (0..max).map(|i| all[i * all.len() / max]).collect()
}

/// What a training step's loss needs besides the model and the batch.
struct StepInputs<'a> {
    cfg: &'a TrainConfig,
    mode: &'a FrameMode,
    head: &'a HeadSpec,
    scheduler: &'a DdimScheduler,
    /// The autodiff device.
    device: &'a Device,
}

impl StepInputs<'_> {
    /// Loss and summed gradients of training step `step` over its batch's shards (one thread
    /// each, `train::shards`). Noise and times are a function of (seed, step), drawn for the
    /// whole batch and handed out by window, so they do not depend on the shard count.
    fn grads(
        &self,
        model: &PolicyNet,
        step: u64,
        shards: &[Batch],
    ) -> Result<ShardedGrads, TrainError> {
        let cfg = self.cfg;
        let first = shards
            .first()
            .ok_or_else(|| TrainError::Refused(format!("step {step}: an empty batch")))?;
        let size: usize = shards.iter().map(|b| b.size).sum();
        let draw = StepDraw::new(
            &mut stream(cfg.seed, TAG_NOISE, step),
            &mut stream(cfg.seed, TAG_TIMESTEP, step),
            [size, first.horizon, first.action_dim],
        );
        let mut starts = Vec::with_capacity(shards.len());
        let mut start = 0;
        for b in shards {
            starts.push(start);
            start += b.size;
        }
        // Each shard's mean weighted by its share of the valid rows: the shards' losses sum
        // to the batch's masked mean (`masked_mean`).
        let weights: Vec<f64> = shards
            .iter()
            .map(|b| b.mask.iter().map(|&m| f64::from(m)).sum())
            .collect();
        let total: f64 = weights.iter().sum();
        sharded_grads(model, shards.len(), |model, s| {
            let b = &shards[s];
            let (obs, target, mask) = self.mode.model_inputs(model, b, self.device)?;
            let (noise, times) = draw.rows(
                starts[s]..starts[s] + b.size,
                self.head,
                cfg.num_train_timesteps,
                self.device,
            );
            let inputs = LossInputs {
                target,
                mask,
                noise,
                times,
            };
            let loss = model.loss(&obs, inputs, self.head, self.scheduler)?;
            Ok(if shards.len() == 1 || total <= 0.0 {
                loss
            } else {
                loss.mul_scalar(weights[s] / total)
            })
        })
    }
}

/// The validation windows and what their loss needs.
struct Validation<'a> {
    mode: &'a FrameMode,
    data: &'a TrainData,
    windows: &'a [Window],
    spec: &'a WindowSpec,
    normalizer: &'a Normalizer,
    head: &'a HeadSpec,
    scheduler: &'a DdimScheduler,
    cfg: &'a TrainConfig,
    device: &'a Device,
}

impl Validation<'_> {
    /// The EMA model's loss over the validation windows (weighted by valid rows), each window
    /// with the noise of its own (seed, window index) stream: the same number at every
    /// checkpoint for the same weights. `None` without validation windows.
    fn loss(&self, ema: &Ema<PolicyNet>) -> Result<Option<f64>, TrainError> {
        let cfg = self.cfg;
        let (mut sum, mut weight) = (0.0f64, 0.0f64);
        for (c, chunk) in self.windows.chunks(cfg.batch_size).enumerate() {
            let batch = self.mode.make_batch(
                self.data,
                chunk,
                self.spec,
                self.normalizer,
                cfg.encoder_knn,
            )?;
            let (obs, target, mask) = self.mode.model_inputs(&ema.model, &batch, self.device)?;
            let (noise, times) = net::draw_per_window(
                (0..chunk.len())
                    .map(|i| stream(cfg.seed, TAG_VAL, (c * cfg.batch_size + i) as u64)),
                [batch.size, batch.horizon, batch.action_dim],
                self.head,
                cfg.num_train_timesteps,
                self.device,
            );
            let inputs = LossInputs {
                target,
                mask,
                noise,
                times,
            };
            let w: f64 = batch.mask.iter().map(|&m| f64::from(m)).sum();
            let loss = ema.model.loss(&obs, inputs, self.head, self.scheduler)?;
            sum += scalar(&loss)? * w;
            weight += w;
        }
        Ok((weight > 0.0).then(|| sum / weight))
    }
}

fn scalar(t: &Tensor<1>) -> Result<f64, TrainError> {
    let v = crate::model::tensors::read_f32(t.clone())?;
    v.first()
        .map(|&x| f64::from(x))
        .ok_or_else(|| TrainError::Refused("the loss tensor is empty".into()))
}
