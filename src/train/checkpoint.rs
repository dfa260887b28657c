//! Checkpoints of a run (ARCHITECTURE.md "Trainer"; issue 10 "Training"): complete or absent.
//!
//! Layout:
//!
//! ```text
//! RUN/checkpoints/step-0000200/{model.bpk, ema.bpk, adam_m.bpk, adam_v.bpk, state.json, extras}
//! RUN/last.json, RUN/best.json        {"step": 200, "checkpoint": "checkpoints/step-0000200"}
//! ```
//!
//! A checkpoint is written into a hidden temporary directory under `RUN/checkpoints/` (a name
//! ending in [`TEMP_SUFFIX`], never read), every file fsynced, then renamed to its step name (one
//! atomic rename), then the pointers are replaced atomically, then old step directories are
//! deleted (retention). A kill at any point leaves the pointers naming complete checkpoints; the
//! next save removes leftover temporary directories. There is no RNG state to save: every random
//! draw is a function of (seed, step) (`train::seeds`).

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use burn::module::Module;
use serde::{Deserialize, Serialize};

use super::TrainError;
use super::adamw::zeros_like;
use crate::dataset::atomic::{TEMP_SUFFIX, sync_dir, write_atomic};
use crate::model::weights;

/// The directory of the step directories, under the run.
pub const CHECKPOINTS: &str = "checkpoints";
/// The pointer to the newest checkpoint, under the run.
pub const LAST: &str = "last.json";
/// The pointer to the checkpoint of the lowest validation loss, under the run.
pub const BEST: &str = "best.json";
/// The training state of a checkpoint, in its step directory.
pub const STATE: &str = "state.json";

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The modules a checkpoint holds, each a burnpack file in the step directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Model,
    Ema,
    AdamM,
    AdamV,
}

impl Part {
    pub const ALL: [Part; 4] = [Part::Model, Part::Ema, Part::AdamM, Part::AdamV];

    /// The part's file name in a step directory.
    pub fn file(self) -> &'static str {
        match self {
            Part::Model => "model.bpk",
            Part::Ema => "ema.bpk",
            Part::AdamM => "adam_m.bpk",
            Part::AdamV => "adam_v.bpk",
        }
    }
}

/// `state.json`: what the loop needs besides the modules to go on exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    /// Optimizer steps done when the checkpoint was taken.
    pub step: u64,
    /// AdamW's step count (`AdamW::steps`).
    pub adam_steps: u64,
    /// EMA updates so far (`Ema::updates`).
    pub ema_updates: u64,
    /// Validation loss at this step, if computed.
    pub val_loss: Option<f64>,
    /// The lowest validation loss so far (this one included).
    pub best_val_loss: Option<f64>,
    /// Hash of the training config the run was started with (a resume refuses another).
    pub config_hash: String,
}

/// The modules to save (the moments as `AdamW::{m, v}`, the average as `Ema::model`).
#[derive(Debug, Clone)]
pub struct Parts<'a, M: Module> {
    pub model: &'a M,
    pub ema: &'a M,
    pub adam_m: &'a M,
    pub adam_v: &'a M,
}

/// Which step directories survive a save: the ones `last.json` and `best.json` name, and (when
/// `keep_every > 0`) every step that is a multiple of `keep_every * checkpoint_every`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    pub checkpoint_every: u64,
    pub keep_every: u64,
}

impl Retention {
    fn keeps(&self, step: u64) -> bool {
        let period = self.keep_every.saturating_mul(self.checkpoint_every);
        period > 0 && step.is_multiple_of(period)
    }
}

/// Which checkpoint to load.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Which {
    Last,
    Best,
    Step(u64),
    /// A step directory.
    Path(PathBuf),
}

/// A loaded checkpoint.
#[derive(Debug, Clone)]
pub struct Loaded<M: Module> {
    pub dir: PathBuf,
    pub state: CheckpointState,
    pub model: M,
    pub ema: M,
    pub adam_m: M,
    pub adam_v: M,
}

#[derive(Debug, Serialize, Deserialize)]
struct Pointer {
    step: u64,
    /// The step directory, relative to the run.
    checkpoint: String,
}

/// The step directory's name: `step-` and the step, zero-padded to 7 digits.
pub fn step_dir_name(step: u64) -> String {
    format!("step-{step:07}")
}

/// The step of a step directory's name (`None` for anything else, temporary names included).
pub fn parse_step_dir(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("step-")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Saves a checkpoint of `state.step` (replacing one of the same step), moves `last.json` (and
/// `best.json` when `best`) to it, then applies `retention`. `extras` are further files
/// (name, bytes) of the step directory, e.g. the normalizer. Returns the step directory.
pub fn save<M: Module>(
    run: &Path,
    parts: Parts<'_, M>,
    state: &CheckpointState,
    extras: &[(&str, &[u8])],
    best: bool,
    retention: Retention,
) -> Result<PathBuf, TrainError> {
    let dir = run.join(CHECKPOINTS);
    fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
    remove_temps(&dir)?;

    let name = step_dir_name(state.step);
    let temp = temp_dir(&dir, &name);
    fs::create_dir(&temp).map_err(|e| io(&temp, e))?;
    if let Err(e) = write_parts(&temp, parts, state, extras) {
        let _ = fs::remove_dir_all(&temp);
        return Err(e);
    }

    let target = dir.join(&name);
    if target.exists() {
        // A checkpoint of this step from an earlier, interrupted run: set aside, then deleted.
        let old = temp_dir(&dir, &name);
        fs::rename(&target, &old).map_err(|e| io(&target, e))?;
        fs::rename(&temp, &target).map_err(|e| io(&target, e))?;
        fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
    } else {
        fs::rename(&temp, &target).map_err(|e| io(&target, e))?;
    }
    sync_dir(&dir).map_err(TrainError::RunFile)?;

    let pointer = Pointer {
        step: state.step,
        checkpoint: format!("{CHECKPOINTS}/{name}"),
    };
    let text = serde_json::to_vec_pretty(&pointer).map_err(|e| json(&run.join(LAST), e))?;
    write_atomic(&run.join(LAST), &text).map_err(TrainError::RunFile)?;
    if best {
        write_atomic(&run.join(BEST), &text).map_err(TrainError::RunFile)?;
    }
    retain(run, retention)?;
    Ok(target)
}

fn write_parts<M: Module>(
    temp: &Path,
    parts: Parts<'_, M>,
    state: &CheckpointState,
    extras: &[(&str, &[u8])],
) -> Result<(), TrainError> {
    for (part, module) in [
        (Part::Model, parts.model),
        (Part::Ema, parts.ema),
        (Part::AdamM, parts.adam_m),
        (Part::AdamV, parts.adam_v),
    ] {
        weights::save_file(module, &temp.join(part.file()))?;
    }
    let path = temp.join(STATE);
    let text = serde_json::to_vec_pretty(state).map_err(|e| json(&path, e))?;
    fs::write(&path, text).map_err(|e| io(&path, e))?;
    for (name, bytes) in extras {
        if Part::ALL.iter().any(|p| p.file() == *name) || *name == STATE || name.contains('/') {
            return Err(TrainError::Refused(format!(
                "checkpoint extra file {name:?}: a reserved or nested name"
            )));
        }
        let path = temp.join(name);
        fs::write(&path, bytes).map_err(|e| io(&path, e))?;
    }
    for entry in fs::read_dir(temp).map_err(|e| io(temp, e))? {
        let path = entry.map_err(|e| io(temp, e))?.path();
        fs::File::open(&path)
            .and_then(|f| f.sync_all())
            .map_err(|e| io(&path, e))?;
    }
    sync_dir(temp).map_err(TrainError::RunFile)
}

fn temp_dir(dir: &Path, name: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    dir.join(format!(".{name}.{}-{n}{TEMP_SUFFIX}", std::process::id()))
}

/// Removes what interrupted saves left under `RUN/checkpoints/` (names ending in
/// [`TEMP_SUFFIX`]). One writer per run: a running save's own directory is not there yet.
pub fn remove_temps(dir: &Path) -> Result<(), TrainError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(io(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| io(dir, e))?;
        if entry.file_name().to_string_lossy().ends_with(TEMP_SUFFIX) {
            let path = entry.path();
            let removed = if path.is_dir() {
                fs::remove_dir_all(&path)
            } else {
                fs::remove_file(&path)
            };
            removed.map_err(|e| io(&path, e))?;
        }
    }
    Ok(())
}

/// Deletes the step directories `retention` does not keep (never the ones the pointers name).
fn retain(run: &Path, retention: Retention) -> Result<(), TrainError> {
    let mut pointed = BTreeSet::new();
    for file in [LAST, BEST] {
        if let Some(p) = read_pointer(run, file)? {
            pointed.insert(p.step);
        }
    }
    let dir = run.join(CHECKPOINTS);
    for entry in fs::read_dir(&dir).map_err(|e| io(&dir, e))? {
        let entry = entry.map_err(|e| io(&dir, e))?;
        let Some(step) = parse_step_dir(&entry.file_name().to_string_lossy()) else {
            continue;
        };
        if pointed.contains(&step) || retention.keeps(step) {
            continue;
        }
        let path = entry.path();
        fs::remove_dir_all(&path).map_err(|e| io(&path, e))?;
    }
    Ok(())
}

fn read_pointer(run: &Path, file: &str) -> Result<Option<Pointer>, TrainError> {
    let path = run.join(file);
    let text = match fs::read(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(&path, e)),
    };
    let pointer: Pointer = serde_json::from_slice(&text).map_err(|e| json(&path, e))?;
    if pointer.checkpoint != format!("{CHECKPOINTS}/{}", step_dir_name(pointer.step)) {
        return Err(TrainError::Refused(format!(
            "{}: names {:?}, not the directory of step {}",
            path.display(),
            pointer.checkpoint,
            pointer.step
        )));
    }
    Ok(Some(pointer))
}

/// The step directory `which` names in `run` (checked to hold a `state.json`).
pub fn resolve(run: &Path, which: &Which) -> Result<PathBuf, TrainError> {
    let dir = match which {
        Which::Last | Which::Best => {
            let file = if *which == Which::Last { LAST } else { BEST };
            let pointer = read_pointer(run, file)?.ok_or_else(|| {
                TrainError::Refused(format!(
                    "{}: no checkpoint yet ({file} is missing)",
                    run.display()
                ))
            })?;
            run.join(pointer.checkpoint)
        }
        Which::Step(step) => run.join(CHECKPOINTS).join(step_dir_name(*step)),
        Which::Path(path) => path.clone(),
    };
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    if parse_step_dir(&name).is_none() {
        return Err(TrainError::Refused(format!(
            "{}: not a checkpoint directory (step-NNNNNNN)",
            dir.display()
        )));
    }
    if !dir.join(STATE).is_file() {
        return Err(TrainError::Refused(format!(
            "{}: no checkpoint there (no {STATE})",
            dir.display()
        )));
    }
    Ok(dir)
}

/// A step directory's `state.json` (its step checked against the directory's name).
pub fn read_state(dir: &Path) -> Result<CheckpointState, TrainError> {
    let path = dir.join(STATE);
    let text = fs::read(&path).map_err(|e| io(&path, e))?;
    let state: CheckpointState = serde_json::from_slice(&text).map_err(|e| json(&path, e))?;
    let named = dir
        .file_name()
        .and_then(|n| parse_step_dir(&n.to_string_lossy()));
    if named != Some(state.step) {
        return Err(TrainError::Refused(format!(
            "{}: step {} is not the directory's",
            path.display(),
            state.step
        )));
    }
    Ok(state)
}

/// One part of a step directory loaded into `template` (a module of the saved type: the values
/// are replaced; device and gradient settings are the template's).
pub fn load_part<M: Module>(dir: &Path, part: Part, template: M) -> Result<M, TrainError> {
    Ok(weights::load_file(template, &dir.join(part.file()))?)
}

/// The checkpoint `which` names: the model into `template` (e.g. a fresh model on the training
/// device), the EMA average and the moments into copies of it without autodiff.
pub fn load<M: Module>(run: &Path, which: &Which, template: &M) -> Result<Loaded<M>, TrainError> {
    let dir = resolve(run, which)?;
    let state = read_state(&dir)?;
    let model = load_part(&dir, Part::Model, template.clone())?;
    let ema = load_part(&dir, Part::Ema, template.valid())?;
    let zeros = zeros_like(template);
    let adam_m = load_part(&dir, Part::AdamM, zeros.clone())?;
    let adam_v = load_part(&dir, Part::AdamV, zeros)?;
    Ok(Loaded {
        dir,
        state,
        model,
        ema,
        adam_m,
        adam_v,
    })
}

fn io(path: &Path, source: std::io::Error) -> TrainError {
    TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn json(path: &Path, source: serde_json::Error) -> TrainError {
    TrainError::Json {
        path: path.to_path_buf(),
        source,
    }
}
