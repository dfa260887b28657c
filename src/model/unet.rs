//! The official noise-prediction network: `ConditionalUnet1D` (`model/diffusion/conditional_unet1d.py`
//! 69-241 of the official Canonical Policy code; the spec is tests/parity/README.md,
//! "ConditionalUnet1D"), a 1-D temporal U-Net over an action trajectory `[B, T, A]`, conditioned
//! on the diffusion step and a global feature through FiLM in every residual block.
//!
//! Layout: burn's `Conv1d` / `ConvTranspose1d` / `GroupNorm` take `[B, C, T]` like PyTorch, with
//! the same weight layouts; only `Linear` differs (burn stores `[in, out]`, PyTorch `[out, in]`):
//! [`ConditionalUnet1D::load_torch`] transposes. burn's `Conv1d` pads nothing by default
//! (`Valid`); PyTorch's `padding = k // 2` is set explicitly here.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::activation::mish;
use burn::tensor::{Device, Tensor, TensorData};

use super::ModelError;

/// The groups of the final `Conv1dBlock`: the official code leaves it at `Conv1dBlock`'s default
/// 8 whatever `n_groups` is (`conditional_unet1d.py` 159, `conv1d_components.py` 28).
pub const FINAL_BLOCK_GROUPS: usize = 8;

/// GroupNorm's epsilon (PyTorch's and burn's default).
const GROUP_NORM_EPS: f64 = 1e-5;

/// `ConditionalUnet1D`'s constructor arguments (the official ones by default, README
/// "ConditionalUnet1D": `train_canonical_diffusion_unet_abs.yaml` 27-40), with
/// `cond_predict_scale = True` and no local condition (the only official use).
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionalUnet1DConfig {
    /// Action dimension: 10 (absolute actions) or 7 (relative).
    pub input_dim: usize,
    /// Observation feature size (256 officially).
    pub global_cond_dim: usize,
    /// `diffusion_step_embed_dim` (128); even.
    pub step_embed_dim: usize,
    /// Channels per level (`[128, 256, 384]`).
    pub down_dims: Vec<usize>,
    /// Temporal kernel of every residual block (5); odd, so `k // 2` padding keeps the length.
    pub kernel_size: usize,
    /// GroupNorm groups of the residual blocks (8).
    pub n_groups: usize,
}

impl Default for ConditionalUnet1DConfig {
    fn default() -> Self {
        Self {
            input_dim: 10,
            global_cond_dim: 256,
            step_embed_dim: 128,
            down_dims: vec![128, 256, 384],
            kernel_size: 5,
            n_groups: 8,
        }
    }
}

impl ConditionalUnet1DConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.input_dim == 0 || self.global_cond_dim == 0 {
            return bad("U-Net input_dim and global_cond_dim must be positive".into());
        }
        if self.step_embed_dim < 4 || !self.step_embed_dim.is_multiple_of(2) {
            return bad(format!(
                "U-Net step_embed_dim {} must be even and >= 4 (sin/cos halves, half - 1 > 0)",
                self.step_embed_dim
            ));
        }
        if self.down_dims.is_empty() {
            return bad("U-Net down_dims is empty".into());
        }
        if self.kernel_size.is_multiple_of(2) {
            return bad(format!(
                "U-Net kernel_size {} must be odd (padding k // 2 keeps the length)",
                self.kernel_size
            ));
        }
        if self.n_groups == 0 {
            return bad("U-Net n_groups must be positive".into());
        }
        if let Some(c) = self
            .down_dims
            .iter()
            .find(|&&c| c == 0 || !c.is_multiple_of(self.n_groups))
        {
            return bad(format!(
                "U-Net channels {c} not a positive multiple of n_groups {}",
                self.n_groups
            ));
        }
        if !self.down_dims[0].is_multiple_of(FINAL_BLOCK_GROUPS) {
            return bad(format!(
                "U-Net down_dims[0] = {} not a multiple of the final block's {FINAL_BLOCK_GROUPS} groups",
                self.down_dims[0]
            ));
        }
        Ok(())
    }

    /// `cond_dim = dsed + global_cond_dim` (`conditional_unet1d.py` 91-93).
    pub fn cond_dim(&self) -> usize {
        self.step_embed_dim + self.global_cond_dim
    }

    /// A freshly initialised network (burn's default initialisers), f32 on `device`.
    pub fn init(&self, device: &Device) -> Result<ConditionalUnet1D, ModelError> {
        self.validate()?;
        let (k, g, cond) = (self.kernel_size, self.n_groups, self.cond_dim());
        let dsed = self.step_embed_dim;
        // all_dims = [input_dim] + down_dims; in_out = consecutive pairs (81, 95).
        let mut all_dims = vec![self.input_dim];
        all_dims.extend(&self.down_dims);
        let in_out: Vec<(usize, usize)> = all_dims.windows(2).map(|w| (w[0], w[1])).collect();
        let levels = in_out.len();
        let down = in_out
            .iter()
            .enumerate()
            .map(|(l, &(cin, cout))| DownLevel {
                res0: ResidualBlock::init(cin, cout, cond, k, g, device),
                res1: ResidualBlock::init(cout, cout, cond, k, g, device),
                // Downsample1d = Conv1d(c, c, 3, stride 2, padding 1), Identity at the last level.
                downsample: (l + 1 < levels).then(|| {
                    Conv1dConfig::new(cout, cout, 3)
                        .with_stride(2)
                        .with_padding(PaddingConfig1d::Explicit(1, 1))
                        .init(device)
                }),
            })
            .collect();
        let d_last = *self.down_dims.last().unwrap_or(&self.input_dim);
        let mid = (0..2)
            .map(|_| ResidualBlock::init(d_last, d_last, cond, k, g, device))
            .collect();
        // reversed(in_out[1:]): blocks (2·dim_out -> dim_in), (dim_in -> dim_in), then
        // Upsample1d = ConvTranspose1d(dim_in, dim_in, 4, stride 2, padding 1) on every level.
        let up = in_out[1..]
            .iter()
            .rev()
            .map(|&(din, dout)| UpLevel {
                res0: ResidualBlock::init(2 * dout, din, cond, k, g, device),
                res1: ResidualBlock::init(din, din, cond, k, g, device),
                upsample: ConvTranspose1dConfig::new([din, din], 4)
                    .with_stride(2)
                    .with_padding(1)
                    .init(device),
            })
            .collect();
        let d0 = self.down_dims[0];
        Ok(ConditionalUnet1D {
            step_fc1: LinearConfig::new(dsed, 4 * dsed).init(device),
            step_fc2: LinearConfig::new(4 * dsed, dsed).init(device),
            down,
            mid,
            up,
            final_block: ConvBlock::init(d0, d0, k, FINAL_BLOCK_GROUPS, device),
            final_conv: Conv1dConfig::new(d0, self.input_dim, 1).init(device),
            input_dim: self.input_dim,
            global_cond_dim: self.global_cond_dim,
            step_embed_dim: dsed,
        })
    }
}

/// `Conv1dBlock` (`conv1d_components.py` 23-40): Conv1d (padding k // 2) -> GroupNorm -> Mish.
#[derive(Module, Debug)]
pub struct ConvBlock {
    pub conv: Conv1d,
    pub norm: GroupNorm,
}

impl ConvBlock {
    fn init(cin: usize, cout: usize, k: usize, groups: usize, device: &Device) -> Self {
        Self {
            conv: Conv1dConfig::new(cin, cout, k)
                .with_padding(PaddingConfig1d::Explicit(k / 2, k / 2))
                .init(device),
            norm: GroupNormConfig::new(groups, cout)
                .with_epsilon(GROUP_NORM_EPS)
                .init(device),
        }
    }

    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(self.norm.forward(self.conv.forward(x)))
    }
}

/// `ConditionalResidualBlock1D` with `cond_predict_scale` (`conditional_unet1d.py` 14-66).
#[derive(Module, Debug)]
pub struct ResidualBlock {
    pub block0: ConvBlock,
    pub block1: ConvBlock,
    /// `cond_encoder.1`: `[cond_dim] -> [2 · cout]` (scale first, bias second), after a Mish.
    pub cond_encoder: Linear,
    /// The 1x1 residual projection, only when `cin != cout` (43-44); identity otherwise.
    pub residual: Option<Conv1d>,
    pub out_channels: usize,
}

impl ResidualBlock {
    fn init(cin: usize, cout: usize, cond: usize, k: usize, g: usize, device: &Device) -> Self {
        Self {
            block0: ConvBlock::init(cin, cout, k, g, device),
            block1: ConvBlock::init(cout, cout, k, g, device),
            cond_encoder: LinearConfig::new(cond, 2 * cout).init(device),
            residual: (cin != cout).then(|| Conv1dConfig::new(cin, cout, 1).init(device)),
            out_channels: cout,
        }
    }

    /// `x` `[B, cin, T]`, `cond` `[B, cond_dim]` -> `[B, cout, T]` (54-66).
    pub fn forward(&self, x: Tensor<3>, cond: Tensor<2>) -> Tensor<3> {
        let out = self.block0.forward(x.clone());
        // cond_encoder = Mish -> Linear -> Rearrange to [B, 2, cout, 1]: e[:, 0] is the scale,
        // e[:, 1] the bias (36-40, 56-61).
        let e = self.cond_encoder.forward(mish(cond));
        let [b, _] = e.dims();
        let c = self.out_channels;
        let scale = e.clone().narrow(1, 0, c).reshape([b, c, 1]);
        let bias = e.narrow(1, c, c).reshape([b, c, 1]);
        let out = self.block1.forward(out * scale + bias);
        let skip = match &self.residual {
            Some(conv) => conv.forward(x),
            None => x,
        };
        out + skip
    }
}

/// One level of the down path: two residual blocks, then `Downsample1d` (none at the last level).
#[derive(Module, Debug)]
pub struct DownLevel {
    pub res0: ResidualBlock,
    pub res1: ResidualBlock,
    pub downsample: Option<Conv1d>,
}

/// One level of the up path: two residual blocks on `cat[x, skip]`, then `Upsample1d`.
#[derive(Module, Debug)]
pub struct UpLevel {
    pub res0: ResidualBlock,
    pub res1: ResidualBlock,
    pub upsample: ConvTranspose1d,
}

/// The official `ConditionalUnet1D` (no local condition, `cond_predict_scale = True`).
#[derive(Module, Debug)]
pub struct ConditionalUnet1D {
    /// `diffusion_step_encoder.1`: Linear(dsed, 4 dsed).
    pub step_fc1: Linear,
    /// `diffusion_step_encoder.3`: Linear(4 dsed, dsed).
    pub step_fc2: Linear,
    pub down: Vec<DownLevel>,
    pub mid: Vec<ResidualBlock>,
    pub up: Vec<UpLevel>,
    /// `final_conv.0`: Conv1dBlock(d0, d0, k) with 8 groups.
    pub final_block: ConvBlock,
    /// `final_conv.1`: Conv1d(d0, input_dim, 1).
    pub final_conv: Conv1d,
    pub input_dim: usize,
    pub global_cond_dim: usize,
    pub step_embed_dim: usize,
}

/// The tensors along the forward pass that the parity fixture records (README table, `unet`
/// intermediates), all `[B, C, T]` but the step embedding `[B, dsed]`.
#[derive(Debug, Clone)]
pub struct UnetIntermediates {
    /// After `diffusion_step_encoder` (sinusoidal, Linear, Mish, Linear).
    pub step_embedding: Tensor<2>,
    /// Each down level's second block output (the skip `h`).
    pub down: Vec<Tensor<3>>,
    /// After the two mid blocks.
    pub mid: Tensor<3>,
    /// Each up level's second block output, before upsampling.
    pub up: Vec<Tensor<3>>,
    /// After `final_conv[0]` (the Conv1dBlock), before the 1x1 conv.
    pub final_block: Tensor<3>,
}

impl ConditionalUnet1D {
    /// `sample` `[B, T, input_dim]`, `timesteps` `[B]` or `[1]` (one step for the whole batch,
    /// like the official Python-number timestep, 187-194; integer steps given as floats),
    /// `global_cond` `[B, global_cond_dim]` -> `[B, T, input_dim]`. `T` must be divisible by
    /// `2^(levels - 1)` so that the skips line up.
    pub fn forward(
        &self,
        sample: Tensor<3>,
        timesteps: Tensor<1>,
        global_cond: Tensor<2>,
    ) -> Result<Tensor<3>, ModelError> {
        self.run(sample, timesteps, global_cond, None)
    }

    /// [`Self::forward`], also returning the intermediates the parity fixture records.
    pub fn forward_with_intermediates(
        &self,
        sample: Tensor<3>,
        timesteps: Tensor<1>,
        global_cond: Tensor<2>,
    ) -> Result<(Tensor<3>, UnetIntermediates), ModelError> {
        let mut record = Record::default();
        let out = self.run(sample, timesteps, global_cond, Some(&mut record))?;
        let missing = || ModelError::Data("U-Net intermediates not recorded".into());
        Ok((
            out,
            UnetIntermediates {
                step_embedding: record.step_embedding.ok_or_else(missing)?,
                down: record.down,
                mid: record.mid.ok_or_else(missing)?,
                up: record.up,
                final_block: record.final_block.ok_or_else(missing)?,
            },
        ))
    }

    fn check_inputs(
        &self,
        sample: &Tensor<3>,
        timesteps: &Tensor<1>,
        global_cond: &Tensor<2>,
    ) -> Result<(), ModelError> {
        let [b, t, a] = sample.dims();
        let factor = 1usize << self.down.len().saturating_sub(1);
        if b == 0 || t == 0 || a != self.input_dim || !t.is_multiple_of(factor) {
            return Err(ModelError::Shape {
                what: "U-Net sample",
                expected: format!(
                    "[B >= 1, T (a positive multiple of {factor}), {}]",
                    self.input_dim
                ),
                got: vec![b, t, a],
            });
        }
        let [n] = timesteps.dims();
        if n != b && n != 1 {
            return Err(ModelError::Shape {
                what: "U-Net timesteps",
                expected: format!("[{b}] or [1]"),
                got: vec![n],
            });
        }
        let g = global_cond.dims();
        if g != [b, self.global_cond_dim] {
            return Err(ModelError::Shape {
                what: "U-Net global_cond",
                expected: format!("[{b}, {}]", self.global_cond_dim),
                got: g.to_vec(),
            });
        }
        Ok(())
    }

    fn run(
        &self,
        sample: Tensor<3>,
        timesteps: Tensor<1>,
        global_cond: Tensor<2>,
        mut record: Option<&mut Record>,
    ) -> Result<Tensor<3>, ModelError> {
        self.check_inputs(&sample, &timesteps, &global_cond)?;
        let [b, _, _] = sample.dims();
        // 1. [B, T, A] -> [B, A, T] (184).
        let mut x = sample.swap_dims(1, 2);
        // 2. timesteps expanded to the batch (187-194), then the step encoder (85-90).
        let timesteps = if timesteps.dims()[0] == b {
            timesteps
        } else {
            timesteps.repeat_dim(0, b)
        };
        let emb = sinusoidal_embedding(timesteps, self.step_embed_dim);
        let step = self.step_fc2.forward(mish(self.step_fc1.forward(emb)));
        if let Some(r) = record.as_deref_mut() {
            r.step_embedding = Some(step.clone());
        }
        // 3. global_feature = cat[step_embedding, global_cond] (198-201).
        let cond = Tensor::cat(vec![step, global_cond], 1);
        // 5. down path (215-221).
        let mut skips = Vec::with_capacity(self.down.len());
        for level in &self.down {
            x = level.res0.forward(x, cond.clone());
            x = level.res1.forward(x, cond.clone());
            skips.push(x.clone());
            if let Some(r) = record.as_deref_mut() {
                r.down.push(x.clone());
            }
            if let Some(ds) = &level.downsample {
                x = ds.forward(x);
            }
        }
        // 6. mid (223-224).
        for block in &self.mid {
            x = block.forward(x, cond.clone());
        }
        if let Some(r) = record.as_deref_mut() {
            r.mid = Some(x.clone());
        }
        // 7. up path (226-236): cat[x, skip] (x first); only len(down) - 1 skips are popped, the
        // first level's is never used; every up level upsamples.
        for level in &self.up {
            let skip = skips
                .pop()
                .ok_or_else(|| ModelError::Data("U-Net skip stack exhausted".into()))?;
            x = Tensor::cat(vec![x, skip], 1);
            x = level.res0.forward(x, cond.clone());
            x = level.res1.forward(x, cond.clone());
            if let Some(r) = record.as_deref_mut() {
                r.up.push(x.clone());
            }
            x = level.upsample.forward(x);
        }
        // 8. final_conv (158-161), 9. back to [B, T, A] (240).
        let fb = self.final_block.forward(x);
        if let Some(r) = record {
            r.final_block = Some(fb.clone());
        }
        Ok(self.final_conv.forward(fb).swap_dims(1, 2))
    }

    /// Sets every parameter from values in the PyTorch layout: `f(name, torch_shape)` returns
    /// the row-major elements of the official `state_dict` entry `prefix + name` (the policy's
    /// prefix is `"model."`). Names and shapes: tests/parity/README.md "ConditionalUnet1D";
    /// `Linear` weights are transposed to burn's `[in, out]`, the convolutions and GroupNorm
    /// (`weight`/`bias` -> `gamma`/`beta`) keep their layout. Values are stored as each
    /// parameter's current dtype (f32 by [`ConditionalUnet1DConfig::init`]). A wrong number of
    /// values is an error naming the parameter.
    pub fn load_torch<F>(mut self, prefix: &str, mut f: F) -> Result<Self, ModelError>
    where
        F: FnMut(&str, &[usize]) -> Vec<f64>,
    {
        let mut ld = Loader { prefix, f: &mut f };
        ld.linear("diffusion_step_encoder.1", &mut self.step_fc1)?;
        ld.linear("diffusion_step_encoder.3", &mut self.step_fc2)?;
        for (l, level) in self.down.iter_mut().enumerate() {
            ld.block(&format!("down_modules.{l}.0"), &mut level.res0)?;
            ld.block(&format!("down_modules.{l}.1"), &mut level.res1)?;
            if let Some(ds) = &mut level.downsample {
                ld.conv1d(&format!("down_modules.{l}.2.conv"), ds)?;
            }
        }
        for (i, block) in self.mid.iter_mut().enumerate() {
            ld.block(&format!("mid_modules.{i}"), block)?;
        }
        for (l, level) in self.up.iter_mut().enumerate() {
            ld.block(&format!("up_modules.{l}.0"), &mut level.res0)?;
            ld.block(&format!("up_modules.{l}.1"), &mut level.res1)?;
            ld.conv_transpose1d(&format!("up_modules.{l}.2.conv"), &mut level.upsample)?;
        }
        ld.conv_block("final_conv.0", &mut self.final_block)?;
        ld.conv1d("final_conv.1", &mut self.final_conv)?;
        Ok(self)
    }
}

/// `SinusoidalPosEmb` (`positional_embedding.py` 10-17): `half = dim / 2`,
/// `f_j = exp(-j ln(10000) / (half - 1))`, `cat[sin(t f), cos(t f)]` (sin half first), in the
/// timesteps' float dtype (torch: f32).
pub fn sinusoidal_embedding(timesteps: Tensor<1>, dim: usize) -> Tensor<2> {
    let half = dim / 2;
    let device = timesteps.device();
    let dtype = timesteps.dtype();
    let step = (10000f64.ln() / (half.max(2) - 1) as f64) as f32;
    let freqs: Vec<f32> = (0..half).map(|j| (j as f32 * -step).exp()).collect();
    let freqs = Tensor::<1>::from_data(TensorData::new(freqs, [half]), (&device, dtype));
    let [b] = timesteps.dims();
    let arg = timesteps.reshape([b, 1]) * freqs.reshape([1, half]);
    Tensor::cat(vec![arg.clone().sin(), arg.cos()], 1)
}

#[derive(Default)]
struct Record {
    step_embedding: Option<Tensor<2>>,
    down: Vec<Tensor<3>>,
    mid: Option<Tensor<3>>,
    up: Vec<Tensor<3>>,
    final_block: Option<Tensor<3>>,
}

/// Walks the official names, asks `f` for each tensor in its PyTorch layout, re-lays it out.
struct Loader<'a, F> {
    prefix: &'a str,
    f: &'a mut F,
}

impl<F: FnMut(&str, &[usize]) -> Vec<f64>> Loader<'_, F> {
    /// The values of `name` (PyTorch shape `shape`), checked for length; kept in f64 until the
    /// tensor is made in the parameter's dtype (one rounding, to f32 for an f32 module).
    fn values(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f64>, ModelError> {
        let full = format!("{}{name}", self.prefix);
        let v = (self.f)(&full, shape);
        let n: usize = shape.iter().product();
        if v.len() != n {
            return Err(ModelError::Shape {
                what: "U-Net parameter values (PyTorch layout)",
                expected: format!("{full}: {shape:?} = {n} values"),
                got: vec![v.len()],
            });
        }
        Ok(v)
    }

    fn tensor<const D: usize>(
        &mut self,
        name: &str,
        shape: [usize; D],
        like: &Param<Tensor<D>>,
    ) -> Result<Param<Tensor<D>>, ModelError> {
        let v = self.values(name, &shape)?;
        let t = like.val();
        let data = TensorData::new(v, shape);
        Ok(Param::from_tensor(Tensor::from_data(
            data,
            (&t.device(), t.dtype()),
        )))
    }

    fn bias(&mut self, name: &str, b: &mut Option<Param<Tensor<1>>>) -> Result<(), ModelError> {
        if let Some(p) = b {
            let shape = [p.lazy_shape()[0]];
            *p = self.tensor(&format!("{name}.bias"), shape, p)?;
        }
        Ok(())
    }

    /// PyTorch `[out, in]` -> burn `[in, out]`.
    fn linear(&mut self, name: &str, lin: &mut Linear) -> Result<(), ModelError> {
        let s = lin.weight.lazy_shape();
        let (din, dout) = (s[0], s[1]);
        let torch = self.tensor(&format!("{name}.weight"), [dout, din], &lin.weight)?;
        lin.weight = Param::from_tensor(torch.val().transpose());
        self.bias(name, &mut lin.bias)
    }

    /// `[out, in, k]` in both.
    fn conv1d(&mut self, name: &str, conv: &mut Conv1d) -> Result<(), ModelError> {
        let s = conv.weight.lazy_shape();
        conv.weight = self.tensor(&format!("{name}.weight"), [s[0], s[1], s[2]], &conv.weight)?;
        self.bias(name, &mut conv.bias)
    }

    /// `[in, out, k]` in both.
    fn conv_transpose1d(
        &mut self,
        name: &str,
        conv: &mut ConvTranspose1d,
    ) -> Result<(), ModelError> {
        let s = conv.weight.lazy_shape();
        conv.weight = self.tensor(&format!("{name}.weight"), [s[0], s[1], s[2]], &conv.weight)?;
        self.bias(name, &mut conv.bias)
    }

    /// `weight` / `bias` -> `gamma` / `beta`.
    fn group_norm(&mut self, name: &str, gn: &mut GroupNorm) -> Result<(), ModelError> {
        if let Some(g) = &mut gn.gamma {
            let shape = [g.lazy_shape()[0]];
            *g = self.tensor(&format!("{name}.weight"), shape, g)?;
        }
        if let Some(b) = &mut gn.beta {
            let shape = [b.lazy_shape()[0]];
            *b = self.tensor(&format!("{name}.bias"), shape, b)?;
        }
        Ok(())
    }

    /// `P.block.0` Conv1d, `P.block.1` GroupNorm (`.2` Mish).
    fn conv_block(&mut self, name: &str, cb: &mut ConvBlock) -> Result<(), ModelError> {
        self.conv1d(&format!("{name}.block.0"), &mut cb.conv)?;
        self.group_norm(&format!("{name}.block.1"), &mut cb.norm)
    }

    fn block(&mut self, name: &str, rb: &mut ResidualBlock) -> Result<(), ModelError> {
        self.conv_block(&format!("{name}.blocks.0"), &mut rb.block0)?;
        self.conv_block(&format!("{name}.blocks.1"), &mut rb.block1)?;
        self.linear(&format!("{name}.cond_encoder.1"), &mut rb.cond_encoder)?;
        if let Some(conv) = &mut rb.residual {
            self.conv1d(&format!("{name}.residual_conv"), conv)?;
        }
        Ok(())
    }
}
