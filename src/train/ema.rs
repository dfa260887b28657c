//! The official `EMAModel` (`model/diffusion/ema_model.py` 44-88; tests/parity/README.md "EMA")
//! over a module's float parameters.
//!
//! The average starts as a copy of the model (55-60). Update n (n from 0) uses
//! `decay = EmaConfig::decay(n)` ([`crate::model::schedule`]: 0 for the first two updates) and
//! does `ema ← ema·decay + param·(1 − decay)` (`mul_(decay)`, `add_(param, alpha = 1 − decay)`);
//! a parameter that does not train (on autodiff without a gradient requirement: the official
//! `requires_grad = False`) is copied. canopy's networks have no BatchNorm (the official code
//! copies BatchNorm parameters too) and no buffers outside the parameters.

use burn::module::Module;

use super::TrainError;
use super::adamw::{flat_params, map_by_path, shapes};
use crate::model::schedule::EmaConfig;

/// The averaged model (without autodiff) and the number of updates so far (the official
/// `optimization_step`).
#[derive(Debug, Clone)]
pub struct Ema<M: Module> {
    pub config: EmaConfig,
    pub model: M,
    pub updates: u64,
}

impl<M: Module> Ema<M> {
    /// The average of no update yet: a copy of `model` without autodiff.
    pub fn new(config: EmaConfig, model: &M) -> Self {
        Self {
            config,
            model: model.valid(),
            updates: 0,
        }
    }

    /// An average resumed from a checkpoint; refuses one whose parameters (paths and shapes)
    /// are not `model`'s.
    pub fn from_state(
        config: EmaConfig,
        model: &M,
        average: M,
        updates: u64,
    ) -> Result<Self, TrainError> {
        if shapes(model) != shapes(&average) {
            return Err(TrainError::Refused(
                "EMA: the saved average's parameters are not the model's (paths or shapes differ)"
                    .into(),
            ));
        }
        Ok(Self {
            config,
            model: average.valid(),
            updates,
        })
    }

    /// The decay the next update uses.
    pub fn next_decay(&self) -> f64 {
        self.config.decay(self.updates)
    }

    /// One update with the model's current parameters (call it after every optimizer step,
    /// `train_canonical_workspace.py` 200-208).
    pub fn update(&mut self, model: &M) -> Result<(), TrainError> {
        let params = flat_params(model);
        for (path, dims) in shapes(&self.model) {
            let n: usize = dims.iter().product();
            match params.get(&path) {
                Some((p, _)) if p.dims()[0] == n => {}
                _ => {
                    return Err(TrainError::Refused(format!(
                        "EMA update: the model has no parameter {path} of {n} values"
                    )));
                }
            }
        }
        let decay = self.next_decay();
        self.model = map_by_path(self.model.clone(), |path, ema| {
            let (p, frozen) = params.get(path)?;
            if *frozen {
                return Some(p.clone());
            }
            Some(ema.mul_scalar(decay) + p.clone().mul_scalar(1.0 - decay))
        });
        self.updates += 1;
        Ok(())
    }
}
