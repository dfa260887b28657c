//! The rotation estimator's parameters under their official PyTorch names and layouts, so that
//! an official checkpoint's values (or the parity fixture's closed-form weights) load into
//! [`VnEstimator`] (`tests/parity/README.md`, "VN rotation estimator").
//!
//! Names are the policy `state_dict` names (`DiffusionCanonicalUNetPolicy`: the VN encoder is
//! `obs_encoder.equiv_extractor` = `VecPointNet`, the regressor `obs_encoder.rot_predictor` =
//! `VN_Regressor`, official `canonical_extractor.py` 80-88), in the official registration
//! order. Every parameter is a `VecLinear.weight` `[out, in]`; canopy's [`super::vn::VnLinear`]
//! stores its transpose `[in, out]` (channel-last layout, `x · W`), so each is transposed here.
//!
//! | official | canopy field |
//! | --- | --- |
//! | `equiv_extractor.conv_in.{lin,act.lin_dir}.weight` | `encoder.conv_in.{lin,act.dir}.weight` |
//! | `equiv_extractor.layers.i.…` | `encoder.layers[i].…` |
//! | `equiv_extractor.global_layers.i.…` | `encoder.global_layers[i].…` |
//! | `equiv_extractor.conv_out.weight` | `encoder.conv_out.weight` |
//! | `rot_predictor.fc_layers.{0,1}.…` | `regressor.{fc1,fc2}.…` |
//! | `rot_predictor.rot_head.weight` | `regressor.head.weight` |
//!
//! (canopy keeps its own field names: they key its burnpack checkpoints and the weights' hash
//! that names the canon stage's outputs.)

use burn::module::Param;
use burn::tensor::{Tensor, TensorData};

use super::ModelError;
use super::vn::VnLinearAct;
use super::vn_net::{EDGE_CHANNELS, REGRESSOR_WIDTHS, VnEstimator, VnEstimatorConfig};

/// Prefix of the encoder's (`VecPointNet`) parameters in the official policy `state_dict`.
pub const ENCODER_PREFIX: &str = "obs_encoder.equiv_extractor.";
/// Prefix of the regressor's (`VN_Regressor`) parameters.
pub const REGRESSOR_PREFIX: &str = "obs_encoder.rot_predictor.";

/// One PyTorch tensor: its shape and its values, row-major (C order).
pub type TorchTensor = (Vec<usize>, Vec<f64>);

impl VnEstimatorConfig {
    /// Every parameter's official name and PyTorch shape, in the official order (the order of
    /// the fixture's `cases.vn.params`).
    pub fn torch_params(&self) -> Vec<(String, Vec<usize>)> {
        let (h, e, r) = (self.hidden, ENCODER_PREFIX, REGRESSOR_PREFIX);
        let [w1, w2] = REGRESSOR_WIDTHS;
        let mut out = Vec::new();
        let mut lin_act = |base: String, c_in: usize, c_out: usize| {
            out.push((format!("{base}.lin.weight"), vec![c_out, c_in]));
            out.push((format!("{base}.act.lin_dir.weight"), vec![c_out, c_out]));
        };
        lin_act(format!("{e}conv_in"), EDGE_CHANNELS, h);
        for i in 0..self.layers {
            lin_act(format!("{e}layers.{i}"), h, h);
        }
        for i in 0..self.layers {
            lin_act(format!("{e}global_layers.{i}"), 2 * h, h);
        }
        lin_act(format!("{r}fc_layers.0"), h, w1);
        lin_act(format!("{r}fc_layers.1"), w1, w2);
        // conv_out sits between the encoder and the regressor in the official order.
        let conv_out = (format!("{e}conv_out.weight"), vec![h, self.layers * h]);
        let at = 2 + 4 * self.layers;
        out.insert(at, conv_out);
        out.push((format!("{r}rot_head.weight"), vec![2, w2]));
        out
    }

    /// (encoder, regressor) parameter counts: the sums of [`Self::torch_params`]' shapes.
    pub fn torch_param_counts(&self) -> (usize, usize) {
        let mut counts = (0, 0);
        for (name, shape) in self.torch_params() {
            let n: usize = shape.iter().product();
            if name.starts_with(ENCODER_PREFIX) {
                counts.0 += n;
            } else {
                counts.1 += n;
            }
        }
        counts
    }
}

impl VnEstimator {
    /// The estimator with every parameter set from PyTorch-layout values: `get(name)` returns
    /// the official tensor `name` (see the module docs) as (shape, row-major values). Each
    /// shape must be the official `[out, in]` of this estimator's widths; values are stored in
    /// the parameter's dtype (f64 values into an f32 model are rounded once) on its device.
    /// A missing name or a wrong shape is an error naming the tensor; nothing is half-loaded
    /// into `self` (it is consumed and returned only on success).
    pub fn load_torch(
        mut self,
        mut get: impl FnMut(&str) -> Option<TorchTensor>,
    ) -> Result<Self, ModelError> {
        let (e, r) = (ENCODER_PREFIX, REGRESSOR_PREFIX);
        let mut set = |name: String, param: &mut Param<Tensor<2>>| -> Result<(), ModelError> {
            let err = |message: String| ModelError::Weights {
                path: name.clone(),
                message,
            };
            let shape = param.lazy_shape();
            let (c_in, c_out) = (shape[0], shape[1]);
            let (got_shape, values) =
                get(&name).ok_or_else(|| err("missing from the PyTorch parameters".into()))?;
            if got_shape != [c_out, c_in] {
                return Err(err(format!(
                    "expected PyTorch shape [{c_out}, {c_in}], got {got_shape:?}"
                )));
            }
            if values.len() != c_out * c_in {
                return Err(err(format!(
                    "shape {got_shape:?} but {} values",
                    values.len()
                )));
            }
            // [out, in] row-major -> [in, out] row-major (the README's "transpose").
            let mut t = vec![0f64; c_in * c_out];
            for (o, row) in values.chunks_exact(c_in).enumerate() {
                for (i, &v) in row.iter().enumerate() {
                    t[i * c_out + o] = v;
                }
            }
            let old = param.val();
            let (device, dtype) = (old.device(), old.dtype());
            *param = Param::from_tensor(Tensor::from_data(
                TensorData::new(t, [c_in, c_out]),
                (&device, dtype),
            ));
            Ok(())
        };
        let mut lin_act = |base: String, m: &mut VnLinearAct| -> Result<(), ModelError> {
            set(format!("{base}.lin.weight"), &mut m.lin.weight)?;
            set(format!("{base}.act.lin_dir.weight"), &mut m.act.dir.weight)
        };
        let enc = &mut self.encoder;
        lin_act(format!("{e}conv_in"), &mut enc.conv_in)?;
        for (i, m) in enc.layers.iter_mut().enumerate() {
            lin_act(format!("{e}layers.{i}"), m)?;
        }
        for (i, m) in enc.global_layers.iter_mut().enumerate() {
            lin_act(format!("{e}global_layers.{i}"), m)?;
        }
        let reg = &mut self.regressor;
        lin_act(format!("{r}fc_layers.0"), &mut reg.fc1)?;
        lin_act(format!("{r}fc_layers.1"), &mut reg.fc2)?;
        set(format!("{e}conv_out.weight"), &mut enc.conv_out.weight)?;
        set(format!("{r}rot_head.weight"), &mut reg.head.weight)?;
        Ok(self)
    }
}
