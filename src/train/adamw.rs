//! PyTorch's `torch.optim.AdamW` (the official optimizer, `train_canonical_workspace.py`; issue 10
//! "Training": lr 8e-5, betas (0.95, 0.999), eps 1e-8, weight decay 1e-6), over any burn module.
//!
//! One step, as torch 2.x's `_single_tensor_adam` with decoupled decay does it, per parameter p
//! with gradient g, step count t (from 1) and learning rate lr:
//!
//! ```text
//! p ← p · (1 − lr·wd)
//! m ← m + (1 − β1)·(g − m)                      (exp_avg.lerp_(g, 1 − β1))
//! v ← v·β2 + ((1 − β2)·g)·g                      (exp_avg_sq.mul_(β2).addcmul_(g, g, 1 − β2))
//! p ← p + (−lr / (1 − β1^t))·m / (√v / √(1 − β2^t) + eps)
//! ```
//!
//! Scalars are computed in f64 (Python floats) and applied at the tensor's dtype, as torch does.
//! The moments m and v are two modules of the model's own type (zeros at the start), so they save
//! and load with burnpack like the model ([`crate::model::weights`]; burn 0.22 has no recorder
//! for optimizer state). Parameters are matched by module path, which is the same in every
//! module of one type (parameter ids are not: they are random per process). A parameter without
//! a gradient is left alone (no decay, moments unchanged), as torch skips `grad is None`; the step
//! count is one for the whole optimizer (torch keeps one per parameter, equal while every
//! parameter gets a gradient at every step, as in canopy's networks).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor};

use super::TrainError;

/// AdamW's hyper-parameters (the learning rate is per step, from the schedule).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    /// The official values (issue 10 "Training"; burn's own defaults differ: eps 1e-5, wd 1e-4).
    fn default() -> Self {
        Self {
            beta1: 0.95,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-6,
        }
    }
}

/// AdamW state: the moments as modules of the model's type, and the number of steps taken.
#[derive(Debug, Clone)]
pub struct AdamW<M: Module> {
    pub config: AdamWConfig,
    /// First moment (torch's `exp_avg`), on the model's device without autodiff.
    pub m: M,
    /// Second moment (torch's `exp_avg_sq`).
    pub v: M,
    /// Steps taken (torch's `state["step"]`); the next step is `steps + 1`.
    pub steps: u64,
}

impl<M: Module> AdamW<M> {
    /// A fresh optimizer for `model`: zero moments, no step taken.
    pub fn new(config: AdamWConfig, model: &M) -> Self {
        let zeros = zeros_like(model);
        Self {
            config,
            m: zeros.clone(),
            v: zeros,
            steps: 0,
        }
    }

    /// An optimizer resumed from saved moments (e.g. a checkpoint's `adam_m` / `adam_v`);
    /// refuses moments whose parameters (paths and shapes) are not the model's.
    pub fn from_state(
        config: AdamWConfig,
        model: &M,
        m: M,
        v: M,
        steps: u64,
    ) -> Result<Self, TrainError> {
        let want = shapes(model);
        for (what, moment) in [("adam_m", &m), ("adam_v", &v)] {
            let got = shapes(moment);
            if got != want {
                return Err(TrainError::Refused(format!(
                    "AdamW {what}: its parameters {} are not the model's {}",
                    describe(&got),
                    describe(&want)
                )));
            }
        }
        Ok(Self {
            config,
            m,
            v,
            steps,
        })
    }

    /// One AdamW step at learning rate `lr` with the gradients of a backward pass over `model`;
    /// returns the updated model (parameters keep their autodiff and gradient settings).
    pub fn step(&mut self, lr: f64, model: M, mut grads: Gradients) -> Result<M, TrainError> {
        let grads = take_grads(&model, &mut grads);
        self.step_flat(lr, model, &grads)
    }

    /// [`AdamW::step`] with gradients already taken: flat, without autodiff, by module path (the
    /// sum over a step's shards, `train::shards`).
    pub fn step_flat(
        &mut self,
        lr: f64,
        model: M,
        grads: &HashMap<String, Tensor<1>>,
    ) -> Result<M, TrainError> {
        if grads.is_empty() {
            return Err(TrainError::Refused(
                "AdamW step: no parameter of the model has a gradient".into(),
            ));
        }
        let sizes: HashMap<String, usize> = shapes(&self.m)
            .into_iter()
            .map(|(path, dims)| (path, dims.iter().product()))
            .collect();
        for (path, g) in grads {
            let n = g.dims()[0];
            if sizes.get(path) != Some(&n) {
                return Err(TrainError::Refused(format!(
                    "AdamW step: parameter {path} ({n} values) has no moment of its size \
                     (moments {:?})",
                    sizes.get(path)
                )));
            }
        }
        let c = self.config;
        let t = self.steps + 1;

        let mut m_new: HashMap<String, Tensor<1>> = HashMap::new();
        self.m = map_by_path(self.m.clone(), |path, m| {
            let g = grads.get(path)?;
            let m = m.clone() + (g.clone() - m).mul_scalar(1.0 - c.beta1);
            m_new.insert(path.to_string(), m.clone());
            Some(m)
        });
        let mut v_new: HashMap<String, Tensor<1>> = HashMap::new();
        self.v = map_by_path(self.v.clone(), |path, v| {
            let g = grads.get(path)?;
            let v = v.mul_scalar(c.beta2) + g.clone().mul_scalar(1.0 - c.beta2).mul(g.clone());
            v_new.insert(path.to_string(), v.clone());
            Some(v)
        });

        let bias1 = 1.0 - c.beta1.powf(t as f64);
        // `bias_correction2 ** 0.5` in Python: pow, as here.
        let bias2_sqrt = (1.0 - c.beta2.powf(t as f64)).powf(0.5);
        let step_size = lr / bias1;
        let decay = 1.0 - lr * c.weight_decay;
        let model = map_by_path(model, |path, p| {
            let m = m_new.remove(path)?;
            let v = v_new.remove(path)?;
            let p = p.mul_scalar(decay);
            let denom = v.sqrt().div_scalar(bias2_sqrt).add_scalar(c.eps);
            Some(p + m.mul_scalar(-step_size).div(denom))
        });
        self.steps = t;
        Ok(model)
    }
}

/// A copy of `module` without autodiff whose float parameters are all zeros (same paths,
/// shapes, dtypes and ids).
pub fn zeros_like<M: Module>(module: &M) -> M {
    map_by_path(module.valid(), |_, t| Some(t.zeros_like()))
}

/// Every float parameter's module path and dims, in visit order.
pub fn shapes<M: Module>(module: &M) -> Vec<(String, Vec<usize>)> {
    struct Shapes {
        path: Vec<String>,
        out: Vec<(String, Vec<usize>)>,
    }
    impl ModuleVisitor for Shapes {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.out
                .push((self.path.join("."), param.lazy_shape().to_vec()));
        }
    }
    let mut v = Shapes {
        path: Vec::new(),
        out: Vec::new(),
    };
    module.visit(&mut v);
    v.out
}

fn describe(shapes: &[(String, Vec<usize>)]) -> String {
    let parts: Vec<String> = shapes
        .iter()
        .map(|(path, dims)| format!("{path}{dims:?}"))
        .collect();
    format!("[{}]", parts.join(", "))
}

/// Every float parameter's value without autodiff, flattened, by module path, and whether it is
/// frozen (on autodiff without a gradient requirement).
pub(crate) fn flat_params<M: Module>(module: &M) -> HashMap<String, (Tensor<1>, bool)> {
    struct Values {
        path: Vec<String>,
        out: HashMap<String, (Tensor<1>, bool)>,
    }
    impl ModuleVisitor for Values {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val();
            let frozen = value.is_autodiff() && !value.is_require_grad();
            let n = value.shape().num_elements();
            self.out
                .insert(self.path.join("."), (value.inner().reshape([n]), frozen));
        }
    }
    let mut v = Values {
        path: Vec::new(),
        out: HashMap::new(),
    };
    module.visit(&mut v);
    v.out
}

/// The gradients of `module`'s parameters (removed from `grads`), flattened, by module path.
pub(crate) fn take_grads<M: Module>(
    module: &M,
    grads: &mut Gradients,
) -> HashMap<String, Tensor<1>> {
    struct Grads<'a> {
        path: Vec<String>,
        grads: &'a mut Gradients,
        out: HashMap<String, Tensor<1>>,
    }
    impl ModuleVisitor for Grads<'_> {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val();
            if !value.is_require_grad() {
                return;
            }
            if let Some(g) = value.grad_remove(self.grads) {
                let n = g.shape().num_elements();
                self.out.insert(self.path.join("."), g.reshape([n]));
            }
        }
    }
    let mut v = Grads {
        path: Vec::new(),
        grads,
        out: HashMap::new(),
    };
    module.visit(&mut v);
    v.out
}

/// Maps every float parameter of `module`: `f(path, value)` gets the value flattened and without
/// autodiff and returns the new flat value (or `None` to keep the parameter). The new value is
/// reshaped back and, where the old one was on autodiff, put back on it with the old
/// checkpointing strategy and gradient requirement (as burn's own optimizers do).
pub(crate) fn map_by_path<M, F>(module: M, f: F) -> M
where
    M: Module,
    F: FnMut(&str, Tensor<1>) -> Option<Tensor<1>>,
{
    struct PathMapper<F> {
        path: Vec<String>,
        f: F,
    }
    impl<F: FnMut(&str, Tensor<1>) -> Option<Tensor<1>>> ModuleMapper for PathMapper<F> {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, value, mapper) = param.consume();
            let dims = value.dims();
            let n = value.shape().num_elements();
            let flat = value.clone().inner().reshape([n]);
            let Some(new) = (self.f)(&self.path.join("."), flat) else {
                return Param::from_mapped_value(id, value, mapper);
            };
            let mut new: Tensor<D> = new.reshape(dims);
            if value.is_autodiff() {
                new = new.autodiff();
                if let Some(strategy) = value.gradient_checkpointing_strategy() {
                    new = new.with_gradient_checkpointing_strategy(strategy);
                }
                if value.is_require_grad() {
                    new = new.require_grad();
                }
            }
            Param::from_mapped_value(id, new, mapper)
        }
    }
    module.map(&mut PathMapper {
        path: Vec::new(),
        f,
    })
}
