//! The policy's observation encoders besides the rotation estimator, as the official code computes
//! them (spec: `tests/parity/README.md`, "Aggregation encoder" and "State MLP"; official
//! `model/vision/canonical_utils/agg_encoder.py` and `model/vision/canonical_extractor.py`):
//!
//! - [`AggEncoder`]: the canonical cloud `[B, N, 3]` + its kNN indices `[B, N, q]` -> one
//!   invariant feature `[B, D]` (`obs_encoder.xyz_extractor`);
//! - [`StateMlp`]: the canonical robot state `[.., S]` -> `[.., 64]` (`obs_encoder.state_mlp`).
//!
//! Both load their parameters from PyTorch-layout values named as the official `state_dict`
//! ([`AggEncoder::load_torch`], [`StateMlp::load_torch`]): burn's `Linear` weight is `[in, out]`,
//! the transpose of PyTorch's `[out, in]`; LayerNorm's `gamma`/`beta` are PyTorch's
//! `.weight`/`.bias`; the grouper's `affine_alpha`/`affine_beta` are `[1, 1, 1, D]` in PyTorch and
//! `[D]` here.
//!
//! The kNN is not computed here: the neighbour indices come in as a tensor (the point itself
//! included, any order: everything after the gather is order-invariant over the q slots).

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear};
use burn::tensor::activation::relu;
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::ModelError;

/// The official `state_dict` prefix of the aggregation encoder (`CanonicalEncoder.xyz_extractor`).
pub const AGG_ENCODER_PREFIX: &str = "obs_encoder.xyz_extractor.";
/// The official `state_dict` prefix of the state MLP (`CanonicalEncoder.state_mlp`).
pub const STATE_MLP_PREFIX: &str = "obs_encoder.state_mlp.";

/// Added to the grouping's standard deviation before dividing (`agg_encoder.py` 52: on σ, not σ²).
pub const GROUP_STD_EPS: f32 = 1e-5;
/// PyTorch's `nn.LayerNorm` epsilon (the official code keeps the default).
pub const LAYER_NORM_EPS: f64 = 1e-5;
/// Hidden and output width of the state MLP (official `state_mlp_size = (64, 64)`,
/// `canonical_extractor.py` 59, 92-99).
pub const STATE_MLP_WIDTH: usize = 64;

/// The source of PyTorch-layout parameter values: `(full PyTorch name, PyTorch shape)` -> the
/// tensor's elements, row-major in that shape (a checkpoint reader, or the parity fixture's weight
/// formula). A wrong number of values is an error naming the parameter.
pub type TorchValues<'a> = dyn FnMut(&str, &[usize]) -> Result<Vec<f64>, ModelError> + 'a;

/// Hyper-parameters of the aggregation encoder (official `AggEncoder(hidden_dim = 64, ksize = 10)`,
/// `canonical_extractor.py` 86, config `encoder_output_dim: 64`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AggEncoderConfig {
    /// D: the embedding and output width (the inner width is 4D, the residual blocks' 8D).
    pub hidden: usize,
    /// q: neighbours per point, the point itself included (`ksize`).
    pub q: usize,
}

impl Default for AggEncoderConfig {
    fn default() -> Self {
        Self { hidden: 64, q: 10 }
    }
}

impl AggEncoderConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.hidden == 0 || self.q == 0 {
            return Err(ModelError::Config(format!(
                "aggregation encoder: hidden and q must be >= 1 (got {self:?})"
            )));
        }
        Ok(())
    }

    /// PyTorch's default initialization, drawn on the host from `ChaCha8Rng::seed_from_u64(seed)`
    /// (so the same seed gives the same f32 weights on every device): each `Linear` weight and
    /// bias uniform in `±1/sqrt(fan_in)` (`nn.Linear.reset_parameters`), drawn in the PyTorch
    /// `[out, in]` order, weight then bias, layers in the `state_dict` order; LayerNorm gamma 1,
    /// beta 0; `affine_alpha` 1, `affine_beta` 0 (`agg_encoder.py` 39-40).
    pub fn init(&self, device: &Device, seed: u64) -> Result<AggEncoder, ModelError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let d = self.hidden;
        let embedding = LinearNorm::init(3, d, &mut rng, device);
        let pre_mlp = LinearNorm::init(2 * d, 4 * d, &mut rng, device);
        let pre_block = ResidualMlpBlock::init(4 * d, 8 * d, &mut rng, device);
        let pos_mlp = LinearNorm::init(4 * d, 4 * d, &mut rng, device);
        let pos_block = ResidualMlpBlock::init(4 * d, 8 * d, &mut rng, device);
        let final_projection = LinearNorm::init(4 * d, d, &mut rng, device);
        Ok(AggEncoder {
            embedding,
            affine_alpha: Param::from_tensor(Tensor::ones([d], (device, DType::F32))),
            affine_beta: Param::from_tensor(Tensor::zeros([d], (device, DType::F32))),
            pre_mlp,
            pre_block,
            pos_mlp,
            pos_block,
            final_projection,
            q: self.q,
        })
    }
}

/// `LN(Linear(x))`, no activation: the official `nn.Sequential(nn.Linear, nn.LayerNorm)` blocks
/// (`agg_encoder.py` 76-101; the embedding adds a ReLU after it, 79).
#[derive(Module, Debug)]
pub struct LinearNorm {
    /// PyTorch `<name>.0`.
    pub linear: Linear,
    /// PyTorch `<name>.1`.
    pub norm: LayerNorm,
}

impl LinearNorm {
    fn init(d_in: usize, d_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        Self {
            linear: init_linear(d_in, d_out, rng, device),
            norm: LayerNormConfig::new(d_out)
                .with_epsilon(LAYER_NORM_EPS)
                .init(device),
        }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        self.norm.forward(linear_rows(&self.linear, x))
    }

    /// `<name>.0.*` (Linear) and `<name>.1.*` (LayerNorm).
    fn load_torch(self, name: &str, f: &mut TorchValues<'_>) -> Result<Self, ModelError> {
        Ok(Self {
            linear: load_linear(self.linear, &format!("{name}.0"), f)?,
            norm: load_layer_norm(self.norm, &format!("{name}.1"), f)?,
        })
    }
}

/// The official `ResidualMLPBlock(dim, hidden)` (`agg_encoder.py` 58-71):
/// `ReLU(x + LN(Linear_{h→d}(ReLU(LN(Linear_{d→h}(x))))))`.
#[derive(Module, Debug)]
pub struct ResidualMlpBlock {
    /// PyTorch `mlp.0` (Linear d → h) and `mlp.1` (LayerNorm h); `mlp.2` is the ReLU.
    pub expand: LinearNorm,
    /// PyTorch `mlp.3` (Linear h → d) and `mlp.4` (LayerNorm d).
    pub contract: LinearNorm,
}

impl ResidualMlpBlock {
    fn init(dim: usize, hidden: usize, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let expand = LinearNorm::init(dim, hidden, rng, device);
        let contract = LinearNorm::init(hidden, dim, rng, device);
        Self { expand, contract }
    }

    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let h = relu(self.expand.forward(x.clone()));
        relu(x + self.contract.forward(h))
    }

    fn load_torch(self, name: &str, f: &mut TorchValues<'_>) -> Result<Self, ModelError> {
        let expand = LinearNorm {
            linear: load_linear(self.expand.linear, &format!("{name}.mlp.0"), f)?,
            norm: load_layer_norm(self.expand.norm, &format!("{name}.mlp.1"), f)?,
        };
        let contract = LinearNorm {
            linear: load_linear(self.contract.linear, &format!("{name}.mlp.3"), f)?,
            norm: load_layer_norm(self.contract.norm, &format!("{name}.mlp.4"), f)?,
        };
        Ok(Self { expand, contract })
    }
}

/// The official `AggEncoder` (`agg_encoder.py` 73-123): decentred canonical cloud + kNN ->
/// `[B, D]`, invariant to the order of the points and of each point's neighbours.
#[derive(Module, Debug)]
pub struct AggEncoder {
    /// `embedding.{0,1}`: Linear 3 → D, LayerNorm, then ReLU (76-80).
    pub embedding: LinearNorm,
    /// `local_grouper.affine_alpha` (PyTorch `[1, 1, 1, D]`).
    pub affine_alpha: Param<Tensor<1>>,
    /// `local_grouper.affine_beta` (PyTorch `[1, 1, 1, D]`).
    pub affine_beta: Param<Tensor<1>>,
    /// `pre_mlp.{0,1}`: Linear 2D → 4D, LayerNorm, no activation (86-89).
    pub pre_mlp: LinearNorm,
    /// `pre_block`: ResidualMLPBlock(4D, 8D) on every (point, neighbour) pair.
    pub pre_block: ResidualMlpBlock,
    /// `pos_mlp.{0,1}`: Linear 4D → 4D, LayerNorm, no activation (92-95).
    pub pos_mlp: LinearNorm,
    /// `pos_block`: ResidualMLPBlock(4D, 8D) on every point.
    pub pos_block: ResidualMlpBlock,
    /// `final_projection.{0,1}`: Linear 4D → D, LayerNorm, no activation (98-101).
    pub final_projection: LinearNorm,
    /// Neighbours per point the network expects.
    pub q: usize,
}

/// Every stage of one [`AggEncoder`] pass (the parity fixture's intermediates).
#[derive(Debug, Clone)]
pub struct AggEncoderTrace {
    /// `[B, N, D]` after the embedding's ReLU.
    pub embedding: Tensor<3>,
    /// `[B]`: the per-cloud σ of the anchor-centred neighbour features (before + eps).
    pub std: Tensor<1>,
    /// `[B, N, q, 2D]`: `cat[α ⊙ normalized neighbours + β, anchor feature]`.
    pub grouped: Tensor<4>,
    /// `[B, N, q, 4D]` after `pre_mlp` and `pre_block`.
    pub pre_block: Tensor<4>,
    /// `[B, N, 4D]`: the max over the q neighbours.
    pub pooled: Tensor<3>,
    /// `[B, N, 4D]` after `pos_mlp` and `pos_block`.
    pub pos_block: Tensor<3>,
    /// `[B, 4D]`: the max over the N points.
    pub global_max: Tensor<2>,
    /// `[B, D]` after `final_projection`.
    pub out: Tensor<2>,
}

impl AggEncoder {
    /// The hyper-parameters, read from the weights' shapes.
    pub fn config(&self) -> AggEncoderConfig {
        AggEncoderConfig {
            hidden: self.affine_alpha.lazy_shape()[0],
            q: self.q,
        }
    }

    /// The encoding `[B, D]` of decentred canonical clouds `points` `[B, N, 3]` with their kNN
    /// `neighbors` `[B, N, q]` (indices into the same cloud, the point itself included, checked
    /// on the host: `tensors::neighbors_tensor`).
    pub fn forward(
        &self,
        points: Tensor<3>,
        neighbors: Tensor<3, Int>,
    ) -> Result<Tensor<2>, ModelError> {
        self.check(&points, &neighbors)?;
        let e = self.embed(points);
        let projected = self.group_projected(e, neighbors);
        let local = self.pre_block.forward(self.pre_mlp.norm.forward(projected));
        let pooled = local.max_dim(2).squeeze_dim::<3>(2);
        let global = self.global(pooled).max_dim(1).squeeze_dim::<2>(1);
        Ok(self.final_projection.forward(global))
    }

    /// [`Self::forward`] keeping every stage, in the official order of operations (for parity
    /// checks and debugging; [`Self::forward`] reorders the grouping's linear algebra).
    pub fn forward_trace(
        &self,
        points: Tensor<3>,
        neighbors: Tensor<3, Int>,
    ) -> Result<AggEncoderTrace, ModelError> {
        self.check(&points, &neighbors)?;
        let embedding = self.embed(points);
        let (grouped, std) = self.group(embedding.clone(), neighbors);
        let pre_block = self.local(grouped.clone());
        let pooled = pre_block.clone().max_dim(2).squeeze_dim::<3>(2);
        let pos_block = self.global(pooled.clone());
        let global_max = pos_block.clone().max_dim(1).squeeze_dim::<2>(1);
        let out = self.final_projection.forward(global_max.clone());
        Ok(AggEncoderTrace {
            embedding,
            std,
            grouped,
            pre_block,
            pooled,
            pos_block,
            global_max,
            out,
        })
    }

    fn check(&self, points: &Tensor<3>, neighbors: &Tensor<3, Int>) -> Result<(), ModelError> {
        let n = super::tensors::check_cloud(points, neighbors, self.q)?;
        // The unbiased σ divides by N·q·D − 1.
        if n * self.q * self.config().hidden < 2 {
            return Err(ModelError::Shape {
                what: "neighbors (N * q * hidden >= 2 for the grouping's unbiased std)",
                expected: "N * q * hidden >= 2".into(),
                got: neighbors.dims().to_vec(),
            });
        }
        Ok(())
    }

    /// Step 1 (`agg_encoder.py` 107): `ReLU(LN(Linear(x)))` -> `[B, N, D]`.
    fn embed(&self, points: Tensor<3>) -> Tensor<3> {
        relu(self.embedding.forward(points))
    }

    /// Step 2, `FeatureAggregation.forward` (49-55) on the stored neighbours:
    /// `[B, N, D]` -> (`[B, N, q, 2D]`, σ `[B]`).
    fn group(&self, e: Tensor<3>, neighbors: Tensor<3, Int>) -> (Tensor<4>, Tensor<1>) {
        let [b, n, d] = e.dims();
        let q = self.q;
        // Gather (49).
        let grouped = super::tensors::gather_neighbors(e.clone(), neighbors);
        // normalize = "anchor" (50): the "mean" is the point's own feature.
        let anchor = e.unsqueeze_dim::<4>(2); // [B, N, 1, D]
        let centred = grouped - anchor.clone();
        // One unbiased σ per cloud over its N·q·D values (51); eps added to σ (52).
        let std = cloud_std(centred.clone());
        let normalized = centred / std.clone().add_scalar(GROUP_STD_EPS).reshape([b, 1, 1, 1]);
        // Per-channel affine (53).
        let alpha = self.affine_alpha.val().reshape([1, 1, 1, d]);
        let beta = self.affine_beta.val().reshape([1, 1, 1, d]);
        let normalized = normalized * alpha + beta;
        // cat[normalized neighbours, anchor repeated over q] (55).
        let grouped = Tensor::cat(vec![normalized, anchor.expand([b, n, q, d])], 3);
        (grouped, std)
    }

    /// Step 2 and `pre_mlp`'s Linear (step 3) in one, without materializing the `[B, N, q, 2D]`
    /// grouping: that Linear is affine in the grouped features, so with `W = [W1; W2]` (the rows
    /// for the normalized neighbours and for the anchor, burn's `[in, out]` layout), α, β the
    /// grouper's affine and σ the per-cloud std,
    /// `cat[α ⊙ (e_j − e_i)/(σ + ε) + β, e_i] W + b = (P_j − P_i)/(σ + ε) + (e_i W2 + β W1 + b)`
    /// with `P = e diag(α) W1` computed once per point and gathered, instead of a
    /// `[B·N·q, 2D] × [2D, 4D]` product (and its two backward products) on every pair. Exact in
    /// real arithmetic; σ is computed as in [`Self::group`] (official 49-52). Returns the
    /// pre-LayerNorm `[B, N, q, 4D]` of `pre_mlp`.
    fn group_projected(&self, e: Tensor<3>, neighbors: Tensor<3, Int>) -> Tensor<4> {
        let [b, n, d] = e.dims();
        let linear = &self.pre_mlp.linear;
        let weight = linear.weight.val(); // [2D, 4D]
        let h = weight.dims()[1];
        let w1 = weight.clone().narrow(0, 0, d);
        let w2 = weight.narrow(0, d, d);
        let alpha = self.affine_alpha.val().reshape([d, 1]);
        let beta = self.affine_beta.val().reshape([1, d]);
        // σ of the anchor-centred neighbour features (49-52), D wide.
        let grouped = super::tensors::gather_neighbors(e.clone(), neighbors.clone());
        let std = cloud_std(grouped - e.clone().unsqueeze_dim::<4>(2));
        let inv = std.add_scalar(GROUP_STD_EPS).recip().reshape([b, 1, 1, 1]);
        let rows = e.reshape([b * n, d]);
        let p = rows.clone().matmul(w1.clone() * alpha).reshape([b, n, h]);
        let mut anchor = rows.matmul(w2) + beta.matmul(w1);
        if let Some(bias) = &linear.bias {
            anchor = anchor + bias.val().reshape([1, h]);
        }
        let gathered = super::tensors::gather_neighbors(p.clone(), neighbors);
        (gathered - p.unsqueeze_dim::<4>(2)) * inv + anchor.reshape([b, n, 1, h])
    }

    /// Steps 3-4 (110-113): `pre_mlp`, `pre_block` on every (point, neighbour) pair.
    fn local(&self, grouped: Tensor<4>) -> Tensor<4> {
        self.pre_block.forward(self.pre_mlp.forward(grouped))
    }

    /// Step 6 (116-118): `pos_mlp`, `pos_block` on every point.
    fn global(&self, pooled: Tensor<3>) -> Tensor<3> {
        self.pos_block.forward(self.pos_mlp.forward(pooled))
    }

    /// Sets every parameter from PyTorch-layout values named `prefix` + the official name
    /// (`prefix` = [`AGG_ENCODER_PREFIX`] for the policy's `state_dict`), in the `state_dict`
    /// order. The module keeps its parameter ids, devices and dtypes.
    pub fn load_torch(self, prefix: &str, f: &mut TorchValues<'_>) -> Result<Self, ModelError> {
        let embedding = self
            .embedding
            .load_torch(&format!("{prefix}embedding"), f)?;
        let d = self.affine_alpha.lazy_shape()[0];
        let affine_alpha = load_param(
            self.affine_alpha,
            &format!("{prefix}local_grouper.affine_alpha"),
            &[1, 1, 1, d],
            [d],
            f,
        )?;
        let affine_beta = load_param(
            self.affine_beta,
            &format!("{prefix}local_grouper.affine_beta"),
            &[1, 1, 1, d],
            [d],
            f,
        )?;
        Ok(Self {
            embedding,
            affine_alpha,
            affine_beta,
            pre_mlp: self.pre_mlp.load_torch(&format!("{prefix}pre_mlp"), f)?,
            pre_block: self
                .pre_block
                .load_torch(&format!("{prefix}pre_block"), f)?,
            pos_mlp: self.pos_mlp.load_torch(&format!("{prefix}pos_mlp"), f)?,
            pos_block: self
                .pos_block
                .load_torch(&format!("{prefix}pos_block"), f)?,
            final_projection: self
                .final_projection
                .load_torch(&format!("{prefix}final_projection"), f)?,
            q: self.q,
        })
    }
}

/// Unbiased standard deviation of each batch element's values (torch's `std` of the reshaped
/// cloud): `[B, N, q, D]` -> `[B]`. The caller guarantees at least 2 values per element.
///
/// The sums run axis by axis (D, then q, then N) rather than over one flat axis of N·q·D values:
/// the CPU backend accumulates a reduction sequentially in f32, whose error grows with the
/// length (measured on the parity fixture, N·q·D = 7,680: σ off by 6.6e-6 relative flat, against
/// torch's pairwise sums; the official size is 163,840 values).
fn cloud_std(t: Tensor<4>) -> Tensor<1> {
    let [b, n, q, d] = t.dims();
    let m = (n * q * d) as f64;
    let mean = sum_per_cloud(t.clone()).div_scalar(m);
    let dev = t - mean;
    sum_per_cloud(dev.square())
        .div_scalar(m - 1.0)
        .sqrt()
        .reshape([b])
}

/// `[B, N, q, D]` -> `[B, 1, 1, 1]`, summed one axis at a time.
fn sum_per_cloud(t: Tensor<4>) -> Tensor<4> {
    t.sum_dim(3).sum_dim(2).sum_dim(1)
}

/// Hyper-parameters of the state MLP (`create_mlp(S, 64, [64], ReLU)`, `canonical_extractor.py`
/// 16-52, 92-99): canopy's state is 8-D, the official one 9-D.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StateMlpConfig {
    /// S: the state's dimension.
    pub state_dim: usize,
}

impl StateMlpConfig {
    pub fn new(state_dim: usize) -> Self {
        Self { state_dim }
    }

    /// PyTorch's default `Linear` initialization from `ChaCha8Rng::seed_from_u64(seed)`, as
    /// [`AggEncoderConfig::init`] draws it.
    pub fn init(&self, device: &Device, seed: u64) -> Result<StateMlp, ModelError> {
        if self.state_dim == 0 {
            return Err(ModelError::Config(
                "state MLP: state_dim must be >= 1".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let fc1 = init_linear(self.state_dim, STATE_MLP_WIDTH, &mut rng, device);
        let fc2 = init_linear(STATE_MLP_WIDTH, STATE_MLP_WIDTH, &mut rng, device);
        Ok(StateMlp { fc1, fc2 })
    }
}

/// The official state MLP: `Linear(S, 64) → ReLU → Linear(64, 64)`, **no final activation**.
#[derive(Module, Debug)]
pub struct StateMlp {
    /// PyTorch `0` (`1` is the ReLU).
    pub fc1: Linear,
    /// PyTorch `2`.
    pub fc2: Linear,
}

impl StateMlp {
    /// S, read from the weights.
    pub fn state_dim(&self) -> usize {
        self.fc1.weight.lazy_shape()[0]
    }

    /// `[.., S]` -> `[.., 64]`.
    pub fn forward<const D: usize>(&self, state: Tensor<D>) -> Result<Tensor<D>, ModelError> {
        let dims = state.dims();
        if dims.last().copied() != Some(self.state_dim()) {
            return Err(ModelError::Shape {
                what: "state",
                expected: format!("[.., {}]", self.state_dim()),
                got: dims.to_vec(),
            });
        }
        Ok(linear_rows(&self.fc2, relu(linear_rows(&self.fc1, state))))
    }

    /// Sets every parameter from PyTorch-layout values named `prefix` + `0.weight`, `0.bias`,
    /// `2.weight`, `2.bias` (`prefix` = [`STATE_MLP_PREFIX`] for the policy's `state_dict`).
    pub fn load_torch(self, prefix: &str, f: &mut TorchValues<'_>) -> Result<Self, ModelError> {
        Ok(Self {
            fc1: load_linear(self.fc1, &format!("{prefix}0"), f)?,
            fc2: load_linear(self.fc2, &format!("{prefix}2"), f)?,
        })
    }
}

/// A `Linear(d_in, d_out)` with PyTorch's default init (weight and bias uniform in
/// `±1/sqrt(d_in)`), drawn in the PyTorch `[out, in]` order, stored as burn's `[in, out]`, f32.
/// `linear` on `[.., d_in]` as one `[rows, d_in] × [d_in, d_out]` product, the leading dims
/// folded into the rows. burn 0.22's `Dispatch` device does not forward `linear` to its
/// autodiff backend: a Linear on a 3-D or 4-D tensor becomes a broadcast batched matmul
/// (whenever burn's tiling policy keeps the batches, as it does for the encoder's `[B, N, q, C]`
/// pairs), and that matmul's backward materializes one weight gradient per batch before summing
/// them: `[B·N, 256, 512]` f32 = 8 GiB for `pre_block` at the official sizes. On 2-D input the
/// weight gradient is the single product `xᵀ · grad`. Same function (the same sums, in the
/// order gemm chooses).
pub fn linear_rows<const D: usize>(linear: &Linear, x: Tensor<D>) -> Tensor<D> {
    let mut dims = x.dims();
    if D == 2 {
        return linear.forward(x);
    }
    let d_in = dims[D - 1];
    let rows = dims[..D - 1].iter().product();
    let y = linear.forward(x.reshape([rows, d_in]));
    dims[D - 1] = y.dims()[1];
    y.reshape(dims)
}

fn init_linear(d_in: usize, d_out: usize, rng: &mut ChaCha8Rng, device: &Device) -> Linear {
    let bound = 1.0 / (d_in.max(1) as f64).sqrt();
    let mut draw = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (bound * (2.0 * rng.random::<f64>() - 1.0)) as f32)
            .collect()
    };
    let torch_weight = draw(d_out * d_in);
    let bias = draw(d_out);
    let weight = transpose(&torch_weight, d_out, d_in);
    Linear {
        weight: Param::from_tensor(Tensor::from_data(
            TensorData::new(weight, [d_in, d_out]),
            (device, DType::F32),
        )),
        bias: Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(bias, [d_out]),
            (device, DType::F32),
        ))),
    }
}

/// Row-major `[rows, cols]` -> row-major `[cols, rows]`.
fn transpose<T: Copy>(v: &[T], rows: usize, cols: usize) -> Vec<T> {
    (0..cols * rows)
        .map(|k| v[(k % rows) * cols + k / rows])
        .collect()
}

/// `name.weight` (PyTorch `[out, in]`, transposed to burn's `[in, out]`) and `name.bias`.
fn load_linear(linear: Linear, name: &str, f: &mut TorchValues<'_>) -> Result<Linear, ModelError> {
    let s = linear.weight.lazy_shape();
    let (d_in, d_out) = (s[0], s[1]);
    let torch = fetch(f, &format!("{name}.weight"), &[d_out, d_in])?;
    let values = transpose(&torch, d_out, d_in);
    let weight = replace(linear.weight, values, [d_in, d_out]);
    let bias = match linear.bias {
        Some(bias) => Some(load_param(
            bias,
            &format!("{name}.bias"),
            &[d_out],
            [d_out],
            f,
        )?),
        None => None,
    };
    Ok(Linear { weight, bias })
}

/// LayerNorm `name.weight` (gamma) and `name.bias` (beta), both `[d]`.
fn load_layer_norm(
    mut norm: LayerNorm,
    name: &str,
    f: &mut TorchValues<'_>,
) -> Result<LayerNorm, ModelError> {
    let d = norm.gamma.lazy_shape()[0];
    norm.gamma = load_param(norm.gamma, &format!("{name}.weight"), &[d], [d], f)?;
    norm.beta = match norm.beta {
        Some(beta) => Some(load_param(beta, &format!("{name}.bias"), &[d], [d], f)?),
        None => None,
    };
    Ok(norm)
}

/// A parameter whose PyTorch layout is its burn layout up to unit axes.
fn load_param<const D: usize>(
    param: Param<Tensor<D>>,
    name: &str,
    torch_shape: &[usize],
    shape: [usize; D],
    f: &mut TorchValues<'_>,
) -> Result<Param<Tensor<D>>, ModelError> {
    let values = fetch(f, name, torch_shape)?;
    Ok(replace(param, values, shape))
}

/// The values of `name`, checked against its PyTorch shape.
fn fetch(f: &mut TorchValues<'_>, name: &str, shape: &[usize]) -> Result<Vec<f64>, ModelError> {
    let values = f(name, shape)?;
    let want: usize = shape.iter().product();
    if values.len() != want {
        return Err(ModelError::Weights {
            path: name.to_string(),
            message: format!(
                "{} values for PyTorch shape {shape:?} ({want} expected)",
                values.len()
            ),
        });
    }
    Ok(values)
}

/// The parameter with new values (rounded once to its dtype), same id, device, dtype and
/// gradient setting (`Param::transform_for_load`, as burn's own record loading does: a tensor
/// made from data is not tracked by autodiff until that sets it).
fn replace<const D: usize>(
    param: Param<Tensor<D>>,
    values: Vec<f64>,
    shape: [usize; D],
) -> Param<Tensor<D>> {
    let device = param.lazy_device();
    let dtype = param.val().dtype();
    let id = param.id;
    let tensor = Tensor::from_data(TensorData::new(values, shape), (&device, dtype));
    param.transform_for_load(tensor, id)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At the official size (N = 256, q = 10, D = 64: 163,840 values per cloud) the per-cloud σ
    /// stays within f32 rounding of an f64 two-pass computation.
    #[test]
    fn cloud_std_is_accurate_at_the_official_size() {
        let device = Device::flex();
        let [b, n, q, d] = [2usize, 256, 10, 64];
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let values: Vec<f32> = (0..b * n * q * d)
            .map(|_| (0.3 + 2.0 * rng.random::<f64>()) as f32)
            .collect();
        let t = Tensor::<4>::from_data(TensorData::new(values.clone(), [b, n, q, d]), &device);
        let got = super::super::tensors::read_f64(cloud_std(t)).unwrap();
        let m = n * q * d;
        for (c, chunk) in values.chunks_exact(m).enumerate() {
            let mean = chunk.iter().map(|&v| f64::from(v)).sum::<f64>() / m as f64;
            let var = chunk
                .iter()
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / (m - 1) as f64;
            let rel = (got[c] - var.sqrt()).abs() / var.sqrt();
            println!("cloud {c}: sigma relative error {rel:.3e}");
            assert!(rel <= 1e-6, "cloud {c}: {rel:e}");
        }
    }

    #[test]
    fn transpose_swaps_row_major_axes() {
        // [[1, 2, 3], [4, 5, 6]] -> [[1, 4], [2, 5], [3, 6]]
        assert_eq!(transpose(&[1, 2, 3, 4, 5, 6], 2, 3), vec![1, 4, 2, 5, 3, 6]);
    }
}
