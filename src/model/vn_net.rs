//! The paper's SO(3)-equivariant rotation estimator Φ (section "SE(3) Equivariance via Data
//! Canonicalization", Fig. "Vector Neuron framework"), computed as the official implementation
//! computes it (`VecPointNet` + `VN_Regressor` + `construct_rotation_matrix`):
//!
//! - encoder: edge features ([`edge_features`]) -> VN linear + activation (3 -> h, ReLU, i.e.
//!   negative slope 0) -> mean over the k neighbours; then `layers` times: VN layer (h -> h),
//!   concatenation with the cloud's mean feature, VN layer (2h -> h); the `layers` outputs
//!   are concatenated, mapped by a VN linear (layers·h -> h) and mean-pooled over the points
//!   -> `[B, 3, h]`;
//! - regressor: VN layers h -> 512 -> 256 (leaky slope 0.2), VN linear 256 -> 2 -> the two
//!   vectors r1, r2 `[B, 2, 3]`;
//! - Gram–Schmidt: `R = [u1, u2, u1 × u2]` (columns).
//!
//! The official code does not use VN batch norm in this network (`normalization_method` is
//! unset), so there is none here: the network is the same function in training and inference.
//!
//! One rewrite, exact in real arithmetic: the final VN linear commutes with the mean over the
//! points, so it is applied to the pooled features (`mean(Σ y_i W_i) = Σ mean(y_i) W_i`).

use burn::module::Module;
use burn::tensor::{DType, Device, Int, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::ModelError;
use super::vn::{VnLinear, VnLinearAct, normalize_vectors, vector_dot};
use super::vn_graph::edge_features;

/// Leaky-ReLU slope of the encoder's VN activations (official: `LeakyReLU(0.0)`).
pub const ENCODER_SLOPE: f64 = 0.0;
/// Leaky-ReLU slope of the regressor's VN activations (official: `LeakyReLU(0.2)`).
pub const REGRESSOR_SLOPE: f64 = 0.2;
/// Widths of the regressor's two VN layers (official `VN_Regressor`).
pub const REGRESSOR_WIDTHS: [usize; 2] = [512, 256];
/// Channels of the edge features (cross, neighbour − x, x).
pub const EDGE_CHANNELS: usize = 3;

/// Hyper-parameters of the estimator (official defaults: hidden 48, 4 layers, k = 10).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct VnEstimatorConfig {
    /// Vector channels of the encoder (`rot_hidden_dim`; also its output width).
    pub hidden: usize,
    /// Repeated encoder blocks (`rot_layers`).
    pub layers: usize,
    /// Neighbours per point, the point itself included (`neighbor_num`).
    pub k: usize,
}

impl Default for VnEstimatorConfig {
    fn default() -> Self {
        Self {
            hidden: 48,
            layers: 4,
            k: 10,
        }
    }
}

impl VnEstimatorConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.hidden == 0 || self.layers == 0 || self.k == 0 {
            return Err(ModelError::Config(format!(
                "hidden, layers and k must be >= 1 (got {self:?})"
            )));
        }
        Ok(())
    }

    /// A seeded random initialization (the paper's "frozen" variant when never trained), f32.
    ///
    /// The weights are drawn on the host from `ChaCha8Rng::seed_from_u64(seed)`, in field order
    /// (encoder conv_in, then per block the layer and the global layer, conv_out, then the
    /// regressor; each VN layer its linear then its direction map), and uploaded: the same seed
    /// gives the same weights, bit for bit, on every device and whatever else the process does.
    /// (A backend's own `seed` is process-global and backend-specific, so it gives neither.)
    pub fn init(&self, device: &Device, seed: u64) -> Result<VnEstimator, ModelError> {
        self.init_with_dtype(device, seed, DType::F32)
    }

    /// [`Self::init`] with the parameters stored as `dtype` (the same f32-rounded values).
    pub fn init_with_dtype(
        &self,
        device: &Device,
        seed: u64,
        dtype: DType,
    ) -> Result<VnEstimator, ModelError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let h = self.hidden;
        let conv_in = VnLinearAct::init(EDGE_CHANNELS, h, ENCODER_SLOPE, &mut rng, device, dtype);
        let mut layers = Vec::with_capacity(self.layers);
        let mut global_layers = Vec::with_capacity(self.layers);
        for _ in 0..self.layers {
            layers.push(VnLinearAct::init(
                h,
                h,
                ENCODER_SLOPE,
                &mut rng,
                device,
                dtype,
            ));
            global_layers.push(VnLinearAct::init(
                2 * h,
                h,
                ENCODER_SLOPE,
                &mut rng,
                device,
                dtype,
            ));
        }
        let conv_out = VnLinear::init(self.layers * h, h, &mut rng, device, dtype);
        let encoder = VnEncoder {
            conv_in,
            layers,
            global_layers,
            conv_out,
        };
        let [w1, w2] = REGRESSOR_WIDTHS;
        let regressor = VnRegressor {
            fc1: VnLinearAct::init(h, w1, REGRESSOR_SLOPE, &mut rng, device, dtype),
            fc2: VnLinearAct::init(w1, w2, REGRESSOR_SLOPE, &mut rng, device, dtype),
            head: VnLinear::init(w2, 2, &mut rng, device, dtype),
        };
        Ok(VnEstimator {
            encoder,
            regressor,
            k: self.k,
        })
    }
}

/// The official `VecPointNet`: points + kNN -> one global equivariant feature `[B, 3, h]`.
#[derive(Module, Debug)]
pub struct VnEncoder {
    pub conv_in: VnLinearAct,
    pub layers: Vec<VnLinearAct>,
    pub global_layers: Vec<VnLinearAct>,
    pub conv_out: VnLinear,
}

impl VnEncoder {
    /// `[B, N, 3]`, `[B, N, k]` -> `[B, 3, h]` (shapes checked by [`VnEstimator`]).
    ///
    /// `vec_pointnet.py` 83-105, with one rewrite exact in real arithmetic: `conv_out` (linear)
    /// is applied after the mean over N rather than before (`mean_N(Σ y_i W_i) = Σ mean_N(y_i)
    /// W_i`), so it maps `B` rows instead of `B * N`. [`Self::trace`] computes it in the
    /// official order; the fixture test checks both.
    pub fn forward(&self, points: Tensor<3>, neighbors: Tensor<3, Int>) -> Tensor<3> {
        let edges = edge_features(points, neighbors); // [B, N, k, 3, 3]
        let mut y: Tensor<4> = self.conv_in.forward(edges).mean_dim(2).squeeze_dim(2);
        let mut pooled = Vec::with_capacity(self.layers.len());
        for (layer, global) in self.layers.iter().zip(&self.global_layers) {
            y = layer.forward(y);
            let g = y.clone().mean_dim(1); // [B, 1, 3, h]
            y = global.forward_with_global(y, g);
            pooled.push(y.clone().mean_dim(1));
        }
        let pooled = Tensor::cat(pooled, 3); // [B, 1, 3, layers * h]
        self.conv_out.forward(pooled).squeeze_dim(1)
    }

    /// The official forward pass step by step (`vec_pointnet.py` 83-105, in its order: the
    /// concatenation `[y, mean_N(y)]` materialized, `conv_out` on every point, then the mean
    /// over N), keeping every intermediate. Channel-last: `[..., 3, C]`.
    pub fn trace(&self, points: Tensor<3>, neighbors: Tensor<3, Int>) -> EncoderTrace {
        let edges = edge_features(points, neighbors);
        let pooled: Tensor<4> = self
            .conv_in
            .forward(edges.clone())
            .mean_dim(2)
            .squeeze_dim(2);
        let mut y = pooled.clone();
        let (mut layers, mut global_layers) = (Vec::new(), Vec::new());
        for (layer, global) in self.layers.iter().zip(&self.global_layers) {
            y = layer.forward(y);
            layers.push(y.clone());
            let g = y.clone().mean_dim(1).expand(y.dims());
            y = global.forward(Tensor::cat(vec![y, g], 3));
            global_layers.push(y.clone());
        }
        let conv_out = self.conv_out.forward(Tensor::cat(global_layers.clone(), 3));
        let feature = conv_out.clone().mean_dim(1).squeeze_dim(1);
        EncoderTrace {
            edges,
            pooled,
            layers,
            global_layers,
            conv_out,
            feature,
        }
    }
}

/// The encoder's intermediates ([`VnEncoder::trace`]), channel-last; official names in
/// parentheses (`tests/parity/README.md`, case `vn`; PyTorch layout `[B, C, 3, ...]`).
#[derive(Debug, Clone)]
pub struct EncoderTrace {
    /// `[B, N, k, 3, 3]` (`edge_features` `[B, 3, 3, N, k]`).
    pub edges: Tensor<5>,
    /// `conv_in` then the mean over k, `[B, N, 3, h]` (`pooled`).
    pub pooled: Tensor<4>,
    /// `layers[i]` outputs, `[B, N, 3, h]` (`layer{i}`).
    pub layers: Vec<Tensor<4>>,
    /// `global_layers[i]` outputs, `[B, N, 3, h]` (`global_layer{i}`).
    pub global_layers: Vec<Tensor<4>>,
    /// `conv_out` on every point, `[B, N, 3, c]` (`conv_out`).
    pub conv_out: Tensor<4>,
    /// Its mean over N, `[B, 3, c]` (`equiv_feat` `[B, c, 3]`).
    pub feature: Tensor<3>,
}

/// The official `VN_Regressor`: `[B, 3, h]` -> the two vectors `[B, 2, 3]`.
#[derive(Module, Debug)]
pub struct VnRegressor {
    pub fc1: VnLinearAct,
    pub fc2: VnLinearAct,
    pub head: VnLinear,
}

impl VnRegressor {
    /// `[B, 3, c]` -> `[B, 2, 3]` (`vec_pointnet.py` 107-125: `v1 = out[:, 0]`, `v2 = out[:, 1]`).
    pub fn forward(&self, feature: Tensor<3>) -> Tensor<3> {
        self.head.forward(self.hidden(feature)).swap_dims(1, 2)
    }

    /// The two `fc_layers` (c -> 512 -> 256, leaky 0.2): `[B, 3, c]` -> `[B, 3, 256]`.
    pub fn hidden(&self, feature: Tensor<3>) -> Tensor<3> {
        self.fc2.forward(self.fc1.forward(feature))
    }
}

/// The rotation estimator Φ: decentred points + kNN -> two equivariant vectors -> rotation.
#[derive(Module, Debug)]
pub struct VnEstimator {
    pub encoder: VnEncoder,
    pub regressor: VnRegressor,
    /// Neighbours per point the network expects.
    pub k: usize,
}

impl VnEstimator {
    /// The hyper-parameters, read from the weights' shapes.
    pub fn config(&self) -> VnEstimatorConfig {
        VnEstimatorConfig {
            hidden: self.encoder.conv_in.lin.dims()[1],
            layers: self.encoder.layers.len(),
            k: self.k,
        }
    }

    /// The two equivariant vectors `[B, 2, 3]` (r1 = `[:, 0]`, r2 = `[:, 1]`) of decentred
    /// clouds `points` `[B, N, 3]` with neighbour indices `neighbors` `[B, N, k]` (valid
    /// indices into the same cloud: see `tensors::neighbors_tensor`).
    pub fn vectors(
        &self,
        points: Tensor<3>,
        neighbors: Tensor<3, Int>,
    ) -> Result<Tensor<3>, ModelError> {
        self.check_inputs(&points, &neighbors)?;
        let feature = self.encoder.forward(points, neighbors);
        Ok(self.regressor.forward(feature))
    }

    /// Every intermediate of the official forward pass ([`VnEncoder::trace`], then the
    /// regressor's hidden features and the two vectors); for parity checks.
    pub fn trace(
        &self,
        points: Tensor<3>,
        neighbors: Tensor<3, Int>,
    ) -> Result<VnTrace, ModelError> {
        self.check_inputs(&points, &neighbors)?;
        let encoder = self.encoder.trace(points, neighbors);
        let hidden = self.regressor.hidden(encoder.feature.clone());
        let vectors = self.regressor.head.forward(hidden.clone()).swap_dims(1, 2);
        Ok(VnTrace {
            encoder,
            hidden,
            vectors,
        })
    }

    fn check_inputs(
        &self,
        points: &Tensor<3>,
        neighbors: &Tensor<3, Int>,
    ) -> Result<(), ModelError> {
        super::tensors::check_cloud(points, neighbors, self.k).map(|_| ())
    }

    /// The rotations `[B, 3, 3]` (columns u1, u2, u1 × u2) of [`Self::vectors`].
    pub fn forward(
        &self,
        points: Tensor<3>,
        neighbors: Tensor<3, Int>,
    ) -> Result<Tensor<3>, ModelError> {
        self.vectors(points, neighbors).map(gram_schmidt)
    }
}

/// [`VnEstimator::trace`]: the encoder's intermediates, the regressor's.
#[derive(Debug, Clone)]
pub struct VnTrace {
    pub encoder: EncoderTrace,
    /// After the two `fc_layers`, `[B, 3, 256]` (`regressor_hidden` `[B, 256, 3]`).
    pub hidden: Tensor<3>,
    /// `[B, 2, 3]` (`v1`, `v2`).
    pub vectors: Tensor<3>,
}

/// Gram–Schmidt on `[B, 2, 3]` vectors -> rotations `[B, 3, 3]` with columns
/// `u1 = r1/|r1|`, `u2` = the unit part of r2 orthogonal to u1, `u3 = u1 × u2`
/// (`construct_rotation_matrix` of the official code; `geometry::gram_schmidt_columns`).
/// Differentiable; a zero or parallel pair gives a non-rotation here: the frame estimator
/// flags those on the host.
pub fn gram_schmidt(vectors: Tensor<3>) -> Tensor<3> {
    let [b, _, _] = vectors.dims();
    // [B, 3, 1]: normalize_vectors works on axis D - 2.
    let v1 = vectors.clone().slice([0..b, 0..1, 0..3]).reshape([b, 3, 1]);
    let v2 = vectors.slice([0..b, 1..2, 0..3]).reshape([b, 3, 1]);
    let u1 = normalize_vectors(v1);
    let v2 = v2.clone() - u1.clone() * vector_dot(v2, u1.clone());
    let u2 = normalize_vectors(v2);
    let u3 = u1.clone().cross(u2.clone(), 1);
    Tensor::cat(vec![u1, u2, u3], 2)
}

/// The rotation about z of rotations `[B, 3, 3]`: `θ = atan2(R[1,0], R[0,0])`, `Rz = [[cos θ,
/// −sin θ, 0], [sin θ, cos θ, 0], [0, 0, 1]]` (`extract_z_rotation`, official
/// `canonical_utils/utils.py` 21-42; the policy's `cp_so2` frame). `atan2(0, 0) = 0`: a frame
/// whose first column is along z gives the identity, as in the official code.
pub fn z_rotation(rotations: Tensor<3>) -> Tensor<3> {
    let [b, _, _] = rotations.dims();
    let r00 = rotations.clone().slice([0..b, 0..1, 0..1]);
    let r10 = rotations.slice([0..b, 1..2, 0..1]);
    let theta = r10.atan2(r00); // [B, 1, 1]
    let (c, s) = (theta.clone().cos(), theta.sin());
    let (zero, one) = (c.zeros_like(), c.ones_like());
    let rows = vec![
        Tensor::cat(vec![c.clone(), s.clone().neg(), zero.clone()], 2),
        Tensor::cat(vec![s, c, zero.clone()], 2),
        Tensor::cat(vec![zero.clone(), zero, one], 2),
    ];
    Tensor::cat(rows, 1)
}
